"""The agents of one algorithm, as the simulation loop and the baselines build them."""

from __future__ import annotations

from dataclasses import dataclass

from .game import CIRLGame
from .human import BoltzmannHuman
from .robot import BayesianRobot

__all__ = ["Agents"]


@dataclass
class Agents:
    """Everything one algorithm needs to run episodes of a game.

    Attributes:
        game: the game; human: the simulated human; robot: the robot.
        tracker: what gives the human's estimate of b_R (a
            :class:`~pfhdp_torch.tracker.BeliefTracker`, a baseline's fixed estimate) or
            ``None`` for the oracle.
        human_knows_belief: the human sees b_R itself (the oracle).
    """

    game: CIRLGame
    human: BoltzmannHuman
    robot: BayesianRobot
    tracker: object | None
    human_knows_belief: bool = False
