"""Declarative model files (``models/*.toml``): a game plus human, robot and tracker settings.

A model file has the sections below; every key is optional except ``game.env``::

    name = "chefworld-4x3"                   # defaults to the file name
    [game]
    env = "chefworld-v0"                     # a registered id, or "tensors"
    num_recipes = 4                          # … keyword parameters of the builder
    num_ingredients = 3
    gamma = 0.9
    [human]
    beta = 1.0                               # β, Eq. 1
    depth = 1                                # d of the belief-space recursion
    robot_model = "soft"                     # her model of the robot in her planning:
                                             # "soft" (λ_R = robot.soft_rationality) or "argmax"
    [robot]
    beta_r = 1.0                             # β_R (defaults to human.beta)
    depth = 1                                # defaults to human.depth
    soft_rationality = 137.0                 # λ_R of the soft robot, Eq. 11 (absent: on the
                                             # game's scale, robot.soft_rationality_for)
    human_model = "boltzmann"                # or "rational"
    [tracker]
    num_particles = 100                      # N_b
    rejuvenation = "move"                    # "move" (resample-move), "jitter" or "none"
    kappa = 200.0                            # jitter κ (rejuvenation = "jitter"); 0: none
    jitter_floor = 1e-3
    move_every = 10                          # the first move after step 10, spacing ≥ 10
    move_growth = 3.0                        # spacing grows ×3 (moves after 10, 30, 90, …)
    move_steps = 1                           # MH iterations per move
    move_scale = 1.0                         # random-walk step / (2.38 / √(Θ − 1))
    ess_threshold = 1.0                      # resample when ESS < threshold · N_b
    prior_concentration = 0.0                # 0: flat Dirichlet prior
    human_guess = "default"                  # "random": b_H⁽⁰⁾ ~ flat Dirichlet per episode
    [run]
    steps = 200
    [reward]                                 # weights of the game's named reward features
    dish = 1.0                               # (CIRLGame.reward_feature_names), overriding
                                             # the env's defaults; without it the game's own
    [observer]                               # a learner who guesses θ (envs/observer.py):
    cost = 1.0                               # w of the feature observer.cost (0: literal)
    learner_cost = 1.0                       # what a wrong guess costs the acting learner

A maze (:func:`~pfhdp_torch.envs.make_maze`, docs/datasets.md) is ``env = "maze-v0"``
with ``layout = ["#####", "#S.G#", "#####"]`` and optional ``step_cost``, ``goal_reward``,
``slip``, ``allow_stay``, ``wall_moves`` (``"mask"``: a move into a wall is not offered,
the default; ``"stay"``: it leaves the person in place), ``gamma``, ``goals``/``starts``
(``[[row, col], …]``), tile costs in ``[game.tile_costs]`` (``a = 2.0``) and
``theta_tiles = ["a", "b"]`` with ``costly_tile_cost``. A feature name with a dot is a
dotted key in ``[reward]`` (``tile_cost.a = 2.0``, or quoted ``"tile_cost.a" = 2.0``).

With ``env = "tensors"`` the ``[game]`` section holds the tensors of
:meth:`CIRLGame.from_tensors` as nested arrays (``reward``, ``next_state`` (with
``next_prob`` for the sparse stochastic form) or ``transition``, optional ``terminal``,
``initial``, ``prior``, ``theta_features``, ``gamma``, and optionally
``reward_features`` [feature, state, action_h, action_r, theta] with
``reward_feature_names`` and ``reward_weights``, when ``reward`` may be left out, and
``action_mask_h`` [state, action_h] of booleans), validated the same way as a game built in
code.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import tomllib
import torch

from ._models import list_models, model_description, models_dir
from ._numerics import MAX_RATIONALITY
from .devices import resolve_device
from .errors import GameValidationError, ModelFileError
from .game import CIRLGame
from .planning.belief_q import DEFAULT_ROBOT_MODEL, ROBOT_MODELS, BeliefSpacePlanner
from .robot import REFERENCE_SOFT_RATIONALITY, soft_rationality_for

__all__ = [
    "HumanConfig",
    "ModelConfig",
    "RobotConfig",
    "RunConfig",
    "TrackerConfig",
    "ModelShadowWarning",
    "is_shipped_model",
    "list_models",
    "model_description",
    "load_model",
    "models_dir",
    "resolve_model_path",
]


@dataclass
class HumanConfig:
    beta: float = 1.0
    depth: int = 1
    robot_model: str = DEFAULT_ROBOT_MODEL


@dataclass
class RobotConfig:
    beta_r: float | None = None
    depth: int | None = None
    soft_rationality: float | None = None  # None: on the game's scale (ModelConfig.on_game_scale)
    human_model: str = "boltzmann"


#: tracker prior concentration c of Dirichlet(c · b_H⁽⁰⁾ + ε) for ``human_guess = "random"``
#: when the file leaves ``prior_concentration = 0`` (the value `pfhdp reproduce` uses)
RANDOM_GUESS_CONCENTRATION = 200.0


@dataclass
class TrackerConfig:
    """The ``[tracker]`` section: the human's belief-of-belief tracker (docs/model.md §2.5)."""

    num_particles: int = 100
    rejuvenation: str = "move"
    kappa: float = 200.0
    jitter_floor: float = 1e-3
    move_every: int = 10
    move_growth: float = 3.0
    move_steps: int = 1
    move_scale: float = 1.0
    ess_threshold: float = 1.0
    prior_concentration: float = 0.0
    human_guess: str = "default"

    def build(self, robot, **overrides):
        """The :class:`~pfhdp_torch.tracker.BeliefTracker` of this section for ``robot``
        (``overrides``: keyword arguments of the tracker that replace the section's)."""
        from .tracker import BeliefTracker, ResampleMove

        move, kappa = None, None
        if self.rejuvenation == "move":
            move = ResampleMove(every=self.move_every, growth=self.move_growth,
                                steps=self.move_steps, scale=self.move_scale)
        elif self.rejuvenation == "jitter":
            kappa = self.kappa or None
        conc = self.prior_concentration or None
        guess = "random" if self.human_guess == "random" else "given"
        if guess == "random" and conc is None:
            conc = RANDOM_GUESS_CONCENTRATION
        kw = dict(num_particles=self.num_particles, kappa=kappa, move=move,
                  jitter_floor=self.jitter_floor, prior_concentration=conc,
                  ess_threshold=self.ess_threshold, human_guess=guess)
        kw.update(overrides)
        return BeliefTracker(robot, **kw)


