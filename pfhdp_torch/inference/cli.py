"""``pfhdp fit-beta``: fit the human's rationality β (and θ̂) to trace files.

    pfhdp fit-beta TRACES... (--model MODEL | --models DIR) [--method map|svi|grid|nuts]
                   [--theta-known] [--per-person] [--share-beta] [--depth D]
                   [--robot-model soft|argmax] [--loo] [--plot] --out DIR

With ``--models DIR`` each trace's ``model`` names its game, looked up as
``DIR/NAME.toml`` then in ``models/``: one β (or one per person) across all games
(docs/datasets.md). ``--loo`` also writes ``DIR/loo.nc``, the pointwise log-likelihood
per trace at the posterior draws, for ``pfhdp compare``.

Writes ``DIR/fit.json`` (``beta``, ``beta_mean``, ``beta_lo``/``beta_hi`` — the 90%
interval —, ``theta_posterior`` per trace, diagnostics) and ``DIR/fitted-model.toml``
(the model file with the fitted β, runnable by ``pfhdp simulate``) atomically, with
``--plot`` also ``DIR/posterior.png`` (the figure is opt-in: every number in it is in
``fit.json``, and drawing it costs more than the fit on the exact path);
``--save-model NAME`` also writes ``models/NAME.toml`` (never over a shipped model or an
existing file), staged with the other outputs. A fit replaces the files of an earlier
fit in ``DIR`` as a set (:data:`FIT_FILES`): its ``loo.nc``, ``posterior.png`` or
``fitted-model-*.toml`` are removed when this fit does not write them, so ``pfhdp compare``
never ranks a folder by an older fit.
``--method nuts`` runs Pyro's NUTS (``--num-chains`` chains of ``--num-warmup`` +
``--num-samples`` steps); ``fit.json`` then has R̂ and the bulk/tail ESS in its
diagnostics. When every recorded action is optimal the fit warns on stderr and says so
in ``fit.json`` (``all_optimal``, ``notes``).
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from functools import partial
from pathlib import Path

from .._argtypes import add_device_option, add_run_options, bounded_float, seed_int
from .._argtypes import positive_int as _positive_int
from .._numerics import MAX_RATIONALITY

#: fewest grid points of --method grid (the second, refined grid needs a few points per
#: posterior sd: with 2 the "posterior" is two points and its mean is meaningless)
MIN_GRID_SIZE = 21
_LOG_MAX_BETA = math.log(MAX_RATIONALITY)
#: the files of one fit in its --out folder: a new fit replaces them as a set (an earlier
#: fit's loo.nc, posterior.png or fitted-model-*.toml that it does not write are removed)
FIT_FILES = ("fit.json", "posterior.png", "fitted-model.toml", "fitted-model-*.toml",
             "loo.nc")


def _grid_size(text: str) -> int:
    v = _positive_int(text)
    if v < MIN_GRID_SIZE:
        raise argparse.ArgumentTypeError(
            f"--grid-size needs at least {MIN_GRID_SIZE} points, got {text!r}")
    return v

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``fit-beta`` on the ``pfhdp`` subcommand parser."""
    from .fit import METHODS, MIN_NUTS_SAMPLES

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
    p.add_argument("--prior-loc", type=bounded_float(
                       -_LOG_MAX_BETA, _LOG_MAX_BETA,
                       why=f" (log β; β ≤ {MAX_RATIONALITY:g})"), default=0.0,
                   help="μ₀ of the LogNormal(μ₀, σ₀) prior of β (default 0)")
    p.add_argument("--prior-scale", type=bounded_float(0, 10, open_lo=True,
                                                       why=" (sd of log β)"), default=1.0,
                   help="σ₀ of the LogNormal prior of β (default 1)")
    p.add_argument("--steps", type=_positive_int, default=None,
                   help="optimisation steps (default 100 for map, 400 for svi)")
    p.add_argument("--lr", type=bounded_float(0, 1, open_lo=True,
                                              why=" (Adam's step on log β)"), default=None,
                   help="Adam learning rate (default 0.1 for map, 0.05 for svi)")
    p.add_argument("--num-particles", type=_positive_int, default=None,
                   help="particles of the fit's tracker (default: the traces' N_b)")
    p.add_argument("--tracker", choices=("file", "exact"), default="file",
                   help="the human's tracker in the fit: 'file' (default) the model file's "
                        "[tracker] (rejuvenation, kappa, particles, prior), 'exact' b_H = b_R "
                        "exactly (an atom at the game's prior)")
    p.add_argument("--grid-size", type=_grid_size, default=None,
                   help=f"grid points (≥ {MIN_GRID_SIZE}; default 201, 41 with --share-beta)")
    p.add_argument("--num-warmup", type=_positive_int, default=500,
                   help="NUTS warm-up steps per chain (default 500)")
    p.add_argument("--num-samples", type=_nuts_samples, default=500,
                   help=f"NUTS draws kept per chain (≥ {MIN_NUTS_SAMPLES}; default 500)")
    p.add_argument("--num-chains", type=_positive_int, default=4,
                   help="NUTS chains, run one after the other (default 4)")
    p.add_argument("--seed", type=seed_int, default=0,
                   help="seeds the fit's tracker, draws and chains (a 64-bit integer)")
    p.add_argument("--save-model", metavar="NAME", default=None,
                   help="also write the fitted model to models/NAME.toml (not the name of a "
                        "shipped model, not over an existing file)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--plot", action="store_true",
                   help="also write DIR/posterior.png (the posterior of β and of θ̂ per "
                        "trace; loads matplotlib, which costs about as much as a fit of a "
                        "large dataset)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_run_options(p)
    add_device_option(p)
    p.set_defaults(func=run)
    from .compare import add_parser as add_compare

    add_compare(subparsers)  # ``pfhdp compare FIT_DIR...`` (PSIS-LOO over traces)
    return p


def _nuts_samples(text: str) -> int:
    from .fit import MIN_NUTS_SAMPLES

    v = _positive_int(text)
    if v < MIN_NUTS_SAMPLES:
        raise argparse.ArgumentTypeError(
            f"NUTS needs at least {MIN_NUTS_SAMPLES} draws per chain for R̂ and the ESS, "
            f"got {text!r}")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer ≥ 0, got {text!r}")
    return v


def _check_save_model(name: str | None):
    """The path of ``--save-model NAME`` (``./models/NAME.toml``), refused when it would
    shadow a shipped model or overwrite a file."""
    from pathlib import Path

    from ..config import is_shipped_model
    from ..errors import ModelFileError
    from ..outputs import check_output_file

    if name is None:
        return None
    if not name or "/" in name or "\\" in name or name.startswith(".") or name.endswith(".toml"):
        raise ModelFileError(f"--save-model takes a plain model name, got {name!r}")
    if is_shipped_model(name):
        raise ModelFileError(
            f"--save-model {name!r} is the name of a shipped model: models/{name}.toml in "
            "this folder would shadow it for every later run here; choose another name")
    path = Path.cwd() / "models" / f"{name}.toml"
    if path.exists():
        raise ModelFileError(f"--save-model {name!r}: {path} already exists; choose another "
                             "name or remove that file")
    return check_output_file(path, "--save-model")


def _guard(args, cfg, traces) -> float:
    """Refuse fits above the memory/time limits (unless --force); numbers per step.

    ``cfg`` is the model file, or ``{game key: model file}`` for traces of several games
    (the estimate then adds the games' times and takes the largest game's memory)."""
    from ..resources import Estimate, check_limits, estimate_fit

    cfgs = cfg if isinstance(cfg, dict) else None

    def recorded(section, key):
        vals = [getattr(t, section).get(key) for t in traces]
        vals = [v for v in vals if v is not None]
        return max(vals) if vals else None

    if args.method == "grid":
        passes = 2 * (args.grid_size or (41 if args.share_beta else 201))
    elif args.method == "nuts":  # each step takes several leapfrog gradients; count one
        passes = args.num_chains * (args.num_warmup + args.num_samples)
    elif args.method == "map" and args.share_beta and not getattr(args, "per_person", False):
        passes = 8  # the Newton–secant search on log β: a few passes through the tracker
    else:
        passes = args.steps or {"map": 100, "svi": 400}.get(args.method, 500)
    rec_depth, rec_n = recorded("robot", "depth"), recorded("tracker", "num_particles")
    keys = list(traces.game_keys)
    total = Estimate()
    for key, game in traces.games.items():
        c = cfgs[key] if cfgs is not None else cfg
        label_d = ("robot.depth (trace metadata)" if rec_depth is not None
                   else "depth (model file)")
        depth_r = c.robot_depth if rec_depth is None else int(rec_depth)
        if args.num_particles is not None:
            n, label_n = args.num_particles, "--num-particles"
        elif rec_n is not None:
            n, label_n = rec_n, "tracker.num_particles (trace metadata)"
        else:
            n, label_n = c.tracker.num_particles, "num_particles (model file)"
        idx = [i for i, k in enumerate(keys) if k == key]
        steps = max(traces[i].num_steps for i in idx)
        est = estimate_fit(game, depth_h=c.human.depth, depth_r=depth_r, num_particles=int(n),
                           traces=len(idx), steps=steps, passes=passes,
                           keep_graph=args.method != "grid",
                           label={"depth": label_d, "num_particles": label_n})
        total.merge(est, sequential=False)  # the games are fitted together
    check_limits(total, force=args.force, where=f"pfhdp fit-beta ({args.method})")
    return total.numbers_per_step


def run(args) -> int:
    """Run ``pfhdp fit-beta`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from tqdm import tqdm

    from ..errors import PlanningError, RationalityUnidentifiedWarning
    from ..outputs import check_output_dir, refuse_clobber, stale_outputs, write_outputs
    from ..threads import configure_threads
    from .datasets import load_dataset
    from .exact import build_exact_model, exact_path_applies
    from .fit import build_beta_model, fit_beta

    if args.method == "grid" and args.per_person:
        raise ValueError("--method grid fits one β for all traces; it cannot be combined "
                         "with --per-person")
    out = check_output_dir(args.out, "--out")
    save_path = _check_save_model(args.save_model)
    from ..resources import check_game, check_limits, estimate_exact

    where = f"pfhdp fit-beta ({args.method})"
    data = load_dataset(args.traces, model=args.model, models_dir=args.models,
                        check=partial(check_game, force=args.force, where=where))
    traces, configs = data.traces, data.configs
    if args.device is not None:  # the likelihood on the device; β and the summaries on the CPU
        traces = traces.to(args.device)
    for c in configs.values():  # one human model for every game
        if args.depth is not None:
            c.human.depth = args.depth
        if args.robot_model is not None:
            c.human.robot_model = args.robot_model
    many = len(configs) > 1
    if many and save_path is not None:
        raise ValueError("--save-model writes one model file; these traces span "
                         f"{len(configs)} games (the fitted models are "
                         "OUT/fitted-model-NAME.toml)")
    cfg = next(iter(configs.values())) if not many else configs
    inputs = {f"the trace file {t}": t for t in args.traces}
    inputs.update({f"the model file {c.path}": c.path for c in configs.values() if c.path})
    names = ["fit.json", *(["posterior.png"] if args.plot else []),
             *([f"fitted-model-{k}.toml" for k in configs] if many
                                else ["fitted-model.toml"]), *(["loo.nc"] if args.loo else [])]
    # the files this run writes, and those of an earlier fit in --out that it removes
    for path in [out / n for n in names] + stale_outputs(out, FIT_FILES):
        refuse_clobber(path, "--out", inputs)
    if save_path is not None:
        refuse_clobber(save_path, "--save-model", inputs)
    depths = {c.human.depth for c in configs.values()}
    if len(depths) == 1 and exact_path_applies(traces.games, depth := depths.pop()):
        # the exact path's tables, before they are built
        check_limits(estimate_exact(traces.games, depth=depth,
                                    num_moves=sum(t.num_steps for t in traces),
                                    num_traces=len(traces),
                                    label=", ".join(str(t) for t in args.traces)),
                     force=args.force, where=where)
    exact = build_exact_model(traces, cfg, theta_known=args.theta_known,
                              per_person=args.per_person, share_beta=args.share_beta,
                              prior_loc=args.prior_loc, prior_scale=args.prior_scale)
    if exact is None:  # the tracker's cost: check the resource limits first
        per_step = _guard(args, cfg, traces)
    else:  # packed moves, no tracker: memory linear in the number of moves
        per_step = float(exact.lik.num_thetas * exact.lik.num_moves)
    configure_threads(args.threads, numbers_per_step=per_step)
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
            try:
                model = exact or build_beta_model(
                    traces, cfg, theta_known=args.theta_known, per_person=args.per_person,
                    share_beta=args.share_beta, prior_loc=args.prior_loc,
                    prior_scale=args.prior_scale, num_particles=args.num_particles,
                    tracker=None if args.tracker == "file" else args.tracker, seed=args.seed)
                result = fit_beta(traces, cfg, method=args.method,
                                  theta_known=args.theta_known, per_person=args.per_person,
                                  share_beta=args.share_beta, prior_loc=args.prior_loc,
                                  prior_scale=args.prior_scale, num_steps=args.steps, lr=lr,
                                  num_particles=args.num_particles, grid_size=args.grid_size,
                                  seed=args.seed, progress=progress,
                                  num_warmup=args.num_warmup, num_samples=args.num_samples,
                                  num_chains=args.num_chains, model=model)
            except PlanningError as exc:
                where = (cfg.path or cfg.name) if not many else args.models
                raise PlanningError(f"{where}: {exc}") from exc
    for w in caught:  # after the progress bar is gone: every warning reaches stderr
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    summary = result.summary()
    files = [str(t) for t in args.traces]
    summary.update({"traces": files[0] if len(files) == 1 else files,
                    "model_file": (str(cfg.path or cfg.name) if not many else
                                   {k: str(c.path or c.name) for k, c in configs.items()})})
    from ..outputs import write_json

    outputs = {"fit.json": partial(write_json, obj=summary)}
    if args.plot:
        outputs["posterior.png"] = lambda p: result.plot(p)
    fitted = {}
    for key, c in configs.items():
        fitted[key] = result.to_model_config(c, name=args.save_model or f"{c.name}-fit")
        where = f"fitted-model-{key}.toml" if many else "fitted-model.toml"
        outputs[where] = partial(lambda p, text: p.write_text(text), text=fitted[key].to_toml())
    if args.loo:
        from .compare import write_loo

        outputs["loo.nc"] = partial(write_loo, result=result, model=model,
                                    label=Path(args.out).name)
    header = (f"# fitted by pfhdp fit-beta ({result.method}): β = {result.beta:.6g}, "
              f"90% interval [{result.beta_lo:.6g}, {result.beta_hi:.6g}]\n")
    extra = {}
    if save_path is not None:
        text = header + next(iter(fitted.values())).to_toml()
        extra[save_path] = lambda p: p.write_text(text)
    paths = write_outputs(out, outputs, extra=extra, replaces=FIT_FILES)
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
    if args.plot:
        print(f"plot: {paths['posterior.png']}")
    if save_path is not None:
        print(f"model: {save_path} (pfhdp simulate {args.save_model} …)")
    return 0
