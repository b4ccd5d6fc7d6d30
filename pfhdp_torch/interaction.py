"""The PFHDP interaction loop (Algorithm 1) and the final policy (Eqs. 16–18).

One interaction step t, for a batch of independent episodes (docs/model.md §2.5 step order):

1. the robot picks a_R⁽ᵗ⁾ = argmax Eq. 4 at its belief b_R⁽ᵗ⁾;
2. the tracker weighs and resamples on a_R⁽ᵗ⁾ (H sees a_R before acting), giving
   b_H(b_R)⁽ᵗ⁾ (Eqs. 10–15);
3. the human acts, a_H⁽ᵗ⁾ ~ π_H(· | s⁽ᵗ⁾, b_H(b_R)⁽ᵗ⁾, a_R⁽ᵗ⁾, θ̂) (Eq. 1);
4. reward r(s, a_H, a_R; θ̂) and transition s⁽ᵗ⁺¹⁾ ~ T;
5. the robot updates b_R⁽ᵗ⁺¹⁾ ∝ π_H(a_H | s, b_R, a_R, θ) b_R (Eq. 6);
6. the tracker predicts its particles with the robot's update (Eq. 10; run at the start
   of the next weighing, see :mod:`pfhdp_torch.tracker`).

After T steps θ_max = argmax b_R (Eq. 17) and π_R*(s) = argmax_{a_R} Wᵈ(s, b_R, a_R, θ_max)
(Eq. 18). Every random draw of episode e comes from its own ``torch.Generator``: the same
seed gives the same episode, whether it runs alone or inside a batch.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import torch

from . import metrics
from ._numerics import episode_uniforms, flush_denormal
from .envs.observer import task_reward
from .human import BoltzmannHuman, sample_categorical
from .planning import first_argmax
from .robot import BayesianRobot
from .tracker import BeliefTracker

__all__ = [
    "InteractionResult",
    "StepOutput",
    "final_policy",
    "interaction_step",
    "make_generators",
    "run_interaction",
]


@dataclass
class InteractionResult:
    """Per-step record of a batch of episodes (E episodes, T steps, Θ thetas).

    Attributes:
        theta: θ̂ per episode, ``[batch]``.
        state: s⁽ᵗ⁾, ``[batch, time]``; ``final_state``: s⁽ᵀ⁾, ``[batch]``.
        action_r, action_h: a_R⁽ᵗ⁾, a_H⁽ᵗ⁾, ``[batch, time]``.
        reward: r(s⁽ᵗ⁾, a_H⁽ᵗ⁾, a_R⁽ᵗ⁾; θ̂), ``[batch, time]``.
        belief_r: b_R⁽ᵗ⁾ *before* step t's update, ``[batch, time + 1, theta]``
            (index T is the final belief).
        belief_h: b_H(b_R)⁽ᵗ⁾, the human's estimate used at step t, ``[batch, time, theta]``.
        ess: tracker ESS at step t before resampling, ``[batch, time]``.
        theta_max: Eq. 17, ``[batch]``; policy: Eq. 18 π_R*(s), ``[batch, state]``.
        seeds: the seeds of the episodes (when given as integers).
    """

    theta: torch.Tensor
    state: torch.Tensor
    final_state: torch.Tensor
    action_r: torch.Tensor
    action_h: torch.Tensor
    reward: torch.Tensor
    belief_r: torch.Tensor
    belief_h: torch.Tensor
    ess: torch.Tensor
    theta_max: torch.Tensor
    policy: torch.Tensor
    seeds: tuple[int, ...] | None = None

    def to(self, device: torch.device | str) -> InteractionResult:
        """The same record with every tensor on ``device`` (``self`` when already there)."""
        moved = {f.name: getattr(self, f.name).to(device) for f in fields(self)
                 if isinstance(getattr(self, f.name), torch.Tensor)}
        if all(moved[k] is getattr(self, k) for k in moved):
            return self
        return replace(self, **moved)

    def cpu(self) -> InteractionResult:
        """The record on the CPU, for writing files and plots (fields of a run come back
        on the game's device)."""
        return self.to("cpu")

    @property
    def belief_true(self) -> torch.Tensor:
        """b_R(θ̂) after each step's update, ``[batch, time]``."""
        return metrics.belief_true(self.belief_r[:, 1:], self.theta)

    @property
    def discrepancy(self) -> torch.Tensor:
        """‖b_H(b_R)⁽ᵗ⁾ − b_R⁽ᵗ⁾‖₂ (the belief the human tracks at step t), ``[batch, time]``."""
        return metrics.discrepancy(self.belief_h, self.belief_r[:, :-1])


def make_generators(seeds: int | Sequence[int]) -> tuple[list[torch.Generator], tuple[int, ...]]:
    """One ``torch.Generator`` per seed."""
    seeds = (seeds,) if isinstance(seeds, int) else tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("need at least one seed")
    return [torch.Generator().manual_seed(s) for s in seeds], seeds


def _first_draws(probs: torch.Tensor, generators) -> torch.Tensor:
    """One index per episode drawn from ``probs [n]`` with its generator, ``[batch]``
    (on the generators' device, so the same seeds draw the same indices on any device)."""
    return torch.stack([torch.multinomial(probs.to(g.device), 1, generator=g)[0]
                        for g in generators])


def final_policy(robot: BayesianRobot, belief: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """θ_max (Eq. 17) and π_R*(s, b_R, θ_max) for every state (Eq. 18).

    π_R*(s) = argmax_{a_R} Σ_{a_H} Qᵈ(s, b_R, a_H, a_R, θ_max) π_H(a_H | s, b_R, a_R, θ_max)
            = argmax_{a_R} Wᵈ(s, b_R, a_R, θ_max).

    Args:
        belief: final b_R, ``[batch, theta]``.
    Returns:
        ``(theta_max [batch], policy [batch, state])``.
    """
    game = robot.game
    E, S = belief.shape[0], game.num_states
    theta_max = first_argmax(belief)
    # every state with the E final beliefs as one group, [state, batch, ...], in chunks of
    # states so that the planner's [state, batch, AH, AR, Θ] tensors stay bounded in size
    chunk = min(S, policy_chunk_states(game, E))
    policy = torch.empty(E, S, dtype=torch.long, device=belief.device)
    for lo in range(0, S, chunk):
        states = torch.arange(lo, min(S, lo + chunk), device=belief.device)
        beliefs = belief.unsqueeze(0).expand(states.shape[0], E, -1)
        policy[:, lo:lo + states.shape[0]] = first_argmax(
            robot.w_at_theta(states, beliefs, theta_max)).T
    return theta_max, policy


#: elements of the planner's largest [state, batch, AH, AR, Θ] tensor per chunk of states
#: in :func:`final_policy` (16 MiB in float32)
_POLICY_CHUNK = 1 << 22


def policy_chunk_states(game, episodes: int) -> int:
    """States per chunk of :func:`final_policy` for ``episodes`` final beliefs."""
    return max(1, _POLICY_CHUNK // max(1, episodes * game.reward[0].numel()))


class StepOutput(NamedTuple):
    """What one interaction step produced, each ``[batch]`` or ``[batch, theta]``."""

    action_r: torch.Tensor
    action_h: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    next_belief_r: torch.Tensor
    belief_h: torch.Tensor
    ess: torch.Tensor


def interaction_step(
    *,
    human: BoltzmannHuman,
    robot: BayesianRobot,
    tracker: BeliefTracker | None,
    state: torch.Tensor,
    belief_r: torch.Tensor,
    theta: torch.Tensor,
    generators: Sequence[torch.Generator],
    human_knows_belief: bool = False,
) -> StepOutput:
    """One step of Algorithm 1 in the order of docs/model.md §2.5 (module docstring, 1–6).

    Args:
        state: s⁽ᵗ⁾ ``[batch]``; belief_r: b_R⁽ᵗ⁾ ``[batch, theta]``; theta: θ̂ ``[batch]``.
        generators: one per episode (human's draw, then the transition's).
    """
    game = robot.game
    plan_r = None
    if tracker is not None and not human_knows_belief:
        # the tracker may plan its predicted particles and b_R in one call (fused backend)
        predict_with = getattr(tracker, "predict_with", None)
        plan_r = predict_with(state, belief_r, robot) if predict_with else None
    if plan_r is None:
        plan_r = robot.plan(state, belief_r)  # Qᵈ at (s, b_R) with β_R
    a_r = first_argmax(plan_r.util)  # 1. Eq. 4
    if human_knows_belief:
        b_h = belief_r
        ess = torch.full(state.shape, float("nan"), dtype=game.dtype, device=game.device)
    else:
        b_h = tracker.observe(state, a_r)  # 2. Eqs. 10–15
        ess = tracker.ess
    log_pi_h = human.log_policy(state, b_h, a_r, theta)  # 3. Eq. 1
    u_h = episode_uniforms(generators, log_pi_h.dtype, device=game.device)
    a_h = sample_categorical(log_pi_h, u_h)
    # 4. what the task pays (zero at terminal states; an observer game's cost of a wrong
    # guess is her preference, not a payoff: envs.observer.task_reward)
    r = task_reward(game)[state, a_h, a_r, theta]
    if robot.planner.has_terminal:
        r = r.masked_fill(game.terminal[state], 0.0)
    # a deterministic game needs no draw for its transition
    u = (None if game.is_deterministic
         else episode_uniforms(generators, game.dtype, device=game.device))
    nxt = game.step(state, a_h, a_r, u)
    b_next = robot.update(belief_r, state, a_r, a_h, plan=plan_r)  # 5. Eq. 6
    if tracker is not None and not human_knows_belief:
        tracker.record_human_action(a_h)  # 6. Eq. 10 at the next observe
    return StepOutput(a_r, a_h, r, nxt, b_next, b_h, ess)


def _no_grad_flushed(fn):
    """Run ``fn`` without autograd and with subnormal floats flushed (see flush_denormal)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with torch.no_grad(), flush_denormal():
            return fn(*args, **kwargs)

    return wrapper


@_no_grad_flushed
def run_interaction(
    *,
    human: BoltzmannHuman,
    robot: BayesianRobot,
    tracker: BeliefTracker | None,
    steps: int = 200,
    seeds: int | Sequence[int] = 0,
    theta: torch.Tensor | Sequence[int] | None = None,
    initial_belief: torch.Tensor | None = None,
    human_initial_guess: torch.Tensor | None = None,
    human_knows_belief: bool = False,
    progress=None,
) -> InteractionResult:
    """Run Algorithm 1 for a batch of episodes, one per seed.

    Args:
        human: the simulated human (β, depth-d planner).
        robot: the robot (β_R, human model, planner).
        tracker: the human's belief-of-belief tracker; ``None`` with
            ``human_knows_belief=True`` gives the oracle human who sees b_R.
        steps: T ≥ 1.
        seeds: one integer per episode (or one integer).
        theta: θ̂ per episode ``[batch]``; drawn from the prior with each episode's
            generator when ``None``.
        initial_belief: b_R⁽⁰⁾ ``[batch, theta]`` or ``[theta]``; the game's prior by default.
        human_initial_guess: b_H⁽⁰⁾ ``[batch, theta]``, centre of the tracker's prior when
            its ``prior_concentration`` is set; with a tracker whose ``human_guess`` is
            ``"random"`` it is drawn per seed (and b_R⁽⁰⁾ is uniform unless given).
        human_knows_belief: the oracle: the human plans at b_R itself.
        progress: optional callable ``progress(n)`` called after each step (e.g. a tqdm
            ``update``).
    Returns:
        :class:`InteractionResult`.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an integer ≥ 1, got {steps!r}")
    if tracker is None and not human_knows_belief:
        raise ValueError("tracker=None is only allowed with human_knows_belief=True")
    game = robot.game
    gens, seeds = make_generators(seeds)
    E, TH, dtype, dev = len(gens), game.num_thetas, game.dtype, game.device
    if theta is None:  # drawn on the generators' device (the CPU), as every draw
        theta = _first_draws(game.prior, gens)
    theta = torch.as_tensor(theta, dtype=torch.long, device=dev).reshape(-1).expand(E).clone()
    if ((theta < 0) | (theta >= TH)).any():
        raise ValueError(f"theta must lie in [0, {TH}), got {theta.tolist()}")
    state = _first_draws(game.initial, gens).to(dev)
    if initial_belief is None and getattr(tracker, "human_guess", None) == "random":
        initial_belief = torch.full((TH,), 1.0 / TH, dtype=dtype, device=dev)  # Fig. 4
    b_r = (game.prior if initial_belief is None
           else torch.as_tensor(initial_belief, dtype=dtype, device=dev))
    if b_r.shape[-1] != TH:
        raise ValueError(
            f"initial_belief must have {TH} entries over theta, got shape {tuple(b_r.shape)}"
        )
    b_r = b_r.expand(E, TH).clone()
    bad = (b_r < 0).any(-1) | ((b_r.sum(-1) - 1).abs() > 1e-5)
    if bad.any():
        e = int(bad.nonzero()[0])
        raise ValueError(
            f"initial_belief must lie on the simplex over theta, but row {e} is "
            f"{[round(x, 6) for x in b_r[e].tolist()]}"
        )
    if (tracker is not None and getattr(tracker, "human_guess", None) == "random"
            and human_initial_guess is None):
        # the Fig. 4 setting: b_H⁽⁰⁾ random on the simplex, per seed from a generator of
        # its own (the episode's stream is untouched), as in `pfhdp reproduce`
        from .experiments.figures import random_initial_guess

        human_initial_guess = torch.stack([random_initial_guess(s, TH, dtype) for s in seeds])
    if tracker is not None:
        tracker.reset(gens, initial_guess=human_initial_guess)

    rec = {k: torch.zeros(E, steps, dtype=torch.long, device=dev)
           for k in ("state", "action_r", "action_h")}
    rewards = torch.zeros(E, steps, dtype=dtype, device=dev)
    beliefs_r = torch.zeros(E, steps + 1, TH, dtype=dtype, device=dev)
    beliefs_h = torch.zeros(E, steps, TH, dtype=dtype, device=dev)
    ess = torch.zeros(E, steps, dtype=dtype, device=dev)
    for t in range(steps):
        beliefs_r[:, t] = b_r
        rec["state"][:, t] = state
        out = interaction_step(human=human, robot=robot, tracker=tracker, state=state,
                               belief_r=b_r, theta=theta, generators=gens,
                               human_knows_belief=human_knows_belief)
        rewards[:, t], ess[:, t], beliefs_h[:, t] = out.reward, out.ess, out.belief_h
        rec["action_r"][:, t], rec["action_h"][:, t] = out.action_r, out.action_h
        state, b_r = out.next_state, out.next_belief_r
        if progress is not None:
            progress(1)
    beliefs_r[:, steps] = b_r
    theta_max, policy = final_policy(robot, b_r)
    return InteractionResult(
        theta=theta, state=rec["state"], final_state=state, action_r=rec["action_r"],
        action_h=rec["action_h"], reward=rewards, belief_r=beliefs_r, belief_h=beliefs_h,
        ess=ess, theta_max=theta_max, policy=policy, seeds=seeds,
    )
