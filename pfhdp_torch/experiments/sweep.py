"""Sweeps: a grid over model-file keys, models, algorithms and seeds (``pfhdp sweep``).

A sweep spec (TOML; docs/sweeps.md, example ``sweeps/example.toml``)::

    name = "beta-depth"                 # default: the file name
    seeds = 4                           # n (seeds 0 … n−1) or a list of seeds; default 10
    steps = 50                          # T; default: each model file's run.steps
    [grid]                              # the grid is the product of these lists
    model = ["chefworld-4x3"]           # model names (models/) or files (relative to the spec)
    algo = ["pfhdp", "pfhdp-d0"]        # default ["pfhdp"]
    "human.beta" = [0.5, 1.0, 5.0]      # any model-file key "section.key" …
    tracker.num_particles = [50, 100]   # … quoted or as a dotted TOML key
    [resources]                         # per Ray task (the local executor ignores them)
    num_cpus = 1
    memory_mb = 2000
    num_gpus = 0

Every point of the grid is a *unit* of the reproduce runner (:mod:`.runner`): its model
file with the point's keys set (validated like a model file), one algorithm, all seeds
as one batch, written to ``DIR/units/<unit>-<hash>.csv`` where the hash covers everything
its numbers depend on. A sweep that stopped (Ctrl-C, a unit that raised, a killed
process) resumes with the same command and recomputes only what is missing; the files
are the same bytes whichever executor ran the units.

Outputs in ``DIR`` (written together, all or nothing, from the unit files):

- ``steps.csv`` — one row per unit and step: the unit's grid values and, per metric,
  mean and standard error over seeds;
- ``summary.csv`` — one row per unit: final and plateau (last 10 % of steps) values,
  mean ± s.e. over seeds, convergence steps, final cumulative reward;
- ``summary.png`` — mean b_R(θ̂) per unit over steps, and its plateau ± s.e.;
- ``manifest.json`` — the spec, seeds, every unit with its file and SHA-256, the model
  files, package versions and git commit;
- ``timings.json`` — compute time per unit and the executor (not part of the results).
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import math
import os
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path

import tomllib
import torch

from .._argtypes import SEED_MAX, SEED_MIN
from ..config import (
    HumanConfig,
    ModelConfig,
    RobotConfig,
    RunConfig,
    TrackerConfig,
    load_model,
    resolve_model_path,
)
from ..errors import ModelFileError, PFHDPError, ResourceLimitError
from ..metrics import mean_se
from ..outputs import atomic_write, json_bytes, write_outputs
from ..resources import Estimate, check_game, check_limits, estimate_steps
from .figures import Unit
from .runner import (
    CSV_COLUMNS,
    LocalExecutor,
    UnitData,
    UnitJob,
    UnitVerifier,
    estimate_units,
    git_state,
    load_unit,
    model_with_overrides,
    package_versions,
    progress_bar,
    recorded_seconds,
    remove_stale_temporaries,
    run_units,
    summarize_unit,
    unit_path,
)

__all__ = [
    "SPEC_KEYS",
    "SweepCell",
    "SweepRun",
    "SweepSpec",
    "SweepSpecError",
    "estimate_sweep",
    "load_sweep",
    "parse_sweep",
    "print_summary",
    "sweep",
]

#: top-level keys of a sweep spec
SPEC_KEYS = ("name", "seeds", "steps", "grid", "resources")
#: model-file sections a grid key can name, with their keys (``game``: the model's own)
_SECTIONS = {"human": HumanConfig, "robot": RobotConfig, "tracker": TrackerConfig,
             "run": RunConfig}
#: ``[resources]`` keys: (Ray's name, minimum, strict)
_RESOURCES = {"num_cpus": ("num_cpus", 0, True), "num_gpus": ("num_gpus", 0, False),
              "memory_mb": ("memory", 0, True)}
#: per-step metrics of the unit files summarised in ``steps.csv``
STEP_METRICS = ("reward", "cumulative_reward", "belief_true", "discrepancy", "difference",
                "ess")


class SweepSpecError(PFHDPError, ValueError):
    """A sweep spec is malformed; the message names the file and the key."""


@dataclass(frozen=True)
class SweepCell:
    """One point of the grid: its values (``{"model": …, "algo": …, "human.beta": …}``),
    its unit and the unit's model file (overrides applied)."""

    values: dict
    unit: Unit
    cfg: ModelConfig


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep spec (module docstring).

    Attributes:
        axes: ``{"model": […], "algo": […], "section.key": […]}`` in file order.
        resources: per task, in Ray's names (``num_cpus``, ``num_gpus``, ``memory`` bytes).
        cells: the grid's points, models outermost, then algorithms, then the keys in
            file order (the last varies fastest).
        model_files: ``{[grid] model entry: its model file as TOML}``, as read when the spec
            was loaded: what the units run with, and what the manifest records (a file
            edited during the sweep changes neither).
    """

    name: str
    path: Path | None
    text: str
    seeds: tuple[int, ...]
    steps: int | None
    axes: dict
    resources: dict
    cells: tuple[SweepCell, ...]
    model_files: dict = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        """The model-file keys of the grid (``axes`` less ``model`` and ``algo``)."""
        return [k for k in self.axes if k not in ("model", "algo")]


# ------------------------------------------------------------------ parsing
def load_sweep(path: str | Path, *, force: bool = False) -> SweepSpec:
    """Read and validate a sweep spec file (``force``: as :func:`parse_sweep`).

    Raises:
        SweepSpecError: naming the file and the key that is wrong.
        ResourceLimitError: the grid is too large to run (:func:`parse_sweep`).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepSpecError(f"sweep spec {str(path)!r}: cannot read: "
                             f"{getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepSpecError(f"{path}: not valid TOML: {exc}") from None
    return parse_sweep(data, path=path, text=text, force=force)


def parse_sweep(data: dict, *, path: Path | None = None, text: str = "",
                force: bool = False) -> SweepSpec:
    """Validate a sweep spec dictionary (as parsed from TOML) and expand its grid.

    Before the grid is expanded its units are counted: a grid whose per-step overhead
    alone (:func:`~pfhdp_torch.resources.estimate_steps`) is above the time limit is
    refused (``ResourceLimitError``) unless ``force``."""
    where = str(path) if path else "<sweep>"

    def fail(msg: str):
        raise SweepSpecError(f"{where}: {msg}")

    for key in data:
        if key not in SPEC_KEYS:
            fail(f"unknown top-level key {key!r}; expected one of {', '.join(SPEC_KEYS)}")
    name = data.get("name", path.stem if path else "sweep")
    if not isinstance(name, str) or not name.strip():
        fail(f"name must be a non-empty string, got {name!r}")
    seeds = _seeds(data.get("seeds", 10), fail)
    steps = data.get("steps")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int)
                              or steps < 1):
        fail(f"steps must be an integer ≥ 1, got {steps!r}")
    axes = _axes(data.get("grid"), fail)
    if steps is not None and "run.steps" in axes:
        fail("give the number of steps once: top-level steps or [grid] run.steps, not both")
    resources = _resources(data.get("resources", {}), fail)
    base = {m: _base_model(m, path, fail) for m in axes["model"]}
    _check_grid_size(axes, base, steps, where, force)
    cells = _expand(axes, base, steps, fail, force)
    return SweepSpec(name=name, path=path, text=text, seeds=seeds, steps=steps, axes=axes,
                     resources=resources, cells=cells,
                     model_files={m: c.to_toml() for m, c in base.items()})


