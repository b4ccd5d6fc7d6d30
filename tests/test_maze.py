"""Mazes (``maze-v0``): layout parsing, the sparse transition against a dense reference
built cell by cell, Q* against breadth-first distances, and every construction error."""

from __future__ import annotations

from collections import deque

import pytest
import torch

from pfhdp_torch import load_model, make_game, make_maze, value_iteration
from pfhdp_torch.envs.maze import ACTION_NAMES

LAYOUT = [
    "#######",
    "#S..#G#",
    "#.#.#.#",
    "#.#...#",
    "#######",
]


def _bfs_distance(layout: list[str]) -> dict[tuple[int, int], int]:
    """Steps from every free cell to the nearest goal (4-neighbour moves)."""
    goals = [(r, c) for r, row in enumerate(layout) for c, ch in enumerate(row) if ch == "G"]
    dist = {g: 0 for g in goals}
    queue = deque(goals)
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
            q = (r + dr, c + dc)
            if layout[q[0]][q[1]] != "#" and q not in dist:
                dist[q] = dist[(r, c)] + 1
                queue.append(q)
    return dist


def _dense_reference(layout: list[str], slip: float) -> torch.Tensor:
    """T[s, a, s'] cell by cell, straight from the rules in the module docstring."""
    cells = [(r, c) for r, row in enumerate(layout) for c, ch in enumerate(row) if ch != "#"]
    index = {cell: i for i, cell in enumerate(cells)}
    moves = [(0, -1), (0, 1), (-1, 0), (1, 0)]
    T = torch.zeros(len(cells), 4, len(cells), dtype=torch.float64)
    for s, (r, c) in enumerate(cells):
        for a in range(4):
            for b, (dr, dc) in enumerate(moves):
                p = 1 - slip if a == b else slip / 3
                q = (r + dr, c + dc)
                T[s, a, index.get(q, s)] += p
    return T


def test_layout_states_actions_and_meta():
    g = make_maze(LAYOUT)
    free = sum(ch != "#" for row in LAYOUT for ch in row)
    assert (g.num_states, g.num_actions_h, g.num_actions_r, g.num_thetas) == (free, 4, 1, 1)
    assert g.action_h_names == ACTION_NAMES[:4] and g.action_r_names == ("noop",)
    cells, state_of = g.meta["cells"], g.meta["state_of"]
    for s, (r, c) in enumerate(cells.tolist()):
        assert LAYOUT[r][c] != "#" and int(state_of[r, c]) == s
    assert int(state_of[0, 0]) == -1
    start = int(state_of[1, 1])
    assert g.initial[start] == 1 and g.initial.sum() == 1
    assert g.terminal.tolist() == [LAYOUT[r][c] == "G" for r, c in cells.tolist()]
    assert g.is_deterministic


@pytest.mark.parametrize("slip", [0.0, 0.3])
def test_transition_matches_cell_by_cell_reference(slip):
    g = make_maze(LAYOUT, slip=slip)
    ref = _dense_reference(LAYOUT, slip)
    torch.testing.assert_close(g.transition[:, :, 0].double(), ref)


def test_qstar_is_minus_the_bfs_distance():
    g = make_maze(LAYOUT, step_cost=1.0)
    q = value_iteration(g)[:, :, 0, 0]  # [state, action_h]
    dist = _bfs_distance(LAYOUT)
    moves = [(0, -1), (0, 1), (-1, 0), (1, 0)]
    for s, (r, c) in enumerate(g.meta["cells"].tolist()):
        if LAYOUT[r][c] == "G":
            assert q[s].abs().max() == 0  # terminal
            continue
        for a, (dr, dc) in enumerate(moves):
            nr, nc = r + dr, c + dc
            nxt = (nr, nc) if LAYOUT[nr][nc] != "#" else (r, c)
            assert float(q[s, a]) == pytest.approx(-1.0 - dist[nxt]), (s, a)


def test_goal_reward_and_step_cost_and_stay():
    g = make_maze(["#####", "#S.G#", "#####"], step_cost=0.5, goal_reward=2.0, allow_stay=True)
    assert g.num_actions_h == 5
    s = int(g.meta["state_of"][1, 2])
    # right enters the goal: −0.5 + 2; stay: −0.5
    assert float(g.reward[s, 1, 0, 0]) == 1.5 and float(g.reward[s, 4, 0, 0]) == -0.5


def test_array_layout_with_goals_and_starts():
    wall = torch.tensor([[1, 1, 1, 1], [1, 0, 0, 1], [1, 1, 1, 1]])
    g = make_maze(wall, goals=[(1, 2)], starts=[(1, 1)])
    ascii_ = make_maze(["####", "#SG#", "####"])
    assert torch.equal(g.next_state, ascii_.next_state) and torch.equal(g.initial, ascii_.initial)


def test_starts_default_to_every_free_non_goal_cell():
    g = make_maze(["#####", "#..G#", "#####"])
    assert g.initial.tolist() == [0.5, 0.5, 0.0]


def test_model_file_maze(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('name = "m"\n[game]\nenv = "maze-v0"\nlayout = ["#####", "#S.G#", "#####"]\n'
                 'slip = 0.1\n[human]\ndepth = 0\n')
    g = load_model(p).build_game()
    assert g.num_states == 3 and not g.is_deterministic
    assert torch.equal(make_game("maze-v0", layout=["#####", "#S.G#", "#####"],
                                 slip=0.1).next_state, g.next_state)


@pytest.mark.parametrize("layout, kw, match", [
    (["####", "#S.#G"], {}, r"row 1 has 5 characters, row 0 has 4"),
    (["#S?G#"], {}, r"row 0, column 2: unknown character '\?'"),
    (["#S.#"], {}, "needs at least one goal"),
    (["#####", "#S#G#", "#####"], {}, r"cell \(1, 1\) cannot reach a goal"),
    (["#S.G#"], {"goals": [(0, 0)]}, r"goal cell \(0, 0\) is a wall"),
    (["#S.G#"], {"goals": [(3, 0)]}, r"cell \(3, 0\) lies outside the 1×5 layout"),
    (["#S.G#"], {"slip": 1.0}, r"slip must be a probability in \[0, 1\)"),
    (["#S.G#"], {"step_cost": -1}, "step_cost must be ≥ 0"),
    (["#S.G#"], {"step_cost": float("nan")}, "step_cost must be a finite number"),
    (torch.zeros(3), {}, r"must be 2-D \[row, col\]"),
])
def test_construction_errors(layout, kw, match):
    with pytest.raises(ValueError, match=match):
        make_maze(layout, **kw)


def test_model_file_error_names_the_file(tmp_path):
    from pfhdp_torch import ModelFileError

    p = tmp_path / "bad.toml"
    p.write_text('[game]\nenv = "maze-v0"\nlayout = ["#S?G#"]\n')
    with pytest.raises(ModelFileError, match=r"bad.toml: \[game\]: .*unknown character"):
        load_model(p).build_game()
