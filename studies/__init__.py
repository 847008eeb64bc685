"""Studies: one module per thesis table or figure family, run by ``workbench reproduce``.

Each module defines ``INFO`` (a :class:`StudyInfo`) and ``run(context) -> dict``; register it in
:data:`REGISTRY` below.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class StudyInfo:
    """What ``workbench list`` shows of a study.

    Attributes
    ----------
    name : str
        Command-line name and output folder.
    title : str
        One-line description.
    regenerates : tuple of str
        Thesis tables and figures it regenerates.
    runtime_full, runtime_quick : str
        Rough run times on a two-core machine.
    module : str
        Module holding ``run``.
    """

    name: str
    title: str
    regenerates: tuple[str, ...]
    runtime_full: str
    runtime_quick: str
    module: str

    def load_run(self):
        """The study's ``run(context)`` function."""
        return importlib.import_module(self.module).run


REGISTRY: dict[str, StudyInfo] = {
    info.name: info
    for info in (
        StudyInfo(
            name="pem",
            title="Open-loop prediction-error identification of the two-mass ECP 205 plant, repeated trials per inertia ratio",
            regenerates=("Table 3.1 'Open Loop'", "Table 3.2 'Open Loop'", "Fig 3.7", "Fig 3.8"),
            runtime_full="~6 s",
            runtime_quick="~5 s",
            module="studies.pem",
        ),
        StudyInfo(
            name="ift",
            title="Iterative feedback tuning of the two-mass motor: the thesis' CGT-based IFT, conventional IFT, "
                  "oracle and one-experiment tune-and-identify",
            regenerates=("Table 3.1", "Table 3.2", "Figs 3.9-3.22"),
            runtime_full="~35 s",
            runtime_quick="~10 s",
            module="studies.ift",
        ),
        StudyInfo(
            name="stribeck",
            title="Polynomial (linearly parameterised) Stribeck approximator by least squares, orders 1-10, with "
                  "shape-constrained and exponential NLP fits",
            regenerates=("Table 5.2 'LS/True'", "Fig 5.10"),
            runtime_full="~3 s",
            runtime_quick="~3 s",
            module="studies.stribeck",
        ),
        StudyInfo(
            name="gms-pso",
            title="Particle-swarm identification of the GMS friction model for 1 to 6 elementary blocks",
            regenerates=("Table 5.1", "Fig 5.8", "Fig 5.9"),
            runtime_full="~10 s (~30 s the first time: gcc)",
            runtime_quick="~5 s",
            module="studies.gms_pso",
        ),
        StudyInfo(
            name="friction-models",
            title="Friction-model comparison: every property of Table 2.2 decided by a numerical experiment for the "
                  "static, Dahl, LuGre and GMS models",
            regenerates=("Table 2.2", "Fig 2.11"),
            runtime_full="~3 s",
            runtime_quick="~5 s",
            module="studies.friction_models",
        ),
        StudyInfo(
            name="suspension-lq",
            title="LQ-based semi-active MR suspension: passive, robust LQ with dissipativity (active, + adaptive inverse "
                  "by forward / inverse modelling, clipped-optimal) on the thesis' 50 s road, ISO 2631-1 W_k",
            regenerates=("Table 4.1", "Figs 4.4-4.11"),
            runtime_full="~6 s (~25 s the first time: gcc)",
            runtime_quick="~15 s",
            module="studies.suspension_lq",
        ),
        StudyInfo(
            name="suspension-skyhook",
            title="Fully adaptive semi-active suspension: adaptive skyhook (active, and with the auxiliary error chi) "
                  "with adaptive inverse MR control by forward and inverse modelling; ISO 2631 W_k; robustness",
            regenerates=("Table 4.2", "Figs 4.14-4.19"),
            runtime_full="~6 s (~25 s the first time: gcc)",
            runtime_quick="~15 s",
            module="studies.suspension_skyhook",
        ),
        StudyInfo(
            name="pso-vs-nlp",
            title="GMS identification compared: particle swarm, multi-start smoothed NLP with exact sensitivities, "
                  "and PSO-seeded NLP, scored on the hybrid model over several seeds",
            regenerates=("Table 5.1 (PSO estimates beside NLP and PSO+NLP)",),
            runtime_full="~75 s",
            runtime_quick="~10 s",
            module="studies.pso_vs_nlp",
        ),
        StudyInfo(
            name="mr-identification",
            title="MR damper identification on simulated data: batch least squares with standard deviations, recursive "
                  "forward model with adaptive observer, 10-term polynomial inverse model",
            regenerates=("Table 4.3 (shape)", "Figs 4.20-4.24"),
            runtime_full="~10 s",
            runtime_quick="~8 s",
            module="studies.mr_identification",
        ),
        StudyInfo(
            name="friction-control",
            title="Adaptive GMS friction compensation (velocity and position) against PD and PID, with robustness "
                  "runs (6 blocks, LuGre, noise, no robustifying term)",
            regenerates=("Section 5.6.3 RMS errors", "Table 5.2 'Initial', 'Converged'", "Figs 5.11-5.16"),
            runtime_full="~10 s (~40 s the first time: gcc)",
            runtime_quick="~10 s",
            module="studies.friction_control",
        ),
        StudyInfo(
            name="gms-block-count",
            title="Choosing the number of GMS blocks from the best cost: thesis swarm, multi-start NLP and nested "
                  "NLP against the noise floor for 1 to 6 blocks, stick-slip and random-force records",
            regenerates=("Fig 5.9a (block-count choice)",),
            runtime_full="~70 s",
            runtime_quick="~10 s",
            module="studies.gms_block_count",
        ),
        StudyInfo(
            name="identification-robustness",
            title="Identification robustness (beyond the thesis): torsional PEM, Stribeck LS, MR damper and GMS on "
                  "records of independent simulators, well-specified and mis-specified",
            regenerates=("beyond the thesis: success rates, +-2 sigma coverage, false alarms and detections",),
            runtime_full="~12 min (410 draws; GMS ~25 s a draw)",
            runtime_quick="~20 s",
            module="studies.identification_robustness",
        ),
    )
}
