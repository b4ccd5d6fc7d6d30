"""Reward as named weighted features (r = Σ_k w_k φ_k): the shipped models against digests
recorded by the code before features existed, every env's features, the game fields'
validation, ``with_reward_weights`` (and its gradient), ``to()``, the model files'
``[reward]`` section, and mazes with tile types."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from reference.record_model_digests import game_digest, maze_games, shipped_digests

from pfhdp_torch import CIRLGame, load_model, make_maze, value_iteration
from pfhdp_torch.config import parse_model
from pfhdp_torch.envs import make_chefworld, make_gridworld
from pfhdp_torch.errors import GameValidationError, ModelFileError

DIGESTS = json.loads(Path(__file__).with_name("reference").joinpath(
    "model_digests.json").read_text())


def test_shipped_models_and_mazes_keep_their_tensors_exactly():
    """Reward and transition of every shipped model (and two mazes) byte for byte as the
    code before reward features built them (tests/reference/model_digests.json)."""
    now = shipped_digests()
    assert sorted(now) == sorted(DIGESTS)
    for name, want in DIGESTS.items():
        assert now[name] == want, name


def test_shipped_models_reward_is_the_weighted_sum_of_their_features():
    for name in ("chefworld-4x3", "gridworld-5x5-f3"):
        g = load_model(name).build_game().to(torch.float64)
        total = torch.tensordot(g.reward_weights, g.reward_features, dims=1)
        torch.testing.assert_close(total, g.reward, rtol=0, atol=1e-6)
    for g in maze_games().values():
        assert g.reward_feature_names == ("step_cost", "goal_reward")
        assert g.reward_weight("step_cost") == g.meta["params"]["step_cost"]


def test_chefworld_dish_feature_is_the_cooked_recipe():
    g = make_chefworld(num_recipes=3)
    assert g.reward_feature_names == ("dish",)
    assert g.reward_weight("dish") == 1.0
    # φ_dish = 1 exactly when a dish equal to recipe θ is cooked: cook from the storage
    # holding recipe θ's counts
    states = g.meta["states"]
    cook = g.num_actions_h - 1
    for th, recipe in enumerate(g.meta["recipes"]):
        s = int((states == recipe).all(-1).nonzero()[0])
        wait = cook - 1
        row = g.reward_features[0, s, cook, wait]
        assert row.tolist() == [1.0 if k == th else 0.0 for k in range(g.num_thetas)]
    assert float(g.reward_features.sum()) == float(g.reward.sum())
    doubled = g.with_reward_weights({"dish": 2.0})
    torch.testing.assert_close(doubled.reward, 2 * g.reward)


def test_gridworld_features_one_per_feature_point():
    g = make_gridworld(size=3, num_features=2)
    assert g.reward_feature_names == ("feature.0", "feature.1")
    # dropping feature 1 leaves θ_0 (κ_0(x_H') + κ_0(x_R')): at the feature cell c_0 κ = 1
    only0 = g.with_reward_weights({"feature.1": 0.0})
    c0 = int(g.meta["feature_cells"][0])
    C = 9
    stay = 4
    s = c0 * C + c0  # both agents on c_0 and staying
    thetas = g.theta_features[:, 0]
    torch.testing.assert_close(only0.reward[s, stay, stay], 2 * thetas)


def _tiny(**kw):
    phi = torch.randn(2, 3, 2, 1, 2, dtype=torch.float64)
    w = torch.tensor([1.5, -0.5], dtype=torch.float64)
    args = dict(reward=torch.tensordot(w, phi, dims=1), next_state=torch.zeros(3, 2, 1,
                dtype=torch.long), reward_features=phi, reward_feature_names=("a", "b"),
                reward_weights=w)
    args.update(kw)
    return CIRLGame.from_tensors(**args)


def test_with_reward_weights_replaces_named_weights_and_keeps_the_rest():
    g = _tiny()
    h = g.with_reward_weights({"b": 2.0})
    assert h.reward_weights.tolist() == [1.5, 2.0]
    torch.testing.assert_close(h.reward, 1.5 * g.reward_features[0] + 2.0 * g.reward_features[1])
    assert h.next_state is g.next_state and h.meta is g.meta and h.prior is g.prior
    assert g.reward_weight("b") == -0.5  # the original is unchanged
    with pytest.raises(ValueError, match=r"no reward feature 'c'; its features are a, b"):
        g.with_reward_weights({"c": 1.0})
    with pytest.raises(ValueError, match="'a' must be finite"):
        g.with_reward_weights({"a": float("nan")})
    with pytest.raises(ValueError, match="'a' must be a scalar"):
        g.with_reward_weights({"a": torch.ones(2)})
    plain = CIRLGame.from_tensors(reward=torch.zeros(2, 1, 1, 1), next_state=torch.zeros(
        2, 1, 1, dtype=torch.long))
    assert plain.reward_features is None and plain.reward_weights is None
    with pytest.raises(ValueError, match="has no named reward features"):
        plain.with_reward_weights({"a": 1.0})
    with pytest.raises(ValueError, match="has no named reward features"):
        plain.reward_weight("a")


def test_with_reward_weights_is_differentiable():
    """∂/∂w_k of a function of the new reward is Σ φ_k · ∂f/∂r, and the gradient reaches
    value iteration's Q* too."""
    g = _tiny()
    w = torch.tensor(0.7, dtype=torch.float64, requires_grad=True)
    h = g.with_reward_weights({"a": w})
    probe = torch.randn_like(h.reward)
    (grad,) = torch.autograd.grad((h.reward * probe).sum(), w)
    torch.testing.assert_close(grad, (g.reward_features[0] * probe).sum())
    # and a gradient against the features of a game built from a feature tensor
    phi = g.reward_features.clone().requires_grad_(True)
    k = CIRLGame.from_tensors(next_state=g.next_state[..., 0], reward_features=phi,
                              reward_feature_names=("a", "b"), reward_weights=g.reward_weights)
    (gphi,) = torch.autograd.grad((k.with_reward_weights({"b": 3.0}).reward ** 2).sum(), phi)
    r = 1.5 * g.reward_features[0] + 3.0 * g.reward_features[1]
    torch.testing.assert_close(gphi, torch.stack([2 * r * 1.5, 2 * r * 3.0]))


