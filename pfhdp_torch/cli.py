"""``pfhdp`` command line: thin wrappers over library functions.

    pfhdp simulate MODEL [--algo pfhdp] [--steps 200] [--seeds 10] [--device cpu] --out DIR

Bad arguments or a malformed model file print one line ``pfhdp: error: …`` and exit
with code 2; nothing is written then. Output paths are checked before the computation;
every output (including ``--traces``) is staged and renamed into place only at the end.
Ctrl-C prints one line ``pfhdp: interrupted`` and exits with code 130, leaving no
half-written file — at any moment, the start-up included: this module imports only the
standard library, and :func:`main` puts the SIGINT handler in place before it imports
anything else (torch alone takes seconds to import), inside the ``try`` that turns the
interrupt into that line. SIGTERM (what batch schedulers send) is handled the same way,
with ``pfhdp: terminated`` and exit code 143 (128 + 15).

    pfhdp models                 # the shipped model files, one line each
    python -m pfhdp_torch …      # the same command line as ``pfhdp …``
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from functools import partial

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        self.exit(2, f"pfhdp: error: {message}\n")


class _AlgoNames:
    """The choices of ``simulate --algo``, read from :data:`~pfhdp_torch.simulate.ALGOS` only
    when an ``--algo`` value is checked or listed (importing the simulators, Pyro and the
    baselines costs start-up time every other subcommand need not pay)."""

    def _names(self) -> list[str]:
        from .simulate import ALGOS

        return sorted(ALGOS)

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``pfhdp`` parser; with ``command`` (the first argument) only the module that
    registers that subcommand is imported when it is known (:data:`_LIGHT_COMMANDS`)."""
    from ._argtypes import add_device_option, add_run_options
    from ._argtypes import positive_int as _positive_int
    from ._argtypes import rationality as _rationality
    from ._argtypes import seed_int as _seed_int

    p = _Parser(prog="pfhdp", description="PFHDP for value alignment in CIRL")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    m = sub.add_parser("models", help="list the model files a name finds, one line each")
    m.set_defaults(func=_models)
    s = sub.add_parser("simulate", help="run episodes of a model and write metrics and a plot")
    s.add_argument("model", help="a model file (.toml) or the name of one in models/")
    s.add_argument("--algo", default="pfhdp", choices=_AlgoNames(), metavar="ALGO",
                   help="the algorithm, one of %(choices)s (default %(default)s)")
    s.add_argument("--steps", type=_positive_int, default=None,
                   help="interaction steps T (default: the model file's run.steps)")
    s.add_argument("--seeds", type=_positive_int, default=10,
                   help="number of episodes; seeds are seed-start … seed-start+N-1")
    s.add_argument("--seed-start", type=_seed_int, default=0)
    s.add_argument("--beta", type=_rationality, default=None,
                   help="override the human's rationality β of the model file")
    s.add_argument("--human-guess", choices=("default", "random"), default=None,
                   help="the human's initial estimate of the robot's belief: 'random' draws "
                        "it on the simplex per episode (the robot starts uniform); default: "
                        "the model file's tracker.human_guess")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--traces", metavar="FILE", default=None,
                   help="also write the episodes as human traces (.jsonl or .csv, "
                        "docs/traces.md) for pfhdp fit-beta")
    s.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_run_options(s)
    add_device_option(s)
    for mod in _command_modules(_LIGHT_COMMANDS.get(command)):
        mod.add_parser(sub)
    return p


# Further subcommands live beside the code they drive; each module defines
# ``add_parser(subparsers)`` (setting ``func=run`` as the parser default) and ``run(args)``.
_COMMAND_MODULES = ("pfhdp_torch.inference.cli", "pfhdp_torch.experiments.cli")


#: subcommands whose module is imported alone (or none, for ``models``) when the command
#: line names them (the others' modules — the experiments runner and its simulators —
#: cost start-up time)
_LIGHT_COMMANDS = {"fit-beta": ("pfhdp_torch.inference.cli",),
                   "fit": ("pfhdp_torch.inference.cli",),
                   "compare": ("pfhdp_torch.inference.cli",),
                   "models": ()}


