"""ECIRL (Malik et al. 2018): a perfectly-rational human model, planned by POMCP.

Definition used here (docs/model.md §4; the choices made here are marked *):

- **Robot belief.** The robot models the human as perfectly rational on the θ-known team
  optimum: π_rat(a_H | s, a_R, θ) is uniform on argmax_{a_H} Q*(s, a_H, a_R; θ) (ties within
  round-off count as optimal). Its update is Eq. 6 with that model — it keeps only the θ
  under which the observed a_H was optimal — and when no θ is left the belief resets to
  the prior ("discards the current value estimate"). This is
  :class:`~pfhdp_torch.robot.BayesianRobot` with ``human_model="rational"`` on a depth-0
  planner, unchanged.
- **Robot action.** POMCP over the Malik reduction (:mod:`.pomcp`) at (s⁽ᵗ⁾, b_R⁽ᵗ⁾): robot
  nodes choose a_R by UCB1, human nodes branch on a_H with the same π_rat and its per-θ
  values, leaves are V*(s, θ). The acting robot takes the pooled root argmax of Q (ties to
  the lowest index). *The tree's human model is the update's model, so the robot plans in
  exactly the POMDP it filters in (the reduction with a fixed human policy); Malik et al.'s
  code instead lets each θ pick the branch with the best current tree value, which has no
  fixed target to converge to.
- **Simulated human** (*shared with ECIRL-R). Boltzmann with the experiment's β on the
  joint belief-space Q (depth d, as PFHDP's human) evaluated at a fixed estimate b_H⁽⁰⁾ of
  the robot's belief that she never updates (:class:`~._context.FixedEstimate`; b_H⁽⁰⁾ is
  the prior unless an initial guess is given). The paper: "when the algorithm has a joint
  action value function, that function is the human's value function". So ECIRL and
  ECIRL-R differ only in the robot's human model, and ECIRL-R and PFHDP only in whether
  the human tracks b_R.
- **Final policy** (Eq. 18): π_R*(s) = argmax_{a_R} Σ_{a_H} π_rat Q*(s, a_H, a_R; θ_max)
  = argmax_{a_R} max_{a_H} Q*(s, a_H, a_R; θ_max).
"""

from __future__ import annotations

import torch

from ..agents import Agents
from ..config import ModelConfig
from ..game import CIRLGame
from ..human import BoltzmannHuman
from ..planning import BeliefQ, BeliefSpacePlanner, value_iteration
from ..robot import BayesianRobot
from ._context import FixedEstimate
from .pomcp import POMCPConfig, POMCPResult, draw_search_uniforms, pomcp_search

__all__ = ["POMCPRobot", "build_ecirl", "build_malik_baseline"]


