"""Recorded human traces: the schema of ``docs/traces.md``, a validating reader and a writer.

A *trace* is one interaction (docs/model.md §7): per step t the state s⁽ᵗ⁾, the robot's action
a_R⁽ᵗ⁾ and the human's a_H⁽ᵗ⁾ (reward and the robot's belief b_R⁽ᵗ⁾ optional), plus per-trace
metadata: the game (a model file or name), θ̂ if known, the person, and the settings of
the robot and of the human's tracker. Files are JSON Lines (``.jsonl``) or CSV (``.csv``).

:func:`read_traces` validates every row against the game — actions in range, states
known, P0(s⁽⁰⁾) > 0, every transition possible under T, steps 0, 1, 2, … without gaps, no
NaN — and raises one :class:`~pfhdp_torch.errors.TraceFileError` naming file, line and
field of the first problems; nothing is returned half-loaded. :func:`write_traces` writes
atomically (temporary file, then rename); :func:`traces_from_result` turns simulated
episodes into traces (``pfhdp simulate --traces FILE``).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import re
import stat
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import torch

from .._numerics import MAX_RATIONALITY
from ..envs.observer import task_reward
from ..errors import FitError, TraceFileError
from ..game import CIRLGame
from ..outputs import atomic_write

__all__ = [
    "ROBOT_KEYS",
    "TRACKER_KEYS",
    "PackedTraces",
    "Trace",
    "TraceSet",
    "read_traces",
    "traces_from_result",
    "write_traces",
]

#: per-trace robot settings and their types (docs/model.md §2.4: β_R, depth, λ_R, human model)
ROBOT_KEYS = {"beta_r": float, "depth": int, "soft_rationality": float, "human_model": str}
#: per-trace settings of the human's tracker (docs/model.md §2.5)
TRACKER_KEYS = {"num_particles": int, "kappa": float, "jitter_floor": float,
                "prior_concentration": float}
_STEP_KEYS = ("trace", "step", "state", "action_r", "action_h")
_STEP_OPTIONAL = ("reward", "belief_r")
_TRACE_KEYS = ("trace", "model", "theta", "person", "seed", "robot", "tracker", "meta")
_MAX_PROBLEMS = 10


@dataclass(frozen=True, eq=False)
class Trace:
    """One recorded interaction.

    Attributes:
        trace_id: the trace's name.
        states: s⁽ᵗ⁾, ``[time]`` long.
        actions_r, actions_h: a_R⁽ᵗ⁾, a_H⁽ᵗ⁾, ``[time]`` long.
        rewards: ``[time]`` or ``None``.
        belief_r: the robot's b_R⁽ᵗ⁾ before step t's update, ``[time, theta]`` or ``None``.
        theta: θ̂ if known.
        person: who produced the trace (groups traces for a per-person β).
        model: the model file or name the trace was recorded on.
        robot: robot settings (keys of :data:`ROBOT_KEYS`).
        tracker: the human's tracker settings (keys of :data:`TRACKER_KEYS`).
        meta: anything else (e.g. the simulation seed).
        robot_actions: ``"recorded"`` (a_R from the file), ``"replayed"`` (the file left
            a_R out and it was replayed from the robot's policy,
            :func:`~.replay.replay_robot_actions`).
    """

    trace_id: str
    states: torch.Tensor
    actions_r: torch.Tensor
    actions_h: torch.Tensor
    rewards: torch.Tensor | None = None
    belief_r: torch.Tensor | None = None
    theta: int | None = None
    person: str | None = None
    model: str | None = None
    robot: dict = field(default_factory=dict)
    tracker: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    robot_actions: str = "recorded"

    @property
    def num_steps(self) -> int:
        return int(self.states.shape[0])


class PackedTraces(NamedTuple):
    """The moves of a :class:`TraceSet` packed end to end (ragged, no padding).

    Attributes:
        states, actions_r, actions_h: ``[move]`` long.
        trace: the trace of each move, ``[move]`` long (index into the set).
        step: t of each move within its trace, ``[move]`` long.
        offsets: ``[trace + 1]``: trace i's moves are ``offsets[i]:offsets[i + 1]``.
        game: the game of each trace, ``[trace]`` long (index into ``TraceSet.games``).
    """

    states: torch.Tensor
    actions_r: torch.Tensor
    actions_h: torch.Tensor
    trace: torch.Tensor
    step: torch.Tensor
    offsets: torch.Tensor
    game: torch.Tensor


class TraceSet:
    """A validated collection of traces, of one game or of several.

    Args:
        traces: the traces, in file order.
        game: the one game they were validated against, or
        games: ``{name: game}`` for a set that spans several games; trace i is on
            ``games[game_keys[i]]``.
        game_keys: the game of each trace (default: each trace's ``model``; with one
            ``game``, its key for every trace).
        source: the file(s) they came from (if any).

    Attributes:
        traces, games, game_keys, source; :attr:`game` is the game of a one-game set.

    The traces themselves are kept on the CPU; the tensors built from them
    (:meth:`packed`, :meth:`padded`, :meth:`thetas`, …) are on the games' device
    (:meth:`to` moves the games).
    """

    def __init__(self, traces: Sequence[Trace], game: CIRLGame | None = None, source=None, *,
                 games: dict[str, CIRLGame] | None = None,
                 game_keys: Sequence[str] | None = None):
        self.traces = list(traces)
        if (game is None) == (games is None):
            raise ValueError("give exactly one of game= and games=")
        if game is not None:
            key = game_keys[0] if game_keys else (self.traces[0].model if self.traces and
                                                  self.traces[0].model else game.name)
            games = {key: game}
            game_keys = [key] * len(self.traces)
        elif game_keys is None:
            game_keys = [t.model for t in self.traces]
        game_keys = list(game_keys)
        if len(game_keys) != len(self.traces):
            raise ValueError(f"game_keys has {len(game_keys)} entries for "
                             f"{len(self.traces)} traces")
        missing = sorted({str(k) for k in game_keys if k not in games})
        if missing:
            raise ValueError(f"traces name games {missing} that are not in games= "
                             f"({sorted(games)})")
        used = set(game_keys)
        self.games = {k: g for k, g in games.items() if k in used} if used else dict(games)
        self.game_keys = game_keys
        self.source = source
        self.notes: list[str] = []  # what the reader did beyond reading (replays)
        if any(g.action_mask_h is not None for g in self.games.values()):
            self._check_offered()

    def _check_offered(self) -> None:
        """A recorded human action that its state does not offer (the game's
        ``action_mask_h``) is an error naming the trace, step, state and action."""
        for t, key in zip(self.traces, self.game_keys):
            g = self.games[key]
            if g.action_mask_h is None or not t.num_steps:
                continue
            st, ah = t.states.to(g.device), t.actions_h.to(g.device)
            if bool(((st < 0) | (st >= g.num_states) | (ah < 0)
                     | (ah >= g.num_actions_h)).any()):
                continue  # out of range: reported where the trace is read
            bad = ~g.action_mask_h[st, ah]
            if bool(bad.any()):
                k = int(bad.nonzero()[0])
                raise ValueError(f"trace {t.trace_id!r}, step {k}: "
                                 + _not_offered(g, int(st[k]), int(ah[k])))

    def __len__(self) -> int:
        return len(self.traces)

    def __iter__(self) -> Iterator[Trace]:
        return iter(self.traces)

    def __getitem__(self, i) -> Trace:
        return self.traces[i]

    def __repr__(self) -> str:
        return (f"TraceSet({len(self)} traces, {self.num_moves} moves, "
                f"games={list(self.games)})")

    @property
    def game(self) -> CIRLGame:
        """The game of a one-game set (a set over several games has no single game)."""
        if len(self.games) != 1:
            names = ", ".join(list(self.games)[:5]) + (", …" if len(self.games) > 5 else "")
            raise FitError(f"these traces span {len(self.games)} games ({names}); "
                           "use traces.by_game(), or a fit that takes several games")
        return next(iter(self.games.values()))

    @property
    def device(self) -> torch.device:
        """The device of the games (the CPU for a set without games)."""
        return next(iter(self.games.values())).device if self.games else torch.device("cpu")

    def to(self, device: torch.device | str) -> TraceSet:
        """The same traces with their games on ``device`` (``self`` when already there)."""
        games = {k: g.to(device=device) for k, g in self.games.items()}
        if all(games[k] is g for k, g in self.games.items()):
            return self
        return TraceSet(self.traces, games=games, game_keys=self.game_keys, source=self.source)

    @property
    def ids(self) -> list[str]:
        return [t.trace_id for t in self.traces]

    @property
    def lengths(self) -> torch.Tensor:
        """Steps per trace, ``[trace]``."""
        return torch.tensor([t.num_steps for t in self.traces], dtype=torch.long,
                            device=self.device)

    @property
    def num_moves(self) -> int:
        return sum(t.num_steps for t in self.traces)

    @property
    def game_index(self) -> torch.Tensor:
        """The game of each trace as an index into ``list(games)``, ``[trace]`` long."""
        pos = {k: i for i, k in enumerate(self.games)}
        return torch.tensor([pos[k] for k in self.game_keys], dtype=torch.long,
                            device=self.device)

    def subset(self, index: Sequence[int]) -> TraceSet:
        """The traces at ``index`` (same games)."""
        index = list(index)
        keys = [self.game_keys[i] for i in index]
        return TraceSet([self.traces[i] for i in index], games=self.games, game_keys=keys,
                        source=self.source)

    def by_game(self) -> dict[str, TraceSet]:
        """One single-game :class:`TraceSet` per game, ``{name: traces}``."""
        groups: dict[str, list[int]] = {}
        for i, k in enumerate(self.game_keys):
            groups.setdefault(k, []).append(i)
        return {k: self.subset(idx) for k, idx in groups.items()}

    def packed(self) -> PackedTraces:
        """Every move end to end, with index tensors (cost and memory linear in the number
        of moves; see :class:`PackedTraces`)."""
        lengths, dev = self.lengths, self.device
        offsets = torch.zeros(len(self) + 1, dtype=torch.long, device=dev)
        torch.cumsum(lengths, 0, out=offsets[1:])

        def cat(xs):  # the traces' CPU tensors, moved to the games' device
            return (torch.cat(xs).to(dev) if xs
                    else torch.zeros(0, dtype=torch.long, device=dev))

        trace = torch.repeat_interleave(torch.arange(len(self), device=dev), lengths)
        step = (torch.arange(int(offsets[-1]), device=dev)
                - offsets[:-1].repeat_interleave(lengths))
        return PackedTraces(
            states=cat([t.states for t in self.traces]),
            actions_r=cat([t.actions_r for t in self.traces]),
            actions_h=cat([t.actions_h for t in self.traces]),
            trace=trace, step=step, offsets=offsets, game=self.game_index)

    def padded(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(states, actions_r, actions_h, mask)``, each ``[trace, time]``; steps past a
        trace's end repeat its last row and have ``mask = False``. (The tracker needs this
        layout; the exact likelihood uses :meth:`packed`.)"""
        pk = self.packed()
        n, T = len(self.traces), int(self.lengths.max())
        mask = torch.zeros(n, T, dtype=torch.bool, device=self.device)
        mask[pk.trace, pk.step] = True
        # each slot's source move: its own, or the trace's last one past the end
        last = pk.offsets[1:] - 1  # [trace]
        src = torch.minimum(pk.offsets[:-1, None] + torch.arange(T, device=self.device),
                            last[:, None])
        return pk.states[src], pk.actions_r[src], pk.actions_h[src], mask

    def thetas(self) -> torch.Tensor:
        """θ̂ per trace, ``[trace]`` long, −1 where unknown."""
        return torch.tensor([-1 if t.theta is None else t.theta for t in self.traces],
                            dtype=torch.long, device=self.device)

    def persons(self) -> tuple[list[str], torch.Tensor]:
        """(person names in first-seen order, person index per trace ``[trace]``); a trace
        without a person counts as its own person."""
        pos: dict[str, int] = {}
        idx = []
        for t in self.traces:
            p = t.person if t.person is not None else f"trace:{t.trace_id}"
            idx.append(pos.setdefault(p, len(pos)))
        return list(pos), torch.tensor(idx, dtype=torch.long, device=self.device)


