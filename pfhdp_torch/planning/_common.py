"""Helpers shared by the depth-d planner (:mod:`.belief_q`) and its compact path
(:mod:`.compact`): the lowest-index argmax of Eq. 4, π_H⁰ scaled per joint action and the
floor of the normaliser Z that the soft robot divides by."""

from __future__ import annotations

import torch

from .._numerics import tie_tolerance

__all__ = ["first_argmax", "first_argmax_outer", "scaled_pi", "z_floor"]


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


def z_floor(dtype: torch.dtype, soft_rationality: float) -> float:
    """The floor of Z = Σ_θ b(θ) π̃(a_H | s, a_R, θ) before the soft robot's λ_R / Z:
    ``tiny · max(1, λ_R)`` (``tiny``: the smallest normal number of ``dtype``).

    Z underflows where the belief's mass sits on θ under which a_H is (numerically)
    impossible, e.g. a concentrated particle at β = 100; with the floor ``tiny`` alone,
    λ_R / Z overflowed to inf for λ_R > 1 and U · inf gave NaN utilities (the tracker then
    lost those particles). With this floor λ_R / Z ≤ 1 / tiny is finite and, since
    |U| ≤ Z · max |W⁰|, so is λ_R · U / Z."""
    if isinstance(soft_rationality, torch.Tensor):  # a floor needs no gradient
        soft_rationality = soft_rationality.detach()
    return torch.finfo(dtype).tiny * max(1.0, float(soft_rationality))
