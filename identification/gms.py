"""Identification of GMS friction from a force-velocity record by particle swarm (thesis 5.3, 5.6.1).

The cost is eq. 5.71, the mean squared difference between the measured velocity and the velocity of
the mass (5.1) under a candidate GMS model (5.2-5.4) driven by the same force. The swarm searches
``[C, F_S, F_C, log10 V_S, sigma_S, w_1..N, log10 k_1..N]`` with ``alpha_i = w_i / sum w``; each
iteration evaluates the whole swarm with one threaded CasADi map: over groups of particles through a
lane-parallel (SIMD) kernel of the hybrid rollout (:mod:`workbench.lanes`), or over single particles
through CasADi's compiled rollout where that kernel cannot be built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from identification.pso import PSOResult, PSOSettings, pso
from workbench.compile import evaluate
from workbench.errors import InputError, require_positive
from workbench.experiment import ExperimentData
from workbench.lanes import enabled as lanes_enabled
from workbench.lanes import lane_rollout_cost, lane_width, prebuild_rollout_costs
from workbench.plants.friction import GMSParameters, gms_mass_rollout, gms_mass_step
from workbench.plants.stribeck import StribeckParameters

MAX_BLOCKS = 10

THESIS_LOGS = (False, False, False, True, False)
"""Which of ``C, F_S, F_C, V_S, sigma_S`` the thesis' swarm searches as ``log10`` (only ``V_S``)."""

RECORD_LOGS = (True, True, True, True, False, True)
"""The record-derived region searches every parameter that spans decades as ``log10`` (all but ``sigma_S``),
and, the sixth flag, the static level as the ratio ``F_S / F_C`` (``theta_1 = log10(F_S / F_C) >= 0``), so that
every position has ``F_S >= F_C`` without clipping ``F_C`` to ``F_S``."""


def _ratio(logs) -> bool:
    return len(logs) > 5 and bool(logs[5])


def search_bounds(n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Box of the thesis' swarm: ``[C, F_S, F_C, log10 V_S, sigma_S, w_1..N, log10 k_1..N]``.

    ``C`` in 1..100 N/s (thesis 24), ``F_S`` 0.5..2 N, ``F_C`` 0.05..0.6 N, ``V_S`` 3e-5..1e-2 m/s,
    ``sigma_S`` 0.3..2, block weights 0.05..1 (normalised to ``alpha``, eq. 5.4 needs
    ``sum alpha_i = 1``), ``k_i`` 1e3..3e4 N/m: a box around the thesis' orders of magnitude
    (:data:`THESIS_REGION`; records of other machines need :func:`search_region_from_record`).
    """
    lower = [1.0, 0.5, 0.05, -4.5, 0.3] + [0.05] * n_blocks + [3.0] * n_blocks
    upper = [100.0, 2.0, 0.6, -2.0, 2.0] + [1.0] * n_blocks + [4.5] * n_blocks
    return np.array(lower), np.array(upper)


REGION_NAMES = ("C", "F_S", "F_C", "V_S", "sigma_S", "k")
"""Parameters with a search range in the thesis' box (``k`` bounds every block's stiffness)."""

RATIO_NAMES = ("C", "F_S/F_C", "F_C", "V_S", "sigma_S", "k")
"""Parameters with a search range in a record-derived region; ``--bounds`` takes these names."""

REGION_UNITS = {"C": "N/s", "F_S": "N", "F_S/F_C": "-", "F_C": "N", "V_S": "m/s", "sigma_S": "-", "k": "N/m"}

PHYSICAL_RANGE = {"C": (0.0, math.inf), "F_S": (0.0, math.inf), "F_S/F_C": (1.0, math.inf), "F_C": (0.0, math.inf),
                  "V_S": (0.0, math.inf), "sigma_S": (0.0, 10.0), "k": (0.0, math.inf)}
"""Open lower and closed upper limits a bound must respect (every parameter positive; the Stribeck
exponent at most 10, beyond which ``s(v)`` is a step)."""

WEIGHT_RANGE = (0.05, 1.0)
"""Range of the block weights ``w_i`` (``alpha_i = w_i / sum w``): any share from about 1/20 of the others up."""

EDGE_FRACTION = 0.005
"""An estimate within this fraction of a range's width (in search coordinates) of a bound is "at the edge"."""


