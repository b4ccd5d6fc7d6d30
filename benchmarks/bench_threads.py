"""torch's default intra-op thread count against one thread, on a PFHDP simulation.

Runs ``simulate`` (the loop behind ``pfhdp simulate``) on one model with torch's default
thread count and with one thread, alternately in this process (so that machine load hits
both alike), and prints the median wall time of each and their ratio. PFHDP's tensors are
small, so one thread is usually faster; ``pfhdp`` therefore picks one thread for small
workloads (``pfhdp_torch.threads``).

    python benchmarks/bench_threads.py [--model chefworld-10x6] [--steps 100] [--rounds 3]
    python benchmarks/bench_threads.py --smoke      # a few steps, to check that it runs
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from pfhdp_torch import build_agents, load_model
from pfhdp_torch.simulate import simulate
from pfhdp_torch.threads import _TORCH_DEFAULT


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-10x6")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (checks that it runs)")
    args = p.parse_args(argv)
    if args.smoke:
        args.model, args.steps, args.rounds = "chefworld-4x3", 5, 1
    cfg = load_model(args.model)
    agents = build_agents(cfg)
    seeds = list(range(args.seeds))
    counts = {"default": _TORCH_DEFAULT, "one": 1}
    times: dict[str, list[float]] = {k: [] for k in counts}
    simulate(agents, steps=2, seeds=seeds)  # warm-up (caches, leaf tables)
    for _ in range(args.rounds):
        for name, n in counts.items():
            torch.set_num_threads(n)
            t0 = time.perf_counter()
            simulate(agents, steps=args.steps, seeds=seeds)
            times[name].append(time.perf_counter() - t0)
    torch.set_num_threads(_TORCH_DEFAULT)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"model {args.model}: {args.seeds} seed(s) × {args.steps} steps, {args.rounds} "
          f"alternating rounds; torch default = {_TORCH_DEFAULT} threads")
    print("threads        median wall s   runs (s)")
    for k, n in counts.items():
        runs = ", ".join(f"{x:.2f}" for x in times[k])
        print(f"{k + f' ({n})':14s} {med[k]:12.3f}   {runs}")
    print(f"default / one thread: {med['default'] / med['one']:.2f}x the time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
