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
from contextlib import contextmanager
from dataclasses import dataclass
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
    """Register ``fit-beta`` (and ``fit``, ``compare``) on the ``pfhdp`` subcommand parser."""
    from .fit import METHODS

    p = subparsers.add_parser(
        "fit-beta", help="fit the human's rationality β (and θ̂) to recorded traces",
        description="Fit β (and θ̂) to trace files (docs/traces.md) by MAP, SVI, an exact "
                    "grid posterior over log β, or NUTS; traces of many games with --models "
                    "(docs/datasets.md).")
    add_data_options(p)
    p.add_argument("--method", choices=METHODS, default="map")
    p.add_argument("--theta-known", action="store_true",
                   help="use the traces' recorded θ̂ instead of inferring it")
    p.add_argument("--per-person", action="store_true",
                   help="one β per person (hierarchical prior; map or svi)")
    p.add_argument("--share-beta", action="store_true",
                   help="the robot's model of the human has the human's β (β_R = β)")
    p.add_argument("--prior-loc", type=bounded_float(
                       -_LOG_MAX_BETA, _LOG_MAX_BETA,
                       why=f" (log β; β ≤ {MAX_RATIONALITY:g})"), default=None,
                   help="μ₀ of the LogNormal(μ₀, σ₀) prior of β (default: the model file's "
                        "[fit.priors] beta, else 0)")
    p.add_argument("--prior-scale", type=bounded_float(0, 10, open_lo=True,
                                                       why=" (sd of log β)"), default=None,
                   help="σ₀ of the LogNormal prior of β (default: the model file's "
                        "[fit.priors] beta, else 1)")
    add_method_options(p)
    p.add_argument("--num-particles", type=_positive_int, default=None,
                   help="particles of the fit's tracker (default: the traces' N_b)")
    add_tracker_option(p)
    add_output_options(p)
    p.set_defaults(func=run)
    from .cli_fit import add_parser as add_fit
    from .compare import add_parser as add_compare

    add_fit(subparsers)  # ``pfhdp fit TRACES... --params ...`` (any subset of parameters)
    add_compare(subparsers)  # ``pfhdp compare FIT_DIR...`` (PSIS-LOO over traces)
    return p


def add_data_options(p) -> None:
    """The traces, the model file(s) and the human-model overrides (``fit-beta``, ``fit``)."""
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


def add_method_options(p) -> None:
    """The methods' settings (``fit-beta``, ``fit``)."""
    from .fit import MIN_NUTS_SAMPLES
    from .methods.mc_error import DEFAULT_TRACKER_SEEDS

    p.add_argument("--steps", type=_positive_int, default=None,
                   help="optimisation steps (default 100 for map, 400 for svi)")
    p.add_argument("--lr", type=bounded_float(0, 1, open_lo=True,
                                              why=" (Adam's step on log β)"), default=None,
                   help="Adam learning rate (default 0.1 for map, 0.05 for svi)")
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
    p.add_argument("--tracker-seeds", type=_positive_int, default=DEFAULT_TRACKER_SEEDS,
                   help="K tracker seeds (seed … seed+K-1) of the tracker's Monte-Carlo error "
                        f"in fit.json (tracker_mc; default {DEFAULT_TRACKER_SEEDS}; nothing "
                        "is re-run when the likelihood needs no tracker)")


def add_tracker_option(p) -> None:
    """``--tracker file|exact`` (``fit-beta``, ``fit``)."""
    p.add_argument("--tracker", choices=("file", "exact"), default="file",
                   help="the human's tracker in the fit: 'file' (default) the model file's "
                        "[tracker] (rejuvenation, kappa, particles, prior), 'exact' b_H = b_R "
                        "exactly (an atom at the game's prior)")


def add_output_options(p) -> None:
    """Where the fit goes (``fit-beta``, ``fit``)."""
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


def beta_prior(args, configs) -> tuple[float, float]:
    """(μ₀, σ₀) of β's LogNormal prior: ``--prior-loc``/``--prior-scale``, else the model
    files' ``[fit.priors] beta`` (the same in every file), else (0, 1)."""
    from ..errors import FitError

    given = {(p.loc, p.scale) for c in configs.values()
             if (p := c.fit_priors.get("beta")) is not None}
    if len(given) > 1:
        raise FitError(f"the model files disagree on [fit.priors] beta ({sorted(given)}); "
                       "give --prior-loc and --prior-scale")
    loc, scale = given.pop() if given else (0.0, 1.0)
    return (loc if args.prior_loc is None else args.prior_loc,
            scale if args.prior_scale is None else args.prior_scale)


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


@dataclass
class FitRun:
    """A fit command's checked inputs and outputs (:func:`prepare_fit`)."""

    out: Path
    save_path: Path | None
    traces: object
    configs: dict
    cfg: object  # the model file, or {game key: model file} for several games
    many: bool
    inputs: dict
    where: str
    models: str | None = None  # --models DIR

    def refuse_outputs(self, names) -> None:
        """Refuse, before any work, to write ``names`` in ``--out`` (or remove an earlier
        fit's files there, or write ``--save-model``) over an input."""
        from ..outputs import refuse_clobber, stale_outputs

        # the files this run writes, and those of an earlier fit in --out that it removes
        for path in [self.out / n for n in names] + stale_outputs(self.out, FIT_FILES):
            refuse_clobber(path, "--out", self.inputs)
        if self.save_path is not None:
            refuse_clobber(self.save_path, "--save-model", self.inputs)

    def model_files(self) -> list[str]:
        return ([f"fitted-model-{k}.toml" for k in self.configs] if self.many
                else ["fitted-model.toml"])

    @property
    def place(self) -> str:
        """Where a planning error happened: the model file, or the models folder."""
        return str(self.cfg.path or self.cfg.name) if not self.many else str(self.models)