@dataclass(frozen=True)
class SearchRegion:
    """Where the swarm and the NLP look for the GMS parameters, and in which coordinates.

    Attributes
    ----------
    bounds : dict
        ``name -> (low, high)`` in physical units for :data:`REGION_NAMES` (``k`` for every block).
    logs : tuple of bool
        Which of ``C, F_S, F_C, V_S, sigma_S`` are searched as ``log10`` (``k`` always is).
    unit : bool
        The swarm searches the unit cube, mapped affinely to the coordinate box (True), or the
        coordinate box itself (the thesis' swarm, kept so that its studies reproduce bit for bit; a
        particle swarm is invariant under per-coordinate affine maps up to rounding).
    rules : dict
        ``name -> how the range was obtained``, in words.
    """

    bounds: dict
    logs: tuple = RECORD_LOGS
    unit: bool = True
    rules: dict = field(default_factory=dict, compare=False)

    def __post_init__(self):
        missing = [n for n in self.names if n not in self.bounds]
        if missing:
            raise InputError(f"bounds: missing range(s) for {', '.join(missing)}")
        for name in self.names:
            check_bound(name, *self.bounds[name])

    @property
    def names(self) -> tuple:
        """The ranged parameters: :data:`RATIO_NAMES` when ``F_S`` is searched as ``F_S / F_C``, else :data:`REGION_NAMES`."""
        return RATIO_NAMES if _ratio(self.logs) else REGION_NAMES

    def box(self, n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` of ``[c_C, c_F_S, c_F_C, c_V_S, c_sigma_S, w_1..N, log10 k_1..N]``, ``c = log10`` where logged."""
        lower, upper = [], []
        for name, logged in zip(self.names[:5], self.logs):
            low, high = self.bounds[name]
            lower.append(math.log10(low) if logged else low)
            upper.append(math.log10(high) if logged else high)
        k_low, k_high = (math.log10(x) for x in self.bounds["k"])
        lower += [WEIGHT_RANGE[0]] * n_blocks + [k_low] * n_blocks
        upper += [WEIGHT_RANGE[1]] * n_blocks + [k_high] * n_blocks
        return np.array(lower), np.array(upper)

    def to_params(self, theta, n_blocks: int) -> GMSParameters:
        """The model at coordinates ``theta`` (:func:`to_params` with this region's ``logs``)."""
        return to_params(theta, n_blocks, self.logs)

    def theta_of(self, params: GMSParameters) -> np.ndarray:
        """Coordinates of ``params`` (inverse of :meth:`to_params` up to the scale of ``w``, taken as ``alpha``)."""
        st = params.stribeck
        head = [params.C, st.F_S / st.F_C if _ratio(self.logs) else st.F_S, st.F_C, st.V_S, st.sigma_S]
        head = [math.log10(x) if logged else x for x, logged in zip(head, self.logs)]
        return np.concatenate([head, params.alpha, np.log10(params.k)])

    def edges(self, theta, n_blocks: int) -> list[str]:
        """Names of the parameters within :data:`EDGE_FRACTION` of a bound, with the bound ("F_C at its upper bound")."""
        lower, upper = self.box(n_blocks)
        theta = np.asarray(theta, dtype=float)
        z = (theta - lower) / (upper - lower)
        names = list(self.names[:5]) + [None] * n_blocks + [f"k_{i + 1}" for i in range(n_blocks)]
        order = np.argsort(-theta[5 + n_blocks:])  # blocks are reported by decreasing k
        rank = {int(j): i for i, j in enumerate(order)}
        found = []
        for j, name in enumerate(names):
            if name is None:
                continue
            if name.startswith("k_"):
                name = f"k_{rank[j - 5 - n_blocks] + 1}"
            if name == "F_S/F_C" and self.bounds[name][0] == PHYSICAL_RANGE[name][0]:
                pass  # F_S = F_C is the physical limit (no Stribeck effect), not a limit of the search
            elif z[j] <= EDGE_FRACTION:
                found.append(f"{name} at its lower bound")
            elif z[j] >= 1 - EDGE_FRACTION:
                found.append(f"{name} at its upper bound")
        return found

    def with_bounds(self, overrides: dict) -> "SearchRegion":
        """This region with the ranges in ``overrides`` (``name -> (low, high)``) replaced."""
        bounds, rules = dict(self.bounds), dict(self.rules)
        for name, (low, high) in overrides.items():
            if name not in self.names:
                raise InputError(f"--bounds: unknown parameter {name!r}; expected one of {', '.join(self.names)}")
            bounds[name] = check_bound(name, low, high)
            rules[name] = "given by --bounds"
        if not _ratio(self.logs):
            bounds = _static_above_coulomb(bounds, rules)
        return SearchRegion(bounds=bounds, logs=self.logs, unit=self.unit, rules=rules)

    def to_json(self) -> dict:
        """Ranges, coordinates and rules by name."""
        logged = dict(zip(self.names[:5], self.logs), k=True)
        return {name: {"low": float(self.bounds[name][0]), "high": float(self.bounds[name][1]),
                       "unit": REGION_UNITS[name], "log10": bool(logged[name]), "rule": self.rules.get(name, "")}
                for name in self.names}


def _static_above_coulomb(bounds: dict, rules: dict) -> dict:
    """``F_S >= F_C`` (eq. 5.5): an ``F_S`` range reaching below ``F_C``'s is raised to it (else the model's
    ``F_C = min(F_C, F_S)`` would leave ``F_C``'s range)."""
    (s_low, s_high), (c_low, _) = bounds["F_S"], bounds["F_C"]
    if s_low < c_low:
        if s_high <= c_low:
            raise InputError(f"--bounds F_S: the static level F_S must reach above the lowest F_C ({c_low:g} N), "
                             f"got F_S up to {s_high:g} N")
        bounds = dict(bounds, F_S=(c_low, s_high))
        rules["F_S"] = (rules.get("F_S", "") + "; lower end raised to F_C's (F_S >= F_C)").lstrip("; ")
    return bounds


def check_bound(name: str, low, high) -> tuple[float, float]:
    """``(low, high)`` as floats, or an :class:`InputError` naming ``name`` (non-number, ``low >= high``,
    outside :data:`PHYSICAL_RANGE`)."""
    try:
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise InputError(f"--bounds {name}: expected numbers LO:HI, got {low!r}:{high!r}") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise InputError(f"--bounds {name}: LO and HI must be finite numbers, got {low!r}:{high!r}")
    if not low < high:
        raise InputError(f"--bounds {name}: LO must be below HI, got {low!r}:{high!r}")
    floor, ceiling = PHYSICAL_RANGE[name]
    if not ((low >= floor if name == "F_S/F_C" else low > floor) and high <= ceiling):
        raise InputError(f"--bounds {name}: outside the physical range ({floor:g}, {ceiling:g}] "
                         f"{REGION_UNITS[name]}, got {low!r}:{high!r}")
    return low, high


def parse_bounds(text: str) -> dict:
    """``"F_C=1:50,k=1e3:1e8"`` -> ``{"F_C": (1.0, 50.0), "k": (1e3, 1e8)}``, errors naming ``--bounds``."""
    overrides = {}
    for part in str(text).split(","):
        name, sep, rest = part.strip().partition("=")
        low, colon, high = rest.partition(":")
        if not sep or not colon:
            raise InputError(f"--bounds: expected NAME=LO:HI[,NAME=LO:HI...], got {part.strip()!r}")
        name = name.strip()
        if name not in RATIO_NAMES:
            raise InputError(f"--bounds: unknown parameter {name!r}; expected one of {', '.join(RATIO_NAMES)}")
        if name in overrides:
            raise InputError(f"--bounds: {name} given twice")
        overrides[name] = check_bound(name, low.strip(), high.strip())
    return overrides


THESIS_REGION = SearchRegion(
    bounds={"C": (1.0, 100.0), "F_S": (0.5, 2.0), "F_C": (0.05, 0.6), "V_S": (10 ** -4.5, 10 ** -2.0),
            "sigma_S": (0.3, 2.0), "k": (1e3, 10 ** 4.5)},
    logs=THESIS_LOGS, unit=False, rules={name: "the thesis' box (search_bounds)" for name in REGION_NAMES})
"""The thesis' box (:func:`search_bounds`) in the thesis' coordinates: the studies' swarm."""


def velocity_noise_std(v) -> float:
    """Standard deviation (m/s) of the white measurement noise on ``v``, estimated from the record itself.

    Rule: the third differences ``d_k = v_{k+1} - 3 v_k + 3 v_{k-1} - v_{k-2}`` of white noise have the
    variance ``20 sigma^2``, and remove a smooth velocity up to its second derivative; the estimate is
    ``1.4826 MAD(d) / sqrt(20)`` (the median absolute deviation, so that the few samples at kinks of the
    velocity, at break-away and sticking, do not count). Biased upwards where the velocity has content
    near the Nyquist frequency (a stick oscillation sampled coarsely).
    """
    v = np.asarray(v, dtype=float).ravel()
    if v.size < 8:
        return 0.0
    d = np.diff(v, 3)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(20.0))


def sliding_friction_level(u, v, Ts: float, mass: float, threshold: float) -> float:
    """Median over the slides of their mean friction (N): 0 if there is no slide of 10 samples.

    A slide is a run of samples with ``|v| > threshold`` and one sign; over it, eq. 5.1 integrated
    gives the mean friction ``(Ts sum u - m (v_end - v_start)) / (Ts L) sgn(v)`` (the velocity's noise
    enters once, not differentiated).
    """
    levels = [row[0] for row in slide_windows(u, v, Ts, mass, threshold, parts=1, min_samples=10)]
    return float(np.median(levels)) if levels else 0.0


STAGED_PARTS = 6
"""Windows per slide in :func:`staged_stribeck` (a slide's start, acceleration, top speed and braking apart)."""

SEED_FRACTION = 0.2
"""Share of the first swarm's particles started at the staged Stribeck levels (:func:`identify_gms`)."""


@dataclass(frozen=True)
class StagedLevels:
    """The Stribeck levels (eq. 5.5) fitted to the slides of a record, before any block dynamics.

    Attributes
    ----------
    stribeck : StribeckParameters
        ``F_S, F_C, V_S, sigma_S`` of the weighted least-squares fit.
    relative_std : dict
        Name -> relative standard deviation from the fit's Gauss-Newton covariance (``inf`` if singular).
    chi2_per_window : float
        Weighted residual sum of squares per window; about 1 when the quasi-static model
        ``F = s(|v|)`` holds over the slides, larger where the blocks' lag or presliding shows.
    windows : int
        Number of windows fitted.
    consistent : bool
        The chi-square test of the weighted residuals passes at ``alpha`` (the quasi-static model is not
        contradicted by the record).
    """

    stribeck: StribeckParameters
    relative_std: dict
    chi2_per_window: float
    windows: int
    consistent: bool

    def to_json(self) -> dict:
        st = self.stribeck
        return {"F_S": st.F_S, "F_C": st.F_C, "V_S": st.V_S, "sigma_S": st.sigma_S,
                "relative_std": {n: (s if math.isfinite(s) else None) for n, s in self.relative_std.items()},
                "chi2_per_window": self.chi2_per_window, "windows": self.windows, "consistent": self.consistent}


def slide_windows(u, v, Ts: float, mass: float, threshold: float, parts: int = STAGED_PARTS, min_samples: int = 12):
    """Mean friction over windows of the slides (eq. 5.1 integrated), with the velocities inside.

    A slide is a run of ``|v| > threshold`` of one sign, at least ``min_samples`` long, cut into
    ``parts`` windows ``[k0, k1]``. Over a window, eq. 5.1 with the force held over each sample gives
    the mean friction ``y = (Ts sum_{k0 <= k < k1} u_k - m (v_k1 - v_k0)) sgn(v) / (Ts (k1 - k0))``;
    the measurement noise enters only through the two end velocities.

    Returns
    -------
    list of (y, speeds, weights, scale)
        ``speeds = |v_k0..k1|`` with trapezoidal ``weights`` (the window's mean of ``s(|v|)`` is
        ``weights @ s(speeds)``), and ``scale = m sqrt(2) / (Ts (k1 - k0))`` (``y``'s noise std per unit
        velocity noise).
    """
    u, v = np.asarray(u, dtype=float), np.asarray(v, dtype=float)
    sign = np.sign(v) * (np.abs(v) > threshold)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], sign, [0]])) != 0)
    rows = []
    for start, stop in zip(edges[:-1], edges[1:]):
        if sign[start] == 0 or stop - start < min_samples:
            continue
        cuts = np.unique(np.linspace(start, stop - 1, parts + 1).round().astype(int))
        for k0, k1 in zip(cuts[:-1], cuts[1:]):
            if k1 - k0 < 2:
                continue
            y = (Ts * float(np.sum(u[k0:k1])) - mass * (v[k1] - v[k0])) * sign[start] / (Ts * (k1 - k0))
            weights = np.ones(k1 - k0 + 1)
            weights[[0, -1]] = 0.5
            rows.append((y, np.abs(v[k0:k1 + 1]), weights / weights.sum(), mass * math.sqrt(2.0) / (Ts * (k1 - k0))))
    return rows


def staged_stribeck(data: ExperimentData, mass: float, alpha: float = 0.01) -> StagedLevels | None:
    """Stage 1 of a staged identification: the Stribeck curve (eq. 5.5) from the slides of the record.

    While the mass slides with every block slipping and the lag ``s / C`` short, the friction is the
    Stribeck level ``s(|v|)`` (eq. 5.2-5.4 at steady slip), so the window means of
    :func:`slide_windows` (threshold ``max(0.02 v_max, 5 sigma_v)``, ``sigma_v`` from
    :func:`velocity_noise_std`) give ``F_S, F_C, V_S, sigma_S`` by weighted least squares (weights the
    inverse noise std of each window's mean), in ``log F_C, log(F_S / F_C) >= 0, log V_S`` and
    ``sigma_S`` within the ranges of :func:`search_region_from_record`, solved by IPOPT with CasADi's
    exact derivatives from six starts. Used to seed the swarm (:func:`identify_gms`), never as the result.

    Returns
    -------
    StagedLevels or None
        None when the record has fewer than 8 windows or no positive mean friction.
    """
    mass = require_positive("mass", mass, "kg")
    v, u, Ts = np.asarray(data.y, dtype=float), np.asarray(data.u, dtype=float), float(data.Ts)
    v_max = float(np.max(np.abs(v)))
    sigma = velocity_noise_std(v)
    if not (v_max > 0 and sigma > 0):
        return None
    rows = slide_windows(u, v, Ts, mass, max(0.02 * v_max, 5 * sigma))
    level = float(np.median([r[0] for r in rows])) if rows else 0.0
    if len(rows) < 8 or not level > 0:
        return None
    theta = ca.SX.sym("theta", 4)  # log F_C, log(F_S / F_C), log V_S, sigma_S
    F_C, F_S = ca.exp(theta[0]), ca.exp(theta[0] + theta[1])
    residuals = []
    for y, speeds, weights, scale in rows:
        s = F_C + (F_S - F_C) * ca.exp(-ca.exp(theta[3] * (ca.DM(np.log(np.maximum(speeds, 1e-300))) - theta[2])))
        residuals.append((y - ca.dot(ca.DM(weights), s)) / (scale * sigma))
    r = ca.vertcat(*residuals)
    solver = ca.nlpsol("staged_stribeck", "ipopt", {"x": theta, "f": 0.5 * ca.sumsqr(r)},
                       {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": 200})
    lower = [math.log(level / 30), 0.0, math.log(1e-4 * v_max), 0.3]
    upper = [math.log(10 * level), math.log(10.0), math.log(3 * v_max), 3.0]
    best = None
    for v_start in (0.03, 0.3, 1.0):
        for ratio in (1.2, 2.0):
            x0 = [math.log(level), math.log(ratio), math.log(v_start * v_max), 1.0]
            solution = solver(x0=x0, lbx=lower, ubx=upper)
            cost = float(solution["f"])
            if math.isfinite(cost) and (best is None or cost < best[0]):
                best = (cost, np.asarray(solution["x"], dtype=float).ravel())
    if best is None:
        return None
    cost, x = best
    x[1] = max(x[1], 0.0)  # F_S >= F_C exactly (IPOPT holds its bound up to a tolerance)
    J = np.asarray(ca.Function("staged_jacobian", [theta], [ca.jacobian(r, theta)])(x), dtype=float)
    try:
        cov = np.linalg.inv(J.T @ J)
        # relative std of F_C = exp(x0), F_S = exp(x0 + x1), V_S = exp(x2); sigma_S absolute / value
        grad = np.array([[1, 0, 0, 0], [1, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1 / x[3]]], dtype=float)
        std = np.sqrt(np.clip(np.diag(grad @ cov @ grad.T), 0, None))
    except np.linalg.LinAlgError:
        std = np.full(4, math.inf)
    std = np.where(np.isfinite(std), std, math.inf)
    dof = max(len(rows) - 4, 1)
    from scipy import stats

    levels = StribeckParameters(F_S=float(math.exp(x[0] + x[1])), F_C=float(math.exp(x[0])), V_S=float(math.exp(x[2])),
                                sigma_S=float(x[3]))
    return StagedLevels(stribeck=levels, relative_std=dict(zip(("F_C", "F_S", "V_S", "sigma_S"), map(float, std))),
                        chi2_per_window=2 * cost / len(rows), windows=len(rows),
                        consistent=bool(stats.chi2.sf(2 * cost, dof) >= alpha))


def search_region_from_record(data: ExperimentData, mass: float, substeps: int = 10) -> SearchRegion:
    """The search region of a force-velocity record, from the record itself (scale-free).

    Rules (``v_max = max |v|``, ``T`` the record's duration, ``Ts`` its sampling interval):

    * friction level ``F_slide``: the median over the slides (runs of ``|v| > max(0.2 v_max,
      5 sigma_v)`` of one sign, ``sigma_v`` from :func:`velocity_noise_std`) of their mean friction
      (:func:`sliding_friction_level`); if it is not positive, half of ``max |u|``;
    * ``F_C`` in ``[F_slide / 30, 10 F_slide]`` (sliding friction is about ``F_C`` in steady sliding
      past ``V_S``; a lag keeps it above, presliding of soft blocks below);
    * ``F_S / F_C`` in ``[1, 10]``, searched as ``log10(F_S / F_C)`` (so ``F_S >= F_C`` everywhere;
      at 1 the Stribeck effect vanishes, a physical limit that is not reported as an edge);
    * ``V_S`` in ``[1e-4 v_max, 3 v_max]``: the Stribeck drop lies within the velocities seen, or
      below them (a record that must travel far to break soft blocks away may be fast beside ``V_S``);
    * ``C`` in ``[F_slide / (1000 T), 100 F_slide / Ts]``: a friction lag ``s / C`` between a hundredth of a
      sample and a thousand record lengths;
    * ``k`` in ``[min(m (4 pi / T)^2, F_slide / (100 X)), m (0.5 / h)^2]``, ``h = Ts / substeps``,
      ``X = Ts sum |v|`` the record's travel: from the softer of a stick oscillation ``sqrt(k / m)``
      with two periods in the record and a block that holds a hundredth of the sliding friction over
      the whole travel, up to a stick oscillation of ``0.5 / h`` rad/s (the estimator's symplectic
      Euler stays accurate, ``h omega <= 0.5``);
    * ``sigma_S`` in ``[0.3, 3]``.

    ``C, F_S / F_C, F_C, V_S`` and ``k`` are searched as ``log10`` (:data:`RECORD_LOGS`), the swarm in the
    unit cube. Every range can be overridden (:meth:`SearchRegion.with_bounds`, ``--bounds``).
    """
    mass = require_positive("mass", mass, "kg")
    validate_friction_record(data)
    v, u, Ts = np.asarray(data.y, dtype=float), np.asarray(data.u, dtype=float), float(data.Ts)
    v_max, u_max = float(np.max(np.abs(v))), float(np.max(np.abs(u)))
    duration = Ts * v.size
    travel = max(Ts * float(np.sum(np.abs(v))), 1e-300)
    noise = velocity_noise_std(v)
    level = sliding_friction_level(u, v, Ts, mass, max(0.2 * v_max, 5 * noise))
    level_rule = "median over the slides of the mean friction (integral of u - m dv) / duration"
    if not (level > 0 and math.isfinite(level)):
        level, level_rule = 0.5 * u_max, "half the largest force (no positive sliding friction found)"
    if u_max == 0:
        raise InputError("column u: the force is zero throughout, so the record cannot show friction")
    h = Ts / int(substeps)
    bounds = {"F_C": (level / 30, 10 * level), "F_S/F_C": (1.0, 10.0),
              "V_S": (1e-4 * v_max, 3 * v_max), "C": (level / (1000 * duration), 100 * level / Ts),
              "sigma_S": (0.3, 3.0), "k": (min(mass * (4 * math.pi / duration) ** 2, 0.01 * level / travel),
                                          mass * (0.5 / h) ** 2)}
    rules = {"F_C": f"F_slide / 30 .. 10 F_slide, F_slide = {level:.4g} N ({level_rule})",
             "F_S/F_C": "1 .. 10 (the static level above the Coulomb level; 1 is no Stribeck effect)",
             "V_S": f"1e-4 v_max .. 3 v_max, v_max = {v_max:.4g} m/s",
             "C": f"lag s/C between Ts/100 and 1000 T: F_slide / (1000 T) .. 100 F_slide / Ts (T = {duration:.4g} s)",
             "sigma_S": "0.3 .. 3",
             "k": "from the softer of two stick-oscillation periods per record and a block holding F_slide / 100 over "
                  f"the record's travel ({travel:.3g} m), to a stick oscillation sqrt(k/m) of 0.5 / h (h = Ts / substeps)"}
    return SearchRegion(bounds=bounds, logs=RECORD_LOGS, unit=True, rules=rules)


def to_params(theta, n_blocks: int, logs: tuple = THESIS_LOGS) -> GMSParameters:
    """The GMS parameters of a swarm position (alpha normalised, blocks ordered by decreasing k).

    ``logs`` flags which of ``C, F_S, F_C, V_S, sigma_S`` the position holds as ``log10`` (the
    thesis' coordinates by default: only ``V_S``); ``k`` is always ``log10``.
    """
    theta = np.asarray(theta, dtype=float)
    weights, log_k = theta[5:5 + n_blocks], theta[5 + n_blocks:]
    order = np.argsort(-log_k)
    C, F_S, F_C, V_S, sigma_S = (10 ** theta[i] if logs[i] else theta[i] for i in range(5))
    if _ratio(logs):
        F_S = F_C * F_S
    return GMSParameters(C=C, alpha=tuple(weights[order] / weights.sum()), k=tuple(10 ** log_k[order]),
                         stribeck=StribeckParameters(F_S=F_S, F_C=min(F_C, F_S), V_S=V_S, sigma_S=sigma_S))


def _to_p(theta: ca.SX, n_blocks: int, logs: tuple = THESIS_LOGS) -> ca.SX:
    """Swarm position -> GMS vector (``alpha_i = w_i / sum w``, ``F_C <= F_S``, logarithms undone)."""
    weights, log_k = theta[5:5 + n_blocks], theta[5 + n_blocks:]
    C, F_S, F_C, V_S, sigma_S = (10 ** theta[i] if logs[i] else theta[i] for i in range(5))
    if _ratio(logs):
        return ca.vertcat(C, F_C * F_S, F_C, V_S, sigma_S, weights / ca.sum1(weights), 10 ** log_k)
    return ca.vertcat(C, F_S, ca.fmin(F_C, F_S), V_S, sigma_S, weights / ca.sum1(weights), 10 ** log_k)


def _scalar_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int,
                       parallelization: str, logs: tuple = THESIS_LOGS) -> ca.Function:
    rollout = gms_mass_rollout(n_blocks, Ts, n, substeps)
    theta = ca.SX.sym("theta", 5 + 2 * n_blocks)
    mapping = ca.Function("to_p", [theta], [_to_p(theta, n_blocks, logs)])
    th = ca.MX.sym("theta", 5 + 2 * n_blocks)
    m = ca.MX.sym("m")
    u = ca.MX.sym("u", 1, n)
    v = ca.MX.sym("v", 1, n)
    _, y = rollout(ca.DM.zeros(2 + 2 * n_blocks), u, ca.vertcat(m, mapping(th)))
    one = ca.Function("gms_cost", [th, m, u, v], [ca.sumsqr(v - y[0, :]) / n])
    options = {"max_num_threads": 2} if parallelization == "thread" else {}
    return one.map(f"gms_swarm_cost_{parallelization}", parallelization, particles, [1, 2, 3], [], options)


def _lane_swarm_parts(n_blocks: int, Ts: float, substeps: int,
                      logs: tuple = THESIS_LOGS) -> tuple[ca.Function, ca.Function]:
    """``prepare`` and ``step`` of the lane kernel (:func:`workbench.lanes.lane_rollout_cost`) of eq. 5.71."""
    theta, m = ca.SX.sym("theta", 5 + 2 * n_blocks), ca.SX.sym("m")
    prepare = ca.Function("to_p", [theta, m], [ca.vertcat(m, _to_p(theta, n_blocks, logs))])
    step = gms_mass_step(n_blocks, Ts, substeps)
    x, p = ca.SX.sym("x", step.nnz_in(0)), ca.SX.sym("p", step.nnz_in(2))
    u, v, acc = ca.SX.sym("u"), ca.SX.sym("v"), ca.SX.sym("acc")
    x_next, y = step(x, u, p)
    cost_step = ca.Function("gms_cost_step", [x, p, u, v, acc], [x_next, acc + ca.sumsqr(v - y[0])])
    return prepare, cost_step


def _kernel_name(lanes: int, logs: tuple) -> str:
    return f"gms_swarm_lanes{lanes}" if tuple(logs) == THESIS_LOGS else f"gms_swarm_log_lanes{lanes}"


def lane_swarm_kernel(n_blocks: int, Ts: float, n: int, substeps: int, math_kind: str = "auto", lanes: int = 0,
                      logs: tuple = THESIS_LOGS):
    """The lane-parallel cost kernel (:func:`workbench.lanes.lane_rollout_cost`) of eq. 5.71, or ``(None, None)``.

    Per lane: ``p = [m, to_p(theta)]``, then :func:`~workbench.plants.friction.gms_mass_step` over
    the record with the squared velocity error accumulated, ``J = sum (v_k - v(t_k))^2 / n``: the
    instructions of the scalar path, evaluated ``lanes`` particles at a time.
    """
    if not lanes_enabled():
        return None, None
    lanes = lanes or 2 * lane_width()
    prepare, cost_step = _lane_swarm_parts(n_blocks, Ts, substeps, logs)
    return lane_rollout_cost(_kernel_name(lanes, logs), prepare, cost_step, n, lanes=lanes, math_kind=math_kind)


def prebuild_swarm_costs(block_counts, Ts: float, n: int, substeps: int, particles: int,
                         parallelization: str = "thread", logs: tuple = THESIS_LOGS) -> None:
    """Compile the lane kernels :func:`swarm_cost` needs for several block counts side by side (gcc takes
    1-3 s a kernel); without lane kernels here, nothing happens."""
    if not lanes_enabled():
        return
    width = lane_width()
    _, _, calls = share_plan(particles, parallelization, width)
    kernels = []
    for b in dict.fromkeys(block_counts):
        prepare, cost_step = _lane_swarm_parts(b, Ts, substeps, logs)
        for groups in sorted(set(calls)):
            lanes = groups * width
            kernels.append((_kernel_name(lanes, logs), prepare, cost_step, n, lanes))
    prebuild_rollout_costs(kernels)


def share_calls(share: int, width: int) -> list[int]:
    """Vector groups per kernel call for ``share`` particles: two per call (two dependency chains to
    overlap), three in one call when the count is odd; a group alone runs ~30 % slower per lane."""
    groups = -(-share // width)
    if groups <= 1:
        return [groups]
    calls = [2] * (groups // 2)
    if groups % 2:
        calls[-1] = 3
    return calls


def share_plan(particles: int, parallelization: str, width: int) -> tuple[int, int, list[int]]:
    """Threads, particles per thread (the share) and vector groups per kernel call of the share."""
    threads = 2 if parallelization == "thread" else 1
    share = -(-particles // threads)
    return threads, share, share_calls(share, width)


def _lane_swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int, parallelization: str,
                     width: int, logs: tuple = THESIS_LOGS) -> ca.Function | None:
    """The swarm split evenly over the threads, each share in calls of the lane kernel (see
    :func:`share_calls`), padded with copies of the share's last particle; None if a kernel fails."""
    dim = 5 + 2 * n_blocks
    threads, share, calls = share_plan(particles, parallelization, width)
    if len(set(calls)) > 1:
        prebuild_swarm_costs([n_blocks], Ts, n, substeps, particles, parallelization, logs)
    kernels = {}
    for groups in set(calls):
        kernels[groups], _ = lane_swarm_kernel(n_blocks, Ts, n, substeps, lanes=groups * width, logs=logs)
        if kernels[groups] is None:
            return None
    lanes = sum(calls) * width
    th = ca.MX.sym("theta", dim, particles)
    m, u, v = ca.MX.sym("m"), ca.MX.sym("u", 1, n), ca.MX.sym("v", 1, n)
    part_theta = ca.MX.sym("theta", dim, lanes)
    pieces, start = [], 0
    for groups in calls:
        pieces.append(kernels[groups](part_theta[:, start:start + groups * width], m, u, v))
        start += groups * width
    part = ca.Function("gms_swarm_share", [part_theta, m, u, v], [ca.horzcat(*pieces)])
    columns, first = [], []
    for t in range(threads):
        own = list(range(t * share, min((t + 1) * share, particles)))
        first += [t * lanes + j for j in range(len(own))]
        own = own or [particles - 1]
        columns += own + [own[-1]] * (lanes - len(own))
    spread = th[:, columns]
    if threads == 1:
        costs = part(spread, m, u, v)
    else:
        costs = part.map("gms_swarm_shares", "thread", threads, [1, 2, 3], [], {"max_num_threads": threads})(
            spread, m, u, v)
    return ca.Function(f"gms_swarm_cost_{parallelization}", [th, m, u, v], [costs[:, first]])


@lru_cache(maxsize=8)
def swarm_cost(n_blocks: int, Ts: float, n: int, substeps: int, particles: int,
               parallelization: str = "thread", implementation: str = "lanes", logs: tuple = THESIS_LOGS) -> ca.Function:
    """``(Theta (dim x particles), m, u (1 x N), v (1 x N)) -> (J (1 x particles))``: eq. 5.71 for the swarm.

    Parameters
    ----------
    n_blocks, Ts, n, substeps
        Block count, sampling interval (s), samples of the record, integration substeps per sample.
    particles : int
        Columns of ``Theta``.
    parallelization : {"thread", "serial"}
        Map over particles (or particle groups) on two threads, or on one.
    implementation : {"lanes", "scalar"}
        ``"lanes"`` (default): the lane-parallel kernel (:func:`lane_swarm_kernel`; the scalar
        path's instructions, ``exp``/``log`` from libmvec within 4 ulp), each thread's share of the
        particles in calls of two or three vector groups (8 or 12 particles with AVX2); where it
        cannot be built, ``"scalar"``: CasADi's generated C of the rollout
        (:func:`~workbench.plants.friction.gms_mass_rollout`) mapped over the particles. The two
        agree to rounding, which a stick/slip event can amplify (rarely, up to ~1e-4 relative).
    logs : tuple of bool
        Which of ``C, F_S, F_C, V_S, sigma_S`` the columns of ``Theta`` hold as ``log10``
        (:data:`THESIS_LOGS` or :data:`RECORD_LOGS`).
    """
    logs = tuple(bool(x) for x in logs)
    if implementation not in ("lanes", "scalar"):
        raise InputError(f"implementation: 'lanes' or 'scalar', got {implementation!r}")
    if parallelization not in ("thread", "serial"):
        raise InputError(f"parallelization: 'thread' or 'serial', got {parallelization!r}")
    if implementation == "lanes" and lanes_enabled():
        cost = _lane_swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization, lane_width(), logs)
        if cost is not None:
            return cost
    return _scalar_swarm_cost(n_blocks, Ts, n, substeps, particles, parallelization, logs)


STALL_WINDOW = 0.2
"""The swarm has *converged* when its best cost fell by less than :data:`STALL_TOLERANCE` (relative) over
the last ``STALL_WINDOW`` of its iterations (at least 5)."""

STALL_TOLERANCE = 1e-3


def swarm_converged(history) -> bool:
    """Whether a swarm's best cost stopped improving (:data:`STALL_WINDOW`, :data:`STALL_TOLERANCE`)."""
    history = np.asarray(history, dtype=float)
    window = max(5, int(round(STALL_WINDOW * (history.size - 1))))
    if history.size <= window or not np.isfinite(history[-1]):
        return False
    before = history[-1 - window]
    return bool(before - history[-1] <= STALL_TOLERANCE * abs(before))


@dataclass
class GMSFit:
    """A swarm's result for one block count.

    Attributes
    ----------
    blocks : int
        Number of elementary blocks.
    params : GMSParameters
        Best parameters found.
    cost : float
        Eq. 5.71 at ``params`` ((m/s)^2).
    swarm : PSOResult
        The swarm's record (best cost per iteration, evaluations); with zoom stages, the last
        stage's, and ``history`` the concatenation.
    x : ndarray
        ``params`` in the region's coordinates (:meth:`SearchRegion.box`).
    region : SearchRegion
        Where the swarm searched.
    history : ndarray
        Best cost after each iteration over every stage.
    """

    blocks: int
    params: GMSParameters
    cost: float
    swarm: PSOResult = field(repr=False)
    x: np.ndarray = field(default=None, repr=False)
    region: "SearchRegion" = field(default=None, repr=False)
    history: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        if self.x is None:
            self.x = np.asarray(self.swarm.x, dtype=float)
        if self.region is None:
            self.region = THESIS_REGION
        if self.history is None:
            self.history = np.asarray(self.swarm.history, dtype=float)

    @property
    def converged(self) -> bool:
        """The best cost stopped improving (:func:`swarm_converged`)."""
        return swarm_converged(self.history)

    def to_json(self) -> dict:
        """Parameters by name, cost and evaluations."""
        return {"blocks": self.blocks, "params": dict(zip(self.params.names(), self.params.vector().tolist())),
                "cost": self.cost, "converged": self.converged, "nfev": self.swarm.nfev,
                "cost_per_iteration": self.history.tolist()}


def validate_friction_record(data: ExperimentData) -> None:
    """Reject force-velocity records that cannot inform a friction model."""
    if np.max(np.abs(data.y)) == 0:
        raise InputError("column v: the velocity never leaves zero, so the record shows no sliding")
    if not (np.any(data.y > 0) and np.any(data.y < 0)):
        raise InputError("column v: the velocity never reverses, so the record shows no stick-slip transition")


def identify_gms(data: ExperimentData, mass: float, blocks, rng: np.random.Generator,
                 swarm: PSOSettings | None = None, substeps: int = 10, progress=None,
                 region: SearchRegion | None = None, zoom: int = 0, zoom_width: float = 0.1,
                 iteration_progress=None, stribeck_seed: StribeckParameters | None = None) -> dict[int, GMSFit]:
    """PSO identification of the GMS friction for each block count in ``blocks`` (thesis 5.6.1).

    Parameters
    ----------
    data : ExperimentData
        Force ``u`` (N) and measured velocity (``y``, m/s), uniformly sampled.
    mass : float
        The mass (kg), known.
    blocks : iterable of int
        Block counts to try (1..10).
    rng : numpy.random.Generator
        Source of the swarms' randomness.
    swarm : PSOSettings, optional
        The thesis' settings by default.
    substeps : int
        Integration substeps per sample of the rollout.
    progress : callable, optional
        ``progress(blocks, best_cost)`` after each block count.
    region : SearchRegion, optional
        The thesis' box (:data:`THESIS_REGION`) by default; :func:`search_region_from_record` for a
        record of another machine.
    zoom : int
        Further swarms after the first, each in the unit-cube box of half-width ``zoom_width``
        (per coordinate, clipped to the region) around the best position so far, started from it
        and uniform draws around it (0: the thesis' single swarm).
    iteration_progress : callable, optional
        ``iteration_progress(blocks, stage, iteration, best_cost)`` after every swarm iteration.
    stribeck_seed : StribeckParameters, optional
        Staged levels (:func:`staged_stribeck`): a share :data:`SEED_FRACTION` of the first swarm starts
        with ``F_S / F_C, F_C, V_S, sigma_S`` there (clipped to the region) and the block parameters and
        ``C`` uniform; the rest uniform. Only for a unit-cube region searching ``F_S / F_C``.

    Returns
    -------
    dict
        Block count -> :class:`GMSFit`.
    """
    mass = require_positive("mass", mass, "kg")
    blocks = list(blocks)
    bad = [b for b in blocks if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 1 <= b <= MAX_BLOCKS]
    if bad or not blocks:
        raise InputError(f"blocks must be integers in 1..{MAX_BLOCKS}, got {bad or blocks}")
    validate_friction_record(data)
    region = THESIS_REGION if region is None else region
    if not isinstance(region, SearchRegion):
        raise InputError(f"region: expected a SearchRegion, got {type(region).__name__}")
    if isinstance(zoom, bool) or not isinstance(zoom, (int, np.integer)) or zoom < 0:
        raise InputError(f"zoom must be an integer >= 0, got {zoom!r}")
    if not 0 < zoom_width <= 0.5:
        raise InputError(f"zoom_width must lie in (0, 0.5], got {zoom_width!r}")
    swarm = swarm or PSOSettings()
    if stribeck_seed is not None:
        if not (region.unit and _ratio(region.logs)):
            raise InputError("stribeck_seed: needs a record-derived region (unit cube, F_S searched as F_S / F_C)")
        if not isinstance(stribeck_seed, StribeckParameters):
            raise InputError(f"stribeck_seed: expected StribeckParameters, got {type(stribeck_seed).__name__}")
        seed_unit = _stribeck_unit(region, stribeck_seed)
    u, v = data.u[None, :], data.y[None, :]
    fits = {}
    prebuild_swarm_costs(blocks, float(data.Ts), data.n_samples, int(substeps), swarm.particles, logs=region.logs)
    for b in blocks:
        cost = swarm_cost(b, float(data.Ts), data.n_samples, int(substeps), swarm.particles, logs=region.logs)
        objective = lambda positions, cost=cost: evaluate(cost, positions.T, mass, u, v)[0].ravel()
        lower, upper = region.box(b)
        width = upper - lower
        stage_progress = None
        if iteration_progress:
            stage_progress = lambda r, J, b=b, stage=0: iteration_progress(b, stage, r, J)  # noqa: E731
        if region.unit:
            unit_objective = lambda z, objective=objective, lower=lower, width=width: objective(lower + z * width)
            dim = lower.size
            initial = None
            if stribeck_seed is not None:
                initial = rng.random((swarm.particles, dim))
                seeded = max(1, int(round(SEED_FRACTION * swarm.particles)))
                initial[:seeded, 1:5] = seed_unit
            result = pso(unit_objective, np.zeros(dim), np.ones(dim), rng, swarm, initial=initial,
                         progress=stage_progress)
            history = [result.history]
            for stage in range(1, zoom + 1):
                low = np.clip(result.x - zoom_width, 0.0, 1.0)
                high = np.clip(result.x + zoom_width, 0.0, 1.0)  # high > low: x in [0, 1], zoom_width > 0
                start = low + rng.random((swarm.particles, dim)) * (high - low)
                start[0] = result.x
                if iteration_progress:
                    stage_progress = lambda r, J, b=b, stage=stage: iteration_progress(b, stage, r, J)  # noqa: E731
                zoomed = pso(unit_objective, low, high, rng, swarm, initial=start, progress=stage_progress)
                history.append(zoomed.history[1:])
                if zoomed.fun <= result.fun:
                    result = zoomed
            theta = lower + result.x * width
            history = np.minimum.accumulate(np.concatenate(history))
        else:
            result = pso(objective, lower, upper, rng, swarm, progress=stage_progress)
            theta, history = result.x, result.history
        fits[b] = GMSFit(blocks=b, params=region.to_params(theta, b), cost=float(history[-1]), swarm=result,
                         x=np.asarray(theta, dtype=float), region=region, history=np.asarray(history))
        if progress:
            progress(b, fits[b].cost)
    return fits


def _stribeck_unit(region: SearchRegion, stribeck: StribeckParameters) -> np.ndarray:
    """Unit-cube coordinates 1..4 (``F_S / F_C, F_C, V_S, sigma_S``) of Stribeck levels in ``region``, clipped to
    [0.05, 0.95] (a seed on a range's edge would hold particles there)."""
    lower, upper = region.box(1)
    head = [stribeck.F_S / stribeck.F_C, stribeck.F_C, stribeck.V_S, stribeck.sigma_S]
    coords = np.array([math.log10(x) if logged else x for x, logged in zip(head, region.logs[1:5])])
    return np.clip((coords - lower[1:5]) / (upper[1:5] - lower[1:5]), 0.05, 0.95)


def chosen_block_count(fits: dict[int, GMSFit], tolerance: float = 0.05) -> int:
    """The smallest block count whose cost is within ``tolerance`` of the best one."""
    best = min(f.cost for f in fits.values())
    return min(b for b, f in fits.items() if f.cost <= (1 + tolerance) * best)
