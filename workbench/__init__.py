"""Workbench for the identification, iterative tuning and adaptive control of mechanical systems.

The subpackages follow the data flow of an experiment: :mod:`workbench.plants` holds the symbolic
CasADi models, :mod:`workbench.simulation` turns them into compiled experiment rollouts,
:mod:`workbench.experiment` wraps a virtual (or real) rig, :mod:`workbench.recording` logs runs to
Rerun and :mod:`workbench.cli` is the ``workbench`` command.
"""

__version__ = "0.1.0"