def prepare_fit(args, command: str) -> FitRun:
    """The checks and loading common to ``fit-beta`` and ``fit``: ``--out`` and
    ``--save-model`` checked, traces and model files loaded (each game checked against the
    resource limits), ``--device``, ``--depth`` and ``--robot-model`` applied."""
    from ..outputs import check_output_dir
    from ..resources import check_game
    from .datasets import load_dataset

    out = check_output_dir(args.out, "--out")
    save_path = _check_save_model(args.save_model)
    where = f"pfhdp {command} ({args.method})"
    data = load_dataset(args.traces, model=args.model, models_dir=args.models,
                        check=partial(check_game, force=args.force, where=where))
    traces, configs = data.traces, data.configs
    for note in traces.notes:  # e.g. robot actions replayed from the model file's robot
        print(f"traces: {note}")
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
    return FitRun(out=out, save_path=save_path, traces=traces, configs=configs, cfg=cfg,
                  many=many, inputs=inputs, where=where, models=args.models)


@contextmanager
def fit_progress(args, desc: str, place: str):
    """A progress bar on stderr for the fit inside the block (yields ``progress(step,
    total, loss)``); its warnings are shown after the bar is gone, and a planning error
    names ``place``."""
    from tqdm import tqdm

    from ..errors import PlanningError, RationalityUnidentifiedWarning

    with tqdm(total=1, desc=desc, unit="step", file=sys.stderr,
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
                yield progress
            except PlanningError as exc:
                raise PlanningError(f"{place}: {exc}") from exc
    for w in caught:  # after the progress bar is gone: every warning reaches stderr
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def fit_outputs(run: FitRun, args, result) -> tuple[dict, dict, dict]:
    """(``fit.json`` and the fitted model files to write in ``--out``, the
    ``--save-model`` file, the summary): every fitted value in each model file."""
    from ..outputs import write_json

    summary = result.summary()
    files = [str(t) for t in args.traces]
    summary.update({"traces": files[0] if len(files) == 1 else files,
                    "model_file": (str(run.cfg.path or run.cfg.name) if not run.many else
                                   {k: str(c.path or c.name) for k, c in run.configs.items()})})
    outputs = {"fit.json": partial(write_json, obj=summary)}
    fitted = {}
    for key, c, target in zip(run.configs, run.configs.values(), run.model_files()):
        fitted[key] = result.to_model_config(c, name=args.save_model or f"{c.name}-fit")
        outputs[target] = partial(lambda p, text: p.write_text(text), text=fitted[key].to_toml())
    extra = {}
    if run.save_path is not None:
        text = result.header() + next(iter(fitted.values())).to_toml()
        extra[run.save_path] = lambda p: p.write_text(text)
    return outputs, extra, summary


def report_written(run: FitRun, args, paths: dict, notes) -> None:
    """The lines after a fit: its notes and the files it wrote."""
    for note in notes:
        print(f"note: {note}")
    fitted_where = (paths["fitted-model.toml"] if not run.many
                    else Path(args.out) / "fitted-model-*.toml")
    print(f"wrote {paths['fit.json']}, {fitted_where}")
    if getattr(args, "loo", False) and "loo.nc" in paths:
        print(f"pointwise log-likelihood: {paths['loo.nc']} (pfhdp compare)")
    if getattr(args, "plot", False) and "posterior.png" in paths:
        print(f"plot: {paths['posterior.png']}")
    if run.save_path is not None:
        print(f"model: {run.save_path} (pfhdp simulate {args.save_model} …)")


def run(args) -> int:
    """Run ``pfhdp fit-beta`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from ..outputs import write_outputs
    from ..resources import check_limits, estimate_exact
    from ..threads import configure_threads
    from .exact import build_exact_model, exact_path_applies
    from .fit import build_beta_model, fit_beta

    if args.method == "grid" and args.per_person:
        raise ValueError("--method grid fits one β for all traces; it cannot be combined "
                         "with --per-person")
    run = prepare_fit(args, "fit-beta")
    traces, configs, cfg, where = run.traces, run.configs, run.cfg, run.where
    args.prior_loc, args.prior_scale = beta_prior(args, configs)
    run.refuse_outputs(["fit.json", *(["posterior.png"] if args.plot else []),
                        *run.model_files(), *(["loo.nc"] if args.loo else [])])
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
    with fit_progress(args, f"fit-beta {args.method}", run.place) as progress:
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
                          num_chains=args.num_chains, model=model,
                          tracker_seeds=args.tracker_seeds)
    outputs, extra, _ = fit_outputs(run, args, result)
    if args.plot:
        outputs["posterior.png"] = lambda p: result.plot(p)
    if args.loo:
        from .compare import write_loo

        outputs["loo.nc"] = partial(write_loo, result=result, model=model,
                                    label=Path(args.out).name)
    paths = write_outputs(run.out, outputs, extra=extra, replaces=FIT_FILES)
    what = cfg.name if not run.many else f"{len(configs)} games"
    print(f"{what}: β = {result.beta:.4g} (90% interval {result.beta_lo:.4g} – "
          f"{result.beta_hi:.4g}, {args.method}) from {len(traces)} traces, "
          f"{traces.num_moves} steps in {result.seconds:.1f} s")
    report_written(run, args, paths, result.notes)
    return 0