# =================================================================== reading
class _Problems:
    """Collects (line, field, message) of one file; :func:`_raise_problems` reports them."""

    def __init__(self, path: str):
        self.path = path
        self.items: list[tuple[int | None, str, str]] = []

    def add(self, line: int | None, fld: str, msg: str) -> None:
        self.items.append((line, fld, msg))

    def __bool__(self) -> bool:
        return bool(self.items)

    def lines(self) -> list[str]:
        items = sorted(self.items, key=lambda x: -1 if x[0] is None else x[0])  # stable
        return [f"{self.path}:{line}: {fld}: {msg}" if line is not None
                else f"{self.path}: {fld}: {msg}" for line, fld, msg in items]

    def raise_if_any(self) -> None:
        _raise_problems([self])


def _raise_problems(per_file: list[_Problems]) -> None:
    """One :class:`TraceFileError` over the problems of every file (the first few shown)."""
    bad = [p for p in per_file if p]
    if not bad:
        return
    n = sum(len(p.items) for p in bad)
    shown = [ln for p in bad for ln in p.lines()][:_MAX_PROBLEMS]
    more = f" (and {n - _MAX_PROBLEMS} more)" if n > _MAX_PROBLEMS else ""
    where = (f"trace file {bad[0].path}" if len(bad) == 1 else
             f"{len(bad)} trace files ({', '.join(p.path for p in bad)})")
    head = f"{n} problem{'s' if n > 1 else ''} in {where}{more}; nothing loaded:"
    raise TraceFileError("\n".join([head, *shown]))


