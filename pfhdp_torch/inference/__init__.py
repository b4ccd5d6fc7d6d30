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
- :mod:`.fit` — :func:`fit_beta` (MAP, SVI, exact grid, NUTS) and :class:`FitResult`.
"""

from .diff_smc import (
    RESAMPLING,
    DifferentiableSMCFilter,
    DifferentiableTracker,
    ReparamSeededDirichlet,
    exact_atom_tracker,
)
from .fit import METHODS, FitResult, build_beta_model, fit_beta
from .likelihood import group_log_likelihood, trace_log_likelihood
from .model import BetaModel, TrackerSettings, human_log_lik
from .traces import Trace, TraceSet, read_traces, traces_from_result, write_traces

__all__ = [
    "METHODS",
    "RESAMPLING",
    "BetaModel",
    "DifferentiableSMCFilter",
    "DifferentiableTracker",
    "FitResult",
    "ReparamSeededDirichlet",
    "Trace",
    "TraceSet",
    "TrackerSettings",
    "build_beta_model",
    "exact_atom_tracker",
    "fit_beta",
    "group_log_likelihood",
    "human_log_lik",
    "read_traces",
    "trace_log_likelihood",
    "traces_from_result",
    "write_traces",
]
