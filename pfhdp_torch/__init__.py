"""pfhdp-torch: PFHDP (particle filter-based hierarchical dynamic programming) for value
alignment in Cooperative Inverse Reinforcement Learning, in PyTorch and Pyro.

The pieces compose as torch/Pyro modules:

- :class:`CIRLGame` — the game as tensors (ChefWorld, GridWorld, or your own);
- :func:`value_iteration`, :class:`BeliefSpacePlanner` — Q* and the depth-d belief-space Q;
- :class:`BoltzmannHuman` (Eq. 1), :class:`BayesianRobot` (Eqs. 4, 6);
- :class:`BeliefTracker` — the human's particle estimate b_H(b_R) on ``pyro.infer.SMCFilter``;
- :func:`run_interaction` — Algorithm 1 over a batch of seeded episodes.

Threads: the library runs torch on one intra-op thread (its tensors are small) unless the
caller chose a count — :func:`set_threads`, ``torch.set_num_threads``, ``OMP_NUM_THREADS``
or ``PFHDP_NUM_THREADS`` (see :mod:`pfhdp_torch.threads`).
"""

import importlib as _importlib
import sys as _sys
import types as _types

#: where each public name lives; imported on first use (PEP 562), so ``import
#: pfhdp_torch`` (and the ``pfhdp`` command's start-up) costs only what a path needs —
#: Pyro, PettingZoo and the baselines load when something reaches for them
_LAZY = {
    "build_ecirl": "baselines", "build_ecirl_r": "baselines", "build_odec_airl": "baselines",
    "ModelConfig": "config", "load_model": "config",
    "CIRLParallelEnv": "envs", "make_chefworld": "envs", "make_game": "envs",
    "make_gridworld": "envs", "make_maze": "envs", "observer_game": "envs",
    "FitError": "errors", "GameValidationError": "errors", "ModelFileError": "errors",
    "PFHDPError": "errors", "PlanningError": "errors",
    "RationalityUnidentifiedWarning": "errors", "TraceFileError": "errors",
    "TrackerFailed": "errors",
    "reproduce": "experiments",
    "CIRLGame": "game",
    "BoltzmannHuman": "human",
    "DifferentiableSMCFilter": "inference", "DifferentiableTracker": "inference",
    "FitResult": "inference", "TraceSet": "inference", "fit_beta": "inference",
    "read_traces": "inference", "trace_log_likelihood": "inference",
    "write_traces": "inference",
    "InteractionResult": "interaction", "final_policy": "interaction",
    "run_interaction": "interaction",
    "BeliefQ": "planning", "BeliefSpacePlanner": "planning", "value_iteration": "planning",
    "BayesianRobot": "robot",
    "build_agents": "simulate", "simulate": "simulate",
    "BatchedSMCFilter": "tracker", "BeliefTracker": "tracker", "TrackerGuide": "tracker",
    "TrackerModel": "tracker",
    "set_threads": "threads",
}


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    # ("simulate" never gets here: the property of _Package below answers it)
    # threads first: it applies the library's thread default once, before any other of
    # its modules imports torch (pfhdp_torch.threads)
    _importlib.import_module(".threads", __name__)
    value = globals()[name] = getattr(_importlib.import_module(f".{mod}", __name__), name)
    return value


def __dir__():
    return sorted({*globals(), *_LAZY})


class _Package(_types.ModuleType):
    """``pfhdp_torch.simulate`` is the function :func:`~pfhdp_torch.simulate.simulate`
    even after the submodule of that name is imported (the import system then sets the
    package attribute to the module; this keeps the function, as an eager import did)."""

    @property
    def simulate(self):
        return _importlib.import_module(".simulate", __name__).simulate

    @simulate.setter
    def simulate(self, value):  # the import system binding the submodule: keep the function
        if not isinstance(value, _types.ModuleType):
            raise AttributeError("pfhdp_torch.simulate is read-only")


_sys.modules[__name__].__class__ = _Package

__version__ = "0.1.0"

__all__ = [
    "BatchedSMCFilter",
    "BayesianRobot",
    "BeliefQ",
    "BeliefSpacePlanner",
    "BeliefTracker",
    "BoltzmannHuman",
    "CIRLGame",
    "CIRLParallelEnv",
    "GameValidationError",
    "InteractionResult",
    "ModelConfig",
    "ModelFileError",
    "PFHDPError",
    "PlanningError",
    "TrackerFailed",
    "TrackerGuide",
    "TrackerModel",
    "build_agents",
    "final_policy",
    "load_model",
    "make_chefworld",
    "make_game",
    "make_gridworld",
    "make_maze",
    "observer_game",
    "run_interaction",
    "set_threads",
    "simulate",
    "value_iteration",
    "build_ecirl",
    "build_ecirl_r",
    "build_odec_airl",
    "reproduce",
    "DifferentiableSMCFilter",
    "DifferentiableTracker",
    "FitError",
    "FitResult",
    "RationalityUnidentifiedWarning",
    "TraceFileError",
    "TraceSet",
    "fit_beta",
    "read_traces",
    "trace_log_likelihood",
    "write_traces",
]
