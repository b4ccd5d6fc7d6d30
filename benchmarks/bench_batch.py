"""Per-episode cost of batched PFHDP episodes: ``simulate`` with E seeds in one call.

For each game and each batch size E (1 / 10 / 100 / 1000 episodes by default) it runs
``simulate(agents, steps=T, seeds=range(E))`` after a short warm-up and prints the cost
per episode-step (time / (E · T)) in milliseconds, wall clock and CPU time
(``time.thread_time``, steadier on a shared machine), and each as a ratio to the
1-episode cost. The interaction loop alone is timed (``run_interaction`` up to the end of
its last step; the final Eq. 18 policy is timed and printed separately, once per run). With the
resample-move tracker a move follows every 10th weighing, so T is a multiple of 10 and the
time includes the moves' replays; ``--split`` also times the loop with the moves switched
off, so that the replays' share is printed too.

Each batch size runs in a fresh subprocess, so the peak resident memory it prints (MiB,
``ru_maxrss`` minus the process's size after import) belongs to that batch size alone.
One thread (``torch.set_num_threads(1)``, OMP/MKL threads 1) unless ``--threads``.

    python benchmarks/bench_batch.py                       # both games, 1/10/100/1000
    python benchmarks/bench_batch.py --games chefworld-10x6 --episodes 1 10 100 \\
        --steps 20 --rejuvenation jitter --robot-model argmax
    python benchmarks/bench_batch.py --episodes 1 100 --repeats 5 --split   # mean ± s.e.
    python benchmarks/bench_batch.py --smoke               # tiny run, to check that it runs
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

DEFAULT_GAMES = ("chefworld-10x6", "gridworld-9x9-f5")
DEFAULT_EPISODES = (1, 10, 100, 1000)


def _steps_for(episodes: int, steps: int, big_steps: int) -> int:
    """T for E episodes: ``big_steps`` from 1000 episodes on (few steps are enough there)."""
    return big_steps if episodes >= 1000 else steps


def measure(game: str, episodes: int, steps: int, rejuvenation: str | None,
            robot_model: str | None, threads: int, split: bool) -> dict:
    """One measurement in this process: the cost per episode-step of ``steps`` steps."""
    import resource

    import torch

    torch.set_num_threads(threads)
    from pfhdp_torch import build_agents, load_model
    from pfhdp_torch.interaction import final_policy, run_interaction

    cfg = load_model(game)
    if rejuvenation is not None:
        cfg.tracker.rejuvenation = rejuvenation
    if robot_model is not None:
        cfg.human.robot_model = robot_model
    ag = build_agents(cfg, algo="pfhdp")
    seeds = list(range(episodes))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # after imports and set-up

    def loop(n_steps, tracker=ag.tracker):
        # the clocks at the end of the last step (the progress callback), so that the final
        # policy that run_interaction computes after the loop is not counted
        last = []

        def tick(_):
            last[:] = [time.perf_counter(), time.thread_time()]

        w0, c0 = time.perf_counter(), time.thread_time()
        res = run_interaction(human=ag.human, robot=ag.robot, tracker=tracker, steps=n_steps,
                              seeds=seeds, human_knows_belief=ag.human_knows_belief,
                              progress=tick)
        return last[0] - w0, last[1] - c0, res

    loop(2)  # warm-up: leaf tables, allocator
    # the final policy is timed on its own (it runs once per run, not once per step)
    wall, cpu, res = loop(steps)
    with torch.no_grad():
        w0, c0 = time.perf_counter(), time.thread_time()
        final_policy(ag.robot, res.belief_r[:, -1])
        pol_wall, pol_cpu = time.perf_counter() - w0, time.thread_time() - c0
    out = {
        "game": game, "episodes": episodes, "steps": steps, "threads": threads,
        "rejuvenation": cfg.tracker.rejuvenation, "robot_model": cfg.human.robot_model,
        "wall_ms": 1e3 * wall / (episodes * steps), "cpu_ms": 1e3 * cpu / (episodes * steps),
        "policy_wall_ms": 1e3 * pol_wall / episodes, "policy_cpu_ms": 1e3 * pol_cpu / episodes,
        "peak_mib": max(0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024,
        "base_mib": rss0 / 1024,
    }
    move = getattr(ag.tracker, "move", None)
    if split and move is not None:
        ag.tracker.move = None
        w2, c2, _ = loop(steps)
        ag.tracker.move = move
        out["nomove_wall_ms"] = 1e3 * w2 / (episodes * steps)
        out["nomove_cpu_ms"] = 1e3 * c2 / (episodes * steps)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", nargs="+", default=list(DEFAULT_GAMES))
    p.add_argument("--episodes", nargs="+", type=int, default=list(DEFAULT_EPISODES))
    p.add_argument("--steps", type=int, default=20, help="steps per run (E < 1000)")
    p.add_argument("--big-steps", type=int, default=10, help="steps per run for E ≥ 1000")
    p.add_argument("--rejuvenation", choices=("move", "jitter"), default=None,
                   help="the tracker's rejuvenation (default: the model file's)")
    p.add_argument("--robot-model", choices=("soft", "argmax"), default=None,
                   help="the robot model inside the human's planning (default: the file's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--split", action="store_true",
                   help="also time the loop without the resample-move (its replays' share)")
    p.add_argument("--repeats", type=int, default=1,
                   help="runs of every (game, E), interleaved; > 1 prints mean ± s.e.")
    p.add_argument("--json", default=None, help="also write the rows to this JSON-lines file")
    p.add_argument("--smoke", action="store_true",
                   help="a tiny run (ChefWorld 4 × 3, 1 and 3 episodes, 10 steps) in-process")
    p.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args._child is not None:  # one measurement, JSON on stdout
        spec = json.loads(args._child)
        print(json.dumps(measure(**spec)))
        return 0

    if args.smoke:
        rows = [measure("chefworld-4x3", e, 10, args.rejuvenation, args.robot_model, 1, True)
                for e in (1, 3)]
    else:
        rows = []
        env = dict(os.environ, OMP_NUM_THREADS=str(args.threads),
                   MKL_NUM_THREADS=str(args.threads))
        # rounds of every (game, E) in turn, so that drifting load hits all alike
        for rep in range(args.repeats):
            for game in args.games:
                for e in args.episodes:
                    spec = {"game": game, "episodes": e,
                            "steps": _steps_for(e, args.steps, args.big_steps),
                            "rejuvenation": args.rejuvenation, "robot_model": args.robot_model,
                            "threads": args.threads, "split": args.split}
                    r = subprocess.run([sys.executable, os.path.abspath(__file__),
                                        "--_child", json.dumps(spec)],
                                       env=env, capture_output=True, text=True, check=False)
                    if r.returncode != 0:
                        sys.stderr.write(r.stderr)
                        return r.returncode
                    rows.append(dict(json.loads(r.stdout.strip().splitlines()[-1]), rep=rep))
                    if args.repeats == 1:
                        _print_row(rows, rows[-1])
        if args.repeats > 1:
            _print_summary(rows)
    if args.smoke:
        for row in rows:
            _print_row(rows, row)
    load = os.getloadavg()
    print(f"threads {args.threads}; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        with open(args.json, "a") as fh:
            for row in rows:
                fh.write(json.dumps(dict(row, load=load[0])) + "\n")
    return 0


def _mean_se(xs: list[float]) -> str:
    m = sum(xs) / len(xs)
    se = (sum((x - m) ** 2 for x in xs) / (len(xs) - 1) / len(xs)) ** 0.5
    return f"{m:7.3f} ± {se:5.3f}"


def _print_summary(rows) -> None:
    """Mean ± s.e. over the repeats of each (game, E): CPU ms per episode-step, the ratio to
    the 1-episode cost of the same round (paired), and the loop without the move."""
    for game in dict.fromkeys(r["game"] for r in rows):
        g = [r for r in rows if r["game"] == game]
        n = len({r["rep"] for r in g})
        print(f"{game} (tracker {g[0]['rejuvenation']}, robot model {g[0]['robot_model']}); "
              f"CPU ms per episode-step, mean ± s.e. over {n} runs; ratio to E = 1 of the "
              f"same round")
        for e in dict.fromkeys(r["episodes"] for r in g):
            at = [r for r in g if r["episodes"] == e]
            line = f"  E={e:5d} T={at[0]['steps']:3d}  cpu {_mean_se([r['cpu_ms'] for r in at])}"
            base = {r["rep"]: r for r in g if r["episodes"] == 1}
            if base:
                line += "  ratio " + _mean_se([r["cpu_ms"] / base[r["rep"]]["cpu_ms"]
                                              for r in at if r["rep"] in base])
            if "nomove_cpu_ms" in at[0]:
                line += "  no-move " + _mean_se([r["nomove_cpu_ms"] for r in at])
            line += f"  peak {max(r['peak_mib'] for r in at):7.1f} MiB"
            print(line, flush=True)


def _print_row(rows, row) -> None:
    base = next((r for r in rows if r["game"] == row["game"] and r["episodes"] == 1), None)
    ratio = (f"{row['wall_ms'] / base['wall_ms']:5.2f} {row['cpu_ms'] / base['cpu_ms']:5.2f}"
             if base else "    -     -")
    extra = ""
    if "nomove_wall_ms" in row:
        extra = f"  no-move {row['nomove_wall_ms']:.3f}/{row['nomove_cpu_ms']:.3f}"
    if rows.index(row) == 0 or rows[rows.index(row) - 1]["game"] != row["game"]:
        print(f"{row['game']} (tracker {row['rejuvenation']}, robot model "
              f"{row['robot_model']}); ms per episode-step wall/cpu, ratio to E = 1 wall/cpu; "
              f"final policy: cpu ms per episode")
    print(f"  E={row['episodes']:5d} T={row['steps']:3d}  {row['wall_ms']:8.3f} "
          f"{row['cpu_ms']:8.3f}  ratio {ratio}  policy {row['policy_cpu_ms']:.2f} ms/ep  "
          f"peak {row['peak_mib']:7.1f} MiB{extra}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
