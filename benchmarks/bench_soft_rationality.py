"""λ_R of the soft robot: the game's default against a fixed value (docs/model.md §2.5).

Per model and λ_R (``auto``: the model file's default on the game's scale), runs the
PFHDP agents (``simulate``, seeds 0 … N−1) and prints one JSON line with:

* ``lam``: λ_R;
* ``p_best_median``: at the robot's visited (s, b_R), the median over steps and seeds of
  the soft robot's probability of its own best action;
* ``pi_h_spread``: the spread of the human's π_H across 64 flat-Dirichlet beliefs (std over
  beliefs, mean over the visited states, actions and θ), under the soft reading with this
  λ_R and under the argmax reading (``--spread``);
* ``disc``: the seed-mean discrepancy ‖b_H − b_R‖₂ at a few steps, its peak and where.

    python benchmarks/bench_soft_rationality.py --models chefworld-4x3 --lams 20,auto \\
        --seeds 10 --steps 200 --spread            # the setting of `make demo`
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from pfhdp_torch import build_agents, load_model, simulate
from pfhdp_torch.planning import BeliefSpacePlanner


def measure(model: str, lam: str, *, seeds: int, steps: int, spread: bool) -> dict:
    cfg = load_model(model)
    if lam != "auto":
        cfg = dataclasses.replace(cfg, robot=dataclasses.replace(cfg.robot,
                                                                 soft_rationality=float(lam)))
    game = cfg.build_game()
    agents = build_agents(cfg, game=game)
    t0 = time.perf_counter()
    res = simulate(agents, steps=steps, seeds=list(range(seeds)))
    robot = agents.tracker.robot
    lam_r = robot.soft_rationality
    s = res.state.reshape(-1)
    b = res.belief_r[:, :-1].reshape(-1, game.num_thetas)
    p_best = torch.softmax(lam_r * robot.plan(s, b).util, -1).amax(-1)
    disc = res.discrepancy.double().mean(0)
    out = {"model": model, "lam": round(lam_r, 3),
           "p_best_median": round(float(p_best.median()), 4),
           "disc": {k: round(float(disc[k]), 3) for k in (0, 20, 45, 100, steps - 1) if k < steps},
           "disc_peak": round(float(disc.max()), 3), "disc_peak_step": int(disc.argmax()),
           "seconds": round(time.perf_counter() - t0, 1)}
    if spread:
        beliefs = torch._sample_dirichlet(torch.ones(64, game.num_thetas, dtype=game.dtype),
                                          generator=torch.Generator().manual_seed(0))
        states = torch.unique(s)
        out["pi_h_spread"] = {}
        for reading in ("soft", "argmax"):
            planner = BeliefSpacePlanner(game, depth=cfg.robot_depth, robot_model=reading,
                                         soft_rationality=lam_r)
            q = planner.evaluate(states[:, None].expand(-1, 64),
                                 beliefs[None].expand(len(states), -1, -1), cfg.robot_beta)
            out["pi_h_spread"][reading] = round(float(q.log_pi_h.exp().std(1).mean()), 5)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default="chefworld-4x3")
    p.add_argument("--lams", default="20,auto")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--spread", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--smoke", action="store_true", help="ChefWorld 4 × 3, 2 seeds, 10 steps")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.smoke:
        args.models, args.seeds, args.steps = "chefworld-4x3", 2, 10
    for model in args.models.split(","):
        for lam in args.lams.split(","):
            print(json.dumps(measure(model, lam, seeds=args.seeds, steps=args.steps,
                                     spread=args.spread)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
