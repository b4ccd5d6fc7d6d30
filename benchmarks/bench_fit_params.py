"""A two-parameter MAP against the β-only MAP on the same traces, same run, one thread.

On simulated ChefWorld 4 × 3 traces (depth 1, the model file's tracker), the wall time of

    fit_params(traces, cfg, ["beta"], method="map")                       (= fit-beta's MAP)
    fit_params(traces, cfg, ["beta", SECOND], method="map")               (MAP + Laplace)

with the tracker's Monte-Carlo error left out of both (``tracker_seeds=1``), each the
median of ``--reps`` runs, alternating; printed with their ratio (the issue's target:
≤ 2×) and the number of likelihood gradients the two-parameter fit took.

    python benchmarks/bench_fit_params.py --traces 10 --steps 200 --second robot.soft_rationality
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from pfhdp_torch import build_agents, load_model, simulate
from pfhdp_torch.inference import TraceSet, traces_from_result
from pfhdp_torch.inference.fit_params import fit_params


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=int, default=10)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--model", default="chefworld-4x3")
    ap.add_argument("--second", default="robot.soft_rationality",
                    help="the second parameter (robot.soft_rationality or reward.<feature>)")
    ap.add_argument("--beta", type=float, default=2.0, help="the simulated human's β")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_model(args.model)
    game = cfg.build_game()
    agents = build_agents(cfg, beta=args.beta, game=game)
    res = simulate(agents, steps=args.steps, seeds=list(range(args.traces)))
    ts = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=agents.robot,
                                     tracker=agents.tracker), game)
    times = {"beta": [], "two": []}
    fits = {}
    for _ in range(args.reps):
        for key, params in (("beta", ["beta"]), ("two", ["beta", args.second])):
            t0 = time.perf_counter()
            fits[key] = fit_params(ts, cfg, params, method="map", tracker_seeds=1)
            times[key].append(time.perf_counter() - t0)
    one, two = statistics.median(times["beta"]), statistics.median(times["two"])
    print(f"{args.model}: {args.traces} traces x {args.steps} steps, one thread, "
          f"median of {args.reps}")
    print(f"  beta alone (fit-beta's MAP): {one:.2f} s, beta = {fits['beta'].beta:.4g}")
    p = fits["two"].params
    d = fits["two"].posterior.diagnostics
    print(f"  beta + {args.second} (MAP + Laplace): {two:.2f} s, "
          + ", ".join(f"{n} = {v['mode']:.4g} [{v['lo']:.4g}, {v['hi']:.4g}]"
                      for n, v in p.items())
          + f"; Newton iterations {d['newton_iterations']}")
    print(f"  ratio two / one: {two / one:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