@dataclass(slots=True)
class _Row:
    line: int
    trace: str
    step: int
    state: int
    action_r: int
    action_h: int
    reward: float | None
    belief_r: list[float] | None
    no_action_r: bool = False  # the row leaves a_R out (``action_r`` then holds 0)


class _Rows:
    """The step rows of one file, column-wise in file order (one Python object per row
    would cost more than the rest of the reading); ``rows[i]`` is a :class:`_Row` for
    messages."""

    __slots__ = ("belief", "ints", "line", "no_action_r", "reward", "trace")

    def __init__(self):
        self.line: list[int] = []
        self.trace: list[str] = []
        self.ints: list = []  # flat (step, state, action_r, action_h) per row, int or str
        self.reward: dict[int, float] = {}  # row → reward, where given
        self.belief: dict[int, list[float]] = {}  # row → b_R, where given
        self.no_action_r: set[int] = set()  # rows that leave a_R out

    def add(self, row: _Row) -> None:
        i = len(self.line)
        self.line.append(row.line)
        self.trace.append(row.trace)
        self.ints += (row.step, row.state, row.action_r, row.action_h)
        if row.reward is not None:
            self.reward[i] = row.reward
        if row.belief_r is not None:
            self.belief[i] = row.belief_r
        if row.no_action_r:
            self.no_action_r.add(i)

    def __len__(self) -> int:
        return len(self.line)

    def __getitem__(self, i: int) -> _Row:
        st, s, ar, ah = (int(x) for x in self.ints[4 * i: 4 * i + 4])
        return _Row(self.line[i], self.trace[i], st, s, ar, ah, self.reward.get(i),
                    self.belief.get(i), i in self.no_action_r)

    def columns(self) -> torch.Tensor:
        """``[row, (state, action_r, action_h, step)]`` long."""
        flat = torch.tensor(list(map(int, self.ints)), dtype=torch.long).view(-1, 4)
        return flat[:, [1, 2, 3, 0]]


@dataclass
class _Meta:
    line: int | None = None
    values: dict = field(default_factory=dict)  # flat: model, theta, person, seed, robot.x, …
    lines: dict = field(default_factory=dict)  # key → line that set it


def _as_int(v, *, csv_text: bool):
    if csv_text:
        try:
            return int(v)
        except (TypeError, ValueError):
            return None
    if isinstance(v, bool) or not isinstance(v, int):
        return None
    return v


def _as_float(v, *, csv_text: bool):
    if csv_text:
        try:
            return float(v)
        except (TypeError, ValueError):
            return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    return float(v)


def _describe(v) -> str:
    return repr(v) if not isinstance(v, str) else json.dumps(v)


def _parse_belief(v, *, csv_text: bool):
    if csv_text:
        parts = [p for p in v.replace(",", ";").split(";") if p.strip()]
        try:
            return [float(p) for p in parts]
        except ValueError:
            return None
    if not isinstance(v, list) or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
        return None
    return [float(x) for x in v]


def _parse_step(rec: dict, line: int, problems: _Problems, *, csv_text: bool) -> _Row | None:
    ok = True
    vals = {}
    no_action_r = False
    for key in _STEP_KEYS:
        v = rec.get(key)
        if key == "action_r" and (v is None or (csv_text and v == "")):
            # left out: allowed on games whose transitions ignore a_R (checked with the
            # game); replayed from the robot's policy after validation
            vals[key], no_action_r = 0, True
            continue
        if v is None or (csv_text and v == ""):
            problems.add(line, key, "missing (every step needs trace, step, state, "
                         "action_h, and action_r unless the robot's actions are replayed)")
            ok = False
            continue
        if key == "trace":
            if isinstance(v, bool) or not isinstance(v, (str, int)):
                problems.add(line, key, f"must be a string or an integer, got {_describe(v)}")
                ok = False
            vals[key] = str(v)
            continue
        iv = _as_int(v, csv_text=csv_text)
        if iv is None:
            problems.add(line, key, f"must be an integer, got {_describe(v)}")
            ok = False
        vals[key] = iv
    reward = rec.get("reward")
    if reward is not None and not (csv_text and reward == ""):
        r = _as_float(reward, csv_text=csv_text)
        if r is None:
            problems.add(line, "reward", f"must be a number, got {_describe(reward)}")
            ok = False
        elif not math.isfinite(r):
            problems.add(line, "reward", f"must be finite, got {r}")
            ok = False
        reward = r
    else:
        reward = None
    belief = rec.get("belief_r")
    if belief is not None and not (csv_text and belief == ""):
        b = _parse_belief(belief, csv_text=csv_text)
        if b is None:
            problems.add(line, "belief_r", "must be a list of numbers (CSV: separated by ';'), "
                         f"got {_describe(belief)}")
            ok = False
        elif not all(math.isfinite(x) for x in b):
            problems.add(line, "belief_r", f"must be finite, got {b}")
            ok = False
        belief = b
    else:
        belief = None
    if not ok:
        return None
    return _Row(line=line, reward=reward, belief_r=belief, no_action_r=no_action_r, **vals)


def _meta_value(key: str, v, line: int, problems: _Problems, *, csv_text: bool):
    """Validate one metadata value (flat key, e.g. ``theta`` or ``robot.beta_r``)."""
    if key in ("model", "person"):
        if isinstance(v, bool) or not isinstance(v, (str, int)):
            problems.add(line, key, f"must be a string, got {_describe(v)}")
            return None
        return str(v)
    if key in ("theta", "seed"):
        iv = _as_int(v, csv_text=csv_text)
        if iv is None:
            problems.add(line, key, f"must be an integer, got {_describe(v)}")
        return iv
    section, _, name = key.partition(".")
    kinds = ROBOT_KEYS if section == "robot" else TRACKER_KEYS
    kind = kinds[name]
    if kind is str:
        if not isinstance(v, str):
            problems.add(line, key, f"must be a string, got {_describe(v)}")
            return None
        return v
    parsed = (_as_int if kind is int else _as_float)(v, csv_text=csv_text)
    if parsed is None or (kind is float and not math.isfinite(parsed)):
        what = "an integer" if kind is int else "a finite number"
        problems.add(line, key, f"must be {what}, got {_describe(v)}")
        return None
    return parsed


def _set_meta(metas: dict, trace: str, key: str, value, line: int, problems: _Problems) -> None:
    m = metas.setdefault(trace, _Meta())
    if m.line is None:
        m.line = line
    if key in m.values and m.values[key] != value:
        problems.add(line, key, f"{_describe(value)} contradicts {_describe(m.values[key])} "
                     f"given for trace {trace!r} on line {m.lines[key]}")
        return
    m.values.setdefault(key, value)
    m.lines.setdefault(key, line)


