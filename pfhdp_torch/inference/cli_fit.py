"""``pfhdp fit``: fit any subset of the human model's parameters (and θ̂) to trace files.

    pfhdp fit TRACES... (--model MODEL | --models DIR)
              --params beta,robot.soft_rationality,reward.step_cost,...
              [--method map|grid|svi|nuts] [--per-person P...] [--tracker exact]
              [--tracker-seeds K] [--theta-known] [--depth D] --out DIR

Priors come from the model file's ``[fit.priors]`` or the defaults (docs/fitting.md).
``--params beta`` (without ``--tracker``) is ``pfhdp fit-beta``: the same fit, the same
``fit.json`` and ``fitted-model.toml``. Writes ``DIR/fit.json`` (``params``:
{name: {mode, mean, lo, hi, sd}}, 90 % intervals; ``correlation``: names and matrix of the
unconstrained coordinates; ``tracker_mc``: the tracker's Monte-Carlo error over
``--tracker-seeds`` seeds; θ̂ per trace; diagnostics) and ``DIR/fitted-model.toml`` (every
fitted value) atomically, with ``simulate``'s guarantees: outputs checked before any work,
an earlier fit's files in ``DIR`` replaced as a set.
"""

from __future__ import annotations

import argparse

__all__ = ["LOO_DRAWS", "add_parser", "run"]

#: posterior draws at which ``pfhdp fit --loo`` evaluates the pointwise log-likelihood
LOO_DRAWS = 200


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``fit`` on the ``pfhdp`` subcommand parser."""
    from .cli import add_data_options, add_method_options, add_output_options, add_tracker_option
    from .methods import METHODS

    p = subparsers.add_parser(
        "fit", help="fit any subset of the human model's parameters (and θ̂) to traces",
        description="Fit the listed parameters (beta, robot.soft_rationality, "
                    "reward.<feature>) by MAP + Laplace, an exact grid (one or two "
                    "parameters), SVI or NUTS; priors from the model file's [fit.priors] "
                    "(docs/fitting.md).")
    add_data_options(p)
    p.add_argument("--params", required=True, type=_names,
                   help="comma-separated parameters: beta, robot.soft_rationality, "
                        "reward.<feature> (e.g. reward.step_cost)")
    p.add_argument("--method", choices=METHODS, default="map")
    p.add_argument("--per-person", nargs="+", default=[], metavar="P", action="extend",
                   type=_names,
                   help="listed parameters with one value per person (hierarchical prior)")
    add_tracker_option(p)
    p.add_argument("--theta-known", action="store_true",
                   help="use the traces' recorded θ̂ instead of inferring it")
    add_method_options(p)
    add_output_options(p)
    p.set_defaults(func=run)
    return p


def _method_options(args, method: str) -> dict:
    if method == "grid":
        return {"size": args.grid_size}
    if method == "svi":
        return {"num_steps": args.steps or 1000, "lr": args.lr or 0.05}
    if method == "nuts":
        return {"num_warmup": args.num_warmup, "num_samples": args.num_samples,
                "num_chains": args.num_chains}
    return {}


def run(args) -> int:
    """Run ``pfhdp fit`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from ..errors import FitError
    from .fit_params import _names as check_names

    names = check_names(args.params)
    from .params import canonical_name

    per_person = [canonical_name(n) for group in args.per_person
                  for n in (group if isinstance(group, list) else [group])]
    unknown = [n for n in per_person if n not in names]
    if unknown:
        raise FitError(f"--per-person {', '.join(unknown)}: not among --params "
                       f"{','.join(names)}")
    other = [n for n in per_person if n != "beta"]
    if other:
        raise FitError(f"--per-person {', '.join(other)}: the model's likelihood takes one "
                       "value per trace for beta only")
    if names == ("beta",):  # exactly ``pfhdp fit-beta``
        from .cli import run as run_fit_beta

        beta_args = argparse.Namespace(**vars(args))
        beta_args.per_person = bool(per_person)
        beta_args.share_beta = False
        beta_args.prior_loc = beta_args.prior_scale = beta_args.num_particles = None
        return run_fit_beta(beta_args)
    if args.plot:
        raise FitError(f"--plot is available for --params beta alone (pfhdp fit-beta); "
                       f"this fit has {len(names)} parameters")
    if args.method == "grid" and (len(names) > 2 or per_person):
        raise FitError("--method grid fits one or two shared parameters; use map, svi or nuts "
                       f"for {','.join(names)}" + (" per person" if per_person else ""))
    return _run_params(args, names, tuple(per_person))


def _run_params(args, names, per_person) -> int:
    from ..outputs import write_outputs
    from ..threads import configure_threads
    from .cli import FIT_FILES, fit_outputs, fit_progress, prepare_fit, report_written
    from .fit_params import fit_params

    run = prepare_fit(args, "fit")
    run.refuse_outputs(["fit.json", *run.model_files(), *(["loo.nc"] if args.loo else [])])
    configure_threads(args.threads, numbers_per_step=float(run.traces.num_moves))
    with fit_progress(args, f"fit {args.method}", run.place) as progress:
        result = fit_params(run.traces, run.cfg, names, method=args.method,
                            per_person=per_person,
                            tracker=None if args.tracker == "file" else args.tracker,
                            tracker_seeds=args.tracker_seeds, theta_known=args.theta_known,
                            seed=args.seed, progress=progress,
                            **_method_options(args, args.method))
    outputs, extra, summary = fit_outputs(run, args, result)
    if args.loo:
        from functools import partial
        from pathlib import Path

        from .compare import write_loo

        # the draws of every fitted parameter, one table per draw (fewer than a β fit's
        # 500: each draw re-solves Q* and the planner)
        outputs["loo.nc"] = partial(write_loo, result=result, model=run.traces,
                                    label=Path(args.out).name, max_draws=LOO_DRAWS)
    paths = write_outputs(run.out, outputs, extra=extra, replaces=FIT_FILES)
    what = run.cfg.name if not run.many else f"{len(run.configs)} games"
    vals = "; ".join(f"{n} = {p['mode']:.4g} (90% interval {p['lo']:.4g} – {p['hi']:.4g})"
                     for n, p in result.params.items())
    print(f"{what}: {vals} ({args.method}) from {len(run.traces)} traces, "
          f"{run.traces.num_moves} steps in {result.seconds:.1f} s")
    report_written(run, args, paths, summary["notes"])
    return 0
