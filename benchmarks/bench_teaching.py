"""Is she pedagogical? Recovery, comparison, calibration and cost on an observer maze.

The observer maze of docs/teaching.md: 6 × 5, three tile types whose costliness θ decides
(8 reward functions), a learner who guesses θ; demonstrators at depth 1 with β = 2 and
λ_R = 5, the human's tracker exact (she knows the learner starts at the prior, so
b_H = b_R). A *literal* demonstrator has observer weight w = 0, a *pedagogical* one
w = ``--weight`` (the learner's wrong guess costs her w per step). Single-threaded torch.

* ``recovery`` — ``--reps`` datasets, each of ``--demos`` literal and ``--demos``
  pedagogical demonstrations (seeds from the repetition), fitted by MAP + Laplace:
  (a) w fitted with β on each group alone (priors LogNormal(0, 1) on β, Normal(0, 5) on
  w): does its 90 % interval cover the truth (0 and ``--weight``)? (b) on both groups
  together, the literal model (β, w = 0) against the weighted one (β and one w fitted),
  by PSIS-LOO over traces, split by condition
  (``pfhdp compare --pair weighted literal --group-by condition``): is the paired gain
  above 2 s.e. in the pedagogical group, and not in the literal one? One JSON row per
  repetition to ``--out``.
* ``sbc`` — simulation-based calibration of w (with β fitted beside it): draw
  w ~ Normal(2, 1) and β ~ LogNormal(log 2, 0.3) (the fit's priors), simulate ``--demos``
  demonstrations, fit by MAP + Laplace, rank the true w among 99 Laplace draws; χ² over 10
  bins.
* ``timing`` — wall time from the command line: ``pfhdp fit`` of ``--demos``
  demonstrations of at most 10 steps (β alone, and β with w; ``--loo`` both), and
  ``pfhdp compare`` of the two.

    python benchmarks/bench_teaching.py recovery --reps 20 --demos 30 --weight 3 --out rec.jsonl
    python benchmarks/bench_teaching.py sbc --reps 100 --demos 30 --out sbc.jsonl
    python benchmarks/bench_teaching.py timing --demos 230
    python benchmarks/bench_teaching.py recovery --smoke
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

LAYOUT = ["#####", "#S.a#", "#.#b#", "#c..#", "#.b.#", "#aGc#"]
W_PRIOR = (2.0, 1.0)  # Normal(loc, scale) of w in the calibration (and every fit here)
BETA_PRIOR = (math.log(2.0), 0.3)


def model_text(cost: float = 0.0) -> str:
    """The observer maze's model file (w = ``cost``; the fit's priors of this benchmark)."""
    return f'''name = "teach"
[game]
env = "maze-v0"
layout = {json.dumps(LAYOUT)}
theta_tiles = ["a", "b", "c"]
costly_tile_cost = 3.0
gamma = 0.95
[human]
beta = 2.0
depth = 1
[robot]
soft_rationality = 5.0
[tracker]
num_particles = 50
rejuvenation = "none"
kappa = 0.0
[observer]
cost = {float(cost)}
[fit.priors]
beta = {{dist = "LogNormal", loc = {BETA_PRIOR[0]}, scale = {BETA_PRIOR[1]}}}
"reward.observer.cost" = {{dist = "Normal", loc = {W_PRIOR[0]}, scale = {W_PRIOR[1]}}}
'''


def load_cfg(folder: Path):
    from pfhdp_torch import load_model

    path = folder / "teach.toml"
    if not path.exists():
        path.write_text(model_text())
    return load_model(path)


def demonstrations(cfg, *, w: float, n: int, seed0: int, beta: float = 2.0,
                   condition: str, max_steps: int = 30):
    """``n`` demonstrations at observer weight ``w`` (seeds seed0 …), as traces."""
    from pfhdp_torch import build_agents, simulate
    from pfhdp_torch.inference import traces_from_result

    game = cfg.build_game().with_reward_weights({"observer.cost": w})
    ag = build_agents(cfg, beta=beta, game=game)
    res = simulate(ag, steps=max_steps, seeds=range(seed0, seed0 + n))
    trs = traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                             tracker=ag.tracker, prefix=f"{condition}-{seed0}-")
    for t in trs:
        t.meta["condition"] = condition
    return trs


#: the recovery's priors: wide (the calibration uses the model file's, W_PRIOR/BETA_PRIOR)
WIDE = {"beta": ("LogNormal", 0.0, 1.0), "reward.observer.cost": ("Normal", 0.0, 5.0)}


def _fit(traces, cfg, params, *, wide: bool = False):
    from pfhdp_torch.inference.fit_params import fit_params
    from pfhdp_torch.inference.params import Prior

    priors = {k: Prior(*v) for k, v in WIDE.items() if k in params} if wide else None
    return fit_params(traces, cfg, params, method="map", tracker="exact", tracker_seeds=1,
                      priors=priors)


def _done(path) -> set:
    """The repetitions already in ``path`` (a killed run resumes where it stopped)."""
    if not path or not Path(path).exists():
        return set()
    return {json.loads(x)["rep"] for x in Path(path).read_text().splitlines() if x}


def recovery(args) -> int:
    from pfhdp_torch.inference import TraceSet
    from pfhdp_torch.inference.compare import compare_idata, compare_pair, load_fits, write_loo
    from pfhdp_torch.inference.fit import build_beta_model, fit_beta

    tmp = Path(tempfile.mkdtemp(prefix="teach-"))
    cfg = load_cfg(tmp)
    game = cfg.build_game()
    done = _done(args.out)
    for rep in range(args.reps):
        if rep in done:
            continue
        t0 = time.perf_counter()
        lit = demonstrations(cfg, w=0.0, n=args.demos, seed0=10_000 * rep, condition="literal")
        ped = demonstrations(cfg, w=args.weight, n=args.demos, seed0=10_000 * rep + 5_000,
                             condition="pedagogical")
        row = {"rep": rep, "weight": args.weight, "demos": args.demos,
               "steps": sum(t.num_steps for t in lit + ped)}
        for name, trs, truth in (("literal", lit, 0.0), ("pedagogical", ped, args.weight)):
            r = _fit(TraceSet(trs, game), cfg, ("beta", "reward.observer.cost"), wide=True)
            p = r.params["reward.observer.cost"]
            row[name] = {"w": p["mode"], "lo": p["lo"], "hi": p["hi"], "sd": p["sd"],
                         "beta": r.params["beta"]["mode"],
                         "covered": bool(p["lo"] <= truth <= p["hi"])}
        both = TraceSet(lit + ped, game)
        d = tmp / f"rep{rep}"
        d.mkdir(exist_ok=True)
        # the literal model: β alone at w = 0 (the model file's)
        model = build_beta_model(both, cfg, tracker="exact")
        r0 = fit_beta(both, cfg, method="map", model=model)
        write_loo(d / "literal.nc", result=r0, model=model, label="literal")
        r1 = _fit(both, cfg, ("beta", "reward.observer.cost"), wide=True)
        write_loo(d / "weighted.nc", result=r1, model=both, label="weighted", max_draws=200)
        idatas = load_fits([d / "weighted.nc", d / "literal.nc"],
                           labels=["weighted", "literal"])
        _, loos = compare_idata(idatas)
        pr = compare_pair(idatas, loos, "weighted", "literal", group_by="condition")
        g = pr["groups"]
        row["compare"] = {k: {"diff": g[k]["elpd_diff"], "se": g[k]["se"]} for k in g}
        row["compare"]["w_both"] = r1.params["reward.observer.cost"]["mode"]
        row["found"] = bool(g["pedagogical"]["elpd_diff"] > 2 * g["pedagogical"]["se"]
                            and not g["literal"]["elpd_diff"] > 2 * g["literal"]["se"])
        row["seconds"] = time.perf_counter() - t0
        print(json.dumps(row))
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    if args.out:
        table([args.out])
    return 0


def sbc(args) -> int:
    from pfhdp_torch.inference import TraceSet

    tmp = Path(tempfile.mkdtemp(prefix="teach-sbc-"))
    cfg = load_cfg(tmp)
    game = cfg.build_game()
    L = 99
    done = _done(args.out)
    for rep in range(args.reps):
        if rep in done:
            continue
        g = torch.Generator().manual_seed(777 + rep)
        w = W_PRIOR[0] + W_PRIOR[1] * float(torch.randn((), generator=g))
        beta = math.exp(BETA_PRIOR[0] + BETA_PRIOR[1] * float(torch.randn((), generator=g)))
        trs = demonstrations(cfg, w=w, n=args.demos, seed0=100_000 + 1000 * rep, beta=beta,
                             condition="sbc")
        r = _fit(TraceSet(trs, game), cfg, ("beta", "reward.observer.cost"))
        p = r.params["reward.observer.cost"]
        # L draws of w from the Laplace posterior N(mode, sd²) (w is signed: u = w)
        draws = p["mode"] + p["sd"] * torch.randn(L, generator=g, dtype=torch.float64)
        row = {"rep": rep, "w": w, "beta": beta, "rank": int((draws < w).sum()),
               "w_hat": p["mode"], "sd": p["sd"]}
        print(json.dumps(row))
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
    if args.out:
        rows = [json.loads(x) for x in Path(args.out).read_text().splitlines() if x]
        print(_chi2(rows, L))
    return 0


def _chi2(rows, L, bins: int = 10) -> str:
    from scipy.stats import chi2

    counts = [0] * bins
    for r in rows:
        counts[min(r["rank"] * bins // (L + 1), bins - 1)] += 1
    n = len(rows)
    e = n / bins
    x2 = sum((c - e) ** 2 / e for c in counts)
    return (f"SBC of w over {n} datasets: rank counts {counts}, χ² = {x2:.2f} "
            f"(df {bins - 1}), p = {chi2.sf(x2, bins - 1):.3f}")


def timing(args) -> int:
    from pfhdp_torch.inference import write_traces

    tmp = Path(tempfile.mkdtemp(prefix="teach-time-"))
    cfg = load_cfg(tmp)
    half = args.demos // 2
    trs = (demonstrations(cfg, w=0.0, n=half, seed0=0, condition="literal", max_steps=10)
           + demonstrations(cfg, w=3.0, n=args.demos - half, seed0=50_000,
                            condition="pedagogical", max_steps=10))
    f = write_traces(tmp / "demos.jsonl", trs)
    steps = sum(t.num_steps for t in trs)
    env = {**os.environ, "PFHDP_NUM_THREADS": "1"}
    exe = [sys.executable, "-m", "pfhdp_torch"]
    runs = {
        "fit β (w = 0), --loo": exe + ["fit", str(f), "--model", str(tmp / "teach.toml"),
                                        "--params", "beta", "--tracker", "exact", "--loo",
                                        "--out", str(tmp / "literal"), "--no-progress"],
        "fit β and w, --loo": exe + ["fit", str(f), "--model", str(tmp / "teach.toml"),
                                      "--params", "beta,observer.cost", "--tracker", "exact",
                                      "--tracker-seeds", "1", "--loo",
                                      "--out", str(tmp / "weighted"), "--no-progress"],
        "compare --pair --group-by": exe + ["compare", str(tmp / "weighted"),
                                            str(tmp / "literal"), "--pair", "weighted",
                                            "literal", "--group-by", "condition"],
    }
    print(f"{len(trs)} demonstrations, {steps} steps; wall seconds from the command line, "
          "one thread")
    for name, cmd in runs.items():
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        dt = time.perf_counter() - t0
        if r.returncode != 0:
            print(r.stdout, r.stderr)
            return 1
        print(f"  {name:28s} {dt:6.1f} s")
        if name.startswith("compare"):
            print("\n".join("    " + x for x in r.stdout.splitlines() if "condition" in x
                            or x.startswith("pair")))
    return 0


def table(paths) -> None:
    rows = [json.loads(x) for p in paths for x in Path(p).read_text().splitlines() if x]
    n = len(rows)
    if not n:
        return
    cov_l = sum(r["literal"]["covered"] for r in rows)
    cov_p = sum(r["pedagogical"]["covered"] for r in rows)
    found = sum(r["found"] for r in rows)
    mean = lambda xs: sum(xs) / len(xs)  # noqa: E731
    print(f"{n} datasets of {rows[0]['demos']} + {rows[0]['demos']} demonstrations, "
          f"w = {rows[0]['weight']}:")
    print(f"  w fitted per group: literal {mean([r['literal']['w'] for r in rows]):.2f} "
          f"(covers 0 in {cov_l}/{n}), pedagogical "
          f"{mean([r['pedagogical']['w'] for r in rows]):.2f} (covers the truth in "
          f"{cov_p}/{n})")
    gp = [r["compare"]["pedagogical"] for r in rows]
    gl = [r["compare"]["literal"] for r in rows]
    print(f"  compare weighted − literal: pedagogical group Δ {mean([g['diff'] for g in gp]):+.2f}"
          f" (s.e. {mean([g['se'] for g in gp]):.2f}), literal group "
          f"{mean([g['diff'] for g in gl]):+.2f} (s.e. {mean([g['se'] for g in gl]):.2f}); "
          f"found (pedagogical > 2 s.e., literal not) in {found}/{n}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("part", choices=("recovery", "sbc", "timing", "table"))
    ap.add_argument("files", nargs="*", help="for table: the JSON rows")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--demos", type=int, default=30)
    ap.add_argument("--weight", type=float, default=3.0)
    ap.add_argument("--out", default=None)
    ap.add_argument("--smoke", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.smoke:
        args.reps, args.demos = 1, 4
        if args.part == "timing":
            args.demos = 6
    if args.part == "table":
        table(args.files)
        return 0
    return {"recovery": recovery, "sbc": sbc, "timing": timing}[args.part](args)


if __name__ == "__main__":
    raise SystemExit(main())
