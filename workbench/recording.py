"""Rerun logging for the workbench (rerun-sdk 0.41.x).

This is the single place where the workbench talks to Rerun. Every
:class:`Recording` owns an explicit :class:`rerun.RecordingStream`; nothing is
registered as a global or thread-default recording, so several recordings can
coexist in one process (one per study, one per test, ...).

Timelines
---------
Two timelines are used throughout the workbench:

``time``
    Simulated/measured time in **seconds**, stored as a Rerun *duration*
    timeline (``rr.TimeColumn("time", duration=t)``; floats are seconds).
``iteration``
    Integer index of an iterative procedure (tuning iteration, identification
    experiment, ...), stored as a Rerun *sequence* timeline.

Long series
-----------
Series with many samples (simulation outputs, measured signals) are sent in
one call as columns with :func:`rerun.send_columns` instead of one ``log``
call per sample. A ``(N, k)`` array becomes *one* entity whose rows hold ``k``
scalar components; optional ``names`` are logged as static
``rr.SeriesLines`` so that the viewer legend shows them.

Reading back
------------
:func:`read_summary` lists the entities of an ``.rrd`` file with their row
counts, :func:`read_scalars` returns the scalars of one entity and
:func:`read_blueprint_views` lists the views of the stored default blueprint.
They only need ``rerun.chunk`` and ``pyarrow``.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

__all__ = [
    "ITERATION",
    "TIME",
    "Recording",
    "read_blueprint_views",
    "read_scalars",
    "read_summary",
]

#: Name of the duration timeline (seconds).
TIME = "time"
#: Name of the sequence timeline (integer iterations).
ITERATION = "iteration"

_SCALARS_COLUMN = "Scalars:scalars"


class Recording:
    """A Rerun recording stream writing to an ``.rrd`` file and/or a viewer.

    Parameters
    ----------
    application_id : str
        Rerun application id; the viewer groups recordings and blueprints
        by it.
    path : str or os.PathLike, optional
        If given, everything logged (data and blueprint) is written to this
        ``.rrd`` file. Parent directories are created.
    spawn : bool, default False
        Also try to spawn a Rerun viewer and stream to it. If that is not
        possible (no viewer executable, no display), a warning is emitted
        and the recording continues without the viewer.
    recording_id : str, optional
        Rerun recording id. A random one is chosen when omitted.
    port : int, default 9876
        Port of the spawned viewer (only used with ``spawn=True``).

    Notes
    -----
    Use it as a context manager, or call :meth:`close`, so that the file is
    flushed and its footer written::

        with Recording("study", path="out.rrd") as rec:
            rec.log_series("plant/y", t, y)

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 101)
    >>> with Recording("demo", path=tmp / "demo.rrd") as rec:  # doctest: +SKIP
    ...     rec.log_series("plant/q", t, np.c_[np.sin(t), np.cos(t)],
    ...                    names=["q1", "q2"])
    ...     rec.set_default_layout(time_series=["plant/q"])
    """

    def __init__(
        self,
        application_id: str,
        path: str | os.PathLike | None = None,
        spawn: bool = False,
        recording_id: str | None = None,
        *,
        port: int = 9876,
    ) -> None:
        self.application_id = application_id
        self.path = Path(path) if path is not None else None
        self.stream = rr.RecordingStream(
            application_id=application_id,
            recording_id=recording_id,
            make_default=False,
            make_thread_default=False,
        )
        self.viewer = False
        self._closed = False

        sinks: list[Any] = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if spawn and self._spawn_viewer(port):
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
            self.viewer = True
        # `connect_grpc`/`save` each *replace* the sink, so set all at once.
        if sinks:
            self.stream.set_sinks(*sinks)

    def _spawn_viewer(self, port: int) -> bool:
        """Start a viewer process; warn and return False on failure."""
        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            # The viewer would start, fail to open a window and we would
            # wait for it to bind its port for several seconds.
            warnings.warn(
                "Recording: no DISPLAY/WAYLAND_DISPLAY, not spawning the Rerun viewer",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
        try:
            rr.spawn(port=port, connect=False, recording=self.stream)
        except Exception as exc:  # missing executable, OS errors, ...
            first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            warnings.warn(
                f"Recording: could not spawn the Rerun viewer ({type(exc).__name__}: {first_line})",
                RuntimeWarning,
                stacklevel=3,
            )
            return False
        return True

    # ------------------------------------------------------------------ data

    def log_series(
        self,
        entity: str,
        t: Any,
        values: Any,
        names: Sequence[str] | None = None,
        timeline: str = TIME,
    ) -> None:
        """Send a whole series as columns.

        Parameters
        ----------
        entity : str
            Entity path, e.g. ``"plant/q"``.
        t : array_like, shape (N,)
            Index values. On the ``time`` timeline (or any non-integer
            array) they are seconds of a duration timeline; on the
            ``iteration`` timeline (or for an integer array) they are
            integer sequence numbers.
        values : array_like, shape (N,) or (N, k)
            Samples. ``(N, k)`` is logged as one entity with ``k`` scalar
            components. NaN is allowed (shown as a gap); infinities are not.
        names : sequence of str, optional
            One name per component, logged as static ``rr.SeriesLines``
            so that the legend shows them.
        timeline : str, default ``"time"``
            Timeline name.

        Raises
        ------
        ValueError
            If ``t`` is not 1-D and finite, ``values`` is not numeric 1-D/2-D
            with the same length as ``t``, contains infinities, or ``names``
            does not have one entry per component.
        """
        t_arr = _as_float_array(t, "t")
        if t_arr.ndim != 1:
            raise ValueError(f"t must be 1-D, got shape {t_arr.shape}")
        if not np.all(np.isfinite(t_arr)):
            raise ValueError("t must contain only finite values")
        v_arr = _as_float_array(values, "values")
        if v_arr.ndim not in (1, 2):
            raise ValueError(f"values must be 1-D or 2-D, got shape {v_arr.shape}")
        if v_arr.shape[0] != t_arr.shape[0]:
            raise ValueError(
                f"values has {v_arr.shape[0]} rows but t has {t_arr.shape[0]} samples"
            )
        if np.any(np.isinf(v_arr)):
            raise ValueError("values must be finite or NaN, got infinities")
        n_comp = 1 if v_arr.ndim == 1 else v_arr.shape[1]
        if names is not None:
            names = [str(n) for n in ([names] if isinstance(names, str) else names)]
            if len(names) != n_comp:
                raise ValueError(
                    f"names has {len(names)} entries but values has {n_comp} components"
                )

        index = _time_column(timeline, t, t_arr)
        if names is not None:
            self.stream.log(entity, rr.SeriesLines(names=names), static=True)
        self.stream.send_columns(
            entity,
            indexes=[index],
            columns=rr.Scalars.columns(scalars=v_arr),
        )

    def log_iteration(self, entity: str, iteration: int, value: Any) -> None:
        """Log one scalar (or vector) at an integer on the ``iteration`` timeline.

        Parameters
        ----------
        entity : str
            Entity path, e.g. ``"tuning/cost"``.
        iteration : int
            Iteration number.
        value : float or array_like, shape (k,)
            Scalar, or ``k`` components of one row.

        Raises
        ------
        ValueError
            If ``iteration`` is not an integer or ``value`` is not a finite
            (or NaN) scalar/1-D array.
        """
        if isinstance(iteration, bool) or not float(iteration).is_integer():
            raise ValueError(f"iteration must be an integer, got {iteration!r}")
        v_arr = _as_float_array(value, "value")
        if v_arr.ndim > 1:
            raise ValueError(f"value must be a scalar or 1-D, got shape {v_arr.shape}")
        if np.any(np.isinf(v_arr)):
            raise ValueError("value must be finite or NaN, got infinities")
        # One-row column send: no per-thread time state, no extra log_time.
        self.stream.send_columns(
            entity,
            indexes=[rr.TimeColumn(ITERATION, sequence=[int(iteration)])],
            columns=rr.Scalars.columns(scalars=v_arr.reshape(1, -1)),
        )

    def log_text(self, entity: str, text: str) -> None:
        """Log a static markdown document (e.g. a study's ``table.md``).

        Parameters
        ----------
        entity : str
            Entity path, e.g. ``"study/table"``.
        text : str
            Markdown text.
        """
        self.stream.log(
            entity,
            rr.TextDocument(str(text), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )

    # ------------------------------------------------------------- blueprint

    def send_blueprint(self, blueprint: rrb.Blueprint | rrb.BlueprintPart | Iterable[Any]) -> None:
        """Send a blueprint as this application's default (and active) layout.

        Parameters
        ----------
        blueprint : rrb.Blueprint, blueprint part, or iterable of views
            A full blueprint, a single container/view, or views which are
            stacked in a ``rrb.Vertical``. It goes to every sink, so it is
            stored in the ``.rrd`` file too.
        """
        if not isinstance(blueprint, rrb.Blueprint):
            if isinstance(blueprint, Iterable):
                blueprint = rrb.Vertical(*blueprint)
            blueprint = rrb.Blueprint(blueprint)
        self.stream.send_blueprint(blueprint, make_active=True, make_default=True)

    def set_default_layout(
        self,
        time_series: Sequence[str] = (),
        iteration_series: Sequence[str] = (),
        text: Sequence[str] = (),
    ) -> rrb.Blueprint:
        """Build and send a default layout: one view per entity.

        The layout is a vertical stack of up to three grids: time series
        plots, iteration plots, and markdown documents (empty groups are
        left out). The time panel starts on ``time`` if there are time
        series, otherwise on ``iteration``.

        Parameters
        ----------
        time_series : sequence of str
            Entities logged on the ``time`` timeline.
        iteration_series : sequence of str
            Entities logged on the ``iteration`` timeline.
        text : sequence of str
            Entities holding a ``TextDocument``.

        Returns
        -------
        rrb.Blueprint
            The blueprint that was sent.
        """
        groups = []
        if time_series:
            groups.append(
                rrb.Grid(*[rrb.TimeSeriesView(origin=e, name=e) for e in time_series], name=TIME)
            )
        if iteration_series:
            groups.append(
                rrb.Grid(
                    *[rrb.TimeSeriesView(origin=e, name=e) for e in iteration_series],
                    name=ITERATION,
                )
            )
        if text:
            groups.append(rrb.Grid(*[rrb.TextDocumentView(origin=e, name=e) for e in text]))
        if not groups:
            raise ValueError("set_default_layout needs at least one entity")
        timeline = TIME if time_series else (ITERATION if iteration_series else None)
        parts: list[Any] = [rrb.Vertical(*groups)]
        if timeline is not None:
            parts.append(rrb.TimePanel(timeline=timeline))
        blueprint = rrb.Blueprint(*parts)
        self.send_blueprint(blueprint)
        return blueprint

    # -------------------------------------------------------------- lifetime

    def close(self) -> None:
        """Flush all data and close the sinks; the ``.rrd`` file is complete after this.

        Calling it more than once is harmless.
        """
        if self._closed:
            return
        self._closed = True
        try:
            self.stream.flush()  # blocking
        except RuntimeError as exc:
            # An unreachable viewer makes flush fail; the file sink is still written.
            warnings.warn(f"Recording: flush failed ({exc})", RuntimeWarning, stacklevel=2)
        # Dropping the sinks writes the .rrd footer (needed by RrdReader.store()).
        self.stream.disconnect()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"Recording(application_id={self.application_id!r}, path={self.path!r}, "
            f"viewer={self.viewer}, closed={self._closed})"
        )


# ---------------------------------------------------------------- helpers


def _as_float_array(x: Any, name: str) -> np.ndarray:
    """Convert to a float64 array, or raise ValueError naming the argument."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric ({exc})") from None
    return arr


