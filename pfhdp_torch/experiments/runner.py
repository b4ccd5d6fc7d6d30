"""Resumable reproduction of the paper's figures (the library behind ``pfhdp reproduce``).

Layout of an output folder ``DIR``::

    DIR/units/<unit>-<hash>.csv        per-step metrics of one unit (all its seeds)
    DIR/units/<unit>-<hash>.time.json  how long that unit took (not part of the results)
    DIR/<figure>/metrics.csv           the figure's units, concatenated in drawing order
    DIR/<figure>/summary.json          per unit: final / plateau values, mean ± s.e.
    DIR/<figure>/manifest.json         config, seeds, unit files and their SHA-256,
                                       package versions, git commit
    DIR/<figure>/figure.png            the panel, drawn like the paper's
    DIR/<figure>/timings.json          unit compute times (not part of the results)
    DIR/claims.md, DIR/claims.json     the paper's §6 claims against the measurements

Resumption (one run per ``DIR`` at a time): a unit's file name carries a hash of
everything its numbers depend on (the model file, algorithm and its settings, β, steps,
initial beliefs, seeds, library version), and a unit file is written to a temporary name
and renamed only when complete, after its SHA-256 (``<unit>-<hash>.sha256``). A killed run
therefore leaves either a finished unit file or none, and the next run reuses every unit
whose file is intact — its SHA-256 matches and it holds exactly one row per seed and step,
seeds in order — and recomputes (with a note on stderr) one that was truncated or edited:
the same numbers, byte for byte, as an uninterrupted run (every episode draws only from
its own seeded generator, and torch runs single-threaded here so that no reduction
depends on the thread count).
Figure files are rebuilt from the unit files, each also written to a temporary name and
renamed.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import os
import platform
import subprocess
import sys
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from importlib import metadata
from pathlib import Path

import tomllib
import torch

from ..config import ModelConfig, load_model, parse_model
from ..errors import OutputPathError, PFHDPError
from ..game import CIRLGame
from ..metrics import convergence_step, mean_se
from ..outputs import atomic_write, json_bytes, remove_stale_staging, write_outputs
from ..planning import value_iteration
from ..simulate import build_agents, metrics_rows, simulate
from ..threads import configure_threads
from .figures import (
    ABLATION_PRIOR_CONCENTRATION,
    FIGURE_NAMES,
    Figure,
    Unit,
    figures,
    random_initial_guess,
)

__all__ = [
    "FigureRun",
    "GameCache",
    "LocalExecutor",
    "UnitData",
    "UnitJob",
    "UnitResult",
    "UnitVerifier",
    "UnitsFailed",
    "compute_unit",
    "estimate_reproduce",
    "estimate_units",
    "git_state",
    "load_unit",
    "model_with_overrides",
    "package_versions",
    "progress_bar",
    "refuse_smoke_over_full_run",
    "remove_stale_temporaries",
    "reproduce",
    "run_unit",
    "run_units",
    "summarize_unit",
    "unit_config",
    "unit_csv",
    "unit_path",
    "recorded_seconds",
    "unit_spec",
    "verify_unit",
]

#: bump when a change of this module changes numbers (invalidates finished units)
RUNNER_VERSION = 1

CSV_COLUMNS = ("model", "beta", "init", "algo", "seed", "step", "theta", "state", "action_r",
               "action_h", "reward", "cumulative_reward", "belief_true", "discrepancy",
               "difference", "ess")


# ----------------------------------------------------------------- units
def _baseline_settings(algo: str) -> dict | None:
    from ..baselines import AIRLConfig, POMCPConfig

    if algo in ("ecirl", "ecirl-r"):
        return {"pomcp": asdict(POMCPConfig())}
    if algo == "odec-airl":
        return {"airl": asdict(AIRLConfig())}
    return None


def model_with_overrides(cfg: ModelConfig, overrides: Iterable[tuple[str, object]]
                         ) -> ModelConfig:
    """``cfg`` with model-file keys ``"section.key"`` set to new values, validated like a
    model file (:func:`~pfhdp_torch.config.parse_model`).

    Raises:
        ModelFileError: naming the model file and the key whose value is not valid.
    """
    overrides = list(overrides)
    if not overrides:
        return cfg
    data = tomllib.loads(cfg.to_toml())
    for key, value in overrides:
        section, _, name = key.partition(".")
        data.setdefault(section, {})[name] = value
    return parse_model(data, path=cfg.path)


def unit_config(unit: Unit) -> ModelConfig:
    """The model file of ``unit``: its file, its overrides, its initial beliefs."""
    cfg = model_with_overrides(load_model(unit.model), unit.overrides)
    if unit.init == "random-guess":
        cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(
            cfg.tracker, prior_concentration=ABLATION_PRIOR_CONCENTRATION))
    elif unit.init != "prior":
        raise ValueError(f"unknown init {unit.init!r}; expected 'prior' or 'random-guess'")
    return cfg


def unit_spec(unit: Unit, seeds: Sequence[int], device: torch.device | None = None) -> dict:
    """Everything the numbers of ``unit`` depend on (hashed into its file name); a device
    other than the CPU is part of it (floating-point results differ across devices)."""
    from .. import __version__

    cfg = unit_config(unit)
    fields = asdict(unit)
    if not unit.overrides:  # units without overrides keep the hashes they always had
        del fields["overrides"]
    on_device = {} if device is None or torch.device(device).type == "cpu" else {
        "device": torch.device(device).type}
    return {
        **on_device,
        "unit": fields,
        "seeds": [int(s) for s in seeds],
        "model_file": cfg.to_toml(),
        "algo_settings": _baseline_settings(unit.algo),
        "pfhdp_torch": __version__,
        "runner": RUNNER_VERSION,
        "dtype": str(torch.get_default_dtype()),
    }


def unit_path(out: str | Path, unit: Unit, seeds: Sequence[int],
              device: torch.device | None = None) -> Path:
    """``DIR/units/<unit>-<hash>.csv`` (``device``: where the unit computes)."""
    blob = json.dumps(unit_spec(unit, seeds, device), sort_keys=True).encode()
    return Path(out) / "units" / f"{unit.key}-{hashlib.sha256(blob).hexdigest()[:12]}.csv"


class GameCache:
    """Games and Q* shared by the units of one run (or of one worker process), keyed by
    the model file's ``[game]`` section; at most ``max_games`` are kept (least recently
    used go first; ``None``: all); games are built on ``device`` (default: the CPU)."""

    def __init__(self, max_games: int | None = None, device: torch.device | None = None):
        self.max_games = max_games
        self.device = device
        self._games: OrderedDict[str, tuple[CIRLGame, torch.Tensor]] = OrderedDict()

    def get(self, cfg: ModelConfig) -> tuple[CIRLGame, torch.Tensor]:
        key = json.dumps([cfg.name, cfg.game, cfg.reward], sort_keys=True)
        hit = self._games.get(key)
        if hit is None:
            game = cfg.build_game(device=self.device)
            hit = self._games[key] = (game, value_iteration(game))
            if self.max_games is not None and len(self._games) > self.max_games:
                self._games.popitem(last=False)
        self._games.move_to_end(key)
        return hit


def run_unit(unit: Unit, seeds: Sequence[int], *, cache: GameCache | None = None,
             progress: Callable[[int], None] | None = None,
             cfg: ModelConfig | None = None) -> list[dict]:
    """Run one unit (all seeds as one batch) and return its per-step metric rows.

    Args:
        cfg: the unit's model file (:func:`unit_config`; loaded when not given — a
            worker elsewhere gets it from the caller and needs no model files).
    Returns:
        rows with the columns :data:`CSV_COLUMNS` — ``model, beta, init`` and those of
        :func:`~pfhdp_torch.simulate.metrics_rows`.
    """
    from ..baselines import BUILDERS

    cache = GameCache() if cache is None else cache
    cfg = unit_config(unit) if cfg is None else cfg
    game, qstar = cache.get(cfg)
    if unit.algo in BUILDERS:
        agents = BUILDERS[unit.algo](cfg, game, unit.beta, qstar=qstar)
    else:
        agents = build_agents(cfg, algo=unit.algo, beta=unit.beta, game=game)
    kwargs = {}
    if unit.init == "random-guess":
        TH = game.num_thetas
        kwargs["initial_belief"] = torch.full((TH,), 1.0 / TH, dtype=game.dtype)
        kwargs["human_initial_guess"] = torch.stack(
            [random_initial_guess(s, TH, game.dtype) for s in seeds])
    result = simulate(agents, steps=unit.steps, seeds=list(seeds), progress=progress, **kwargs)
    beta = float(agents.human.beta)
    head = {"model": unit.model, "beta": beta, "init": unit.init}
    return [{**head, **row} for row in metrics_rows(result, algo=unit.algo, game=game)]


def unit_csv(rows: list[dict]) -> bytes:
    """The bytes of a unit file: :data:`CSV_COLUMNS`, floats to 6 significant digits."""
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in rows:
        w.writerow([f"{r[k]:.6g}" if isinstance(r[k], float) else r[k] for k in CSV_COLUMNS])
    return buf.getvalue().encode()


def _digest_path(path: Path) -> Path:
    return path.with_suffix(".sha256")


def _write_unit(path: Path, data: bytes) -> None:
    """The unit's SHA-256 first, then the unit file (a unit file never lacks its digest)."""
    digest = hashlib.sha256(data).hexdigest()
    atomic_write(_digest_path(path), f"{digest}  {path.name}\n".encode())
    atomic_write(path, data)


