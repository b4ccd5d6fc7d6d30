"""Datasets of many games: trace files whose traces name their model, resolved to model
files by name (docs/datasets.md).

:func:`load_dataset` reads several trace files at once; each trace's ``model`` is looked
up as ``DIR/NAME.toml`` in the given folder, then as a model name (``./models``, then the
shipped ``models/``). Every model file is loaded and its game built once; a model that
cannot be found or built is reported at the trace's ``model`` field (file and line), and
nothing is loaded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from ..config import ModelConfig, load_model
from ..errors import FitError, ModelFileError
from .traces import TraceSet, read_traces

__all__ = ["Dataset", "common_setting", "load_dataset", "model_finder"]


@dataclass
class Dataset:
    """Traces of one or several games with the model file of each game.

    Attributes:
        traces: the :class:`~.traces.TraceSet` (``traces.games`` keyed by model name).
        configs: ``{model name: ModelConfig}`` for every game in the set.
    """

    traces: TraceSet
    configs: dict[str, ModelConfig]


def model_finder(models_dir: str | Path | None = None):
    """``name → ModelConfig``: ``models_dir/NAME.toml`` first, then the model name (see
    :func:`~pfhdp_torch.config.resolve_model_path`)."""
    folder = None if models_dir is None else Path(models_dir)
    if folder is not None and not folder.is_dir():
        raise ModelFileError(f"--models: {str(folder)!r} is not a folder")

    def find(name: str) -> ModelConfig:
        if folder is not None:
            cand = folder / f"{name}.toml"
            if cand.is_file():
                return load_model(cand)
        try:
            return load_model(name)
        except ModelFileError as exc:
            if folder is not None and str(exc).startswith("no model named"):
                raise ModelFileError(f"neither {folder / (name + '.toml')} nor a model "
                                     f"named {name!r} in models/ exists") from None
            raise
    return find


def load_dataset(paths, *, models_dir: str | Path | None = None,
                 model: str | Path | ModelConfig | None = None, format: str | None = None,
                 dtype: torch.dtype | None = None,
                 check: Callable[[ModelConfig], None] | None = None) -> Dataset:
    """Read trace files whose traces may span several games.

    Args:
        paths: one trace file or several (JSON Lines or CSV, docs/traces.md).
        models_dir: a folder of model files; each trace's ``model`` names one
            (``DIR/NAME.toml``, else a model in ``models/``).
        model: instead, the one model file every trace was recorded on (a trace naming
            another model is an error, as for a single file).
        format: ``"jsonl"`` / ``"csv"`` to override the suffix.
        dtype: build the games in this floating type.
        check: called with each model file before its game is built (e.g. a resource
            guard, :func:`~pfhdp_torch.resources.check_game`); it raises to refuse.
    Traces that leave ``action_r`` out (allowed on games whose transitions ignore it, e.g.
    observer games) get the model file's acting robot's actions replayed
    (:func:`~.replay.replay_robot_actions`); ``traces.notes`` says so.

    Raises:
        TraceFileError: problems in the files, or a model that cannot be loaded (at the
            trace's ``model`` field); nothing is loaded then.
    """
    if model is not None and models_dir is not None:
        raise ValueError("give either one model or a models folder, not both")
    if model is not None:
        cfg = model if isinstance(model, ModelConfig) else load_model(model)
        if check is not None:
            check(cfg)
        game = cfg.build_game(dtype)
        ts = read_traces(paths, game, model_name=cfg.name, format=format,
                         robot=lambda _key: _replay_robot(cfg, game))
        return Dataset(ts, {next(iter(ts.games)): cfg})
    find = model_finder(models_dir)
    configs: dict[str, ModelConfig] = {}

    def game_of(name: str):
        cfg = find(name)
        if check is not None:
            check(cfg)
        game = cfg.build_game(dtype)
        configs[name] = cfg
        return game

    games: dict = {}

    def game_kept(name: str):
        games[name] = game_of(name)
        return games[name]

    ts = read_traces(paths, models=game_kept, format=format,
                     robot=lambda key: _replay_robot(configs[key], games[key]))
    return Dataset(ts, {k: configs[k] for k in ts.games})


def _replay_robot(cfg: ModelConfig, game):
    """The robot whose actions a trace without them is replayed with: the model file's
    acting robot (:func:`~pfhdp_torch.simulate.acting_robot`)."""
    from ..simulate import acting_robot

    return acting_robot(cfg, game)


def common_setting(configs: dict[str, ModelConfig], section: str, key: str):
    """The value of ``[section] key`` shared by every model file; a :class:`FitError`
    naming two files that disagree otherwise (one fit has one human model)."""
    vals = {name: getattr(getattr(cfg, section), key) for name, cfg in configs.items()}
    distinct = {}
    for name, v in vals.items():
        distinct.setdefault(v, name)
    if len(distinct) > 1:
        (v1, n1), (v2, n2) = list(distinct.items())[:2]
        w1, w2 = (str(configs[n].path or n) for n in (n1, n2))
        raise FitError(f"the model files disagree on [{section}] {key}: {w1} has "
                       f"{v1!r}, {w2} has {v2!r}; one fit uses one human model "
                       "(override it for all, e.g. fit-beta --depth)")
    return next(iter(distinct))