def _time_column(timeline: str, t_raw: Any, t: np.ndarray) -> rr.TimeColumn:
    """Duration column (seconds) or sequence column (integers) for ``timeline``."""
    is_int = np.issubdtype(np.asarray(t_raw).dtype, np.integer)
    if timeline == ITERATION or (is_int and timeline != TIME):
        if not np.all(t == np.round(t)):
            raise ValueError(f"t must hold integers on the {timeline!r} timeline")
        return rr.TimeColumn(timeline, sequence=t.astype(np.int64))
    return rr.TimeColumn(timeline, duration=t)


def _norm_entity(entity: str) -> str:
    """Entity path in the form stored in chunks (leading slash)."""
    return "/" + str(entity).strip("/")


def _chunks(path: str | os.PathLike, blueprint: bool = False) -> Iterable[Any]:
    """Chunks of the first recording (or blueprint) store of an ``.rrd`` file."""
    reader = rr.chunk.RrdReader(str(path))
    if blueprint:
        entries = reader.blueprints()
        if not entries:
            return []
        return reader.store(store=entries[0]).stream()
    return reader.store().stream()


def read_summary(path: str | os.PathLike) -> dict[str, int]:
    """Entities of an ``.rrd`` file and their number of rows.

    Parameters
    ----------
    path : str or os.PathLike
        ``.rrd`` file written by :class:`Recording` (with footer, i.e.
        after :meth:`Recording.close`).

    Returns
    -------
    dict of str to int
        Entity path (with leading ``/``, e.g. ``"/plant/q"``) to number of
        rows. Rows on a timeline are counted; static rows (``SeriesLines``
        styling, ...) are only counted for entities that have no temporal
        data (e.g. text documents). Rerun's internal ``/__properties``
        entities are left out.
    """
    temporal: dict[str, int] = {}
    static: dict[str, int] = {}
    for chunk in _chunks(path):
        entity = chunk.entity_path
        if entity.startswith("/__"):
            continue
        target = static if chunk.is_static else temporal
        target[entity] = target.get(entity, 0) + chunk.num_rows
    return {e: temporal.get(e, static.get(e, 0)) for e in sorted(temporal.keys() | static.keys())}


