"""Recovery, calibration and speed of ``fit_beta`` on simulated ChefWorld 4 × 3 traces.

Four parts (all single-threaded torch):

* ``recovery`` — for each true β ∈ {0.5, 1, 2, 5} and each repetition, simulate 10 traces ×
  200 steps with ``pfhdp simulate``'s agents (the human and the robot's model of her share
  β, as with ``--beta``), fit β with θ̂ unknown by each method, and record the relative
  error of the posterior mean and of the point estimate, and whether the 90 % interval
  covers the truth. One JSON row per fit is appended to ``--out`` as it finishes (a
  killed run keeps its rows; ``--resume`` skips the fits already there).
* ``sbc`` — simulation-based calibration (Talts et al. 2018): draw β from the fit's prior
  LogNormal(0, 1), simulate a small data set (3 traces × 100 steps), take L = 99 draws
  from the method's posterior (NUTS: one chain of L · thin draws, every thin-th kept
  against autocorrelation; the rows record the chain's bulk ESS) and record the rank of
  the true β among them. Under a
  calibrated posterior the ranks are uniform on {0, …, L}: a χ² test over 10 bins gives
  the p-value, the rank histogram is written to ``--png``.
* ``timing`` — wall and CPU time of one MAP fit of 10 × 200 traces, one share-beta MAP
  fit (``--check-grid``: against the grid posterior of the same density) and one NUTS fit
  (500 warm-up + 500 draws per chain).
* ``error`` — where the error of the posterior mean at one β comes from: the recovery fit
  against fits with θ̂ known, with the human's own estimate b_H instead of the fit's
  tracker, and with a wider prior (:func:`error`).

    python benchmarks/bench_fit_beta.py recovery --reps 20 --methods map grid nuts --out rec.jsonl
    python benchmarks/bench_fit_beta.py sbc --draws 100 --out sbc.jsonl --png sbc.png
    python benchmarks/bench_fit_beta.py timing --fits share --check-grid
    python benchmarks/bench_fit_beta.py error --beta 0.5 --reps 10 --out err.jsonl
    python benchmarks/bench_fit_beta.py table rec.jsonl          # the tables of docs/calibration.md
    python benchmarks/bench_fit_beta.py recovery --smoke          # seconds: pipeline check
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
import warnings
from pathlib import Path

import torch

from pfhdp_torch import build_agents, load_model, simulate
from pfhdp_torch.errors import RationalityUnidentifiedWarning
from pfhdp_torch.inference import TraceSet, build_beta_model, fit_beta, traces_from_result


def _traces(cfg, game, beta, seeds, steps):
    agents = build_agents(cfg, beta=beta, game=game)
    result = simulate(agents, steps=steps, seeds=seeds)
    ts = TraceSet(traces_from_result(result, game=game, model=cfg.name, robot=agents.robot,
                                     tracker=agents.tracker), game=game)
    return ts, result


def _done(path: Path) -> set:
    if not path.exists():
        return set()
    keys = set()
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            keys.add((r["method"], r["beta"], r["rep"]))
    return keys


def _append(path: Path | None, row: dict) -> None:
    print(json.dumps(row), flush=True)
    if path is not None:
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")


def recovery(args) -> None:
    cfg = load_model(args.model)
    game = cfg.build_game()
    out = Path(args.out) if args.out else None
    done = _done(out) if (out and args.resume) else set()
    nuts = {"num_warmup": args.nuts_warmup, "num_samples": args.nuts_samples,
            "num_chains": args.nuts_chains}
    for rep in range(args.reps):
        for beta in args.betas:
            todo = [m for m in args.methods if (m, beta, rep) not in done]
            if not todo:
                continue
            seeds = [10_000 * rep + int(beta * 100) + i for i in range(args.traces)]
            ts, result = _traces(cfg, game, beta, seeds, args.steps)
            t0 = time.perf_counter()
            bm = build_beta_model(ts, cfg, seed=rep)
            track_s = time.perf_counter() - t0
            for method in todo:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RationalityUnidentifiedWarning)
                    fit = fit_beta(ts, cfg, method=method, model=bm, seed=rep, **nuts)
                d = fit.diagnostics
                _append(out, {
                    "method": method, "beta": beta, "rep": rep, "estimate": fit.beta,
                    "mean": fit.beta_mean, "lo": fit.beta_lo, "hi": fit.beta_hi,
                    "rel_error_mean": abs(fit.beta_mean - beta) / beta,
                    "rel_error_point": abs(fit.beta - beta) / beta,
                    "covered": fit.beta_lo <= beta <= fit.beta_hi,
                    "fit_s": fit.seconds, "track_s": track_s,
                    "theta_correct": float((fit.theta_posterior.argmax(-1)
                                            == result.theta).float().mean()),
                    "sd_log_beta": float(fit.draws["log_beta"].std()),
                    "r_hat": d.get("r_hat"), "ess_bulk": d.get("ess_bulk"),
                    "divergences": d.get("divergences"),
                    "robot_model": cfg.human.robot_model})


#: the fits of ``error``: (name, θ̂ known, the human's own b_H, prior sd of log β)
ERROR_VARIANTS = (("grid", False, False, 1.0), ("grid_theta_known", True, False, 1.0),
                  ("grid_human_bh", False, True, 1.0),
                  ("grid_human_bh_theta_known", True, True, 1.0),
                  ("grid_human_bh_theta_known_prior_sd3", True, True, 3.0),
                  ("grid_human_bh_prior_sd3", False, True, 3.0))


def error(args) -> None:
    """Where the error of the posterior mean comes from, at one β on the recovery
    protocol's traces (the same seeds): the grid posterior as in ``recovery``; with θ̂
    known; with the human's own estimate b_H(b_R) as simulated instead of the fit's
    tracker run (no tracker approximation left); both (the exact data-generating model);
    and those with a 3× wider prior (how much the prior pulls). Diagnostics only: the
    protocol's fit is the first."""
    cfg = load_model(args.model)
    game = cfg.build_game()
    out = Path(args.out) if args.out else None
    beta = args.beta
    for rep in range(args.first_rep, args.first_rep + args.reps):
        seeds = [10_000 * rep + int(beta * 100) + i for i in range(args.traces)]
        ts, result = _traces(cfg, game, beta, seeds, args.steps)
        for name, known, own, scale in ERROR_VARIANTS:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RationalityUnidentifiedWarning)
                bm = build_beta_model(ts, cfg, seed=rep, theta_known=known, prior_scale=scale)
                if own:  # the estimate she acted on at every step (traces keep every step)
                    bm.belief_h = result.belief_h[:, :bm.num_steps].to(bm.belief_h.dtype)
                fit = fit_beta(ts, cfg, method="grid", model=bm, seed=rep)
            d = fit.draws["log_beta"]
            _append(out, {"variant": name, "beta": beta, "rep": rep, "mean": fit.beta_mean,
                          "lo": fit.beta_lo, "hi": fit.beta_hi, "mean_log": float(d.mean()),
                          "sd_log": float(d.std()), "median": fit.beta,
                          "covered": fit.beta_lo <= beta <= fit.beta_hi})