#: (at most 18 digits: any longer integer goes through the checking parser, which names
#: the line, instead of overflowing a tensor or Python's digit limit later)
_JSON_INT = r"-?(?:0|[1-9][0-9]{0,17})"
#: a step record exactly as :func:`write_traces` (``json.dumps``) writes it, without a
#: belief: a line that matches is valid JSON with these values (the trace name has no
#: escapes, the integers no leading zeros), so it needs no JSON parser; any other line
#: goes through ``json.loads`` and the checking parser
_FAST_STEP = re.compile(
    r'\{"record": "step", "trace": "([^"\\\x00-\x1f]*)", '
    rf'"step": ({_JSON_INT}), "state": ({_JSON_INT}), "action_r": ({_JSON_INT}), '
    rf'"action_h": ({_JSON_INT})'
    rf'(?:, "reward": ({_JSON_INT}(?:\.[0-9]+)?(?:[eE][-+]?[0-9]+)?))?\}}')


def _lines(text: str) -> Iterator[str]:
    """The lines of ``text`` one at a time (``\n`` or ``\r\n`` ends a line), without
    holding a list of them."""
    start, n = 0, len(text)
    while start < n:
        end = text.find("\n", start)
        if end < 0:
            end = n
        yield text[start:end].removesuffix("\r")
        start = end + 1


def _read_jsonl(text: str, problems: _Problems):
    rows, metas = _Rows(), {}
    fast = _FAST_STEP.fullmatch
    lines, traces, ints, rewards = rows.line, rows.trace, rows.ints, rows.reward
    for line_no, raw in enumerate(_lines(text), start=1):
        m = fast(raw)
        if m is not None:
            tr, *st, rw = m.groups()
            if rw is not None:
                rw = float(rw)
                if not math.isfinite(rw):  # e.g. 1e999: the checking parser reports it
                    m = None
                else:
                    rewards[len(lines)] = rw
            if m is not None:
                lines.append(line_no)
                traces.append(tr)
                ints += st
                continue
        if not raw.strip():
            continue
        try:
            rec = json.loads(raw)
        except json.JSONDecodeError as exc:
            problems.add(line_no, "-", f"not valid JSON: {exc.msg} (column {exc.colno})")
            continue
        except RecursionError:
            problems.add(line_no, "-", "not valid here: JSON nested too deeply")
            continue
        except ValueError as exc:  # an integer beyond Python's digit limit
            why = ("an integer of more digits than Python converts"
                   if "integer string conversion" in str(exc) else str(exc))
            problems.add(line_no, "-", f"not valid here: {why}")
            continue
        if not isinstance(rec, dict):
            problems.add(line_no, "-", "each line must be a JSON object")
            continue
        kind = rec.get("record")
        if kind == "step":
            unknown = sorted(set(rec) - {"record", *_STEP_KEYS, *_STEP_OPTIONAL})
            if unknown:
                problems.add(line_no, unknown[0], "unknown field of a step record; expected "
                             f"{', '.join((*_STEP_KEYS, *_STEP_OPTIONAL))}")
                continue
            row = _parse_step(rec, line_no, problems, csv_text=False)
            if row is not None:
                rows.add(row)
        elif kind == "trace":
            unknown = sorted(set(rec) - {"record", *_TRACE_KEYS})
            if unknown:
                problems.add(line_no, unknown[0], "unknown field of a trace record; expected "
                             f"{', '.join(_TRACE_KEYS)}")
                continue
            tid = rec.get("trace")
            if tid is None or isinstance(tid, bool) or not isinstance(tid, (str, int)):
                problems.add(line_no, "trace", "a trace record needs the trace's name "
                             f"(a string or an integer), got {_describe(tid)}")
                continue
            tid = str(tid)
            m = metas.get(tid)
            if m is not None and m.line is not None and "__record__" in m.values:
                problems.add(line_no, "record", f"a second trace record for trace {tid!r} "
                             f"(the first is on line {m.line})")
                continue
            metas.setdefault(tid, _Meta(line=line_no)).values["__record__"] = line_no
            for key in ("model", "theta", "person", "seed"):
                if rec.get(key) is not None:
                    v = _meta_value(key, rec[key], line_no, problems, csv_text=False)
                    if v is not None:
                        _set_meta(metas, tid, key, v, line_no, problems)
            for section, kinds in (("robot", ROBOT_KEYS), ("tracker", TRACKER_KEYS)):
                sub = rec.get(section)
                if sub is None:
                    continue
                if not isinstance(sub, dict):
                    problems.add(line_no, section, f"must be an object, got {_describe(sub)}")
                    continue
                for name, v in sub.items():
                    key = f"{section}.{name}"
                    if name not in kinds:
                        problems.add(line_no, key, f"unknown setting; expected one of "
                                     f"{', '.join(kinds)}")
                        continue
                    if v is None:
                        continue
                    parsed = _meta_value(key, v, line_no, problems, csv_text=False)
                    if parsed is not None:
                        _set_meta(metas, tid, key, parsed, line_no, problems)
            extra = rec.get("meta")
            if extra is not None:
                if not isinstance(extra, dict):
                    problems.add(line_no, "meta", f"must be an object, got {_describe(extra)}")
                else:
                    metas[tid].values["__extra__"] = extra
        else:
            problems.add(line_no, "record", f"must be \"step\" or \"trace\", got {_describe(kind)}")
    return rows, metas


_CSV_META = ("model", "theta", "person", "seed",
             *(f"robot.{k}" for k in ROBOT_KEYS), *(f"tracker.{k}" for k in TRACKER_KEYS))


def _read_csv(text: str, problems: _Problems):
    rows, metas = _Rows(), {}
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        problems.add(1, "-", "the CSV file is empty (it needs a header row)")
        return rows, metas
    header = [h.strip() for h in header]
    allowed = {*_STEP_KEYS, *_STEP_OPTIONAL, *_CSV_META}
    for h in header:
        if h not in allowed:
            problems.add(1, h, f"unknown column; expected {', '.join(_STEP_KEYS)} and "
                         f"optionally {', '.join((*_STEP_OPTIONAL, *_CSV_META))}")
    missing = [k for k in _STEP_KEYS if k not in header]
    if missing:
        problems.add(1, missing[0], "required column missing")
    if problems:
        return rows, metas
    while True:
        try:
            rec_list = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:  # e.g. a field beyond the csv module's size limit
            problems.add(reader.line_num, "-", f"not valid CSV: {exc}")
            break
        line_no = reader.line_num
        if not any(c.strip() for c in rec_list):
            continue
        if len(rec_list) != len(header):
            problems.add(line_no, "-", f"has {len(rec_list)} fields, the header has {len(header)}")
            continue
        rec = {h: c.strip() for h, c in zip(header, rec_list)}
        row = _parse_step(rec, line_no, problems, csv_text=True)
        if row is None:
            continue
        rows.add(row)
        for key in _CSV_META:
            v = rec.get(key, "")
            if v == "":
                continue
            parsed = _meta_value(key, v, line_no, problems, csv_text=True)
            if parsed is not None:
                _set_meta(metas, row.trace, key, parsed, line_no, problems)
    return rows, metas


