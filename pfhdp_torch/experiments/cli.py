"""``pfhdp reproduce``: re-run the paper's experiments and draw its figures;
``pfhdp sweep``: a grid over model-file keys, models, algorithms and seeds (docs/sweeps.md).

    pfhdp reproduce [--figure 2a|2b|3a|3b|4a|4b|all] [--seeds 10] [--smoke] --out DIR
    pfhdp sweep SPEC.toml --out DIR [--executor local|ray] [--address ADDR]

Writes ``DIR/<figure>/{metrics.csv, summary.json, manifest.json, figure.png}``, the unit
files under ``DIR/units/`` and the claims table ``DIR/claims.md``. A run that was stopped
resumes where it stopped when started again with the same arguments (finished unit
files are checked before they are reused). Torch runs single-threaded (byte-identical
results); ``--force`` skips the memory/time guard. Both run their units here
(``--executor local``, the default) or as Ray tasks (``--executor ray``: a local Ray
runtime on this machine's cores, ``--workers N`` of them, or the cluster at ``--address``),
with the same files either way.
"""

from __future__ import annotations

import argparse
import sys

from .._argtypes import add_device_option, cpus_arg
from .._argtypes import positive_float as _positive_float
from .._argtypes import positive_int as _positive_int

__all__ = ["add_parser", "run", "run_sweep"]


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """``--out``, ``--no-progress``, ``--force`` and where the units run."""
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimated memory or time is above the limit")
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where the units run: here, one at a time (default), or as Ray "
                        "tasks (needs pip install 'pfhdp-torch[ray]')")
    p.add_argument("--address", default=None,
                   help="with --executor ray: a Ray cluster's address (HOST:PORT, "
                        "ray://HOST:PORT or auto); default: start a local Ray runtime")
    p.add_argument("--workers", type=cpus_arg("--workers"), default=None,
                   help="with --executor ray and no --address: CPUs of the local Ray "
                        "runtime (default: this machine's cores)")
    p.add_argument("--task-cpus", type=_positive_float, default=None,
                   help="with --executor ray: CPUs reserved per unit (default 1, or the "
                        "sweep spec's [resources] num_cpus)")
    add_device_option(p)


def _executor(args, resources: dict | None = None):
    from .executors import make_executor

    resources = dict(resources or {})
    if args.task_cpus is not None:
        if args.executor != "ray":
            raise ValueError("--task-cpus needs --executor ray")
        resources["num_cpus"] = args.task_cpus
    if args.device is not None and args.device.type != "cpu":
        if args.executor != "local":
            raise ValueError(f"--device {args.device} needs --executor local (Ray tasks "
                             "compute on their workers' CPUs)")
        from .runner import LocalExecutor

        return LocalExecutor(device=args.device)
    return make_executor(args.executor, address=args.address, workers=args.workers,
                         resources=resources)


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``reproduce`` on the ``pfhdp`` subcommand parser."""
    from .figures import FIGURE_NAMES

    p = subparsers.add_parser(
        "reproduce", help="re-run the paper's experiments (Figs. 2–4) and draw them",
        description="Run the paper's protocol for the chosen figures (resumable) and write "
                    "metrics, manifests, figures and the claims table under --out.")
    p.add_argument("--figure", action="append", choices=[*FIGURE_NAMES, "all"],
                   help="a figure to reproduce (repeatable; default: all)")
    p.add_argument("--seeds", type=_positive_int, default=None,
                   help="number of seeds 0 … N−1 (default 10, or 2 with --smoke)")
    p.add_argument("--smoke", action="store_true",
                   help="tiny sizes (2 seeds, a few steps, two scales) to check the pipeline")
    _add_run_options(p)
    p.set_defaults(func=run)

    s = subparsers.add_parser(
        "sweep", help="run a grid of models, algorithms and model-file keys (SPEC.toml)",
        description="Run (or resume) every unit of a sweep spec (docs/sweeps.md) and write "
                    "steps.csv, summary.csv, summary.png and manifest.json under --out.")
    s.add_argument("spec", help="the sweep spec (.toml)")
    _add_run_options(s)
    s.set_defaults(func=run_sweep)
    return p


def run(args) -> int:
    from ..outputs import check_output_dir
    from ..resources import check_limits
    from .runner import estimate_reproduce, refuse_smoke_over_full_run, reproduce

    seeds = args.seeds if args.seeds is not None else (2 if args.smoke else 10)
    out = check_output_dir(args.out, "--out")
    figs = args.figure or ["all"]
    if args.smoke:  # a smoke run never replaces a full run's figures
        refuse_smoke_over_full_run(out)
    executor = _executor(args)
    check_limits(estimate_reproduce(figs, seeds=seeds, smoke=args.smoke, force=args.force),
                 force=args.force,
                 where="pfhdp reproduce")
    runs = reproduce(figs, out=args.out, seeds=seeds, smoke=args.smoke,
                     progress=not args.no_progress, executor=executor)
    for name, r in runs.items():
        total = sum(v for v in r.unit_seconds.values() if v is not None)
        print(f"Fig. {name}: {len(r.computed)} units run, {len(r.reused)} reused, "
              f"{r.seconds:.1f} s this run ({total:.1f} s of unit compute in all) → {r.png}")
    print(f"claims: {args.out}/claims.md", file=sys.stdout)
    return 0


def run_sweep(args) -> int:
    from ..outputs import check_output_dir
    from ..resources import check_limits
    from .sweep import estimate_sweep, load_sweep, print_summary, sweep

    spec = load_sweep(args.spec, force=args.force)
    check_output_dir(args.out, "--out")
    executor = _executor(args, spec.resources if args.executor == "ray" else None)
    check_limits(estimate_sweep(spec, force=args.force), force=args.force,
                 where="pfhdp sweep")
    r = sweep(spec, out=args.out, executor=executor, progress=not args.no_progress)
    print(f"sweep {spec.name}: {len(r.computed)} units run, {len(r.reused)} reused, "
          f"{r.seconds:.1f} s this run")
    print_summary(r)
    print(f"wrote {r.files['steps.csv']}, {r.files['summary.csv']}, "
          f"{r.files['manifest.json']}")
    print(f"plot: {r.files['summary.png']}")
    return 0
