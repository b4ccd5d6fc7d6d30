"""The planner's default path against a slower reading of it, paired in one process:
whole interaction runs (the final policy included) alternating between the two, CPU time.

``--against unfused`` (``BeliefSpacePlanner._FUSED = False``) evaluates Q¹, π_H¹ and W¹
for every robot action with the broadcast/wide code and gathers log π_H at a_R
afterwards; the fused one (the default) never writes them out. ``--against no-compact``
(``_COMPACT = False``) keeps the fused path but not its compact tables (the joint actions
of a state that give equal numbers merged, pfhdp_torch/planning/compact.py). Printed per
(game, E): ms per episode-step of each, and other / default as mean ± s.e. over the
pairs. One thread.

    python benchmarks/bench_fused.py --games chefworld-10x6 --episodes 1 10 100
    python benchmarks/bench_fused.py --against no-compact --episodes 100
    python benchmarks/bench_fused.py --smoke
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

#: the switch of each alternative (a class attribute of BeliefSpacePlanner, off)
AGAINST = {"unfused": "_FUSED", "no-compact": "_COMPACT"}


def measure(game: str, episodes: int, steps: int, pairs: int,
            against: str = "unfused") -> tuple[float, float, list]:
    from pfhdp_torch import build_agents, load_model
    from pfhdp_torch.interaction import run_interaction
    from pfhdp_torch.planning import BeliefSpacePlanner

    agents = build_agents(load_model(game), algo="pfhdp")
    flag = AGAINST[against]

    def run(n):
        run_interaction(human=agents.human, robot=agents.robot, tracker=agents.tracker,
                        steps=n, seeds=list(range(episodes)),
                        human_knows_belief=agents.human_knows_belief)

    run(2)  # warm-up: leaf tables, workspaces
    times = {True: [], False: []}
    try:
        for _ in range(pairs):
            for on in (True, False):
                setattr(BeliefSpacePlanner, flag, on)
                c0 = time.thread_time()
                run(steps)
                times[on].append((time.thread_time() - c0) / (episodes * steps) * 1e3)
    finally:
        setattr(BeliefSpacePlanner, flag, True)
    ratios = [u / f for f, u in zip(times[True], times[False])]
    return statistics.mean(times[True]), statistics.mean(times[False]), ratios


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", nargs="+", default=["chefworld-10x6", "gridworld-9x9-f5"])
    p.add_argument("--episodes", nargs="+", type=int, default=[1, 10, 100])
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--pairs", type=int, default=6)
    p.add_argument("--against", choices=sorted(AGAINST), default="unfused",
                   help="the path to compare the default with (default: unfused)")
    p.add_argument("--smoke", action="store_true", help="ChefWorld 4 × 3, 2 episodes, 2 pairs")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.games, args.episodes, args.steps, args.pairs = ["chefworld-4x3"], [2], 4, 2
    for game in args.games:
        for e in args.episodes:
            default, other, r = measure(game, e, args.steps, args.pairs, args.against)
            se = statistics.stdev(r) / len(r) ** 0.5 if len(r) > 1 else float("nan")
            print(f"{game} E={e}: default {default:.3f}, {args.against} {other:.3f} ms per "
                  f"episode-step; {args.against} / default {statistics.mean(r):.3f} ± "
                  f"{se:.3f} ({len(r)} pairs)", flush=True)
    print("threads 1; CPU time; the final policy included")
    return 0


if __name__ == "__main__":
    sys.exit(main())