def _check_meta(tid: str, meta: _Meta, TH: int | None, problems: _Problems,
                model_name: str | None):
    """Per-trace metadata checks; returns θ̂ (``None`` if absent or out of range)."""
    vals = meta.values
    theta = vals.get("theta")
    if theta is not None and TH is not None and not 0 <= theta < TH:
        problems.add(meta.lines["theta"], "theta",
                     f"theta = {theta} is not a preference of the game (0..{TH - 1})")
        theta = None
    model = vals.get("model")
    if model is not None and model_name is not None and model != model_name:
        problems.add(meta.lines["model"], "model",
                     f"trace {tid!r} was recorded on model {model!r}, but the game given "
                     f"is {model_name!r}")
    hm = vals.get("robot.human_model")
    if hm is not None and hm not in ("boltzmann", "rational"):
        problems.add(meta.lines["robot.human_model"], "robot.human_model",
                     f"must be 'boltzmann' or 'rational', got {hm!r}")
    for key in ("robot.beta_r", "robot.soft_rationality", "tracker.num_particles",
                "tracker.jitter_floor"):
        v = vals.get(key)
        if v is not None and not v > 0:
            problems.add(meta.lines[key], key, f"must be > 0, got {v}")
    for key in ("robot.beta_r", "robot.soft_rationality"):
        v = vals.get(key)  # above 0, but 0 once stored as a float32 log and exp'd back
        if v is not None and 0 < v < 1 / MAX_RATIONALITY:
            problems.add(meta.lines[key], key, f"must be ≥ {1 / MAX_RATIONALITY:g} (a "
                         f"uniformly random agent; smaller values underflow), got {v:g}")
    for key in ("robot.beta_r", "robot.soft_rationality"):
        v = vals.get(key)
        if v is not None and v > MAX_RATIONALITY:
            problems.add(meta.lines[key], key, f"must be ≤ {MAX_RATIONALITY:g} (a "
                         f"deterministic agent; larger values overflow), got {v:g}")
    for key in ("robot.depth", "tracker.kappa", "tracker.prior_concentration"):
        v = vals.get(key)
        if v is not None and v < 0:
            problems.add(meta.lines[key], key, f"must be ≥ 0, got {v}")
    return theta


def _validate_rows(rows: _Rows, cols_all: torch.Tensor, rewards: torch.Tensor | None,
                   order: torch.Tensor, lengths: torch.Tensor, thetas: list[int | None],
                   game: CIRLGame, problems: _Problems) -> None:
    """Check the steps of some traces against one game, vectorised over rows (no dense
    transition: T is read from the sparse form). ``order`` ``[n]``: their row indices,
    trace after trace (each trace's rows in file order); ``lengths`` ``[trace]``;
    ``rewards``: every row's recorded reward (NaN where none), float64 ``[row]``, or
    ``None`` when the file records none.

    Each problem is reported at its row's line with the same field and message as a
    row-by-row check would give (docs/traces.md, "Validation").
    """
    S, AH, AR, TH = game.num_states, game.num_actions_h, game.num_actions_r, game.num_thetas
    order_l = order.tolist()
    n = len(order_l)
    tix = torch.repeat_interleave(torch.arange(len(lengths)), lengths)  # trace of each row
    first = torch.zeros(n, dtype=torch.bool)
    starts = torch.cumsum(lengths, 0) - lengths
    first[starts] = True
    st, ar, ah, step = cols_all[order].unbind(-1)
    ok_s, ok_h, ok_r = (st >= 0) & (st < S), (ah >= 0) & (ah < AH), (ar >= 0) & (ar < AR)
    # rows that leave a_R out (it holds 0 there): only where T ignores the robot's action
    no_r = torch.zeros(n, dtype=torch.bool)
    if rows.no_action_r:
        no_r = torch.tensor([i in rows.no_action_r for i in order_l], dtype=torch.bool)
    bad_no_r = no_r & (not game.transitions_ignore_robot)
    prev = torch.roll(torch.arange(n), 1)  # row before (meaningful where not first)
    expected = torch.where(first, 0, step[prev] + 1)
    bad_step = step != expected
    in_range = ok_s & ok_h & ok_r
    bad_p0 = first & ok_s & (game.initial[st.clamp(0, S - 1)] <= 0)
    follow = ~first & in_range & in_range[prev] & ~bad_step
    fi = follow.nonzero().flatten()
    bad_t = torch.zeros(n, dtype=torch.bool)
    if len(fi):
        pi = prev[fi]
        bad_t[fi] = game.transition_prob(st[pi], ah[pi], ar[pi], st[fi]) <= 0
    th = torch.tensor([-1 if t is None else t for t in thetas], dtype=torch.long)[tix]
    bad_rw = torch.zeros(n, dtype=torch.bool)
    bad_b = torch.zeros(n, dtype=torch.bool)
    if rewards is not None:
        got = rewards[order]  # [n], NaN where the row has none
        ci = (~got.isnan() & (th >= 0) & in_range & ~no_r).nonzero().flatten()
        if len(ci):
            ci = ci[~game.terminal[st[ci]]]
            want = task_reward(game)[st[ci], ah[ci], ar[ci], th[ci]].double()
            bad_rw[ci] = (want - got[ci]).abs() > 1e-6 * want.abs().clamp_min(1.0)
    if rows.belief:  # this game's rows only
        for j, i in enumerate(order_l):
            b = rows.belief.get(i)
            if b is not None and (len(b) != TH or min(b, default=0) < 0
                                  or abs(sum(b) - 1) > 1e-4):
                bad_b[j] = True
    bad_m = torch.zeros(n, dtype=torch.bool)
    if game.action_mask_h is not None:  # a recorded action the state does not offer
        mask = game.action_mask_h.cpu()
        bad_m = in_range & ~mask[st.clamp(0, S - 1), ah.clamp(0, AH - 1)]
    bad = ~in_range | bad_step | bad_p0 | bad_t | bad_rw | bad_b | bad_m | bad_no_r
    for j in bad.nonzero().flatten().tolist():
        r = rows[order_l[j]]
        if bad_no_r[j]:
            problems.add(r.line, "action_r", "missing: a_R may be left out only on games "
                         "whose transitions do not depend on the robot's action (an "
                         "observer game, docs/teaching.md), where it is replayed from the "
                         "robot's policy")
        if not ok_s[j]:
            problems.add(r.line, "state", f"state = {r.state} is not a state of the game "
                         f"(0..{S - 1})")
        if not ok_h[j]:
            problems.add(r.line, "action_h", f"action_h = {r.action_h} is not an action "
                         f"of the human (0..{AH - 1})")
        if not ok_r[j]:
            problems.add(r.line, "action_r", f"action_r = {r.action_r} is not an action "
                         f"of the robot (0..{AR - 1})")
        if bad_step[j]:
            if first[j]:
                what = "the first step of a trace must be 0"
            else:
                p = rows[order_l[j - 1]]
                what = f"the previous step of trace {r.trace!r} (line {p.line}) was {p.step}"
            problems.add(r.line, "step", f"step = {r.step}, expected {int(expected[j])}: "
                         f"{what} (steps must be 0, 1, 2, … without gaps, in order)")
        if bad_b[j]:
            b = r.belief_r
            if len(b) != TH:
                problems.add(r.line, "belief_r", f"has {len(b)} entries, the game has "
                             f"{TH} preferences")
            else:
                problems.add(r.line, "belief_r", f"must be a distribution (entries ≥ 0 "
                             f"summing to 1), got {b}")
        if bad_m[j]:
            problems.add(r.line, "action_h", f"trace {r.trace!r}, step {r.step}: "
                         + _not_offered(game, r.state, r.action_h))
        if bad_p0[j]:
            problems.add(r.line, "state", f"state = {r.state} cannot start a trace: the "
                         "game's initial distribution P0 gives it probability 0")
        if bad_t[j]:
            p = rows[order_l[j - 1]]
            succ = game.successors(p.state, p.action_h, p.action_r)
            problems.add(r.line, "state", f"state = {r.state} cannot follow state "
                         f"{p.state} with action_h = {p.action_h}, action_r = "
                         f"{p.action_r} (line {p.line}) under T; possible next "
                         f"states: {succ}")
        if bad_rw[j]:
            t = int(th[j])
            want = float(task_reward(game)[r.state, r.action_h, r.action_r, t])
            problems.add(r.line, "reward", f"reward = {r.reward:g} but the game gives "
                         f"r(s={r.state}, a_H={r.action_h}, a_R={r.action_r}; "
                         f"θ={t}) = {want:g}")


