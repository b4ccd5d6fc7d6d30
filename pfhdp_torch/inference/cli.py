"""``pfhdp fit-beta``: fit the human's rationality β (and θ̂) to trace files.

    pfhdp fit-beta TRACES... (--model MODEL | --models DIR) [--method map|svi|grid|nuts]
                   [--theta-known] [--per-person] [--share-beta] [--depth D]
                   [--robot-model soft|argmax] [--loo] --out DIR

With ``--models DIR`` each trace's ``model`` names its game, looked up as
``DIR/NAME.toml`` then in ``models/``: one β (or one per person) across all games
(docs/datasets.md). ``--loo`` also writes ``DIR/loo.nc``, the pointwise log-likelihood
per trace at the posterior draws, for ``pfhdp compare``.

Writes ``DIR/fit.json`` (``beta``, ``beta_mean``, ``beta_lo``/``beta_hi`` — the 90%
interval —, ``theta_posterior`` per trace, diagnostics), ``DIR/posterior.png`` and
``DIR/fitted-model.toml`` (the model file with the fitted β, runnable by
``pfhdp simulate``) atomically; ``--save-model NAME`` also writes ``models/NAME.toml``.
``--method nuts`` runs Pyro's NUTS (``--num-chains`` chains of ``--num-warmup`` +
``--num-samples`` steps); ``fit.json`` then has R̂ and the bulk/tail ESS in its
diagnostics. When every recorded action is optimal the fit warns on stderr and says so
in ``fit.json`` (``all_optimal``, ``notes``).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from functools import partial
from pathlib import Path

from .._argtypes import finite_float as _float
from .._argtypes import positive_float as _positive_float
from .._argtypes import positive_int as _positive_int

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``fit-beta`` on the ``pfhdp`` subcommand parser."""
    from .fit import METHODS

    p = subparsers.add_parser(
        "fit-beta", help="fit the human's rationality β (and θ̂) to recorded traces",
        description="Fit β (and θ̂) to trace files (docs/traces.md) by MAP, SVI, an exact "
                    "grid posterior over log β, or NUTS; traces of many games with --models "
                    "(docs/datasets.md).")
    p.add_argument("traces", nargs="+",
                   help="trace file(s) (.jsonl or .csv, schema in docs/traces.md)")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--model",
                       help="model file (.toml) or name in models/: the game and the human "
                            "model of every trace")
    where.add_argument("--models", metavar="DIR",
                       help="folder of model files: each trace's `model` names its game "
                            "(DIR/NAME.toml, then models/NAME)")
    p.add_argument("--depth", type=_nonneg_int, default=None,
                   help="the human's depth d for every game (default: the model files')")
    p.add_argument("--robot-model", choices=("soft", "argmax"), default=None,
                   help="the human's model of the robot in her planning (default: the model "
                        "files' [human] robot_model)")
    p.add_argument("--loo", action="store_true",
                   help="also write DIR/loo.nc (pointwise log-likelihood per trace at the "
                        "posterior draws) for pfhdp compare")
    p.add_argument("--method", choices=METHODS, default="map")
    p.add_argument("--theta-known", action="store_true",
                   help="use the traces' recorded θ̂ instead of inferring it")
    p.add_argument("--per-person", action="store_true",
                   help="one β per person (hierarchical prior; map or svi)")
    p.add_argument("--share-beta", action="store_true",
                   help="the robot's model of the human has the human's β (β_R = β)")
    p.add_argument("--prior-loc", type=_float, default=0.0,
                   help="μ₀ of the LogNormal(μ₀, σ₀) prior of β (default 0)")
    p.add_argument("--prior-scale", type=_positive_float, default=1.0,
                   help="σ₀ of the LogNormal prior of β (default 1)")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help="optimisation steps (default 100 for map, 400 for svi)")
    p.add_argument("--lr", type=_positive_float, default=None,
                   help="Adam learning rate (default 0.1 for map, 0.05 for svi)")
    p.add_argument("--num-particles", type=_positive_int, default=None,
                   help="particles of the fit's tracker (default: the traces' N_b)")
    p.add_argument("--grid-size", type=_positive_int, default=None)
    p.add_argument("--num-warmup", type=_positive_int, default=500,
                   help="NUTS warm-up steps per chain (default 500)")
    p.add_argument("--num-samples", type=_positive_int, default=500,
                   help="NUTS draws kept per chain (default 500)")
    p.add_argument("--num-chains", type=_positive_int, default=4,
                   help="NUTS chains, run one after the other (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--save-model", metavar="NAME", default=None,
                   help="also write the fitted model to models/NAME.toml")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)
    from .compare import add_parser as add_compare

    add_compare(subparsers)  # ``pfhdp compare FIT_DIR...`` (PSIS-LOO over traces)
    return p


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer ≥ 0, got {text!r}")
    return v