def error_table(rows) -> str:
    """Per variant: bias of the posterior mean of β (± s.e.), its sd over repetitions, the
    mean posterior sd of log β, the mean absolute relative error and the coverage."""
    out = ["| fit | reps | bias of the posterior mean (± s.e.) | sd over reps | posterior sd "
           "of log β (mean, of the draws) | mean abs. rel. error | 90 % interval covers β |",
           "|---|---|---|---|---|---|---|"]
    for name, *_ in ERROR_VARIANTS:
        rs = [r for r in rows if r["variant"] == name]
        if not rs:
            continue
        n, beta = len(rs), rs[0]["beta"]
        err = torch.tensor([(r["mean"] - beta) / beta for r in rs], dtype=torch.float64)
        spread = float(err.std()) if n > 1 else float("nan")
        sd_post = sum(r["sd_log"] for r in rs) / n
        out.append(f"| {name} | {n} | {float(err.mean()):+.1%} (± {spread / math.sqrt(n):.1%}) "
                   f"| {spread:.1%} | {sd_post:.1%} | {float(err.abs().mean()):.1%} "
                   f"| {sum(r['covered'] for r in rs)}/{n} |")
    return "\n".join(out)


def _by_method_and_beta(rows):
    """``(method, β, rows of that method and β)``, sorted by method then β."""
    for method, beta in sorted({(r["method"], r["beta"]) for r in rows}):
        yield method, beta, [r for r in rows if r["method"] == method and r["beta"] == beta]


