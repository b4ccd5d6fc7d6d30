"""Planners: θ-known value iteration (leaves) and the depth-d belief-space recursion."""

from .belief_q import ActionPlan, BeliefQ, BeliefSpacePlanner, bayes_update, first_argmax
from .value_iteration import bellman_backup, value_iteration

__all__ = [
    "ActionPlan",
    "BeliefQ",
    "BeliefSpacePlanner",
    "bayes_update",
    "bellman_backup",
    "first_argmax",
    "value_iteration",
]