def test_validation_errors_name_the_problem():
    phi = torch.randn(2, 3, 2, 1, 2, dtype=torch.float64)
    with pytest.raises(GameValidationError, match=r"reward must equal Σ_k .* at \[s=0"):
        _tiny(reward=torch.zeros(3, 2, 1, 2, dtype=torch.float64))
    with pytest.raises(GameValidationError, match="must be unique, but \\['a'\\] repeat"):
        _tiny(reward_feature_names=("a", "a"))
    with pytest.raises(GameValidationError, match="has 1 entries, but reward_features has 2"):
        _tiny(reward_feature_names=("a",))
    with pytest.raises(GameValidationError, match="shape \\[feature\\] = \\(2,\\)"):
        _tiny(reward_weights=torch.ones(3, dtype=torch.float64))
    with pytest.raises(GameValidationError, match="reward_features must have shape"):
        _tiny(reward_features=phi[:, :2])
    with pytest.raises(GameValidationError, match="reward_weights is missing"):
        _tiny(reward_weights=None)
    with pytest.raises(GameValidationError, match="no spaces"):
        _tiny(reward_feature_names=("a b", "c"))
    bad = phi.clone()
    bad[1, 2, 0, 0, 1] = float("inf")
    with pytest.raises(GameValidationError, match=r"reward_features\[1\] must be finite.*s=2"):
        _tiny(reward_features=bad)


