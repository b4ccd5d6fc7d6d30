"""Belief alignment of the human's tracker (the Fig. 4a setting): ‖b_H(b_R) − b_R‖₂ over time.

ChefWorld 4 × 3, 500 steps, d = 1, the robot's belief starts uniform and the human's
estimate b_H⁽⁰⁾ random on the simplex (``human_guess = "random"``, the tracker's prior
Dirichlet(200 · b_H⁽⁰⁾ + 10⁻³) as in ``pfhdp reproduce``). For every β (β_R = β), tracker
rejuvenation ("move": resample-move, "jitter": Dirichlet κ = 200, "none") and N_b it runs
the seeds as one batch and reports

* the final discrepancy: per seed the mean over the last 10 % of steps, then mean ± s.e.
  over seeds; the same for b_R(θ̂);
* the mean ESS, the move's acceptance rate and the time per step (one thread);
* with ``--oracle`` also the oracle human who sees b_R, and the paired difference
  PFHDP − oracle of b_R(θ̂) (same seeds: same θ̂) with its s.e.

Writes ``summary.csv`` (one row per run), ``curves.csv`` (per step: mean and s.e. of the
discrepancy and of b_R(θ̂)) and ``alignment.png`` (discrepancy curves ± s.e.) to --out.

    python benchmarks/bench_alignment.py [--betas 0.5,1,5,10] [--rejuvenation move,jitter]
        [--particles 100] [--seeds 40] [--steps 500] [--oracle] [--out runs/alignment]
    python benchmarks/bench_alignment.py --smoke      # tiny, to check the script

``--cost`` instead times interaction steps on the model of ``make bench`` (ChefWorld
10 × 6, one episode, N_b = 100, one thread): today's jitter tracker against resample-move
trackers (``--moves EVERY:GROWTH,…``), in alternating blocks of 20 steps, and prints the
*mean* time per step (a move makes the steps of its schedule dearer, so the median would
hide it) and its ratio to the jitter tracker's.

    python benchmarks/bench_alignment.py --cost [--moves 10:2,10:3] [--steps 400]
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys
import time
from pathlib import Path

import torch

from pfhdp_torch import build_agents, load_model, simulate


def _floats(text):
    return [float(x) for x in text.split(",") if x]


def _ints(text):
    return [int(x) for x in text.split(",") if x]


def _window_mean(x: torch.Tensor, frac: float = 0.1) -> torch.Tensor:
    """Per seed, the mean over the last ``frac`` of the steps: ``[batch, time]`` → ``[batch]``."""
    w = max(1, round(frac * x.shape[1]))
    return x[:, -w:].double().mean(1)


def _mean_se(x: torch.Tensor) -> tuple[float, float]:
    x = x.double()
    se = float(x.std(unbiased=True) / x.numel() ** 0.5) if x.numel() > 1 else float("nan")
    return float(x.mean()), se


def run_one(cfg, game, *, beta, algo, rejuvenation, particles, seeds, steps, move=None,
            ess_threshold=None, guess="random"):
    """One batch of episodes; returns (summary row, curves, per-seed final b_R(θ̂)).
    ``move = (every, growth)`` overrides the model file's move schedule."""
    tcfg = dataclasses.replace(cfg.tracker, rejuvenation=rejuvenation,
                               num_particles=particles, human_guess=guess)
    if move is not None:
        tcfg = dataclasses.replace(tcfg, move_every=move[0], move_growth=move[1])
    if ess_threshold is not None:
        tcfg = dataclasses.replace(tcfg, ess_threshold=ess_threshold)
    cfg = dataclasses.replace(cfg, tracker=tcfg)
    agents = build_agents(cfg, algo=algo, beta=beta, game=game)
    kw = {}
    if agents.tracker is None and guess == "random":  # the oracle: b_R⁽⁰⁾ uniform too
        kw["initial_belief"] = torch.full((game.num_thetas,), 1.0 / game.num_thetas,
                                          dtype=game.dtype)
    t0 = time.perf_counter()
    res = simulate(agents, steps=steps, seeds=seeds, **kw)
    elapsed = time.perf_counter() - t0
    disc, bt = res.discrepancy, res.belief_true
    d_final, bt_final = _window_mean(disc), _window_mean(bt)
    acc = agents.tracker.acceptance if agents.tracker is not None else torch.tensor(float("nan"))
    label = "oracle" if algo == "oracle" else rejuvenation
    if label == "move":
        label += f" {tcfg.move_every}:{tcfg.move_growth:g}"
    if algo != "oracle" and tcfg.ess_threshold < 1:
        label += f" ess<{tcfg.ess_threshold:g}"
    row = {
        "beta": beta, "tracker": label, "particles": particles if algo != "oracle" else "",
        "seeds": len(seeds), "steps": steps,
        "disc0": _mean_se(disc[:, 0])[0],
        "final_disc": _mean_se(d_final)[0], "final_disc_se": _mean_se(d_final)[1],
        "final_bt": _mean_se(bt_final)[0], "final_bt_se": _mean_se(bt_final)[1],
        "mean_ess": float(res.ess.double().nanmean()) if algo != "oracle" else float("nan"),
        "accept": float(acc.double().nanmean()),
        "ms_per_step": 1e3 * elapsed / steps,
    }
    n = disc.shape[0]
    curves = {"disc_mean": disc.double().mean(0), "disc_se": disc.double().std(0) / n ** 0.5,
              "bt_mean": bt.double().mean(0), "bt_se": bt.double().std(0) / n ** 0.5}
    return row, curves, bt_final


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-4x3")
    p.add_argument("--betas", type=_floats, default=[0.5, 1.0, 5.0, 10.0])
    p.add_argument("--rejuvenation", default="move,jitter",
                   help="comma-separated: move, jitter, none")
    p.add_argument("--particles", type=_ints, default=[100])
    p.add_argument("--seeds", type=int, default=40)
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--oracle", action="store_true", help="also run the oracle human")
    p.add_argument("--move", default=None,
                   help="EVERY:GROWTH[,…]: move schedules to run (default: the model file's)")
    p.add_argument("--ess-threshold", type=float, default=None,
                   help="resample only when ESS < threshold · N_b (default: the model file's)")
    p.add_argument("--human-guess", default="random", choices=("random", "default"),
                   help="'default': the model file's setting (flat particle prior, b_R⁽⁰⁾ "
                        "the game's prior; the Fig. 2a setting) instead of Fig. 4's")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="runs/alignment")
    p.add_argument("--smoke", action="store_true", help="2 seeds, 20 steps, β = 1")
    p.add_argument("--cost", action="store_true", help="time steps instead (see above)")
    p.add_argument("--moves", default="10:2,10:3", help="--cost: EVERY:GROWTH,…")
    p.add_argument("--replot", metavar="DIR", default=None,
                   help="only redraw DIR/alignment.png from DIR/curves.csv")
    args = p.parse_args(argv)
    if args.replot:
        replot(Path(args.replot), title=f"{args.model}: b_H⁽⁰⁾ random, mean ± s.e.")
        return 0
    if args.cost:
        return cost(args)
    if args.smoke:
        args.seeds, args.steps, args.betas = 2, 20, [1.0]
    torch.set_num_threads(args.threads)
    cfg = load_model(args.model)
    game = cfg.build_game()
    seeds = list(range(args.seed_start, args.seed_start + args.seeds))
    rows, all_curves = [], []
    for beta in args.betas:
        oracle_bt = None
        if args.oracle:
            row, curves, oracle_bt = run_one(cfg, game, beta=beta, algo="oracle",
                                             rejuvenation="none", particles=0, seeds=seeds,
                                             steps=args.steps, guess=args.human_guess)
            rows.append(row)
            all_curves.append((row, curves))
            print(json.dumps(row), flush=True)
        schedules = ([(int(m.split(":")[0]), float(m.split(":")[1]))
                      for m in args.move.split(",")]
                     if args.move else [None])
        runs = [(rej, m) for rej in args.rejuvenation.split(",")
                for m in (schedules if rej == "move" else [None])]
        for rej, m in runs:
            for n in args.particles:
                row, curves, bt_final = run_one(cfg, game, beta=beta, algo="pfhdp",
                                                rejuvenation=rej, particles=n, seeds=seeds,
                                                steps=args.steps, move=m,
                                                ess_threshold=args.ess_threshold,
                                                guess=args.human_guess)
                if oracle_bt is not None:
                    row["bt_minus_oracle"], row["bt_minus_oracle_se"] = _mean_se(
                        bt_final - oracle_bt)
                rows.append(row)
                all_curves.append((row, curves))
                print(json.dumps(row), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[-1]).index(k)
                  if k in rows[-1] else 99)
    with open(out / "summary.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    with open(out / "curves.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["beta", "tracker", "particles", "step", "disc_mean", "disc_se",
                    "bt_mean", "bt_se"])
        for row, c in all_curves:
            for t in range(args.steps):
                w.writerow([row["beta"], row["tracker"], row["particles"], t]
                           + [f"{float(c[k][t]):.6g}" for k in
                              ("disc_mean", "disc_se", "bt_mean", "bt_se")])
    _plot(all_curves, out / "alignment.png", title=f"{cfg.name}: {len(seeds)} seeds, "
          f"b_H⁽⁰⁾ random, mean ± s.e.")
    print(f"wrote {out / 'summary.csv'}, {out / 'curves.csv'}, {out / 'alignment.png'}")
    return 0


