"""Memory and time a run will need, estimated before it starts (resource guards).

The cost of PFHDP is dominated by the belief-space recursion (docs/model.md §2.3): with
B = |A_H| · |A_R| · K joint actions and successors per state, one evaluation at depth
d ≥ 1 of one belief holds about B^d · (|A_R| + |Θ|) numbers (the robot's next-action
utilities and the successor values at the deepest level), a few times over. One
interaction step evaluates E · (N_b + 1) beliefs at the robot's depth (the particles and
b_R, fused) and E at the human's; the final policy evaluates |S| · E beliefs (in chunks of
states: memory holds one chunk at a time); the per-step
metric rows of ``pfhdp simulate`` take about 1 kB each (E · T rows).

The estimates are deliberately simple and conservative (measured on ChefWorld and
GridWorld: ≈ 0.6 kB per row, 0.6–3.5 · 10⁸ recursion numbers per second on one core);
they exist to refuse runs that cannot finish — depth 5, 10⁵ seeds, 10⁸ particles — with
a message that names the setting, not to predict run times. ``--force`` skips the guard.

Building a game and solving it (value iteration) is counted from the model file's
declared sizes, before anything is built (:func:`estimate_game`): the game's tables hold
S · A_H · A_R · (|Θ| + 2K) numbers (reward, successors and their probabilities), value
iteration about three times S · A_H · A_R · K · |Θ| (the gathered successor values, Q and
V), and the builders their own intermediates (a maze ≈ 0.5 kB of Python lists per cell
for its reachability search, ChefWorld (τ + 1)^M count vectors, GridWorld its feature
maps). The exact fit (no tracker, :func:`estimate_exact`) adds its per-move tables.

Limits: half of the machine's physical memory and 12 hours, or the environment variables
``PFHDP_MEMORY_LIMIT_GB`` and ``PFHDP_TIME_LIMIT_H``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

from .errors import ModelFileError, ResourceLimitError

__all__ = [
    "Estimate",
    "check_limits",
    "check_game",
    "estimate_exact",
    "estimate_fit",
    "estimate_game",
    "estimate_interaction",
    "estimate_steps",
    "memory_limit",
    "tracker_factor",
    "time_limit",
]

_BYTES_PER_ROW = 1000.0  # a metrics row (dict of 13 fields) plus its share of the lists
_RATE = 1e8  # recursion numbers per second (conservative; measured 0.6–3.5e8 on one core)
_STEP_OVERHEAD_S = 2e-3  # Python and dispatch overhead of one interaction step
_COPIES = 3  # live tensors of the size of the deepest level (utilities, values, Q)


@dataclass
class Estimate:
    """Estimated peak memory (bytes) and run time (seconds), with what drives them.

    Attributes:
        memory: peak bytes.
        seconds: run time.
        memory_drivers: ``[(setting, bytes)]``, the terms of the memory estimate.
        time_drivers: ``[(setting, seconds)]``.
        numbers_per_step: numbers one step touches (drives the thread count).
    """

    memory: float = 0.0
    seconds: float = 0.0
    memory_drivers: list[tuple[str, float]] = field(default_factory=list)
    time_drivers: list[tuple[str, float]] = field(default_factory=list)
    numbers_per_step: float = 0.0

    def add_memory(self, what: str, nbytes: float) -> None:
        self.memory += nbytes
        self.memory_drivers.append((what, nbytes))

    def add_time(self, what: str, seconds: float) -> None:
        self.seconds += seconds
        self.time_drivers.append((what, seconds))

    def merge(self, other: Estimate, *, sequential: bool = True) -> None:
        """Add the time of ``other``; memory (and the numbers per step) is the larger
        peak when ``sequential`` (one run after the other), else the sum (run together)."""
        if sequential:
            if other.memory > self.memory:
                self.memory, self.memory_drivers = other.memory, list(other.memory_drivers)
            self.numbers_per_step = max(self.numbers_per_step, other.numbers_per_step)
        else:
            self.memory += other.memory
            self.memory_drivers += other.memory_drivers
            self.numbers_per_step += other.numbers_per_step
        self.seconds += other.seconds
        self.time_drivers += other.time_drivers


def _per_belief(game, depth: int) -> float:
    """Numbers held to evaluate one belief at ``depth`` (module docstring)."""
    AH, AR, TH = game.num_actions_h, game.num_actions_r, game.num_thetas
    K = int(game.next_state.shape[-1])
    if depth == 0:
        return float(AH * AR * TH)
    return float(AH * AR * K) ** depth * (AR + TH) * _COPIES


def _itemsize(game) -> int:
    return game.reward.element_size()


def estimate_interaction(game, *, depth_h: int, depth_r: int, num_particles: int,
                         episodes: int, steps: int, rows: bool = True,
                         tracker_factor: float = 1.0,
                         label: dict[str, str] | None = None) -> Estimate:
    """Memory and time of ``run_interaction`` (and, with ``rows``, its metric rows).

    Args:
        game: the game; depth_h, depth_r: the human's and the robot's depth.
        num_particles: N_b of the human's tracker (0: no tracker).
        episodes: E, the batch of seeds; steps: T.
        rows: count the per-step metric rows of ``pfhdp simulate``.
        tracker_factor: the tracker's work per step in units of one weighting (> 1 with
            resample-move rejuvenation, :func:`tracker_factor`).
        label: how to name the settings in messages, keys ``depth``, ``num_particles``,
            ``seeds``, ``steps`` (defaults: the bare names).
    """
    name = {"depth": "depth", "num_particles": "num_particles", "seeds": "seeds",
            "steps": "steps", **(label or {})}
    est = Estimate()
    size = _itemsize(game)
    E, N, S = episodes, num_particles, game.num_states
    robot = E * (N + 1) * _per_belief(game, depth_r)
    human = E * _per_belief(game, depth_h)
    policy = S * E * _per_belief(game, depth_r)
    # the final policy plans the states in chunks (interaction.final_policy): memory
    # holds one chunk of states at a time, the time covers all of them
    from .interaction import policy_chunk_states

    policy_held = min(S, policy_chunk_states(game, E)) * E * _per_belief(game, depth_r)
    d = max(depth_h, depth_r)
    est.add_memory(f"{name['depth']} = {d} with {name['num_particles']} = {N} and "
                   f"{name['seeds']} = {E}", max(robot + human, policy_held) * size)
    TH = game.num_thetas
    est.add_memory(f"{name['seeds']} = {E} × {name['steps']} = {steps} (records)",
                   E * (steps + 1) * (2 * TH + 8) * 8.0)
    if rows:
        est.add_memory(f"{name['seeds']} = {E} × {name['steps']} = {steps} (metric rows)",
                       E * steps * _BYTES_PER_ROW)
    est.add_time(f"{name['depth']} = {d}, {name['num_particles']} = {N}, "
                 f"{name['seeds']} = {E}, {name['steps']} = {steps}",
                 steps * ((tracker_factor * robot + human) / _RATE + _STEP_OVERHEAD_S)
                 + policy / _RATE)
    est.numbers_per_step = robot + human
    return est


def estimate_steps(runs: int, steps: int, what: str) -> Estimate:
    """A lower bound on the time of ``runs`` runs of ``steps`` interaction steps each: the
    per-step overhead alone (no planning), known before a single game is built — e.g. of a
    sweep grid before it is expanded."""
    est = Estimate()
    est.add_time(what, runs * steps * _STEP_OVERHEAD_S)
    return est


def tracker_factor(tracker_cfg, steps: int) -> float:
    """Work of the tracker per step in units of one weighting: 1, plus for resample-move
    rejuvenation the replays of its moves over ``steps`` steps (``move_steps`` replays of
    the whole history after each move of the geometric schedule), per step."""
    if getattr(tracker_cfg, "rejuvenation", None) != "move":
        return 1.0
    from .tracker import ResampleMove

    move = ResampleMove(every=max(1, int(getattr(tracker_cfg, "move_every", 1) or 1)),
                        growth=float(getattr(tracker_cfg, "move_growth", 2.0)),
                        steps=int(getattr(tracker_cfg, "move_steps", 1) or 1))
    return 1.0 + move.replayed_steps(steps) / max(1, steps)


def estimate_fit(game, *, depth_h: int, depth_r: int, num_particles: int, traces: int,
                 steps: int, passes: int, keep_graph: bool,
                 label: dict[str, str] | None = None) -> Estimate:
    """Memory and time of fitting β to ``traces`` traces of ``steps`` steps.

    Args:
        passes: likelihood evaluations (optimisation steps, or grid points).
        keep_graph: gradient methods keep every step's tensors for the backward pass.
    """
    name = {"depth": "depth", "num_particles": "num_particles", "traces": "traces",
            **(label or {})}
    est = Estimate()
    size = _itemsize(game)
    per_step = traces * ((num_particles + 1) * _per_belief(game, depth_r)
                         + _per_belief(game, depth_h))
    held = per_step * (steps if keep_graph else 1)
    d = max(depth_h, depth_r)
    est.add_memory(f"{name['depth']} = {d} with {name['num_particles']} = {num_particles} "
                   f"and {traces} {name['traces']} of up to {steps} steps", held * size)
    factor = 3.0 if keep_graph else 1.0  # backward pass
    est.add_time(f"{name['depth']} = {d}, {name['num_particles']} = {num_particles}, "
                 f"{passes} passes over {traces} traces",
                 passes * steps * (factor * per_step / _RATE + _STEP_OVERHEAD_S))
    est.numbers_per_step = per_step
    return est


_MAZE_BYTES_PER_CELL = 120.0  # parsing: the layout's characters and per-cell tensors
_MAZE_BYTES_PER_MOVE = 120.0  # the reachability search's Python lists (two per move)


def _float_size() -> int:
    import torch

    return torch.empty((), dtype=torch.get_default_dtype()).element_size()


def _layout_dims(layout) -> tuple[int, int]:
    """Rows and columns of a maze layout as declared (a multi-line string, a list of row
    strings or a nested array), without parsing it."""
    if isinstance(layout, str):
        rows = layout.splitlines()
        return len(rows), max((len(r) for r in rows), default=0)
    rows = list(layout)
    first = rows[0] if rows else ""
    return len(rows), (len(first) if isinstance(first, (str, list, tuple)) else 1)


def game_sizes(game: dict) -> tuple[dict, float, str]:
    """``({S, AH, AR, TH, K}, builder bytes, the setting that drives them)`` of a model
    file's ``[game]`` section, from its declared sizes alone (nothing is built).

    Raises:
        TypeError, ValueError, KeyError, OverflowError: sizes of the wrong kind (the
            game's builder names those; :func:`estimate_game` then counts nothing).
    """
    params = dict(game)
    env = params.pop("env")
    f = _float_size()
    if env == "maze-v0":
        R, C = _layout_dims(params["layout"])
        A = 5 if params.get("allow_stay", False) is True else 4
        K = A if float(params.get("slip", 0.0) or 0.0) > 0 else 1
        S = R * C  # at most one state per cell
        layout = params["layout"]
        rows = layout.splitlines() if isinstance(layout, str) else list(layout)
        types = {ch for row in rows if isinstance(row, str) for ch in row if ch.islower()}
        TH = 2 ** len(params.get("theta_tiles") or ())
        feats = 2 + len(types) + (TH > 1)  # the reward features of make_maze
        extra = S * (_MAZE_BYTES_PER_CELL + A * _MAZE_BYTES_PER_MOVE + 2 * feats * A * TH * f)
        return (dict(S=S, AH=A, AR=1, TH=TH, K=K), extra,
                f"the {R}×{C} maze layout ([game] layout)")
    if env == "chefworld-v0":
        M = int(params.get("num_ingredients", 3))
        tau = int(params.get("storage_limit", 5))
        recipes = params.get("recipes")
        N = len(recipes) if recipes is not None else int(params.get("num_recipes") or 4)
        S, A = math.comb(M + tau, tau), M + 2
        # the (τ + 1)^M count vectors and their lookup table; the stored items per joint
        # action and their match against every recipe
        extra = float(tau + 1) ** M * (M + 3) * 8 + S * A * A * (2 * M * 8 + N * M)
        extra += S * A * A * N * f  # the reward feature "dish"
        return (dict(S=S, AH=A, AR=A, TH=N, K=1), extra,
                f"num_recipes = {N} × num_ingredients = {M} with storage_limit = {tau} "
                f"([game], {S} states)")
    if env == "gridworld-v0":
        size, F = int(params.get("size", 5)), int(params.get("num_features", 3))
        C, TH = size * size, 2 ** F
        S = C * C
        extra = S * 5 * TH * f * 2 + C * TH * f  # ρ of each agent's next cell
        extra += 2 * F * S * 25 * TH * f  # the F reward features and their product
        return (dict(S=S, AH=5, AR=5, TH=TH, K=1), extra,
                f"size = {size} with num_features = {F} ([game], {S} states, "
                f"{TH} preferences)")
    if env == "tensors":
        from .config import _nested_shape

        if "reward" in params:
            r = _nested_shape(params["reward"], "reward", "<model>")
        else:  # built from reward_features [feature, state, action_h, action_r, theta]
            r = _nested_shape(params["reward_features"], "reward_features", "<model>")[1:]
        r = (*r, 1, 1, 1, 1)[:4]
        if "transition" in params:
            K = r[0]
        else:
            ns = _nested_shape(params.get("next_state", []), "next_state", "<model>")
            K = ns[3] if len(ns) > 3 else 1
        TH = r[3] if r[3] > 1 else len(params.get("prior", [0]) or [0])
        return (dict(S=r[0], AH=r[1], AR=r[2], TH=TH, K=K), 0.0,
                f"the [game] tensors ({r[0]} states × {r[1]} × {r[2]} actions × {TH} "
                f"preferences, {K} successors)")
    raise ValueError(f"unknown env {env!r}")


def estimate_game(cfg, *, label: str | None = None) -> Estimate:
    """Memory of building the game of model file ``cfg`` and of its value iteration, from
    the declared sizes (module docstring), before anything is built. Sizes of the wrong
    kind count nothing here: the game's builder reports them."""
    est = Estimate()
    try:
        sz, extra, what = game_sizes(cfg.game)
    except (TypeError, ValueError, KeyError, OverflowError, AttributeError, IndexError,
            ModelFileError):  # e.g. a ragged tensor array: the builder names it
        return est
    f = _float_size()
    joint = float(sz["S"]) * sz["AH"] * sz["AR"]
    tables = joint * (sz["TH"] * f + sz["K"] * (8 + f))
    vi = _COPIES * joint * sz["K"] * sz["TH"] * f
    where = label or str(cfg.path or cfg.name)
    est.add_memory(f"{what} of {where}, its tables and value iteration", extra + tables + vi)
    return est


def check_game(cfg, *, force: bool = False, where: str = "this run") -> None:
    """Refuse, before it is built, a game whose tables, builder or value iteration are
    above the memory limit (:func:`estimate_game`), unless ``force``."""
    check_limits(estimate_game(cfg), force=force, where=where)


def estimate_exact(games: dict, *, depth: int, num_moves: int, num_traces: int,
                   label: str = "the traces") -> Estimate:
    """Memory of the exact likelihood (no tracker): value iteration of each game, the
    per-move tables ``[move, A_H, Θ]`` (Q rows, log π and their derivatives, a few
    copies) and at depth ≥ 1 one planner evaluation per visited state (bounded by the
    moves)."""
    est = Estimate()
    f = 8.0  # the exact path computes in the games' dtype; count double precision
    AH = max(g.num_actions_h for g in games.values())
    TH = max(g.num_thetas for g in games.values())
    vi = max(_COPIES * g.num_states * g.num_actions_h * g.num_actions_r
             * int(g.next_state.shape[-1]) * g.num_thetas * f for g in games.values())
    tables = (2 * _COPIES * num_moves * AH * TH + num_traces * TH * _COPIES) * f
    plan = 0.0
    if depth > 0:
        plan = max(min(g.num_states, num_moves) * _per_belief(g, depth) * f
                   for g in games.values())
    est.add_memory(f"{num_moves} moves of {num_traces} traces in {label} at depth = "
                   f"{depth} (the exact likelihood's tables)", vi + tables + plan)
    return est


def _physical_memory() -> float | None:
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def _env_positive(name: str, unit: str) -> float | None:
    """The positive number in environment variable ``name`` (``None`` when unset)."""
    env = os.environ.get(name)
    if not env:
        return None
    try:
        v = float(env)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v > 0):
        raise ResourceLimitError(f"{name} must be a positive number of {unit}, got {env!r}")
    return v