def read_scalars(
    path: str | os.PathLike,
    entity: str,
    timeline: str | None = None,
    with_index: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Scalars of one entity, sorted along a timeline.

    Parameters
    ----------
    path : str or os.PathLike
        ``.rrd`` file.
    entity : str
        Entity path, with or without leading ``/``.
    timeline : str, optional
        Timeline to sort by; default ``"time"`` if the entity has it,
        otherwise ``"iteration"``.
    with_index : bool, default False
        Also return the index values (seconds for duration timelines,
        integers for sequence timelines).

    Returns
    -------
    values : ndarray, shape (N, k)
        One row per logged sample, ``k`` components.
    index : ndarray, shape (N,)
        Only if ``with_index``; returned first, as ``(index, values)``.

    Raises
    ------
    KeyError
        If the entity has no scalars on the timeline.
    """
    import pyarrow.compute as pc

    entity = _norm_entity(entity)
    batches = [
        c.to_record_batch()
        for c in _chunks(path)
        if c.entity_path == entity and not c.is_static
    ]
    batches = [b for b in batches if _SCALARS_COLUMN in b.schema.names]
    if timeline is None:
        present = {n for b in batches for n in b.schema.names}
        timeline = TIME if TIME in present else ITERATION
    batches = [b for b in batches if timeline in b.schema.names]
    if not batches:
        raise KeyError(f"no scalars for {entity!r} on timeline {timeline!r} in {path}")

    idx_parts, val_parts = [], []
    for b in batches:
        col = b.column(b.schema.get_field_index(_SCALARS_COLUMN))
        lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False)
        if len(set(lengths.tolist())) > 1:
            raise ValueError(f"{entity!r} has rows with different numbers of components")
        k = int(lengths[0]) if len(lengths) else 0
        val_parts.append(col.flatten().to_numpy(zero_copy_only=False).reshape(-1, k))
        idx = b.column(b.schema.get_field_index(timeline)).to_numpy(zero_copy_only=False)
        if np.issubdtype(idx.dtype, np.timedelta64):
            idx = idx.astype("timedelta64[ns]").astype(np.int64) / 1e9
        idx_parts.append(idx)
    index = np.concatenate(idx_parts)
    order = np.argsort(index, kind="stable")
    values = np.concatenate(val_parts)[order]
    return (index[order], values) if with_index else values


def read_blueprint_views(path: str | os.PathLike) -> list[tuple[str, str]]:
    """Views of the default blueprint stored in an ``.rrd`` file.

    Parameters
    ----------
    path : str or os.PathLike
        ``.rrd`` file.

    Returns
    -------
    list of (str, str)
        ``(view class, origin)`` pairs, e.g. ``("TimeSeries", "plant/q")``,
        sorted; empty if the file holds no blueprint.
    """
    views = []
    for chunk in _chunks(path, blueprint=True):
        data = chunk.to_record_batch().to_pydict()
        kinds = data.get("ViewBlueprint:class_identifier")
        origins = data.get("ViewBlueprint:space_origin")
        if kinds is None or origins is None:
            continue
        for kind, origin in zip(kinds, origins):
            if kind and origin:
                views.append((str(kind[0]), str(origin[0])))
    return sorted(views)
