"""Reproduction of the paper's experiments (Figs. 2–4; docs/model.md §6).

- :mod:`.figures` — which units (model, algorithm, β, steps, initial beliefs) make which
  figure, and the readings fixed where the paper is silent;
- :mod:`.runner` — :func:`reproduce`, resumable and batched over seeds, and the units'
  local executor;
- :mod:`.sweep` — :func:`.sweep.sweep`, grids over model-file keys (docs/sweeps.md);
- :mod:`.executors` — the Ray executor (optional extra ``pfhdp-torch[ray]``);
- :mod:`.plots` — the panels, drawn like the paper's;
- :mod:`.claims` — the §6 claims against the measurements;
- :mod:`.cli` — ``pfhdp reproduce`` and ``pfhdp sweep``.
"""

from .claims import Claim, evaluate_claims, figure_report
from .figures import FIGURE_NAMES, Figure, Unit, figures, random_initial_guess
from .runner import (
    FigureRun,
    LocalExecutor,
    UnitData,
    UnitsFailed,
    load_unit,
    reproduce,
    run_unit,
    unit_path,
)
from .sweep import SweepRun, SweepSpec, SweepSpecError, load_sweep

__all__ = [
    "FIGURE_NAMES",
    "Claim",
    "Figure",
    "FigureRun",
    "LocalExecutor",
    "SweepRun",
    "SweepSpec",
    "SweepSpecError",
    "Unit",
    "UnitData",
    "UnitsFailed",
    "evaluate_claims",
    "figure_report",
    "figures",
    "load_sweep",
    "load_unit",
    "random_initial_guess",
    "reproduce",
    "run_unit",
    "unit_path",
]
