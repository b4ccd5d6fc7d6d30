"""``pfhdp reproduce``: re-run the paper's experiments and draw its figures.

    pfhdp reproduce [--figure 2a|2b|3a|3b|4a|4b|all] [--seeds 10] [--smoke] --out DIR

Writes ``DIR/<figure>/{metrics.csv, summary.json, manifest.json, figure.png}``, the unit
files under ``DIR/units/`` and the claims table ``DIR/claims.md``. A run that was stopped
resumes where it stopped when started again with the same arguments (finished unit
files are checked before they are reused). Torch runs single-threaded (byte-identical
results); ``--force`` skips the memory/time guard.
"""

from __future__ import annotations

import argparse
import sys

from .._argtypes import positive_int as _positive_int

__all__ = ["add_parser", "run"]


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
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.add_argument("--force", action="store_true",
                   help="run even when the estimated memory or time is above the limit")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ..outputs import check_output_dir
    from ..resources import check_limits
    from .runner import estimate_reproduce, reproduce

    seeds = args.seeds if args.seeds is not None else (2 if args.smoke else 10)
    check_output_dir(args.out, "--out")
    figs = args.figure or ["all"]
    check_limits(estimate_reproduce(figs, seeds=seeds, smoke=args.smoke), force=args.force,
                 where="pfhdp reproduce")
    runs = reproduce(figs, out=args.out, seeds=seeds, smoke=args.smoke,
                     progress=not args.no_progress)
    for name, r in runs.items():
        total = sum(v for v in r.unit_seconds.values() if v is not None)
        print(f"Fig. {name}: {len(r.computed)} units run, {len(r.reused)} reused, "
              f"{r.seconds:.1f} s this run ({total:.1f} s of unit compute in all) → {r.png}")
    print(f"claims: {args.out}/claims.md", file=sys.stdout)
    return 0
