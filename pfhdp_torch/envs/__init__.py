"""The paper's environments (paper, "Experiments → Environments"; docs/model.md §3).

ChefWorld, GridWorld and mazes built from a layout (:func:`make_maze`), and any
robot-free game with a learner who guesses θ (:func:`observer_game`), as
:class:`~pfhdp_torch.game.CIRLGame` tensors for the planners, built by versioned ids
through :func:`make_game`, and any game as a PettingZoo ``ParallelEnv`` through
:class:`CIRLParallelEnv`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

from ..game import CIRLGame
from .chefworld import make_chefworld
from .gridworld import make_gridworld
from .maze import make_maze
from .observer import observer_game

__all__ = ["ENV_IDS", "CIRLParallelEnv", "make_chefworld", "make_game", "make_gridworld",
           "make_maze", "observer_game"]

_REGISTRY: dict[str, Callable[..., CIRLGame]] = {
    "chefworld-v0": make_chefworld,
    "gridworld-v0": make_gridworld,
    "maze-v0": make_maze,
}

#: The registered environment ids, in registration order.
ENV_IDS: tuple[str, ...] = tuple(_REGISTRY)


def __getattr__(name: str):
    if name == "CIRLParallelEnv":  # PettingZoo loads only when the wrapper is used
        from .pettingzoo_env import CIRLParallelEnv

        return CIRLParallelEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_game(env_id: str, **params) -> CIRLGame:
    """Build a registered environment by id.

    Args:
        env_id: one of :data:`ENV_IDS` (``"chefworld-v0"``, ``"gridworld-v0"``,
            ``"maze-v0"``).
        **params: keyword parameters of its builder (:func:`make_chefworld`,
            :func:`make_gridworld` or :func:`make_maze`).

    Raises:
        ValueError: an unknown id (the message lists the known ones) or a keyword the
            builder does not take (the message names it and lists the accepted ones).
    """
    if env_id not in _REGISTRY:
        raise ValueError(f"unknown env_id {env_id!r}; known ids are {list(ENV_IDS)}")
    builder = _REGISTRY[env_id]
    accepted = list(inspect.signature(builder).parameters)
    unknown = [k for k in params if k not in accepted]
    if unknown:
        raise ValueError(
            f"{env_id} does not take parameter(s) {unknown}; accepted parameters are {accepted}"
        )
    return builder(**params)