def _check_grid_size(axes: dict, base: dict, steps: int | None, where: str,
                     force: bool) -> None:
    """Refuse a grid too large to run, from its size alone (before it is expanded)."""
    per_model = math.prod(len(v) for k, v in axes.items() if k != "model")
    listed = [v for v in axes.get("run.steps", ())  # (the values are checked later)
              if isinstance(v, int) and not isinstance(v, bool) and v >= 1]
    shortest = min(listed) if listed else None
    est = Estimate()
    for m, cfg in base.items():
        T = steps or shortest or cfg.run.steps
        est.merge(estimate_steps(per_model, int(T), f"{per_model} units of model {m!r} × "
                                 f"{T} steps in the grid of {where}"))
    check_limits(est, force=force, where="pfhdp sweep")


def _seeds(v, fail) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        if v < 1:
            fail(f"seeds must be a number of seeds ≥ 1 or a list of seeds, got {v!r}")
        return tuple(range(v))
    if not isinstance(v, list) or not v:
        fail(f"seeds must be a number of seeds ≥ 1 or a non-empty list of seeds, got {v!r}")
    for s in v:
        if isinstance(s, bool) or not isinstance(s, int) or not SEED_MIN <= s <= SEED_MAX:
            fail(f"seeds: {s!r} is not a seed (an integer in [-2**63, 2**63 - 1])")
    dup = sorted({s for s in v if v.count(s) > 1})
    if dup:
        fail(f"seeds: {dup} listed more than once")
    return tuple(v)