class POMCPRobot(BayesianRobot):
    """A Bayesian robot that acts by POMCP over the Malik reduction.

    Belief updates are :class:`BayesianRobot`'s (Eq. 6 with ``human_model``, the rational
    model resetting to the prior). :meth:`plan` at the episodes' current states runs the
    search and returns its pooled root values as ``util`` (so the loop's argmax is the
    POMCP action); at any other batch, and in :meth:`plan_grouped` (the final policy over
    all states), it returns the depth-0 model plan.

    Args:
        planner: a depth-0 planner (Q* leaves).
        context: the tracker-slot object; its ``reset`` hands over the episodes'
            generators, from which every search draws its random numbers.
        config: the search settings.
        beta_r, human_model, soft_rationality: as :class:`BayesianRobot`.
    """

    def __init__(self, planner: BeliefSpacePlanner, *, context: FixedEstimate,
                 config: POMCPConfig | None = None, beta_r: float = 1.0,
                 human_model: str = "rational", soft_rationality: float = 20.0):
        if planner.depth != 0:
            raise ValueError(f"POMCPRobot needs a depth-0 planner, got depth {planner.depth}")
        super().__init__(planner, beta_r=beta_r, soft_rationality=soft_rationality,
                         human_model=human_model)
        self.config = POMCPConfig() if config is None else config
        self.context = context
        self.last_search: POMCPResult | None = None
        game = planner.game
        S = game.num_states
        # the tree's human model = the update's model: log π(a_H | s, a_R, θ) [S, AH, AR, Θ]
        states = torch.arange(S, device=game.device)
        plan_all = BayesianRobot.plan(self, states, game.prior.expand(S, -1))
        self.log_pi_model = torch.stack(
            [self.human_log_lik(plan_all, torch.full((S,), a, dtype=torch.long,
                                                     device=game.device))
             for a in range(game.num_actions_r)], dim=2)
        self.leaf_value = planner.qstar.flatten(1, 2).amax(1)  # V*(s, θ) [S, Θ]
        # W(s, a_R, θ) of the model, the initial action values of new histories [S, AR, Θ]
        self.action_value = self.model_plan(states, game.prior.expand(S, -1)).w
        self.exploration_scale = float(planner.qstar.max() - planner.qstar.min()) or 1.0

    def _with_model_w(self, plan: BeliefQ, belief: torch.Tensor) -> BeliefQ:
        # rational model: π_rat is uniform on the maximisers, so W = max_{a_H} Q*
        if self.human_model == "rational":
            w = plan.q.amax(-3)  # [*batch, AR, Θ]
            plan = plan._replace(w=w, util=(w * belief.unsqueeze(-2)).sum(-1))
        return plan

    def model_plan(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """The depth-0 plan with the robot's own human model: for the rational model
        W(s, a_R, θ) = max_{a_H} Q*(s, a_H, a_R; θ) (π_rat is uniform on the maximisers)."""
        return self._with_model_w(BayesianRobot.plan(self, state, belief, beta_r=beta_r), belief)

    def plan_grouped(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """The depth-0 model plan for N beliefs per state (the final policy, Eq. 18)."""
        plan = BayesianRobot.plan_grouped(self, state, belief, beta_r=beta_r)
        return self._with_model_w(plan, belief)

    def search(self, state: torch.Tensor, belief: torch.Tensor,
               generators=None) -> POMCPResult:
        """POMCP at ``state [batch]``, ``belief [batch, theta]`` (one search per episode)."""
        gens = self.context.generators if generators is None else generators
        if len(gens) != state.shape[0]:
            raise ValueError(
                f"need one generator per episode: {state.shape[0]} states, {len(gens)} generators"
            )
        game = self.game
        uniforms = draw_search_uniforms(gens, self.config, game)
        res = pomcp_search(game, state=state, belief=belief, log_pi_model=self.log_pi_model,
                           leaf_value=self.leaf_value, action_value=self.action_value,
                           uniforms=uniforms, config=self.config,
                           exploration_scale=self.exploration_scale)
        self.last_search = res
        return res

    def plan(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """Depth-0 model plan; at the episodes' current states (``state [batch]`` with one
        entry per episode of the running batch) ``util`` is replaced by the POMCP root
        values Q(root, a_R), ``[batch, action_r]``."""
        plan = self.model_plan(state, belief, beta_r=beta_r)
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        if state.dim() == 1 and self.context.generators and \
                state.shape[0] == len(self.context.generators):
            plan = plan._replace(util=self.search(state, belief).q)
        return plan


def build_malik_baseline(cfg: ModelConfig, game: CIRLGame, beta: float | None, *,
                         human_model: str, config: POMCPConfig | None = None,
                         qstar: torch.Tensor | None = None):
    """Agents of ECIRL (``human_model="rational"``) or ECIRL-R (``"boltzmann"``).

    Args:
        cfg: a loaded model file (β, depth, λ_R as for PFHDP).
        game: its game.
        beta: overrides the human's β (and β_R unless the file sets ``robot.beta_r``).
        config: POMCP settings (defaults: :class:`POMCPConfig`).
        qstar: precomputed Q* of ``game``.
    """
    beta_h = cfg.human.beta if beta is None else beta
    beta_r = cfg.robot_beta if (beta is None or cfg.robot.beta_r is not None) else beta
    qstar = value_iteration(game) if qstar is None else qstar
    cfg = cfg.on_game_scale(game, beta_r=beta_r, qstar=qstar)  # λ_R unless the file's
    plan_h = BeliefSpacePlanner(game, depth=cfg.human.depth, qstar=qstar, **cfg.planner_options)
    plan_r = BeliefSpacePlanner(game, depth=0, qstar=qstar)
    human = BoltzmannHuman(plan_h, beta=beta_h)
    context = FixedEstimate(game)
    robot = POMCPRobot(plan_r, context=context, config=config, beta_r=beta_r,
                       human_model=human_model, soft_rationality=cfg.robot.soft_rationality)
    return Agents(game, human, robot, context, human_knows_belief=False)


def build_ecirl(cfg: ModelConfig, game: CIRLGame, beta: float | None = None, **kwargs):
    """ECIRL: rational human model with the reset rule, POMCP over the Malik reduction."""
    return build_malik_baseline(cfg, game, beta, human_model="rational", **kwargs)