def verify_unit(path: str | Path, unit: Unit, seeds: Sequence[int]) -> str | None:
    """Why the unit file ``path`` cannot be reused, or ``None`` when it is intact.

    Intact: its SHA-256 is the one recorded when it was written, its header is
    :data:`CSV_COLUMNS`, and it holds exactly ``unit.steps`` rows (steps 0 … T−1) for each
    seed of ``seeds``, in order.
    """
    path = Path(path)
    if not path.is_file():
        return "missing"
    digest = _digest_path(path)
    try:
        data = path.read_bytes()
        recorded = digest.read_text().split()[0] if digest.is_file() else None
    except (OSError, IndexError, UnicodeDecodeError):
        recorded = None
    if recorded is None:
        return f"its checksum file {digest.name} is missing or unreadable"
    if hashlib.sha256(data).hexdigest() != recorded:
        return "its SHA-256 differs from the one recorded when it was written (edited or truncated)"
    try:
        rows = list(csv.reader(io.StringIO(data.decode())))
    except (UnicodeDecodeError, csv.Error) as exc:
        return f"not a readable CSV ({exc})"
    if not rows or tuple(rows[0]) != CSV_COLUMNS:
        return "its header is not the unit columns"
    body = rows[1:]
    T = unit.steps
    if len(body) != len(seeds) * T:
        return f"{len(body)} rows, expected {len(seeds)} seeds × {T} steps = {len(seeds) * T}"
    col_seed, col_step = CSV_COLUMNS.index("seed"), CSV_COLUMNS.index("step")
    try:
        for i, r in enumerate(body):
            if len(r) != len(CSV_COLUMNS) or int(r[col_seed]) != int(seeds[i // T]) \
                    or int(r[col_step]) != i % T:
                return f"row {i + 2} is not seed {seeds[i // T]}, step {i % T}"
    except ValueError:
        return f"row {i + 2} has a malformed seed or step"
    return None


def remove_stale_temporaries(out: Path) -> None:
    """Delete temporary files a killed run left behind (one run per ``DIR`` at a time)."""
    for folder in [out / "units", *(out / n for n in FIGURE_NAMES), out]:
        if folder.is_dir():
            for tmp in folder.glob(".*.tmp"):
                tmp.unlink(missing_ok=True)
        remove_stale_staging(folder)  # staging folders of figure files (write_outputs)


# -------------------------------------------------------------- executing
@dataclass(frozen=True)
class UnitJob:
    """One unit to compute: the unit, its model file with the unit's overrides, the
    file it will be written to (by the caller)."""

    unit: Unit
    cfg: ModelConfig
    path: Path


@dataclass(frozen=True)
class UnitResult:
    """What a task returns: the unit file's bytes, its compute time (wall and CPU time of
    its thread, seconds) and the torch thread count it ran with."""

    data: bytes
    seconds: float
    cpu_seconds: float = 0.0
    threads: int = 1


def compute_unit(unit: Unit, cfg: ModelConfig, seeds: Sequence[int], *, cache=None,
                 progress: Callable[[int], None] | None = None) -> UnitResult:
    """Run one unit with torch on one thread and return its CSV bytes (the unit file)."""
    threads = torch.get_num_threads()
    configure_threads(1)  # byte-identical results, and workers do not oversubscribe cores
    try:
        t0, c0 = time.perf_counter(), time.thread_time()
        rows = run_unit(unit, seeds, cache=cache, progress=progress, cfg=cfg)
        return UnitResult(unit_csv(rows), round(time.perf_counter() - t0, 3),
                          round(time.thread_time() - c0, 3), torch.get_num_threads())
    finally:
        torch.set_num_threads(threads)


class LocalExecutor:
    """Run the units here, one after another, sharing games and Q* between them
    (``device``: where they compute, default the CPU)."""

    name = "local"

    def __init__(self, device: torch.device | None = None):
        self.device = device
        self.cache = GameCache(device=device)
        self.workers = 1

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc) -> None:
        self.cache = None

    def describe(self) -> dict:
        on = {} if self.device is None else {"device": str(self.device)}
        return {"executor": "local", "workers": 1, **on}

    def map_units(self, jobs: Sequence[UnitJob], seeds: Sequence[int], *,
                  progress: Callable[[int], None] | None = None
                  ) -> Iterator[tuple[UnitJob, UnitResult | Exception]]:
        """``(job, result or the exception it raised)`` in the order of ``jobs``;
        ``progress(n)`` is called after every n steps."""
        for job in jobs:
            try:
                res = compute_unit(job.unit, job.cfg, seeds, cache=self.cache,
                                   progress=progress)
            except Exception as exc:  # noqa: BLE001 — reported per unit by the caller
                yield job, exc
            else:
                yield job, res


class UnitsFailed(PFHDPError, RuntimeError):
    """Some units raised; the others were finished and written (a new run with the same
    arguments computes only the failed ones)."""

    def __init__(self, failures: Sequence[tuple[UnitJob, BaseException]], total: int):
        self.failures = list(failures)
        lines = "; ".join(f"unit {j.path.stem}: {type(e).__name__}: {e}"
                          for j, e in self.failures)
        super().__init__(f"{len(self.failures)} of {total} units failed (the finished ones "
                         f"are kept; run again to retry the failed ones): {lines}")


class UnitVerifier:
    """Whether unit files can be reused (each file checked once per run)."""

    def __init__(self, seeds: Sequence[int]):
        self.seeds = list(seeds)
        self.known: dict[Path, str | None] = {}  # file → why it cannot be reused (None: ok)

    def intact(self, unit: Unit, path: Path, note: bool = True) -> bool:
        if path not in self.known:
            self.known[path] = verify_unit(path, unit, self.seeds)
            if note and self.known[path] not in (None, "missing"):
                print(f"note: unit file {path} cannot be reused: {self.known[path]}; "
                      "recomputing it", file=sys.stderr)
        return self.known[path] is None


def run_units(jobs: Sequence[UnitJob], seeds: Sequence[int], *, executor,
              progress: Callable[[int], None] | None = None,
              on_unit_done: Callable[[Unit, Path], None] | None = None) -> list[Unit]:
    """Compute ``jobs`` with ``executor`` and write each unit file as soon as it arrives
    (digest first, then the file, each atomically; ``<unit>.time.json`` beside it).

    Returns:
        the units written, in the order they finished.
    Raises:
        UnitsFailed: after every other unit was written, when some raised.
    """
    written, failures = [], []
    for job, res in executor.map_units(jobs, seeds, progress=progress):
        if isinstance(res, Exception):
            failures.append((job, res))
            continue
        _write_unit(job.path, res.data)
        atomic_write(job.path.with_suffix(".time.json"),
                     json_bytes({"seconds": res.seconds, "cpu_seconds": res.cpu_seconds,
                                 "torch_threads": res.threads}))
        written.append(job.unit)
        if on_unit_done is not None:
            on_unit_done(job.unit, job.path)
    if failures:
        raise UnitsFailed(failures, len(jobs)) from failures[0][1]
    return written


# ------------------------------------------------------------------ loading
@dataclass
class UnitData:
    """A finished unit read back from its CSV: columns as ``[seed, step]`` tensors."""

    unit: Unit
    seeds: list[int]
    theta: torch.Tensor
    beta: float
    columns: dict[str, torch.Tensor]

    def __getitem__(self, metric: str) -> torch.Tensor:
        return self.columns[metric]


_FLOAT_COLUMNS = ("reward", "cumulative_reward", "belief_true", "discrepancy", "difference",
                  "ess")


def load_unit(path: str | Path, unit: Unit) -> UnitData:
    """Read a unit CSV written by :func:`reproduce` (rows ordered by seed, then step)."""
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        col = {name: i for i, name in enumerate(header)}
        rows = list(reader)
    seeds = list(dict.fromkeys(int(r[col["seed"]]) for r in rows))
    n, T = len(seeds), len(rows) // max(len(seeds), 1)
    if n * T != len(rows):
        raise ValueError(f"{path}: {len(rows)} rows do not fill {n} seeds × {T} steps")
    cols = {k: torch.tensor([float(r[col[k]]) for r in rows], dtype=torch.float64).reshape(n, T)
            for k in _FLOAT_COLUMNS}
    theta = torch.tensor([int(rows[i * T][col["theta"]]) for i in range(n)])
    return UnitData(unit=unit, seeds=seeds, theta=theta, beta=float(rows[0][col["beta"]]),
                    columns=cols)


# ---------------------------------------------------------------- manifest
def package_versions() -> dict:
    out = {"python": platform.python_version()}
    for dist in ("torch", "pyro-ppl", "numpy", "matplotlib", "pfhdp-torch"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def git_state() -> dict:
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=10, check=True)
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain",
                                 "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def summarize_unit(data: UnitData) -> dict:
    """Final and plateau (last 10 % of steps) values, mean ± s.e. over seeds."""

    def ms(x):
        x = x[~torch.isnan(x)]
        if x.numel() == 0:
            return {"mean": None, "se": None}
        m, s = mean_se(x)
        return {"mean": round(float(m), 6), "se": round(float(s), 6)}

    T = data["belief_true"].shape[1]
    k = max(1, round(0.1 * T))
    out = {"unit": data.unit.key, "algo": data.unit.algo, "model": data.unit.model,
           "beta": data.beta, "steps": T, "seeds": len(data.seeds)}
    for metric in ("belief_true", "difference", "discrepancy"):
        x = data[metric]
        out[f"final_{metric}"] = ms(x[:, -1])
        out[f"plateau_{metric}"] = ms(x[:, -k:].mean(1))
        mean_curve = x.mean(0)
        out[f"convergence_step_{metric}"] = (
            None if torch.isnan(mean_curve).any() else convergence_step(mean_curve))
    out["cumulative_reward"] = ms(data["cumulative_reward"][:, -1])
    return out


# ------------------------------------------------------------------ the run
@dataclass
class FigureRun:
    """What :func:`reproduce` did for one figure.

    Attributes:
        figure: the spec; folder: ``DIR/<figure>``; data: the loaded units.
        computed: units run in this call; reused: units found finished.
        seconds: wall time of this call for the figure; unit_seconds: recorded compute
            time of every unit (also of reused ones, from their first run).
    """

    figure: Figure
    folder: Path
    data: list[UnitData]
    computed: list[Unit]
    reused: list[Unit]
    seconds: float
    unit_seconds: dict[str, float]

    @property
    def png(self) -> Path:
        return self.folder / "figure.png"


def _resolve(names: Iterable[str] | str | None) -> list[str]:
    if names is None or names == "all":
        return list(FIGURE_NAMES)
    names = [names] if isinstance(names, str) else list(names)
    out: list[str] = []
    for n in names:
        if n == "all":
            out.extend(FIGURE_NAMES)
        elif n in FIGURE_NAMES:
            out.append(n)
        else:
            raise ValueError(f"unknown figure {n!r}; choose from {', '.join(FIGURE_NAMES)} or all")
    return list(dict.fromkeys(out))


def estimate_units(units: Iterable[tuple[Unit, ModelConfig, dict[str, str]]], seeds: int,
                   *, force: bool = False, where: str = "this run"):
    """Memory (the largest unit) and time (all units) of running ``units``, each given
    with its model file and how its settings are named in messages (``label`` of
    :func:`~pfhdp_torch.resources.estimate_interaction`), as an
    :class:`~pfhdp_torch.resources.Estimate`. Each game is checked before it is built
    (:func:`~pfhdp_torch.resources.check_game`, unless ``force``; refused as ``where``)."""
    from ..resources import Estimate, check_game, estimate_interaction, tracker_factor

    est, games = Estimate(), {}
    for u, cfg, label in units:
        key = json.dumps([cfg.name, cfg.game, cfg.reward], sort_keys=True)
        if key not in games:
            check_game(cfg, force=force, where=where)
            games[key] = cfg.build_game()
        d0 = u.algo == "pfhdp-d0"
        tracked = u.algo in ("pfhdp", "pfhdp-d0")
        est.merge(estimate_interaction(
            games[key], depth_h=0 if d0 else cfg.human.depth,
            depth_r=0 if d0 else cfg.robot_depth,
            num_particles=cfg.tracker.num_particles if tracked else 0,
            episodes=seeds, steps=u.steps,
            tracker_factor=tracker_factor(cfg.tracker, u.steps) if tracked else 1.0,
            label=label))
    return est


def estimate_reproduce(names: Iterable[str] | str | None = "all", *,
                       seeds: int | Sequence[int] = 10, smoke: bool = False,
                       force: bool = False):
    """Memory (the largest unit) and time (all units) of :func:`reproduce`, as a
    :class:`~pfhdp_torch.resources.Estimate`; settings are named as ``--seeds``."""
    n = seeds if isinstance(seeds, int) else len(list(seeds))
    specs = figures(smoke=smoke)
    items, seen = [], set()
    for name in _resolve(names):
        for u in specs[name].units:
            if u not in seen:
                seen.add(u)
                items.append((u, unit_config(u), {
                    "seeds": "--seeds", "depth": f"depth of {u.model}",
                    "num_particles": f"num_particles of {u.model}",
                    "steps": f"steps of Fig. {name}"}))
    return estimate_units(items, n, force=force, where="pfhdp reproduce")


def reproduce(
    names: Iterable[str] | str | None = "all",
    *,
    out: str | Path,
    seeds: int | Sequence[int] = 10,
    smoke: bool = False,
    progress: bool = True,
    on_unit_done: Callable[[Unit, Path], None] | None = None,
    executor=None,
) -> dict[str, FigureRun]:
    """Run (or resume) the experiments of the given figures and draw them.

    Args:
        names: figure names (``"2a"`` … ``"4b"``) or ``"all"``.
        out: the output folder ``DIR`` (module docstring).
        seeds: a number of seeds (0 … n−1) or the seeds themselves.
        smoke: small sizes to check the pipeline (:func:`~.figures.figures`).
        progress: show a progress bar per figure (stderr).
        on_unit_done: called after each unit file is written (tests use it to stop a run).
        executor: where the units run: :class:`LocalExecutor` (default) or
            :class:`~.executors.RayExecutor` (not yet entered; this call enters and
            leaves it). The files are the same bytes either way.
    Returns:
        ``{figure name: FigureRun}``; the claims table is written to ``DIR/claims.md``.
    """
    from .claims import evaluate_claims, write_claims

    order = _resolve(names)
    seed_list = list(range(seeds)) if isinstance(seeds, int) else [int(s) for s in seeds]
    if not seed_list:
        raise ValueError("need at least one seed")
    out = Path(out)
    if smoke:
        refuse_smoke_over_full_run(out)
    remove_stale_temporaries(out)
    specs = figures(smoke=smoke)
    check = UnitVerifier(seed_list)
    executor = LocalExecutor() if executor is None else executor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    runs: dict[str, FigureRun] = {}
    try:
        with executor:
            for name in order:
                runs[name] = _reproduce_figure(specs[name], out, seed_list, smoke, check,
                                               executor, progress, on_unit_done)
        available = {}
        for n in FIGURE_NAMES:
            paths = [unit_path(out, u, seed_list, getattr(executor, "device", None))
                     for u in specs[n].units]
            if all(check.intact(u, p, note=False) for u, p in zip(specs[n].units, paths)):
                available[n] = [load_unit(p, u) for u, p in zip(specs[n].units, paths)]
        write_claims(out, evaluate_claims(available, specs))
    finally:
        torch.set_num_threads(threads)
    return runs


def refuse_smoke_over_full_run(out: Path, names: Iterable[str] = FIGURE_NAMES) -> None:
    """Refuse a smoke run into a folder that holds a full run of one of ``names``: it would
    replace that figure's files and ``claims.md`` with the smoke sizes'.

    Raises:
        OutputPathError: naming the folder and the figure.
    """
    for name in names:
        manifest = out / name / "manifest.json"
        try:
            smoke = json.loads(manifest.read_text()).get("smoke", True)
        except (OSError, ValueError, AttributeError):
            continue  # no figure here (or not one this runner wrote): nothing to lose
        if smoke is False:
            raise OutputPathError(
                f"{str(out)!r} holds the full run of Fig. {name} ({manifest}); a "
                "--smoke run there would replace its figures and claims.md; give the smoke "
                f"run its own folder (e.g. {str(out)!r} + '-smoke')")


def progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm bar on stderr, shown only on a terminal (no bars in logs)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", file=sys.stderr,
                disable=True if (not enabled or total == 0) else None, leave=True,
                dynamic_ncols=True)