def _flatten(grid: dict, fail, prefix: str = "") -> dict:
    """``{"human": {"beta": […]}}`` (a dotted TOML key) as ``{"human.beta": […]}``."""
    out = {}
    for k, v in grid.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            sub = _flatten(v, fail, key + ".")
        else:
            sub = {key: v}
        for kk, vv in sub.items():
            if kk in out:
                fail(f"[grid] {kk!r} is given twice")
            out[kk] = vv
    return out


def _axes(grid, fail) -> dict:
    if grid is None:
        fail("needs a [grid] table with at least a 'model' key (a list of models)")
    if not isinstance(grid, dict):
        fail(f"[grid] must be a table, got {grid!r}")
    flat = _flatten(grid, fail)
    if "model" not in flat:
        fail("[grid] needs a 'model' key: a list of model names or files")
    flat.setdefault("algo", ["pfhdp"])
    axes = {"model": flat.pop("model"), "algo": flat.pop("algo"), **flat}
    for key, values in axes.items():
        if not isinstance(values, list):
            fail(f"[grid] {key!r} must be a list of values (e.g. [{_show(values)}]), "
                 f"got {values!r}")
        if not values:
            fail(f"[grid] {key!r} is an empty list: the grid would have no units; give "
                 "at least one value")
        seen = []
        for v in values:
            if isinstance(v, (dict, list)):
                fail(f"[grid] {key!r}: values must be numbers, strings or booleans, got {v!r}")
            if v in seen:  # 1 and 1.0 are the same value of a model-file key
                fail(f"[grid] {key!r}: {v!r} is listed more than once")
            seen.append(v)
    _check_names(axes, fail)
    return axes


def _check_names(axes: dict, fail) -> None:
    from ..simulate import ALGOS

    for m in axes["model"]:
        if not isinstance(m, str):
            fail(f"[grid] 'model': {m!r} is not a model name or file")
    for a in axes["algo"]:
        if a not in ALGOS:
            fail(f"[grid] 'algo': unknown algorithm {a!r}; choose from {', '.join(sorted(ALGOS))}")
    for key in axes:
        if key in ("model", "algo"):
            continue
        section, dot, name = key.partition(".")
        if not dot or "." in name:
            fail(f"[grid] unknown key {key!r}: expected 'model', 'algo' or a model-file key "
                 "'section.key' (e.g. 'human.beta')")
        if section == "game":
            if name == "env":
                fail("[grid] 'game.env' cannot be swept: list the models under 'model'")
            continue
        if section not in _SECTIONS:
            fail(f"[grid] unknown key {key!r}: no model-file section [{section}]; expected "
                 f"one of game, {', '.join(_SECTIONS)}")
        allowed = [f.name for f in fields(_SECTIONS[section])]
        if name not in allowed:
            fail(f"[grid] unknown key {key!r}: [{section}] has no key {name!r}; expected "
                 f"one of {', '.join(allowed)}")


def _resources(raw, fail) -> dict:
    if not isinstance(raw, dict):
        fail(f"[resources] must be a table, got {raw!r}")
    out = {}
    for key, v in raw.items():
        if key not in _RESOURCES:
            fail(f"[resources] unknown key {key!r}; expected one of {', '.join(_RESOURCES)}")
        ray_name, lo, strict = _RESOURCES[key]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
            and (v > lo if strict else v >= lo)
        if not ok:
            fail(f"[resources] {key} must be a number {'>' if strict else '≥'} {lo}, got {v!r}")
        out[ray_name] = int(v * 2**20) if key == "memory_mb" else v
    return out


