"""POMCP (Silver & Veness 2010) over the Malik reduction of a CIRL game, batched.

The reduction (Malik et al. 2018; HumanCompatibleAI/assistance-games ``reduction.py``):
with a fixed model of the human π(a_H | s, a_R, θ), the robot faces a POMDP whose hidden
state is (s, θ), whose action is a_R and whose observation is the human's reply a_H
(and s'). POMCP searches it with a tree of histories:

- the root holds the robot's belief b_R; each simulation starts from θ ~ b_R;
- **robot nodes** (histories h) choose a_R by UCB1,
  a_R = argmax_a Q(h, a) + c √(ln N(h) / N(h, a))   (ties to the lowest index); a new
  history starts every action with ``prior_visits`` virtual visits at the depth-0 value
  Σ_θ b(θ) W(s, a_R, θ) of the root belief (Silver & Veness's domain-knowledge
  initialisation), so that a small search does not waste its few visits of a deep node
  on arbitrary actions; with ``prior_visits = 0`` untried actions go first;
- **human nodes** (h, a_R) branch on a_H: the simulation draws
  a_H ~ π(· | s, a_R, θ) with the simulation's θ — per-θ values Q*(s, a_H, a_R; θ) decide
  which branch each θ takes — and then s' ~ T(· | s, a_H, a_R); the child history is
  (h, a_R, a_H, s'). Every history keeps per-θ visit counts N(h, θ) (the posterior over
  θ at h is their normalisation) and per-θ mean returns V(h, θ);
- a simulation adds at most one history (the first one not yet in the tree) and stops
  there, or at depth H; its leaf value is the θ-known team optimum
  V*(s, θ) = max_{a_H, a_R} Q*(s, a_H, a_R; θ) (the same leaves as the belief-space
  recursion of PFHDP);
- the return G = Σ_d γ^d r_d + γ^D V*(s_D, θ) is backed up along the path with running
  means.

So as simulations grow the root estimate max_a Q(root, a) converges to the exact
depth-H belief-space value

    V_0(s, b) = Σ_θ b(θ) V*(s, θ),
    V_k(s, b) = max_{a_R} Σ_θ b(θ) Σ_{a_H} π(a_H|s,a_R,θ)
                [r(s,a_H,a_R;θ) + γ Σ_{s'} T(s'|s,a_H,a_R) V_{k−1}(s', b'_{a_R,a_H})],
    b'_{a_R,a_H}(θ) ∝ π(a_H | s, a_R, θ) b(θ),

checked against brute force on a tiny game in ``tests/test_baselines.py``.

Batching: episodes are the batch dimension, and each episode runs ``num_trees``
independent trees (root parallelisation, Chaslot et al. 2008) whose root statistics are
pooled: Q(root, a) = Σ_k N_k(a) Q_k(a) / Σ_k N_k(a). One simulation step is a handful of
tensor operations over all E · K trees at once. All random numbers of an episode come
from its own generator, drawn up front, so the same seed gives the same search alone or
inside a batch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import torch

from .._numerics import episode_uniforms
from ..game import CIRLGame

__all__ = ["POMCPConfig", "POMCPResult", "draw_search_uniforms", "pomcp_search"]


@dataclass(frozen=True)
class POMCPConfig:
    """Search settings.

    Attributes:
        num_simulations: simulations per decision and episode, split evenly over the trees
            (rounded up to a multiple of ``num_trees``).
        num_trees: K, independent root-parallel trees per episode.
        horizon: H, the deepest tree level; values below it are the leaves V*(s, θ).
        exploration: c of UCB1 in units of the spread max Q* − min Q* of the game.
        prior_visits: virtual visits of each action of a new history at its depth-0 value.
    """

    num_simulations: int = 256
    num_trees: int = 16
    horizon: int = 3
    exploration: float = 0.25
    prior_visits: float = 1.0

    def __post_init__(self):
        for name in ("num_simulations", "num_trees", "horizon"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer ≥ 1, got {v!r}")
        for name in ("exploration", "prior_visits"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number ≥ 0, got {v!r}")

    @property
    def rounds(self) -> int:
        """Sequential simulations per tree."""
        return -(-self.num_simulations // self.num_trees)


class POMCPResult(NamedTuple):
    """Root statistics of one search, pooled over an episode's trees.

    Attributes:
        q: Q(root, a_R), ``[batch, action_r]`` (−inf where never tried).
        visits: N(root, a_R), ``[batch, action_r]``.
        value: max_a Q(root, a), ``[batch]``.
        theta_visits: N(root, θ), ``[batch, theta]``.
        theta_value: V(root, θ), per-θ mean return, ``[batch, theta]`` (NaN if unvisited).
        child_belief: posterior over θ at every root child (a_R, a_H, k) estimated from its
            per-θ visit counts, ``[batch, action_r, action_h, k, theta]`` (NaN if unvisited).
        child_visits: visits of every root child, ``[batch, action_r, action_h, k]``.
        num_nodes: histories in the trees, ``[batch, trees]``.
    """

    q: torch.Tensor
    visits: torch.Tensor
    value: torch.Tensor
    theta_visits: torch.Tensor
    theta_value: torch.Tensor
    child_belief: torch.Tensor
    child_visits: torch.Tensor
    num_nodes: torch.Tensor


def _uniform_width(config: POMCPConfig, game: CIRLGame) -> int:
    # per simulation: θ, then per level a_H (and the successor when the game is stochastic)
    per_level = 1 if game.is_deterministic else 2
    return 1 + per_level * config.horizon


def draw_search_uniforms(generators: Sequence[torch.Generator], config: POMCPConfig,
                         game: CIRLGame) -> torch.Tensor:
    """All U[0, 1) draws of one decision, from each episode's own generator.

    Returns:
        ``[batch, trees, rounds, width]`` with ``width = 1 + H`` (deterministic game) or
        ``1 + 2H``.
    """
    shape = (config.num_trees, config.rounds, _uniform_width(config, game))
    # drawn on the generators' device and moved: the same draws on every device
    return episode_uniforms(generators, game.dtype, shape, device=game.device)


def _inverse_cdf(cdf: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Index k with cdf[k−1] ≤ u · cdf[−1] < cdf[k]; ``cdf [*, n]``, ``u [*]``."""
    idx = (cdf <= (u * cdf[..., -1]).unsqueeze(-1)).sum(-1)
    return idx.clamp(max=cdf.shape[-1] - 1)