def run(args) -> int:
    """Run ``pfhdp fit-beta`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from tqdm import tqdm

    from ..errors import ModelFileError, RationalityUnidentifiedWarning
    from ..simulate import write_json, write_run
    from .datasets import load_dataset
    from .fit import build_beta_model, fit_beta

    if args.method == "grid" and args.per_person:
        raise ValueError("--method grid fits one β for all traces; it cannot be combined "
                         "with --per-person")
    if args.save_model is not None and (not args.save_model or "/" in args.save_model
                                        or args.save_model.startswith(".")):
        raise ModelFileError(f"--save-model takes a plain model name, got {args.save_model!r}")
    data = load_dataset(args.traces, model=args.model, models_dir=args.models)
    traces, configs = data.traces, data.configs
    for c in configs.values():  # one human model for every game
        if args.depth is not None:
            c.human.depth = args.depth
        if args.robot_model is not None:
            c.human.robot_model = args.robot_model
    many = len(configs) > 1
    if many and args.save_model is not None:
        raise ValueError("--save-model writes one model file; these traces span "
                         f"{len(configs)} games (the fitted models are OUT/fitted-model-NAME.toml)")
    cfg = next(iter(configs.values())) if not many else configs
    lr = args.lr or (0.1 if args.method == "map" else 0.05)
    with tqdm(total=1, desc=f"fit-beta {args.method}", unit="step", file=sys.stderr,
              disable=args.no_progress or None, leave=False) as bar:

        def progress(i, total, loss):
            if bar.total != total:
                bar.reset(total=total)
            bar.update(i - bar.n)
            if loss is not None:
                bar.set_postfix(loss=f"{loss:.4g}", refresh=False)

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RationalityUnidentifiedWarning)
            model = build_beta_model(traces, cfg, theta_known=args.theta_known,
                                     per_person=args.per_person, share_beta=args.share_beta,
                                     prior_loc=args.prior_loc, prior_scale=args.prior_scale,
                                     num_particles=args.num_particles, seed=args.seed)
            result = fit_beta(traces, cfg, method=args.method, theta_known=args.theta_known,
                              per_person=args.per_person, share_beta=args.share_beta,
                              prior_loc=args.prior_loc, prior_scale=args.prior_scale,
                              num_steps=args.steps, lr=lr, num_particles=args.num_particles,
                              grid_size=args.grid_size, seed=args.seed, progress=progress,
                              num_warmup=args.num_warmup, num_samples=args.num_samples,
                              num_chains=args.num_chains, model=model)
    for w in caught:  # after the progress bar is gone: every warning reaches stderr
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    summary = result.summary()
    files = [str(t) for t in args.traces]
    summary.update({"traces": files[0] if len(files) == 1 else files,
                    "model_file": (str(cfg.path or cfg.name) if not many else
                                   {k: str(c.path or c.name) for k, c in configs.items()})})
    outputs = {"fit.json": partial(write_json, obj=summary),
               "posterior.png": lambda p: result.plot(p)}
    for key, c in configs.items():
        name = args.save_model or f"{c.name}-fit"
        toml = result.to_model_config(c, name=name).to_toml()
        where = f"fitted-model-{key}.toml" if many else "fitted-model.toml"
        outputs[where] = partial(lambda p, text: p.write_text(text), text=toml)
    if args.loo:
        from .compare import write_loo

        label = Path(args.out).name
        outputs["loo.nc"] = partial(write_loo, result=result, model=model, label=label)
    paths = write_run(args.out, outputs)
    if args.save_model:
        saved = result.save_model(name=args.save_model, cfg=cfg)
    what = cfg.name if not many else f"{len(configs)} games"
    print(f"{what}: β = {result.beta:.4g} (90% interval {result.beta_lo:.4g} – "
          f"{result.beta_hi:.4g}, {args.method}) from {len(traces)} traces, "
          f"{traces.num_moves} steps in {result.seconds:.1f} s")
    for note in result.notes:
        print(f"note: {note}")
    fitted_where = (paths["fitted-model.toml"] if not many
                    else Path(args.out) / "fitted-model-*.toml")
    print(f"wrote {paths['fit.json']}, {fitted_where}")
    if args.loo:
        print(f"pointwise log-likelihood: {paths['loo.nc']} (pfhdp compare)")
    print(f"plot: {paths['posterior.png']}")
    if args.save_model:
        print(f"model: {saved} (pfhdp simulate {args.save_model} …)")
    return 0