def table(rows) -> str:
    out = ["| method | β | mean rel. error of the posterior mean (max) | rel. error of the "
           "point estimate | 90 % interval covers β | θ̂ MAP correct | fit time (s) |",
           "|---|---|---|---|---|---|---|"]
    for method, beta, rs in _by_method_and_beta(rows):
        n = len(rs)
        out.append(
            f"| {method} | {beta:g} | {sum(r['rel_error_mean'] for r in rs) / n:.1%} "
            f"({max(r['rel_error_mean'] for r in rs):.1%}) "
            f"| {sum(r['rel_error_point'] for r in rs) / n:.1%} "
            f"| {sum(r['covered'] for r in rs)}/{n} "
            f"| {sum(r['theta_correct'] for r in rs) / n:.0%} "
            f"| {sum(r['fit_s'] for r in rs) / n:.1f} |")
    return "\n".join(out)


def decomposition(rows) -> str:
    """Bias against spread of the posterior mean over the repetitions, per method and β:
    the mean signed relative error (± its standard error), the sd of the relative error
    over repetitions, and the mean posterior sd of log β (≈ the relative sd of β; from
    the 90 % interval, (log hi − log lo) / 3.29) that a calibrated posterior should
    match it with."""
    out = ["| method | β | reps | bias of the posterior mean (± s.e.) | sd over reps | "
           "posterior sd of log β (mean) | mean abs. rel. error |",
           "|---|---|---|---|---|---|---|"]
    for method, beta, rs in _by_method_and_beta(rows):
        n = len(rs)
        err = torch.tensor([(r["mean"] - beta) / beta for r in rs], dtype=torch.float64)
        spread = float(err.std()) if n > 1 else float("nan")
        # the posterior sd of log β from the 90 % interval (every method has one)
        sd_post = sum(math.log(r["hi"] / r["lo"]) for r in rs) / (2 * 1.6448536 * n)
        out.append(f"| {method} | {beta:g} | {n} | {float(err.mean()):+.1%} "
                   f"(± {spread / math.sqrt(n):.1%}) | {spread:.1%} | {sd_post:.1%} "
                   f"| {float(err.abs().mean()):.1%} |")
    return "\n".join(out)


def sbc(args) -> None:
    """Ranks of the true β among L posterior draws, for β drawn from the prior."""
    cfg = load_model(args.model)
    game = cfg.build_game()
    out = Path(args.out) if args.out else None
    g = torch.Generator().manual_seed(args.seed)
    L = args.posterior_draws
    rows = []
    for i in range(args.draws):
        log_beta = float(torch.randn((), generator=g, dtype=torch.float64))  # LogNormal(0, 1)
        beta = math.exp(log_beta)
        seeds = [500_000 + 100 * i + j for j in range(args.traces)]
        ts, _ = _traces(cfg, game, beta, seeds, args.steps)
        nuts = {}
        if args.method == "nuts":  # one chain of L · thin draws, thinned to L
            nuts = {"num_warmup": args.nuts_warmup, "num_samples": L * args.thin,
                    "num_chains": 1}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RationalityUnidentifiedWarning)
            fit = fit_beta(ts, cfg, method=args.method, num_draws=L, seed=i, **nuts)
        draws = fit.draws["log_beta"]
        if args.method == "nuts":
            draws = draws[args.thin - 1::args.thin][:L]
        rank = int((draws < log_beta).sum())
        row = {"i": i, "beta": beta, "rank": rank, "L": L, "method": args.method,
               "estimate": fit.beta, "fit_s": fit.seconds,
               "ess_bulk": fit.diagnostics.get("ess_bulk")}
        rows.append(row)
        _append(out, row)
    report_sbc(rows, png=args.png, bins=args.bins)