def pomcp_search(
    game: CIRLGame,
    *,
    state: torch.Tensor,
    belief: torch.Tensor,
    log_pi_model: torch.Tensor,
    leaf_value: torch.Tensor,
    action_value: torch.Tensor,
    uniforms: torch.Tensor,
    config: POMCPConfig,
    exploration_scale: float = 1.0,
) -> POMCPResult:
    """Batched POMCP over the Malik reduction (module docstring).

    Args:
        game: the CIRL game (rewards, transitions, discount, terminal states).
        state: the root state s⁽ᵗ⁾, ``[batch]`` long.
        belief: the root belief b_R, ``[batch, theta]``.
        log_pi_model: the human model the tree branches with,
            log π(a_H | s, a_R, θ), ``[state, action_h, action_r, theta]``.
        leaf_value: V*(s, θ), ``[state, theta]``.
        action_value: W(s, a_R, θ) = Σ_{a_H} π(a_H|s,a_R,θ) Q*(s, a_H, a_R; θ) of the
            model, ``[state, action_r, theta]`` (the initial values of new histories).
        uniforms: from :func:`draw_search_uniforms`, ``[batch, trees, rounds, width]``.
        config: the search settings.
        exploration_scale: the absolute UCB constant is ``config.exploration · scale``.
    Returns:
        :class:`POMCPResult`.
    """
    E = belief.shape[0]
    K, R = config.num_trees, config.rounds
    if uniforms.shape[:3] != (E, K, R) or uniforms.shape[3] != _uniform_width(config, game):
        raise ValueError(
            f"uniforms must have shape {(E, K, R, _uniform_width(config, game))}, "
            f"got {tuple(uniforms.shape)}"
        )
    trees = _Trees(game, state=state, belief=belief, log_pi_model=log_pi_model,
                   leaf_value=leaf_value, action_value=action_value, config=config,
                   exploration_scale=exploration_scale)
    u_all = uniforms.reshape(E * K, R, -1)
    for r in range(R):
        trees.simulate(u_all[:, r])
    return trees.pooled_root(E, K)


