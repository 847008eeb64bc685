"""Study ``gms-block-count``: can the number of GMS elementary blocks be chosen from the best cost (Fig. 5.9a)?

The thesis identifies GMS models with 1 to 6 blocks by a particle swarm and picks four from the best
cost after 50 iterations (5.6.1, Fig. 5.9a). That choice is only meaningful if the search reaches the
best cost each block count can reach: a model with too few blocks should stay clearly above the noise
floor (the cost eq. 5.71 of the true parameters on the same record) and a model with enough blocks
should come down to it. This study measures both, per block count and per search method, on the
informative stick-slip record of ``pso-vs-nlp`` (true model: the thesis' four blocks), and on the
thesis-like random-force record of ``gms-pso`` for comparison:

* ``PSO``: the thesis' swarm (50 x 50), :func:`identification.gms.identify_gms`;
* ``NLP``: the screened multi-start smoothed NLP with exact sensitivities
  (:func:`identification.gms_nlp.identify_gms_nlp`, the ``pso-vs-nlp`` settings);
* ``nested NLP``: the best of the swarm, the NLP and the NLP started from the best model found for the
  next smaller block count with one block split in two (:func:`split_block`, exactly the same hybrid
  model), so the best cost found can only fall as blocks are added, as it must for nested model
  classes;
* ``truth-seeded`` (a reference a user does not have): the NLP started from the true model written
  with that many blocks (:func:`truth_with_blocks`; exact for 4 or more blocks, merged blocks below),
  which separates "this block count cannot fit the record" from "the search did not find the fit".

Every cost is the *hybrid* model's. The rule: a block count is *at the floor* when its best ``J`` over
the noise floor is at most ``1 + c sqrt(2 / N)`` (``N`` samples): ``sqrt(2 / N)`` is the relative
standard deviation of a mean of ``N`` squared Gaussian noise samples, so ``c = 3`` is a 3-sigma band of
the floor itself. The chosen count is the smallest one at the floor; four is a *clear* choice when 1-3
blocks are above the band and 4-6 inside it.

``workbench reproduce gms-block-count`` runs :class:`GMSBlockCountSettings` (1.5 s record, one swarm and
two NLP seeds per block count, ~75 s); :data:`THOROUGH` (2 s, the ``pso-vs-nlp`` NLP budget, five seeds,
~190 s) is run from Python.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from identification.gms import identify_gms  # noqa: E402
from identification.gms_fisher import stick_slip_force  # noqa: E402
from identification.gms_nlp import POLISH_SCHEDULE, NLPSettings, identify_gms_nlp, theta_of  # noqa: E402
from identification.pso import PSOSettings  # noqa: E402
from studies._common import StudyContext, cell, check  # noqa: E402
from studies.gms_pso import GMSPSOSettings, force_record, measured_record  # noqa: E402
from workbench.errors import InputError  # noqa: E402
from workbench.experiment import ExperimentData  # noqa: E402
from workbench.plants.friction import THESIS_GMS, GMSParameters, simulate_gms_mass  # noqa: E402

METHODS = ("PSO", "NLP", "nested NLP", "truth-seeded")
RECORDS = ("stick-slip", "random force")
THESIS_CHOICE = 4


@dataclass(frozen=True)
class GMSBlockCountSettings:
    """Settings of the ``gms-block-count`` study (none is given by the thesis except the swarm).

    Attributes
    ----------
    duration, Ts, substeps, mass : float, float, int, float
        Stick-slip record: length (s), sampling (s), integration substeps, known mass (kg, thesis 1 kg).
        1.5 s (``pso-vs-nlp``: 2 s) so that two seeds of six block counts with the thesis' swarm fit
        the study's 90 s budget on a shared two-core machine; the record still has four push-rest cycles.
    amplitude, push_time, rest_time, noise_std : float
        The stick-slip force of ``pso-vs-nlp`` (:func:`identification.gms_fisher.stick_slip_force`, pushes
        of 0.7-1 x ``amplitude`` N for ``push_time`` s, rests below Coulomb for ``rest_time`` s, so the
        mass sticks between pushes and every parameter has a finite Cramer-Rao bound) and the velocity
        noise (m/s), as in ``pso-vs-nlp``.
    block_counts : tuple of int
        Block counts tried (thesis Fig. 5.9a: 1 to 6).
    seeds, swarm_seeds : int
        Independent NLP searches (screening draws) per block count, and how many of them also run the
        swarm (the swarm's seed-to-seed spread is documented by ``gms-pso`` and ``pso-vs-nlp``; one
        swarm per block count keeps the study in its budget).
    swarm : PSOSettings
        The thesis' swarm (I = 50, r_max = 50, 2550 hybrid rollouts).
    nlp : NLPSettings
        The multi-start NLP of ``pso-vs-nlp`` with 2 starts (not 3) and 20 evaluations per stage (not 25)
        to fit the budget: the best 2 of 500 uniform points scored on the hybrid model start the
        continuation eps 0.1 -> 0.003. (In development runs, 1 start of 300 reached only 2-300 x the
        floor; 3 starts x 25 took ~120 s for the study.)
    nested : NLPSettings
        NLP from the best model of the next smaller block count with a block split in two: the polish
        schedule eps 0.03 -> 0.003, 20 evaluations per stage.
    reference : NLPSettings
        NLP from the truth written with that many blocks: eps 0.01 and 0.003 only, because at eps 0.1 the
        smoothed model is far from the hybrid one (the truth's smoothed cost is ~100 x the floor there)
        and that stage moves a good start away.
    band_sigmas : float
        ``c`` of the band ``1 + c sqrt(2 / N)`` on J / floor.
    random_record : bool
        Also run the ``truth-seeded`` reference on a random-force record drawn as in ``gms-pso`` (whose
        swarm results that study reports): can such a record tell the block counts apart at all?
    random_force : GMSPSOSettings
        The random-force generator's settings (``gms-pso``'s), with the stick-slip record's length so that
        both records have the same number of samples and hence the same floor band; only its force fields
        (``duration``, ``Ts``, ``hold_time``, ``large_force``, ``small_force``) are used.
    """

    duration: float = 1.5
    Ts: float = 1e-3
    substeps: int = 10
    mass: float = 1.0
    amplitude: float = 1.3
    push_time: float = 0.05
    rest_time: float = 0.3
    noise_std: float = 1e-4
    block_counts: tuple = (1, 2, 3, 4, 5, 6)
    seeds: int = 2
    swarm_seeds: int = 1
    swarm: PSOSettings = PSOSettings()
    nlp: NLPSettings = NLPSettings(starts=2, screening=500, max_nfev=20)
    nested: NLPSettings = NLPSettings(schedule=POLISH_SCHEDULE, starts=1, screening=0, max_nfev=20)
    reference: NLPSettings = NLPSettings(schedule=(0.01, 0.003), starts=1, screening=0, max_nfev=20)
    band_sigmas: float = 3.0
    random_record: bool = True
    random_force: GMSPSOSettings = GMSPSOSettings(duration=1.5)

    def __post_init__(self):
        counts = tuple(self.block_counts)
        if not counts or any(isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 1 <= b <= 10
                             for b in counts) or list(counts) != sorted(set(counts)):
            raise InputError(f"block_counts: expected increasing integers in 1..10, got {self.block_counts!r}")
        for name in ("seeds", "swarm_seeds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= self.seeds:
                raise InputError(f"{name} must be an integer in 1..seeds, got {value!r}")
        if not (math.isfinite(self.band_sigmas) and self.band_sigmas > 0):
            raise InputError(f"band_sigmas must be a finite number > 0, got {self.band_sigmas!r}")


QUICK = GMSBlockCountSettings(duration=1.0, block_counts=(3, 4, 5), seeds=1,
                              swarm=PSOSettings(particles=12, iterations=6),
                              nlp=NLPSettings(schedule=(0.03, 0.01), starts=1, screening=20, max_nfev=5),
                              nested=NLPSettings(schedule=(0.01,), starts=1, screening=0, max_nfev=5),
                              reference=NLPSettings(schedule=(0.01,), starts=1, screening=0, max_nfev=5),
                              random_force=GMSPSOSettings(duration=1.0))

THOROUGH = GMSBlockCountSettings(duration=2.0, seeds=5, nlp=NLPSettings(),
                                 random_force=GMSPSOSettings(duration=2.0))
"""The ``pso-vs-nlp`` record length and NLP budget (3 starts x 25 evaluations per stage) with 5 seeds:
about five times the full study's budget, not run by ``workbench reproduce``."""


