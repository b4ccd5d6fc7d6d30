"""oDec-AIRL (after Suresh et al. 2024): online decentralized adversarial IRL, tabular.

The robot does not model how the human reasons; it learns a reward from her transitions
with adversarial IRL (AIRL, Fu et al. 2018) while the interaction runs, keeps one policy
per agent, and acts on what it learned. Definition used here (docs/model.md §4; the choices
made here are marked *):

- **Simulated human.** Boltzmann with the experiment's β on *her own* value function, with
  R's actions not factored in (the paper's rule for algorithms without a joint action
  value): π_H(a_H | s; θ̂) ∝ exp(β Q_H(s, a_H; θ̂)), *Q_H(s, a_H; θ) = max_{a_R} Q*(s, a_H,
  a_R; θ) — her value of a_H if the rest of the episode went team-optimally, whatever
  action she just saw the robot take. She keeps no estimate of the robot's belief
  (:class:`~._context.NoEstimate`), so the belief discrepancy is undefined (NaN).
- **Discriminator** (per episode, tabular): f(s, a_H, s') = g(s, a_H) + γ h(s') − h(s) and
  D = exp(f) / (exp(f) + π_g(a_H | s)). Expert data: every human transition seen so far
  (s, a_H, a_R); *the shaping term uses E_{s'~T(·|s,a_H,a_R)} h(s') (exact for the
  deterministic paper games). Policy data: the generator's actions at the same states,
  *integrated out exactly over a_H instead of sampled (lower variance, no random draws).
  Loss −Σ_expert log D − Σ_states Σ_a π_g(a|s) log(1 − D), minimised by
  ``discriminator_steps`` Adam steps (learning rate ``learning_rate``) after each
  interaction step, with π_g held fixed.
- **Generator** (the robot's policy for the human, one of the two decentralized
  policies): *π_g(· | s) = softmax(g(s, ·)) after each discriminator update — the soft
  policy-improvement step on the learned reward. With an action-dependent g, AIRL's
  optimum is g = log π_E + c(s), where D = ½ and π_g = π_E.
- **Belief over Θ** (for the metrics and for acting; *the rule): how well each r_θ
  explains the learned reward, measured at the states the human visited by the
  likelihood its soft-optimal policy π_θ(a | s) ∝ exp(β_R Q_H(s, a; θ)) gives to the
  learned policy:

      b(θ) ∝ b⁽⁰⁾(θ) · exp(−Σ_{i ≤ t} KL(π_g(· | s_i) ‖ π_θ(· | s_i)))

  (one term per observed step i). AIRL's g is r_θ up to potential shaping exactly when
  π_g = π_θ, so the θ whose shaped reward matches g gets the mass; when π_g equals the
  empirical action frequencies this is the Bayesian posterior on the human's actions.
- **Robot action** (its own policy, acting on the learned reward through b): a_R =
  argmax_{a_R} Σ_θ b(θ) Σ_{a_H} π_g(a_H | s) Q*(s, a_H, a_R; θ) — it predicts the human
  with the learned π_g, which does not depend on a_R (decentralized).
- **Final policy** (Eq. 18): the same rule at θ_max.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from ..agents import Agents
from ..config import ModelConfig
from ..game import CIRLGame
from ..human import BoltzmannHuman
from ..planning import BeliefQ, BeliefSpacePlanner, bayes_update, value_iteration
from ..robot import BayesianRobot
from ._context import NoEstimate

__all__ = ["AIRLConfig", "AIRLRobot", "OwnValueHuman", "build_odec_airl", "own_q"]


def own_q(qstar: torch.Tensor) -> torch.Tensor:
    """The human's own value Q_H(s, a_H; θ) = max_{a_R} Q*(s, a_H, a_R; θ).

    Args:
        qstar: ``[state, action_h, action_r, theta]``.
    Returns:
        ``[state, action_h, theta]``.
    """
    return qstar.amax(2)


class OwnValueHuman(BoltzmannHuman):
    """Boltzmann human on her own value Q_H(s, a_H; θ̂): π ∝ exp(β Q_H) (Eq. 1 with R's
    actions not factored in). Ignores the belief and the robot's action she is given.

    Args:
        planner: a planner of the game (its Q* defines Q_H).
        beta: β.
    """

    def __init__(self, planner: BeliefSpacePlanner, *, beta: float = 1.0):
        super().__init__(planner, beta=beta)
        self.q_own = own_q(planner.qstar)  # [S, AH, Θ]

    def log_policy(self, state, belief, action_r, theta):
        """log π_H(· | s; θ̂), ``[*batch, action_h]``; ``belief`` and ``action_r`` unused."""
        q = self.q_own[state]  # [*batch, AH, Θ]
        q = q.gather(-1, theta[..., None, None].expand(*q.shape[:-1], 1)).squeeze(-1)
        return torch.log_softmax(self.beta * q, dim=-1)


@dataclass(frozen=True)
class AIRLConfig:
    """Discriminator training per interaction step.

    Attributes:
        learning_rate: Adam step size on the tables g and h.
        discriminator_steps: Adam steps after each new transition.
    """

    learning_rate: float = 0.05
    discriminator_steps: int = 5

    def __post_init__(self):
        if not self.learning_rate > 0:
            raise ValueError(f"learning_rate must be > 0, got {self.learning_rate!r}")
        s = self.discriminator_steps
        if isinstance(s, bool) or not isinstance(s, int) or s < 1:
            raise ValueError(f"discriminator_steps must be an integer ≥ 1, got {s!r}")


class AIRLRobot(BayesianRobot):
    """The oDec-AIRL robot: online tabular AIRL on the human's transitions (module docstring).

    Per-episode learning state (g, h, the generator, the transition buffer) is created by
    :meth:`reset`, which the tracker-slot ``context`` calls at the start of every batch.

    Args:
        planner: a planner of the game (Q*; depth 0 suffices).
        context: the tracker-slot object (:class:`NoEstimate`).
        beta_r: β_R of the templates π_θ.
        config: discriminator settings.
    """

    def __init__(self, planner: BeliefSpacePlanner, *, context: NoEstimate,
                 beta_r: float = 1.0, config: AIRLConfig | None = None,
                 soft_rationality: float = 20.0):
        super().__init__(planner, beta_r=beta_r, soft_rationality=soft_rationality,
                         human_model="boltzmann")
        self.config = AIRLConfig() if config is None else config
        self.context = context
        context.on_reset(self.reset)
        q_own = own_q(planner.qstar)
        self.log_pi_theta = torch.log_softmax(float(self.beta_r) * q_own, dim=1)  # [S, AH, Θ]
        self._e = 0

    # ------------------------------------------------------------- learning state
    def reset(self, generators: Sequence[torch.Generator]) -> None:
        """Fresh tables g = 0, h = 0 (π_g uniform) and an empty buffer for each episode."""
        game = self.game
        E, S, AH = len(generators), game.num_states, game.num_actions_h
        self._e = E
        dev = game.device
        self.g = torch.zeros(E, S, AH, dtype=game.dtype, device=dev, requires_grad=True)
        self.h = torch.zeros(E, S, dtype=game.dtype, device=dev, requires_grad=True)
        self._opt = torch.optim.Adam([self.g, self.h], lr=self.config.learning_rate)
        # log(1/A_H) rounded as before: the log of a float32 0-d tensor
        log_uniform = -torch.log(torch.tensor(float(AH), device="cpu")).item()
        self.log_pi_g = torch.full((E, S, AH), log_uniform, dtype=game.dtype, device=dev)
        self._buf: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self._b0: torch.Tensor | None = None

    def _require(self):
        if not hasattr(self, "g"):
            raise RuntimeError("AIRLRobot.reset(generators) must run first (run_interaction "
                               "does it through the context)")

    # ------------------------------------------------------------------ acting
    def plan(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """Σ_θ b(θ) Σ_{a_H} π_g(a_H | s) Q*(s, a_H, a_R; θ) as the utility.

        Args:
            state: ``[batch, *rest]`` long, the leading dimension the episode.
            belief: ``[batch, *rest, theta]``.
        Returns:
            :class:`BeliefQ` with ``log_pi_h`` = log π_g broadcast over (a_R, θ).
        """
        self._require()
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        e_idx = torch.arange(state.shape[0], device=state.device).reshape(
            -1, *([1] * (state.dim() - 1)))
        log_pi = self.log_pi_g[e_idx.expand_as(state), state]  # [*batch, AH]
        q = self.planner.qstar[state]  # [*batch, AH, AR, Θ]
        w = (log_pi.exp()[..., None, None] * q).sum(-3)  # [*batch, AR, Θ]
        util = (w * belief.unsqueeze(-2)).sum(-1)
        return BeliefQ(q=q, log_pi_h=log_pi[..., None, None].expand_as(q), w=w, util=util)

    def plan_grouped(self, state: torch.Tensor, belief: torch.Tensor, *, beta_r=None) -> BeliefQ:
        """:meth:`plan` for N beliefs per state where the N dimension is the episode (as in
        the final policy, Eq. 18): ``state [*group]``, ``belief [*group, batch, theta]``."""
        self._require()
        state = torch.as_tensor(state, dtype=torch.long, device=self.game.device)
        if belief.shape[-2] != self._e:
            raise ValueError(
                f"plan_grouped needs one belief per episode ({self._e}) along dim -2, got "
                f"shape {tuple(belief.shape)}"
            )
        log_pi = self.log_pi_g[:, state].movedim(0, -2)  # [*group, batch, AH]
        q = self.planner.qstar[state].unsqueeze(-4)  # [*group, 1, AH, AR, Θ]
        w = (log_pi.exp()[..., None, None] * q).sum(-3)  # [*group, batch, AR, Θ]
        util = (w * belief.unsqueeze(-2)).sum(-1)
        q = q.expand(*w.shape[:-2], *q.shape[-3:])
        return BeliefQ(q=q, log_pi_h=log_pi[..., None, None].expand_as(q), w=w, util=util)

    # ---------------------------------------------------------------- learning
    def _discriminator_loss(self, s, a_h, a_r, log_pi_g):
        """−Σ log D on the expert transitions − Σ_a π_g log(1 − D) at the same states."""
        game = self.game
        E = s.shape[0]
        e_idx = torch.arange(E, device=s.device)[:, None].expand_as(s)  # [E, t]
        g_all = self.g[e_idx, s]  # [E, t, AH]
        h_s = self.h[e_idx, s]  # [E, t]
        ns = game.next_state[s, :, a_r]  # [E, t, AH, KS]
        p = game.next_prob[s, :, a_r]
        eh = (p * self.h[e_idx[..., None, None].expand_as(ns), ns]).sum(-1)  # E h(s') [E,t,AH]
        f = g_all + game.gamma * eh - h_s.unsqueeze(-1)  # f(s, a, s') for every a
        lp = log_pi_g[e_idx, s]  # log π_g(a | s), held fixed
        log_d = f - torch.logaddexp(f, lp)  # log D
        log_1md = lp - torch.logaddexp(f, lp)  # log (1 − D)
        expert = log_d.gather(-1, a_h.unsqueeze(-1)).squeeze(-1)  # [E, t]
        policy = (lp.exp() * log_1md).sum(-1)  # E_{a ~ π_g}[log(1 − D)]
        return -(expert.sum() + policy.sum())

    def update(self, belief: torch.Tensor, state: torch.Tensor, action_r: torch.Tensor,
               action_h: torch.Tensor, plan: BeliefQ | None = None) -> torch.Tensor:
        """Add (s, a_H, a_R) to the buffer, train the discriminator, update the generator,
        and return the belief of the KL rule, ``[batch, theta]`` (module docstring)."""
        self._require()
        if self._b0 is None:
            self._b0 = belief.clone()  # b⁽⁰⁾
        self._buf.append((state.clone(), action_h.clone(), action_r.clone()))
        s, a_h, a_r = (torch.stack(x, dim=1) for x in zip(*self._buf))  # [E, t]
        log_pi_g = self.log_pi_g
        with torch.enable_grad():
            for _ in range(self.config.discriminator_steps):
                self._opt.zero_grad(set_to_none=True)
                self._discriminator_loss(s, a_h, a_r, log_pi_g).backward()
                self._opt.step()
        self.log_pi_g = torch.log_softmax(self.g.detach(), dim=-1)  # generator step
        return self.belief()

    def belief(self) -> torch.Tensor:
        """b(θ) ∝ b⁽⁰⁾(θ) exp(Σ_i Σ_a π_g(a|s_i) log π_θ(a|s_i)), ``[batch, theta]``
        (= −Σ_i KL(π_g ‖ π_θ) up to a θ-independent constant)."""
        self._require()
        if not self._buf:
            return self.prior.expand(self._e, -1).clone()
        s = torch.stack([x[0] for x in self._buf], dim=1)  # [E, t]
        e_idx = torch.arange(s.shape[0], device=s.device)[:, None].expand_as(s)
        pi_g = self.log_pi_g[e_idx, s].exp()  # [E, t, AH]
        cross = (pi_g.unsqueeze(-1) * self.log_pi_theta[s]).sum(-2)  # [E, t, Θ]
        return bayes_update(self._b0, cross.sum(1))


def build_odec_airl(cfg: ModelConfig, game: CIRLGame, beta: float | None = None, *,
                    config: AIRLConfig | None = None, qstar: torch.Tensor | None = None):
    """Agents of oDec-AIRL: a human acting on her own value function and the AIRL robot."""
    beta_h = cfg.human.beta if beta is None else beta
    beta_r = cfg.robot_beta if (beta is None or cfg.robot.beta_r is not None) else beta
    qstar = value_iteration(game) if qstar is None else qstar
    cfg = cfg.on_game_scale(game, beta_r=beta_r, qstar=qstar)  # λ_R unless the file's
    planner = BeliefSpacePlanner(game, depth=0, qstar=qstar)
    human = OwnValueHuman(planner, beta=beta_h)
    context = NoEstimate(game)
    robot = AIRLRobot(planner, context=context, beta_r=beta_r, config=config,
                      soft_rationality=cfg.robot.soft_rationality)
    return Agents(game, human, robot, context, human_knows_belief=False)