def _reproduce_figure(fig: Figure, out: Path, seeds: list[int], smoke: bool,
                      check: UnitVerifier, executor, progress: bool, on_unit_done) -> FigureRun:
    """Compute the missing units of one figure, then write its files."""
    from .plots import draw_figure

    t0 = time.perf_counter()
    paths = [unit_path(out, u, seeds, getattr(executor, "device", None)) for u in fig.units]
    # the model files as read now: what the units run with and what the manifest records
    cfgs = {u.key: unit_config(u) for u in fig.units}
    todo = [UnitJob(u, cfgs[u.key], p) for u, p in zip(fig.units, paths)
            if not check.intact(u, p)]
    reused = [u for u, p in zip(fig.units, paths) if check.known[p] is None]
    with progress_bar(sum(j.unit.steps for j in todo), f"Fig. {fig.name}", progress) as bar:
        run_units(todo, seeds, executor=executor, progress=bar.update,
                  on_unit_done=on_unit_done)
    for job in todo:
        check.known[job.path] = None
    data = [load_unit(p, u) for u, p in zip(fig.units, paths)]
    unit_seconds = dict(zip([u.key for u in fig.units], recorded_seconds(paths)))
    _write_figure(out / fig.name, fig, data, paths, seeds, smoke, draw_figure,
                  {u.model: cfgs[u.key] for u in fig.units})
    seconds = time.perf_counter() - t0
    computed = [j.unit for j in todo]
    atomic_write(out / fig.name / "timings.json", json_bytes(
        {"units": unit_seconds, "this_run_seconds": round(seconds, 3),
         "computed_this_run": [u.key for u in computed], **executor.describe()}))
    return FigureRun(fig, out / fig.name, data, computed, reused, seconds, unit_seconds)


