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
from .model import BetaModel, PaddedLayout, TrackerSettings, theta_log_marginal, theta_posterior
from .traces import TraceSet

__all__ = ["ExactBetaModel", "ExactLikelihood", "build_exact_model", "exact_path_applies",
           "why_exact"]


def _offered_rows(game: CIRLGame, states: torch.Tensor) -> torch.Tensor:
    """``[move, action_h]`` bool: the human actions the game offers at each move's state
    (its ``action_mask_h``, every action without one)."""
    if game.action_mask_h is None:
        return torch.ones(states.shape[0], game.num_actions_h, dtype=torch.bool,
                          device=states.device)
    return game.action_mask_h[states]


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
        self.device = dev = first.device  # the games' (and the packed moves') device
        self.num_traces = len(traces)
        pk = traces.packed()
        self.packed = pk
        self.num_moves = int(pk.states.shape[0])
        self.num_thetas = TH = max(g.num_thetas for g in games.values())
        AH = max(g.num_actions_h for g in games.values())
        n, M = self.num_traces, self.num_moves
        game_of_move = pk.game[pk.trace]  # [move]
        self._trace_of_move = pk.trace
        log_prior = torch.full((n, TH), -math.inf, dtype=self.dtype, device=dev)
        for gi, k in enumerate(keys):
            g = games[k]
            rows = (pk.game == gi).nonzero().flatten()
            log_prior[rows, : g.num_thetas] = g.prior.to(self.dtype).log()
        self.log_prior = log_prior
        self.valid_theta = torch.isfinite(log_prior)
        self._moves_of_game = [(game_of_move == gi).nonzero().flatten() for gi in range(len(keys))]
        self._keys = keys
        valid_a = torch.zeros(M, AH, dtype=torch.bool, device=dev)
        for gi, k in enumerate(keys):
            # the game's actions at the move's state: all of them, or those its action mask
            # offers (π_H = 0 on the others, as in the planner)
            valid_a[self._moves_of_game[gi], : games[k].num_actions_h] = _offered_rows(
                games[k], pk.states[self._moves_of_game[gi]])
        self._valid_a = valid_a
        if depth == 0:
            # Q*(s, ·, a_R, θ) once per distinct (game, s, a_R) a move visits:
            # q_rows [row, action_h, theta] (zero-padded), row_of_move [move]
            code = torch.empty(M, dtype=torch.long, device=dev)
            base = 0
            for gi, k in enumerate(keys):
                g, idx = games[k], self._moves_of_game[gi]
                code[idx] = base + pk.states[idx] * g.num_actions_r + pk.actions_r[idx]
                base += g.num_states * g.num_actions_r
            uniq, self._row_of_move = torch.unique(code, return_inverse=True)
            U = int(uniq.shape[0])
            q_rows = torch.zeros(U, AH, TH, dtype=self.dtype, device=dev)
            valid_u = torch.zeros(U, AH, dtype=torch.bool, device=dev)
            for gi, k in enumerate(keys):
                g, idx = games[k], self._moves_of_game[gi]
                if not len(idx):
                    continue
                rows = self._row_of_move[idx]
                q = value_iteration(g).to(self.dtype)  # [S, AH, AR, Θ]
                q_rows[rows, : g.num_actions_h, : g.num_thetas] = q[pk.states[idx], :,
                                                                     pk.actions_r[idx], :]
                valid_u[rows, : g.num_actions_h] = _offered_rows(g, pk.states[idx])
            self._q_rows, self._valid_u = q_rows, valid_u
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
            return beta.to(self.device, self.dtype)[self._trace_of_move]
        if isinstance(beta, torch.Tensor):  # a move that keeps β's gradient
            return beta.to(self.device, self.dtype)
        return torch.as_tensor(beta, dtype=self.dtype, device=self.device)

    def log_pi_rows(self, beta) -> torch.Tensor:
        """log π_H(· | s⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) (Eq. 1) over every human action at every recorded
        move, ``[move, action_h, theta]`` (−inf past a game's |A_H|, 0 past its |Θ|).

        Args:
            beta: β — a float, a 0-d tensor (may require grad) or ``[trace]``.
        """
        bm = self._beta_moves(beta)
        if self.depth == 0:
            if not bm.dim():
                return self._log_pi_unique(bm)[self._row_of_move]
            logits = bm[:, None, None] * self._q_rows[self._row_of_move]
            logits = logits.masked_fill(~self._valid_a[..., None], -math.inf)
            return torch.log_softmax(logits, 1)  # Eq. 1 at Q⁰ = Q*
        return self._planner_rows(bm, "log_pi_h")

    def _planner_rows(self, bm: torch.Tensor, field: str) -> torch.Tensor:
        """Depth ≥ 1: ``field`` (``"log_pi_h"`` or ``"q"``) of the planner's output at every
        recorded move, ``[move, action_h, theta]`` (−inf past a game's |A_H|, 0 past its
        |Θ|); one planner call per game, over the distinct states (with one β) or (state, β)
        pairs (a β per person) that its moves visit."""
        pk = self.packed
        AH = self._valid_a.shape[1]
        dev = self.device
        out = torch.zeros(self.num_moves, AH, self.num_thetas, dtype=self.dtype, device=dev)
        out = out.masked_fill(~self._valid_a[..., None], -math.inf)
        for gi, k in enumerate(self._keys):
            idx = self._moves_of_game[gi]
            if not len(idx):
                continue
            planner = self.planners[k]
            g = planner.game
            if bm.dim():  # β per move (e.g. per person): once per distinct (state, β)
                vals, which = torch.unique(bm[idx].detach(), return_inverse=True)
                keys, pos = torch.unique(pk.states[idx] * len(vals) + which,
                                         return_inverse=True)
                st = keys // len(vals)
                # a move of each (state, β) row, for its β in the autograd graph
                rep = torch.empty(len(keys), dtype=torch.long, device=dev)
                rep[pos] = torch.arange(len(idx), device=dev)
                b = bm[idx[rep]]
            else:  # one β: evaluate once per visited state
                (st, pos), b = self._uniq[gi], bm
            # any belief will do: under the exact-path conditions Qᵈ does not depend on it
            belief = g.prior.to(self.dtype).expand(*st.shape, g.num_thetas)
            x = getattr(planner.evaluate(st, belief, b), field)  # [*, AH_g, AR_g, Θ_g]
            x = x[pos, :, pk.actions_r[idx]]  # [m, AH_g, Θ_g]
            out = out.index_put((idx[:, None, None],
                                 torch.arange(g.num_actions_h, device=dev)[:, None],
                                 torch.arange(g.num_thetas, device=dev)[None, :]), x)
        return out  # (log π_H ≈ MASKED_LOGIT, π_H = 0, where a game's mask offers nothing)

    def _log_pi_unique(self, beta: torch.Tensor) -> torch.Tensor:
        """Depth 0, one β: log π over the distinct (game, s, a_R) rows, ``[row, AH, Θ]``."""
        logits = (beta * self._q_rows).masked_fill(~self._valid_u[..., None], -math.inf)
        return torch.log_softmax(logits, 1)  # Eq. 1 at Q⁰ = Q*

    def log_pi_moves(self, beta) -> torch.Tensor:
        """log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) of every recorded move, ``[move, theta]``."""
        bm = self._beta_moves(beta)
        if self.depth == 0 and not bm.dim():  # gather from the distinct rows
            return self._log_pi_unique(bm)[self._row_of_move, self.packed.actions_h]
        rows = self.log_pi_rows(beta)
        idx = self.packed.actions_h[:, None, None].expand(rows.shape[0], 1, rows.shape[2])
        return rows.gather(1, idx).squeeze(1)

    def log_lik_table(self, beta) -> torch.Tensor:
        """Σ_t log π_H per trace and θ: log p(D_i | θ, β), ``[trace, theta]``."""
        ll = self.log_pi_moves(beta)
        table = torch.zeros(self.num_traces, self.num_thetas, dtype=ll.dtype, device=ll.device)
        return table.index_add(0, self._trace_of_move, ll)

    def log_marginal_derivs(self, beta: torch.Tensor, theta: torch.Tensor | None = None
                            ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """log p(D_i | β_i) and its first two derivatives in b_i = log β_i, per trace, in
        one pass without autograd (depth 0 only).

        With z = β Q*(s, ·, a_R, θ) and π = softmax(z) at every move (Eq. 1 at Q⁰ = Q*),
        d/dβ log π(a) = Q(a) − E_π[Q] and d²/dβ² log π(a) = −Var_π[Q]; summed per trace and
        θ into ℓ_θ, ℓ_θ', ℓ_θ'', θ̂ summed out under w_θ = p(θ | D_i, β):
        ℓ' = Σ w ℓ_θ', ℓ'' = Σ w (ℓ_θ'' + ℓ_θ'²) − ℓ'² (at the known θ̂: its own terms);
        then d/db = β ℓ', d²/db² = β ℓ' + β² ℓ''.

        Args:
            beta: β per trace ``[trace]`` (or one β, 0-d).
            theta: known θ̂ per trace ``[trace]`` (``None``: summed out).
        Returns:
            ``(value, d/db, d²/db²)``, each ``[trace]``.
        """
        if self.depth != 0:
            raise FitError("log_marginal_derivs is the depth-0 likelihood's")
        bm = self._beta_moves(beta)  # [move]
        q = self._q_rows[self._row_of_move]  # [move, AH, Θ] (0 past a game's |A_H|)
        logits = (bm[:, None, None] * q).masked_fill(~self._valid_a[..., None], -math.inf)
        logp = torch.log_softmax(logits, 1)
        p = logp.exp()
        e1 = (p * q).sum(1)  # E_π[Q]  [move, Θ]
        e2 = (p * q * q).sum(1)
        a = self.packed.actions_h[:, None, None].expand(q.shape[0], 1, q.shape[2])
        lp_a, q_a = logp.gather(1, a).squeeze(1), q.gather(1, a).squeeze(1)
        n, TH = self.num_traces, self.num_thetas
        tr = self._trace_of_move

        def per_trace(x):
            return torch.zeros(n, TH, dtype=x.dtype, device=x.device).index_add(0, tr, x)

        t0, t1, t2 = per_trace(lp_a), per_trace(q_a - e1), per_trace(e1 * e1 - e2)
        joint = t0 + self.log_prior
        if theta is not None:
            w = torch.nn.functional.one_hot(theta, TH).to(joint.dtype)
            value = joint.gather(-1, theta[:, None]).squeeze(-1)
        else:
            w = torch.softmax(joint, -1)
            value = torch.logsumexp(joint, -1)
        d1 = (w * t1).sum(-1)
        d2 = (w * (t2 + t1 * t1)).sum(-1) - d1 * d1
        b = torch.as_tensor(beta, dtype=self.dtype, device=d1.device).expand(n)
        back = beta.device if isinstance(beta, torch.Tensor) else torch.device("cpu")
        # on β's device (the CPU of the per-person fit), wherever the likelihood ran
        return tuple(x.to(back) for x in (value, b * d1, b * d1 + b * b * d2))

    def log_marginal(self, table: torch.Tensor, theta: torch.Tensor | None = None
                     ) -> torch.Tensor:
        """log p(D_i | β) ``[trace]``: θ summed out under each game's prior, or at the known
        θ̂_i (``theta [trace]``, with its prior term, as an observed site)."""
        return theta_log_marginal(table, self.log_prior, theta)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        """p(θ | D_i, β) ``[trace, theta]``."""
        return theta_posterior(table, self.log_prior)

    def all_optimal(self, beta, theta: torch.Tensor | None = None) -> tuple[bool, float]:
        """Is every recorded action optimal at β — Qᵈ of the chosen action within round-off
        (10³ ulps) of the best — under the known θ̂ (``theta [trace]``) or some θ per trace?
        Then the likelihood increases without bound in β (the MLE is infinite).

        Returns:
            ``(flag, fraction of the recorded moves whose action is optimal)`` (for the θ
            that makes the most of them optimal, per trace).
        """
        with torch.no_grad():
            bm = self._beta_moves(beta)
            if self.depth == 0:
                q = self._q_rows.masked_fill(~self._valid_u[..., None], -math.inf)
                q = q[self._row_of_move]  # [move, AH, Θ]
            else:  # (an action the state does not offer is never the best)
                q = self._planner_rows(bm, "q").masked_fill(~self._valid_a[..., None],
                                                            -math.inf)
            chosen = q.gather(1, self.packed.actions_h[:, None, None].expand(
                q.shape[0], 1, q.shape[2])).squeeze(1)  # [move, Θ]
            best = q.amax(1)
            tol = 1e3 * torch.finfo(q.dtype).eps * best.abs().clamp_min(1.0)
            opt = (chosen >= best - tol).to(q.dtype)
            n_opt = torch.zeros(self.num_traces, self.num_thetas, dtype=q.dtype,
                                device=q.device).index_add(
                0, self._trace_of_move, opt)  # [trace, Θ]
            steps = self.traces.lengths.to(q.dtype)
            if theta is not None:
                n = n_opt.gather(-1, theta[:, None]).squeeze(-1)
            else:
                n = n_opt.masked_fill(~self.valid_theta, -1).amax(-1)
            frac = float(n.sum()) / max(float(steps.sum()), 1.0)
            return bool((n == steps).all()), frac


class ExactBetaModel(PaddedLayout, BetaModel):
    """The Pyro model of :class:`~.model.BetaModel` on the exact, tracker-free likelihood
    (:class:`ExactLikelihood`); traces may span several games.

    Same latent sites (``beta``, or ``log_beta_loc``/``log_beta_scale``/``log_beta_z`` per
    person) and the same priors; the likelihood enters as
    one ``pyro.factor`` of Σ_i log p(D_i | β) with θ̂ summed out exactly (or observed), so
    there is nothing to enumerate and the objective is deterministic.

    Args:
        traces: validated traces (one or several games).
        depth: the human's depth d.
        planners: per-game planners for depth ≥ 1 (see :class:`ExactLikelihood`).
        beta_r: the recorded β_R per trace (kept for the fit's settings; it does not
            enter this likelihood).
        reason: why no tracker is needed (for notes), from :func:`why_exact`.
        theta_known, per_person, share_beta, prior_loc, prior_scale, hyper_scale: as
            for :class:`~.model.BetaModel` (``share_beta`` changes nothing here: β_R acts
            only through the tracker).
    """

    def __init__(self, traces: TraceSet, *, depth: int,
                 planners: Mapping[str, BeliefSpacePlanner] | None = None,
                 beta_r: torch.Tensor | None = None, theta_known: bool = False,
                 per_person: bool = False, share_beta: bool = False, prior_loc: float = 0.0,
                 prior_scale: float = 1.0, hyper_scale: float = 1.0):
        self._set_sites(traces, theta_known=theta_known, per_person=per_person,
                        prior_loc=prior_loc, prior_scale=prior_scale, hyper_scale=hyper_scale)
        self.lik = ExactLikelihood(traces, depth=depth, planners=planners)
        self.traces = traces
        self.games = traces.games
        self.game = next(iter(traces.games.values()))  # dtype; the game of a one-game set
        self.depth = depth
        self.planner = (self.lik.planners[next(iter(self.games))] if depth and
                        len(self.games) == 1 else _DepthOnly(depth))
        self.robot = None
        self.settings = TrackerSettings(num_particles=0, kappa=None)
        self.num_traces = len(traces)
        self.num_steps = int(traces.lengths.max())
        self.share_beta_requested = share_beta
        self.share_beta = False  # β_R enters only through the tracker, which is not needed
        n = self.num_traces
        dev = self.game.device
        self.beta_r = (torch.ones(n, dtype=self.game.dtype, device=dev) if beta_r is None
                       else torch.as_tensor(beta_r, dtype=self.game.dtype, device=dev).expand(n))
        self._generation = 0
        self.belief_h = self.tracker_ess = None
        self.reason = "; ".join(sorted({why_exact(g, depth) for g in self.games.values()}))

    @property
    def num_moves(self) -> int:
        return self.lik.num_moves

    def track(self, beta_r, *, seed=None):
        raise FitError("the exact likelihood runs no tracker")

    def log_pi(self, beta_trace):
        raise FitError("the exact likelihood is packed over moves: use "
                       "lik.log_pi_moves / lik.log_pi_rows")

    def log_lik_table(self, beta_trace, *, seed=None) -> torch.Tensor:
        """log p(D_i | θ, β) ``[trace, theta]`` (``seed`` is accepted for the common
        interface; nothing here is random)."""
        return self.lik.log_lik_table(beta_trace)

    def log_marginal(self, table: torch.Tensor) -> torch.Tensor:
        return self.lik.log_marginal(table, self._known_theta)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        return theta_posterior(table, self.lik.log_prior, self._known_theta)

    def all_optimal(self, beta_trace) -> tuple[bool, float]:
        return self.lik.all_optimal(beta_trace, self.theta if self.theta_known else None)

    def __call__(self):
        import pyro

        beta_trace = self.sample_beta()  # the parent's sites and priors
        # Σ_i log p(D_i | β): θ̂ summed out exactly (or observed) inside the factor
        pyro.factor("traces", self.log_marginal(self.log_lik_table(beta_trace)).sum())


class _DepthOnly:
    """Stands in for the planner where only its depth is read (several games)."""

    def __init__(self, depth: int):
        self.depth = depth


def build_exact_model(traces: TraceSet, cfg, *, theta_known: bool = False,
                      per_person: bool = False, share_beta: bool = False,
                      prior_loc: float = 0.0, prior_scale: float = 1.0
                      ) -> ExactBetaModel | None:
    """The :class:`ExactBetaModel` of traces and their model file(s), or ``None`` when the
    likelihood needs the tracker (:func:`why_exact`).

    Args:
        cfg: a :class:`~pfhdp_torch.config.ModelConfig`, or ``{game key: ModelConfig}``
            for a set over several games (their ``[human]`` settings must agree: one
            fit has one human model; each game keeps its own robot settings).
    """
    from ..config import ModelConfig
    from .datasets import common_setting

    configs = ({k: cfg for k in traces.games} if isinstance(cfg, ModelConfig) else dict(cfg))
    missing = [k for k in traces.games if k not in configs]
    if missing:
        raise FitError(f"no model file for game(s) {missing[:5]} of the traces")
    used = {k: configs[k] for k in traces.games}
    depth = common_setting(used, "human", "depth")
    if not exact_path_applies(traces.games, depth):
        return None
    planners = None
    if depth > 0:
        common_setting(used, "human", "robot_model")
        planners = {k: BeliefSpacePlanner(g, depth=depth, qstar=value_iteration(g),
                                          **configs[k].on_game_scale(g).planner_options)
                    for k, g in traces.games.items()}
    beta_r = torch.tensor([t.robot.get("beta_r", configs[k].robot_beta)
                           for t, k in zip(traces, traces.game_keys)],
                          dtype=next(iter(traces.games.values())).dtype, device=traces.device)
    return ExactBetaModel(traces, depth=depth, planners=planners, beta_r=beta_r,
                          theta_known=theta_known, per_person=per_person,
                          share_beta=share_beta, prior_loc=prior_loc, prior_scale=prior_scale)
