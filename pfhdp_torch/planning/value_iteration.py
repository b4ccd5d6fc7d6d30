"""Leaf values: the θ-known team optimum Q*(s, a_H, a_R; θ) (docs/model.md §2.2).

For every θ at once, value iteration on the joint MDP in which both agents maximise the
shared reward r(·; θ):

    Q*(s, a_H, a_R; θ) = r(s, a_H, a_R; θ) + γ Σ_{s'} T(s' | s, a_H, a_R) V*(s'; θ)
    V*(s; θ)           = max_{a_H offered at s, a_R} Q*(s, a_H, a_R; θ)

(a game's ``action_mask_h`` says which human actions a state offers; Q* of an action it
does not offer is still its backup, finite, and never enters the max).

Terminal states are absorbing with value 0. With γ = 1 the iteration converges only
when every policy reaches a terminal state; otherwise :class:`PlanningError` is raised.
"""

from __future__ import annotations

import weakref

import torch

from ..errors import PlanningError
from ..game import CIRLGame

__all__ = ["value_iteration", "bellman_backup"]


def bellman_backup(game: CIRLGame, value: torch.Tensor) -> torch.Tensor:
    """One backup: r + γ E[V(s')], masked at terminal states.

    Args:
        value: V(s; θ), ``[state, theta]``.
    Returns:
        Q, ``[state, action_h, action_r, theta]``.
    """
    if game.is_deterministic:  # E_{s'}[V] = V(next_state)
        future = value.index_select(0, game.next_state.reshape(-1)).view(game.reward.shape)
    else:  # E_{s'}[V] = Σ_k p_k V(next_state_k):  [S, AH, AR, K, Θ] -> [S, AH, AR, Θ]
        future = (game.next_prob.unsqueeze(-1) * value[game.next_state]).sum(-2)
    q = torch.add(game.reward, future, alpha=game.gamma)
    return q.masked_fill(game.terminal[:, None, None, None], 0.0)


_CACHE: weakref.WeakKeyDictionary[CIRLGame, torch.Tensor] = weakref.WeakKeyDictionary()


def value_iteration(
    game: CIRLGame, *, tol: float | None = None, max_iter: int = 100_000
) -> torch.Tensor:
    """Q*(s, a_H, a_R; θ) for all θ at once.

    Args:
        game: the CIRL game.
        tol: stop when the sup-norm change of V falls below ``tol`` (default
            ``1e3 · eps`` of the game's dtype, times the reward scale).
        max_iter: iteration cap; exceeding it raises :class:`PlanningError`.
    Returns:
        Q*, ``[state, action_h, action_r, theta]`` in the game's dtype. With the default
        tolerance the result is cached per game object (games are immutable), so the
        algorithms of one experiment share one solve.
    """
    if tol is None and game in _CACHE:
        return _CACHE[game]
    q = _solve(game, tol=tol, max_iter=max_iter)
    if tol is None:
        _CACHE[game] = q
    return q


def _solve(game: CIRLGame, *, tol: float | None, max_iter: int) -> torch.Tensor:
    scale = max(float(game.reward.abs().max()), 1.0)
    if tol is None:
        tol = 1e3 * torch.finfo(game.dtype).eps * scale
    value = torch.zeros(game.num_states, game.num_thetas, dtype=game.dtype, device=game.device)
    hidden = None
    if game.action_mask_h is not None:  # [S, AH, 1, 1]: not offered (Q = 0 at terminal rows)
        hidden = ~(game.action_mask_h | game.terminal[:, None])[:, :, None, None]
    for _ in range(max_iter):
        q = bellman_backup(game, value)
        if hidden is not None:
            q = q.masked_fill(hidden, -torch.inf)
        new = q.flatten(1, 2).amax(1)  # V*(s; θ) = max over (offered) joint actions
        delta = float((new - value).abs().max())
        value = new
        if delta <= tol:
            return bellman_backup(game, value)
        if not torch.isfinite(new).all() or delta > 1e12 * scale:
            break
    raise PlanningError(
        f"value iteration did not converge within {max_iter} iterations "
        f"(gamma={game.gamma}, last change {delta:.3g}); with gamma = 1 every policy must "
        "reach a terminal state"
    )
