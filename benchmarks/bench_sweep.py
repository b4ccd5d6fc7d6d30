"""Wall time of one sweep on the local executor and on a local Ray runtime of 1 and 2
workers, and a check that all three wrote the same result files.

Each configuration runs the same spec into a fresh folder (``pfhdp sweep``'s library call,
torch on one thread per unit). Printed per configuration: the whole call's wall time, the
Ray runtime's start-up within it, the time spent running units (wall minus start-up),
the sum of the units' own compute times, and the speed-up of the units' wall time over
the local executor. On a shared machine, load from other jobs slows the workers: the
load average is printed before and after.

    python benchmarks/bench_sweep.py [--spec benchmarks/sweep_bench.toml] [--rounds 1]
    python benchmarks/bench_sweep.py --smoke     # a tiny spec, to check that it runs
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from pfhdp_torch.experiments.executors import RayExecutor
from pfhdp_torch.experiments.runner import LocalExecutor
from pfhdp_torch.experiments.sweep import load_sweep, parse_sweep, sweep

HERE = Path(__file__).resolve().parent
SMOKE = {"name": "smoke", "seeds": 2, "steps": 4,
         "grid": {"model": ["chefworld-4x3"], "algo": ["oracle"], "human.beta": [1.0, 5.0]}}


def _results(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.name.endswith(("timings.json", ".time.json"))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", default=str(HERE / "sweep_bench.toml"))
    p.add_argument("--rounds", type=int, default=1, help="repetitions of each configuration")
    p.add_argument("--smoke", action="store_true", help="a tiny spec, to check that it runs")
    args = p.parse_args(argv)
    spec = parse_sweep(SMOKE) if args.smoke else load_sweep(args.spec)
    configs = {"local": LocalExecutor, "ray, 1 worker": lambda: RayExecutor(workers=1),
               "ray, 2 workers": lambda: RayExecutor(workers=2)}
    print(f"sweep {spec.name}: {len(spec.cells)} units × {len(spec.seeds)} seeds; "
          f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'executor':<16} {'wall s':>8} {'start s':>8} {'units s':>8} "
          f"{'Σ unit wall s':>14} {'Σ unit CPU s':>13} {'speed-up':>9}")
    reference, base = None, None
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        for r in range(args.rounds):
            for name, make in configs.items():
                out = Path(tmp) / f"{r}-{name.replace(' ', '').replace(',', '-')}"
                t0 = time.perf_counter()
                sweep(spec, out=out, executor=make(), progress=False)
                wall = time.perf_counter() - t0
                timings = json.loads((out / "timings.json").read_text())
                start = timings.get("executor_start_seconds", 0.0)
                compute = sum(v for v in timings["units"].values() if v is not None)
                cpu = sum(v for v in timings["units_cpu"].values() if v is not None)
                units = wall - start
                base = units if name == "local" else base
                files = _results(out)
                reference = files if reference is None else reference
                same = "same files" if files == reference else "FILES DIFFER"
                print(f"{name:<16} {wall:8.1f} {start:8.1f} {units:8.1f} {compute:14.1f} "
                      f"{cpu:13.1f} {base / units:8.2f}×  {same}", flush=True)
                if files != reference:
                    return 1
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