def test_to_moves_and_casts_the_features():
    g = _tiny()
    f = g.to(torch.float32)
    assert f.reward_features.dtype == torch.float32 and f.reward_weights.dtype == torch.float32
    assert f.reward_feature_names == ("a", "b")
    torch.testing.assert_close(f.with_reward_weights({"a": 1.0}).reward,
                               (g.reward_features[0] - 0.5 * g.reward_features[1]).float())


def _model(tmp_path, text: str):
    p = tmp_path / "m.toml"
    p.write_text(text)
    return load_model(p)


def test_model_file_reward_section(tmp_path):
    cfg = _model(tmp_path, '[game]\nenv = "chefworld-v0"\n[reward]\ndish = 3.0\n')
    g = cfg.build_game()
    assert g.reward_weight("dish") == 3.0
    torch.testing.assert_close(g.reward, 3 * load_model("chefworld-4x3").build_game().reward)
    back = parse_model(__import__("tomllib").loads(cfg.to_toml()))
    assert back.reward == {"dish": 3.0}
    bad = _model(tmp_path, '[game]\nenv = "chefworld-v0"\n[reward]\ndishes = 3.0\n')
    with pytest.raises(ModelFileError, match=r"m\.toml: \[reward\] unknown feature 'dishes'; "
                                             r"the game's features are dish"):
        bad.build_game()
    with pytest.raises(ModelFileError, match=r"\[reward\]: dish must be a number"):
        _model(tmp_path, '[game]\nenv = "chefworld-v0"\n[reward]\ndish = "x"\n')
    text = ('[game]\nenv = "tensors"\nreward = [[[[0.0]]], [[[1.0]]]]\n'
            'next_state = [[[1]], [[1]]]\n[reward]\nstep = 1.0\n')
    with pytest.raises(ModelFileError, match="no named reward features"):
        _model(tmp_path, text).build_game()


def test_model_file_dotted_and_quoted_keys_and_tensor_features(tmp_path):
    text = ('[game]\nenv = "maze-v0"\nlayout = ["######", "#SabG#", "######"]\n'
            '[game.tile_costs]\na = 2.0\n[reward]\ntile_cost.b = 4.0\n"step_cost" = 0.5\n')
    cfg = _model(tmp_path, text)
    g = cfg.build_game()
    assert cfg.reward == {"tile_cost.b": 4.0, "step_cost": 0.5}
    assert g.reward_weights.tolist() == [0.5, 0.0, 2.0, 4.0]
    again = parse_model(__import__("tomllib").loads(cfg.to_toml()))
    assert again.reward == cfg.reward and again.game == cfg.game
    with pytest.raises(ModelFileError, match=r"\[reward\] tile_cost.b is set twice"):
        _model(tmp_path, text + '"tile_cost.b" = 1.0\n')
    tens = ('[game]\nenv = "tensors"\nnext_state = [[[1]], [[1]]]\nterminal = [false, true]\n'
            'gamma = 1.0\nreward_features = [[[[[-1.0]]], [[[0.0]]]]]\n'
            'reward_feature_names = ["step_cost"]\nreward_weights = [2.0]\n'
            '[reward]\nstep_cost = 3.0\n')
    g = _model(tmp_path, tens).build_game()
    assert g.reward[0, 0, 0, 0] == -3.0 and g.reward_weight("step_cost") == 3.0


LAYOUT = ["#######",
          "#Sa.b.#",
          "#.##c.#",
          "#....G#",
          "#######"]