def memory_limit() -> float:
    """Bytes: ``PFHDP_MEMORY_LIMIT_GB`` or half of the physical memory (8 GB if unknown)."""
    v = _env_positive("PFHDP_MEMORY_LIMIT_GB", "GB")
    if v is not None:
        return v * 1e9
    phys = _physical_memory()
    return 0.5 * phys if phys else 8e9


def time_limit() -> float:
    """Seconds: ``PFHDP_TIME_LIMIT_H`` hours, or 12 hours."""
    v = _env_positive("PFHDP_TIME_LIMIT_H", "hours")
    return 12 * 3600.0 if v is None else v * 3600.0


def _fmt_bytes(b: float) -> str:
    for unit, scale in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6)):
        if b >= scale:
            return f"{b / scale:.3g} {unit}"
    return f"{b / 1e3:.3g} kB"


def _fmt_seconds(s: float) -> str:
    if s >= 86400 * 365:
        return f"{s / (86400 * 365):.3g} years"
    if s >= 86400:
        return f"{s / 86400:.3g} days"
    if s >= 3600:
        return f"{s / 3600:.3g} hours"
    return f"{s:.3g} s"


def check_limits(est: Estimate, *, force: bool = False, where: str = "this run") -> None:
    """Refuse ``est`` above :func:`memory_limit` or :func:`time_limit` unless ``force``.

    Raises:
        ResourceLimitError: naming the setting that drives the estimate, the estimate and
            the limit.
    """
    if force:
        return
    mem, secs = memory_limit(), time_limit()
    if est.memory > mem:
        what = max(est.memory_drivers, key=lambda x: x[1])[0]
        raise ResourceLimitError(
            f"{where} needs about {_fmt_bytes(est.memory)} of memory, mostly for {what}; "
            f"the limit is {_fmt_bytes(mem)} (PFHDP_MEMORY_LIMIT_GB). Lower that setting, "
            "or pass --force to run anyway")
    if est.seconds > secs:
        what = max(est.time_drivers, key=lambda x: x[1])[0]
        raise ResourceLimitError(
            f"{where} would take about {_fmt_seconds(est.seconds)} ({what}); the limit is "
            f"{_fmt_seconds(secs)} (PFHDP_TIME_LIMIT_H). Lower that setting, or pass "
            "--force to run anyway")
