"""The Bayesian robot: acts by Eq. 4 and updates its belief by Eq. 6.

The robot cannot see b_H(b_R), so it models the human as if she used its own belief
b_R (the paper's substitution of b_H(b_R) by b_R; docs/model.md §2.4):

    π_R(s, b_R) = argmax_{a_R} Σ_θ b_R(θ) Σ_{a_H} π_H(a_H | s, b_R, a_R, θ) Q(s, b_R, a_H, a_R, θ)
                                                                                  (Eq. 4)
    b_R'(θ) ∝ π_H(a_H | s, b_R, a_R, θ) b_R(θ)                                    (Eq. 6)

``human_model="boltzmann"`` uses Eq. 1 with the robot's own β_R; ``"rational"`` models
a perfectly rational human: π(a_H | ·, θ) is uniform on the optimal actions under θ,
and when no θ is left the belief resets to the prior (the ECIRL rule).

The *soft robot* (softmax of the Eq. 4 utility with rationality λ_R) is the human's
model of the robot inside the tracker (Eq. 11) and, with the planner's default
``robot_model="soft"``, inside her planning (docs/model.md §2.3); the acting robot stays
argmax.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from ._numerics import MAX_RATIONALITY, constant_exp, tie_tolerance
from .planning import ActionPlan, BeliefQ, BeliefSpacePlanner, bayes_update, first_argmax
from .planning.belief_q import check_rationality

__all__ = ["REFERENCE_SOFT_RATIONALITY", "SOFT_BEST_PROBABILITY", "BayesianRobot",
           "gather_action_r", "soft_rationality_for"]

_HUMAN_MODELS = ("boltzmann", "rational")


class BayesianRobot(nn.Module):
    """A Bayesian robot over a finite Θ.

    Args:
        planner: the belief-space planner (game, depth, Q*).
        beta_r: β_R, the rationality the robot ascribes to the human (Eq. 1 inside Eqs. 4, 6).
        soft_rationality: λ_R of the soft robot policy (Eq. 11), used by the tracker: a
            number, or a 0-d tensor that may require grad.
        human_model: ``"boltzmann"`` (Eq. 1) or ``"rational"`` (argmax, reset to prior).
        robot_model: the model of the robot inside the modelled human's planning
            (``"soft"`` with λ_R = ``soft_rationality``, or ``"argmax"``; docs/model.md
            §2.3); ``None`` keeps the planner's. The robot's own action is the argmax of
            Eq. 4 either way.
    """

    def __init__(
        self,
        planner: BeliefSpacePlanner,
        *,
        beta_r: float = 1.0,
        soft_rationality: float = 20.0,
        human_model: str = "boltzmann",
        learn_beta: bool = False,
        robot_model: str | None = None,
    ):
        super().__init__()
        if human_model not in _HUMAN_MODELS:
            raise ValueError(f"human_model must be one of {_HUMAN_MODELS}, got {human_model!r}")
        if not (isinstance(beta_r, (int, float)) and math.isfinite(beta_r) and beta_r > 0):
            raise ValueError(f"beta_r must be a finite number > 0, got {beta_r!r}")
        soft_rationality = check_rationality(soft_rationality, "soft_rationality",
                                             planner.game.dtype)
        if robot_model is not None:
            planner = planner.with_robot_model(robot_model, soft_rationality)
        self.planner = planner
        self.human_model = human_model
        #: λ_R: a float, or a 0-d tensor (in the graph of a fit's λ_R; Eq. 11 then
        #: differentiates in it — give the planner the same tensor for her planning)
        self.soft_rationality = soft_rationality
        log_beta = torch.tensor(math.log(beta_r), dtype=planner.game.dtype,
                                device=planner.game.device)
        if learn_beta:
            self.log_beta_r = nn.Parameter(log_beta)
        else:
            self.register_buffer("log_beta_r", log_beta)
        self.register_buffer("prior", planner.game.prior.clone())

    @property
    def game(self):
        return self.planner.game

    @property
    def beta_r(self) -> torch.Tensor:
        return self.log_beta_r.exp()

    def _beta_arg(self, beta_r=None):
        if beta_r is not None:
            return beta_r
        return constant_exp(self.log_beta_r, self.__dict__.setdefault("_beta_cache", {}))

    # ----------------------------------------------------------------- acting
    def plan(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """Qᵈ at (s, b_R) with the robot's β_R. ``state [*batch]``, ``belief [*batch, theta]``."""
        return self.planner.evaluate(state, belief, self._beta_arg(beta_r))

    def plan_grouped(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """Qᵈ for N beliefs per state: ``state [*group]``, ``belief [*group, N, theta]``
        → :class:`BeliefQ` with a ``[*group, N]`` batch."""
        return self.planner.evaluate_grouped(state, belief, self._beta_arg(beta_r))

    def plan_at_action(self, state: torch.Tensor, belief: torch.Tensor,
                       action_r: torch.Tensor | None = None, *, act_on: int | None = None,
                       beta_r=None) -> ActionPlan:
        """The utility of N beliefs per state and the modelled human's log-likelihood at
        one robot action per group: what weighing on a_R and updating on a_H need.

        Args:
            state: ``[G]``; belief: ``[G, N, theta]``.
            action_r: a_R per group ``[G]``; or ``None`` and ``act_on`` = n: a_R is this
                robot's own action (Eq. 4) at belief n of its group.
        Returns:
            :class:`~pfhdp_torch.planning.ActionPlan` with ``util [G, N, AR]``,
            ``log_pi_h [G, N, AH, theta]`` = :meth:`human_log_lik` at that a_R, and
            ``action_r [G]``. The same numbers as :meth:`plan_grouped` followed by
            :meth:`act` and :meth:`human_log_lik`; for the Boltzmann human model of this
            class the planner skips writing out Q and π_H at the other robot actions.
        """
        own_plan = type(self).plan_grouped is BayesianRobot.plan_grouped
        if self.human_model == "boltzmann" and own_plan:
            return self.planner.evaluate_at_action(state, belief, self._beta_arg(beta_r),
                                                   action_r, act_on=act_on)
        plan = self.plan_grouped(state, belief, beta_r=beta_r)
        if action_r is None:
            if act_on is None:
                raise ValueError("plan_at_action needs action_r or act_on")
            action_r = first_argmax(plan.util[:, act_on])
        action_r = torch.as_tensor(action_r, dtype=torch.long, device=plan.util.device)
        ll = self.human_log_lik(plan, action_r.expand(plan.util.shape[0])[:, None])
        return ActionPlan(plan.util, ll, action_r)

    def w_at_theta(self, state: torch.Tensor, belief: torch.Tensor,
                   theta: torch.Tensor) -> torch.Tensor:
        """Wᵈ(s, b_n, a_R, θ_n) with this robot's β_R for N beliefs per state, each at its
        own θ_n (the final policy, Eq. 18): ``state [G]``, ``belief [G, N, theta]``,
        ``theta [N]`` → ``[G, N, AR]``. A subclass with its own :meth:`plan_grouped` gets
        its W gathered at θ_n; this class lets the planner skip the other θ."""
        if type(self).plan_grouped is BayesianRobot.plan_grouped:
            return self.planner.w_at_theta(state, belief, self._beta_arg(), theta)
        w = self.plan_grouped(state, belief).w  # [G, N, AR, Θ]
        return w.gather(-1, theta[None, :, None, None].expand(*w.shape[:-1], 1)).squeeze(-1)

    def act(self, state, belief, plan: BeliefQ | None = None) -> torch.Tensor:
        """a_R = argmax Eq. 4 utility (ties → lowest index), ``[*batch]``."""
        plan = self.plan(state, belief) if plan is None else plan
        return first_argmax(plan.util)

    def soft_log_policy(self, util: torch.Tensor) -> torch.Tensor:
        """log softmax(λ_R · util), ``util [*batch, action_r]`` → ``[*batch, action_r]``."""
        return torch.log_softmax(self.soft_rationality * util, dim=-1)

    # -------------------------------------------------------------- updating
    def human_log_lik(self, plan: BeliefQ, action_r: torch.Tensor) -> torch.Tensor:
        """log π_model(a_H | s, b, a_R, θ) for every a_H at the observed a_R.

        Args:
            plan: :class:`BeliefQ` at ``[*batch]``, or an
                :class:`~pfhdp_torch.planning.ActionPlan` made at ``action_r``.
            action_r: ``[*batch]`` long (broadcastable).
        Returns:
            ``[*batch, action_h, theta]``.
        """
        if isinstance(plan, ActionPlan):  # already at one a_R per element
            a = torch.as_tensor(action_r, device=plan.action_r.device).reshape(-1)
            if not torch.equal(a.expand_as(plan.action_r), plan.action_r):
                raise ValueError("human_log_lik: the ActionPlan was made at other robot actions")
            return plan.log_pi_h
        lp = plan.log_pi_h if self.human_model == "boltzmann" else _rational_log_pi(plan.q)
        return gather_action_r(lp, action_r)

    def update_from_log_lik(self, belief: torch.Tensor, log_lik: torch.Tensor) -> torch.Tensor:
        """b'(θ) ∝ exp(log_lik(θ)) b(θ) (Eq. 6); the rational model resets to the prior
        where no θ is left. ``belief``, ``log_lik``: ``[*batch, theta]``."""
        if self.human_model == "boltzmann":
            return bayes_update(belief, log_lik)
        alive = (torch.isfinite(log_lik) & (belief > 0)).any(-1, keepdim=True)
        safe = torch.where(alive, log_lik, torch.zeros_like(log_lik))
        post = bayes_update(belief, safe)
        return torch.where(alive, post, self.prior.to(belief.dtype).expand_as(belief))

    def update(
        self, belief: torch.Tensor, state: torch.Tensor, action_r: torch.Tensor,
        action_h: torch.Tensor, plan: BeliefQ | None = None,
    ) -> torch.Tensor:
        """b_R' after seeing a_H (Eq. 6). ``belief [*batch, theta]``, the rest ``[*batch]``;
        ``plan`` (at ``state, belief``) is reused when given."""
        plan = self.plan(state, belief) if plan is None else plan
        ll = self.human_log_lik(plan, action_r)  # [*batch, AH, Θ]
        idx = action_h[..., None, None].expand(*ll.shape[:-2], 1, ll.shape[-1])
        return self.update_from_log_lik(belief, ll.gather(-2, idx).squeeze(-2))


def gather_action_r(x: torch.Tensor, action_r: torch.Tensor) -> torch.Tensor:
    """``x[..., a_H, a_R, θ]`` at one a_R per batch element: ``x [*batch, AH, AR, Θ]``,
    ``action_r`` broadcastable to ``[*batch]`` → ``[*batch, AH, Θ]``.

    When ``action_r`` is the same along the last batch dim (shape ``[..., 1]``, e.g. one
    robot action for all particles of an episode), the gather runs with that dim innermost,
    which is the memory order of the planner's grouped outputs (a strided gather over it
    reads one cache line per element)."""
    if action_r.dim() >= 2 and action_r.shape[-1] == 1 and x.dim() == action_r.dim() + 3:
        xm = x.movedim(-4, -1)  # [..., AH, AR, Θ, N]
        shape = (*xm.shape[:-3], 1, *xm.shape[-2:])
        idx = action_r[..., None, None, None].reshape(*action_r.shape[:-1], 1, 1, 1, 1)
        return xm.gather(-3, idx.expand(shape)).squeeze(-3).movedim(-1, -3)
    idx = action_r[..., None, None, None].expand(*x.shape[:-2], 1, x.shape[-1])
    return x.gather(-2, idx).squeeze(-2)


def _rational_log_pi(q: torch.Tensor) -> torch.Tensor:
    """Uniform over argmax_{a_H} q (within round-off), -inf elsewhere; q ``[*, AH, AR, Θ]``."""
    m = q.amax(-3, keepdim=True)
    opt = q >= m - tie_tolerance(m)
    return torch.where(opt, -opt.sum(-3, keepdim=True).to(q.dtype).log(), -torch.inf)


# ------------------------------------------------------------ λ_R on the game's scale
#: the median probability the default soft robot gives its own best action
SOFT_BEST_PROBABILITY = 0.9

#: the λ_R of the planner whose utilities set the default λ_R (the earlier fixed default)
REFERENCE_SOFT_RATIONALITY = 20.0


def soft_rationality_for(planner: BeliefSpacePlanner, *, beta_r: float = 1.0,
                         target: float = SOFT_BEST_PROBABILITY) -> float:
    """The default λ_R of a game, on its utility scale: the smallest λ for which the soft
    robot gives its own best action probability ≥ ``target`` at the median state,

        median_s softmax_a(λ · utilᵈ(s, b₀, a))[a*(s)] ≥ target,

    over the non-terminal states s where the robot has one best action a*(s) (ties within
    round-off leave a state out: there the acting robot breaks the tie by index, which no
    softmax represents), at the prior belief b₀, with the utilities of the planner's depth
    and reading (its soft model of the robot at λ = 20). The probability is increasing in
    λ at every state, so λ is found by bisection in log λ. It is a temperature in units of
    the game's utility gaps: two actions a gap Δ apart get 0.9 and 0.1 at λ = ln 9 / Δ.
    Cached on the game per (depth, reading, β_R, target).

    Args:
        planner: the human's model of the robot (game, depth, robot_model).
        beta_r: β_R of Eq. 1 inside the utilities.
    Returns:
        λ_R in [10⁻³, MAX_RATIONALITY]; 20 when no state has one best action.
    """
    game = planner.game
    key = (planner.depth, planner.robot_model, float(beta_r), float(target))
    cache = game.__dict__.setdefault("_soft_rationality_cache", {})
    if key in cache:
        return cache[key]
    live = torch.ones(game.num_states, dtype=torch.bool, device=game.device)
    if game.terminal is not None:
        live &= ~game.terminal.to(torch.bool)
    states = torch.arange(game.num_states, device=game.device)[live]
    ref = planner.with_robot_model(None, REFERENCE_SOFT_RATIONALITY)
    util = ref.evaluate(states, game.prior.expand(len(states), -1), beta_r).util  # [S, AR]
    m = util.amax(-1, keepdim=True)
    one_best = (util >= m - tie_tolerance(m)).sum(-1) == 1
    util = util[one_best].double()
    lam = REFERENCE_SOFT_RATIONALITY
    if util.shape[0] > 0:
        def median_p(x: float) -> float:
            return float(torch.softmax(x * util, -1).amax(-1).median())

        lo, hi = 1e-3, MAX_RATIONALITY
        if median_p(hi) >= target:
            for _ in range(60):  # bisection in log λ, to a relative 10⁻⁶
                mid = math.sqrt(lo * hi)
                lo, hi = (lo, mid) if median_p(mid) >= target else (mid, hi)
        lam = hi
    cache[key] = float(lam)
    return float(lam)
