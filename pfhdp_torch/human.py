"""The Boltzmann-rational, pedagogical human (Eq. 1).

    π_H(a_H | s, b_H(b_R), a_R, θ) ∝ exp(β Qᵈ(s, b_H(b_R), a_H, a_R, θ))          (Eq. 1)

The human plans with the depth-d belief-space Q (docs/model.md §2.3) evaluated at *her own
estimate* b_H(b_R) of the robot's belief (docs/model.md §2.4); at depth ≥ 1 that makes her
pedagogical. Inside that recursion she models the robot's next actions by the planner's
``robot_model`` (by default the same soft robot, rationality λ_R, as in her tracker).
β is stored as log β so that it can be learned by gradients.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ._numerics import constant_exp
from .planning import BeliefSpacePlanner

__all__ = ["BoltzmannHuman", "sample_categorical"]


def sample_categorical(log_probs: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """Inverse-CDF draw from Categorical(exp(log_probs)).

    Args:
        log_probs: ``[*batch, n]`` normalised log-probabilities.
        uniform: ``[*batch]`` draws from U[0, 1).
    Returns:
        ``[*batch]`` indices in [0, n).
    """
    cdf = log_probs.exp().cumsum(-1)
    idx = (cdf <= uniform.unsqueeze(-1) * cdf[..., -1:]).sum(-1)
    return idx.clamp(max=log_probs.shape[-1] - 1)


class BoltzmannHuman(nn.Module):
    """A Boltzmann-rational human acting on the depth-d belief-space Q.

    Args:
        planner: the belief-space planner (game, depth, Q*).
        beta: rationality β > 0 (Eq. 1); stored as ``log_beta``.
        learn_beta: make ``log_beta`` an ``nn.Parameter``.
        robot_model, soft_rationality: her model of the robot inside her planning
            (``"soft"`` with λ_R, or ``"argmax"``; docs/model.md §2.3); ``None`` keeps the
            planner's. Given, the human plans with
            ``planner.with_robot_model(robot_model, soft_rationality)``.
    """

    def __init__(self, planner: BeliefSpacePlanner, *, beta: float = 1.0, learn_beta: bool = False,
                 robot_model: str | None = None, soft_rationality: float | None = None):
        super().__init__()
        if not (isinstance(beta, (int, float)) and math.isfinite(beta) and beta > 0):
            raise ValueError(f"beta must be a finite number > 0, got {beta!r}")
        self.planner = planner.with_robot_model(robot_model, soft_rationality)
        log_beta = torch.tensor(math.log(beta), dtype=planner.game.dtype)
        if learn_beta:
            self.log_beta = nn.Parameter(log_beta)
        else:
            self.register_buffer("log_beta", log_beta)

    @property
    def beta(self) -> torch.Tensor:
        """β = exp(log β) (0-d tensor)."""
        return self.log_beta.exp()

    def _beta_arg(self):
        return constant_exp(self.log_beta, self.__dict__.setdefault("_beta_cache", {}))

    def log_policy(
        self, state: torch.Tensor, belief: torch.Tensor, action_r: torch.Tensor,
        theta: torch.Tensor,
    ) -> torch.Tensor:
        """log π_H(· | s, b, a_R, θ) (Eq. 1).

        Args:
            state: ``[*batch]`` long.
            belief: the human's estimate b_H(b_R), ``[*batch, theta]``.
            action_r: the robot's action she has seen, ``[*batch]`` long.
            theta: her preference θ̂, ``[*batch]`` long.
        Returns:
            ``[*batch, action_h]`` log-probabilities.
        """
        # only the observed a_R's row of Eq. 1 (the planner skips the other a_R where it can)
        lp = self.planner.log_pi_h_at(state, belief, action_r, self._beta_arg())  # [*, AH, Θ]
        idx_t = theta[..., None, None].expand(*lp.shape[:-1], 1)
        return lp.gather(-1, idx_t).squeeze(-1)

    def forward(self, state, belief, action_r, theta):
        """Alias of :meth:`log_policy`."""
        return self.log_policy(state, belief, action_r, theta)

    def act(self, state, belief, action_r, theta, uniform: torch.Tensor) -> torch.Tensor:
        """a_H ~ π_H(· | s, b_H(b_R), a_R, θ̂), ``[*batch]``; ``uniform``: ``[*batch]`` U[0,1)."""
        return sample_categorical(self.log_policy(state, belief, action_r, theta), uniform)
