"""Per-belief cost of one depth-1 planner evaluation of particle sets, against the cost of
its two contractions alone (the arithmetic floor of the formulation).

For each game: E groups (episodes) of N_b + 1 beliefs at random states, evaluated the way
the tracker does each step (``BayesianRobot.plan_at_action`` at the robot's own action on
the last belief), and the two batched matmuls of the fused path (U, Z = [M | π̃] b and
[W⁰ | 1] e, docs/model.md §2.3) on the same chunk shapes. Printed: multiply-adds per
belief, µs per belief (median CPU time over the runs, evaluation and contractions
interleaved), the contractions' GFLOP/s, and both per episode. One thread.

    python benchmarks/bench_planner.py                # ChefWorld 10 × 6, GridWorld 9 × 9
    python benchmarks/bench_planner.py --smoke        # a tiny run, to check that it runs
"""

from __future__ import annotations

import argparse
import sys
import time

import torch


def measure(game: str, episodes: int, particles: int, runs: int) -> dict:
    from pfhdp_torch import build_agents, load_model

    cfg = load_model(game)
    robot = build_agents(cfg, algo="pfhdp").robot
    g, planner = robot.game, robot.planner
    AH, AR, K = g.next_state.shape[1:]
    TH, N, E = g.num_thetas, particles + 1, episodes
    J, L = AH * AR * K, AH * AR * K * AR
    gen = torch.Generator().manual_seed(0)
    state = torch.randint(0, g.num_states, (E,), generator=gen)
    belief = torch.distributions.Dirichlet(torch.ones(TH, dtype=g.dtype)).sample((E, N))
    # the fused path's chunk of groups and its two contractions on tensors of those shapes
    per_belief = L + AH * AR + L + J * (TH + 1) + 3 * AH * AR * TH
    C = max(1, min(E, planner._FUSED_CHUNK // (N * per_belief)))
    m = torch.rand(C, L + AH * AR, TH, dtype=g.dtype, generator=gen)
    w = torch.rand(C * J, TH + 1, AR, dtype=g.dtype, generator=gen)
    e = torch.rand(C * J, AR, N, dtype=g.dtype, generator=gen)
    um, v = torch.empty(C, L + AH * AR, N, dtype=g.dtype), torch.empty(C * J, TH + 1, N,
                                                                        dtype=g.dtype)
    b_t = belief[:C].transpose(-1, -2)

    def contractions():
        for _ in range(0, E, C):
            torch.matmul(m, b_t, out=um)
            torch.bmm(w, e, out=v)

    def evaluation():
        robot.plan_at_action(state, belief, act_on=N - 1)

    times = {"contractions": [], "evaluation": []}
    with torch.no_grad():
        contractions(), evaluation()  # warm-up: tables, workspace
        for _ in range(runs):
            for name, fn in (("contractions", contractions), ("evaluation", evaluation)):
                c0 = time.thread_time()
                fn()
                times[name].append(time.thread_time() - c0)
    med = {k: sorted(v)[len(v) // 2] / (E * N) * 1e6 for k, v in times.items()}  # µs/belief
    macs = (L + AH * AR) * TH + J * (TH + 1) * AR
    return {"game": game, "chunk": C, "macs": macs, "us_contractions": med["contractions"],
            "us_evaluation": med["evaluation"], "gflops": 2 * macs / med["contractions"] / 1e3,
            "beliefs": N}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", nargs="+", default=["chefworld-10x6", "gridworld-9x9-f5"])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--runs", type=int, default=15)
    p.add_argument("--smoke", action="store_true", help="ChefWorld 4 × 3, 3 episodes, 3 runs")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    if args.smoke:
        args.games, args.episodes, args.runs = ["chefworld-4x3"], 3, 3
    for game in args.games:
        r = measure(game, args.episodes, args.particles, args.runs)
        n = r["beliefs"] / 1e3
        print(f"{game}: {r['macs']} multiply-adds per belief, chunks of {r['chunk']} "
              f"episodes; µs per belief: evaluation {r['us_evaluation']:.3f}, contractions "
              f"{r['us_contractions']:.3f} ({r['gflops']:.1f} GFLOP/s, "
              f"{r['us_contractions'] / r['us_evaluation']:.0%} of it); ms per episode "
              f"({r['beliefs']} beliefs): {r['us_evaluation'] * n:.3f} and "
              f"{r['us_contractions'] * n:.3f}", flush=True)
    print("threads 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