def split_block(params: GMSParameters) -> GMSParameters:
    """The same GMS model with one more block: the block of largest ``alpha`` split into two halves.

    Each half has ``alpha_i / 2`` and ``k_i / 2``. From the same (zero) initial state each half carries
    ``F_i / 2`` at all times: the stick update (eq. 5.3, rate ``k_i v``), the slip update (eq. 5.4,
    ``C (alpha_i sgn v - F_i / s(v))``) and the break-away test ``|F_i| > alpha_i s(v)`` all scale by
    one half, so the friction force ``sum F_i`` (eq. 5.2) and every stick/slip event are unchanged.
    """
    alpha, k = list(params.alpha), list(params.k)
    i = int(np.argmax(alpha))
    alpha[i:i + 1] = [alpha[i] / 2, alpha[i] / 2]
    k[i:i + 1] = [k[i] / 2, k[i] / 2]
    return GMSParameters(C=params.C, alpha=tuple(alpha), k=tuple(k), stribeck=params.stribeck)


def merge_blocks(params: GMSParameters, blocks: int) -> GMSParameters:
    """A model with fewer blocks: neighbouring blocks (in stiffness order) merged, ``alpha`` and ``k`` summed.

    Merged blocks keep the total presliding stiffness ``sum k_i`` and the total share ``sum alpha_i``;
    the model is not the same (the merged blocks break away together), so this is only a start.
    """
    if not 1 <= blocks <= params.n_blocks:
        raise InputError(f"blocks: expected 1..{params.n_blocks} to merge into, got {blocks}")
    order = np.argsort(-np.asarray(params.k))
    alpha, k = np.asarray(params.alpha)[order], np.asarray(params.k)[order]
    groups = np.array_split(np.arange(params.n_blocks), blocks)
    return GMSParameters(C=params.C, alpha=tuple(float(alpha[g].sum()) for g in groups),
                         k=tuple(float(k[g].sum()) for g in groups), stribeck=params.stribeck)