def _base_model(model: str, spec_path: Path | None, fail) -> ModelConfig:
    """The model file of a ``[grid] model`` entry; a file name is taken relative to the
    spec's folder."""
    ref = model
    if spec_path is not None and model.endswith(".toml") and not Path(model).is_absolute():
        ref = str(spec_path.parent / model)
    try:
        resolve_model_path(ref)
        return load_model(ref)
    except ModelFileError as exc:
        fail(f"[grid] 'model' {model!r}: {exc}")


def _show(v) -> str:
    return f"{v:g}" if isinstance(v, float) else repr(v) if isinstance(v, str) else str(v)


def _override_cfg(cfg: ModelConfig, overrides, fail, what: str,
                  force: bool = False) -> ModelConfig:
    try:
        out = model_with_overrides(cfg, overrides)
        if any(k.startswith("game.") for k, _ in overrides):
            check_game(out, force=force, where=f"pfhdp sweep ({what})")
            out.build_game()  # the [game] keys are checked by the game's builder
        return out
    except ResourceLimitError:
        raise
    except (ModelFileError, TypeError, ValueError) as exc:
        fail(f"[grid] {what}: {exc}")


def _expand(axes: dict, base: dict, steps: int | None, fail,
            force: bool = False) -> tuple[SweepCell, ...]:
    """Every point of the grid, each key's values checked on their own first (so that the
    message names the key), then every combination."""
    keys = [k for k in axes if k not in ("model", "algo")]
    for m, cfg in base.items():
        for k in keys:
            section, _, name = k.partition(".")
            if section == "game" and name not in cfg.game:
                fail(f"[grid] unknown key {k!r}: the [game] section of model {m!r} "
                     f"({cfg.path}) has no key {name!r}; it has {', '.join(cfg.game)}")
            for v in axes[k]:
                _override_cfg(cfg, [(k, v)], fail, f"{k!r} = {_show(v)} for model {m!r}",
                              force)
    cells = []
    for m in axes["model"]:
        model_ref = str(Path(base[m].path).resolve()) if m.endswith(".toml") else m
        for combo in itertools.product(*(axes[k] for k in keys)):
            overrides = tuple(zip(keys, combo))
            shown = ", ".join(f"{k} = {_show(v)}" for k, v in overrides)
            cfg = _override_cfg(base[m], overrides, fail, f"the combination {shown} for "
                                f"model {m!r}", force) if overrides else base[m]
            T = steps if steps is not None else cfg.run.steps
            for a in axes["algo"]:
                unit = Unit(model_ref, a, T, overrides=overrides)
                cells.append(SweepCell({"model": m, "algo": a, **dict(overrides)}, unit, cfg))
    # models outermost, then algorithms, then the keys (the last fastest)
    order = {a: i for i, a in enumerate(axes["algo"])}
    models = {m: i for i, m in enumerate(axes["model"])}
    cells.sort(key=lambda c: (models[c.values["model"]], order[c.values["algo"]]))
    return tuple(cells)


def estimate_sweep(spec: SweepSpec, *, force: bool = False):
    """Memory (the largest unit) and time (all units) of :func:`sweep`
    (:class:`~pfhdp_torch.resources.Estimate`), naming the spec's keys in messages."""
    where = spec.path or spec.name
    label = {"seeds": f"seeds of {where}", "steps": f"steps of {where}",
             "depth": "human.depth", "num_particles": "tracker.num_particles"}
    return estimate_units([(c.unit, c.cfg, label) for c in spec.cells], len(spec.seeds),
                          force=force, where="pfhdp sweep")


# ------------------------------------------------------------------ the run
@dataclass
class SweepRun:
    """What :func:`sweep` did.

    Attributes:
        spec: the sweep; folder: ``DIR``; data: every unit read back, in ``spec.cells``
            order; computed / reused: units run in this call / found finished;
        seconds: wall time of this call; files: ``{name: path}`` of the result files.
    """

    spec: SweepSpec
    folder: Path
    data: list[UnitData]
    computed: list[Unit]
    reused: list[Unit]
    seconds: float
    files: dict[str, Path]