def _command_modules(only: tuple[str, ...] | None = None):
    import importlib

    mods = []
    for name in _COMMAND_MODULES if only is None else only:
        try:
            mods.append(importlib.import_module(name))
        except ModuleNotFoundError as exc:
            if exc.name is None or not name.startswith(exc.name):
                raise
    return mods


_RUN_FILES = ("metrics.csv", "summary.json", "belief.png")


def _models(args) -> int:
    """``pfhdp models``: name and one-line description of every model a name finds (the
    shipped files; a file of ``./models`` that takes a name's place shows its path)."""
    from ._models import list_models, models_dir

    rows = list_models()
    shipped = models_dir().resolve()
    width = max((len(name) for name, _, _ in rows), default=0)
    for name, path, description in rows:
        where = "" if path.resolve().parent == shipped else f"  [{path}]"
        print(f"{name:<{width}}  {description or '(no description)'}{where}")
    return 0


def _simulate(args) -> int:
    from tqdm import tqdm

    from ._argtypes import SEED_MAX
    from .config import load_model
    from .outputs import check_output_dir, check_output_file, refuse_clobber, write_json
    from .plotting import plot_curves
    from .resources import check_game, check_limits, estimate_interaction, tracker_factor
    from .simulate import (
        build_agents,
        metrics_rows,
        simulate,
        summarize,
        write_csv,
        write_run,
    )
    from .threads import configure_threads

    cfg = load_model(args.model)
    # output paths first: a bad --out or --traces fails now, not after the computation
    out = check_output_dir(args.out, "--out")
    traces_path = None
    if args.traces:
        traces_path = check_output_file(args.traces, "--traces")
        refuse_clobber(traces_path, "--traces", {
            **{f"the run's own output {out / n}": out / n for n in _RUN_FILES},
            f"the model file {cfg.path}": cfg.path})
    if args.human_guess is not None:
        cfg.tracker.human_guess = args.human_guess
    steps = args.steps or cfg.run.steps
    last = args.seed_start + args.seeds - 1
    if last > SEED_MAX:
        raise ValueError(f"--seed-start {args.seed_start} with --seeds {args.seeds} gives "
                         f"seeds up to {last}, above the largest seed 2**63 - 1")
    # a range until the guard has passed (a list of 10¹¹ seeds is itself out of memory)
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    # building the game and its value iteration are counted before the game is built
    check_game(cfg, force=args.force, where=f"pfhdp simulate {cfg.name}")
    game = cfg.build_game(device=args.device)
    tracked = args.algo in ("pfhdp", "pfhdp-d0")
    depth_h = 0 if args.algo == "pfhdp-d0" else cfg.human.depth
    depth_r = 0 if args.algo == "pfhdp-d0" else cfg.robot_depth
    where = cfg.path or cfg.name
    est = estimate_interaction(
        game, depth_h=depth_h, depth_r=depth_r,
        num_particles=cfg.tracker.num_particles if tracked else 0,
        episodes=len(seeds), steps=steps,
        tracker_factor=tracker_factor(cfg.tracker, steps) if tracked else 1.0,
        label={"depth": f"depth ([human]/[robot] depth of {where})",
               "num_particles": "num_particles ([tracker])", "seeds": "--seeds",
               "steps": "--steps"})
    check_limits(est, force=args.force, where=f"pfhdp simulate {cfg.name}")
    seeds = list(seeds)
    configure_threads(args.threads, numbers_per_step=est.numbers_per_step)
    agents = build_agents(cfg, algo=args.algo, beta=args.beta, game=game)
    with tqdm(total=steps, desc=f"{cfg.name} {args.algo}", unit="step",
              disable=args.no_progress or None, file=sys.stderr, leave=False) as bar:
        result = simulate(agents, steps=steps, seeds=seeds, progress=bar.update)
    result = result.cpu()  # files and plots are written from CPU tensors
    rows = metrics_rows(result, algo=args.algo, game=agents.game)
    summary = summarize(result, algo=args.algo, game=agents.game)
    summary.update({"model": cfg.name, "beta": agents.human.beta.item(),
                    "beta_r": agents.robot.beta_r.item(), "depth": agents.human.planner.depth,
                    "num_particles": cfg.tracker.num_particles})
    label = f"{args.algo} (β={agents.human.beta.item():g})"
    panels = [("b_R(θ̂)", {label: result.belief_true}),
              ("‖b_H(b_R) − b_R‖₂", {label: result.discrepancy})]
    extra = {}
    n_traces = 0
    if traces_path is not None:
        from .inference.traces import traces_from_result, write_traces

        traces = traces_from_result(result, game=agents.game.cpu(), model=cfg.name,
                                    robot=agents.robot, tracker=agents.tracker)
        n_traces = len(traces)
        fmt = "csv" if traces_path.suffix.lower() == ".csv" else "jsonl"
        extra[traces_path] = partial(write_traces, traces=traces, format=fmt)
    paths = write_run(out, {
        "metrics.csv": partial(write_csv, rows=rows),
        "summary.json": partial(write_json, obj=summary),
        "belief.png": partial(plot_curves, panels=panels,
                              title=f"{cfg.name}: {len(seeds)} seeds, mean ± s.e."),
    }, extra=extra)
    if traces_path is not None:
        print(f"traces: {paths[str(traces_path)]} ({n_traces} traces)")
    fb, fd = summary["final_belief_true"], summary["final_discrepancy"]
    print(f"{cfg.name} {args.algo}: final b_R(θ̂) = {fb['mean']:.3f} ± {fb['se']:.3f}, "
          f"discrepancy = {fd['mean']:.3f} ± {fd['se']:.3f} over {len(seeds)} seeds")
    print(f"wrote {paths['metrics.csv']}, {paths['summary.json']}")
    print(f"plot: {paths['belief.png']}")
    return 0


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread as Ctrl-C raises ``KeyboardInterrupt``: every
    ``finally`` on the way out runs (staging folders are removed, Ray is shut down)."""


_terminated = threading.Event()  # set by SIGTERM: a library (Ray's wait) may re-raise the
# interrupt as a plain KeyboardInterrupt on its way out


def _on_sigterm(signum, frame):
    _terminated.set()
    raise _Terminated()


#: modules a subcommand needs, imported before Ctrl-C becomes an exception (see
#: :mod:`pfhdp_torch.__main__`); every command but ``models`` needs numpy and torch
_PRELOAD = {"models": (), "simulate": ("numpy", "torch", "pfhdp_torch.simulate",
                                       "pfhdp_torch.plotting")}


def _preload(command: str) -> None:
    import importlib

    for name in _PRELOAD.get(command, ("numpy", "torch")):
        importlib.import_module(name)


def _interrupt_raises() -> signal.Handlers | None:
    """From here on Ctrl-C raises :class:`KeyboardInterrupt` (Python's own handler, in
    place of the start-up one of :mod:`pfhdp_torch.__main__`) and SIGTERM raises its
    subclass ``_Terminated``; a SIGINT this process inherited as ignored (a background
    job, ``nohup``) stays ignored. Returns the SIGTERM handler to put back (None off the
    main thread, where no handler can be set)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return signal.signal(signal.SIGTERM, _on_sigterm)


def main(argv: list[str] | None = None) -> int:
    old = None
    _terminated.clear()
    try:
        from .errors import PFHDPError

        first = (sys.argv[1:] if argv is None else argv)[:1]
        parser = build_parser(first[0] if first else None)
        args = parser.parse_args(argv)
        _preload(args.command)
        old = _interrupt_raises()
        if args.command == "simulate":
            return _simulate(args)
        return args.func(args)
    except KeyboardInterrupt:
        if _terminated.is_set():  # _Terminated, or what a library made of it
            print("pfhdp: terminated", file=sys.stderr)
            return 128 + signal.SIGTERM
        # every output is staged and renamed only when complete: nothing half-written
        print("pfhdp: interrupted", file=sys.stderr)
        return 130
    except (PFHDPError, ValueError, OSError) as exc:
        msg = " ".join(str(exc).split())
        print(f"pfhdp: error: {msg}", file=sys.stderr)
        return 2
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


if __name__ == "__main__":
    sys.exit(main())
