"""Replaying a deterministic robot's actions from the recorded human moves.

When the robot (an observer that guesses θ, :func:`~pfhdp_torch.envs.observer_game`) is
deterministic given the history, a trace may leave its actions out: the robot's belief
and actions follow from the human's moves alone,

    b_R⁽⁰⁾ = P(θ),   a_R⁽ᵗ⁾ = argmax_{a_R} Σ_θ b_R⁽ᵗ⁾(θ) Wᵈ(s⁽ᵗ⁾, b_R⁽ᵗ⁾, a_R, θ)   (Eq. 4),
    b_R⁽ᵗ⁺¹⁾ = update(b_R⁽ᵗ⁾, s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾)                                  (Eq. 6),

with the robot's β_R and depth (ties in Eq. 4 to the lowest index, as when it acts).
:func:`replay_robot_actions` computes them for every trace at once, one time step at a
time (vectorised over traces). :func:`~.traces.read_traces` calls it for the traces of a
file that leave ``action_r`` out when given ``robot=``; the command line passes the model
file's robot and says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import torch

from .traces import TraceSet

__all__ = ["replay_robot_actions"]


def _robot_for(robot, key):
    if isinstance(robot, Mapping):
        return robot[key]
    if callable(robot) and not hasattr(robot, "act"):
        return robot(key)
    return robot


def replay_robot_actions(traces: TraceSet, robot) -> tuple[TraceSet, list[str]]:
    """The traces with a_R replayed where they record none (``robot_actions ==
    "missing"``); the others are kept as they are.

    Args:
        traces: a :class:`~.traces.TraceSet`.
        robot: the :class:`~pfhdp_torch.robot.BayesianRobot` of the traces' game, or per
            game key a mapping / callable ``key → robot``.
    Returns:
        ``(traces, notes)``: a new set (replayed traces marked ``robot_actions =
        "replayed"`` and their ``robot`` settings recording β_R and the depth used), and
        one line per game saying what was replayed.
    """
    todo = [i for i, t in enumerate(traces) if t.robot_actions == "missing"]
    if not todo:
        return traces, []
    out = list(traces.traces)
    notes = []
    by_key: dict[str, list[int]] = {}
    for i in todo:
        by_key.setdefault(traces.game_keys[i], []).append(i)
    for key, idx in by_key.items():
        rb = _robot_for(robot, key)
        game = traces.games[key]
        if rb.game is not game and (rb.game.reward.shape != game.reward.shape):
            raise ValueError(f"the robot's game {rb.game.name!r} is not the traces' game "
                             f"{game.name!r}")
        sub = [traces[i] for i in idx]
        acts = _replay(rb, sub)
        beta_r = float(rb.beta_r)
        for i, tr, a in zip(idx, sub, acts):
            out[i] = dataclasses.replace(
                tr, actions_r=a, robot_actions="replayed",
                robot={**tr.robot, "beta_r": tr.robot.get("beta_r", beta_r),
                       "depth": tr.robot.get("depth", rb.planner.depth)})
        notes.append(f"{len(idx)} of {len(traces)} traces ({key}) record no robot actions: "
                     f"a_R replayed from the robot's policy (Eq. 4 argmax on its Eq. 6 "
                     f"belief, β_R = {beta_r:.4g}, depth {rb.planner.depth})")
    return TraceSet(out, games=traces.games, game_keys=traces.game_keys,
                    source=traces.source), notes


def _replay(robot, traces) -> list[torch.Tensor]:
    """a_R ``[time]`` per trace: the robot's Eq. 4 action on its Eq. 6 belief, every
    trace of one game at once (one planner evaluation per step over the traces alive)."""
    game = robot.game
    dev = game.device
    ts = TraceSet(traces, game)
    states, _, act_h, _ = ts.padded()  # [trace, time], on the game's device
    lengths = ts.lengths.cpu()
    n, T = states.shape
    belief = robot.prior.to(game.dtype).expand(n, -1).clone()  # b_R⁽⁰⁾ = P(θ) [trace, Θ]
    act_r = torch.zeros(n, T, dtype=torch.long, device=dev)
    with torch.no_grad():
        for t in range(T):
            live = (lengths > t).nonzero().flatten().to(dev)
            s, b = states[live, t], belief[live]
            plan = robot.plan(s, b)
            a = robot.act(s, b, plan)  # Eq. 4 (ties: lowest index)
            act_r[live, t] = a
            belief[live] = robot.update(b, s, a, act_h[live, t], plan)  # Eq. 6
    return [act_r[k, : t.num_steps].cpu() for k, t in enumerate(traces)]

