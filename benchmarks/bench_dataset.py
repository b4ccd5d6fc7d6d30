"""Fitting β on a dataset of many mazes and people: ``pfhdp fit-beta`` against a plain
numpy exact Boltzmann MLE on the same files.

The synthetic dataset (robot-free, |Θ| = 1, depth 0): ``--mazes`` random mazes of
10×10 … 15×15 cells (``model DIR/maze-XX.toml``, ``env = "maze-v0"``), ``--people``
people, each with her own β_p ~ LogNormal(log 2, 0.3), walking every maze a few times;
the traces are split over three JSON Lines files. Measured, each in a fresh process
(start-up, reading, validation and fitting included), with one thread
(``OMP_NUM_THREADS=1``):

1. the numpy reference: reads the same files, rebuilds each maze's move table from its
   layout, solves Q* by value iteration and maximises Σ log softmax(β Q*) over β by
   Newton's method (this file's ``--numpy-mle`` mode);
2. ``python -c "import torch"`` (the floor of any torch program), then
   ``pfhdp fit-beta FILES --models DIR --method map`` (one β; no ``--plot``);
3. the same with ``--per-person`` (one β per person, hierarchical prior);
4. a ≈ 50 MB trace file of the same mazes (``--big-mb``) through ``pfhdp fit-beta``.

Prints wall times as ratios to the numpy run of the same invocation, peak resident
memory (``ru_maxrss`` of each child), the fitted β of each, and writes ``results.json``.

    python benchmarks/bench_dataset.py              # full (≈ 50 k moves + a 50 MB file)
    python benchmarks/bench_dataset.py --smoke      # a few mazes, seconds (CI)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# ====================================================================== data
def make_dataset(out: Path, *, mazes: int, people: int, walks: int, seed: int,
                 min_size: int = 10, max_size: int = 15, files: int = 3) -> dict:
    """Model files under ``out/models`` and trace files ``out/traces-K.jsonl``."""
    import torch

    from pfhdp_torch import make_maze
    from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
    from pfhdp_torch.inference import write_traces

    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    mdir = out / "models"
    mdir.mkdir(parents=True, exist_ok=True)
    games = {}
    for m in range(mazes):
        size = int(torch.randint(min_size, max_size + 1, (1,), generator=g))
        layout = random_layout(size, size, seed=seed * 1000 + m, wall_fraction=0.2)
        name = f"maze-{m:02d}"
        rows = ", ".join(json.dumps(r) for r in layout)
        (mdir / f"{name}.toml").write_text(
            f'name = "{name}"\n[game]\nenv = "maze-v0"\nlayout = [{rows}]\nstep_cost = 1.0\n'
            'gamma = 1.0\n[human]\nbeta = 1.0\ndepth = 0\n')
        games[name] = make_maze(layout, name=name)
    betas = (torch.randn(people, generator=g) * 0.3 + torch.tensor(2.0).log()).exp()
    per_file: list[list] = [[] for _ in range(files)]
    moves = 0
    for p in range(people):
        trs = []
        for name, game in games.items():
            w = boltzmann_walks(game, float(betas[p]), num_walks=walks, max_steps=60,
                                generator=g, model=name, person=f"p{p:03d}",
                                prefix=f"p{p:03d}-{name}-")
            trs += w
        moves += sum(t.num_steps for t in trs)
        per_file[p % files] += trs
    paths = [write_traces(out / f"traces-{k}.jsonl", trs) for k, trs in enumerate(per_file)]
    return {"models": str(mdir), "traces": [str(p) for p in paths], "moves": moves,
            "traces_n": sum(len(x) for x in per_file), "games": games,
            "betas": betas.tolist()}


def make_big_file(path: Path, games: dict, *, target_mb: float, seed: int) -> dict:
    """One JSON Lines file of about ``target_mb`` MB of walks on ``games``."""
    import torch

    from pfhdp_torch.envs.maze import boltzmann_walks
    from pfhdp_torch.inference import write_traces

    g = torch.Generator().manual_seed(seed)
    trs, size, k = [], 0, 0
    names = list(games)
    while size < target_mb * 1e6:
        name = names[k % len(names)]
        w = boltzmann_walks(games[name], 2.0, num_walks=50, max_steps=60, generator=g,
                            model=name, person=f"b{k % 500:03d}", prefix=f"big{k}-")
        trs += w
        size += sum(60 + 95 * t.num_steps for t in w)  # ≈ bytes per trace record / step
        k += 1
    write_traces(path, trs)
    return {"traces": len(trs), "moves": sum(t.num_steps for t in trs),
            "mb": path.stat().st_size / 1e6}


# ============================================================ numpy reference
def numpy_mle(model_dir: str, files: list[str]) -> dict:
    """Exact Boltzmann MLE of one β with numpy only (no torch, no pfhdp_torch): maze move
    tables from the layouts, Q* by value iteration, Newton on the concave log-likelihood
    ℓ(β) = Σ_moves [β Q*(s, a) − log Σ_a' exp(β Q*(s, a'))], a' over the moves the state
    offers (maze-v0's default: a move into a wall is not offered)."""
    import numpy as np
    import tomllib

    moves = {}  # model → list of (state index into its free cells, action)
    for f in files:
        with open(f, encoding="utf-8") as fh:
            model_of = {}
            steps = []
            for line in fh:
                rec = json.loads(line)
                if rec["record"] == "trace":
                    model_of[rec["trace"]] = rec["model"]
                else:
                    steps.append((rec["trace"], rec["state"], rec["action_h"]))
            for tid, s, a in steps:
                moves.setdefault(model_of[tid], []).append((s, a))
    q_rows, chosen = [], []
    for name, sa in moves.items():
        cfg = tomllib.loads((Path(model_dir) / f"{name}.toml").read_text())
        layout = cfg["game"]["layout"]
        cost = float(cfg["game"].get("step_cost", 1.0))
        grid = np.array([list(r) for r in layout])
        free = np.argwhere(grid != "#")
        index = -np.ones(grid.shape, dtype=np.int64)
        index[free[:, 0], free[:, 1]] = np.arange(len(free))
        goal = grid[free[:, 0], free[:, 1]] == "G"
        nxt = np.empty((len(free), 4), dtype=np.int64)
        offered = np.empty((len(free), 4), dtype=bool)
        for a, (dr, dc) in enumerate(((0, -1), (0, 1), (-1, 0), (1, 0))):
            t = index[free[:, 0] + dr, free[:, 1] + dc]
            nxt[:, a] = np.where(t >= 0, t, np.arange(len(free)))
            offered[:, a] = t >= 0
        v = np.zeros(len(free))
        for _ in range(10_000):
            new = np.where(goal, 0.0, np.where(offered, -cost + v[nxt], -np.inf).max(1))
            if np.abs(new - v).max() < 1e-12:
                break
            v = new
        q = np.where(offered, -cost + v[nxt], -np.inf)  # [state, action]: −inf not offered
        arr = np.asarray(sa)
        q_rows.append(q[arr[:, 0]])
        chosen.append(q[arr[:, 0], arr[:, 1]])
    Q, qc = np.concatenate(q_rows), np.concatenate(chosen)

    Qf = np.where(np.isfinite(Q), Q, 0.0)  # Q where offered (0 where p = 0)

    def derivs(beta):
        z = beta * Q
        m = z.max(1, keepdims=True)
        p = np.exp(z - m)
        p /= p.sum(1, keepdims=True)
        eq = (p * Qf).sum(1)
        ll = beta * qc.sum() - (m[:, 0] + np.log(np.exp(z - m).sum(1))).sum()
        return ll, (qc - eq).sum(), -((p * Qf * Qf).sum(1) - eq * eq).sum()

    beta = 1.0
    for _ in range(100):
        ll, g1, g2 = derivs(beta)
        step = -g1 / g2 if g2 < 0 else g1
        new = beta + step
        while new <= 0:
            step /= 2
            new = beta + step
        if abs(new - beta) < 1e-10 * max(1.0, beta):
            beta = new
            break
        beta = new
    return {"beta": beta, "moves": int(len(qc)), "loglik": float(derivs(beta)[0])}


# ============================================================== measurements
def timed(cmd: list[str], env: dict) -> tuple[float, float, str]:
    """(wall seconds, peak RSS in MB, stdout) of one child process."""
    wrapper = ("import resource, subprocess, sys, time; t = time.perf_counter(); "
               "r = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
               "w = time.perf_counter() - t; sys.stderr.write(r.stderr); "
               "print(json.dumps({'rc': r.returncode, 'wall': w, 'out': r.stdout, "
               "'rss': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))")
    res = subprocess.run([sys.executable, "-c", "import json; " + wrapper, *cmd],
                         capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise RuntimeError(res.stderr)
    info = json.loads(res.stdout.strip().splitlines()[-1])
    if info["rc"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr}")
    return info["wall"], info["rss"] / 1024, info["out"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a tiny dataset (CI)")
    ap.add_argument("--mazes", type=int, default=50)
    ap.add_argument("--people", type=int, default=150)
    ap.add_argument("--walks", type=int, default=1, help="walks per person and maze")
    ap.add_argument("--big-mb", type=float, default=50.0, help="size of the big file (0: skip)")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs of each command")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="working folder (default: a temporary one)")
    ap.add_argument("--numpy-mle", nargs="+", metavar=("MODEL_DIR", "FILE"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.numpy_mle:
        print(json.dumps(numpy_mle(args.numpy_mle[0], args.numpy_mle[1:])))
        return 0
    if args.smoke:
        args.mazes, args.people, args.big_mb = 3, 6, 0.3
    work = Path(args.out or tempfile.mkdtemp(prefix="bench-dataset-"))
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.perf_counter()
    data = make_dataset(work, mazes=args.mazes, people=args.people, walks=args.walks,
                        seed=args.seed)
    print(f"dataset: {args.mazes} mazes, {args.people} people, {data['traces_n']} traces, "
          f"{data['moves']} moves in {len(data['traces'])} files "
          f"({time.perf_counter() - t0:.1f} s to generate) under {work}")
    script = Path(sys.executable).with_name("pfhdp")  # the installed entry point
    pfhdp = [str(script)] if script.exists() else [sys.executable, "-m", "pfhdp_torch.cli"]
    runs = {
        "numpy_mle": [sys.executable, __file__, "--numpy-mle", data["models"], *data["traces"]],
        # the floor of any torch program: the interpreter starting and importing torch
        "import_torch": [sys.executable, "-c", "import torch"],
        "fit_map": [*pfhdp, "fit-beta", *data["traces"], "--models", data["models"],
                    "--method", "map", "--out", str(work / "fit-map"), "--no-progress"],
        "fit_map_per_person": [*pfhdp, "fit-beta", *data["traces"], "--models",
                               data["models"], "--method", "map", "--per-person",
                               "--out", str(work / "fit-pp"), "--no-progress"],
    }
    results: dict = {"moves": data["moves"], "traces": data["traces_n"], "mazes": args.mazes,
                     "people": args.people, "threads": 1}
    for key, cmd in runs.items():
        walls, rss, out = [], 0.0, ""
        for _ in range(args.repeats):
            w, r, out = timed(cmd, env)
            walls.append(w)
            rss = max(rss, r)
        results[key] = {"wall_s": min(walls), "walls_s": walls, "peak_mb": rss}
        if key == "import_torch":
            print(f"{key:20s} wall {min(walls):6.2f} s  peak {rss:7.0f} MB")
            continue
        if key == "numpy_mle":
            results[key]["beta"] = json.loads(out)["beta"]
        else:
            fit = json.loads((Path(cmd[cmd.index("--out") + 1]) / "fit.json").read_text())
            results[key]["beta"] = fit["beta"]
        print(f"{key:20s} wall {min(walls):6.2f} s  peak {rss:7.0f} MB  β = "
              f"{results[key]['beta']:.5f}")
    ref = results["numpy_mle"]["wall_s"]
    results["ratio_map_to_numpy"] = results["fit_map"]["wall_s"] / ref
    results["ratio_torch_import_to_numpy"] = results["import_torch"]["wall_s"] / ref
    results["ratio_per_person_to_shared"] = (results["fit_map_per_person"]["wall_s"]
                                             / results["fit_map"]["wall_s"])
    print(f"fit-beta map / numpy MLE wall time: {results['ratio_map_to_numpy']:.2f} "
          f"(target ≤ 2; importing torch alone: "
          f"{results['ratio_torch_import_to_numpy']:.2f})")
    print(f"per-person / shared fit wall time: {results['ratio_per_person_to_shared']:.2f} "
          "(target ≤ 3)")
    if args.big_mb > 0:
        big = work / "big.jsonl"
        info = make_big_file(big, data["games"], target_mb=args.big_mb, seed=args.seed + 1)
        cmd = [*pfhdp, "fit-beta", str(big), "--models", data["models"], "--method", "map",
               "--out", str(work / "fit-big"), "--no-progress"]
        w, r, _ = timed(cmd, env)
        fit = json.loads((work / "fit-big" / "fit.json").read_text())
        results["big_file"] = {**info, "wall_s": w, "peak_mb": r, "beta": fit["beta"]}
        print(f"big file: {info['mb']:.1f} MB, {info['traces']} traces, {info['moves']} "
              f"moves: wall {w:.1f} s (target ≤ 60), peak {r:.0f} MB (target ≤ 2048), "
              f"β = {fit['beta']:.4f}")
    (work / "results.json").write_text(json.dumps(results, indent=2))
    print(f"wrote {work / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
