"""Depth 2 against depth 1 on an observer maze (docs/teaching.md), one process, one thread.

The maze is 6 × 5 with three tile types whose costliness θ decides (8 reward functions)
and a learner who guesses θ (8 robot actions). The human's depth-d planner is evaluated
at every live state × ``--beliefs`` random beliefs (the work of a likelihood over
demonstrations), at depth 1 and at depth 2 — with the robot-inert recursion (one a_R
column for the successors, the default on games whose learner only guesses) and without
it (``PFHDP_ROBOT_INERT=0``'s path) — and the ratios are printed:

    python benchmarks/bench_observer.py               # 16 beliefs per state, 3 rounds
    python benchmarks/bench_observer.py --smoke
"""

from __future__ import annotations

import argparse
import time

import torch

LAYOUT = ["#####",
          "#S.a#",
          "#.#b#",
          "#c..#",
          "#.b.#",
          "#aGc#"]


def observer_maze(cost: float = 2.0, dtype=torch.float32):
    """The 6 × 5 observer maze of this benchmark (three tile types, 8 θ)."""
    from pfhdp_torch import make_maze, observer_game

    maze = make_maze(LAYOUT, theta_tiles=["a", "b", "c"], costly_tile_cost=3.0)
    return observer_game(maze, cost=cost).to(dtype)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beliefs", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.beliefs, args.rounds = 2, 1
    from pfhdp_torch import BeliefSpacePlanner, value_iteration

    game = observer_maze()
    q = value_iteration(game)
    live = (~game.terminal).nonzero().flatten()
    torch.manual_seed(0)
    belief = torch.distributions.Dirichlet(torch.ones(game.num_thetas)).sample(
        (len(live), args.beliefs)).to(game.dtype)
    planners = {"depth 1": BeliefSpacePlanner(game, depth=1, qstar=q, soft_rationality=5.0),
                "depth 2": BeliefSpacePlanner(game, depth=2, qstar=q, soft_rationality=5.0)}
    full = BeliefSpacePlanner(game, depth=2, qstar=q, soft_rationality=5.0)
    full._robot_inert = False  # the recursion over every a_R (PFHDP_ROBOT_INERT=0)
    planners["depth 2, every a_R"] = full
    best = {k: float("inf") for k in planners}
    with torch.no_grad():
        for _ in range(args.rounds):
            for name, p in planners.items():  # alternated, best of the rounds
                t0 = time.process_time()
                out = p.evaluate_grouped(live, belief, 1.0)
                best[name] = min(best[name], time.process_time() - t0)
                if name == "depth 2":
                    ref = out
                if name == "depth 2, every a_R":
                    err = float((out.log_pi_h - ref.log_pi_h).abs().max())
    print(f"observer maze {game}: {len(live)} states × {args.beliefs} beliefs, one thread, "
          f"CPU seconds (best of {args.rounds})")
    for name, t in best.items():
        print(f"  {name:20s} {t:8.4f} s  ({t / best['depth 1']:.1f}× depth 1)")
    print(f"  robot-inert vs every a_R: largest |Δ log π_H| = {err:.2g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
