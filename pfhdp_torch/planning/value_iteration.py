"""Leaf values: the θ-known team optimum Q*(s, a_H, a_R; θ) (docs/model.md §2.2).

For every θ at once, value iteration on the joint MDP in which both agents maximise the
shared reward r(·; θ):

    Q*(s, a_H, a_R; θ) = r(s, a_H, a_R; θ) + γ Σ_{s'} T(s' | s, a_H, a_R) V*(s'; θ)
    V*(s; θ)           = max_{a_H, a_R} Q*(s, a_H, a_R; θ)

Terminal states are absorbing with value 0. With γ = 1 the iteration converges only
when every policy reaches a terminal state; otherwise :class:`PlanningError` is raised.

Gradients in the reward (docs/model.md §7.1). When ``game.reward`` requires grad, Q* is
differentiated implicitly at its fixed point, with the greedy joint policy
π*(s'; θ) = argmax_{a'} Q*(s', a'; θ) held fixed:

    dQ* = dr + γ P_π* dQ*,   (P_π* x)(s, a; θ) = Σ_{s'} T(s' | s, a) x(s', π*(s'; θ); θ)
    ⇒  ∂L/∂r = λ,   λ = g + γ P_π*ᵀ λ   (g = ∂L/∂Q*; rows of terminal states are 0)

solved in the backward pass by iterating the adjoint until it converges
(:class:`_QStarFixedPoint`). At an argmax tie the maximiser is the lowest joint-action
index among the (numerical) ties, the rule of the forward pass: the gradient is then the
one-sided derivative in the directions that keep that action best (a subgradient of the
max). For ties that hold for every reward of a feature family (ChefWorld's orderings of
the same dish, symmetric maze paths) every tied action has the same derivative in the
weights, so the weights' gradient is exact whichever is chosen. The forward values (and
the cache) of games whose reward does not require grad are unchanged.
"""

from __future__ import annotations

import weakref

import torch

from ..errors import PlanningError
from ..game import CIRLGame

__all__ = ["value_iteration", "bellman_backup"]


def bellman_backup(game: CIRLGame, value: torch.Tensor,
                   reward: torch.Tensor | None = None) -> torch.Tensor:
    """One backup: r + γ E[V(s')], masked at terminal states.

    Args:
        value: V(s; θ), ``[state, theta]``.
        reward: r to back up (default: ``game.reward``), ``[state, action_h, action_r,
            theta]``.
    Returns:
        Q, ``[state, action_h, action_r, theta]``.
    """
    reward = game.reward if reward is None else reward
    if game.is_deterministic:  # E_{s'}[V] = V(next_state)
        future = value.index_select(0, game.next_state.reshape(-1)).view(reward.shape)
    else:  # E_{s'}[V] = Σ_k p_k V(next_state_k):  [S, AH, AR, K, Θ] -> [S, AH, AR, Θ]
        future = (game.next_prob.unsqueeze(-1) * value[game.next_state]).sum(-2)
    q = torch.add(reward, future, alpha=game.gamma)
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
    if game.reward.requires_grad and torch.is_grad_enabled():
        # differentiable in the reward: never cached (the reward may change in place)
        return _QStarFixedPoint.apply(game.reward, game, tol, max_iter)
    if tol is None and game in _CACHE:
        return _CACHE[game]
    q = _solve(game, tol=tol, max_iter=max_iter)
    if tol is None:
        _CACHE[game] = q
    return q


def _greedy_action(q: torch.Tensor) -> torch.Tensor:
    """π*(s; θ): the joint action (a_H · A_R + a_R) of the greedy policy of ``q [state,
    action_h, action_r, theta]``, ties to the lowest index, ``[state, theta]``."""
    from ._common import first_argmax

    return first_argmax(q.flatten(1, 2), dim=1)