def report_sbc(rows, *, png=None, bins: int = 10) -> float:
    """χ² test of uniform ranks over ``bins`` bins; draws the rank histogram."""
    L = rows[0]["L"]
    ranks = torch.tensor([r["rank"] for r in rows], dtype=torch.float64)
    counts = torch.histc(ranks, bins=bins, min=-0.5, max=L + 0.5)
    expected = len(rows) / bins
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    p = float(torch.special.gammaincc(torch.tensor((bins - 1) / 2, dtype=torch.float64),
                                      torch.tensor(chi2 / 2, dtype=torch.float64)))
    print(f"SBC: {len(rows)} prior draws, L = {L} posterior draws each, {bins} bins: "
          f"counts {counts.long().tolist()}, χ² = {chi2:.2f} (df {bins - 1}), p = {p:.3f}")
    if png:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(5, 3.2), layout="constrained")
        ax = fig.subplots()
        ax.bar(range(bins), counts.numpy(), width=0.9, color="C0")
        ax.axhline(expected, color="k", ls="--", lw=1, label="uniform")
        lo = expected - 1.96 * math.sqrt(expected * (1 - 1 / bins))
        hi = expected + 1.96 * math.sqrt(expected * (1 - 1 / bins))
        ax.axhspan(lo, hi, color="k", alpha=0.1, label="95 % band per bin")
        ax.set_xlabel(f"rank of the true log β among {L} posterior draws ({bins} bins)")
        ax.set_ylabel("count")
        ax.set_title(f"SBC, {len(rows)} draws of β from the prior: χ² p = {p:.3f}")
        ax.legend(fontsize=8)
        fig.savefig(png, dpi=110)
    return p


class _Clock:
    """Wall and CPU time (``time.thread_time``: steadier on a loaded machine) of a block,
    with the load average at its end."""

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.thread_time() - self.cpu
        self.load = os.getloadavg()[0]

    def __str__(self):
        return f"{self.wall:.1f} s wall, {self.cpu:.1f} s CPU (load {self.load:.1f})"


def _quadratic_mode(x: torch.Tensor, y: torch.Tensor, drop: float = 2.0) -> float:
    """The vertex of the least-squares parabola through the points of y(x) within
    ``drop`` of its maximum (robust to small jumps of y between grid points)."""
    keep = y >= y.max() - drop
    if int(keep.sum()) < 3:
        i = min(max(int(y.argmax()), 1), len(x) - 2)
        keep = torch.zeros_like(keep)
        keep[i - 1:i + 2] = True
    xs, ys = x[keep].double(), y[keep].double()
    a, b, _ = torch.linalg.lstsq(torch.stack([xs * xs, xs, torch.ones_like(xs)], 1),
                                 ys[:, None]).solution[:, 0].tolist()
    return -b / (2 * a) if a < 0 else float(x[int(y.argmax())])