def truth_with_blocks(truth: GMSParameters, blocks: int) -> GMSParameters:
    """``truth`` written with ``blocks`` blocks: split (exactly the same model) or merged (an approximation)."""
    params = truth
    while params.n_blocks < blocks:
        params = split_block(params)
    return merge_blocks(params, blocks) if params.n_blocks > blocks else params


def band(n_samples: int, sigmas: float) -> float:
    """Upper edge of the noise-floor band on J / floor: ``1 + sigmas sqrt(2 / N)``."""
    return 1.0 + sigmas * math.sqrt(2.0 / n_samples)


def decide(ratios: dict, upper: float) -> dict:
    """The block count chosen from best J / floor per block count, and whether four is a clear choice.

    Parameters
    ----------
    ratios : dict
        Block count -> best J / floor found.
    upper : float
        Upper edge of the floor band (:func:`band`).

    Returns
    -------
    dict
        ``chosen``: smallest count with ``ratio <= upper`` (None if none); ``chosen_5pct``: the thesis-like
        rule, smallest count within 5 % of the best cost; ``four_clear``: 1-3 blocks above the band and
        every tried count of 4 or more inside it (only judged when counts on both sides were tried).
    """
    at_floor = {b: bool(r <= upper) for b, r in ratios.items()}
    chosen = min((b for b, ok in at_floor.items() if ok), default=None)
    best = min(ratios.values())
    chosen_5pct = min(b for b, r in ratios.items() if r <= 1.05 * best)
    below = [b for b in ratios if b < THESIS_CHOICE]
    above = [b for b in ratios if b >= THESIS_CHOICE]
    four_clear = bool(below and above and not any(at_floor[b] for b in below) and all(at_floor[b] for b in above))
    return {"chosen": chosen, "chosen_5pct": chosen_5pct, "at_floor": at_floor, "four_clear": four_clear}


def _slug(name: str) -> str:
    """An entity-path part: no spaces."""
    return name.replace(" ", "_")


def _record(context: StudyContext, settings: GMSBlockCountSettings, kind: str):
    """Force, true velocity, measured velocity and noise floor of one record."""
    if kind == "stick-slip":
        u = stick_slip_force(context.rng(0), settings.duration, settings.Ts, settings.amplitude, settings.push_time,
                             settings.rest_time)
        Ts, noise_rng = settings.Ts, context.rng(1)
    else:
        u = force_record(context.rng(10), settings.random_force)
        Ts, noise_rng = settings.random_force.Ts, context.rng(11)
    return measured_record(u, Ts, settings.mass, settings.substeps, settings.noise_std, noise_rng)