class _QStarFixedPoint(torch.autograd.Function):
    """Q* = value iteration of the game with ``reward`` (forward: the float solve of
    :func:`value_iteration`), with the implicit adjoint of the module docstring."""

    @staticmethod
    def forward(ctx, reward, game, tol, max_iter):
        q = _solve(game, tol=tol, max_iter=max_iter, reward=reward.detach())
        ctx.game, ctx.tol, ctx.max_iter = game, tol, max_iter
        ctx.save_for_backward(q)
        return q

    @staticmethod
    def backward(ctx, grad_q):
        (q,) = ctx.saved_tensors
        return _qstar_adjoint(ctx.game, q, grad_q, tol=ctx.tol, max_iter=ctx.max_iter), \
            None, None, None


def _qstar_adjoint(game: CIRLGame, q: torch.Tensor, g: torch.Tensor, *, tol: float | None,
                   max_iter: int) -> torch.Tensor:
    """λ = g + γ P_π*ᵀ λ (the module docstring), ``[state, action_h, action_r, theta]``.

    P_π*ᵀ λ(s', a'; θ) = [a' = π*(s'; θ)] Σ_{s, a, k} p_k(s, a) [s'_k = s'] λ(s, a; θ): the
    adjoint mass flows along the transitions to the greedy action of each successor.
    Converges geometrically for γ < 1 and, with γ = 1, when π* reaches a terminal state."""
    S, AH, AR, TH = q.shape
    live = (~game.terminal).to(g.dtype)[:, None, None, None]
    g = g * live  # Q* = 0 at terminal states, whatever the reward
    a_star = _greedy_action(q)  # [S, Θ]
    onehot = torch.zeros(S, AH * AR, TH, dtype=g.dtype, device=g.device)
    onehot.scatter_(1, a_star[:, None, :], 1.0)
    onehot = onehot.view(S, AH, AR, TH) * live
    nxt = game.next_state.reshape(-1)  # [S·AH·AR·K]
    prob = game.next_prob.reshape(-1, 1).to(g.dtype)  # [S·AH·AR·K, 1]
    K = game.next_state.shape[-1]
    scale = max(float(g.abs().max()), torch.finfo(g.dtype).tiny)
    tol = 1e3 * torch.finfo(g.dtype).eps * scale if tol is None else tol
    lam = g
    for _ in range(max_iter):
        # μ(s'; θ) = Σ_{s,a,k} p_k λ(s, a; θ) [s'_k = s']
        flow = (lam.unsqueeze(-2).expand(S, AH, AR, K, TH).reshape(-1, TH) * prob)
        mu = torch.zeros(S, TH, dtype=g.dtype, device=g.device).index_add_(0, nxt, flow)
        new = g + game.gamma * onehot * mu[:, None, None, :]
        delta = float((new - lam).abs().max())
        lam = new
        if delta <= tol:
            return lam
        if not torch.isfinite(new).all():
            break
    raise PlanningError(
        f"the adjoint of value iteration did not converge within {max_iter} iterations "
        f"(gamma={game.gamma}); with gamma = 1 the greedy policy must reach a terminal state")


def _solve(game: CIRLGame, *, tol: float | None, max_iter: int,
           reward: torch.Tensor | None = None) -> torch.Tensor:
    reward = game.reward if reward is None else reward
    scale = max(float(reward.abs().max()), 1.0)
    if tol is None:
        tol = 1e3 * torch.finfo(game.dtype).eps * scale
    value = torch.zeros(game.num_states, game.num_thetas, dtype=game.dtype, device=game.device)
    for _ in range(max_iter):
        q = bellman_backup(game, value, reward)
        new = q.flatten(1, 2).amax(1)  # V*(s; θ) = max over joint actions
        delta = float((new - value).abs().max())
        value = new
        if delta <= tol:
            return bellman_backup(game, value, reward)
        if not torch.isfinite(new).all() or delta > 1e12 * scale:
            break
    raise PlanningError(
        f"value iteration did not converge within {max_iter} iterations "
        f"(gamma={game.gamma}, last change {delta:.3g}); with gamma = 1 every policy must "
        "reach a terminal state"
    )
