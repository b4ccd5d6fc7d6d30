"""torch's default intra-op thread count against one thread, on a PFHDP simulation.

Runs ``simulate`` (the loop behind ``pfhdp simulate``) on one model with torch's default
thread count and with one thread, alternately in this process (so that machine load hits
both alike), and prints the median wall time of each and their ratio. PFHDP's tensors are
small, so one thread is usually faster; ``pfhdp`` therefore picks one thread for small
workloads (``pfhdp_torch.threads``).

    python benchmarks/bench_threads.py [--model chefworld-10x6] [--steps 100] [--rounds 3]
    python benchmarks/bench_threads.py --smoke      # a few steps, to check that it runs
    python benchmarks/bench_threads.py --library [--rounds 3] [--smoke]

``--library`` times the library's hot entry points as a notebook calls them — ``simulate``
(``run_interaction``), the planner's ``evaluate``, ``trace_log_likelihood`` forward and its
``backward()`` (run by the caller, outside any library function), and ``fit_beta`` (MAP)
— on ChefWorld 4 × 3 traces (4 × 50 steps), with torch's count when the library was
imported and with the library's default (one thread), alternately, and prints the medians
and ratios. It is what chose the default of :mod:`pfhdp_torch.threads`.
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


def _median_times(cases: dict, counts: dict, rounds: int) -> dict:
    """``{case: {count name: [seconds per round]}}``, the counts alternating per round."""
    times = {c: {k: [] for k in counts} for c in cases}
    for _ in range(rounds):
        for name, n in counts.items():
            torch.set_num_threads(n)
            for case, fn in cases.items():
                t0 = time.perf_counter()
                fn()
                times[case][name].append(time.perf_counter() - t0)
    return times


def library(rounds: int, smoke: bool) -> int:
    import pfhdp_torch as pf
    from pfhdp_torch.inference.traces import traces_from_result

    cfg = load_model("chefworld-4x3")
    agents = build_agents(cfg)
    steps, seeds = (5, [0, 1]) if smoke else (50, [0, 1, 2, 3])
    res = simulate(agents, steps=steps, seeds=seeds)
    ts = pf.TraceSet(traces_from_result(res.cpu(), game=agents.game, model=cfg.name,
                                        robot=agents.robot, tracker=agents.tracker),
                     agents.game)
    g = agents.game
    states = torch.randint(g.num_states, (100,), generator=torch.Generator().manual_seed(0))
    beliefs = torch.distributions.Dirichlet(torch.ones(g.num_thetas)).sample((100, 101))
    held = {}

    def forward():
        held["beta"] = torch.tensor(1.5, requires_grad=True)
        held["ll"] = pf.trace_log_likelihood(ts, cfg, held["beta"])

    cases = {
        "simulate": lambda: simulate(agents, steps=steps, seeds=seeds),
        "evaluate": lambda: agents.human.planner.evaluate_grouped(states, beliefs,
                                                                  torch.tensor(1.0)),
        "trace_log_likelihood": forward,
        "backward()": lambda: held["ll"].backward(),
        "fit_beta map": lambda: pf.fit_beta(ts, cfg, method="map"),
    }
    counts = {"torch": _TORCH_DEFAULT, "library": 1}
    for fn in cases.values():  # warm-up: caches, leaf tables
        fn()
    times = _median_times(cases, counts, rounds)
    print(f"ChefWorld 4 × 3, {len(seeds)} traces × {steps} steps; {rounds} alternating rounds; "
          f"torch's count = {_TORCH_DEFAULT} threads, the library's = 1")
    print(f"{'entry point':22s} {'torch s':>9s} {'1 thread s':>11s}  torch's / library")
    for case in cases:
        med = {k: statistics.median(v) for k, v in times[case].items()}
        print(f"{case:22s} {med['torch']:9.3f} {med['library']:11.3f}  "
              f"{med['torch'] / med['library']:.2f}x")
    torch.set_num_threads(1)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-10x6")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (checks that it runs)")
    p.add_argument("--library", action="store_true",
                   help="the library's entry points, torch's count against one thread")
    args = p.parse_args(argv)
    if args.library:
        return library(1 if args.smoke else args.rounds, args.smoke)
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
