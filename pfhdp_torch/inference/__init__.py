"""Fitting the human's rationality β (and her preference θ̂) to recorded traces (docs/model.md §7).

- :mod:`.traces` — the trace schema (``docs/traces.md``): :func:`read_traces` validates a
  JSON Lines or CSV file against its game, :func:`write_traces` writes one atomically;
- :mod:`.diff_smc` — :class:`DifferentiableSMCFilter`, the tracker b_H(b_R) with weights,
  particles and log Ẑ in the autograd graph (Ścibior–Wood resampling), and the exact
  :func:`exact_atom_tracker` for a finite prior;
- :mod:`.model` — :class:`BetaModel`, the Pyro model over β (LogNormal prior) and θ̂
  (enumerated exactly) with traces in a ``pyro.plate``;
- :mod:`.likelihood` — :func:`trace_log_likelihood`, log p(recorded human actions | β),
  differentiable in β (through the tracker too with ``share_beta``);
- :mod:`.fit` — :func:`fit_beta` (MAP, SVI, exact grid, NUTS) and :class:`FitResult`;
- :mod:`.datasets` — :func:`load_dataset`: trace files of many games, each trace's model
  resolved by name (docs/datasets.md);
- :mod:`.exact` — the exact, tracker-free likelihood over packed moves (depth 0,
  |Θ| = 1 or a one-action robot);
- :mod:`.compare` — PSIS-LOO comparison of fitted human models over traces (ArviZ).
"""

from .datasets import Dataset, load_dataset
from .diff_smc import (
    RESAMPLING,
    DifferentiableSMCFilter,
    DifferentiableTracker,
    ReparamSeededDirichlet,
    exact_atom_tracker,
)
from .exact import ExactBetaModel, ExactLikelihood, exact_path_applies
from .fit import METHODS, FitResult, build_beta_model, fit_beta
from .likelihood import group_log_likelihood, trace_log_likelihood
from .model import BetaModel, TrackerSettings, human_log_lik
from .traces import (
    PackedTraces,
    Trace,
    TraceSet,
    read_traces,
    traces_from_result,
    write_traces,
)

__all__ = [
    "METHODS",
    "RESAMPLING",
    "BetaModel",
    "Dataset",
    "DifferentiableSMCFilter",
    "DifferentiableTracker",
    "ExactBetaModel",
    "ExactLikelihood",
    "FitResult",
    "ReparamSeededDirichlet",
    "Trace",
    "TraceSet",
    "TrackerSettings",
    "PackedTraces",
    "build_beta_model",
    "exact_path_applies",
    "exact_atom_tracker",
    "fit_beta",
    "group_log_likelihood",
    "human_log_lik",
    "load_dataset",
    "read_traces",
    "trace_log_likelihood",
    "traces_from_result",
    "write_traces",
]
