"""Belief-space Q by depth-d hierarchical dynamic programming (Eqs. 1, 3, 4, 6, 7).

Q depends on a belief b ∈ Δ_Θ because the robot's future actions depend on it. The
library computes the depth-d recursion of docs/model.md §2.3 over a *batch* of
(state, belief) pairs:

    Q⁰(s, b, a_H, a_R, θ)   = Q*(s, a_H, a_R; θ)                                 (leaf)
    π_Hᵏ(a_H | s, b, a_R, θ) ∝ exp(β Qᵏ(s, b, a_H, a_R, θ))                      (Eq. 1)
    Wᵏ(s, b, a_R, θ)         = Σ_{a_H} π_Hᵏ(a_H | s, b, a_R, θ) Qᵏ(s, b, a_H, a_R, θ)
    utilᵏ(s, b, a_R)         = Σ_θ b(θ) Wᵏ(s, b, a_R, θ)                  (Eq. 4 objective)
    π_Rᵏ(a_R | s, b)         = softmax_{a_R}(λ_R · utilᵏ(s, b, a_R))  ("soft" robot model)
                               or [a_R = argmax_{a_R'} utilᵏ(s, b, a_R')]  ("argmax", Eq. 4)
    updateᵏ(b, s, a_R, a_H)(θ) ∝ π_Hᵏ(a_H | s, b, a_R, θ) b(θ)                     (Eq. 6)
    Qᵏ⁺¹(s, b, a_H, a_R, θ)  = r(s, a_H, a_R; θ)
                               + γ Σ_{s'} T(s' | s, a_H, a_R)
                                   · Σ_{a'} π_Rᵏ(a' | s', b') Wᵏ(s', b', a', θ),
                               b' = updateᵏ(b, s, a_R, a_H)                   (Eqs. 3, 7)

So at depth ≥ 1 the human's action moves b', which moves the robot's next action: the
pedagogical effect.

A game with a human action mask (``action_mask_h``) offers only some a_H per state: then
π_Hᵏ(a_H | s, ·) ∝ mask(s, a_H) · exp(β Qᵏ) at every level, i.e. Eq. 1's softmax of
β Qᵏ + penalty(s, a_H) (:func:`~pfhdp_torch.planning._common.mask_penalty`, a large finite
negative number where the action is not offered). Qᵏ of a masked action is still its
backup (finite) and enters W, util and the updates with weight π_H = 0. The masked game
takes the generic recursion at every depth (not the fused and compact depth-1 paths).
There is no robot mask. ``robot_model`` is the human's model of the robot *inside her
planning*: ``"soft"`` is the same soft robot (rationality λ_R) as in her tracker (Eq. 11),
so Qᵈ is smooth in b and ∂ log π_H / ∂ b ≠ 0; ``"argmax"`` is the hard reading (λ_R → ∞),
under which Qᵈ depends on b only through an argmax. The *acting* robot is argmax (Eq. 4)
either way (:class:`~pfhdp_torch.robot.BayesianRobot`). Terminal states have Q = 0. Ties
in the argmax break to the lowest action index (utilities within a few ulps of the
maximum count as ties).

Gradients (docs/model.md §7.1). β, λ_R (``soft_rationality`` as a 0-d tensor) and the
game's reward (``game.reward`` in the autograd graph, Q* then differentiated at its fixed
point by :func:`~.value_iteration.value_iteration`) may all require grad. While any of
them does (and grad mode is on) the planner takes its differentiable path: leaf tables
(and the depth-1 tables built from them) rebuilt per evaluation, the out-of-place forms of
depth 1 and the generic recursion above it, never the in-place fused or compact paths nor
tables cached across calls. Otherwise the fast paths and their numbers are unchanged.

Cost: the successor expansion multiplies the batch by A_H · A_R · K per level (K the
number of successors), so depth d costs O((A_H A_R K)^d); the leaf tables
(Q*, π_H⁰, W⁰) are precomputed once per β so depth 1 is a gather plus one small
contraction per belief.
"""

from __future__ import annotations

import math
import threading
from typing import NamedTuple

import numpy as np
import torch

from ..errors import PlanningError
from ..game import CIRLGame
from ._common import first_argmax, first_argmax_outer, mask_penalty, scaled_pi, z_floor
from .compact import SHIFT_RANGE, CompactTables, compact_loop, split_groups
from .value_iteration import value_iteration

__all__ = [
    "ActionPlan",
    "DEFAULT_ROBOT_MODEL",
    "ROBOT_MODELS",
    "BeliefQ",
    "BeliefSpacePlanner",
    "bayes_update",
    "first_argmax",
]

#: the human's model of the robot inside her planning (docs/model.md §2.3)
ROBOT_MODELS = ("soft", "argmax")
#: the default reading (chosen by measurement, see docs/claims.md)
DEFAULT_ROBOT_MODEL = "soft"


class _LeafTables(NamedTuple):
    """Depth-0 tables for one constant β (cached by the planner)."""

    log_pi: torch.Tensor  # log π_H⁰ [state, action_h, action_r, theta]
    w: torch.Tensor  # W⁰ [state, action_r, theta]
    pi: torch.Tensor  # π_H⁰, same shape as log_pi
    w_flat: torch.Tensor  # W⁰ as rows [state · action_r, theta]
    m_tables: dict  # Mᵀ of _level_one per column order, built on first use


class ActionPlan(NamedTuple):
    """The planner's outputs at one robot action per group of beliefs
    (:meth:`BeliefSpacePlanner.evaluate_at_action`).

    Attributes:
        util: the robot's Eq. 4 utility, ``[G, N, action_r]``.
        log_pi_h: log π_Hᵈ(a_H | s, b_n, a_R, θ) at the group's a_R, ``[G, N, action_h,
            theta]``.
        action_r: that a_R, ``[G]`` long.
    """

    util: torch.Tensor
    log_pi_h: torch.Tensor
    action_r: torch.Tensor


class BeliefQ(NamedTuple):
    """Depth-d belief-space quantities at a batch of (state, belief) pairs.

    Attributes:
        q: Qᵈ(s, b, a_H, a_R, θ), ``[*batch, action_h, action_r, theta]``.
        log_pi_h: log π_Hᵈ(a_H | s, b, a_R, θ) (Eq. 1), same shape as ``q``.
        w: Wᵈ(s, b, a_R, θ) = Σ_{a_H} π_H Q, ``[*batch, action_r, theta]``.
        util: the robot's Eq. 4 utility Σ_θ b(θ) Wᵈ, ``[*batch, action_r]``.
    """

    q: torch.Tensor
    log_pi_h: torch.Tensor
    w: torch.Tensor
    util: torch.Tensor


def _m_transposed(pi0: torch.Tensor, w_n: torch.Tensor, inner: bool) -> torch.Tensor:
    """Mᵀ with M = π_H⁰(a_H|s,a_R,θ) W⁰(s'_k, a_R', θ) (see BeliefSpacePlanner._level_one).

    Args:
        pi0: ``[*G, AH, AR, Θ]``; w_n: W⁰ at the successors, ``[*G, AH, AR, K, AR', Θ]``.
        inner: column order (a_H, a_R, k, a_R') if True, else (a_R', a_H, a_R, k).
    Returns:
        ``[*G, Θ, AH·AR·K·AR']``.
    """
    if inner:
        m = pi0[..., None, None, :] * w_n  # [*G, AH, AR, K, AR', Θ]
    else:
        m = pi0[..., None, :].unsqueeze(-5) * w_n.movedim(-2, -5)  # [*G, AR', AH, AR, K, Θ]
    return m.reshape(*m.shape[:-5], -1, m.shape[-1]).transpose(-1, -2)


def _m_soft_transposed(pi_s: torch.Tensor, w_n: torch.Tensor) -> torch.Tensor:
    """[M | π̃]ᵀ for the soft robot model: M[a_H, a_R, k, a_R', θ] = π̃(a_H|s,a_R,θ) W⁰(s'_k, a_R', θ)
    followed by the AH·AR columns π̃(a_H|s,a_R,θ), so that one matmul with the beliefs
    gives both Z·util and Z (Z = Σ_θ b(θ) π̃(a_H|s,a_R,θ)).

    Args:
        pi_s: :func:`scaled_pi` of π_H⁰, ``[*G, AH, AR, Θ]``; w_n: W⁰ at the successors,
            ``[*G, AH, AR, K, AR', Θ]``.
    Returns:
        ``[*G, Θ, AR'·AH·AR·K + AH·AR]``; the M columns in the order (a_R', a_H, a_R, k), so
        that the softmax over a_R' reduces over an outer (vectorised) dim.
    """
    m = pi_s[..., None, :].unsqueeze(-5) * w_n.movedim(-2, -5)  # [*G, AR', AH, AR, K, Θ]
    m = m.reshape(*m.shape[:-5], -1, m.shape[-1])
    z = pi_s.reshape(*pi_s.shape[:-3], -1, pi_s.shape[-1])  # [*G, AH·AR, Θ]
    return torch.cat([m, z], -2).transpose(-1, -2)


