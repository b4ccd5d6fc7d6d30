"""The cost of ``pfhdp fit-beta --loo``'s pointwise log-likelihood: Chebyshev interpolation
in log β against evaluating every posterior draw, in one process, one thread.

Simulates ChefWorld 4 × 3 traces with ``pfhdp simulate``'s agents (depth 1, the tracker's
path) and robot-free maze walks (the exact path, one β per person), fits β by MAP, and
times :func:`~pfhdp_torch.inference.compare.pointwise_log_likelihood` at 500 draws both
ways, printing the ratio and the largest difference between the two (nats):

    python benchmarks/bench_loo.py                # 20 traces × 30 steps, 40 walks
    python benchmarks/bench_loo.py --smoke        # seconds: pipeline check
"""

from __future__ import annotations

import argparse
import time

import torch


def _chefworld(traces: int, steps: int):
    from pfhdp_torch import build_agents, load_model
    from pfhdp_torch.inference import TraceSet, traces_from_result
    from pfhdp_torch.simulate import simulate

    cfg = load_model("chefworld-4x3")
    game = cfg.build_game()
    ag = build_agents(cfg, game=game)
    res = simulate(ag, steps=steps, seeds=range(traces))
    return TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                                       tracker=ag.tracker), game), cfg, {}


def _mazes(walks: int):
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
    from pfhdp_torch.inference import TraceSet

    g = torch.Generator().manual_seed(0)
    cfg = parse_model({"name": "m", "game": {"env": "maze-v0", "layout": random_layout(
        10, 10, seed=1), "slip": 0.1}, "human": {"depth": 0}})
    game = cfg.build_game()
    trs = []
    for p in range(4):
        trs += boltzmann_walks(game, 0.5 + p, num_walks=walks // 4, max_steps=40, generator=g,
                               model="m", prefix=f"p{p}-", person=f"p{p}")
    return TraceSet(trs, game), cfg, {"per_person": True}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--traces", type=int, default=20)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--walks", type=int, default=40)
    ap.add_argument("--draws", type=int, default=500)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.traces, args.steps, args.walks, args.draws = 3, 5, 8, 80
    from pfhdp_torch.inference import build_beta_model, fit_beta
    from pfhdp_torch.inference.compare import pointwise_log_likelihood

    print(f"one thread; {args.draws} draws")
    for name, (ts, cfg, kw) in (("chefworld-4x3 depth 1", _chefworld(args.traces, args.steps)),
                                ("maze, one β per person", _mazes(args.walks))):
        model = build_beta_model(ts, cfg, **kw)
        res = fit_beta(ts, cfg, method="map", model=model, num_draws=args.draws, **kw)
        t0 = time.perf_counter()
        fast = pointwise_log_likelihood(model, res)
        t1 = time.perf_counter()
        slow = pointwise_log_likelihood(model, res, interpolate=False)
        t2 = time.perf_counter()
        print(f"{name}: {len(ts)} traces, {ts.num_moves} moves: interpolated {t1 - t0:.3f} s, "
              f"every draw {t2 - t1:.3f} s, ratio {(t2 - t1) / (t1 - t0):.1f}×, largest "
              f"difference {float((fast - slow).abs().max()):.2g} nats ({model.game.dtype})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