def _not_offered(game: CIRLGame, state: int, action_h: int) -> str:
    name = f" ({game.action_h_names[action_h]!r})" if game.action_h_names else ""
    return (f"action_h = {action_h}{name} is not offered at state {state} (the game's "
            "action_mask_h, e.g. a maze move into a wall)")


def _build_trace(tid: str, cols: torch.Tensor, rewards, beliefs, meta: _Meta,
                 theta) -> Trace:
    vals = meta.values
    robot, tracker = {}, {}
    for k, v in vals.items():
        if "." in k:
            section, _, name = k.partition(".")
            (robot if section == "robot" else tracker)[name] = v
    extra = dict(vals.get("__extra__", {}))
    if "seed" in vals:
        extra["seed"] = vals["seed"]
    return Trace(  # cols: [field, time] views into the file's column tensor
        trace_id=tid, states=cols[0], actions_r=cols[1], actions_h=cols[2],
        rewards=rewards, belief_r=beliefs, theta=theta, person=vals.get("person"),
        model=vals.get("model"), robot=robot, tracker=tracker, meta=extra,
    )


def _validate(rows: _Rows, metas: dict, resolve, problems: _Problems,
              model_name: str | None) -> list[tuple[Trace, str]]:
    """Validate one file's rows; ``resolve(model, line)`` gives ``(key, game)`` for a
    trace's model name (``None`` when a problem was reported). Returns (trace, game key)
    pairs in first-seen order."""
    code_of: dict[str, int] = {}
    code = torch.tensor([code_of.setdefault(t, len(code_of)) for t in rows.trace],
                        dtype=torch.long)  # the trace of each row [row]
    tids = list(code_of)  # first-seen order
    counts = torch.bincount(code, minlength=len(tids))  # rows per trace
    order = torch.argsort(code, stable=True)  # rows trace after trace, file order within
    starts = torch.cumsum(counts, 0) - counts
    first_row = order[starts].tolist()
    for tid, m in metas.items():
        if tid not in code_of:
            problems.add(m.line, "trace", f"trace {tid!r} has metadata but no steps")
    # traces grouped by game
    keys: dict[str, tuple[int, CIRLGame]] = {}
    game_of = torch.full((len(tids),), -1, dtype=torch.long)  # [trace] index into keys
    thetas: list[int | None] = []
    key_list = []
    for k, tid in enumerate(tids):
        meta = metas.get(tid, _Meta())
        model = meta.values.get("model")
        line = meta.lines.get("model", meta.line or rows.line[first_row[k]])
        got = resolve(model, line, tid)
        if got is None:
            thetas.append(_check_meta(tid, meta, None, problems, model_name))
            key_list.append(None)
            continue
        key, game = got
        thetas.append(_check_meta(tid, meta, game.num_thetas, problems, model_name))
        game_of[k] = keys.setdefault(key, (len(keys), game))[0]
        key_list.append(key)
    # [row, (state, action_r, action_h, step)] in file order: one tensor for the file
    cols = rows.columns()
    rw = None
    if rows.reward:  # every row's recorded reward, NaN where it has none
        rw = torch.full((len(rows),), math.nan, dtype=torch.float64)
        rw[list(rows.reward)] = torch.tensor(list(rows.reward.values()), dtype=torch.float64)
    game_of_row = game_of[code[order]]  # [row in ``order``]
    for gi, game in keys.values():
        ks = (game_of == gi).nonzero().flatten()
        _validate_rows(rows, cols, rw, order[game_of_row == gi], counts[ks],
                       [thetas[k] for k in ks.tolist()], game, problems)
    n_no_r = torch.zeros(len(tids), dtype=torch.long)
    if rows.no_action_r:  # a trace records a_R at every step or at none
        no_r = torch.zeros(len(rows), dtype=torch.long)
        no_r[list(rows.no_action_r)] = 1
        n_no_r.index_add_(0, code, no_r)
        for k in ((n_no_r > 0) & (n_no_r < counts)).nonzero().flatten().tolist():
            problems.add(rows.line[first_row[k]], "action_r",
                         f"trace {tids[k]!r} records a_R at {int(counts[k] - n_no_r[k])} of "
                         f"its {int(counts[k])} steps: give it at every step or at none "
                         "(then it is replayed from the robot's policy)")
    if problems:
        return []
    by_field = cols[order].T[:3].contiguous()  # [3, row]
    rewards = None
    if rw is not None:  # a trace has rewards when every one of its rows has one
        rewards = rw[order]
        n_rw = torch.zeros(len(tids), dtype=torch.long).index_add_(
            0, code, (~rw.isnan()).long())
    n_b = None
    if rows.belief:
        has_b = torch.zeros(len(rows), dtype=torch.long)
        has_b[list(rows.belief)] = 1
        n_b = torch.zeros(len(tids), dtype=torch.long).index_add_(0, code, has_b)
    out = []
    order_l = order.tolist()
    bounds = torch.cumsum(counts, 0).tolist()
    counts_l = counts.tolist()
    start = 0
    for k, tid in enumerate(tids):
        end = bounds[k]
        game = keys[key_list[k]][1]
        tr_rw = tr_b = None
        if rewards is not None and int(n_rw[k]) == counts_l[k]:
            tr_rw = rewards[start:end].to(game.dtype)
        if n_b is not None and int(n_b[k]) == counts_l[k]:
            tr_b = torch.tensor([rows.belief[i] for i in order_l[start:end]],
                                dtype=game.dtype)
        tr = _build_trace(tid, by_field[:, start:end], tr_rw, tr_b, metas.get(tid, _Meta()),
                          thetas[k])
        if int(n_no_r[k]):
            tr = dataclasses.replace(tr, robot_actions="missing")
        out.append((tr, key_list[k]))
        start = end
    return out