def _m_wide(pi_s: torch.Tensor, w_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The tables of the wide depth-1 path (:meth:`BeliefSpacePlanner._level_one_wide`).

    Args:
        pi_s: π̃ = :func:`scaled_pi` of π_H⁰, ``[*G, AH, AR, Θ]``; w_n: W⁰ at the
            successors, ``[*G, AH, AR, K, AR', Θ]``.
    Returns:
        ``[M | π̃]`` ``[*G, AH·AR·K·AR' + AH·AR, Θ]`` with M[(a_H, a_R, k, a'), θ] =
        π̃(a_H|s,a_R,θ) W⁰(s'_k, a', θ) followed by the rows π̃(a_H|s,a_R,θ), and W⁰ at the
        successors as ``[*G, AH·AR·K, Θ, AR']``.
    """
    g = pi_s.shape[:-3]
    th = pi_s.shape[-1]
    m = (pi_s[..., None, None, :] * w_n).reshape(*g, -1, th)
    z = pi_s.reshape(*g, -1, th)
    w_t = w_n.transpose(-1, -2).reshape(*g, -1, th, w_n.shape[-2])
    return torch.cat([m, z], -2).contiguous(), w_t.contiguous()


def bayes_update(
    belief: torch.Tensor, log_lik: torch.Tensor
) -> torch.Tensor:
    """b'(θ) ∝ exp(log_lik(θ)) b(θ), normalised over the last (theta) dimension (Eq. 6).

    Args:
        belief: ``[*batch, theta]``.
        log_lik: ``[*batch, theta]`` (broadcastable).
    """
    # product form keeps exact zeros of b; subtracting the max keeps exp() in range
    lik = (log_lik - log_lik.amax(-1, keepdim=True)).exp()
    post = belief * lik
    return post / post.sum(-1, keepdim=True).clamp_min(torch.finfo(post.dtype).tiny)


class BeliefSpacePlanner:
    """Vectorised depth-d belief-space recursion over batches of (state, belief).

    Holds configuration and caches only (the game, Q*, and the leaf tables per β); the
    math is in :meth:`evaluate`.

    Args:
        game: the CIRL game.
        depth: recursion depth d ≥ 0 (d = 0: no pedagogy, Q = Q*).
        qstar: precomputed Q* ``[state, action_h, action_r, theta]`` (else solved here).
        robot_model: the human's model of the robot's next actions inside the recursion:
            ``"soft"`` (π_R = softmax(λ_R · util), the tracker's robot) or ``"argmax"``.
        soft_rationality: λ_R of the soft robot model (ignored by ``"argmax"``): a number,
            or a 0-d tensor that may require grad (then the planner takes its
            differentiable path, see the module docstring).

    A planner over a Q* in the autograd graph (a reward that requires grad) caches its
    leaf tables in that graph for its lifetime: build one per evaluation of the
    parameters (as :mod:`pfhdp_torch.inference.likelihoods` does), or keep the graph for
    a second backward pass.
    """

    def __init__(self, game: CIRLGame, *, depth: int = 1, qstar: torch.Tensor | None = None,
                 robot_model: str = DEFAULT_ROBOT_MODEL,
                 soft_rationality: float | torch.Tensor = 20.0):
        if not isinstance(depth, int) or isinstance(depth, bool) or depth < 0:
            raise PlanningError(f"depth must be an integer ≥ 0, got {depth!r}")
        if robot_model not in ROBOT_MODELS:
            raise PlanningError(f"robot_model must be one of {ROBOT_MODELS}, got {robot_model!r}")
        self.game = game
        self.depth = depth
        self.robot_model = robot_model
        self.soft_rationality = check_rationality(soft_rationality, "soft_rationality",
                                                  game.dtype, PlanningError)
        self.qstar = (value_iteration(game) if qstar is None
                      else qstar.to(device=game.device, dtype=game.dtype))
        if self.qstar.shape != game.reward.shape:
            raise PlanningError(
                f"qstar must have shape {tuple(game.reward.shape)} "
                f"[state, action_h, action_r, theta], got {tuple(self.qstar.shape)}"
            )
        # Q* in the autograd graph (a reward that requires grad): the differentiable path
        self._qstar_in_graph = self.qstar.requires_grad or game.reward.requires_grad
        self._leaf_cache: dict[float, _LeafTables] = {}
        #: the human's action mask as a penalty on β Q, [S, AH] (None: every action offered)
        self._pen = mask_penalty(game)
        self._pen4 = None if self._pen is None else self._pen[:, :, None, None]
        self._grad_entry = None  # (β tensor, its tables) within one evaluate_grouped call
        self._has_terminal = bool(game.terminal.any())
        self._robot_inert = None  # decided on first use (robot_inert)
        # row of W⁰(s', ·) in the flattened [state · action_r, theta] table, per successor
        self._succ_rows = game.next_state * game.num_actions_r  # [S, AH, AR, K]

    def in_graph(self, beta=None, belief: torch.Tensor | None = None) -> bool:
        """Whether an evaluation takes the differentiable path: grad mode is on and β, the
        belief, λ_R, the reward or Q* requires grad (see the module docstring)."""
        if not torch.is_grad_enabled():
            return False
        lam = self.soft_rationality
        return bool(self._qstar_in_graph
                    or (isinstance(lam, torch.Tensor) and lam.requires_grad)
                    or (isinstance(beta, torch.Tensor) and beta.requires_grad)
                    or (belief is not None and belief.requires_grad))

    @property
    def robot_inert(self) -> bool:
        """Whether the robot's action moves nothing the human's policy depends on: T(s' |
        s, a_H, a_R) is the same for every a_R and r(s, a_H, a_R; θ) = f(s, a_H; θ) +
        g(s, a_R; θ) (to round-off), as in an observer game whose learner only guesses
        θ. Then Eq. 1's softmax over a_H sheds g, π_Hᵏ and so b' do not depend on a_R at
        any level, and the depth-k recursion (k ≥ 2) expands the successors of one a_R
        instead of all |A_R|: |A_R| times less work, the same numbers to round-off.
        Decided once per planner (``PFHDP_ROBOT_INERT=0`` turns it off)."""
        if self._robot_inert is None:
            self._robot_inert = _is_robot_inert(self.game)
        return self._robot_inert

    @property
    def has_terminal(self) -> bool:
        """Whether the game has terminal states (rewards and values are masked there)."""
        return self._has_terminal

    def with_robot_model(self, robot_model: str | None = None,
                         soft_rationality: float | None = None) -> BeliefSpacePlanner:
        """This planner with another model of the robot (``None``: keep this one's).

        Returns ``self`` when nothing changes; otherwise a planner of the same game, depth
        and Q* that shares this one's leaf-table cache (the leaves do not depend on the
        robot model)."""
        rm = self.robot_model if robot_model is None else robot_model
        lam = self.soft_rationality if soft_rationality is None else soft_rationality
        if rm == self.robot_model and _same_rationality(lam, self.soft_rationality):
            return self
        new = BeliefSpacePlanner(self.game, depth=self.depth, qstar=self.qstar,
                                 robot_model=rm, soft_rationality=lam)
        new._leaf_cache = self._leaf_cache
        return new

    # ----------------------------------------------------------------- leaves
    _LEAF_CACHE_SIZE = 8

    def leaf_tables(self, beta: float) -> tuple[torch.Tensor, torch.Tensor]:
        """(log π_H⁰ ``[state, action_h, action_r, theta]``, W⁰ ``[state, action_r, theta]``)
        for a constant β (cached for the last few β)."""
        entry = self._leaf_entry(beta)
        return entry.log_pi, entry.w

    def _leaf_entry(self, beta):
        if isinstance(beta, torch.Tensor) and beta.requires_grad:
            # a 0-d β in the graph: the tables of every state, built once per evaluation
            # (a table over S states is cheaper than one per (state, belief) row); never
            # reused across calls, whose β may have been changed in place
            hit = self._grad_entry
            if hit is None or not _same_rationality(hit[0], beta):
                b = beta.to(self.qstar.dtype)
                log_pi = torch.log_softmax(self._masked(b * self.qstar), dim=1)
                pi = log_pi.exp()
                w = (pi * self.qstar).sum(1)
                hit = (beta, _LeafTables(log_pi, w, pi, w.reshape(-1, w.shape[-1]), {}))
                self._grad_entry = hit
            return hit[1]
        key = float(beta)
        if self._qstar_in_graph:
            # tables in Q*'s graph are kept apart from tables built without grad
            key = (key, torch.is_grad_enabled())
        hit = self._leaf_cache.get(key)
        if hit is None:
            log_pi = torch.log_softmax(self._masked(float(beta) * self.qstar), dim=1)  # Eq. 1
            pi = log_pi.exp()
            w = (pi * self.qstar).sum(1)
            hit = _LeafTables(log_pi, w, pi, w.reshape(-1, w.shape[-1]), {})
            if len(self._leaf_cache) >= self._LEAF_CACHE_SIZE:
                self._leaf_cache.pop(next(iter(self._leaf_cache)))
            self._leaf_cache[key] = hit
        return hit

    def _masked(self, logits: torch.Tensor, state: torch.Tensor | None = None,
                n_dim: bool = False) -> torch.Tensor:
        """β Q + the mask's penalty (:func:`~._common.mask_penalty`) before Eq. 1's softmax
        over a_H: ``logits [S, AH, AR, Θ]`` (``state`` None), ``[*G, AH, AR, Θ]`` at
        ``state [*G]``, or ``[*G, N, AH, AR, Θ]`` with ``n_dim``. Unchanged without a mask."""
        if self._pen is None:
            return logits
        if state is None:
            return logits + self._pen4
        pen = _take(self._pen4, state)  # [*G, AH, 1, 1]
        return logits + (pen.unsqueeze(-4) if n_dim else pen)

    _M_TABLE_MAX = 1 << 23  # elements (32 MiB in float32) of one precomputed M table

    def _m_table(self, entry, inner: bool):
        """Mᵀ of :meth:`_level_one` for every state, ``[state, theta, L]``, cached with the
        leaf tables of one β; ``None`` when the game is too large to keep it."""
        key = "m_inner" if inner else "m_outer"
        cache = entry.m_tables
        if key not in cache:
            game = self.game
            S, TH = game.num_states, game.num_thetas
            size = S * TH * game.next_state[0].numel() * game.num_actions_r
            if size > self._M_TABLE_MAX:
                cache[key] = None
            else:
                w_n = entry.w_flat.view(S, -1, TH)[game.next_state]  # [S, AH, AR, K, AR', Θ]
                cache[key] = _m_transposed(entry.pi, w_n, inner).contiguous()
        return cache[key]

    def _state_tables(self, entry, key: str, build):
        """``build(π̃ [state, AH, AR, Θ], W⁰ at the successors [state, AH, AR, K, AR', Θ])``
        for every state, cached under ``key`` with the leaf tables of one β; ``None`` when
        the game is too large to keep an [M | π̃] table."""
        cache = entry.m_tables
        if key not in cache:
            game = self.game
            S, TH = game.num_states, game.num_thetas
            AH, AR = game.num_actions_h, game.num_actions_r
            size = S * TH * (game.next_state[0].numel() * AR + AH * AR)
            if size > self._M_TABLE_MAX:
                cache[key] = None
            else:
                w_n = entry.w_flat.view(S, -1, TH)[game.next_state]  # [S, AH, AR, K, AR', Θ]
                cache[key] = build(scaled_pi(entry.log_pi), w_n)
        return cache[key]

    def _soft_tables(self, entry):
        """([M | π̃]ᵀ ``[state, Θ, L + AH·AR]``, W⁰ at the successors ``[state, AH, AR, K,
        AR', Θ]``) for the soft depth-1 step, cached with the leaf tables of one β;
        ``None`` when the game is too large to keep them."""
        return self._state_tables(entry, "soft", lambda pi_s, w_n: (
            _m_soft_transposed(pi_s, w_n).contiguous(), w_n.contiguous()))

    def _leaf(self, state, beta, need_q: bool = True):
        """(Q⁰, log π_H⁰, W⁰) at ``state [*G]`` with a broadcast particle dim:
        ``[*G, 1, AH, AR, Θ]`` and ``[*G, 1, AR, Θ]`` (Q⁰, π⁰ are None unless ``need_q``)."""
        if _is_scalar(beta):
            entry = self._leaf_entry(beta)
            log_pi, w = entry.log_pi, entry.w
            if not need_q:
                return None, None, _take(w, state).unsqueeze(-3)
            return (_take(self.qstar, state).unsqueeze(-4), _take(log_pi, state).unsqueeze(-4),
                    _take(w, state).unsqueeze(-3))
        q = _take(self.qstar, state)  # [*G, AH, AR, Θ]
        log_pi = torch.log_softmax(self._masked(beta[..., None, None, None] * q, state), dim=-3)
        w = (log_pi.exp() * q).sum(-3)
        return q.unsqueeze(-4), log_pi.unsqueeze(-4), w.unsqueeze(-3)

    def _level(self, k: int, state, belief, beta, need_q: bool = True):
        """(Qᵏ, log π_Hᵏ, Wᵏ) in *grouped* layout.

        ``state [*G]`` is shared by the ``N`` beliefs ``belief [*G, N, Θ]`` of its group
        (a particle set, or N = 1). Returns ``[*G, N|1, AH, AR, Θ]`` (twice) and
        ``[*G, N|1, AR, Θ]``; a size-1 N dim means "the same for every belief" (leaves).
        Successor states depend on the state only, so the leaf values of all successors
        are gathered once per group and contracted with all N beliefs by one matmul.
        """
        if k == 0:
            return self._leaf(state, beta, need_q)
        if k == 1 and self._pen is None:  # (a masked game takes the generic recursion)
            soft = self.robot_model == "soft"
            if belief.shape[-2] > (4 if soft else self._WIDE_MIN_ARGMAX):
                return self._level_one_wide(state, belief, beta, soft,
                                            graph=self.in_graph(beta, belief))
            if soft:
                return self._level_one_soft(state, belief, beta)
            return self._level_one(state, belief, beta)
        game = self.game
        log_pi_prev = self._level(k - 1, state, belief, beta)[1]
        # a robot-inert game (T and π_H ignore a_R, :attr:`robot_inert`): one a_R column
        # stands for all of them below, and the future is broadcast over a_R at the end
        inert = self.robot_inert
        if inert:
            log_pi_prev = log_pi_prev[..., :1, :]
        # Eq. 6 at level k-1 for every (a_H, a_R): b'(θ) ∝ π_H^{k-1}(a_H|s,b,a_R,θ) b(θ)
        b_next = bayes_update(belief[..., None, None, :], log_pi_prev)  # [*G, N, AH, AR, Θ]
        nxt = _take(game.next_state, state)  # [*G, AH, AR, K]
        prob = _take(game.next_prob, state)  # [*G, AH, AR, K]
        if inert:
            nxt, prob = nxt[..., :1, :], prob[..., :1, :]
        K = nxt.shape[-1]
        b_succ = b_next.movedim(-4, -2).unsqueeze(-3)  # [*G, AH, AR, 1, N, Θ]
        b_succ = b_succ.expand(*nxt.shape, *b_succ.shape[-2:])  # [*G, AH, AR, K, N, Θ]
        beta_succ = beta if _is_scalar(beta) else beta[..., None, None, None].expand(nxt.shape)
        w_succ = self._level(k - 1, nxt, b_succ, beta_succ, need_q=False)[2]
        w_succ = w_succ.expand(*b_succ.shape[:-1], *w_succ.shape[-2:])  # [*G,AH,AR,K,N,AR',Θ]
        # the robot's Eq. 4 utility at (s', b'): Σ_θ b'(θ) W^{k-1}(s', b', a_R', θ)
        util_succ = (w_succ @ b_succ.unsqueeze(-1)).squeeze(-1)  # [*G, AH, AR, K, N, AR']
        if self.robot_model == "soft":
            # V^{k-1}(s', b', θ) = Σ_a' softmax(λ_R · util)(a') W^{k-1}(s', b', a', θ)
            p_r = torch.softmax(self.soft_rationality * util_succ, -1)
            v = (p_r.unsqueeze(-2) @ w_succ).squeeze(-2)  # [*G, AH, AR, K, N, Θ]
        else:
            # V^{k-1}(s', b', θ) = W^{k-1}(s', b', robot^{k-1}(s', b'), θ)       (Eq. 4)
            a_star = first_argmax(util_succ)
            idx = a_star[..., None, None].expand(*a_star.shape, 1, w_succ.shape[-1])
            v = w_succ.gather(-2, idx).squeeze(-2)  # [*G, AH, AR, K, N, Θ]
        # Eq. 3/7: Q^k = r + γ Σ_{s'} T(s'|s,a_H,a_R) V^{k-1}(s', b', θ)
        if K == 1:
            future = v.squeeze(-3)  # deterministic game: p = 1
        else:
            future = (prob[..., None, None] * v).sum(-3)  # [*G, AH, AR, N, Θ]
        # (robot-inert: future [*G, AH, 1, N, Θ] broadcasts over a_R)
        q = _take(game.reward, state).unsqueeze(-2) + game.gamma * future  # [*G, AH, AR, N, Θ]
        q = q.movedim(-2, -4)  # [*G, N, AH, AR, Θ]
        if self._has_terminal:
            q = q.masked_fill(_take(game.terminal, state)[..., None, None, None, None], 0.0)
        b_ = beta if _is_scalar(beta) else beta[..., None, None, None, None]
        log_pi = torch.log_softmax(self._masked(b_ * q, state, n_dim=True), dim=-3)  # Eq. 1
        w = (log_pi.exp() * q).sum(-3)  # [*G, N, AR, Θ]
        return q, log_pi, w

    def _level_one(self, state, belief, beta):
        """Depth 1 with the linear-in-b structure (docs/model.md §2.3): for b' = update⁰(b, ·),

            Σ_θ b'(θ) W⁰(s', a_R', θ) = (1/Z) Σ_θ b(θ) [π_H⁰(a_H|s,a_R,θ) W⁰(s', a_R', θ)],

        and Z > 0 does not change the argmax, so the robot's next action at every
        (a_H, a_R, s') for all N beliefs is one matmul ``belief [*G, N, Θ] @ M [*G, Θ, ·]``
        with M built per state from the leaf tables. Same results as the generic recursion.
        """
        game = self.game
        nxt = _take(game.next_state, state)  # [*G, AH, AR, K]
        AH, AR, K = nxt.shape[-3:]
        TH = belief.shape[-1]
        const = _is_scalar(beta)  # one β: per-state tables (cached unless in the graph)
        A2 = game.num_actions_r
        L = AH * AR * K * A2
        # M[a_H, a_R, k, a_R', θ] = π_H⁰(a_H | s, a_R, θ) W⁰(s'_k, a_R', θ); the unnormalised
        # Eq. 4 utility of the robot's next action is belief @ Mᵀ for all N beliefs at once.
        # Few beliefs: a_R' last, argmax over the inner dim; many: a_R' leading, so that the
        # argmax reduces over an outer (vectorised) dim.
        inner = belief.shape[-2] * L <= 8192
        if const:
            entry = self._leaf_entry(beta)
            w_flat = entry.w_flat
            m_t = self._m_table(entry, inner)  # [S, Θ, L] or None when too large to keep
            if m_t is not None:
                m_t = _take(m_t, state)  # Mᵀ at s: [*G, Θ, L]
            else:
                pi0 = _take(entry.pi, state)  # π_H⁰: [*G, AH, AR, Θ]
                w_n = _take(w_flat.view(game.num_states, -1, TH), nxt)  # [*G,AH,AR,K,AR',Θ]
        else:
            pi0 = self._leaf(state, beta)[1].squeeze(-4).exp()
            beta_succ = beta[..., None, None, None].expand(nxt.shape)
            w_n = self._leaf(nxt, beta_succ, need_q=False)[2].squeeze(-3)
        if not const or m_t is None:
            m_t = _m_transposed(pi0, w_n, inner)
        util_succ = belief @ m_t  # [*G, N, L]
        if inner:
            a_star = first_argmax(util_succ.view(*belief.shape[:-1], AH, AR, K, A2))
        else:
            util_succ = util_succ.view(*belief.shape[:-1], A2, AH * AR * K)
            a_star = first_argmax_outer(util_succ).view(*belief.shape[:-1], AH, AR, K)
        if const:  # V⁰(s', b', θ) = W⁰(s', a*, θ): rows of the flattened table
            rows = _take(self._succ_rows, state).unsqueeze(-4) + a_star  # [*G, N, AH, AR, K]
            v = _take(w_flat, rows)  # [*G, N, AH, AR, K, Θ]
        else:
            w_e = w_n.unsqueeze(-6).expand(*a_star.shape, A2, TH)
            idx = a_star[..., None, None].expand(*a_star.shape, 1, TH)
            v = w_e.gather(-2, idx).squeeze(-2)
        return self._close_level_one(state, v, beta, const)

    def _level_one_soft(self, state, belief, beta):
        """Depth 1 with the soft robot model and the linear-in-b structure: for
        b' = update⁰(b, s, a_R, a_H),

            util(s'_k, b', a_R') = Σ_θ b'(θ) W⁰(s'_k, a_R', θ)
                                 = [b @ M](a_R', a_H, a_R, k) / Z(a_H, a_R),
            Z(a_H, a_R) = Σ_θ b(θ) π̃(a_H | s, a_R, θ) > 0,

        with π̃ = π_H⁰ up to a positive factor per (a_H, a_R) (:func:`scaled_pi`). A softmax,
        unlike an argmax, needs the normalised utility, so Z is divided back; one matmul of
        ``belief [*G, N, Θ]`` with ``[M | π̃]ᵀ [*G, Θ, L + AH·AR]`` gives both. Then
        V⁰(s'_k, b', θ) = Σ_{a'} softmax(λ_R · util)(a') W⁰(s'_k, a', θ), one batched
        contraction over a' for all N beliefs. Same results as the generic recursion.
        """
        game = self.game
        nxt = _take(game.next_state, state)  # [*G, AH, AR, K]
        AH, AR, K = nxt.shape[-3:]
        TH = belief.shape[-1]
        A2 = game.num_actions_r
        L = AH * AR * K * A2
        const = _is_scalar(beta)  # one β: per-state tables (cached unless in the graph)
        tables = None
        if const:
            entry = self._leaf_entry(beta)
            tables = self._soft_tables(entry)
            if tables is not None:
                m_t, w_n = _take(tables[0], state), _take(tables[1], state)
            else:
                w_n = _take(entry.w_flat.view(game.num_states, -1, TH), nxt)
                m_t = _m_soft_transposed(scaled_pi(_take(entry.log_pi, state)), w_n)
        else:
            log_pi0 = self._leaf(state, beta)[1].squeeze(-4)  # [*G, AH, AR, Θ]
            beta_succ = beta[..., None, None, None].expand(nxt.shape)
            w_n = self._leaf(nxt, beta_succ, need_q=False)[2].squeeze(-3)  # [*G,AH,AR,K,AR',Θ]
            m_t = _m_soft_transposed(scaled_pi(log_pi0), w_n)
        few = belief.shape[-2] <= 4  # tiny matrices: broadcast products beat batched matmuls
        if few:
            um = (belief.unsqueeze(-1) * m_t.unsqueeze(-3)).sum(-2)  # [*G, N, L + AH·AR]
        else:
            um = belief @ m_t
        bshape = belief.shape[:-1]
        z = um[..., L:].clamp_min(z_floor(um.dtype, self.soft_rationality))  # Z [*G, N, AH·AR]
        util = um[..., :L].view(*bshape, A2, AH, AR, K) / z.view(*bshape, 1, AH, AR, 1)
        # π_R(a' | s'_k, b') over the outer a' dim (torch's softmax over a short last dim
        # is an order of magnitude slower)
        p_r = torch.softmax(self.soft_rationality * util, -4).view(*bshape, A2, AH * AR * K)
        # V⁰(s'_k, b', θ) = Σ_{a'} π_R(a') W⁰(s'_k, a', θ), with j = (a_H, a_R, k)
        w_j = w_n.reshape(*w_n.shape[:-5], AH * AR * K, A2, TH)  # [*G, J, AR', Θ]
        if few:
            v = (p_r.unsqueeze(-1) * w_j.transpose(-2, -3).unsqueeze(-4)).sum(-3)
        else:
            v = torch.einsum("...naj,...jat->...njt", p_r, w_j)
        v = v.view(*bshape, AH, AR, K, TH)  # [*G, N, AH, AR, K, Θ]
        return self._close_level_one(state, v, beta, const)

    #: the wide path of depth 1 applies from this many beliefs per group on (argmax reading;
    #: the soft reading from 5); below it the broadcast forms are cheaper
    _WIDE_MIN_ARGMAX = 8
    #: elements of the largest intermediate of one chunk of groups in the wide path (the
    #: chunk's working set then stays in the core's cache)
    _WIDE_CHUNK = 1 << 19

    def _wide_tables(self, entry):
        """Per-state tables of :meth:`_level_one_wide` for one β, cached with its leaf tables
        (``None`` when the game is too large to keep them): ``[M | π̃]`` rows
        ``[state, AH·AR·K·AR' + AH·AR, Θ]`` (:func:`_m_wide`) and W⁰ at the successors
        ``[state, AH·AR·K, Θ, AR']``."""
        return self._state_tables(entry, "wide", _m_wide)

    def _level_one_wide(self, state, belief, beta, soft: bool, graph: bool = False):
        """Depth 1 for many beliefs per group (a particle set), either reading of the robot:
        the same numbers as :meth:`_level_one_soft` / :meth:`_level_one` (up to the order of
        float sums), computed with the belief dim N innermost and in chunks of groups.

        Per group (state s, beliefs b_n), with j = (a_H, a_R, k) and s'_j its successor:

            U[j, a', n] = Σ_θ M[j, a', θ] b_n(θ),  M = π̃(a_H|s,a_R,θ) W⁰(s'_j, a', θ)  (matmul)
            Z[a_H, a_R, n] = Σ_θ π̃(a_H|s,a_R,θ) b_n(θ)             (same matmul, extra rows)
            util(s'_j, b'_n, a') = U / Z                          (b' = update⁰(b_n, s, a_R, a_H))
            soft:   V⁰[j, θ, n] = Σ_{a'} softmax_{a'}(λ_R util)[j, a', n] W⁰(s'_j, a', θ)  (bmm)
            argmax: V⁰[j, θ, n] = W⁰(s'_j, argmax_{a'} U[j, a', n], θ)              (gather)

        then :meth:`_close_level_one` in the same layout. Every elementwise op and reduction
        then runs over the contiguous N dim, the contraction over a' is one batched matmul of
        ``[Θ, AR'] @ [AR', N]`` per (group, j), and no ``[*G, N, AH, AR, K, AR', Θ]`` product
        is formed. Groups are processed in chunks (``_WIDE_CHUNK`` elements of U each) whose
        outputs go straight into the result tensors. Without autograd, either reading takes
        :meth:`_fused_loop` instead (the same numbers in fewer passes over memory).

        Returns ``(Q¹, log π_H¹, W¹, util¹)``: ``[*G, N, AH, AR, Θ]`` (twice, views of
        ``[*G, AH, AR, Θ, N]`` tensors), ``[*G, N, AR, Θ]`` and ``[*G, N, AR]``.
        """
        game = self.game
        gshape, (N, TH) = state.shape, belief.shape[-2:]
        state = state.reshape(-1)
        belief = belief.reshape(-1, N, TH)
        G = state.shape[0]
        AH, AR, K = game.next_state.shape[1:]
        A2, J = AR, AH * AR * K
        L = J * A2
        const = _is_scalar(beta)
        tables = self._wide_tables(self._leaf_entry(beta)) if const else None
        if not const:
            beta = beta.reshape(-1)
        dtype = belief.dtype
        grad = graph or torch.is_grad_enabled() and (
            belief.requires_grad or (isinstance(beta, torch.Tensor) and beta.requires_grad)
            or (tables is not None and tables[0].requires_grad))
        dev = belief.device
        q = torch.empty(G, AH, AR, TH, N, dtype=dtype, device=dev)
        log_pi = torch.empty_like(q)
        w = torch.empty(G, AR, TH, N, dtype=dtype, device=dev)
        util = torch.empty(G, AR, N, dtype=dtype, device=dev)
        if not grad and self._FUSED:
            self._fused_loop(state, belief, beta, full=(q, log_pi, w, util))
        else:
            step = G if grad else max(1, self._WIDE_CHUNK // (N * (L + AH * AR)))
            parts = []
            for lo in range(0, G, step):
                hi = min(G, lo + step)
                s_c = state[lo:hi]
                b_c = beta if const else beta[lo:hi]
                if tables is not None:
                    m_c, w_c = _take(tables[0], s_c), _take(tables[1], s_c)
                else:
                    m_c, w_c = self._wide_tables_at(s_c, b_c)
                out = None if grad else (q[lo:hi], log_pi[lo:hi], w[lo:hi], util[lo:hi])
                parts.append(self._wide_chunk(s_c, belief[lo:hi], b_c, m_c, w_c, soft, out))
            if grad:
                q, log_pi, w, util = parts[0]
        q = q.permute(0, 4, 1, 2, 3).reshape(*gshape, N, AH, AR, TH)
        log_pi = log_pi.permute(0, 4, 1, 2, 3).reshape(*gshape, N, AH, AR, TH)
        w = w.permute(0, 3, 1, 2).reshape(*gshape, N, AR, TH)
        util = util.transpose(1, 2).reshape(*gshape, N, AR)
        return q, log_pi, w, util

    def w_at_theta(self, state: torch.Tensor, belief: torch.Tensor,
                   beta: float | torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        """Wᵈ(s, b_n, a_R, θ_n) for N beliefs per state, each at its own θ_n: what the final
        policy (Eq. 18) needs.

        Args:
            state: ``[G]`` long; belief: ``[G, N, Θ]``; theta: ``[N]`` long; beta: as
                :meth:`evaluate`.
        Returns:
            ``[G, N, action_r]``; the numbers of ``evaluate_grouped(...).w`` at θ_n (up to the
            order of float sums). At depth 1 with one constant β only the θ_n column of the
            contraction over a' and of Eqs. 3 and 1 is computed (Θ times less of that work);
            otherwise it evaluates every θ and gathers.
        """
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        theta = torch.as_tensor(theta, dtype=torch.long, device=self.game.device)
        const = isinstance(beta, (int, float)) or (
            isinstance(beta, torch.Tensor) and beta.dim() == 0 and not beta.requires_grad)
        if (self.depth != 1 or not const or state.dim() != 1 or self._pen is not None
                or self.in_graph(beta, belief)):
            w = self.evaluate_grouped(state, belief, beta).w  # [G, N, AR, Θ]
            idx = theta[None, :, None, None].expand(*w.shape[:-1], 1)
            return w.gather(-1, idx).squeeze(-1)
        beta = float(beta)
        tables = self._wide_tables(self._leaf_entry(beta))
        game = self.game
        G, N = belief.shape[:2]
        AH, AR, K = game.next_state.shape[1:]
        L = AH * AR * K * AR
        out = torch.empty(G, AR, N, dtype=belief.dtype, device=belief.device)
        step = max(1, self._WIDE_CHUNK // (N * (L + AH * AR)))
        for lo in range(0, G, step):
            s_c = state[lo:lo + step]
            if tables is not None:
                m_c, w_c = _take(tables[0], s_c), _take(tables[1], s_c)
            else:
                m_c, w_c = self._wide_tables_at(s_c, beta)
            self._w_at_theta_chunk(s_c, belief[lo:lo + step], beta, theta, m_c, w_c,
                                   out[lo:lo + step])
        return out.transpose(1, 2)

    def _w_at_theta_chunk(self, state, belief, beta, theta, m_rows, w_rows, out):
        """One chunk of :meth:`w_at_theta` (the layouts of :meth:`_wide_chunk`), written
        into ``out [C, AR, N]``."""
        game = self.game
        C, N = belief.shape[:2]
        AH, AR, K = game.next_state.shape[1:]
        soft = self.robot_model == "soft"
        nxt = self._next_robot(m_rows, belief.transpose(-1, -2), soft)
        w_th = w_rows.index_select(2, theta)  # W⁰(s'_j, a', θ_n): [C, J, N, AR']
        if soft:  # V⁰(s'_j, b', θ_n) = Σ_{a'} π_R(a') W⁰(s'_j, a', θ_n): [C, J, N]
            v = (w_th.transpose(-1, -2) * nxt).sum(-2)
        else:
            v = w_th.gather(-1, nxt.unsqueeze(-1)).squeeze(-1)
        v = v.view(C, AH, AR, K, N)
        if K == 1:
            future = v.squeeze(3)
        else:
            future = (_take(game.next_prob, state)[..., None] * v).sum(3)
        r = _take(game.reward, state).index_select(-1, theta)  # [C, AH, AR, N]
        q = torch.add(r, future, alpha=game.gamma)  # Eqs. 3, 7 at θ_n
        if self._has_terminal:
            q = q.masked_fill_(_take(game.terminal, state).view(C, 1, 1, 1), 0.0)
        log_pi = torch.log_softmax(q if beta == 1.0 else beta * q, 1)  # Eq. 1 over a_H
        torch.sum(log_pi.exp_().mul_(q), 1, out=out)

    def _wide_tables_at(self, state, beta):
        """The rows of :meth:`_wide_tables` at ``state [C]`` for β that is not cached there
        (per-group β, or a game too large to keep the tables)."""
        game = self.game
        TH = game.num_thetas
        nxt = _take(game.next_state, state)  # [C, AH, AR, K]
        if _is_scalar(beta):
            entry = self._leaf_entry(beta)
            w_n = _take(entry.w_flat.view(game.num_states, -1, TH), nxt)
            log_pi0 = _take(entry.log_pi, state)
        else:
            log_pi0 = self._leaf(state, beta)[1].squeeze(-4)  # [C, AH, AR, Θ]
            beta_succ = beta[..., None, None, None].expand(nxt.shape)
            w_n = self._leaf(nxt, beta_succ, need_q=False)[2].squeeze(-3)
        return _m_wide(scaled_pi(log_pi0), w_n)

    def _next_robot(self, m_rows, b_t, soft: bool) -> torch.Tensor:
        """The human's model of the robot's next action at every successor s'_j and updated
        belief b'_n (:meth:`_level_one_wide`): ``m_rows [C, L + AH·AR, Θ]``, ``b_t [C, Θ,
        N]`` → π_R(a' | s'_j, b'_n) ``[C, J, AR', N]`` (soft) or the argmax a* ``[C, J, N]``."""
        game = self.game
        C, N = b_t.shape[0], b_t.shape[-1]
        AH, AR, K = game.next_state.shape[1:]
        L = AH * AR * K * AR
        if not soft:
            um = m_rows[:, :L] @ b_t  # [C, L, N]: Z > 0 does not move the argmax
            return first_argmax_outer(um.view(-1, AR, N)).view(C, -1, N)
        um = m_rows @ b_t  # [C, L + AH·AR, N]
        z = um[:, L:].clamp_min(z_floor(um.dtype, self.soft_rationality)).view(
            C, AH, AR, 1, 1, N)
        # λ_R · util(s'_j, b', a') = U · (λ_R / Z): one pass over U
        u = um[:, :L].view(C, AH, AR, K, AR, N) * (self.soft_rationality / z)
        return torch.softmax(u, -2).view(C, -1, AR, N)

    def _wide_chunk(self, state, belief, beta, m_rows, w_rows, soft: bool, out):
        """One chunk of :meth:`_level_one_wide`: ``state [C]``, ``belief [C, N, Θ]``,
        ``m_rows [C, L + AH·AR, Θ]``, ``w_rows [C, J, Θ, AR']``; writes ``(Q¹, log π_H¹, W¹,
        util¹)`` in the layouts ``[C, AH, AR, Θ, N]``, ``[C, AR, Θ, N]``, ``[C, AR, N]`` into
        ``out`` (or returns new tensors when ``out`` is None, e.g. under autograd)."""
        game = self.game
        C, N, TH = belief.shape
        AH, AR, K = game.next_state.shape[1:]
        A2, J = AR, AH * AR * K
        b_t = belief.transpose(-1, -2)  # [C, Θ, N]
        nxt = self._next_robot(m_rows, b_t, soft)
        if soft:
            v_out = None if out is None else out[0].view(C * J, TH, N) if K == 1 else None
            v = torch.bmm(w_rows.view(C * J, TH, A2), nxt.view(C * J, A2, N),
                          out=v_out)  # [C·J, Θ, N]
        else:
            idx = nxt.view(C, J, 1, N).expand(C, J, TH, N)
            v = w_rows.gather(-1, idx)  # W⁰(s'_j, a*, θ): [C, J, Θ, N]
        v = v.view(C, AH, AR, K, TH, N)
        if K == 1:
            future = v.squeeze(3)
        else:
            future = (_take(game.next_prob, state)[..., None, None] * v).sum(3)
        r = _take(game.reward, state).unsqueeze(-1)  # [C, AH, AR, Θ, 1]
        if out is None:
            q = torch.add(r, future, alpha=game.gamma)  # Eqs. 3, 7
        else:
            q = torch.add(r, future, alpha=game.gamma, out=out[0])
        if self._has_terminal:
            term = _take(game.terminal, state).view(C, 1, 1, 1, 1)
            q = q.masked_fill_(term, 0.0) if out is not None else q.masked_fill(term, 0.0)
        if _is_scalar(beta):
            x = q if (isinstance(beta, float) and beta == 1.0) else beta * q
        else:
            x = beta.view(C, 1, 1, 1, 1) * q
        if out is None:
            log_pi = torch.log_softmax(x, 1)  # Eq. 1, over a_H
            w = (log_pi.exp() * q).sum(1)  # W¹ [C, AR, Θ, N]
            util = (w * b_t.unsqueeze(1)).sum(2)  # [C, AR, N]
            return q, log_pi, w, util
        log_pi = torch.log_softmax(x, 1, out=out[1])
        torch.sum(log_pi.exp().mul_(q), 1, out=out[2])
        torch.sum(out[2] * b_t.unsqueeze(1), 2, out=out[3])
        return out

    #: whether depth 1 without autograd takes the fused path (:meth:`_fused_loop`)
    _FUSED = True
    #: the fused soft path's chunk of groups: elements of its workspace (8 MiB in float32),
    #: reused by every chunk and kept between evaluations (chosen by measurement:
    #: smaller chunks pay more per-operation overhead, larger ones fall out of cache)
    _FUSED_CHUNK = 1 << 21

    def _fused_loop(self, state, belief, beta, *, full=None, at=None):
        """Depth 1 without autograd for groups of beliefs: the groups whose state compresses
        well on the compact path (:mod:`.compact`, a constant β), the others (or all) on
        :meth:`_fused_groups`.

        Args:
            state: ``[G]``; belief: ``[G, N, Θ]``; beta: a constant or ``[G]``.
            full: (Q¹, log π_H¹ ``[G, AH, AR, Θ, N]``, W¹ ``[G, AR, Θ, N]``, util ``[G, AR,
                N]``) to write everything into, or ``None``;
            at: ``(action_r [G] or None, act_on, util [G, AR, N], log_pi_at [G, AH, Θ, N],
                chosen [G])`` to write only util and log π_H¹ at one a_R per group (given,
                or the argmax of util at belief ``act_on`` of the group, Eq. 4).
        """
        compact = None
        if self._COMPACT and _is_scalar(beta) and belief.shape[0] * belief.shape[1] >= (
                self._COMPACT_MIN_BELIEFS):
            compact = self._compact_tables(self._leaf_entry(beta), beta)
        if compact is None:
            return self._fused_groups(state, belief, beta, full=full, at=at)
        states = state.cpu().numpy()
        mine, rest = split_groups(compact, states)
        if mine.size:
            compact_loop(self, compact, state, belief, float(beta), self._FUSED_CHUNK, states,
                         mine, full=full, at=at)
        if rest.size == 0:
            return None
        if mine.size == 0:
            return self._fused_groups(state, belief, beta, full=full, at=at)
        # the other groups on the fused path, then put back in their rows
        rows = torch.as_tensor(rest, device=state.device)
        sub = lambda x: torch.empty((rows.numel(),) + x.shape[1:], dtype=x.dtype,  # noqa: E731
                                    device=x.device)
        if full is not None:
            part = tuple(sub(x) for x in full)
            self._fused_groups(state[rows], belief[rows], beta, full=part)
            outs = full
        else:
            action_r, act_on = at[:2]
            part = (None if action_r is None else action_r[rows], act_on,
                    *(sub(x) for x in at[2:]))
            self._fused_groups(state[rows], belief[rows], beta, at=part)
            outs, part = at[2:], part[2:]
        for x, y in zip(outs, part):
            x.index_copy_(0, rows, y)
        return None

    def _fused_groups(self, state, belief, beta, *, full=None, at=None):
        """Run :meth:`_fused_chunk` over chunks of groups (arguments as :meth:`_fused_loop`)."""
        game = self.game
        G, N, TH = belief.shape
        AH, AR, K = game.next_state.shape[1:]
        L = AH * AR * K * AR
        const = _is_scalar(beta)
        entry = self._leaf_entry(beta) if const else None
        shift = self._q1_shift(entry, beta) if const else None
        tables = self._wide_tables(entry) if const else None
        aug = self._fused_tables(entry) if const else None
        lazy = self._lazy_fused_tables(entry) if const and aug is None else None
        # floats of the workspace per belief: U and Z, e, [W⁰ | 1] e, and x, eˣ, Q¹
        per_belief = L + AH * AR + L + AH * AR * K * (TH + 1) + 3 * AH * AR * TH
        if K > 1:
            per_belief += AH * AR * K * TH
        step = max(1, self._FUSED_CHUNK // (N * per_belief))
        ws = self._workspace(min(step, G), N, belief.dtype, belief.device, full is None)
        for lo in range(0, G, step):
            hi = min(G, lo + step)
            s_c = state[lo:hi]
            b_c = beta if const else beta[lo:hi]
            if aug is not None:
                m_c, w_c = _take(tables[0], s_c), _take(aug, s_c)
            elif lazy is not None:
                m_c, w_c = lazy.rows(s_c, lambda states: self._wide_tables_at(states, beta))
            else:
                m_c, w_c = self._wide_tables_at(s_c, b_c)
                w_c = _with_ones_row(w_c)
            C = hi - lo
            if full is not None:
                out = tuple(x[lo:hi] for x in full)
            else:
                out = (ws.q[:C], ws.lp[:C], ws.w[:C], at[2][lo:hi])
            zx = self._fused_chunk(s_c, belief[lo:hi], b_c, m_c, w_c, ws, out,
                                   normalise=at is None, shift=shift)
            if at is None:
                continue
            zh, x = zx
            action_r, act_on, _, log_pi_at, chosen = at
            if action_r is None:  # the robot's own action at belief act_on (Eq. 4)
                a_c = first_argmax(out[3][:, :, act_on])
            else:
                a_c = action_r[lo:hi]
            chosen[lo:hi] = a_c
            # log π_H¹ = x − log Z_H at the rows (c, a_H, a_R = a_c) of x viewed as
            # [C·AH·AR, Θ·N] (and the rows (c, a_c) of Z_H as [C·AR, Θ·N])
            rows = torch.add(ws.row_base[:C], a_c.view(C, 1)).view(-1)
            x_at = ws.ex[:C].view(-1)[:C * AH * TH * N].view(C * AH, TH * N)  # eˣ is spent
            torch.index_select(x.view(C * AH * AR, TH * N), 0, rows, out=x_at)
            z_rows = torch.add(ws.z_base[:C], a_c)  # rows (c, a_c) of Z_H as [C·AR, ·]
            log_z = zh.view(C * AR, TH * N).index_select(0, z_rows).log_()
            torch.sub(x_at.view(C, AH, TH, N), log_z.view(C, 1, TH, N), out=log_pi_at[lo:hi])

    #: whether the fused path takes the compact tables (:mod:`.compact`) when it can
    _COMPACT = True
    #: ... from this many beliefs per evaluation on: below it (one episode's particle set)
    #: the compact chunk's extra operations cost more than they save (chosen by measurement)
    _COMPACT_MIN_BELIEFS = 512
    #: ... in games where at least this share of the states compress (below it the tables'
    #: upkeep costs more than the few compressible states save: GridWorld 9 × 9, 8 %, ran
    #: 8 % slower at 10 episodes with them; ChefWorld 10 × 6 has 88 %)
    _COMPACT_MIN_SHARE = 0.25

    def _compact_tables(self, entry, beta):
        """The :class:`~pfhdp_torch.planning.compact.CompactTables` of one β (cached with its
        leaf tables), or ``None`` when the bounds of :meth:`_q1_shift` are too wide, the game
        too large to keep them (``_LAZY_TABLE_MAX``) or too few of its states compress
        (``_COMPACT_MIN_SHARE``)."""
        key = "compact-" + self.robot_model
        cache = entry.m_tables
        if key not in cache:
            game = self.game
            S, AH, AR, K = game.next_state.shape
            h = self._q1_shift(entry, beta)
            if h is None or S * AH * AR * K * AR * game.num_thetas > self._LAZY_TABLE_MAX:
                cache[key] = None
            else:
                tab = CompactTables(game, entry.log_pi, entry.w,
                                    self.robot_model == "soft", h[1])
                # worth it only where enough states compress: judged on every S/64-th state
                sample = np.arange(0, S, max(1, S // 64))
                mine, _ = split_groups(tab, sample)
                cache[key] = tab if mine.size >= self._COMPACT_MIN_SHARE * sample.size else None
        return cache[key]

    def _q1_shift(self, entry, beta):
        """Bounds h ≥ Q¹ for Eq. 1's softmax without a max per column, at one β:
        ``(h per column [S, AR, Θ], h per state [S, Θ])`` (maxima over a_H, and over a_H
        and a_R, of r + γ Σ_k T_k max_{a'} W⁰(s'_k, a', θ): V⁰ is a mean of W⁰ values; 0 at
        terminal states), cached with the leaf tables. Then exp(β (Q¹ − h)) ≤ 1, and no
        term falls below the smallest normal number while β (h − the matching lower
        bound) < ``SHIFT_RANGE`` of the dtype everywhere; ``None`` when it does not hold."""
        cache = entry.m_tables
        if "shift" not in cache:
            game = self.game
            S, AH, AR, K = game.next_state.shape
            TH = game.num_thetas
            w0 = entry.w  # [S, AR', Θ]
            v_hi, v_lo = w0.amax(1), w0.amin(1)  # [S, Θ]
            h_col = torch.empty(S, AR, TH, dtype=w0.dtype, device=w0.device)
            l_state = torch.empty(S, TH, dtype=w0.dtype, device=w0.device)
            for lo in range(0, S, 1024):  # in blocks of states: [1024, AH, AR, K, Θ] at most
                sl = slice(lo, min(S, lo + 1024))
                succ = game.next_state[sl].reshape(-1)
                prob = game.next_prob[sl].unsqueeze(-1)  # [·, AH, AR, K, 1]
                term = game.terminal[sl].view(-1, 1, 1, 1)
                for v, out in ((v_hi, h_col), (v_lo, l_state)):
                    q = (prob * v[succ].view(-1, AH, AR, K, TH)).sum(3)
                    q = (game.reward[sl] + game.gamma * q).masked_fill(term, 0.0)
                    out[sl] = q.amax(1) if out is h_col else q.amin((1, 2))
            h_state = h_col.amax(1)
            wide = float((h_state - l_state).max())
            ok = float(beta) * wide < SHIFT_RANGE.get(w0.dtype, 0.0)
            cache["shift"] = (h_col.contiguous(), h_state.contiguous()) if ok else None
        return cache["shift"]

    def evaluate_at_action(self, state: torch.Tensor, belief: torch.Tensor,
                           beta: float | torch.Tensor, action_r: torch.Tensor | None = None,
                           *, act_on: int | None = None) -> ActionPlan:
        """The robot's utility for N beliefs per state and log π_Hᵈ at one robot action per
        group: what weighing particles on a_R and updating them on a_H need (Eqs. 6, 10, 11).

        Args:
            state: ``[G]`` long; belief: ``[G, N, Θ]``; beta: as :meth:`evaluate`.
            action_r: a_R per group ``[G]`` long; or ``None`` and ``act_on`` = n: a_R is the
                robot's argmax (Eq. 4, ties to the lowest index) at belief n of its group.
        Returns:
            :class:`ActionPlan`: ``util [G, N, AR]`` (as ``evaluate_grouped``),
            ``log_pi_h [G, N, AH, Θ]`` = log π_Hᵈ(a_H | s, b_n, a_R, θ) at the group's a_R,
            and that ``action_r [G]``. At depth 1 without autograd, Q and log π_H at the
            other robot actions are never written out (they stay in one chunk's cache-sized
            buffers); otherwise it evaluates everything and gathers.
        """
        if (action_r is None) == (act_on is None):
            raise PlanningError("evaluate_at_action needs exactly one of action_r and act_on")
        dev = self.game.device
        state = torch.as_tensor(state, dtype=torch.long, device=dev)
        if (belief.dim() != 3 or state.shape != belief.shape[:1]
                or belief.shape[-1] != self.game.num_thetas):
            raise PlanningError(
                f"belief must have shape [G, N, theta] with G = {tuple(state.shape)} and theta "
                f"= {self.game.num_thetas}, got {tuple(belief.shape)}")
        G, N, TH = belief.shape
        if act_on is not None and not -N <= act_on < N:
            raise PlanningError(f"act_on must index one of the {N} beliefs, got {act_on}")
        if action_r is not None:
            action_r = torch.as_tensor(action_r, dtype=torch.long, device=dev).expand(G)
        if isinstance(beta, torch.Tensor):
            beta = beta.to(belief.dtype)
        grad = self.in_graph(beta, belief)
        if (self._FUSED and self.depth == 1 and not grad and N > 4 and self._pen is None
                and (_is_scalar(beta) or beta.dim() == 1)):
            game = self.game
            AH, AR = game.num_actions_h, game.num_actions_r
            util = torch.empty(G, AR, N, dtype=belief.dtype, device=dev)
            # [G, AH, Θ, N] stored belief-major ([N, G, AH, Θ]): the tracker keeps log π_H per
            # particle in that layout, so the chunks write it there (a strided write in
            # cache) instead of a transposing copy of the whole tensor afterwards
            log_pi_at = torch.empty(N, G, AH, TH, dtype=belief.dtype,
                                    device=dev).permute(1, 2, 3, 0)
            chosen = torch.empty(G, dtype=torch.long, device=dev)
            if isinstance(beta, torch.Tensor) and beta.dim() == 1:
                beta = beta.expand(G)
            self._fused_loop(state, belief, beta,
                             at=(action_r, None if act_on is None else act_on % N, util,
                                 log_pi_at, chosen))
            return ActionPlan(util.transpose(1, 2), log_pi_at.permute(0, 3, 1, 2), chosen)
        plan = self.evaluate_grouped(state, belief, beta)
        if action_r is None:
            action_r = first_argmax(plan.util[:, act_on])
        idx = action_r.view(G, 1, 1, 1, 1).expand(G, N, plan.log_pi_h.shape[-3], 1, TH)
        return ActionPlan(plan.util, plan.log_pi_h.gather(-2, idx).squeeze(-2), action_r)

    def _fused_tables(self, entry):
        """W⁰ at the successors with a row of ones appended, ``[state, J, Θ + 1, AR']``, for
        :meth:`_fused_chunk` (cached with the leaf tables of one β; ``None`` when the game
        is too large to keep the wide tables)."""
        cache = entry.m_tables
        if "wide_aug" not in cache:
            tables = self._wide_tables(entry)
            cache["wide_aug"] = None if tables is None else _with_ones_row(tables[1])
        return cache["wide_aug"]

    _WORKSPACES = 2  # fused-path workspaces kept between evaluations

    def _workspace(self, C, N, dtype, device, outputs: bool):
        """A :class:`_FusedWorkspace` for chunks of C groups of N beliefs, kept between
        evaluations (the last ``_WORKSPACES`` shapes, per thread): a fresh one per call
        would page-fault its memory in again each time."""
        key = (C, N, dtype, str(device), outputs, threading.get_ident())
        cache = self.__dict__.setdefault("_ws_cache", {})
        ws = cache.pop(key, None)
        if ws is None:
            game = self.game
            AH, AR, K = game.next_state.shape[1:]
            ws = _FusedWorkspace(C, N, AH, AR, K, game.num_thetas, dtype, device, outputs,
                                 self.robot_model == "soft")
            while len(cache) >= self._WORKSPACES:
                cache.pop(next(iter(cache)))
        cache[key] = ws  # most recent last
        return ws

    #: elements of each of the lazily filled tables of :meth:`_lazy_fused_tables`
    _LAZY_TABLE_MAX = 1 << 26

    def _lazy_fused_tables(self, entry):
        """The tables of :meth:`_fused_loop` for a game too large to precompute them for
        every state (``_M_TABLE_MAX``): a :class:`_LazyRows` filled state by state as the
        episodes visit them, cached with the leaf tables of one β; ``None`` beyond
        ``_LAZY_TABLE_MAX`` elements (then every chunk builds its rows)."""
        cache = entry.m_tables
        if "lazy" not in cache:
            game = self.game
            S, TH = game.num_states, game.num_thetas
            AH, AR, K = game.next_state.shape[1:]
            J = AH * AR * K
            rows = (S, J * AR + AH * AR, TH)
            aug = (S, J, TH + 1, AR)
            if max(math.prod(rows), math.prod(aug)) > self._LAZY_TABLE_MAX:
                cache["lazy"] = None
            else:
                cache["lazy"] = _LazyRows(rows, aug, game.reward.dtype, game.device)
        return cache["lazy"]

    def _fused_chunk(self, state, belief, beta, m_rows, w_aug, ws, out, normalise=True,
                     shift=None):
        """One chunk of :meth:`_level_one_wide` without autograd, in fewer passes over memory
        than :meth:`_wide_chunk` (same numbers up to float round-off), into the reused
        buffers of ``ws`` (:class:`_FusedWorkspace`) and the outputs ``out``:

            U, Z  = [M | π̃] b                                      (one matmul, as before)
          soft robot model:
            e[j, a', n] = exp(λ_R U/Z − max_{a'} λ_R U/Z)       (the soft robot, unnormalised)
            [Σ_{a'} W⁰(s'_j, a', θ) e | Σ_{a'} e] = [W⁰ | 1] e          (one bmm gives both)
            Q¹ = r + γ Σ_k T_k (Σ_{a'} W⁰ e)/(Σ_{a'} e)        (addcdiv when K = 1; Eqs. 3, 7)
          argmax robot model:
            Q¹ = r + γ Σ_k T_k W⁰(s'_j, argmax_{a'} U, θ)                    (Eqs. 3, 4, 7)
          then, with c = max_{a_H} Q¹ or (``shift``, :meth:`_q1_shift`) the bound c = h of
          the (s, a_R, θ) column,
            x = β (Q¹ − c),  Z_H = Σ_{a_H} eˣ
            log π_H¹ = x − log Z_H,  W¹ = Σ_{a_H} eˣ Q¹ / Z_H                     (Eq. 1)
          (with h, the buffer Q¹ holds Q¹ − h until the end: r − h is a small [C, AH, AR,
          Θ] table, and two passes — the max and x — fall away)

        Args:
            state ``[C']``, belief ``[C', N, Θ]`` (C' ≤ ws.C groups), m_rows ``[C', L + AH·AR,
            Θ]``, w_aug ``[C', J, Θ + 1, AR']``; out: (Q¹, log π_H¹ ``[C', AH, AR, Θ, N]``, W¹
            ``[C', AR, Θ, N]``, util ``[C', AR, N]``).
            normalise: ``False`` returns ``(Z_H [C', 1, AR, Θ, N], x [C', AH, AR, Θ, N])``
                (log π_H¹ = x − log Z_H, for the rows the caller needs) and writes neither Q¹
                nor log π_H¹ to ``out``.
            shift: :meth:`_q1_shift`'s bounds, or ``None`` for the max per column.
        """
        game = self.game
        C, N, TH = belief.shape
        AH, AR, K = game.next_state.shape[1:]
        J, L = AH * AR * K, AH * AR * K * AR
        q, log_pi, w, util = out
        b_t = belief.transpose(-1, -2)  # [C, Θ, N]
        um = torch.matmul(m_rows, b_t, out=ws.um[:C])  # [C, L + AH·AR, N]
        r = _take(game.reward, state).unsqueeze(-1)  # [C, AH, AR, Θ, 1]
        if shift is not None:  # h per (s, a_R, θ) column
            h = _take(shift[0], state).view(C, 1, AR, TH, 1)
            r = r - h
        if self.robot_model == "argmax":
            # V⁰(s'_j, b'_n, θ) = W⁰(s'_j, a*, θ), a* = argmax_{a'} U (Z > 0 does not move it)
            a_star = first_argmax_outer(um[:, :L].view(C, J, AR, N)).view(C, J, 1, N)
            v = w_aug[:, :, :TH].gather(-1, a_star.expand(C, J, TH, N))  # [C, J, Θ, N]
            v = v.view(C, AH, AR, K, TH, N)
            if K == 1:
                torch.add(r, v[:, :, :, 0], alpha=game.gamma, out=q)
            else:
                v = v * _take(game.next_prob, state)[..., None, None]
                torch.add(r, v.sum(3), alpha=game.gamma, out=q)
        else:
            rz = torch.clamp_min(um[:, L:], z_floor(um.dtype, self.soft_rationality),
                                 out=ws.rz[:C])
            rz.reciprocal_().mul_(self.soft_rationality)  # λ_R / Z
            e = torch.mul(um[:, :L].view(C, AH, AR, K, AR, N), rz.view(C, AH, AR, 1, 1, N),
                          out=ws.e[:C])  # λ_R · util(s'_j, b'_n, a')
            e.sub_(torch.amax(e, -2, keepdim=True, out=ws.mx[:C])).exp_()
            v = torch.bmm(w_aug.view(C * J, TH + 1, AR), e.view(C * J, AR, N),
                          out=ws.v[:C * J]).view(C, AH, AR, K, TH + 1, N)
            if K == 1:
                torch.addcdiv(r, v[:, :, :, 0, :TH], v[:, :, :, 0, TH:], value=game.gamma,
                              out=q)
            else:
                vk = torch.div(v[..., :TH, :], v[..., TH:, :], out=ws.vk[:C])  # V⁰
                vk.mul_(_take(game.next_prob, state)[..., None, None])
                torch.add(r, vk.sum(3), alpha=game.gamma, out=q)
        if self._has_terminal:  # Q¹ = 0, and h = 0 there
            q.masked_fill_(_take(game.terminal, state).view(C, 1, 1, 1, 1), 0.0)
        one = isinstance(beta, float) and beta == 1.0
        b_ = beta if _is_scalar(beta) else beta.view(C, 1, 1, 1, 1)
        if shift is None:
            x = torch.sub(q, torch.amax(q, 1, keepdim=True, out=ws.m2[:C]), out=log_pi)
            if not one:
                x.mul_(b_)
        else:
            x = q if one else torch.mul(q, b_, out=log_pi)  # β (Q¹ − h)
        ex = torch.exp(x, out=ws.ex[:C])
        zh = torch.sum(ex, 1, keepdim=True, out=ws.zh[:C])  # [C, 1, AR, Θ, N]
        torch.sum(ex.mul_(q), 1, out=w).div_(zh.squeeze(1))  # W¹ (− h)
        if shift is not None:
            w.add_(h.squeeze(1))
        torch.sum(torch.mul(w, b_t.unsqueeze(1), out=ws.wb[:C]), 2, out=util)
        if not normalise:
            return zh, x
        torch.sub(x, zh.log_(), out=log_pi)  # log π_H¹
        if shift is not None:
            q.add_(h)
        return None

    def _close_level_one(self, state, v, beta, const: bool):
        """Q¹, log π_H¹ and W¹ from the continuation values ``v`` = V⁰(s'_k, b', θ)
        ``[*G, N, AH, AR, K, Θ]`` (either reading of the robot):

            Q¹ = r + γ Σ_{s'} T(s'|s,a_H,a_R) V⁰(s', b', θ)        (Eqs. 3, 7; 0 at terminals)
            π_H¹ ∝ exp(β Q¹)                                                   (Eq. 1)
            W¹ = Σ_{a_H} π_H¹ Q¹                                  ([*G, N, AR, Θ])
        """
        game = self.game
        if v.shape[-2] == 1:
            future = v.squeeze(-2)  # deterministic game: p = 1
        else:
            future = (_take(game.next_prob, state).unsqueeze(-4)[..., None] * v).sum(-2)
        q = torch.add(_take(game.reward, state).unsqueeze(-4), future, alpha=game.gamma)
        if self._has_terminal:
            q = q.masked_fill(_take(game.terminal, state)[..., None, None, None, None], 0.0)
        b_ = beta if const else beta[..., None, None, None, None]
        log_pi = torch.log_softmax(b_ * q, dim=-3)  # Eq. 1
        w = (log_pi.exp() * q).sum(-3)  # [*G, N, AR, Θ]
        return q, log_pi, w

    def _soft_tables_at(self, entry):
        """The soft depth-1 tables of :meth:`_soft_tables` regrouped per (state, a_R) row
        ``s · AR + a_R`` for :meth:`log_pi_h_at`: ``[M | π̃]ᵀ`` ``[S·AR, Θ, AR'·AH·K + AH]``,
        W⁰ at the successors ``[S·AR, AH·K, AR', Θ]``, r ``[S·AR, AH, Θ]`` and T
        ``[S·AR, AH, K]``; ``None`` when the game is too large to keep them."""
        cache = entry.m_tables
        if "soft_at" not in cache:
            tables = self._soft_tables(entry)
            if tables is None:
                cache["soft_at"] = None
            else:
                game = self.game
                m_t, w_n = tables
                S, TH = game.num_states, game.num_thetas
                AH, AR, K = game.next_state.shape[1:]
                A2 = AR
                L = A2 * AH * AR * K
                m = m_t[..., :L].reshape(S, TH, A2, AH, AR, K).permute(0, 4, 1, 2, 3, 5)
                z = m_t[..., L:].reshape(S, TH, AH, AR).permute(0, 3, 1, 2)
                m_r = torch.cat([m.reshape(S * AR, TH, A2 * AH * K),
                                 z.reshape(S * AR, TH, AH)], -1).contiguous()
                w_r = w_n.permute(0, 2, 1, 3, 4, 5).reshape(S * AR, AH * K, A2, TH)
                r_r = game.reward.permute(0, 2, 1, 3).reshape(S * AR, AH, TH)
                p_r = game.next_prob.permute(0, 2, 1, 3).reshape(S * AR, AH, K)
                cache["soft_at"] = (m_r, w_r.contiguous(), r_r.contiguous(), p_r.contiguous())
        return cache["soft_at"]

    def log_pi_h_at(self, state: torch.Tensor, belief: torch.Tensor, action_r: torch.Tensor,
                    beta: float | torch.Tensor, *, depth: int | None = None) -> torch.Tensor:
        """log π_Hᵈ(a_H | s, b, a_R, θ) (Eq. 1) at one robot action per element: what the
        likelihood of recorded human actions needs.

        Args:
            state: ``[*batch]`` long; belief: ``[*batch, theta]``; action_r: ``[*batch]``
                long; beta: as :meth:`evaluate`.
        Returns:
            ``[*batch, action_h, theta]``; the same numbers as ``evaluate(...).log_pi_h``
            at ``action_r``. At depth 1 under the soft robot model with one β it computes
            only the observed a_R's successors (A_R times less work); otherwise it
            evaluates every a_R and gathers.
        """
        d = self.depth if depth is None else depth
        dev = self.game.device
        state = torch.as_tensor(state, dtype=torch.long, device=dev)
        action_r = torch.as_tensor(action_r, dtype=torch.long, device=dev)
        if (d == 1 and self.robot_model == "soft" and _is_scalar(beta) and self._pen is None
                and not self.in_graph(beta, belief)):
            if isinstance(beta, torch.Tensor):
                beta = beta.to(belief.dtype)
            try:
                entry = self._leaf_entry(beta)
                tables = self._soft_tables_at(entry)
            finally:
                self._grad_entry = None
            if tables is not None:
                return self._level_one_soft_at(state, belief, action_r, beta, tables)
        lp = self.evaluate(state, belief, beta, depth=d).log_pi_h  # [*batch, AH, AR, Θ]
        idx = action_r[..., None, None, None].expand(*lp.shape[:-2], 1, lp.shape[-1])
        return lp.gather(-2, idx).squeeze(-2)

    def _level_one_soft_at(self, state, belief, action_r, beta, tables):
        """:meth:`_level_one_soft` at one a_R per element (see :meth:`log_pi_h_at`)."""
        game = self.game
        m_r, w_r, r_r, p_r = tables
        AH, K = game.num_actions_h, game.next_state.shape[-1]
        A2, TH = game.num_actions_r, belief.shape[-1]
        L = A2 * AH * K
        row = state * game.num_actions_r + action_r  # [*B]
        m = _take(m_r, row)  # [*B, Θ, L + AH]
        um = (belief.unsqueeze(-1) * m).sum(-2)  # [*B, L + AH]
        bshape = belief.shape[:-1]
        z = um[..., L:].clamp_min(z_floor(um.dtype, self.soft_rationality))  # Z [*B, AH]
        util = um[..., :L].view(*bshape, A2, AH, K) / z.view(*bshape, 1, AH, 1)
        p = torch.softmax(self.soft_rationality * util, -3).view(*bshape, A2, AH * K)
        w = _take(w_r, row)  # [*B, AH·K, AR', Θ]
        v = (p.unsqueeze(-1) * w.transpose(-2, -3)).sum(-3).view(*bshape, AH, K, TH)
        if K == 1:
            future = v.squeeze(-2)
        else:
            future = (_take(p_r, row)[..., None] * v).sum(-2)
        q = torch.add(_take(r_r, row), future, alpha=game.gamma)  # [*B, AH, Θ]
        if self._has_terminal:
            q = q.masked_fill(_take(game.terminal, state)[..., None, None], 0.0)
        return torch.log_softmax(beta * q, dim=-2)  # Eq. 1

    # ----------------------------------------------------------------- public
    def evaluate(
        self,
        state: torch.Tensor,
        belief: torch.Tensor,
        beta: float | torch.Tensor,
        *,
        depth: int | None = None,
    ) -> BeliefQ:
        """Qᵈ and everything derived from it at a batch of (state, belief) pairs.

        Args:
            state: ``[*batch]`` long state indices.
            belief: ``[*batch, theta]`` points of Δ_Θ.
            beta: the modelled human's rationality β (Eq. 1): a float, a 0-d tensor (it
                may require grad), or a tensor of shape ``[*batch]``.
            depth: overrides the planner's depth.
        Returns:
            :class:`BeliefQ` with ``q``/``log_pi_h`` ``[*batch, action_h, action_r, theta]``,
            ``w`` ``[*batch, action_r, theta]`` and ``util`` ``[*batch, action_r]``.
        """
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        if belief.shape[:-1] != state.shape or belief.shape[-1] != self.game.num_thetas:
            raise PlanningError(
                f"belief must have shape [*batch, theta] = {tuple(state.shape)} + "
                f"({self.game.num_thetas},), got {tuple(belief.shape)}"
            )
        out = self.evaluate_grouped(state, belief.unsqueeze(-2), beta, depth=depth)
        return BeliefQ(q=out.q.squeeze(-4), log_pi_h=out.log_pi_h.squeeze(-4),
                       w=out.w.squeeze(-3), util=out.util.squeeze(-2))

    def evaluate_grouped(
        self,
        state: torch.Tensor,
        belief: torch.Tensor,
        beta: float | torch.Tensor,
        *,
        depth: int | None = None,
    ) -> BeliefQ:
        """Like :meth:`evaluate` for N beliefs per state (e.g. a particle set).

        Args:
            state: ``[*group]`` long.
            belief: ``[*group, N, theta]``.
            beta: float, 0-d tensor, or ``[*group]``.
        Returns:
            :class:`BeliefQ` with ``q``/``log_pi_h`` ``[*group, N, action_h, action_r, theta]``,
            ``w`` ``[*group, N, action_r, theta]``, ``util`` ``[*group, N, action_r]``.
        """
        d = self.depth if depth is None else depth
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        if (belief.dim() != state.dim() + 2 or belief.shape[:-2] != state.shape
                or belief.shape[-1] != self.game.num_thetas):
            raise PlanningError(
                f"belief must have shape [*group, N, theta] with group = {tuple(state.shape)} "
                f"and theta = {self.game.num_thetas}, got {tuple(belief.shape)}"
            )
        if isinstance(beta, torch.Tensor):
            beta = beta.to(belief.dtype)
            if beta.dim() > 0:
                beta = beta.expand(state.shape)
        try:
            out = self._level(d, state, belief, beta)
        finally:
            self._grad_entry = None
        q, log_pi, w = out[:3]
        n = belief.shape[-2]
        q = q.expand(*state.shape, n, *q.shape[-3:])
        log_pi = log_pi.expand_as(q)
        w = w.expand(*state.shape, n, *w.shape[-2:])
        # Σ_θ b(θ) W(a_R, θ) (the wide depth-1 path returns it)
        util = out[3] if len(out) > 3 else (w * belief.unsqueeze(-2)).sum(-1)
        return BeliefQ(q=q, log_pi_h=log_pi, w=w, util=util)


def _is_robot_inert(game: CIRLGame) -> bool:
    """:attr:`BeliefSpacePlanner.robot_inert` of a game (``PFHDP_ROBOT_INERT=0``: never)."""
    import os

    if (os.environ.get("PFHDP_ROBOT_INERT", "1") == "0" or game.num_actions_r == 1
            or not game.transitions_ignore_robot):
        return False
    r = game.reward.detach()
    d = r - r[:, :, :1]  # r(·, a_R) − r(·, a_R = 0): must not depend on a_H
    tol = 8 * torch.finfo(r.dtype).eps * max(float(r.abs().max()), 1.0)
    return bool(((d - d[:, :1]).abs() <= tol).all())


class _FusedWorkspace:
    """Buffers of :meth:`BeliefSpacePlanner._fused_chunk` for chunks of up to C groups of
    N beliefs, reused by every chunk and kept by the planner between evaluations (fresh
    large tensors would cost a page fault per 4 KiB on first touch)."""

    def __init__(self, C, N, AH, AR, K, TH, dtype, device, outputs: bool, soft: bool):
        J = AH * AR * K
        new = lambda *shape: torch.empty(*shape, dtype=dtype, device=device)  # noqa: E731
        # Q¹, log π_H¹ and W¹ of one chunk, when they are not written out
        self.q = new(C, AH, AR, TH, N) if outputs else None
        self.lp = new(C, AH, AR, TH, N) if outputs else None
        self.w = new(C, AR, TH, N) if outputs else None
        self.um = new(C, J * AR + AH * AR, N)
        # the soft robot model's λ_R / Z, unnormalised policy, its max and [W⁰ | 1] e
        self.rz = new(C, AH * AR, N) if soft else None
        self.e = new(C, AH, AR, K, AR, N) if soft else None
        self.mx = new(C, AH, AR, K, 1, N) if soft else None
        self.v = new(C * J, TH + 1, N) if soft else None
        self.vk = new(C, AH, AR, K, TH, N) if soft and K > 1 else None
        self.m2 = new(C, 1, AR, TH, N)
        self.ex = new(C, AH, AR, TH, N)
        self.zh = new(C, 1, AR, TH, N)
        self.wb = new(C, AR, TH, N)
        # row (c, a_H, 0) of [C·AH·AR, ·]: c·AH·AR + a_H·AR (add a_R for its a_R row)
        self.row_base = torch.arange(C * AH, device=device).view(C, AH) * AR
        self.z_base = torch.arange(C, device=device) * AR


class _LazyRows:
    """Per-state tables ([M | π̃] rows ``[S, L + AH·AR, Θ]`` and W⁰ at the successors with a
    row of ones ``[S, J, Θ + 1, AR']``) filled on first use of each state. The storage is
    allocated empty, so on the CPU only the pages of visited states become resident."""

    def __init__(self, rows_shape, aug_shape, dtype, device):
        self.m = torch.empty(rows_shape, dtype=dtype, device=device)
        self.w = torch.empty(aug_shape, dtype=dtype, device=device)
        self.filled = torch.zeros(rows_shape[0], dtype=torch.bool, device=device)

    def rows(self, state: torch.Tensor, build):
        """The rows at ``state [C]``; ``build(states)`` gives (m rows, W rows ``[·, J, Θ,
        AR']``) for the states not filled yet."""
        missing = state[~self.filled[state]]
        if missing.numel():
            missing = missing.unique()
            m_new, w_new = build(missing)
            self.m[missing] = m_new
            self.w[missing] = _with_ones_row(w_new)
            self.filled[missing] = True
        return _take(self.m, state), _take(self.w, state)


def _with_ones_row(w_rows: torch.Tensor) -> torch.Tensor:
    """``[..., Θ, AR']`` → ``[..., Θ + 1, AR']`` with a last row of ones (so that one bmm
    with the unnormalised soft policy also gives its normaliser)."""
    ones = torch.ones(*w_rows.shape[:-2], 1, w_rows.shape[-1], dtype=w_rows.dtype,
                      device=w_rows.device)
    return torch.cat([w_rows, ones], -2).contiguous()


def _take(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``table[idx]`` for a long index tensor of any shape (rows of the first dim);
    ``index_select`` on the flattened index is cheaper than advanced indexing."""
    return table.index_select(0, idx.reshape(-1)).view(idx.shape + table.shape[1:])


def check_rationality(value, name: str, dtype: torch.dtype, error=ValueError):
    """A rationality (λ_R): a finite number > 0 (returned as a float) or a 0-d floating
    tensor with a finite positive value (returned in ``dtype``, in its autograd graph)."""
    if isinstance(value, torch.Tensor):
        ok = (value.dim() == 0 and value.is_floating_point()
              and bool(torch.isfinite(value.detach())) and float(value.detach()) > 0)
        if not ok:
            raise error(f"{name} must be a finite number > 0 or a 0-d tensor holding one, "
                        f"got {value!r}")
        return value.to(dtype)
    if not (isinstance(value, (int, float)) and not isinstance(value, bool)
            and math.isfinite(value) and value > 0):
        raise error(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def _same_rationality(a, b) -> bool:
    """The same λ_R (or β): equal numbers, or the same tensor object (a tensor may be in a
    graph or change in place, so only identity counts)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return a is b
    return float(a) == float(b)


def _is_scalar(beta) -> bool:
    """One β for the whole batch: a number or a 0-d tensor (in the graph or not)."""
    return isinstance(beta, (int, float)) or (isinstance(beta, torch.Tensor) and beta.dim() == 0)