def recorded_seconds(paths: Sequence[Path], key: str = "seconds") -> list[float | None]:
    """Recorded compute time of each unit file (also of reused ones, from their first run):
    ``key`` ``"seconds"`` (wall) or ``"cpu_seconds"`` (CPU time of the unit's thread)."""
    out = []
    for p in paths:
        tp = p.with_suffix(".time.json")
        out.append(json.loads(tp.read_text()).get(key) if tp.exists() else None)
    return out


def _write_figure(folder: Path, fig: Figure, data: list[UnitData], paths: list[Path],
                  seeds: list[int], smoke: bool, draw_figure, cfgs: dict) -> None:
    """metrics.csv, summary.json, manifest.json and figure.png of one figure; ``cfgs``:
    ``{model: ModelConfig}`` as the units were given them."""
    texts = [p.read_bytes() for p in paths]
    header, _, _ = texts[0].partition(b"\n")
    body = b"".join(t.partition(b"\n")[2] for t in texts)
    manifest = {
        "figure": fig.name,
        "caption": fig.caption,
        "kind": fig.kind,
        "metric": fig.metric,
        "notes": list(fig.notes),
        "smoke": smoke,
        "seeds": seeds,
        "protocol": {
            m: {"gamma": c.game.get("gamma"), "steps": sorted({u.steps for u in fig.units
                                                               if u.model == m}),
                "num_particles": c.tracker.num_particles, "beta_file": c.human.beta,
                "depth": c.human.depth, "prior_concentration": c.tracker.prior_concentration}
            for m, c in cfgs.items()},
        "units": [
            {"key": u.key, "model": u.model, "algo": u.algo, "beta": d.beta, "steps": u.steps,
             "init": u.init, "file": os.path.relpath(p, folder),
             "sha256": hashlib.sha256(t).hexdigest(),
             "algo_settings": _baseline_settings(u.algo)}
            for u, d, p, t in zip(fig.units, data, paths, texts)],
        "model_files": {m: c.to_toml() for m, c in cfgs.items()},
        "versions": package_versions(),
        "git": git_state(),
        "torch_num_threads": 1,
    }
    buf = io.BytesIO()
    draw_figure(fig, data, buf)
    contents = {"metrics.csv": header + b"\n" + body,
                "summary.json": json_bytes([summarize_unit(d) for d in data]),
                "manifest.json": json_bytes(manifest), "figure.png": buf.getvalue()}
    # the four files of a figure are replaced together (write_outputs), never a mix
    write_outputs(folder, {name: (lambda p, b=b: p.write_bytes(b))
                           for name, b in contents.items()})
