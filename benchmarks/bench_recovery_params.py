"""Recovery and calibration of fits of several parameters (docs/calibration.md).

Single-threaded torch; every data set simulated with the project's own code, its seed in
the row.

* ``maze`` — (a) of the fitting issue: a 9 × 9 random maze with one tile type ``a``
  (cost 2 per entry), depth 0, ``--walks`` Boltzmann walks at β = 2; β and
  ``reward.tile_cost.a`` fitted jointly by ``--method`` (priors LogNormal(0, 1) on β,
  Normal(0, 2) on the cost, around the file's cost 1): mean relative error of each
  estimate and how often each 90 % interval covers the truth over ``--reps`` data sets.
* ``chef`` — (b): ChefWorld 4 × 3, depth 1, 10 traces × 50 steps at β = 2 (the model
  file's λ_R, on the game's scale): β and λ_R jointly by MAP + Laplace; the posterior sd
  of log λ_R says how well the data identify it (the prior's sd is 1).
* ``sbc`` — (c): simulation-based calibration of the two-parameter maze fit: β ~
  LogNormal(log 2, 0.3), cost ~ Normal(2, 0.5) (the fit's priors), 30 walks, 99 draws
  from the method's posterior (MAP: Laplace draws; NUTS: one chain, every 5th draw kept),
  the rank of each truth; χ² over 10 bins per parameter.

    python benchmarks/bench_recovery_params.py maze --reps 20 --walks 30 --out maze.jsonl
    python benchmarks/bench_recovery_params.py chef --reps 5 --out chef.jsonl
    python benchmarks/bench_recovery_params.py sbc --reps 100 --method map --out sbc.jsonl
    python benchmarks/bench_recovery_params.py maze --smoke
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

COST, BETA = 2.0, 2.0


def _maze_cfg(cost_prior=(1.0, 2.0), beta_prior=(0.0, 1.0)):
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.envs.maze import random_layout

    return parse_model({
        "name": "tiles", "game": {"env": "maze-v0",
                                  "layout": random_layout(9, 9, seed=4, tiles="a",
                                                          tile_fraction=0.35),
                                  "tile_costs": {"a": 1.0}, "slip": 0.1},
        "human": {"depth": 0},
        "fit": {"priors": {"beta": {"dist": "LogNormal", "loc": beta_prior[0],
                                    "scale": beta_prior[1]},
                           "reward.tile_cost.a": {"dist": "Normal", "loc": cost_prior[0],
                                                  "scale": cost_prior[1]}}}})


def _walks(cfg, *, beta, cost, n, seed):
    from pfhdp_torch.envs.maze import boltzmann_walks
    from pfhdp_torch.inference import TraceSet

    base = cfg.build_game(torch.float64)
    game = base.with_reward_weights({"tile_cost.a": cost})
    g = torch.Generator().manual_seed(seed)
    trs = boltzmann_walks(game, beta, num_walks=n, max_steps=40, generator=g, model="tiles")
    return TraceSet(trs, base)


def _fit(ts, cfg, params, method, seed):
    from pfhdp_torch.inference.fit_params import fit_params

    opts = {"num_warmup": 300, "num_samples": 500, "num_chains": 1} if method == "nuts" else {}
    return fit_params(ts, cfg, params, method=method, seed=seed, tracker_seeds=1, **opts)


def _append(path, row):
    print(json.dumps(row))
    if path:
        with open(path, "a") as f:
            f.write(json.dumps(row) + "\n")


def _done(path):
    if not path or not Path(path).exists():
        return set()
    return {json.loads(x)["rep"] for x in Path(path).read_text().splitlines() if x}


def maze(args) -> int:
    cfg = _maze_cfg()
    done = _done(args.out)
    for rep in range(args.reps):
        if rep in done:
            continue
        t0 = time.perf_counter()
        ts = _walks(cfg, beta=BETA, cost=COST, n=args.walks, seed=1000 + rep)
        r = _fit(ts, cfg, ("beta", "reward.tile_cost.a"), args.method, rep)
        row = {"rep": rep, "method": args.method, "walks": args.walks,
               "moves": int(ts.num_moves), "seconds": time.perf_counter() - t0}
        for name, truth in (("beta", BETA), ("reward.tile_cost.a", COST)):
            p = r.params[name]
            row[name] = {"mode": p["mode"], "mean": p["mean"], "lo": p["lo"], "hi": p["hi"],
                         "rel_err": abs(p["mean"] - truth) / truth,
                         "covered": bool(p["lo"] <= truth <= p["hi"])}
        row["corr"] = float(r.posterior.correlation[0, 1])
        _append(args.out, row)
    if args.out:
        maze_table([args.out])
    return 0


def maze_table(paths):
    rows = [json.loads(x) for p in paths for x in Path(p).read_text().splitlines() if x]
    if not rows:
        return
    n = len(rows)
    for name in ("beta", "reward.tile_cost.a"):
        rel = sum(r[name]["rel_err"] for r in rows) / n
        cov = sum(r[name]["covered"] for r in rows)
        print(f"{name}: mean relative error of the posterior mean {rel:.3f}, 90% interval "
              f"covers the truth in {cov}/{n}")
    print(f"mean posterior correlation (log β, cost): {sum(r['corr'] for r in rows) / n:+.2f}; "
          f"{rows[0]['walks']} walks, {sum(r['moves'] for r in rows) / n:.0f} moves on average")


def chef(args) -> int:
    from pfhdp_torch import build_agents, load_model, simulate
    from pfhdp_torch.inference import TraceSet, traces_from_result

    done = _done(args.out)
    for rep in range(args.reps):
        if rep in done:
            continue
        t0 = time.perf_counter()
        cfg = load_model("chefworld-4x3")
        game = cfg.build_game()
        ag = build_agents(cfg, beta=BETA, game=game)
        res = simulate(ag, steps=50, seeds=range(100 * rep, 100 * rep + 10))
        ts = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                                         tracker=ag.tracker), game)
        lam = float(ag.robot.soft_rationality)
        r = _fit(ts, cfg, ("beta", "robot.soft_rationality"), "map", rep)
        b, lr = r.params["beta"], r.params["robot.soft_rationality"]
        row = {"rep": rep, "lambda_true": lam, "beta": b, "lambda": lr,
               "log_lambda_sd": lr["sd"] / max(lr["mode"], 1e-300),
               "corr": float(r.posterior.correlation[0, 1]),
               "seconds": time.perf_counter() - t0}
        _append(args.out, row)
    return 0


def sbc(args) -> int:
    cfg = _maze_cfg(cost_prior=(2.0, 0.5), beta_prior=(math.log(2.0), 0.3))
    L = 99
    done = _done(args.out)
    for rep in range(args.reps):
        if rep in done:
            continue
        g = torch.Generator().manual_seed(31 + rep)
        beta = math.exp(math.log(2.0) + 0.3 * float(torch.randn((), generator=g)))
        cost = 2.0 + 0.5 * float(torch.randn((), generator=g))
        ts = _walks(cfg, beta=beta, cost=cost, n=args.walks, seed=5000 + rep)
        r = _fit(ts, cfg, ("beta", "reward.tile_cost.a"), args.method, rep)
        post = r.posterior
        if args.method == "nuts":
            d = post.draws[::5][:L]
        else:  # Laplace: draws of N(point, cov)
            mvn = torch.distributions.MultivariateNormal(post.point.double(),
                                                         covariance_matrix=post.cov.double())
            torch.manual_seed(rep)
            d = mvn.sample((L,))
        ranks = {"beta": int((d[:, 0] < math.log(beta)).sum()),
                 "reward.tile_cost.a": int((d[:, 1] < cost).sum())}
        _append(args.out, {"rep": rep, "method": args.method, "beta": beta, "cost": cost,
                           "ranks": ranks, "L": int(d.shape[0])})
    if args.out:
        sbc_table([args.out])
    return 0


def sbc_table(paths, bins: int = 10):
    from scipy.stats import chi2

    rows = [json.loads(x) for p in paths for x in Path(p).read_text().splitlines() if x]
    if not rows:
        return
    for name in ("beta", "reward.tile_cost.a"):
        counts = [0] * bins
        for r in rows:
            counts[min(r["ranks"][name] * bins // (r["L"] + 1), bins - 1)] += 1
        e = len(rows) / bins
        x2 = sum((c - e) ** 2 / e for c in counts)
        print(f"SBC {rows[0]['method']} {name}: {len(rows)} data sets, counts {counts}, "
              f"χ² = {x2:.2f}, p = {chi2.sf(x2, bins - 1):.3f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", choices=("maze", "chef", "sbc"))
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--walks", type=int, default=30)
    ap.add_argument("--method", default="map", choices=("map", "nuts"))
    ap.add_argument("--out", default=None)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.reps, args.walks = 1, 5
    if args.part == "chef" and args.smoke:
        return 0  # the ChefWorld part is minutes per repetition
    return {"maze": maze, "chef": chef, "sbc": sbc}[args.part](args)


if __name__ == "__main__":
    raise SystemExit(main())