def _hybrid_cost(params: GMSParameters, data: ExperimentData, mass: float, substeps: int) -> float:
    v = simulate_gms_mass(params, mass, data.u, data.Ts, substeps).v
    return float(np.mean((v - data.y) ** 2))


def _seeded(data, mass, params, settings, substeps, rng):
    """NLP from one given model; the start counts (it is already a model of that block count).

    A start outside the search box (a split block with ``k_i / 2 < 1e3`` N/m or ``alpha_i / 2 < 0.05``) is
    clipped into it by the NLP; the start itself is still scored and kept if the NLP does not beat it.
    """
    start_cost = _hybrid_cost(params, data, mass, substeps)
    fit = identify_gms_nlp(data, mass, params.n_blocks, rng, settings, substeps, initial=theta_of(params)[None, :])
    if fit.cost < start_cost:
        return fit.params, fit.cost, fit
    return params, start_cost, fit


def _search(context, settings, data, floor, record: str, seeds: int, methods) -> dict:
    """Best hybrid J per method, block count and seed on one record."""
    runs = {m: {b: [] for b in settings.block_counts} for m in methods}
    models = {m: {} for m in methods}  # best model per method and block count, over seeds
    for seed in range(seeds):
        previous = None  # best model of the previous block count, this seed (for the nested start)
        for b in settings.block_counts:
            found = {}
            if "PSO" in methods and seed < settings.swarm_seeds:
                started = time.perf_counter()
                swarm = identify_gms(data, settings.mass, [b], context.rng(2, seed, b), settings.swarm,
                                     settings.substeps)[b]
                pso_time = time.perf_counter() - started
                found["PSO"] = (swarm.params, swarm.cost, swarm.swarm.nfev, 0, pso_time)
                context.recording.log_series(f"gms_block_count/{_slug(record)}/pso_history/blocks_{b}/seed_{seed}",
                                             np.arange(swarm.swarm.history.size), swarm.swarm.history / floor,
                                             names=["best J / floor"], timeline="iteration")
            if "NLP" in methods:
                fit = identify_gms_nlp(data, settings.mass, b, context.rng(3, seed, b), settings.nlp, settings.substeps)
                found["NLP"] = (fit.params, fit.cost, fit.nfev + fit.screened, fit.njev, fit.wall_time)
                for i, start in enumerate(fit.starts):
                    context.recording.log_series(
                        f"gms_block_count/{_slug(record)}/nlp_stages/blocks_{b}/seed_{seed}/start_{i}",
                        np.arange(len(start.stage_hybrid_costs)), np.asarray(start.stage_hybrid_costs) / floor,
                        names=["hybrid J / floor at the end of each continuation stage"], timeline="iteration")
            if "nested NLP" in methods:
                candidates = [found[m] for m in ("PSO", "NLP") if m in found]
                if previous is not None:
                    started = time.perf_counter()
                    start = previous
                    while start.n_blocks < b:
                        start = split_block(start)
                    params, cost, fit = _seeded(data, settings.mass, start, settings.nested, settings.substeps,
                                                context.rng(4, seed, b))
                    candidates.append((params, cost, fit.nfev + 1, fit.njev, time.perf_counter() - started))
                if candidates:
                    best = min(candidates, key=lambda c: c[1])
                    spent = [sum(c[k] for c in candidates) for k in (2, 3, 4)]
                    found["nested NLP"] = (best[0], best[1], *spent)
                    previous = best[0]
            if "truth-seeded" in methods and seed == 0:
                started = time.perf_counter()
                params, cost, fit = _seeded(data, settings.mass, truth_with_blocks(THESIS_GMS, b), settings.reference,
                                            settings.substeps, context.rng(5, b))
                found["truth-seeded"] = (params, cost, fit.nfev + 1, fit.njev, time.perf_counter() - started)
            for method, (params, cost, nfev, njev, wall) in found.items():
                runs[method][b].append({"seed": seed, "cost": cost, "cost_over_floor": cost / floor,
                                        "rollouts": int(nfev), "sensitivity_rollouts": int(njev),
                                        "wall_time_s": float(wall),
                                        "params": dict(zip(params.names(), params.vector().tolist()))})
                if b not in models[method] or cost < models[method][b][1]:
                    models[method][b] = (params, cost)
            context.progress(f"{record}, seed {seed}, {b} block(s): J/floor "
                             + ", ".join(f"{m} {found[m][1] / floor:.3g}" for m in found))
    return {"runs": runs, "models": models}


