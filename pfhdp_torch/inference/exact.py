"""The exact likelihood of traces when nothing in it depends on the human's tracker
(docs/model.md §7, docs/datasets.md).

Eq. 1 gives the human's action probability at her estimate b_H of the robot's belief:

    π_H(a_H | s, b_H, a_R, θ; β) ∝ exp(β Qᵈ(s, b_H, a_H, a_R, θ)).

Qᵈ depends on the belief only through the robot's future actions (the argmax of Eq. 4
over a_R at later levels of the recursion). So it does *not* depend on b_H when

* the human's depth is d = 0 (Q⁰ = Q*, the θ-known team optimum), or
* the game has one preference, |Θ| = 1 (every belief is the point mass), or
* the robot has one action, |A_R| = 1 (its "choice" is fixed whatever it believes).

Then the tracker is not needed at all — no particles, no randomness — and the
log-likelihood is a gather from per-game tables of log π_H:

    log p(D_i | θ, β) = Σ_t log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β),
    log p(D_i | β)    = log Σ_θ p(θ) p(D_i | θ, β)          (or θ̂_i when known).

The moves of all traces of all games are packed end to end (``[move]`` index tensors,
no padding), so one evaluation costs O(moves · A_H · |Θ|) at depth 0 and, at depth ≥ 1,
one call of the game's planner over the states the traces visit; memory is linear in
the number of moves and in S · A_H · A_R · K. Nothing of size S² is ever built.

:func:`exact_path_applies` says when this path is exact; :class:`ExactLikelihood` holds
the packed moves and the per-game planners and evaluates the per-trace tables as a
differentiable function of β (one β, or one per trace).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch

from ..errors import FitError
from ..game import CIRLGame
from ..planning import BeliefSpacePlanner, value_iteration
from .traces import TraceSet

__all__ = ["ExactLikelihood", "exact_path_applies", "why_exact"]


def why_exact(game: CIRLGame, depth: int) -> str | None:
    """Why the human's likelihood on ``game`` at depth ``depth`` needs no tracker (a short
    reason), or ``None`` when it does need one."""
    if depth == 0:
        return "the human's depth is 0 (Q = Q*)"
    if game.num_thetas == 1:
        return "the game has one preference (|Θ| = 1)"
    if game.num_actions_r == 1:
        return "the robot has one action (|A_R| = 1)"
    return None


def exact_path_applies(games, depth: int) -> bool:
    """True when no game's likelihood depends on the tracker (see the module docstring).

    Args:
        games: a :class:`~pfhdp_torch.game.CIRLGame`, a sequence or a ``{name: game}``.
        depth: the human's depth d.
    """
    if isinstance(games, CIRLGame):
        games = [games]
    elif isinstance(games, Mapping):
        games = list(games.values())
    return all(why_exact(g, depth) is not None for g in games)


class ExactLikelihood:
    """Per-trace log-likelihood tables of a (multi-game) :class:`TraceSet`, exact and
    tracker-free (the module docstring says when that is valid).

    Args:
        traces: validated traces, of one or several games.
        depth: the human's depth d (the same for every game).
        planners: ``{game key: BeliefSpacePlanner}`` to use at depth ≥ 1 (default: one
            :class:`~pfhdp_torch.planning.BeliefSpacePlanner` per game).
        dtype: floating type of the tables (default: the first game's).

    Attributes:
        num_traces, num_moves, num_thetas (the largest |Θ| over the games);
        log_prior: log p(θ) per trace, ``[trace, theta]`` (−inf on θ columns past a
        game's |Θ|); valid_theta: ``[trace, theta]`` bool.
    """

    def __init__(self, traces: TraceSet, *, depth: int,
                 planners: Mapping[str, BeliefSpacePlanner] | None = None,
                 dtype: torch.dtype | None = None):
        games = traces.games
        bad = [k for k, g in games.items() if why_exact(g, depth) is None]
        if bad:
            raise FitError(f"the exact likelihood needs no tracker only when the human's "
                           f"depth is 0, |Θ| = 1 or |A_R| = 1; game(s) {bad[:5]} have depth "
                           f"{depth}, |Θ| > 1 and a robot with several actions")
        self.traces, self.depth = traces, depth
        keys = list(games)
        first = games[keys[0]]
        self.dtype = dtype or first.dtype
        self.num_traces = len(traces)
        pk = traces.packed()
        self.packed = pk
        self.num_moves = int(pk.states.shape[0])
        self.num_thetas = TH = max(g.num_thetas for g in games.values())
        AH = max(g.num_actions_h for g in games.values())
        n, M = self.num_traces, self.num_moves
        game_of_move = pk.game[pk.trace]  # [move]
        self._trace_of_move = pk.trace
        log_prior = torch.full((n, TH), -math.inf, dtype=self.dtype)
        for gi, k in enumerate(keys):
            g = games[k]
            rows = (pk.game == gi).nonzero().flatten()
            log_prior[rows, : g.num_thetas] = g.prior.to(self.dtype).log()
        self.log_prior = log_prior
        self.valid_theta = torch.isfinite(log_prior)
        self._moves_of_game = [(game_of_move == gi).nonzero().flatten() for gi in range(len(keys))]
        self._keys = keys
        valid_a = torch.zeros(M, AH, dtype=torch.bool)
        for gi, k in enumerate(keys):
            valid_a[self._moves_of_game[gi], : games[k].num_actions_h] = True
        self._valid_a = valid_a
        if depth == 0:
            # per move: Q*(s, ·, a_R, θ) [move, action_h, theta] (zero-padded)
            q_rows = torch.zeros(M, AH, TH, dtype=self.dtype)
            for gi, k in enumerate(keys):
                g, idx = games[k], self._moves_of_game[gi]
                if not len(idx):
                    continue
                q = value_iteration(g).to(self.dtype)  # [S, AH, AR, Θ]
                rows = q[pk.states[idx], :, pk.actions_r[idx], :]  # [m, AH_g, Θ_g]
                q_rows[idx, : g.num_actions_h, : g.num_thetas] = rows
            self._q_rows = q_rows
        else:
            self.planners = dict(planners or {})
            for k in keys:
                if k not in self.planners:
                    self.planners[k] = BeliefSpacePlanner(games[k], depth=depth)
                elif self.planners[k].game is not games[k]:
                    raise FitError(f"the planner given for game {k!r} is for another game")
            self._uniq = []
            for gi in range(len(keys)):
                idx = self._moves_of_game[gi]
                su, inv = torch.unique(pk.states[idx], return_inverse=True)
                self._uniq.append((su, inv))

    # ------------------------------------------------------------------ tables
    def _beta_moves(self, beta):
        """β per move ``[move]`` (or a 0-d β shared by all)."""
        if isinstance(beta, torch.Tensor) and beta.dim() == 1:
            if beta.shape[0] != self.num_traces:
                raise ValueError(f"beta per trace must have shape [{self.num_traces}], got "
                                 f"{tuple(beta.shape)}")
            return beta.to(self.dtype)[self._trace_of_move]
        return torch.as_tensor(beta, dtype=self.dtype)

    def log_pi_rows(self, beta) -> torch.Tensor:
        """log π_H(· | s⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) (Eq. 1) over every human action at every recorded
        move, ``[move, action_h, theta]`` (−inf past a game's |A_H|, 0 past its |Θ|).

        Args:
            beta: β — a float, a 0-d tensor (may require grad) or ``[trace]``.
        """
        bm = self._beta_moves(beta)
        if self.depth == 0:
            b = bm[..., None, None] if bm.dim() else bm
            logits = (b * self._q_rows).masked_fill(~self._valid_a[..., None], -math.inf)
            return torch.log_softmax(logits, 1)  # Eq. 1 at Q⁰ = Q*
        pk = self.packed
        AH = self._valid_a.shape[1]
        out = torch.zeros(self.num_moves, AH, self.num_thetas, dtype=self.dtype)
        out = out.masked_fill(~self._valid_a[..., None], -math.inf)
        for gi, k in enumerate(self._keys):
            idx = self._moves_of_game[gi]
            if not len(idx):
                continue
            planner = self.planners[k]
            g = planner.game
            if bm.dim():  # β per move: evaluate at every move
                st, b, pos = pk.states[idx], bm[idx], torch.arange(len(idx))
            else:  # one β: evaluate once per visited state
                (st, pos), b = self._uniq[gi], bm
            # any belief will do: under the exact-path conditions Qᵈ does not depend on it
            belief = g.prior.to(self.dtype).expand(*st.shape, g.num_thetas)
            lp = planner.evaluate(st, belief, b).log_pi_h  # [*, AH_g, AR_g, Θ_g]
            lp = lp[pos, :, pk.actions_r[idx]]  # [m, AH_g, Θ_g]
            out = out.index_put((idx[:, None, None], torch.arange(g.num_actions_h)[:, None],
                                 torch.arange(g.num_thetas)[None, :]), lp)
        return out

    def log_pi_moves(self, beta) -> torch.Tensor:
        """log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) of every recorded move, ``[move, theta]``."""
        rows = self.log_pi_rows(beta)
        idx = self.packed.actions_h[:, None, None].expand(rows.shape[0], 1, rows.shape[2])
        return rows.gather(1, idx).squeeze(1)

    def log_lik_table(self, beta) -> torch.Tensor:
        """Σ_t log π_H per trace and θ: log p(D_i | θ, β), ``[trace, theta]``."""
        ll = self.log_pi_moves(beta)
        table = torch.zeros(self.num_traces, self.num_thetas, dtype=ll.dtype)
        return table.index_add(0, self._trace_of_move, ll)

    def log_marginal(self, table: torch.Tensor, theta: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """log p(D_i | β) ``[trace]``: θ summed out under each game's prior, or at the known
        θ̂_i (``theta [trace]``, with its prior term, as an observed site)."""
        joint = table + self.log_prior
        if theta is not None:
            return joint.gather(-1, theta[:, None]).squeeze(-1)
        return torch.logsumexp(joint, -1)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        """p(θ | D_i, β) ``[trace, theta]``."""
        return torch.softmax(table + self.log_prior, -1)

    def all_optimal(self, beta, theta: torch.Tensor | None = None) -> bool:
        """Every recorded action is optimal (within round-off) under some θ per trace (the
        known θ̂ where given, ``theta [trace]``) at β: the likelihood then increases
        without bound in β and the maximum-likelihood β is infinite."""
        with torch.no_grad():
            rows = self.log_pi_rows(beta)  # [move, AH, Θ]; log π is monotone in Q
            chosen = rows.gather(1, self.packed.actions_h[:, None, None].expand(
                rows.shape[0], 1, rows.shape[2])).squeeze(1)
            best = rows.amax(1)
            tol = 1e3 * torch.finfo(rows.dtype).eps * best.abs().clamp_min(1.0)
            not_opt = (chosen < best - tol).to(rows.dtype)  # [move, Θ]
            count = torch.zeros(self.num_traces, self.num_thetas, dtype=rows.dtype)
            per = (count.index_add(0, self._trace_of_move, not_opt) == 0) & self.valid_theta
            if theta is not None:
                return bool(per.gather(-1, theta[:, None]).all())
            return bool(per.any(-1).all())
