"""Mazes: robot-free navigation games from an ASCII layout or arrays (``"maze-v0"``).

For human navigation data (a person walks a maze to a goal; no robot acts) the game is
a CIRL game with a *no-op robot* (|A_R| = 1) and one preference (|Θ| = 1), so fitting
the person's rationality β needs no belief tracker (docs/datasets.md). This module
fixes one reading of a maze:

* **Layout.** Rows of characters, row 0 on top: ``#`` a wall, ``.`` or a space a free
  cell, ``G`` a goal, ``S`` a start (free), a lowercase letter ``a`` … ``z`` a free cell
  of that *tile type*. Or a 2-D array (nonzero / ``True`` = wall, no tile types) with
  ``goals`` and ``starts`` given as ``(row, col)`` pairs.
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
  when the step enters a goal, minus ``tile_costs[x]`` when the step enters a cell of
  tile type x (a move that leaves the person in place enters nothing); goals are
  terminal (absorbing, zero reward after). With ``slip`` the reward is its expectation
  over the successors.
* **Θ** is one preference (``"goal"``) unless ``theta_tiles`` lists tile types whose
  cost is unknown: then θ says which of them are costly, |Θ| = 2^n for n types, in
  ``itertools.product((safe, costly), repeat=n)`` order (θ index k makes type i costly iff
  bit n − 1 − i of k is set: θ 0 ``"none"``, θ 2^n − 1 every one); θ's name lists its
  costly types joined by ``+`` (``"a+c"``), ``theta_features[θ]`` its 0/1 bits, the
  prior is uniform. A step entering a costly type pays ``costly_tile_cost`` (one shared
  weight) on top of that type's own ``tile_costs`` entry.
* **Reward features** (:meth:`~pfhdp_torch.game.CIRLGame.with_reward_weights`; weights
  are the magnitudes above, features carry the sign), in this order:

      step_cost          φ = −1 on every step from a non-goal cell
      goal_reward        φ = +P(the step enters a goal)
      tile_cost.<x>      φ = −P(the step enters a cell of type x), one per type of the
                         layout (weight tile_costs[x], 0 when not given)
      costly_tile        φ = −P(the step enters a cell of a type costly under θ), only
                         with theta_tiles (weight costly_tile_cost)

  so r = Σ_k w_k φ_k; a model file's ``[reward]`` section sets the weights by name.
* **P0.** Uniform over the start cells; without starts, uniform over every free
  non-goal cell.

Every free cell must be able to reach a goal (else its value is unbounded at γ = 1);
the builder checks it by breadth-first search and names the first cell that cannot.
The transition is built in sparse successor form: memory is O(S · A), never O(S²).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence

import torch

from ..game import CIRLGame

__all__ = ["ACTION_NAMES", "ENV_ID", "boltzmann_walks", "layout_tiles", "make_maze",
           "parse_layout", "random_layout"]

ENV_ID = "maze-v0"
ACTION_NAMES = ("left", "right", "up", "down", "stay")
_MOVES = torch.tensor([[0, -1], [0, 1], [-1, 0], [1, 0], [0, 0]])  # (Δrow, Δcol) per action
_FREE, _WALL, _GOAL, _START = ".", "#", "G", "S"
_TILES = "abcdefghijklmnopqrstuvwxyz"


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
            elif ch not in (_FREE, " ") and ch not in _TILES:
                raise ValueError(f"layout row {r}, column {c}: unknown character {ch!r} "
                                 "(use '#' wall, '.' free, 'G' goal, 'S' start, a-z a tile "
                                 "type)")
    return wall, goals, starts


def layout_tiles(layout) -> torch.Tensor:
    """The tile type of every cell of a layout, ``[row, col]`` long: the letter's index
    (``a`` = 0 … ``z`` = 25), −1 on cells without a type (and everywhere for an array
    layout). The layout is read as :func:`parse_layout` reads it."""
    wall = parse_layout(layout)[0]
    tiles = torch.full(wall.shape, -1, dtype=torch.long)
    if isinstance(layout, str):
        rows = layout.splitlines()
        while rows and not rows[0].strip():
            rows.pop(0)
    elif isinstance(layout, torch.Tensor) or (
            isinstance(layout, Sequence) and layout and not isinstance(layout[0], str)):
        return tiles
    else:
        rows = list(layout)
    for r in range(wall.shape[0]):
        for c, ch in enumerate(rows[r]):
            if ch in _TILES:
                tiles[r, c] = _TILES.index(ch)
    return tiles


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
    tile_costs: Mapping[str, float] | None = None,
    theta_tiles: Sequence[str] | None = None,
    costly_tile_cost: float = 1.0,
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
        tile_costs: ``{letter: cost ≥ 0}``, the cost paid by a step entering a cell of
            that tile type (types of the layout left out cost 0).
        theta_tiles: tile types whose cost θ decides (module docstring): |Θ| = 2^n.
        costly_tile_cost: the cost ≥ 0 of entering a type that θ makes costly (the weight
            of the feature ``"costly_tile"``).
        name: the game's name (default ``maze-<rows>x<cols>``).
    Returns:
        A game with one state per non-wall cell, 4 (or 5) human actions, 1 robot action,
        1 preference (2^n with ``theta_tiles``) and the reward features of the module
        docstring; ``meta`` holds ``"env_id"``, ``"params"``, ``"cells"``
        (``[state, 2]`` (row, col)), ``"state_of"`` (``[row, col]``, −1 at walls),
        ``"goals"`` and ``"starts"`` (``[n, 2]``), ``"tile_types"`` (the letters of the
        layout, sorted) and ``"tiles"`` (``[state]``, the index of a state's type in
        ``tile_types``, −1 for none).
    Raises:
        ValueError: a bad layout, cell, cost or slip; a tile letter the layout does not
            hold; a free cell that cannot reach a goal.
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
    letter_grid = layout_tiles(layout)  # [row, col]: letter index, −1 none
    types = tuple(_TILES[i] for i in sorted(set(letter_grid[letter_grid >= 0].tolist())))
    costs = _check_tiles(tile_costs, theta_tiles, costly_tile_cost, types)
    theta_types = tuple(theta_tiles or ())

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
    if slip > 0:
        # successor k is the cell reached by action k: p = 1 − slip for the intended
        # action, slip / (A − 1) for each other one
        nxt = dest[:, None, :].expand(S, A, A)  # [state, action_h, k]
        prob = torch.full((A, A), slip / (A - 1), dtype=dtype)
        prob.fill_diagonal_(1 - slip)
        prob = prob.expand(S, A, A)
        slip_prob = prob  # [state, action_h, k]

        def expect(event):  # P(event) of each (s, a_H) under the slip, [state, action_h]
            return (slip_prob * event[:, None, :].to(dtype)).sum(-1)

        nxt, prob = nxt[:, :, None, :], prob[:, :, None, :]
    else:
        nxt = dest[:, :, None, None]  # [state, action_h, action_r, 1]
        prob = torch.ones(S, A, 1, 1, dtype=dtype)

        def expect(event):
            return event.to(dtype)

    # reward features [feature, state, action_h, theta], zero at goals (terminal)
    moved = dest != torch.arange(S)[:, None]  # [state, action]: the step enters a cell
    tile = letter_grid[cells[:, 0], cells[:, 1]]  # [state] letter index, −1 none
    names = ["step_cost", "goal_reward"]
    weights = [float(step_cost), float(goal_reward)]
    phi = [torch.full((S, A), -1.0, dtype=dtype), expect(is_goal[dest] & ~is_goal[:, None])]
    enters_type = {}
    for x in types:
        enters_type[x] = expect(moved & (tile[dest] == _TILES.index(x)))
        names.append(f"tile_cost.{x}")
        weights.append(costs.get(x, 0.0))
        phi.append(-enters_type[x])
    n = len(theta_types)
    bits = ((torch.arange(2**n)[:, None] >> torch.arange(n - 1, -1, -1)) & 1).to(dtype)
    phi = torch.stack(phi)[..., None].expand(-1, -1, -1, 2**n)  # [feature, S, A, Θ]
    if n:
        costly = torch.stack([enters_type[x] for x in theta_types], -1)  # [S, A, n]
        phi = torch.cat([phi, -(costly @ bits.T)[None]])  # P(enter a costly type | θ)
        names.append("costly_tile")
        weights.append(float(costly_tile_cost))
    phi = phi.masked_fill(is_goal[None, :, None, None], 0.0)
    reward = torch.zeros(S, A, 2**n, dtype=dtype)
    for w, f in zip(weights, phi):  # r = Σ_k w_k φ_k, term by term in feature order
        reward = reward + w * f
    reward = reward.masked_fill(is_goal[:, None, None], 0.0)[:, :, None, :]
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
        prior=torch.full((2**n,), 1.0 / 2**n, dtype=dtype),
        gamma=float(gamma),
        theta_features=bits if n else torch.ones(1, 1, dtype=dtype),
        name=name or f"maze-{R}x{C}",
        action_h_names=ACTION_NAMES[:A],
        action_r_names=("noop",),
        theta_names=(tuple("+".join(x for x, b in zip(theta_types, row) if b) or "none"
                           for row in bits.tolist()) if n else ("goal",)),
        reward_features=phi[:, :, :, None, :].contiguous(),
        reward_feature_names=tuple(names),
        reward_weights=torch.tensor(weights, dtype=dtype),
        meta=dict(
            env_id=ENV_ID,
            params=dict(step_cost=float(step_cost), goal_reward=float(goal_reward),
                        slip=float(slip), allow_stay=allow_stay, gamma=float(gamma),
                        tile_costs=dict(costs), theta_tiles=list(theta_types),
                        costly_tile_cost=float(costly_tile_cost)),
            cells=cells, state_of=state_of,
            goals=torch.tensor(goals_l, dtype=torch.long).view(-1, 2),
            starts=torch.tensor(starts_l, dtype=torch.long).view(-1, 2),
            tile_types=types,
            tiles=torch.tensor([types.index(_TILES[i]) if i >= 0 else -1
                                for i in tile.tolist()], dtype=torch.long),
        ),
    )


def _number(key: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v or abs(v) == float(
            "inf") or v < 0:
        raise ValueError(f"{key} must be a finite number ≥ 0, got {v!r}")
    return float(v)


def _check_tiles(tile_costs, theta_tiles, costly_tile_cost, types: tuple[str, ...]
                 ) -> dict[str, float]:
    """Validate the tile arguments of :func:`make_maze` against the layout's ``types``;
    returns the costs as ``{letter: float}``."""
    where = "the layout holds no tile types" if not types else (
        f"the layout's tile types are {', '.join(types)}")
    if tile_costs is None:
        tile_costs = {}
    if not isinstance(tile_costs, Mapping):
        raise ValueError(f"tile_costs must be a table {{letter: cost}}, got {tile_costs!r}")
    costs = {}
    for x, v in tile_costs.items():
        if x not in types:
            raise ValueError(f"tile_costs: tile type {x!r} is not in the layout ({where})")
        costs[x] = _number(f"tile_costs[{x!r}]", v)
    _number("costly_tile_cost", costly_tile_cost)
    if theta_tiles is None:
        return costs
    if isinstance(theta_tiles, str) or not isinstance(theta_tiles, Sequence):
        raise ValueError(f"theta_tiles must be a list of tile letters, got {theta_tiles!r}")
    for i, x in enumerate(theta_tiles):
        if x not in types:
            raise ValueError(f"theta_tiles[{i}] = {x!r} is not a tile type of the layout "
                             f"({where})")
        if list(theta_tiles).count(x) > 1:
            raise ValueError(f"theta_tiles lists {x!r} twice")
    if len(theta_tiles) > 10:
        raise ValueError(f"theta_tiles has {len(theta_tiles)} types; at most 10 (2^10 thetas)")
    return costs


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
