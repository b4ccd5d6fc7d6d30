"""λ_R on the game's utility scale (pfhdp_torch/robot.py::soft_rationality_for,
docs/model.md §2.5): the default when a model file leaves ``[robot] soft_rationality``
out; an explicit value keeps its meaning."""

from __future__ import annotations

import math

import numpy as np
import torch
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration, random_game_arrays

from pfhdp_torch import build_agents
from pfhdp_torch.config import parse_model
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import SOFT_BEST_PROBABILITY, soft_rationality_for

F64 = torch.float64


def _arrays(scale):
    a = random_game_arrays(4, 5, 3, 4, 3, terminal=(4,))
    a["reward"] = a["reward"] * scale  # the same game on another utility scale
    return a


def _game(scale=1.0):
    return CIRLGame.from_tensors(dtype=F64, **{
        k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
        for k, v in _arrays(scale).items()})


def _naive_median_best(scale, lam, beta_r=1.0):
    """The (lower) median over non-terminal states with one best action of the soft robot's
    probability of that action at the uniform belief, by the naive recursion (utilities at
    the reference λ = 20 inside the planning)."""
    ngame = NaiveGame.from_arrays(**_arrays(scale))
    naive = NaiveBeliefQ(ngame, naive_value_iteration(ngame), beta_r, robot_model="soft",
                         soft_rationality=20.0)
    b = tuple([1.0 / ngame.TH] * ngame.TH)
    ps = []
    for s in range(ngame.S):
        if ngame.terminal[s]:
            continue
        u = naive.util(1, s, b)
        m = max(u)
        if sum(x >= m - 1e-12 * max(1.0, abs(m)) for x in u) != 1:
            continue
        z = [lam * (x - m) for x in u]
        ps.append(1.0 / sum(math.exp(x) for x in z))
    return sorted(ps)[(len(ps) - 1) // 2]  # the lower middle value, as torch.median


def test_default_lambda_meets_the_target_at_the_median_state():
    planner = BeliefSpacePlanner(_game(), depth=1, robot_model="soft")
    lam = soft_rationality_for(planner, beta_r=1.0)
    # the smallest such λ: the target holds at λ and fails just below it (naive recursion)
    assert _naive_median_best(1.0, lam) >= SOFT_BEST_PROBABILITY - 1e-6
    assert _naive_median_best(1.0, lam * 0.99) < SOFT_BEST_PROBABILITY


def test_default_lambda_is_a_temperature_in_utility_units():
    # at depth 0 (no model of the robot inside the utilities) rewards × 10 with β_R / 10
    # leave β_R · Q* as it was and the utilities ten times larger: λ_R falls tenfold
    lam1 = soft_rationality_for(BeliefSpacePlanner(_game(1.0), depth=0), beta_r=1.0)
    lam10 = soft_rationality_for(BeliefSpacePlanner(_game(10.0), depth=0), beta_r=0.1)
    assert abs(lam10 * 10 / lam1 - 1) < 1e-4, (lam1, lam10)


def test_model_files_without_lambda_get_the_games_scale_and_explicit_values_stay():
    base = {"game": {"env": "chefworld-v0", "num_recipes": 2, "num_ingredients": 2}}
    cfg = parse_model(base, name="t")
    assert cfg.robot.soft_rationality is None
    ag = build_agents(cfg)
    game = ag.game
    want = soft_rationality_for(BeliefSpacePlanner(game, depth=1, robot_model="soft"),
                                beta_r=1.0)
    assert ag.robot.soft_rationality == want == ag.tracker.robot.soft_rationality
    assert ag.human.planner.soft_rationality == want  # one model of the robot in her head
    explicit = build_agents(parse_model({**base, "robot": {"soft_rationality": 20.0}},
                                        name="t"), game=game)
    assert explicit.robot.soft_rationality == 20.0
    assert explicit.human.planner.soft_rationality == 20.0
    # --beta changes β_R and so the scale
    other = build_agents(cfg, beta=5.0, game=game)
    assert other.robot.soft_rationality == soft_rationality_for(
        BeliefSpacePlanner(game, depth=1, robot_model="soft"), beta_r=5.0)
