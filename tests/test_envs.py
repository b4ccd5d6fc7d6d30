"""Tests of the paper's environments (ChefWorld, GridWorld), the PettingZoo wrapper and
the ``make_game`` registry. Exact checks compare the vectorised tables against direct
scalar implementations of the rules in the module docstrings."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from pettingzoo.test import parallel_api_test

from pfhdp_torch.envs import (
    ENV_IDS,
    CIRLParallelEnv,
    make_chefworld,
    make_game,
    make_gridworld,
)
from pfhdp_torch.game import CIRLGame

# --------------------------------------------------------------------------- ChefWorld

FIXED_RECIPES = [(1, 0, 1), (2, 0, 0), (1, 1, 1), (0, 0, 5)]


def _chef_state(game: CIRLGame, counts) -> int:
    """Index of the state holding ``counts``."""
    hit = (game.meta["states"] == torch.tensor(counts)).all(-1).nonzero()
    assert hit.numel() == 1, f"{counts} is not a state"
    return int(hit)


def _chef_reference(counts, a_h, a_r, recipes, tau):
    """Direct scalar reading of the ChefWorld rules: returns (next counts, reward[theta])."""
    M = len(counts)
    stored = list(counts)
    for a in (a_h, a_r):  # H's addition first, then R's; refused beyond τ
        if a < M and sum(stored) + 1 <= tau:
            stored[a] += 1
    if a_h == M + 1 or a_r == M + 1:  # either agent cooks
        return [0] * M, [1.0 if tuple(stored) == tuple(r) else 0.0 for r in recipes]
    return stored, [0.0] * len(recipes)


@pytest.mark.parametrize(
    ("n", "m", "states", "actions"),
    [(4, 3, 56, 5), (6, 4, 126, 6), (8, 5, 252, 7), (10, 6, 462, 8)],
)
def test_chefworld_paper_sizes(n, m, states, actions):
    game = make_chefworld(num_recipes=n, num_ingredients=m)
    assert game.num_states == states == math.comb(m + 5, 5)
    assert game.num_actions_h == game.num_actions_r == actions
    assert game.num_thetas == n
    assert game.is_deterministic and not game.terminal.any()
    assert game.initial[0] == 1 and game.meta["states"][0].sum() == 0
    assert torch.allclose(game.prior, torch.full((n,), 1.0 / n))
    assert torch.equal(game.theta_features, torch.eye(n))
    assert game.meta["env_id"] == "chefworld-v0"
    assert tuple(game.meta["recipes"].shape) == (n, m)


def test_chefworld_state_order_and_names():
    game = make_chefworld(recipes=FIXED_RECIPES)
    states = game.meta["states"]
    assert states[:8].tolist() == [
        [0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [2, 0, 0], [1, 1, 0], [1, 0, 1], [0, 2, 0]
    ]
    totals = states.sum(-1)
    assert (totals[1:] >= totals[:-1]).all() and totals.max() == 5
    assert len({tuple(r) for r in states.tolist()}) == 56
    assert game.action_h_names == ("add:0", "add:1", "add:2", "wait", "cook")
    assert game.theta_names[0] == "recipe0=(1,0,1)"
    assert game.meta["params"]["recipes"] == [list(r) for r in FIXED_RECIPES]


def test_chefworld_hand_checked_transitions():
    game = make_chefworld(recipes=FIXED_RECIPES)
    ns, r = game.next_state[..., 0], game.reward
    add0, add1, add2, wait, cook = range(5)
    st = lambda *c: _chef_state(game, c)  # noqa: E731
    # Both additions fit: (1,0,0) + H:1 + R:2 = (1,1,1).
    assert ns[st(1, 0, 0), add1, add2] == st(1, 1, 1)
    # H adds first: at (4,0,0) H's ingredient 1 fills the storage, R's ingredient 2 is refused.
    assert ns[st(4, 0, 0), add1, add2] == st(4, 1, 0)
    assert ns[st(4, 0, 0), add2, add1] == st(4, 0, 1)
    # A full storage refuses both.
    assert ns[st(5, 0, 0), add0, add1] == st(5, 0, 0)
    assert ns[st(2, 1, 0), wait, wait] == st(2, 1, 0)
    # Cooking (by either agent, or both) empties the storage; reward 1 for the exact recipe only.
    for a_h, a_r in [(cook, wait), (wait, cook), (cook, cook)]:
        assert ns[st(1, 0, 1), a_h, a_r] == 0
        assert r[st(1, 0, 1), a_h, a_r].tolist() == [1, 0, 0, 0]
    # The other agent's addition lands before the dish is cooked: (1,0,0) + 2 → recipe 0.
    assert r[st(1, 0, 0), add2, cook].tolist() == [1, 0, 0, 0]
    assert r[st(1, 0, 0), cook, add2].tolist() == [1, 0, 0, 0]
    # A sub- or super-set of a recipe earns nothing.
    assert r[st(1, 0, 0), cook, wait].sum() == 0
    assert r[st(1, 1, 1), cook, add0].sum() == 0
    # A refused addition does not spoil a full recipe: (0,0,5) + refused 0 → recipe 3.
    assert r[st(0, 0, 5), add0, cook].tolist() == [0, 0, 0, 1]
    # No cook, no reward.
    assert r[:, :cook, :cook].abs().sum() == 0


def test_chefworld_matches_scalar_rules():
    game = make_chefworld(recipes=FIXED_RECIPES)
    states = game.meta["states"].tolist()
    index = {tuple(c): i for i, c in enumerate(states)}
    for s, counts in enumerate(states):
        for a_h, a_r in itertools.product(range(5), repeat=2):
            nxt, rew = _chef_reference(counts, a_h, a_r, FIXED_RECIPES, 5)
            assert int(game.next_state[s, a_h, a_r, 0]) == index[tuple(nxt)]
            assert game.reward[s, a_h, a_r].tolist() == rew


def test_chefworld_drawn_recipes_valid_and_seeded():
    game = make_chefworld(num_recipes=10, num_ingredients=6, recipe_seed=3)
    recipes = game.meta["recipes"]
    sizes = recipes.sum(-1)
    assert ((sizes >= 2) & (sizes <= 5)).all() and (recipes >= 0).all()
    assert len({tuple(r) for r in recipes.tolist()}) == 10
    again = make_chefworld(num_recipes=10, num_ingredients=6, recipe_seed=3)
    assert torch.equal(again.meta["recipes"], recipes)
    assert torch.equal(again.reward, game.reward)
    other = make_chefworld(num_recipes=10, num_ingredients=6, recipe_seed=4)
    assert not torch.equal(other.meta["recipes"], recipes)
    # Documented rule: a smaller N takes a prefix of the same seeded permutation.
    fewer = make_chefworld(num_recipes=4, num_ingredients=6, recipe_seed=3)
    assert torch.equal(fewer.meta["recipes"], recipes[:4])
    # Every multiset of 2..τ items can be drawn: with τ = 2 and M = 2 there are exactly 3.
    every = make_chefworld(num_recipes=3, num_ingredients=2, storage_limit=2)
    assert sorted(map(tuple, every.meta["recipes"].tolist())) == [(0, 2), (1, 1), (2, 0)]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(recipes=[(1, 0, 1), (1, 0, 1)]), r"recipe 1 = \(1, 0, 1\) repeats recipe 0"),
        (dict(recipes=[(1, 0, 1), (1, 0, 0)]), r"recipe 1 = \(1, 0, 0\).*between 2 and .* has 1"),
        (dict(recipes=[(3, 3, 0)]), r"recipe 0 = \(3, 3, 0\).*storage_limit = 5.*has 6"),
        (dict(recipes=[(1, 1)]), r"recipe 0 = \(1, 1\).*over the 3 ingredients.*shape \(2,\)"),
        (dict(recipes=[(2, -1, 1)]), r"recipe 0 = \(2, -1, 1\).*non-negative"),
        (dict(recipes=[(1.5, 0.5, 0.0)]), r"recipe 0 .*integer counts"),
        (dict(recipes=[]), r"at least one recipe"),
        (dict(recipes=FIXED_RECIPES, num_recipes=3), r"num_recipes = 3 disagrees with the 4"),
        (dict(num_recipes=53), r"num_recipes = 53 exceeds the 52 distinct multisets"),
        (dict(num_recipes=0), r"num_recipes must be ≥ 1, but got 0"),
        (dict(storage_limit=1), r"storage_limit must be ≥ 2, but got 1"),
        (dict(num_ingredients=2.0), r"num_ingredients must be an int"),
    ],
)
def test_chefworld_validation_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_chefworld(**kwargs)


def test_chefworld_gamma_validated_by_game():
    with pytest.raises(ValueError, match="gamma = 1 needs terminal states"):
        make_chefworld(gamma=1.0)


# --------------------------------------------------------------------------- GridWorld


def _rho_reference(row, col, theta, feature_coords, sigma):
    """ρ(x; θ) straight from its definition, one cell at a time."""
    for f, (fr, fc) in enumerate(feature_coords):
        if (row, col) == (fr, fc):
            return theta[f]
    return sum(
        t * math.exp(-((row - fr) ** 2 + (col - fc) ** 2) / (2 * sigma**2))
        for t, (fr, fc) in zip(theta, feature_coords)
    )


def _move_reference(row, col, action, size):
    dr, dc = {"left": (0, -1), "right": (0, 1), "up": (-1, 0), "down": (1, 0), "stay": (0, 0)}[
        action
    ]
    r, c = row + dr, col + dc
    return (r, c) if 0 <= r < size and 0 <= c < size else (row, col)


@pytest.mark.parametrize(("size", "f"), [(5, 3), (7, 4), (9, 5)])
def test_gridworld_paper_sizes(size, f):
    game = make_gridworld(size=size, num_features=f)
    C = size * size
    assert game.num_states == C * C and game.num_thetas == 2**f
    assert game.num_actions_h == game.num_actions_r == 5
    assert game.action_h_names == ("left", "right", "up", "down", "stay")
    cells = game.meta["feature_cells"]
    centre = (size // 2) * size + size // 2
    assert len(set(cells.tolist())) == f and centre not in cells.tolist()
    assert game.initial[centre * C + centre] == 1
    assert game.is_deterministic and not game.terminal.any()
    assert game.meta["env_id"] == "gridworld-v0"


def test_gridworld_theta_order_and_features():
    game = make_gridworld(size=5, num_features=3)
    expected = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=3)))
    assert torch.equal(game.theta_features, expected)
    assert torch.allclose(game.prior, torch.full((8,), 1 / 8))
    assert game.theta_names[0] == "(-1,-1,-1)" and game.theta_names[6] == "(+1,+1,-1)"


def test_gridworld_reward_at_feature_cell_is_theta_f_per_agent():
    size = 5
    game = make_gridworld(size=size, num_features=3)
    C, stay = size * size, 4
    centre = (size // 2) * size + size // 2
    thetas = game.theta_features
    rho_centre = [
        _rho_reference(2, 2, t.tolist(), game.meta["feature_coords"].tolist(), 1.0) for t in thetas
    ]
    for f, c in enumerate(game.meta["feature_cells"].tolist()):
        both = game.reward[c * C + c, stay, stay]  # [theta]
        assert torch.allclose(both, 2 * thetas[:, f])
        one = game.reward[c * C + centre, stay, stay]
        assert torch.allclose(one, thetas[:, f] + torch.tensor(rho_centre), atol=1e-6)


def test_gridworld_matches_scalar_formula():
    size, f, sigma = 5, 3, 0.7
    game = make_gridworld(size=size, num_features=f, sigma=sigma, feature_seed=11)
    C = size * size
    coords = game.meta["feature_coords"].tolist()
    gen = torch.Generator().manual_seed(0)
    picks = torch.stack(
        [
            torch.randint(C * C, (60,), generator=gen),
            torch.randint(5, (60,), generator=gen),
            torch.randint(5, (60,), generator=gen),
            torch.randint(2**f, (60,), generator=gen),
        ],
        dim=-1,
    ).tolist()
    # Include every feature cell as a destination as well as random entries.
    picks += [[c * C + c, 4, 4, 5] for c in game.meta["feature_cells"].tolist()]
    for s, a_h, a_r, k in picks:
        theta = game.theta_features[k].tolist()
        (hr, hc) = divmod(s // C, size)
        (rr, rc) = divmod(s % C, size)
        h2 = _move_reference(hr, hc, game.action_h_names[a_h], size)
        r2 = _move_reference(rr, rc, game.action_r_names[a_r], size)
        expect = _rho_reference(*h2, theta, coords, sigma)  # ρ(x_H'; θ)
        expect += _rho_reference(*r2, theta, coords, sigma)  # + ρ(x_R'; θ)
        assert game.reward[s, a_h, a_r, k].item() == pytest.approx(expect, abs=1e-5)
        next_cell_h, next_cell_r = h2[0] * size + h2[1], r2[0] * size + r2[1]
        assert int(game.next_state[s, a_h, a_r, 0]) == next_cell_h * C + next_cell_r


def test_gridworld_boundary_moves():
    size = 5
    game = make_gridworld(size=size)
    C = size * size
    left, right, up, down, stay = range(5)
    ns = game.next_state[..., 0]
    top_left, bottom_right = 0, C - 1
    s = top_left * C + bottom_right
    # Off-grid moves stay in place for each agent independently.
    assert ns[s, left, right] == s
    assert ns[s, up, down] == s
    assert ns[s, right, left] == 1 * C + (C - 2)
    assert ns[s, down, up] == size * C + (C - 1 - size)
    assert ns[s, stay, stay] == s


def test_gridworld_seeded_and_validated():
    a, b = make_gridworld(feature_seed=5), make_gridworld(feature_seed=5)
    assert torch.equal(a.meta["feature_cells"], b.meta["feature_cells"])
    assert torch.equal(a.reward, b.reward)
    c = make_gridworld(feature_seed=6)
    assert not torch.equal(a.meta["feature_cells"], c.meta["feature_cells"])
    with pytest.raises(ValueError, match="num_features = 9 exceeds the 8 non-centre cells"):
        make_gridworld(size=3, num_features=9)
    with pytest.raises(ValueError, match="sigma must be a finite number > 0, but got 0.0"):
        make_gridworld(sigma=0)
    with pytest.raises(ValueError, match="size must be ≥ 2, but got 1"):
        make_gridworld(size=1)


# -------------------------------------------------------------------------- PettingZoo


def _terminal_game() -> CIRLGame:
    """3 states; from 0 any joint action reaches 1 or the terminal 2 with prob. 1/2 each."""
    T = torch.zeros(3, 2, 3, 3)
    T[0, :, :, 1] = 0.5
    T[0, :, :, 2] = 0.5
    T[1, :, :, 0] = 1.0
    T[2, :, :, 2] = 1.0
    reward = torch.zeros(3, 2, 3, 2)
    reward[0, 1, 2] = torch.tensor([1.0, -1.0])
    return CIRLGame.from_tensors(
        reward=reward, transition=T, terminal=torch.tensor([False, False, True]), name="tiny"
    )


@pytest.mark.parametrize(
    "game",
    [
        make_chefworld(),
        make_gridworld(size=3, num_features=2),
        _terminal_game(),
    ],
    ids=["chefworld", "gridworld", "terminal"],
)
def test_parallel_api(game):
    # PettingZoo's conformance test warns on API violations; with warnings as errors
    # (pyproject) any such warning fails the test, so no filter is applied here.
    env = CIRLParallelEnv(game, max_steps=25)
    parallel_api_test(env, num_cycles=40)


def _episode(env: CIRLParallelEnv, seed: int):
    obs, infos = env.reset(seed=seed)
    trace = [(int(obs["human"]), infos["human"]["theta"])]
    act_rng = np.random.default_rng(seed)
    while env.agents:
        actions = {a: int(act_rng.integers(env.action_space(a).n)) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(actions)
        trace.append((int(obs["human"]), rew["human"], actions["human"], actions["robot"]))
    return trace


def test_episode_reproducible_and_consistent():
    game = make_gridworld(size=3, num_features=2)
    env = CIRLParallelEnv(game, max_steps=15)
    first, second = _episode(env, 7), _episode(env, 7)
    assert first == second and len(first) == 16
    # Rewards are r(s, a_H, a_R; θ̂), shared; observations are the state.
    obs, infos = env.reset(seed=1, options={"theta": 3})
    assert infos["human"] == {"state": int(obs["human"]), "theta": 3}
    assert infos["robot"] == {"state": int(obs["robot"])}
    assert isinstance(obs["robot"], np.int64)
    assert env.observation_space("robot").contains(obs["robot"])
    s = int(obs["human"])
    obs, rew, term, trunc, _ = env.step({"human": 0, "robot": 2})
    assert rew["human"] == rew["robot"] == pytest.approx(float(game.reward[s, 0, 2, 3]))
    assert int(obs["robot"]) == int(game.next_state[s, 0, 2, 0]) == int(env.state())
    assert term == {"human": False, "robot": False}


def test_truncation_and_termination():
    env = CIRLParallelEnv(make_chefworld(), max_steps=3)
    env.reset(seed=0)
    for t in range(3):
        _, _, term, trunc, _ = env.step({"human": 3, "robot": 3})
        assert trunc == dict.fromkeys(["human", "robot"], t == 2) and not any(term.values())
    assert env.agents == []
    assert env.step({}) == ({}, {}, {}, {}, {})
    with pytest.raises(ValueError, match="episode is over"):
        env.step({"human": 0, "robot": 0})

    # Stochastic successors: from state 0 the terminal state 2 comes with probability 1/2.
    # 2000 draws: sd of the frequency ≈ 0.011, tolerance 0.06 (> 5 sd; seeded, so exact).
    env = CIRLParallelEnv(_terminal_game(), max_steps=100)
    env.reset(seed=0)
    ends = 0
    for _ in range(2000):
        env.reset()
        _, _, term, _, _ = env.step({"human": 0, "robot": 0})
        ends += term["robot"]
        assert (env.agents == []) == term["robot"]
    assert abs(ends / 2000 - 0.5) < 0.06


def test_parallel_env_errors():
    env = CIRLParallelEnv(make_chefworld())
    with pytest.raises(ValueError, match=r"options\[\"theta\"\] must be an int in \[0, 4\)"):
        env.reset(seed=0, options={"theta": 4})
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"one action for each of \['human', 'robot'\]"):
        env.step({"human": 0})
    with pytest.raises(ValueError, match=r"robot's action must be an int in \[0, 5\), but got 5"):
        env.step({"human": 0, "robot": 5})
    with pytest.raises(ValueError, match="agent must be one of"):
        env.action_space("dog")
    with pytest.raises(ValueError, match="max_steps must be an int ≥ 1"):
        CIRLParallelEnv(make_chefworld(), max_steps=0)


# ---------------------------------------------------------------------------- registry


def test_make_game_registry():
    assert ENV_IDS == ("chefworld-v0", "gridworld-v0", "maze-v0")
    chef = make_game("chefworld-v0", num_recipes=6, num_ingredients=4)
    assert torch.equal(chef.reward, make_chefworld(num_recipes=6, num_ingredients=4).reward)
    grid = make_game("gridworld-v0", size=3, num_features=2)
    assert grid.num_states == 81 and grid.meta["params"]["size"] == 3
    with pytest.raises(ValueError, match=r"unknown env_id 'chef'; known ids are \['chefworld-v0'"):
        make_game("chef")
    with pytest.raises(ValueError, match=r"does not take parameter\(s\) \['num_feature'\]"):
        make_game("gridworld-v0", num_feature=3)