def sweep(spec: SweepSpec | str | Path, *, out: str | Path, executor=None,
          progress: bool = True, on_unit_done=None) -> SweepRun:
    """Run (or resume) a sweep and write its tables and plot (module docstring).

    Args:
        spec: a :class:`SweepSpec` or the path of a spec file.
        out: the output folder ``DIR``.
        executor: :class:`~.runner.LocalExecutor` (default) or
            :class:`~.executors.RayExecutor` (not yet entered; this call enters and
            leaves it). The result files are the same bytes either way.
        progress: a progress bar on stderr (on a terminal).
        on_unit_done: ``f(unit, path)`` after each unit file is written.
    Raises:
        UnitsFailed: when units raised (after all others were written).
    """
    spec = spec if isinstance(spec, SweepSpec) else load_sweep(spec)
    out = Path(out)
    t0 = time.perf_counter()
    remove_stale_temporaries(out)
    seeds = list(spec.seeds)
    check = UnitVerifier(seeds)
    device = getattr(executor, "device", None)
    paths = [unit_path(out, c.unit, seeds, device) for c in spec.cells]
    todo = [UnitJob(c.unit, c.cfg, p) for c, p in zip(spec.cells, paths)
            if not check.intact(c.unit, p)]
    reused = [c.unit for c, p in zip(spec.cells, paths) if check.known[p] is None]
    executor = LocalExecutor() if executor is None else executor
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t_start = time.perf_counter()
        with executor:
            describe = {**executor.describe(),
                        "executor_start_seconds": round(time.perf_counter() - t_start, 3)}
            with progress_bar(sum(j.unit.steps for j in todo), f"sweep {spec.name}",
                              progress) as bar:
                finished = []

                def done(unit, path):
                    finished.append(unit)
                    bar.set_postfix_str(f"{len(finished)}/{len(todo)} units")
                    if on_unit_done is not None:
                        on_unit_done(unit, path)

                run_units(todo, seeds, executor=executor, progress=bar.update,
                          on_unit_done=done)
        data = [load_unit(p, c.unit) for c, p in zip(spec.cells, paths)]
        files = _write_results(out, spec, data, paths)
    finally:
        torch.set_num_threads(threads)
    seconds = time.perf_counter() - t0
    computed = [j.unit for j in todo]
    atomic_write(out / "timings.json", json_bytes(
        {"units": dict(zip([p.stem for p in paths], recorded_seconds(paths))),
         "units_cpu": dict(zip([p.stem for p in paths], recorded_seconds(paths, "cpu_seconds"))),
         "this_run_seconds": round(seconds, 3),
         "computed_this_run": [j.path.stem for j in todo], **describe}))
    return SweepRun(spec, out, data, computed, reused, seconds, files)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v).lower() if isinstance(v, bool) else str(v)


def _csv_bytes(header: list[str], rows: list[list]) -> bytes:
    buf = io.StringIO(newline="")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows([[_fmt(v) for v in r] for r in rows])
    return buf.getvalue().encode()


def _steps_table(spec: SweepSpec, data: list[UnitData], paths: list[Path]) -> bytes:
    """One row per unit and step: grid values, seeds, and per metric mean and s.e."""
    header = ["unit", *spec.axes, "seeds", "step"]
    header += [f"{m}_{s}" for m in STEP_METRICS for s in ("mean", "se")]
    rows = []
    for c, d, p in zip(spec.cells, data, paths):
        stats = []
        for m in STEP_METRICS:
            mu, se = mean_se(d[m])  # over seeds: [time] each
            stats += [mu.tolist(), se.tolist()]
        head = [p.stem, *(c.values[k] for k in spec.axes), len(d.seeds)]
        for t in range(d[STEP_METRICS[0]].shape[1]):
            rows.append([*head, t, *(col[t] for col in stats)])
    return _csv_bytes(header, rows)


def _summary_rows(spec: SweepSpec, data: list[UnitData], paths: list[Path]
                  ) -> tuple[list[str], list[list], list[dict]]:
    """The per-unit summary (runner's final / plateau values) as CSV rows and records."""
    records = []
    for c, d, p in zip(spec.cells, data, paths):
        s = summarize_unit(d)
        records.append({"unit": p.stem, "values": c.values,
                        **{k: v for k, v in s.items() if k not in ("unit", "algo", "model")}})
    stat_keys = [k for k in records[0] if k not in ("unit", "values", "beta", "steps",
                                                    "seeds")]
    header = ["unit", *spec.axes, "beta", "steps", "seeds"]
    for k in stat_keys:
        header += [f"{k}_mean", f"{k}_se"] if isinstance(records[0][k], dict) else [k]
    rows = []
    for r in records:
        row = [r["unit"], *(r["values"][k] for k in spec.axes), r["beta"], r["steps"],
               r["seeds"]]
        for k in stat_keys:
            row += [r[k]["mean"], r[k]["se"]] if isinstance(r[k], dict) else [r[k]]
        rows.append(row)
    return header, rows, records