def cost(args) -> int:
    """Mean time per interaction step, jitter vs resample-move trackers (module docstring)."""
    from pfhdp_torch._numerics import flush_denormal
    from pfhdp_torch.interaction import interaction_step

    torch.set_num_threads(args.threads)
    model = "chefworld-10x6" if args.model == "chefworld-4x3" else args.model
    steps = 40 if args.smoke else (args.steps if args.steps != 500 else 400)
    cfg = load_model(model)
    game = cfg.build_game()
    n = args.particles[0]
    variants = {"jitter (κ = 200)": dataclasses.replace(cfg.tracker, rejuvenation="jitter")}
    for spec in args.moves.split(","):
        every, growth = spec.split(":")
        variants[f"move every={every} growth={growth}"] = dataclasses.replace(
            cfg.tracker, rejuvenation="move", move_every=int(every), move_growth=float(growth))
    runs = {}
    for name, tcfg in variants.items():
        ag = build_agents(dataclasses.replace(cfg, tracker=dataclasses.replace(
            tcfg, num_particles=n)), algo="pfhdp", game=game)
        gens = [torch.Generator().manual_seed(0)]
        ag.tracker.reset(gens)
        runs[name] = {"ag": ag, "gens": gens, "s": torch.tensor([0]),
                      "b": game.prior[None].clone(), "times": []}
    theta = torch.tensor([0])
    block = 20
    with torch.no_grad(), flush_denormal():
        for rnd in range(-1, steps // block):
            for r in runs.values():
                for _ in range(block):
                    t0 = time.perf_counter()
                    out = interaction_step(human=r["ag"].human, robot=r["ag"].robot,
                                           tracker=r["ag"].tracker, state=r["s"],
                                           belief_r=r["b"], theta=theta, generators=r["gens"])
                    if rnd >= 0:  # the first round warms up
                        r["times"].append(time.perf_counter() - t0)
                    r["s"], r["b"] = out.next_state, out.next_belief_r
    base = None
    print(f"model {model}: N_b = {n}, d = {cfg.human.depth}, threads = {args.threads}, "
          f"{steps} timed steps each")
    for name, r in runs.items():
        mean = 1e3 * sum(r["times"]) / len(r["times"])
        base = mean if base is None else base
        print(f"{name:28s} mean {mean:7.3f} ms/step   ratio to jitter {mean / base:5.2f}")
    return 0


_STYLES = {"move": "-", "jitter": "--", "none": ":", "oracle": "-."}


def _plot(all_curves, path: Path, *, title: str) -> None:
    """Discrepancy and b_R(θ̂) curves ± s.e.: colour by β (by N_b when one β), line style by
    tracker (move solid, jitter dashed, none dotted, oracle dash-dotted)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    betas = sorted({row["beta"] for row, _ in all_curves})
    by_beta = len(betas) > 1
    keys = betas if by_beta else sorted({row["particles"] for row, _ in all_curves
                                         if row["particles"] != ""})
    colours = {k: f"C{i}" for i, k in enumerate(keys)}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for row, c in all_curves:
        kind = row["tracker"].split()[0]
        label = f"β={row['beta']:g} {row['tracker']}" + (
            f" N_b={row['particles']}" if row["particles"] != "" else "")
        colour = colours.get(row["beta"] if by_beta else row["particles"], "k")
        x = torch.arange(len(c["disc_mean"]))
        for ax, key in zip(axes, ("disc", "bt")):
            if key == "disc" and kind == "oracle":
                continue
            m, s = c[f"{key}_mean"], c[f"{key}_se"]
            ax.plot(x, m, label=label, lw=1.2, color=colour, ls=_STYLES.get(kind, "-"))
            ax.fill_between(x, m - s, m + s, color=colour, alpha=0.15)
    axes[0].set_ylabel("‖b_H(b_R) − b_R‖₂")
    axes[1].set_ylabel("b_R(θ̂)")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=6, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def replot(folder: Path, title: str) -> None:
    """Redraw ``alignment.png`` of a finished run from its ``curves.csv``."""
    groups: dict = {}
    with open(folder / "curves.csv", newline="") as fh:
        for r in csv.DictReader(fh):
            key = (float(r["beta"]), r["tracker"], int(r["particles"]) if r["particles"] else "")
            g = groups.setdefault(key, {k: [] for k in ("disc_mean", "disc_se", "bt_mean",
                                                        "bt_se")})
            for k in g:
                g[k].append(float(r[k]))
    all_curves = [({"beta": b, "tracker": t, "particles": n},
                   {k: torch.tensor(v) for k, v in g.items()}) for (b, t, n), g in groups.items()]
    _plot(all_curves, folder / "alignment.png", title=title)


if __name__ == "__main__":
    sys.exit(main())