#: parsed traces take about this many times the bytes of their text (rows of Python
#: objects before they become tensors)
_PARSE_FACTOR = 10


def max_trace_bytes() -> int:
    """The largest trace file read: the memory limit (``PFHDP_MEMORY_LIMIT_GB``, else half
    of the machine's memory) over :data:`_PARSE_FACTOR`."""
    from ..resources import memory_limit

    return int(memory_limit() / _PARSE_FACTOR)


#: a parsed line (record) takes at most about this many bytes (its row of Python objects,
#: or its entry in the list of problems): the bound on the lines of a file, whatever its
#: size
_BYTES_PER_RECORD = 500


def max_trace_records() -> int:
    """The most lines (records) a trace file may have: the memory limit over
    :data:`_BYTES_PER_RECORD` (a file of short lines stays within the size bound of
    :func:`max_trace_bytes` and would still fill the memory)."""
    from ..resources import memory_limit

    return int(memory_limit() / _BYTES_PER_RECORD)


def _too_large(path: Path, size: int, limit: int) -> str:
    return (f"trace file {str(path)!r} has {size:,} bytes, more than the {limit:,} that "
            "fit in the memory limit (PFHDP_MEMORY_LIMIT_GB, "
            f"parsing takes about {_PARSE_FACTOR} × the file's size); split the file or "
            "raise the limit")


def _read_file(path: Path, fmt: str | None, problems: _Problems):
    fmt = fmt or ("csv" if path.suffix.lower() == ".csv" else "jsonl")
    if fmt not in ("jsonl", "csv"):
        raise TraceFileError(f"{path}: format must be 'jsonl' or 'csv', got {fmt!r}")
    limit = max_trace_bytes()
    try:
        info = path.stat()
        if stat.S_ISDIR(info.st_mode):
            raise TraceFileError(f"trace file {str(path)!r} is a folder, not a file")
        if not stat.S_ISREG(info.st_mode):  # a FIFO would block, a device never end
            raise TraceFileError(f"trace file {str(path)!r} is not a regular file (a pipe, "
                                 "device or socket); save the traces to a file first")
        if info.st_size > limit:
            raise TraceFileError(_too_large(path, info.st_size, limit))
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)  # bounded, whatever the file became since stat
        if len(data) > limit:
            raise TraceFileError(_too_large(path, len(data), limit))
        text = data.decode("utf-8-sig")  # a BOM (Excel's "CSV UTF-8") is fine
        del data
        most = max_trace_records()
        if text.count("\n", 0, len(text) - 1) >= most:  # counted before any is parsed
            raise TraceFileError(
                f"{path}:{most + 1}: more than {most:,} lines, the most that fit in the "
                f"memory limit (PFHDP_MEMORY_LIMIT_GB, about {_BYTES_PER_RECORD} bytes a "
                "parsed line); split the file or raise the limit")
    except FileNotFoundError:
        raise TraceFileError(f"trace file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TraceFileError(f"{path}: cannot read: {exc}") from exc
    rows, metas = (_read_csv if fmt == "csv" else _read_jsonl)(text, problems)
    del text
    if not rows and not problems:
        problems.add(None, "-", "the file holds no steps")
    return rows, metas


def read_traces(path, game: CIRLGame | None = None, *, model_name: str | None = None,
                models=None, format: str | None = None, robot=None) -> TraceSet:
    """Read and validate trace files (JSON Lines or CSV, see ``docs/traces.md``).

    Args:
        path: a file (``.jsonl`` / ``.json`` → JSON Lines, ``.csv`` → CSV) or a sequence
            of files; their traces form one set (trace names must be unique across files).
        game: the one game every trace must be consistent with; or
        models: how each trace's ``model`` names its game, for a set that spans several
            games: a mapping ``{name: CIRLGame}`` or a callable ``name → CIRLGame`` (an
            exception it raises is reported at the trace's ``model`` field). Every trace
            must then name its model.
        model_name: the model the fit uses; a trace recorded on another model is an error.
        format: ``"jsonl"`` or ``"csv"`` to override the suffix.
        robot: the robot whose actions to replay (:func:`~.replay.replay_robot_actions`)
            for traces that leave ``action_r`` out — allowed only on games whose
            transitions ignore a_R, such as observer games; a robot, or per game key a
            mapping / callable. Without it such traces are an error.
    Returns:
        a :class:`TraceSet` (``games`` keyed by model name when ``models`` is given);
        its ``notes`` say what was replayed.
    Raises:
        TraceFileError: naming file, line and field of the first problems in every file
            (nothing is loaded then).
    """
    paths = [Path(path)] if isinstance(path, (str, os.PathLike)) else [Path(p) for p in path]
    if not paths:
        raise TraceFileError("no trace files given")
    if (game is None) == (models is None):
        raise ValueError("give exactly one of game= and models=")
    cache: dict[str, tuple[str, CIRLGame] | Exception] = {}

    def resolver(problems: _Problems):
        def resolve(model, line, tid):
            if game is not None:
                return (model or model_name or game.name), game
            if model is None:
                problems.add(line, "model", f"trace {tid!r} names no model; with several "
                             "games every trace needs one (its `model` field)")
                return None
            if model not in cache:
                try:
                    g = models(model) if callable(models) else models[model]
                    cache[model] = (model, g)
                except KeyError:
                    cache[model] = KeyError(f"no model {model!r} among {sorted(models)[:10]}")
                except (ValueError, OSError) as exc:
                    cache[model] = exc
            got = cache[model]
            if isinstance(got, Exception):
                problems.add(line, "model", f"cannot load model {model!r}: {got}")
                return None
            return got
        return resolve

    per_file, loaded, seen = [], [], {}
    for p in paths:
        problems = _Problems(str(p))
        per_file.append(problems)
        rows, metas = _read_file(p, format, problems)
        if problems:
            continue
        for tid, m in metas.items():
            if tid in seen and m.line is not None:
                problems.add(m.line, "trace", f"trace {tid!r} is also in {seen[tid]}; trace "
                             "names must be unique across the files of one set")
        first_line: dict[str, int] = {}
        for tid, line in zip(rows.trace, rows.line):
            first_line.setdefault(tid, line)
        for tid, line in first_line.items():
            if tid in seen and tid not in metas:
                problems.add(line, "trace", f"trace {tid!r} is also in {seen[tid]}; trace "
                             "names must be unique across the files of one set")
        for tid in first_line:
            seen.setdefault(tid, str(p))
        if problems:
            continue
        loaded.extend(_validate(rows, metas, resolver(problems), problems, model_name))
        del rows, metas
    _raise_problems(per_file)
    source = str(paths[0]) if len(paths) == 1 else [str(p) for p in paths]
    traces = [t for t, _ in loaded]
    if game is not None:
        out = TraceSet(traces, game, source=source)
    else:
        games = {k: cache[k][1] for k in dict.fromkeys(k for _, k in loaded)}
        out = TraceSet(traces, games=games, game_keys=[k for _, k in loaded], source=source)
    missing = [t.trace_id for t in traces if t.robot_actions == "missing"]
    if missing:
        if robot is None:
            raise TraceFileError(
                f"{source}: {len(missing)} traces record no robot actions (e.g. "
                f"{missing[0]!r}); they can be read only with the robot whose actions to "
                "replay (read_traces(..., robot=...); the command line uses the model "
                "file's robot)")
        from .replay import replay_robot_actions

        out, notes = replay_robot_actions(out, robot)
        out.notes = notes
    return out


# =================================================================== writing
def _step_records(tr: Trace) -> Iterator[dict]:
    for t in range(tr.num_steps):
        rec = {"record": "step", "trace": tr.trace_id, "step": t, "state": int(tr.states[t]),
               "action_r": int(tr.actions_r[t]), "action_h": int(tr.actions_h[t])}
        if tr.rewards is not None:
            rec["reward"] = float(tr.rewards[t])
        if tr.belief_r is not None:
            rec["belief_r"] = [float(x) for x in tr.belief_r[t]]
        yield rec


def _trace_record(tr: Trace) -> dict:
    rec = {"record": "trace", "trace": tr.trace_id}
    for key in ("model", "theta", "person"):
        v = getattr(tr, key)
        if v is not None:
            rec[key] = v
    if "seed" in tr.meta:
        rec["seed"] = tr.meta["seed"]
    if tr.robot:
        rec["robot"] = dict(tr.robot)
    if tr.tracker:
        rec["tracker"] = dict(tr.tracker)
    extra = {k: v for k, v in tr.meta.items() if k != "seed"}
    if extra:
        rec["meta"] = extra
    return rec


def _render_jsonl(traces: Sequence[Trace]) -> str:
    out = []
    for tr in traces:
        out.append(json.dumps(_trace_record(tr)))
        out.extend(json.dumps(r) for r in _step_records(tr))
    return "\n".join(out) + "\n"


def _render_csv(traces: Sequence[Trace]) -> str:
    cols = list(_STEP_KEYS)
    if all(t.rewards is not None for t in traces):
        cols.append("reward")
    if all(t.belief_r is not None for t in traces):
        cols.append("belief_r")
    meta_cols = [k for k in _CSV_META if any(_flat_meta(t).get(k) is not None for t in traces)]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols + meta_cols)
    for tr in traces:
        flat = _flat_meta(tr)
        for t, rec in enumerate(_step_records(tr)):
            row = [rec[c] if c != "belief_r" else ";".join(repr(x) for x in rec[c]) for c in cols]
            # metadata on the first row of each trace only
            row += [("" if flat.get(k) is None else flat[k]) if t == 0 else "" for k in meta_cols]
            w.writerow(row)
    return buf.getvalue()