@dataclass
class RunConfig:
    steps: int = 200


@dataclass
class ObserverConfig:
    """The ``[observer]`` section: the game becomes an observer game
    (:func:`~pfhdp_torch.envs.observer_game`) whose learner guesses θ.

    Attributes:
        cost: w, the weight of the feature ``observer.cost``: what the learner's knowledge
            is worth to the human (0: a literal demonstrator).
        learner_cost: the price of a wrong guess in the *acting* learner's own Eq. 4
            utility (simulation, and replaying a_R for traces without it): > 0 makes it
            guess its most probable θ whatever w is, as a learner in a teaching
            experiment does; the human's model of the learner uses w.
    """

    cost: float = 1.0
    learner_cost: float = 1.0


@dataclass
class ModelConfig:
    """A loaded model file (see the module docstring for the format)."""

    name: str
    game: dict
    human: HumanConfig = field(default_factory=HumanConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    run: RunConfig = field(default_factory=RunConfig)
    path: Path | None = None
    #: ``[reward]``: weights by reward-feature name, over the game's own
    reward: dict[str, float] = field(default_factory=dict)
    #: ``[observer]``: the game with a learner that guesses θ (``None``: the env's game)
    observer: ObserverConfig | None = None
    #: ``[fit.priors]``: {parameter name: Prior} (:mod:`~pfhdp_torch.inference.params`)
    fit_priors: dict = field(default_factory=dict)

    def build_game(self, dtype: torch.dtype | None = None, *,
                   device: torch.device | str | None = None) -> CIRLGame:
        """The game of this model file, with floating tensors of ``dtype`` (default:
        torch's) on ``device`` (default: the CPU); every module built on it follows."""
        where = self.path or self.name
        if device is not None:
            device = resolve_device(device, where="build_game(device=…)")
        params = dict(self.game)
        env = params.pop("env")
        try:
            if env == "tensors":
                game = CIRLGame.from_tensors(name=self.name, dtype=dtype,
                                             **_tensor_params(params, str(where)))
            else:
                from .envs import make_game

                game = make_game(env, **params)
                if dtype is not None:
                    game = game.to(dtype)
            game = game.to(device=device)
        except ModelFileError:
            raise
        except (GameValidationError, ValueError, TypeError) as exc:
            raise ModelFileError(f"{where}: [game]: {exc}") from exc
        if self.observer is not None:
            from .envs.observer import observer_game

            try:
                game = observer_game(game, cost=self.observer.cost,
                                     learner_cost=self.observer.learner_cost, name=self.name)
            except ValueError as exc:
                raise ModelFileError(f"{where}: [observer]: {exc}") from exc
        if self.reward:
            names = game.reward_feature_names
            if names is None:
                raise ModelFileError(f"{where}: [reward] sets weights, but the game has no "
                                     "named reward features")
            for key in self.reward:
                if key not in names:
                    raise ModelFileError(f"{where}: [reward] unknown feature {key!r}; the "
                                         f"game's features are {', '.join(names)}")
            game = game.with_reward_weights(self.reward)
        return game

    def to_toml(self) -> str:
        """Serialise back to the model-file format (round-trips through :func:`load_model`)."""
        lines = [f"name = {_toml_value(self.name)}", "", "[game]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in self.game.items()]
        for section in ("human", "robot", "tracker", "run"):
            lines += ["", f"[{section}]"]
            for k, v in asdict(getattr(self, section)).items():
                if v is not None:
                    lines.append(f"{k} = {_toml_value(v)}")
        if self.reward:
            lines += ["", "[reward]"]
            lines += [f"{_toml_value(k)} = {_toml_value(v)}" for k, v in self.reward.items()]
        if self.observer is not None:
            lines += ["", "[observer]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in asdict(self.observer).items()]
        if self.fit_priors:
            from .inference.params import priors_to_toml

            lines += priors_to_toml(self.fit_priors)
        return "\n".join(lines) + "\n"

    @property
    def robot_beta(self) -> float:
        return self.human.beta if self.robot.beta_r is None else self.robot.beta_r

    @property
    def robot_depth(self) -> int:
        return self.human.depth if self.robot.depth is None else self.robot.depth

    @property
    def planner_options(self) -> dict:
        """The human's model of the robot inside her planning, as keyword arguments of
        :class:`~pfhdp_torch.planning.BeliefSpacePlanner` (docs/model.md §2.3): the
        ``[human] robot_model`` reading with the tracker's λ_R (``[robot] soft_rationality``;
        a file without it needs :meth:`on_game_scale` first)."""
        if self.robot.soft_rationality is None:
            raise ModelFileError(f"{self.path or self.name}: [robot] soft_rationality is set "
                                 "on the game's scale: call on_game_scale(game) first")
        return {"robot_model": self.human.robot_model,
                "soft_rationality": self.robot.soft_rationality}

    def on_game_scale(self, game: CIRLGame, *, beta_r: float | None = None,
                      qstar: torch.Tensor | None = None) -> ModelConfig:
        """This configuration with λ_R set: the file's ``[robot] soft_rationality``, or when
        the file leaves it out the game's own (:func:`~pfhdp_torch.robot.soft_rationality_for`
        at the robot's depth, the human's reading and β_R = ``beta_r`` or the file's)."""
        if self.robot.soft_rationality is not None:
            return self
        planner = BeliefSpacePlanner(game, depth=self.robot_depth, qstar=qstar,
                                     robot_model=self.human.robot_model,
                                     soft_rationality=REFERENCE_SOFT_RATIONALITY)
        lam = soft_rationality_for(planner, beta_r=self.robot_beta if beta_r is None else beta_r)
        return replace(self, robot=replace(self.robot, soft_rationality=lam))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_value(str(k))} = {_toml_value(x)}"
                               for k, x in v.items()) + "}"
    if isinstance(v, float):
        return repr(v)
    return str(v)


_FLOAT_TENSORS = ("reward", "transition", "next_prob", "initial", "prior", "theta_features",
                  "reward_features", "reward_weights")
_TENSOR_KEYS = (*_FLOAT_TENSORS, "next_state", "terminal", "gamma", "reward_feature_names",
                "action_mask_h")


def _nested_shape(v, key: str, where: str, path: str = "") -> tuple[int, ...]:
    """The shape of a rectangular nested list, naming the key and index where it is not."""
    if not isinstance(v, list):
        return ()
    if not v:
        raise ModelFileError(f"{where}: [game] {key}{path}: empty array")
    shapes = [_nested_shape(x, key, where, f"{path}[{i}]") for i, x in enumerate(v)]
    for i, sh in enumerate(shapes):
        if sh != shapes[0]:
            raise ModelFileError(
                f"{where}: [game] {key}: ragged array: {key}{path}[0] has shape "
                f"{list(shapes[0])} but {key}{path}[{i}] has shape {list(sh)}")
    return (len(v), *shapes[0])


def _leaves(v, path: str = ""):
    if isinstance(v, list):
        for i, x in enumerate(v):
            yield from _leaves(x, f"{path}[{i}]")
    else:
        yield path, v


def _tensor_params(params: dict, where: str = "<model>") -> dict:
    """The ``[game]`` arrays of ``env = "tensors"`` as tensors, checked key by key: numbers
    where numbers belong (no strings, no booleans), integers in ``next_state``, booleans
    (or 0/1) in ``terminal``, rectangular arrays, a number ``gamma``, no unknown keys.

    Raises:
        ModelFileError: naming the file, the key and the offending index.
    """
    out = {}
    for k, v in params.items():
        if k not in _TENSOR_KEYS:
            raise ModelFileError(f"{where}: [game] unknown key {k!r} for env = \"tensors\"; "
                                 f"expected one of {', '.join(_TENSOR_KEYS)}")
        if k == "gamma":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ModelFileError(f"{where}: [game] gamma must be a number, got {v!r}")
            out[k] = float(v)
            continue
        if k == "reward_feature_names":
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise ModelFileError(f"{where}: [game] reward_feature_names must be an array "
                                     f"of strings, got {v!r}")
            out[k] = tuple(v)
            continue
        if not isinstance(v, list):
            raise ModelFileError(f"{where}: [game] {k} must be an array, got {v!r}")
        _nested_shape(v, k, where)
        for idx, x in _leaves(v):
            if k in ("terminal", "action_mask_h"):
                ok = isinstance(x, bool) or (isinstance(x, int) and x in (0, 1))
                want = "true/false (or 0/1)"
            elif k == "next_state":
                ok = isinstance(x, int) and not isinstance(x, bool)
                want = "integer state indices"
            else:
                ok = isinstance(x, (int, float)) and not isinstance(x, bool)
                want = "numbers"
            if not ok:
                raise ModelFileError(f"{where}: [game] {k} must hold {want}, got {x!r} at "
                                     f"{k}{idx}")
        if k in _FLOAT_TENSORS:
            out[k] = torch.tensor(v, dtype=torch.get_default_dtype())
        elif k == "next_state":
            out[k] = torch.tensor(v, dtype=torch.long)
        else:
            out[k] = torch.tensor(v, dtype=torch.bool)
    return out


class ModelShadowWarning(UserWarning):
    """A model file in ``./models`` has the name of a shipped model and is used instead."""


def is_shipped_model(name: str) -> bool:
    """Whether ``name`` is the name of a model shipped in :func:`models_dir`."""
    return (models_dir() / f"{name}.toml").is_file()


def resolve_model_path(model: str | Path) -> Path:
    """A model file path, or a name looked up in ``./models`` then the shipped ``models/``."""
    p = Path(model)
    if p.is_dir():
        raise ModelFileError(f"model {str(p)!r} is a folder, not a model file (.toml)")
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ModelFileError(f"model file {str(p)!r} does not exist")
        return p
    shipped = models_dir() / f"{model}.toml"
    local = Path.cwd() / "models" / f"{model}.toml"
    if local.is_file():
        if shipped.is_file() and local.resolve() != shipped.resolve():
            warnings.warn(f"{local} shadows the shipped model {model!r} ({shipped}); "
                          "rename it to use the shipped one", ModelShadowWarning, stacklevel=2)
        return local
    if shipped.is_file():
        return shipped
    known = sorted(q.stem for q in models_dir().glob("*.toml"))
    raise ModelFileError(f"no model named {str(model)!r}; known models: {', '.join(known)}")


_SECTIONS = {"human": HumanConfig, "robot": RobotConfig, "tracker": TrackerConfig, "run": RunConfig}


def _check_number(where, key, v, *, kind, minimum=None, strict=False, allow_none=False,
                  maximum=None):
    if v is None and allow_none:
        return v
    if kind is int:
        ok = isinstance(v, int) and not isinstance(v, bool)
    else:
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if ok and minimum is not None:
        ok = v > minimum if strict else v >= minimum
    if ok and maximum is not None:
        ok = v <= maximum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '≥'} {minimum}"
        if maximum is not None:
            bound += f" and ≤ {maximum:g}"
        what = "an integer" if kind is int else "a number"
        raise ModelFileError(f"{where}: {key} must be {what}{bound}, got {v!r}")
    return float(v) if kind is float else v


