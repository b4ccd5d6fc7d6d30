"""The cost of one gradient of the parameter likelihood, relative to β alone.

On simulated ChefWorld 4 × 3 traces (depth 1, the model file's tracker: the exact
resample-move with 100 particles), one evaluation of Σ_i log p(D_i | values) and its
backward pass, for the parameter lists

    beta                              the tracker runs once, at construction
    beta, robot.soft_rationality      the tracker re-runs (in the graph) at every call
    beta, reward.dish                 value iteration and the tracker at every call
    beta with share-β (β_R = β)       the tracker re-runs at every call: the cost of a
                                      tracker in the graph, for reference

in one thread and one process; each is timed as the median of ``--reps`` calls and
reported as a ratio to the first (absolute times vary with the machine).

    python benchmarks/bench_param_grad.py --traces 4 --steps 100 --reps 3
    python benchmarks/bench_param_grad.py --traces 4 --steps 100 --reps 3 --tracker exact
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from pfhdp_torch import build_agents, load_model, simulate
from pfhdp_torch.inference import TraceSet, traces_from_result
from pfhdp_torch.inference.likelihoods import build_likelihood

LISTS = ((("beta",), False), (("beta", "robot.soft_rationality"), False),
         (("beta", "reward.dish"), False), (("beta",), True))


def _gradient_seconds(lik, reps: int) -> float:
    times = []
    for _ in range(reps):
        vals = {k: torch.tensor(v, dtype=torch.float64, requires_grad=True)
                for k, v in lik.defaults().items()}
        t0 = time.perf_counter()
        total = lik.log_marginal(lik.log_lik_table(vals, seed=0)).sum()
        torch.autograd.grad(total, list(vals.values()))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=int, default=4)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--model", default="chefworld-4x3")
    ap.add_argument("--tracker", choices=("file", "exact"), default="file",
                    help="the model file's tracker, or the exact one (b_H = b_R)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_model(args.model)
    game = cfg.build_game(torch.float64)
    agents = build_agents(cfg, beta=2.0, game=game)
    res = simulate(agents, steps=args.steps, seeds=list(range(args.traces)))
    ts = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=agents.robot,
                                     tracker=agents.tracker), game)
    print(f"{args.model}: {len(ts)} traces × {args.steps} steps, depth {cfg.human.depth}, "
          f"one thread, median of {args.reps}")
    base = None
    for names, share in LISTS:
        lik = build_likelihood(ts, cfg, names, share_beta=share,
                               tracker=None if args.tracker == "file" else "exact")
        sec = _gradient_seconds(lik, args.reps)
        base = base or sec
        label = ", ".join(names) + (" (share-β)" if share else "")
        print(f"  {label:32s} {sec:8.3f} s   ×{sec / base:7.1f}")
    print(f"  tracker: {lik.tracker_description}")


if __name__ == "__main__":
    main()