def _write_results(out: Path, spec: SweepSpec, data: list[UnitData], paths: list[Path]
                   ) -> dict[str, Path]:
    texts = [p.read_bytes() for p in paths]
    header, rows, records = _summary_rows(spec, data, paths)
    manifest = {
        "sweep": spec.name,
        "spec_file": str(spec.path) if spec.path else None,
        "spec": spec.text,
        "seeds": list(spec.seeds),
        "axes": spec.axes,
        "resources": spec.resources,
        "columns": list(CSV_COLUMNS),
        "units": [{"unit": p.stem, "key": c.unit.key, "values": c.values,
                   "steps": c.unit.steps, "file": os.path.relpath(p, out),
                   "sha256": hashlib.sha256(t).hexdigest()}
                  for c, p, t in zip(spec.cells, paths, texts)],
        "model_files": dict(spec.model_files),
        "versions": package_versions(),
        "git": git_state(),
        "torch_num_threads": 1,
    }
    buf = io.BytesIO()
    _draw_summary(spec, data, records, buf)
    contents = {"steps.csv": _steps_table(spec, data, paths),
                "summary.csv": _csv_bytes(header, rows),
                "manifest.json": json_bytes(manifest),
                "summary.png": buf.getvalue()}
    return write_outputs(out, {name: (lambda p, b=b: p.write_bytes(b))
                               for name, b in contents.items()})


def _label(spec: SweepSpec, values: dict) -> str:
    """The grid values that vary across the sweep, e.g. ``pfhdp, human.beta=0.5``."""
    varying = [k for k, vs in spec.axes.items() if len(vs) > 1] or ["algo"]
    return ", ".join(str(values[k]) if k in ("model", "algo") else f"{k}={_show(values[k])}"
                     for k in varying)


def _draw_summary(spec: SweepSpec, data: list[UnitData], records: list[dict], path) -> None:
    """Left: mean b_R(θ̂) over steps per unit; right: its plateau, mean ± s.e."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [_label(spec, c.values) for c in spec.cells]
    n = len(data)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, max(3.6, 0.5 + 0.22 * n)),
                                   gridspec_kw={"width_ratios": [3, 2]})
    colors = [f"C{i % 10}" for i in range(n)]  # a unit has one colour in both panels
    for d, color in zip(data, colors):
        m, _ = mean_se(d["belief_true"])
        ax1.plot(torch.arange(1, m.shape[0] + 1), m, lw=1.2, color=color)
    ax1.set_xlabel("interaction steps")
    ax1.set_ylabel(r"$b_R(\hat\theta)$, mean over seeds")
    ax1.grid(alpha=0.3)
    for i, (r, color) in enumerate(zip(records, colors)):
        p = r["plateau_belief_true"]
        if p["mean"] is not None:
            ax2.errorbar([p["mean"]], [i], xerr=[p["se"]], fmt="o", ms=3.5, capsize=2,
                         lw=0.8, color=color)
    ax2.set_yticks(range(n), labels, fontsize=7)
    ax2.set_ylim(n - 0.5, -0.5)
    ax2.set_xlabel(r"plateau $b_R(\hat\theta)$, mean ± s.e.")
    ax2.grid(alpha=0.3)
    fig.suptitle(f"sweep {spec.name}: {n} units, {len(spec.seeds)} seeds each", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)


def print_summary(run: SweepRun, file=None) -> None:
    """One line per unit: its grid values and plateau b_R(θ̂), mean ± s.e."""
    file = sys.stdout if file is None else file
    for c, d in zip(run.spec.cells, run.data):
        s = summarize_unit(d)["plateau_belief_true"]
        ms = "n/a" if s["mean"] is None else f"{s['mean']:.3f} ± {s['se']:.3f}"
        print(f"  {_label(run.spec, c.values)}: plateau b_R(θ̂) = {ms}", file=file)
