"""Mazes: robot-free navigation games from an ASCII layout or arrays (``"maze-v0"``).

For human navigation data (a person walks a maze to a goal; no robot acts) the game is
a CIRL game with a *no-op robot* (|A_R| = 1) and one preference (|Θ| = 1), so fitting
the person's rationality β needs no belief tracker (docs/datasets.md). This module
fixes one reading of a maze:

* **Layout.** Rows of characters, row 0 on top: ``#`` a wall, ``.`` or a space a free
  cell, ``G`` a goal, ``S`` a start (free). Or a 2-D array (nonzero / ``True`` = wall)
  with ``goals`` and ``starts`` given as ``(row, col)`` pairs.
* **State.** One per non-wall cell, in row-major order: ``meta["cells"][state] =
  (row, col)`` and ``meta["state_of"][row, col] = state`` (−1 at walls).
* **Actions** of the person: 0 ``"left"`` (col − 1), 1 ``"right"`` (col + 1), 2 ``"up"``
  (row − 1), 3 ``"down"`` (row + 1), and 4 ``"stay"`` when ``allow_stay``. A move into a
  wall or off the layout leaves the person in place. The robot has one action,
  ``"noop"``.
* **Slip.** With probability ``slip`` the intended move is replaced by a uniformly
  drawn move among the *other* actions (each ``slip / (A − 1)``); ``slip = 0`` gives a
  deterministic game (K = 1 successor), otherwise K = A successors in the sparse form.
* **Reward.** ``−step_cost`` per step taken from a non-goal cell, plus ``goal_reward``
  when the step enters a goal; goals are terminal (absorbing, zero reward after).
* **P0.** Uniform over the start cells; without starts, uniform over every free
  non-goal cell.

Every free cell must be able to reach a goal (else its value is unbounded at γ = 1);
the builder checks it by breadth-first search and names the first cell that cannot.
The transition is built in sparse successor form: memory is O(S · A), never O(S²).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import torch

from ..game import CIRLGame

__all__ = ["ACTION_NAMES", "ENV_ID", "boltzmann_walks", "make_maze", "parse_layout",
           "random_layout"]

ENV_ID = "maze-v0"
ACTION_NAMES = ("left", "right", "up", "down", "stay")
_MOVES = torch.tensor([[0, -1], [0, 1], [-1, 0], [1, 0], [0, 0]])  # (Δrow, Δcol) per action
_FREE, _WALL, _GOAL, _START = ".", "#", "G", "S"


def _pairs(name: str, value, rows: int, cols: int) -> list[tuple[int, int]]:
    out = []
    for p in value:
        p = tuple(p) if isinstance(p, (list, tuple)) else p
        if (not isinstance(p, tuple) or len(p) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) for x in p)):
            raise ValueError(f"{name} must be (row, col) pairs of integers, got {p!r}")
        r, c = p
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(f"{name}: cell {p} lies outside the {rows}×{cols} layout")
        out.append((r, c))
    return out


def parse_layout(layout) -> tuple[torch.Tensor, list[tuple[int, int]], list[tuple[int, int]]]:
    """Read a layout into ``(wall [row, col] bool, goals, starts)``.

    Args:
        layout: a multi-line string (blank lines before the first row and after the last
            are ignored; a row of spaces inside is a row of free cells), a sequence of row
            strings, or a 2-D array / nested list (nonzero = wall; goals and starts then
            come from :func:`make_maze`'s arguments and are returned empty here).
    Raises:
        ValueError: ragged rows or unknown characters (naming row and column).
    """
    if isinstance(layout, str):
        # blank lines before the first row and after the last are the string's framing;
        # a line of spaces between rows is a row of free cells
        layout = layout.splitlines()
        while layout and not layout[0].strip():
            layout.pop(0)
        while layout and not layout[-1].strip():
            layout.pop()
    if isinstance(layout, torch.Tensor) or (
            isinstance(layout, Sequence) and layout and not isinstance(layout[0], str)):
        wall = torch.as_tensor(layout)
        if wall.dim() != 2 or min(wall.shape) < 1:
            raise ValueError(f"an array layout must be 2-D [row, col], got shape "
                             f"{tuple(wall.shape)}")
        return wall != 0, [], []
    rows = list(layout)
    if not rows:
        raise ValueError("the layout is empty")
    width = len(rows[0])
    goals, starts = [], []
    wall = torch.zeros(len(rows), width, dtype=torch.bool)
    for r, row in enumerate(rows):
        if not isinstance(row, str):
            raise ValueError(f"layout row {r} must be a string, got {row!r}")
        if len(row) != width:
            raise ValueError(f"layout row {r} has {len(row)} characters, row 0 has {width} "
                             "(rows must have equal length)")
        for c, ch in enumerate(row):
            if ch == _WALL:
                wall[r, c] = True
            elif ch == _GOAL:
                goals.append((r, c))
            elif ch == _START:
                starts.append((r, c))
            elif ch not in (_FREE, " "):
                raise ValueError(f"layout row {r}, column {c}: unknown character {ch!r} "
                                 "(use '#' wall, '.' free, 'G' goal, 'S' start)")
    return wall, goals, starts


def make_maze(
    layout,
    *,
    goals: Sequence[Sequence[int]] | None = None,
    starts: Sequence[Sequence[int]] | None = None,
    step_cost: float = 1.0,
    goal_reward: float = 0.0,
    slip: float = 0.0,
    allow_stay: bool = False,
    gamma: float = 1.0,
    name: str | None = None,
) -> CIRLGame:
    """Build a maze as a :class:`~pfhdp_torch.game.CIRLGame` with a no-op robot.

    Args:
        layout: ASCII rows (``#`` wall, ``.`` free, ``G`` goal, ``S`` start), one
            multi-line string, or a 2-D array ``[row, col]`` (nonzero = wall).
        goals, starts: extra ``(row, col)`` cells (needed with an array layout).
        step_cost: c ≥ 0: r = −c per step from a non-goal cell.
        goal_reward: added to the reward of a step that enters a goal.
        slip: probability ∈ [0, 1) that a move is replaced by another action (uniform).
        allow_stay: add a fifth action ``"stay"``.
        gamma: discount γ ∈ [0, 1] (γ = 1 is fine: every cell reaches a goal).
        name: the game's name (default ``maze-<rows>x<cols>``).
    Returns:
        A game with one state per non-wall cell, 4 (or 5) human actions, 1 robot action
        and 1 preference; ``meta`` holds ``"env_id"``, ``"params"``, ``"cells"``
        (``[state, 2]`` (row, col)), ``"state_of"`` (``[row, col]``, −1 at walls),
        ``"goals"`` and ``"starts"`` (``[n, 2]``).
    Raises:
        ValueError: a bad layout, cell, cost or slip; a free cell that cannot reach a goal.
    """
    wall, g0, s0 = parse_layout(layout)
    R, C = wall.shape
    goals_l = g0 + _pairs("goals", goals or [], R, C)
    starts_l = s0 + _pairs("starts", starts or [], R, C)
    for what, cells in (("goal", goals_l), ("start", starts_l)):
        for r, c in cells:
            if bool(wall[r, c]):
                raise ValueError(f"{what} cell ({r}, {c}) is a wall")
    if not goals_l:
        raise ValueError("a maze needs at least one goal ('G' in the layout or goals=)")
    for key, v in (("step_cost", step_cost), ("goal_reward", goal_reward)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or abs(v) == float(
                "inf"):
            raise ValueError(f"{key} must be a finite number, got {v!r}")
    if step_cost < 0:
        raise ValueError(f"step_cost must be ≥ 0, got {step_cost}")
    if isinstance(slip, bool) or not isinstance(slip, (int, float)) or not 0 <= slip < 1:
        raise ValueError(f"slip must be a probability in [0, 1), got {slip!r}")
    if not isinstance(allow_stay, bool):
        raise ValueError(f"allow_stay must be true or false, got {allow_stay!r}")

    free = ~wall
    state_of = torch.full((R, C), -1, dtype=torch.long)
    cells = free.nonzero()  # [state, 2], row-major
    S = cells.shape[0]
    state_of[cells[:, 0], cells[:, 1]] = torch.arange(S)
    A = 5 if allow_stay else 4
    moves = _MOVES[:A]
    target = cells[:, None, :] + moves[None]  # [state, action, 2]
    inside = ((target >= 0) & (target < torch.tensor([R, C]))).all(-1)
    tr, tc = target[..., 0].clamp(0, R - 1), target[..., 1].clamp(0, C - 1)
    dest = torch.where(inside & free[tr, tc], state_of[tr, tc],
                       torch.arange(S)[:, None])  # [state, action]: blocked moves stay put
    is_goal = torch.zeros(S, dtype=torch.bool)
    for r, c in goals_l:
        is_goal[state_of[r, c]] = True

    # reachability of a goal (reverse BFS over the intended moves)
    preds: list[list[int]] = [[] for _ in range(S)]
    for s, row in enumerate(dest.tolist()):
        for s2 in row:
            preds[s2].append(s)
    reach = is_goal.clone()
    queue = deque(is_goal.nonzero().flatten().tolist())
    while queue:
        s2 = queue.popleft()
        for s in preds[s2]:
            if not reach[s]:
                reach[s] = True
                queue.append(s)
    if not bool(reach.all()):
        s = int((~reach).nonzero()[0])
        r, c = cells[s].tolist()
        raise ValueError(f"cell ({r}, {c}) cannot reach a goal (walled in); make it a wall "
                         "or open a path")

    dtype = torch.get_default_dtype()
    # r(s, a) = −c + goal_reward · [the move enters a goal]; zero at goals (terminal)
    enters = is_goal[dest] & ~is_goal[:, None]
    if slip > 0:
        # successor k is the cell reached by action k: p = 1 − slip for the intended
        # action, slip / (A − 1) for each other one
        nxt = dest[:, None, :].expand(S, A, A)  # [state, action_h, k]
        prob = torch.full((A, A), slip / (A - 1), dtype=dtype)
        prob.fill_diagonal_(1 - slip)
        prob = prob.expand(S, A, A)
        bonus = (prob * enters[:, None, :].to(dtype)).sum(-1)  # expected goal reward
        nxt, prob = nxt[:, :, None, :], prob[:, :, None, :]
    else:
        nxt = dest[:, :, None, None]  # [state, action_h, action_r, 1]
        prob = torch.ones(S, A, 1, 1, dtype=dtype)
        bonus = enters.to(dtype)
    reward = -float(step_cost) + float(goal_reward) * bonus  # [state, action_h]
    reward = reward.masked_fill(is_goal[:, None], 0.0)[:, :, None, None]
    initial = torch.zeros(S, dtype=dtype)
    if starts_l:
        for r, c in starts_l:
            initial[state_of[r, c]] += 1.0
    else:
        initial[~is_goal] = 1.0
        if not bool((~is_goal).any()):
            raise ValueError("every free cell is a goal: nothing to walk")
    initial /= initial.sum()
    if bool((initial[is_goal] > 0).any()):
        raise ValueError("a start cell is also a goal")
    return CIRLGame(
        next_state=nxt.contiguous(),
        next_prob=prob.contiguous(),
        reward=reward.contiguous(),
        terminal=is_goal,
        initial=initial,
        prior=torch.ones(1, dtype=dtype),
        gamma=float(gamma),
        theta_features=torch.ones(1, 1, dtype=dtype),
        name=name or f"maze-{R}x{C}",
        action_h_names=ACTION_NAMES[:A],
        action_r_names=("noop",),
        theta_names=("goal",),
        meta=dict(
            env_id=ENV_ID,
            params=dict(step_cost=float(step_cost), goal_reward=float(goal_reward),
                        slip=float(slip), allow_stay=allow_stay, gamma=float(gamma)),
            cells=cells, state_of=state_of,
            goals=torch.tensor(goals_l, dtype=torch.long).view(-1, 2),
            starts=torch.tensor(starts_l, dtype=torch.long).view(-1, 2),
        ),
    )


def random_layout(rows: int, cols: int, *, seed: int = 0, wall_fraction: float = 0.25
                  ) -> list[str]:
    """A random maze layout (ASCII rows) for synthetic data: a walled border, interior
    walls with probability ``wall_fraction``, one goal; free cells cut off from the goal
    become walls, so every free cell can reach it.

    Args:
        rows, cols: the layout's size including the border (≥ 3).
        seed: seed of the ``torch.Generator`` drawing walls and the goal.
        wall_fraction: probability ∈ [0, 1) that an interior cell is a wall.
    """
    if rows < 3 or cols < 3:
        raise ValueError(f"a layout needs at least 3×3 cells (border included), got "
                         f"{rows}×{cols}")
    if not 0 <= wall_fraction < 1:
        raise ValueError(f"wall_fraction must lie in [0, 1), got {wall_fraction}")
    g = torch.Generator().manual_seed(int(seed))
    wall = torch.rand(rows, cols, generator=g) < wall_fraction
    wall[0, :] = wall[-1, :] = True
    wall[:, 0] = wall[:, -1] = True
    free = (~wall).nonzero()
    if len(free) < 2:
        wall[1, 1] = wall[1, 2 if cols > 3 else 1] = False
        free = (~wall).nonzero()
    goal = tuple(free[int(torch.randint(len(free), (1,), generator=g))].tolist())
    seen = {goal}
    queue = deque([goal])
    while queue:  # the goal's connected component (moves are reversible)
        r, c = queue.popleft()
        for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
            q = (r + dr, c + dc)
            if not wall[q] and q not in seen:
                seen.add(q)
                queue.append(q)
    out = []
    for r in range(rows):
        out.append("".join("G" if (r, c) == goal else "." if (r, c) in seen else "#"
                           for c in range(cols)))
    return out


def boltzmann_walks(game: CIRLGame, beta: float, *, num_walks: int, max_steps: int,
                    generator: torch.Generator, depth: int = 0, model: str | None = None,
                    person: str | None = None, prefix: str = "walk-") -> list:
    """Sample walks of a Boltzmann-rational person in a robot-free game (|A_R| = 1):
    a_H ~ π(a_H | s) ∝ exp(β Qᵈ(s, a_H, 0; θ = 0)) (Eq. 1; d = 0: Q* itself), s' ~ T,
    from s ~ P0 until a terminal state or ``max_steps`` moves; vectorised over walks.

    Returns:
        :class:`~pfhdp_torch.inference.Trace` objects (states before each move; a walk
        ends before its terminal state), ids ``prefix + index``.
    """
    from ..inference.traces import Trace
    from ..planning import value_iteration

    if game.num_actions_r != 1:
        raise ValueError("boltzmann_walks needs a robot-free game (|A_R| = 1)")
    if depth == 0:
        log_pi = torch.log_softmax(beta * value_iteration(game)[:, :, 0, 0], -1)
    else:  # Qᵈ does not depend on the belief when |A_R| = 1
        from ..planning import BeliefSpacePlanner

        states = torch.arange(game.num_states)
        out = BeliefSpacePlanner(game, depth=depth).evaluate(
            states, game.prior.expand(game.num_states, -1), float(beta))
        log_pi = out.log_pi_h[:, :, 0, 0]  # [state, action_h]
    n = num_walks
    s = torch.multinomial(game.initial, n, replacement=True, generator=generator)
    states = torch.empty(n, max_steps, dtype=torch.long)
    actions = torch.empty(n, max_steps, dtype=torch.long)
    alive = torch.ones(n, dtype=torch.bool)
    length = torch.zeros(n, dtype=torch.long)
    for t in range(max_steps):
        alive &= ~game.terminal[s]
        if not bool(alive.any()):
            break
        a = torch.multinomial(log_pi[s].exp(), 1, generator=generator).squeeze(-1)
        states[:, t], actions[:, t] = s, a
        length += alive.long()
        u = torch.rand(n, generator=generator, dtype=game.dtype)
        s = torch.where(alive, game.step(s, a, torch.zeros_like(a), u), s)
    out = []
    for i in range(n):
        L = int(length[i])
        if L == 0:
            continue
        out.append(Trace(f"{prefix}{i}", states[i, :L].clone(), torch.zeros(L, dtype=torch.long),
                         actions[i, :L].clone(), model=model, person=person))
    return out