def _flat_meta(tr: Trace) -> dict:
    flat = {"model": tr.model, "theta": tr.theta, "person": tr.person,
            "seed": tr.meta.get("seed")}
    flat.update({f"robot.{k}": v for k, v in tr.robot.items()})
    flat.update({f"tracker.{k}": v for k, v in tr.tracker.items()})
    return flat


def write_traces(path: str | Path, traces: Sequence[Trace] | TraceSet, *,
                 format: str | None = None) -> Path:
    """Write traces in the schema of ``docs/traces.md``, atomically (a temporary file in
    the same folder, renamed over ``path`` only once it is complete).

    Args:
        path: ``.csv`` → CSV, anything else → JSON Lines (unless ``format`` is given).
        traces: the traces.
        format: ``"jsonl"`` or ``"csv"``.
    Returns:
        the path written.
    """
    path = Path(path)
    traces = list(traces)
    if not traces:
        raise ValueError("no traces to write")
    ids = [t.trace_id for t in traces]
    if len(set(ids)) != len(ids):
        raise ValueError(f"trace ids must be unique, got {ids}")
    fmt = format or ("csv" if path.suffix.lower() == ".csv" else "jsonl")
    if fmt not in ("jsonl", "csv"):
        raise ValueError(f"format must be 'jsonl' or 'csv', got {fmt!r}")
    text = _render_csv(traces) if fmt == "csv" else _render_jsonl(traces)
    atomic_write(path, text.encode("utf-8"))
    return path


def traces_from_result(result, *, game: CIRLGame, model: str | None = None,
                       robot=None, tracker=None, person: str | None = None,
                       prefix: str = "seed-") -> list[Trace]:
    """Turn simulated episodes (:class:`~pfhdp_torch.interaction.InteractionResult`) into
    traces, one per episode; an episode is cut before its first terminal state (nothing
    happens there).

    Args:
        result: the episodes.
        game: their game.
        model: the model name to record.
        robot: the :class:`~pfhdp_torch.robot.BayesianRobot` (its β_R, depth, λ_R and
            human model are recorded).
        tracker: the human's :class:`~pfhdp_torch.tracker.BeliefTracker` (its settings are
            recorded), or ``None`` (the oracle human). Any other object (the baselines'
            fixed estimates) records no tracker settings: fitting then uses the model
            file's.
        person: recorded as every trace's person (default: none).
        prefix: trace ids are ``prefix + seed``.
    """
    from ..tracker import BeliefTracker

    robot_meta, tracker_meta = {}, {}
    if robot is not None:
        # β_R is stored as log β_R: exp gives back 1e6 as 1000000.19 in float32, which the
        # reader would refuse as above the largest rationality; the bound is what was set
        beta_r = float(robot.beta_r)
        if MAX_RATIONALITY < beta_r <= MAX_RATIONALITY * (1 + 1e-6):
            beta_r = MAX_RATIONALITY
        robot_meta = {"beta_r": beta_r, "depth": int(robot.planner.depth),
                      "soft_rationality": float(robot.soft_rationality),
                      "human_model": robot.human_model}
    if isinstance(tracker, BeliefTracker):
        tracker_meta = {"num_particles": int(tracker.num_particles),
                        "kappa": float(tracker.model.kappa or 0.0),
                        "jitter_floor": float(tracker.model.jitter_floor),
                        "prior_concentration": float(tracker.prior_concentration or 0.0)}
    E = result.state.shape[0]
    seeds = result.seeds or tuple(range(E))
    out = []
    for e in range(E):
        states = result.state[e]
        term = game.terminal[states].nonzero()
        L = int(term[0]) if len(term) else int(states.shape[0])
        if L == 0:
            continue
        out.append(Trace(
            trace_id=f"{prefix}{seeds[e]}", states=states[:L].clone(),
            actions_r=result.action_r[e, :L].clone(), actions_h=result.action_h[e, :L].clone(),
            rewards=result.reward[e, :L].clone(), belief_r=result.belief_r[e, :L].clone(),
            theta=int(result.theta[e]), person=person, model=model, robot=dict(robot_meta),
            tracker=dict(tracker_meta), meta={"seed": int(seeds[e])},
        ))
    return out
