"""Build the agents of a model file and run batches of episodes (the library behind
``pfhdp simulate``).

Algorithms (``algo``):

- ``pfhdp``: the paper's method; human at depth d tracking b_R with the SMC tracker.
- ``pfhdp-d0``: the same with depth 0 everywhere (no pedagogy).
- ``oracle``: the human sees b_R exactly (no tracking), an upper bound on what
  tracking costs.
- ``ecirl``, ``ecirl-r``, ``odec-airl``: the paper's baselines (:mod:`pfhdp_torch.baselines`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch

from .agents import Agents
from .baselines import BUILDERS as _BASELINES
from .config import ModelConfig
from .devices import resolve_device
from .envs.observer import learner_game
from .errors import PlanningError
from .game import CIRLGame
from .human import BoltzmannHuman
from .interaction import InteractionResult, run_interaction
from .metrics import convergence_step, difference_theta, mean_se
from .outputs import write_outputs
from .planning import BeliefSpacePlanner, value_iteration
from .robot import BayesianRobot

__all__ = [
    "ALGOS",
    "acting_robot",
    "Agents",
    "build_agents",
    "metrics_rows",
    "simulate",
    "summarize",
    "write_run",
]


def _build(cfg: ModelConfig, game: CIRLGame, *, beta: float | None, depth_h: int,
           depth_r: int, tracked: bool) -> Agents:
    beta_h = cfg.human.beta if beta is None else beta
    beta_r = cfg.robot_beta if (beta is None or cfg.robot.beta_r is not None) else beta
    qstar = value_iteration(game)
    opts = cfg.planner_options  # the human's model of the robot in her planning
    plan_h = BeliefSpacePlanner(game, depth=depth_h, qstar=qstar, **opts)
    plan_r = plan_h if depth_r == depth_h else BeliefSpacePlanner(game, depth=depth_r,
                                                                  qstar=qstar, **opts)
    human = BoltzmannHuman(plan_h, beta=beta_h)
    robot = BayesianRobot(plan_r, beta_r=beta_r, soft_rationality=cfg.robot.soft_rationality,
                          human_model=cfg.robot.human_model)
    tracker = None
    if tracked:
        tracker = cfg.tracker.build(robot)  # [tracker] of the model file
    acting = robot if learner_game(game) is game else acting_robot(cfg, game, beta_r=beta_r,
                                                                   depth_r=depth_r)
    return Agents(game, human, acting, tracker, human_knows_belief=not tracked)


def acting_robot(cfg: ModelConfig, game: CIRLGame, *, beta_r: float | None = None,
                 depth_r: int | None = None) -> BayesianRobot:
    """The robot that acts in ``game`` under a model file: the Eq. 4 robot with the file's
    β_R, depth, λ_R and human model, planning on :func:`~.envs.observer.learner_game`
    (for an observer game: the learner's own price of a wrong guess, so that it guesses
    its most probable θ whatever her w). What simulation acts with and what a trace
    without robot actions is replayed with (:func:`~.inference.replay_robot_actions`)."""
    if cfg.robot.soft_rationality is None:
        cfg = cfg.on_game_scale(game, beta_r=cfg.robot_beta if beta_r is None else beta_r)
    game_l = learner_game(game)
    depth_r = cfg.robot_depth if depth_r is None else depth_r
    planner = BeliefSpacePlanner(game_l, depth=depth_r, qstar=value_iteration(game_l),
                                 **cfg.planner_options)
    return BayesianRobot(planner, beta_r=cfg.robot_beta if beta_r is None else beta_r,
                         soft_rationality=cfg.robot.soft_rationality,
                         human_model=cfg.robot.human_model)


ALGOS: dict[str, Callable[..., Agents]] = {
    "pfhdp": lambda cfg, game, beta: _build(
        cfg, game, beta=beta, depth_h=cfg.human.depth, depth_r=cfg.robot_depth, tracked=True),
    "pfhdp-d0": lambda cfg, game, beta: _build(
        cfg, game, beta=beta, depth_h=0, depth_r=0, tracked=True),
    "oracle": lambda cfg, game, beta: _build(
        cfg, game, beta=beta, depth_h=cfg.human.depth, depth_r=cfg.robot_depth, tracked=False),
}


# The paper's baselines (docs/model.md §4): see pfhdp_torch/baselines/.
ALGOS.update(_BASELINES)


def build_agents(cfg: ModelConfig, *, algo: str = "pfhdp", beta: float | None = None,
                 game: CIRLGame | None = None,
                 device: torch.device | str | None = None) -> Agents:
    """The game, human, robot and tracker of ``algo`` for a model file.

    Args:
        cfg: a loaded model file.
        algo: one of :data:`ALGOS`.
        beta: overrides the human's β (and β_R unless the file sets ``robot.beta_r``).
        game: reuse an already built game.
        device: where the agents compute (``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"``);
            the game is built there (or a given ``game`` moved there) and every module
            takes its device from the game. Default: the given game's device, else the CPU.
    Raises:
        DeviceError: ``device`` is not valid or not available here.
        PlanningError: naming the model file when its game cannot be planned (e.g. γ = 1
            without terminal states).
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; choose one of {sorted(ALGOS)}")
    if game is None:
        game = cfg.build_game(device=device)
    elif device is not None:
        game = game.to(resolve_device(device, where="build_agents(device=…)"))
    # λ_R on the game's scale unless the file sets it, with the β_R the robot will use
    beta_r = cfg.robot_beta if (beta is None or cfg.robot.beta_r is not None) else beta
    try:
        if cfg.robot.soft_rationality is None:
            cfg = cfg.on_game_scale(game, beta_r=beta_r, qstar=value_iteration(game))
        return ALGOS[algo](cfg, game, beta)
    except PlanningError as exc:
        raise PlanningError(f"{cfg.path or cfg.name}: {exc}") from exc


def simulate(agents: Agents, *, steps: int, seeds: Sequence[int], progress=None,
             **kwargs) -> InteractionResult:
    """Run one batch of episodes (one per seed) with :func:`run_interaction`."""
    return run_interaction(
        human=agents.human, robot=agents.robot, tracker=agents.tracker, steps=steps,
        seeds=seeds, human_knows_belief=agents.human_knows_belief, progress=progress, **kwargs,
    )


def metrics_rows(result: InteractionResult, *, algo: str, game: CIRLGame) -> list[dict]:
    """One row per (seed, step): the per-step metrics of docs/model.md §5.

    Columns: ``algo, seed, step, theta, state, action_r, action_h, reward,
    cumulative_reward, belief_true, discrepancy, difference, ess``. Computed on the CPU
    (a result on another device is copied first).
    """
    result = result.cpu()
    bt = result.belief_true
    disc = result.discrepancy
    diff = difference_theta(result.belief_r[:, 1:], result.theta, game.theta_features.cpu())
    cum = result.reward.cumsum(-1)
    rows = []
    E, T = bt.shape
    seeds = result.seeds or tuple(range(E))
    cols = {
        "state": result.state.tolist(), "action_r": result.action_r.tolist(),
        "action_h": result.action_h.tolist(), "reward": result.reward.tolist(),
        "cumulative_reward": cum.tolist(), "belief_true": bt.tolist(),
        "discrepancy": disc.tolist(), "difference": diff.tolist(), "ess": result.ess.tolist(),
    }
    theta = result.theta.tolist()
    for e in range(E):
        for t in range(T):
            row = {"algo": algo, "seed": seeds[e], "step": t, "theta": theta[e]}
            row.update({k: v[e][t] for k, v in cols.items()})
            rows.append(row)
    return rows


def summarize(result: InteractionResult, *, algo: str, game: CIRLGame) -> dict:
    """Final-step metrics, mean ± standard error over seeds, and convergence steps
    (computed on the CPU, as :func:`metrics_rows`)."""
    result = result.cpu()
    bt, disc = result.belief_true, result.discrepancy
    diff = difference_theta(result.belief_r[:, 1:], result.theta, game.theta_features.cpu())
    cum = result.reward.sum(-1)

    def ms(x):
        m, s = mean_se(x.to(torch.float64))
        return {"mean": float(m), "se": float(s)}

    return {
        "algo": algo,
        "game": game.name,
        "seeds": list(result.seeds or range(bt.shape[0])),
        "steps": int(bt.shape[1]),
        "final_belief_true": ms(bt[:, -1]),
        "final_discrepancy": ms(disc[:, -1]),
        "final_difference": ms(diff[:, -1]),
        "cumulative_reward": ms(cum),
        "theta_max_correct": ms((result.theta_max == result.theta).double()),
        "convergence_step_belief_true": convergence_step(bt.mean(0)),
        "convergence_step_discrepancy": convergence_step(disc.mean(0)),
    }


def write_run(out: str | Path, files: dict[str, Callable[[Path], None]], *,
              extra: dict[str | Path, Callable[[Path], None]] | None = None
              ) -> dict[str, Path]:
    """Write output files all or nothing (:func:`pfhdp_torch.outputs.write_outputs`): each
    writer fills a file in a staging folder beside ``out``, and only when every writer
    succeeded are they renamed into ``out`` (and the ``extra`` files to their paths).

    Args:
        out: the output directory (created if missing).
        files: ``{file name: writer(path)}``.
        extra: ``{path outside out: writer(path)}``, e.g. the ``--traces`` file.
    Returns:
        the final paths, by file name (and by ``str(path)`` for the extra files).
    """
    return write_outputs(out, files, extra=extra)


def write_csv(path: Path, rows: list[dict]) -> None:
    import csv

    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


