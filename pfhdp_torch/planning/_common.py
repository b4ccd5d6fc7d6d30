"""Helpers shared by the depth-d planner (:mod:`.belief_q`) and its compact path
(:mod:`.compact`): the lowest-index argmax of Eq. 4 and π_H⁰ scaled per joint action."""

from __future__ import annotations

import torch

from .._numerics import tie_tolerance

__all__ = ["first_argmax", "first_argmax_outer", "scaled_pi"]


def first_argmax(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """argmax over ``dim`` breaking (numerical) ties to the lowest index.

    Entries within ``16 · eps · max(1, |max|)`` of the maximum count as ties, so that
    mathematically equal utilities computed in a different order give the same action.
    """
    m = x.amax(dim, keepdim=True)
    thresh = m - tie_tolerance(m)
    return (x >= thresh).view(torch.uint8).argmax(dim)


def scaled_pi(log_pi: torch.Tensor) -> torch.Tensor:
    """π_H⁰ / max_θ π_H⁰ per (a_H, a_R): ``log_pi [..., Θ]`` → ``[..., Θ]`` with max 1 over θ.

    A positive factor per (a_H, a_R) cancels in the normalised utility of depth 1
    (:meth:`.belief_q.BeliefSpacePlanner._level_one`) and in the update b' it stands for;
    scaling it out keeps Z away from underflow as :func:`.belief_q.bayes_update` does (it
    subtracts the same max over θ)."""
    return (log_pi - log_pi.amax(-1, keepdim=True).detach()).exp()


def first_argmax_outer(x: torch.Tensor) -> torch.Tensor:
    """:func:`first_argmax` over dim −2 of ``x [..., n, L]``, written as elementwise ops over
    the contiguous last dim (torch's argmax over an outer dim is not vectorised)."""
    m = x.amax(-2, keepdim=True)
    ok = x >= m - tie_tolerance(m)  # [..., n, L]
    n = x.shape[-2]
    if n > 255:
        return first_argmax(x.transpose(-1, -2))
    # the lowest index among the (near-)maxima wins: score n − a for index a, take the max
    score = torch.arange(n, 0, -1, dtype=torch.uint8, device=x.device).unsqueeze(-1)  # [n, 1]
    return n - (ok.view(torch.uint8) * score).amax(-2).long()