def load_model(model: str | Path) -> ModelConfig:
    """Load and validate a model file (a path or a name in ``models/``).

    Raises:
        ModelFileError: naming the file, section and key that are wrong.
    """
    path = resolve_model_path(model)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8-sig"))
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{path}: not valid TOML: {exc}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: cannot read: {exc}") from exc
    return parse_model(data, path=path)


def parse_model(data: dict, *, path: Path | None = None, name: str | None = None) -> ModelConfig:
    """Validate a model-file dictionary (as parsed from TOML)."""
    where = str(path) if path else "<model>"
    allowed = {"name", "game", "reward", "observer", "fit", *_SECTIONS}
    for key in data:
        if key not in allowed:
            raise ModelFileError(
                f"{where}: unknown top-level key {key!r}; expected one of {sorted(allowed)}"
            )
    game = data.get("game")
    if not isinstance(game, dict) or "env" not in game:
        raise ModelFileError(f"{where}: needs a [game] section with an 'env' key")
    if not isinstance(game["env"], str):
        raise ModelFileError(f"{where}: [game] env must be a string, got {game['env']!r}")
    sections = {}
    for sec, cls in _SECTIONS.items():
        raw = data.get(sec, {})
        if not isinstance(raw, dict):
            raise ModelFileError(f"{where}: [{sec}] must be a table")
        names = {f.name for f in fields(cls)}
        if sec == "tracker" and "move_window" in raw:
            raw = _drop_move_window(where, raw)
        for key in raw:
            if key not in names:
                raise ModelFileError(
                    f"{where}: [{sec}] unknown key {key!r}; expected one of {sorted(names)}"
                )
        sections[sec] = cls(**raw)
    h, r, t, run = sections["human"], sections["robot"], sections["tracker"], sections["run"]
    h.beta = _check_number(f"{where}: [human]", "beta", h.beta, kind=float, minimum=0, strict=True,
                           maximum=MAX_RATIONALITY)
    h.depth = _check_number(f"{where}: [human]", "depth", h.depth, kind=int, minimum=0)
    if h.robot_model not in ROBOT_MODELS:
        raise ModelFileError(f"{where}: [human] robot_model must be one of "
                             f"{', '.join(repr(m) for m in ROBOT_MODELS)}, got {h.robot_model!r}")
    r.beta_r = _check_number(f"{where}: [robot]", "beta_r", r.beta_r, kind=float, minimum=0,
                             strict=True, allow_none=True, maximum=MAX_RATIONALITY)
    r.depth = _check_number(f"{where}: [robot]", "depth", r.depth, kind=int, minimum=0,
                            allow_none=True)
    r.soft_rationality = _check_number(f"{where}: [robot]", "soft_rationality",
                                       r.soft_rationality, kind=float, minimum=0, strict=True,
                                       maximum=MAX_RATIONALITY, allow_none=True)
    if r.human_model not in ("boltzmann", "rational"):
        raise ModelFileError(
            f"{where}: [robot] human_model must be 'boltzmann' or 'rational', got {r.human_model!r}"
        )
    t.num_particles = _check_number(f"{where}: [tracker]", "num_particles", t.num_particles,
                                    kind=int, minimum=1)
    t.kappa = _check_number(f"{where}: [tracker]", "kappa", t.kappa, kind=float, minimum=0)
    t.jitter_floor = _check_number(f"{where}: [tracker]", "jitter_floor", t.jitter_floor,
                                   kind=float, minimum=0, strict=True)
    t.prior_concentration = _check_number(f"{where}: [tracker]", "prior_concentration",
                                          t.prior_concentration, kind=float, minimum=0)
    _check_tracker(f"{where}: [tracker]", t)
    run.steps = _check_number(f"{where}: [run]", "steps", run.steps, kind=int, minimum=1)
    nm = data.get("name", name or (path.stem if path else "model"))
    if not isinstance(nm, str):
        raise ModelFileError(f"{where}: name must be a string, got {nm!r}")
    reward = _reward_section(where, data.get("reward", {}))
    observer = _observer_section(where, data.get("observer"))
    return ModelConfig(name=nm, game=dict(game), path=path, reward=reward, observer=observer,
                       fit_priors=_parse_fit(where, data.get("fit", {})), **sections)


