"""pfhdp-torch: PFHDP (particle filter-based hierarchical dynamic programming) for value
alignment in Cooperative Inverse Reinforcement Learning, in PyTorch and Pyro.

The pieces compose as torch/Pyro modules:

- :class:`CIRLGame` — the game as tensors (ChefWorld, GridWorld, or your own);
- :func:`value_iteration`, :class:`BeliefSpacePlanner` — Q* and the depth-d belief-space Q;
- :class:`BoltzmannHuman` (Eq. 1), :class:`BayesianRobot` (Eqs. 4, 6);
- :class:`BeliefTracker` — the human's particle estimate b_H(b_R) on ``pyro.infer.SMCFilter``;
- :func:`run_interaction` — Algorithm 1 over a batch of seeded episodes.
"""

from .baselines import build_ecirl, build_ecirl_r, build_odec_airl
from .config import ModelConfig, load_model
from .envs import CIRLParallelEnv, make_chefworld, make_game, make_gridworld, make_maze
from .errors import (
    FitError,
    GameValidationError,
    ModelFileError,
    PFHDPError,
    PlanningError,
    RationalityUnidentifiedWarning,
    TraceFileError,
    TrackerFailed,
)
from .experiments import reproduce
from .game import CIRLGame
from .human import BoltzmannHuman
from .inference import (
    DifferentiableSMCFilter,
    DifferentiableTracker,
    FitResult,
    TraceSet,
    fit_beta,
    read_traces,
    trace_log_likelihood,
    write_traces,
)
from .interaction import InteractionResult, final_policy, run_interaction
from .planning import BeliefQ, BeliefSpacePlanner, value_iteration
from .robot import BayesianRobot
from .simulate import build_agents, simulate
from .tracker import BatchedSMCFilter, BeliefTracker, TrackerGuide, TrackerModel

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
    "run_interaction",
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