def run(context: StudyContext, settings: GMSBlockCountSettings | None = None) -> dict:
    """Best J / floor per block count and method on the stick-slip (and random-force) record; the decision.

    ``settings`` defaults to :data:`QUICK` or the full settings (``context.quick``); pass e.g.
    :data:`THOROUGH` from Python (``run_study(..., run=functools.partial(run, settings=THOROUGH))``).
    """
    if settings is None:
        settings = QUICK if context.quick else GMSBlockCountSettings()
    if not isinstance(settings, GMSBlockCountSettings):
        raise InputError(f"settings: expected GMSBlockCountSettings, got {type(settings).__name__}")
    records = {"stick-slip": (settings.seeds, METHODS)}
    if settings.random_record:
        records["random force"] = (1, ("truth-seeded",))
    out = {}
    for record, (seeds, methods) in records.items():
        data, truth, floor = _record(context, settings, record)
        found = _search(context, settings, data, floor, record, seeds, methods)
        upper = band(data.n_samples, settings.band_sigmas)
        best = {m: {b: min(r["cost_over_floor"] for r in rows) for b, rows in found["runs"][m].items() if rows}
                for m in methods}
        decisions = {m: decide(best[m], upper) for m in methods}
        stick = float(np.mean(~truth.slipping.any(axis=0)))
        out[record] = {"floor": floor, "n_samples": data.n_samples, "band_upper": upper, "best_ratio": best,
                       "decisions": decisions, "stick_fraction": stick,
                       "runs": found["runs"], "data": data, "truth": truth, "models": found["models"]}
        prefix = f"gms_block_count/{_slug(record)}"
        for m in methods:
            for b, ratio in best[m].items():
                context.recording.log_iteration(f"{prefix}/J_over_floor_by_blocks/{_slug(m)}", b, ratio)
        chosen_params = {m: found["models"][m].get(THESIS_CHOICE) for m in methods}
        columns = [truth.v] + [simulate_gms_mass(p[0], settings.mass, data.u, data.Ts, settings.substeps).v
                               for p in chosen_params.values() if p is not None]
        names = ["true v (m/s)"] + [f"4-block {m} model v (m/s)" for m, p in chosen_params.items() if p is not None]
        context.recording.log_series(f"{prefix}/velocity", truth.t, np.column_stack(columns), names=names)
        context.recording.log_series(f"{prefix}/measured_v", truth.t, data.y, names=["measured v (m/s)"])
        context.recording.log_series(f"{prefix}/force", truth.t, data.u, names=["force u (N)"])
    _figure(context, settings, out)
    main = out["stick-slip"]
    findings = _findings(settings, out)
    ratios = main["best_ratio"]
    below = [b for b in settings.block_counts if b < THESIS_CHOICE]
    above = [b for b in settings.block_counts if b >= THESIS_CHOICE]
    nested, pso = main["decisions"]["nested NLP"], main["decisions"]["PSO"]
    edge = f"{main['band_upper']:.4f} (1 + {settings.band_sigmas:g} sqrt(2/N))"
    checks = [
        check("stick-slip record: the truth written with 4 or more blocks (split exactly) is at the floor, so the "
              "floor is reachable for these counts", max((ratios["truth-seeded"][b] for b in above), default=None),
              f"<= {edge}", all(main["decisions"]["truth-seeded"]["at_floor"][b] for b in above)),
        check("stick-slip record: nested NLP's best J never rises with the block count (nested model classes)",
              "yes" if _monotone(ratios["nested NLP"]) else "no", "yes", _monotone(ratios["nested NLP"])),
        check("stick-slip record: fewer than 4 blocks stay above the floor band (lowest J / floor any method found)",
              min((min(ratios[m][b] for m in METHODS) for b in below), default=None), f"> {edge}",
              not any(r <= main["band_upper"] for m in METHODS for b, r in ratios[m].items() if b in below)),
        check("stick-slip record: some search (PSO, NLP, nested NLP) brings 4 blocks into the floor band",
              ratios["nested NLP"].get(THESIS_CHOICE), f"<= {edge}", nested["at_floor"].get(THESIS_CHOICE, False)),
        check("stick-slip record, thesis' swarm alone: four blocks a clear choice (1-3 above the band, 4-6 inside)",
              f"chosen {pso['chosen']}", "4, clear", pso["four_clear"]),
        check("stick-slip record, best search (nested NLP): four blocks a clear choice (1-3 above the band, 4-6 "
              "inside)", f"chosen {nested['chosen']}", "4, clear", nested["four_clear"]),
    ]
    if "random force" in out:
        rf = out["random force"]
        lowest = min((rf["best_ratio"]["truth-seeded"][b] for b in below), default=None)
        checks.append(check("random-force record (same length): a model with fewer than 4 blocks fits to the floor "
                            "band, so that record cannot single out four blocks", lowest, f"<= {rf['band_upper']:.4f}",
                            lowest is not None and lowest <= rf["band_upper"]))
    context.recording.set_default_layout(
        time_series=[f"gms_block_count/{_slug(r)}/{e}" for r in out for e in ("velocity", "measured_v", "force")],
        iteration_series=[f"gms_block_count/{_slug(r)}/J_over_floor_by_blocks/{_slug(m)}"
                          for r in out for m in out[r]["best_ratio"]],
        text=["table"])
    fig_5_9a = {f"{b} block(s)": {"PSO best J": cell(None, main["best_ratio"]["PSO"].get(b) * main["floor"]
                                                      if b in main["best_ratio"]["PSO"] else None)}
                for b in settings.block_counts}
    comparisons = {}
    for record, res in out.items():
        methods = list(res["best_ratio"])
        comparisons[f"{record} record: best J / noise floor per block count (band <= {res['band_upper']:.4f})"] = {
            "columns": methods,
            "rows": {f"{b} block(s)": [res["best_ratio"][m].get(b) for m in methods] for b in settings.block_counts}}
        comparisons[f"{record} record: chosen block count per method"] = {
            "columns": ["smallest inside the band", "smallest within 5 % of the best (thesis-like)", "four clear"],
            "rows": {m: [d["chosen"], d["chosen_5pct"], d["four_clear"]] for m, d in res["decisions"].items()}}
    extra = {record: {k: res[k] for k in ("floor", "n_samples", "band_upper", "best_ratio", "decisions",
                                          "stick_fraction", "runs")} for record, res in out.items()}
    extra["thesis_choice"] = THESIS_CHOICE
    extra["pso_chosen_by_gms_pso_rule"] = main["decisions"]["PSO"]["chosen_5pct"]
    return {"settings": settings,
            "tables": {"Fig 5.9a (best J of the thesis' swarm per block count, stick-slip record; the thesis' "
                       "figure is lost, no values)": fig_5_9a},
            "checks": checks, "findings": findings, "comparisons": comparisons, "extra": extra}


