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
- :mod:`.params` — the fitted parameters (β, λ_R, reward weights): transforms, priors;
- :mod:`.methods` — MAP + Laplace, grid, SVI, NUTS and per-person priors over named
  parameters, on any likelihood with the interface of :mod:`.likelihoods`;
- :mod:`.fit_params` — :func:`fit_params` (any subset of parameters) and
  :class:`ParamFitResult`;
- :mod:`.datasets` — :func:`load_dataset`: trace files of many games, each trace's model
  resolved by name (docs/datasets.md);
- :mod:`.exact` — the exact, tracker-free likelihood over packed moves (depth 0,
  |Θ| = 1 or a one-action robot);
- :mod:`.compare` — PSIS-LOO comparison of fitted human models over traces (ArviZ).
"""

import importlib as _importlib

#: where each public name lives, imported on first use (PEP 562): reading traces or the
#: exact likelihood does not load Pyro, the SMC filter or ArviZ
_LAZY = {
    "Dataset": "datasets", "load_dataset": "datasets",
    "RESAMPLING": "diff_smc", "DifferentiableSMCFilter": "diff_smc",
    "DifferentiableTracker": "diff_smc", "ReparamSeededDirichlet": "diff_smc",
    "exact_atom_tracker": "diff_smc",
    "ExactBetaModel": "exact", "ExactLikelihood": "exact", "exact_path_applies": "exact",
    "METHODS": "fit", "FitResult": "fit", "build_beta_model": "fit", "fit_beta": "fit",
    "ParamFitResult": "fit_params", "fit_params": "fit_params",
    "group_log_likelihood": "likelihood", "trace_log_likelihood": "likelihood",
    "BetaModel": "model", "TrackerSettings": "model", "human_log_lik": "model",
    "PackedTraces": "traces", "Trace": "traces", "TraceSet": "traces",
    "read_traces": "traces", "traces_from_result": "traces", "write_traces": "traces",
    "replay_robot_actions": "replay",
}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(f".{mod}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *_LAZY})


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
    "ParamFitResult",
    "ReparamSeededDirichlet",
    "Trace",
    "TraceSet",
    "TrackerSettings",
    "PackedTraces",
    "build_beta_model",
    "exact_path_applies",
    "exact_atom_tracker",
    "fit_beta",
    "fit_params",
    "group_log_likelihood",
    "human_log_lik",
    "load_dataset",
    "read_traces",
    "replay_robot_actions",
    "trace_log_likelihood",
    "traces_from_result",
    "write_traces",
]