def test_tile_costs_are_paid_on_entering_a_cell_of_the_type():
    g = make_maze(LAYOUT, tile_costs={"a": 2.0, "c": 0.5})
    assert g.reward_feature_names == ("step_cost", "goal_reward", "tile_cost.a",
                                      "tile_cost.b", "tile_cost.c")
    assert g.reward_weights.tolist() == [1.0, 0.0, 2.0, 0.0, 0.5]
    so = g.meta["state_of"]
    left, right, up, down = range(4)
    r = g.reward[:, :, 0, 0]
    assert r[so[1, 1], right] == -3.0  # S → a
    assert r[so[1, 2], right] == -1.0  # a → . (leaving a type costs nothing)
    assert r[so[1, 2], up] == -1.0  # a → wall: stays on a, enters nothing
    assert r[so[1, 5], left] == -1.0  # . → b costs 0 (not given)
    assert r[so[3, 4], up] == -1.5  # . → c
    assert g.meta["tile_types"] == ("a", "b", "c")
    assert g.meta["tiles"][so[1, 2]] == 0 and g.meta["tiles"][so[2, 4]] == 2
    # Q*: the shortest path avoids a (cost 2 + 1) when the detour is cheaper
    q = value_iteration(make_maze(LAYOUT, tile_costs={"a": 10.0}))
    v = q[so[1, 1], :, 0, 0].max()
    assert float(v) == -6.0  # down, down, right × 4 to G: 6 steps (via a: 6 steps, −8)
    assert int(q[so[1, 1], :, 0, 0].argmax()) == down


def test_theta_tiles_index_which_types_are_costly():
    g = make_maze(LAYOUT, theta_tiles=["a", "b", "c"], costly_tile_cost=3.0)
    assert g.num_thetas == 8
    assert g.theta_names == ("none", "c", "b", "b+c", "a", "a+c", "a+b", "a+b+c")
    assert g.theta_features.tolist()[5] == [1.0, 0.0, 1.0]
    torch.testing.assert_close(g.prior, torch.full((8,), 1 / 8))
    assert g.reward_feature_names[-1] == "costly_tile"
    so = g.meta["state_of"]
    right, up = 1, 2
    enter_a = g.reward[so[1, 1], right, 0]  # [theta]
    assert enter_a.tolist() == [-1.0, -1.0, -1.0, -1.0, -4.0, -4.0, -4.0, -4.0]
    enter_c = g.reward[so[3, 4], up, 0]
    assert enter_c.tolist() == [-1.0, -4.0] * 4
    # a shared weight: one number moves every costly type's cost
    h = g.with_reward_weights({"costly_tile": 1.0})
    assert h.reward[so[1, 1], right, 0].tolist()[4] == -2.0
    # with slip the cost is the expectation over the successors
    s = make_maze(LAYOUT, theta_tiles=["a"], slip=0.3)
    assert float(s.reward[so[1, 1], right, 0, 1]) == pytest.approx(-1 - 0.7)
    assert float(s.reward[so[1, 1], 3, 0, 1]) == pytest.approx(-1 - 0.1)


@pytest.mark.parametrize("kw, match", [
    (dict(tile_costs={"d": 1.0}), r"tile type 'd' is not in the layout \(the layout's tile "
                                  r"types are a, b, c\)"),
    (dict(tile_costs={"a": -1.0}), r"tile_costs\['a'\] must be a finite number ≥ 0"),
    (dict(theta_tiles=["a", "z"]), r"theta_tiles\[1\] = 'z' is not a tile type"),
    (dict(theta_tiles=["a", "a"]), "lists 'a' twice"),
    (dict(theta_tiles="ab"), "must be a list of tile letters"),
    (dict(costly_tile_cost=float("nan")), "costly_tile_cost must be a finite number"),
])
def test_tile_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        make_maze(LAYOUT, **kw)


def test_unknown_layout_character_mentions_tiles():
    with pytest.raises(ValueError, match=r"row 1, column 2: unknown character 'X' .*a-z a tile"):
        make_maze(["#####", "#SXG#", "#####"])


def test_digest_helper_sees_a_changed_tensor():
    """The digest comparison is sensitive to one changed entry (round-off included)."""
    g = load_model("chefworld-4x3").build_game()
    d = game_digest(g)
    r = g.reward.clone()
    r[0, 0, 0, 0] += 1e-7
    h = CIRLGame.from_tensors(reward=r, next_state=g.next_state[..., 0])
    assert game_digest(h)["reward"]["sha256"] != d["reward"]["sha256"]