def _monotone(ratios: dict) -> bool:
    values = [ratios[b] for b in sorted(ratios)]
    return all(b <= a * (1 + 1e-12) for a, b in zip(values, values[1:]))


def _findings(settings, out) -> list[str]:
    lines = []
    for record, res in out.items():
        fmt = lambda r: "-" if r is None else f"{r:.3g}"  # noqa: E731
        lines.append(
            f"{record} record ({res['n_samples']} samples, the mass sticks {100 * res['stick_fraction']:.1f} % of the "
            f"time; noise floor {res['floor']:.3e} (m/s)^2, band J / floor <= {res['band_upper']:.4f}): best J / floor "
            "per block count " + "; ".join(
                f"{m} " + ", ".join(f"{b}: {fmt(res['best_ratio'][m].get(b))}" for b in settings.block_counts)
                for m in res["best_ratio"]) + ". Chosen (smallest inside the band): "
            + ", ".join(f"{m} {d['chosen'] if d['chosen'] is not None else 'none'}"
                        f"{' (four clear)' if d['four_clear'] else ''}" for m, d in res["decisions"].items()) + ".")
    main = out["stick-slip"]
    ratios = main["best_ratio"]
    pso, nested = main["decisions"]["PSO"], main["decisions"]["nested NLP"]
    below = [b for b in settings.block_counts if b < THESIS_CHOICE]
    lowest_below = min((min(ratios[m][b] for m in METHODS) for b in below), default=None)
    lines.append(
        f"Thesis' swarm ({settings.swarm.particles} x {settings.swarm.iterations}, {settings.swarm_seeds} seed(s)): "
        "best J / floor " + ", ".join(f"{b}: {r:.3g}" for b, r in ratios["PSO"].items())
        + (". Four blocks is a clear choice." if pso["four_clear"] else
           f". No block count is a clear choice: the smallest inside the band is {pso['chosen'] or 'none'}; the "
           f"thesis-like rule (smallest within 5 % of the best) picks {pso['chosen_5pct']}, a ranking of search "
           "failures, not of models."))
    lines.append(
        f"Multi-start NLP ({settings.seeds} seeds): best J / floor "
        + ", ".join(f"{b}: {r:.3g}" for b, r in ratios["NLP"].items())
        + "; nested NLP (best of the swarm, the NLP and the NLP from the split best model of one block fewer) "
        + ", ".join(f"{b}: {r:.3g}" for b, r in ratios["nested NLP"].items())
        + (". With the nested NLP four blocks is a clear choice." if nested["four_clear"] else
           f". Chosen by the nested NLP: {nested['chosen'] or 'none'}; four is not a clear choice on this budget."))
    if lowest_below is not None:
        lines.append(
            f"Model class: the lowest J / floor any method found with fewer than 4 blocks is {lowest_below:.3g} "
            f"({'above' if lowest_below > main['band_upper'] else 'inside'} the band, {main['band_upper']:.4f}); "
            "with 4 or more blocks the true model itself is in the class (J / floor 1, the truth-seeded column). "
            "A search that stops short bounds the best J of a block count from above only, so "
            f"{lowest_below:.3g} is what 1-3 blocks reached here, not what they cannot beat. "
            f"The 4-block searches reached {ratios['nested NLP'].get(THESIS_CHOICE, float('nan')):.3g} at best: "
            + ("the block counts are told apart by the searches." if nested["four_clear"] else
               "a model with fewer than 4 blocks fits this record to the noise floor, so four cannot be a clear "
               "choice on it, whatever the search." if lowest_below <= main["band_upper"] else
               "the searches' shortfall at 4 blocks is as large as the gap to 1-3 blocks, so the ranking is set by "
               "the search, and four cannot be read off these costs.")
            + " Truth-seeded values below 4 blocks (merged true blocks, then the NLP) are upper bounds too: "
            + ", ".join(f"{b}: {ratios['truth-seeded'][b]:.3g}" for b in below) + ".")
    if "random force" in out:
        rf = out["random force"]
        r = rf["best_ratio"]["truth-seeded"]
        lines.append(
            "Input design: on a random-force record drawn as in gms-pso, of the same length "
            f"({rf['n_samples']} samples; the mass sticks {100 * rf['stick_fraction']:.1f} % of the time, against "
            f"{100 * main['stick_fraction']:.0f} % on the stick-slip record), the truth-seeded NLP reaches J / floor "
            + ", ".join(f"{b}: {v:.3g}" for b, v in r.items()) + f" (band {rf['band_upper']:.4f})"
            + (": a model with fewer than 4 blocks fits this record to the noise, so no search budget can make four a "
               "clear choice on it."
               if any(r[b] <= rf["band_upper"] for b in below) else
               ": fewer than 4 blocks stay above the band there too (upper bounds only)."))
    return lines


def _figure(context, settings, out) -> None:
    """J / floor against the block count per method (log scale), with the floor band, one panel per record."""
    fig, axes = plt.subplots(1, len(out), figsize=(5.5 * len(out), 4.2), squeeze=False, sharey=True)
    styles = {"PSO": "o-", "NLP": "s-", "nested NLP": "^-", "truth-seeded": "k--"}
    for ax, (record, res) in zip(axes[0], out.items()):
        for m, ratios in res["best_ratio"].items():
            blocks = sorted(ratios)
            ax.semilogy(blocks, [ratios[b] for b in blocks], styles[m], label=m, ms=5, lw=1.2)
        ax.axhspan(2 - res["band_upper"], res["band_upper"], color="0.8", alpha=0.6, label="noise-floor band")
        ax.axhline(1.0, color="k", lw=0.6, ls=":")
        ax.set_ylim(bottom=0.8)
        ax.set_xticks(settings.block_counts)
        ax.set_xlabel("number of elementary blocks")
        ax.set_ylabel("best hybrid J / noise floor")
        ax.set_title(f"{record} record ({res['n_samples']} samples)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    context.save_figure(fig, "block_count")