def timing(args) -> None:
    cfg = load_model(args.model)
    game = cfg.build_game()
    ts, _ = _traces(cfg, game, 2.0, list(range(args.traces)), args.steps)
    if "map" in args.fits:
        with _Clock() as c:
            fit = fit_beta(ts, cfg, method="map")
        print(f"map, {args.traces} traces × {args.steps} steps (tracker run included): {c} "
              f"(β̂ = {fit.beta:.3f})", flush=True)
    if "share" in args.fits:
        with _Clock() as c:
            fit = fit_beta(ts, cfg, method="map", share_beta=True)
        d = fit.diagnostics
        print(f"map --share-beta: {c} (β̂ = {fit.beta:.4f}, 90 % [{fit.beta_lo:.4f}, "
              f"{fit.beta_hi:.4f}], {d['gradient_evaluations']} gradients through the "
              f"tracker, start β = {math.exp(d['start_log_beta']):.4f})", flush=True)
        if args.check_grid:  # the same density on a grid: mode, mean and interval
            with _Clock() as c:
                grid = fit_beta(ts, cfg, method="grid", share_beta=True,
                                grid_size=args.grid_size)
            u, dens = grid.grid
            mode = math.exp(_quadratic_mode(u, dens.log() - u))  # the density of β
            sd_grid = float(grid.draws["log_beta"].std())
            print(f"grid --share-beta ({args.grid_size} points × 2): {c}: mode of the β "
                  f"density {mode:.4f} (MAP {fit.beta:.4f}), mean {grid.beta_mean:.4f} "
                  f"(Laplace {fit.beta_mean:.4f}), 90 % [{grid.beta_lo:.4f}, "
                  f"{grid.beta_hi:.4f}], sd of log β {sd_grid:.4f} (Laplace "
                  f"{d['laplace_sd'][0]:.4f})", flush=True)
    if "nuts" in args.fits:
        bm = build_beta_model(ts, cfg)
        with _Clock() as c:
            fit = fit_beta(ts, cfg, method="nuts", model=bm, num_warmup=args.nuts_warmup,
                           num_samples=args.nuts_samples, num_chains=args.nuts_chains)
        print(f"nuts, {args.nuts_chains} chain(s) × ({args.nuts_warmup} warm-up + "
              f"{args.nuts_samples} draws): {c} (R̂ = {fit.diagnostics['r_hat']:.3f}, "
              f"bulk ESS {fit.diagnostics['ess_bulk']:.0f})", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--model", default="chefworld-4x3")
    common.add_argument("--threads", type=int, default=1)
    common.add_argument("--nuts-warmup", type=int, default=500)
    common.add_argument("--nuts-samples", type=int, default=500)
    common.add_argument("--nuts-chains", type=int, default=2)
    r = sub.add_parser("recovery", parents=[common])
    r.add_argument("--betas", type=float, nargs="+", default=[0.5, 1.0, 2.0, 5.0])
    r.add_argument("--reps", type=int, default=20)
    r.add_argument("--traces", type=int, default=10)
    r.add_argument("--steps", type=int, default=200)
    r.add_argument("--methods", nargs="+", default=["map", "grid", "nuts"])
    r.add_argument("--out", default=None, help="JSON Lines file the rows are appended to")
    r.add_argument("--resume", action="store_true")
    r.add_argument("--smoke", action="store_true", help="1 rep, 2 traces × 30 steps")
    s = sub.add_parser("sbc", parents=[common])
    s.add_argument("--draws", type=int, default=100)
    s.add_argument("--posterior-draws", type=int, default=99)
    s.add_argument("--traces", type=int, default=3)
    s.add_argument("--steps", type=int, default=100)
    s.add_argument("--method", default="grid")
    s.add_argument("--thin", type=int, default=5,
                   help="nuts: keep every thin-th of L · thin draws (near-independent ranks)")
    s.add_argument("--bins", type=int, default=10)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", default=None)
    s.add_argument("--png", default=None)
    e = sub.add_parser("error", parents=[common])
    e.add_argument("--beta", type=float, default=0.5)
    e.add_argument("--reps", type=int, default=10)
    e.add_argument("--first-rep", type=int, default=0)
    e.add_argument("--traces", type=int, default=10)
    e.add_argument("--steps", type=int, default=200)
    e.add_argument("--out", default=None)
    t = sub.add_parser("timing", parents=[common])
    t.add_argument("--traces", type=int, default=10)
    t.add_argument("--steps", type=int, default=200)
    t.add_argument("--fits", nargs="+", default=["map", "share", "nuts"],
                   choices=["map", "share", "nuts"])
    t.add_argument("--check-grid", action="store_true",
                   help="compare the share-beta MAP with the grid posterior of the same "
                        "traces")
    t.add_argument("--grid-size", type=int, default=41)
    tb = sub.add_parser("table")
    tb.add_argument("rows", nargs="+", help="JSON Lines files of recovery or sbc rows")
    tb.add_argument("--png", default=None)
    args = p.parse_args(argv)
    if args.cmd == "table":
        rows = [json.loads(x) for f in args.rows for x in Path(f).read_text().splitlines()
                if x.strip()]
        if rows and "rank" in rows[0]:
            report_sbc(rows, png=args.png)
        elif rows and "variant" in rows[0]:
            print(error_table(rows))
        else:
            print(table(rows))
            print()
            print(decomposition(rows))
        return
    torch.set_num_threads(args.threads)
    if args.cmd == "recovery":
        if args.smoke:
            args.reps, args.traces, args.steps, args.betas = 1, 2, 30, [2.0]
            args.nuts_warmup = args.nuts_samples = 30
        recovery(args)
    elif args.cmd == "sbc":
        sbc(args)
    elif args.cmd == "error":
        error(args)
    else:
        timing(args)


if __name__ == "__main__":
    main()