class _Trees:
    """The statistics of the E · K search trees (B = E · K rows), as flat tensors.

    Per tree ``b`` and history ``h`` (``0`` = the root; at most ``M = rounds + 1``):
    ``child [B, M, AR, AH, K]`` (the history after (a_R, a_H, s'_k), −1 if absent),
    ``node_n`` N(h), ``act_n`` N(h, a_R), ``act_q`` Q(h, a_R), ``theta_n`` N(h, θ) and
    ``theta_v`` V(h, θ); ``count [B]`` is the next free history index. Gathers and scatters
    go through flat views with one index tensor each (cheaper than several).
    """

    def __init__(self, game: CIRLGame, *, state, belief, log_pi_model, leaf_value,
                 action_value, config: POMCPConfig, exploration_scale: float):
        E, TH = belief.shape
        K, R, H = config.num_trees, config.rounds, config.horizon
        AH, AR, KS = game.num_actions_h, game.num_actions_r, game.next_state.shape[-1]
        S = game.num_states
        dtype = belief.dtype
        B = E * K
        M = R + 1  # every simulation adds at most one history
        self.game, self.action_value = game, action_value
        self.dims = (B, M, AH, AR, KS, TH, H)
        self.c = float(config.exploration) * float(exploration_scale)
        self.stochastic = KS > 1
        self.big = torch.finfo(dtype).max
        self.n0 = float(config.prior_visits)
        self.root_state = state.repeat_interleave(K, 0)  # [B]
        self.belief_b = belief.repeat_interleave(K, 0)  # [B, theta]
        self.belief_cdf = self.belief_b.cumsum(-1)
        dev = game.device
        self.child = torch.full((B, M, AR, AH, KS), -1, dtype=torch.long, device=dev)
        self.count = torch.ones(B, dtype=torch.long, device=dev)
        self.node_n = torch.zeros(B, M, dtype=dtype, device=dev)
        self.act_n = torch.zeros(B, M, AR, dtype=dtype, device=dev)
        self.act_q = torch.zeros(B, M, AR, dtype=dtype, device=dev)
        self.theta_n = torch.zeros(B, M, TH, dtype=dtype, device=dev)
        self.theta_v = torch.zeros(B, M, TH, dtype=dtype, device=dev)
        if self.n0 > 0:
            self.act_n[:, 0] = self.n0
            self.act_q[:, 0] = self._initial_q(self.root_state, self.belief_b)
        # flat views
        self.act_n_rows, self.act_q_rows = self.act_n.view(B * M, AR), self.act_q.view(B * M, AR)
        self.act_n_f, self.act_q_f = self.act_n.view(-1), self.act_q.view(-1)
        self.node_n_f, self.theta_n_f = self.node_n.view(-1), self.theta_n.view(-1)
        self.theta_v_f, self.child_f = self.theta_v.view(-1), self.child.view(-1)
        # π(a_H | s, a_R, θ) as a CDF over a_H, rows (s, a_R, θ); successors' CDF by (s, a_H, a_R)
        self.model_rows = log_pi_model.exp().permute(0, 2, 3, 1).cumsum(-1).reshape(
            S * AR * TH, AH)
        self.succ_rows = game.next_prob.cumsum(-1).reshape(S * AH * AR, KS)
        self.next_f, self.reward_f = game.next_state.reshape(-1), game.reward.reshape(-1)
        self.leaf_f = leaf_value.reshape(-1)
        self.base = torch.arange(B, device=dev) * M  # flat index of each tree's root history
        self.zeros = torch.zeros(B, dtype=torch.long, device=dev)

    def _initial_q(self, s_: torch.Tensor, b_: torch.Tensor) -> torch.Tensor:
        """Σ_θ b(θ) W(s, a_R, θ), ``[n, action_r]``."""
        return (self.action_value[s_] @ b_.unsqueeze(-1)).squeeze(-1)

    def simulate(self, u: torch.Tensor) -> None:
        """One simulation in every tree from its uniforms ``u [B, width]``."""
        theta = _inverse_cdf(self.belief_cdf, u[:, 0])  # θ ~ b_R
        hist, s, path = self._descend(theta, u)
        self._backup(hist, s, theta, path)

    def _descend(self, theta, u):
        """Select by UCB1, branch on a_H and s', add the first new history; returns the
        history and state where the simulation stopped and the path ``[(h, a_R, r, on)]``."""
        B, M, AH, AR, KS, TH, H = self.dims
        game = self.game
        hist, s = self.base, self.root_state
        active = torch.ones(B, dtype=torch.bool, device=game.device)
        path = []
        for d in range(H):
            # robot node: UCB1 over a_R (ties to the lowest index)
            n_a = self.act_n_rows.index_select(0, hist)  # [B, AR]
            n_h = self.node_n_f.index_select(0, hist).clamp_min(1.0)
            bonus = self.c * torch.sqrt(torch.log(n_h).unsqueeze(-1) / n_a.clamp_min(1.0))
            score = torch.where(n_a > 0, self.act_q_rows.index_select(0, hist) + bonus, self.big)
            a_r = score.argmax(-1)  # first maximum
            # human node: a_H ~ π(· | s, a_R, θ), then s' ~ T(· | s, a_H, a_R)
            col = 1 + (2 * d if self.stochastic else d)
            a_h = _inverse_cdf(self.model_rows.index_select(0, (s * AR + a_r) * TH + theta),
                               u[:, col])
            sha = (s * AH + a_h) * AR + a_r  # flat (s, a_H, a_R)
            if self.stochastic:
                k = _inverse_cdf(self.succ_rows.index_select(0, sha), u[:, col + 1])
            else:
                k = self.zeros
            s_next = self.next_f.index_select(0, sha * KS + k)
            reward = self.reward_f.index_select(0, sha * TH + theta)
            reward = reward.masked_fill(game.terminal.index_select(0, s), 0.0)
            path.append((hist, a_r, reward, active))
            hist, s, active = self._expand(hist, s, s_next, a_r, a_h, k, active)
        return hist, s, path

    def _expand(self, hist, s, s_next, a_r, a_h, k, active):
        """Move to the child history (a_R, a_H, s'_k), adding it when new (a simulation
        stops at the history it added)."""
        B, M, AH, AR, KS, TH, H = self.dims
        ci = ((hist * AR + a_r) * AH + a_h) * KS + k  # flat child slot
        nxt = self.child_f.index_select(0, ci)
        new = (nxt < 0) & active
        if bool(new.any()):
            idx = self.count[new]
            self.child_f[ci[new]] = idx
            if self.n0 > 0:
                h_new = self.base[new] + idx
                self.act_n_rows[h_new] = self.n0
                self.act_q_rows[h_new] = self._initial_q(s_next[new], self.belief_b[new])
        nxt = torch.where(new, self.count, nxt)
        self.count = self.count + new.long()
        hist = torch.where(active, self.base + nxt, hist)
        s = torch.where(active, s_next, s)
        return hist, s, active & ~new

    def _backup(self, hist, s, theta, path) -> None:
        """Leaf V*(s, θ) at the last history, then G = r + γ G' up the path (running means)."""
        B, M, AH, AR, KS, TH, H = self.dims
        gamma, dtype = self.game.gamma, self.act_q.dtype
        ret = self.leaf_f.index_select(0, s * TH + theta)
        ht = hist * TH + theta
        tn = self.theta_n_f.index_select(0, ht) + 1
        tv = self.theta_v_f.index_select(0, ht)
        self.theta_n_f[ht] = tn
        self.theta_v_f[ht] = tv + (ret - tv) / tn
        self.node_n_f[hist] = self.node_n_f.index_select(0, hist) + 1
        for h_d, a_d, r_d, act_d in reversed(path):
            ret = torch.where(act_d, r_d + gamma * ret, ret)  # G = r + γ G'
            m = act_d.to(dtype)
            ha = h_d * AR + a_d
            n_new = self.act_n_f.index_select(0, ha) + m
            q_old = self.act_q_f.index_select(0, ha)
            self.act_n_f[ha] = n_new
            self.act_q_f[ha] = q_old + m * (ret - q_old) / n_new.clamp_min(1.0)
            self.node_n_f[h_d] = self.node_n_f.index_select(0, h_d) + m
            ht = h_d * TH + theta
            tn = self.theta_n_f.index_select(0, ht) + m
            tv = self.theta_v_f.index_select(0, ht)
            self.theta_n_f[ht] = tn
            self.theta_v_f[ht] = tv + m * (ret - tv) / tn.clamp_min(1.0)

    def pooled_root(self, E: int, K: int) -> POMCPResult:
        """The root statistics of each episode's K trees, pooled."""
        B, M, AH, AR, KS, TH, H = self.dims
        n_root = self.act_n[:, 0].reshape(E, K, AR)
        q_root = self.act_q[:, 0].reshape(E, K, AR)
        visits = n_root.sum(1)
        q = (n_root * q_root).sum(1) / visits.clamp_min(1.0)
        q = torch.where(visits > 0, q, torch.full_like(q, -torch.inf))
        tn_root = self.theta_n[:, 0].reshape(E, K, TH)
        theta_visits = tn_root.sum(1)
        theta_value = (tn_root * self.theta_v[:, 0].reshape(E, K, TH)).sum(1) / theta_visits
        # posterior over θ at each root child, from the per-θ visit counts of its history
        kids = self.child[:, 0]  # [B, AR, AH, KS]
        rows = torch.arange(B, device=kids.device)
        kid_n = self.theta_n[rows[:, None, None, None], kids.clamp_min(0)]  # [B,AR,AH,KS,Θ]
        kid_n = torch.where((kids >= 0).unsqueeze(-1), kid_n, torch.zeros_like(kid_n))
        kid_n = kid_n.reshape(E, K, AR, AH, KS, TH).sum(1)
        child_visits = kid_n.sum(-1)
        child_belief = kid_n / child_visits.unsqueeze(-1)
        return POMCPResult(q=q, visits=visits, value=q.amax(-1), theta_visits=theta_visits,
                           theta_value=theta_value, child_belief=child_belief,
                           child_visits=child_visits, num_nodes=self.count.reshape(E, K))