def _observer_section(where: str, raw) -> ObserverConfig | None:
    """``[observer]``: ``cost`` (finite) and ``learner_cost`` (> 0)."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ModelFileError(f"{where}: [observer] must be a table")
    names = {f.name for f in fields(ObserverConfig)}
    for key in raw:
        if key not in names:
            raise ModelFileError(f"{where}: [observer] unknown key {key!r}; expected one of "
                                 f"{sorted(names)}")
    ob = ObserverConfig(**raw)
    ob.cost = _check_number(f"{where}: [observer]", "cost", ob.cost, kind=float)
    ob.learner_cost = _check_number(f"{where}: [observer]", "learner_cost", ob.learner_cost,
                                    kind=float, minimum=0, strict=True)
    return ob


def _reward_section(where: str, raw) -> dict[str, float]:
    """``[reward]`` as ``{feature name: weight}``: dotted keys (``tile_cost.a = 2.0``, a
    nested table in TOML) and quoted ones (``"tile_cost.a" = 2.0``) both name the feature
    ``tile_cost.a``; every weight a finite number. Names are checked against the game in
    :meth:`ModelConfig.build_game`."""
    if not isinstance(raw, dict):
        raise ModelFileError(f"{where}: [reward] must be a table of feature weights")
    out: dict[str, float] = {}

    def walk(table: dict, prefix: str) -> None:
        for k, v in table.items():
            key = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(v, key + ".")
                continue
            if key in out:
                raise ModelFileError(f"{where}: [reward] {key} is set twice")
            out[key] = _check_number(f"{where}: [reward]", key, v, kind=float)

    walk(raw, "")
    return out


def _parse_fit(where: str, raw) -> dict:
    """The ``[fit]`` section: only ``[fit.priors]`` (validated by
    :func:`~pfhdp_torch.inference.params.parse_priors`, errors as :class:`ModelFileError`)."""
    from .errors import FitError
    from .inference.params import parse_priors

    if not isinstance(raw, dict):
        raise ModelFileError(f"{where}: [fit] must be a table")
    for key in raw:
        if key != "priors":
            raise ModelFileError(f"{where}: [fit] unknown key {key!r}; expected ['priors']")
    try:
        return parse_priors(raw.get("priors", {}), where=where)
    except FitError as exc:
        raise ModelFileError(str(exc)) from exc


def _drop_move_window(where, raw: dict) -> dict:
    """``[tracker] move_window``: 0 (the whole history) is what every move now replays, so
    it is dropped; a window W ≥ 1 (the removed windowed move, whose Gaussian summary of the
    evidence before the window biased the tracker) is refused."""
    if raw["move_window"] != 0:
        raise ModelFileError(
            f"{where}: [tracker] move_window = {raw['move_window']!r} is no longer supported "
            "(the windowed move was biased): every move replays the whole history; set "
            "move_growth for the spacing of the moves, or move_window = 0")
    return {k: v for k, v in raw.items() if k != "move_window"}


def _check_tracker(where: str, t: TrackerConfig) -> None:
    """Validate the rejuvenation, move, ESS and initial-guess keys of ``[tracker]``."""
    for key, allowed in (("rejuvenation", ("move", "jitter", "none")),
                         ("human_guess", ("default", "random"))):
        if getattr(t, key) not in allowed:
            raise ModelFileError(f"{where}: {key} must be one of {list(allowed)}, "
                                 f"got {getattr(t, key)!r}")
    t.move_every = _check_number(where, "move_every", t.move_every, kind=int, minimum=1)
    t.move_growth = _check_number(where, "move_growth", t.move_growth, kind=float, minimum=1)
    t.move_steps = _check_number(where, "move_steps", t.move_steps, kind=int, minimum=1)
    t.move_scale = _check_number(where, "move_scale", t.move_scale, kind=float, minimum=0,
                                 strict=True)
    t.ess_threshold = _check_number(where, "ess_threshold", t.ess_threshold, kind=float,
                                    minimum=0, strict=True)
    if t.ess_threshold > 1:
        raise ModelFileError(f"{where}: ess_threshold must lie in (0, 1], got {t.ess_threshold}")
