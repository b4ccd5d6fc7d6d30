"""The parameter likelihood layer (``pfhdp_torch.inference.likelihoods``, docs/model.md §7.1):
a likelihood differentiable in β, λ_R and the reward weights.

On a tiny random game with two named reward features (3 states, 3 human and 2 robot
actions, 3 θ; an atom prior over b_R⁽⁰⁾ and no jitter, so that the human's tracker is an
exact finite mixture):

* the table's values against the naive brute force of ``tests/reference/naive.py`` at
  values other than the model file's (so every listed value is used where it should be);
* ``torch.autograd.gradcheck`` in float64 for each parameter kind (β, λ_R, a reward
  weight) at depth 0, 1 and 2 — through value iteration, the planner, the soft robot
  and the exact tracker;
* the particle-filter gradient in λ_R and in a weight against the exact one, over 60
  tracker seeds (seed-mean within 3 standard errors);
* the resample-move's gradient (its choices held fixed) against finite differences of
  the same seeded function;
* the tracker's Monte-Carlo error (``tracker_log_lik``): none for the exact tracker,
  some for a particle tracker, and its seed-mean approaching the exact value as the
  particles grow.

Statistical checks use fixed seeds (deterministic); the values measured when they were
written are in the assertion messages.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from reference.naive import (
    NaiveBeliefQ,
    NaiveGame,
    exact_tracker_posterior,
    naive_value_iteration,
    random_game_arrays,
)
from test_likelihood import _atoms, _history, _trace  # the same game, traces and atoms

from pfhdp_torch import trace_log_likelihood
from pfhdp_torch.config import parse_model
from pfhdp_torch.errors import FitError
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.inference import TraceSet, TrackerSettings
from pfhdp_torch.inference.likelihoods import build_likelihood
from pfhdp_torch.tracker import ResampleMove

F64 = torch.float64
GAME_SEED, S, AH, AR, TH = 5, 3, 3, 2, 3
LAMBDA_R, BETA_R = 3.0, 1.3
WEIGHTS = (0.8, 0.5)
NAMES = ("f.a", "f.b")
ALL = ("beta", "robot.soft_rationality", "reward.f.a")


def _arrays():
    a = random_game_arrays(GAME_SEED, S, AH, AR, TH, kind="deterministic")
    rng = np.random.default_rng(GAME_SEED + 1)
    a["features"] = np.stack([a["reward"], rng.normal(size=a["reward"].shape)])
    return a


def _reward(weights) -> np.ndarray:
    phi = _arrays()["features"]
    return sum(w * f for w, f in zip(weights, phi))


def _cfg(depth: int, rejuvenation: str = "none"):
    a = _arrays()
    return parse_model({
        "name": "tiny-features",
        "game": {"env": "tensors", "reward_features": a["features"].tolist(),
                 "reward_feature_names": list(NAMES), "reward_weights": list(WEIGHTS),
                 "next_state": a["next_state"].tolist(), "gamma": a["gamma"]},
        "human": {"depth": depth, "beta": 1.0},
        "robot": {"depth": 1, "soft_rationality": LAMBDA_R, "beta_r": BETA_R},
        "tracker": {"num_particles": 50, "kappa": 0.0, "rejuvenation": rejuvenation},
    })


def _exact(**kw) -> TrackerSettings:
    return TrackerSettings(kappa=None, atoms=_atoms(), **kw)


HISTORIES = (_history(0, 5), _history(1, 4))


def _game(name: str = "tiny-features") -> CIRLGame:
    """The model file's game, built from float64 tensors (r = Σ_k w_k φ_k in float64)."""
    a = _arrays()
    return CIRLGame.from_tensors(
        reward_features=torch.as_tensor(a["features"]), reward_feature_names=NAMES,
        reward_weights=torch.tensor(WEIGHTS, dtype=F64),
        next_state=torch.as_tensor(a["next_state"]), gamma=a["gamma"], name=name)


@pytest.fixture(scope="module")
def tiny():
    game = _game()
    return TraceSet([_trace("a", HISTORIES[0], theta=1), _trace("b", HISTORIES[1], theta=2)],
                    game)


def _vals(beta=1.3, lam=2.0, w=0.6, grad=False):
    return {k: torch.tensor(v, dtype=F64, requires_grad=grad)
            for k, v in zip(ALL, (beta, lam, w))}


def _naive(depth: int, beta: float, lam: float, weights, beta_r: float = BETA_R) -> list:
    """Brute force log p(D_i) per trace: the naive exact tracker and depth-d planner on the
    reward Σ_k w_k φ_k, λ_R in both, θ̂ marginalised under the uniform prior."""
    a = _arrays()
    ngame = NaiveGame.from_arrays(reward=_reward(weights), next_state=a["next_state"],
                                  gamma=a["gamma"])
    qstar = naive_value_iteration(ngame)
    robot = NaiveBeliefQ(ngame, qstar, beta_r, robot_model="soft", soft_rationality=lam)
    human = NaiveBeliefQ(ngame, qstar, beta, robot_model="soft", soft_rationality=lam)
    atoms, probs = (x.numpy() for x in _atoms())
    out = []
    for hist in HISTORIES:
        b_h = exact_tracker_posterior(robot.robot_model(1), atoms, probs, hist,
                                      soft_rationality=lam)
        per = [math.log(1 / TH) + sum(math.log(human.pi_h(depth, a_h, s, tuple(b), a_r, th))
                                      for (s, a_r, a_h), b in zip(hist, b_h))
               for th in range(TH)]
        m = max(per)
        out.append(m + math.log(sum(math.exp(x - m) for x in per)))
    return out


# ====================================================================== values
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_table_matches_brute_force_at_other_values(tiny, depth):
    # measured max difference ≈ 1e-9 (the two value iterations' tolerances)
    lik = build_likelihood(tiny, _cfg(depth), ALL, tracker=_exact())
    got = lik.log_marginal(lik.log_lik_table(_vals()))
    assert got.shape == (2,) and got.dtype == F64
    ref = _naive(depth, 1.3, 2.0, (0.6, WEIGHTS[1]))
    assert torch.allclose(got, torch.tensor(ref, dtype=F64), atol=1e-6), (got, ref)
    # the model file's values: the β-only likelihood of the fit
    lik_b = build_likelihood(tiny, _cfg(depth), ("beta",), tracker=_exact())
    at_file = lik.log_lik_table({"beta": torch.tensor(1.3, dtype=F64)})
    torch.testing.assert_close(at_file, lik_b.log_lik_table({"beta": torch.tensor(1.3, dtype=F64)}),
                               atol=1e-10, rtol=0)


def test_defaults_are_the_model_files(tiny):
    lik = build_likelihood(tiny, _cfg(1), ALL + ("reward.f.b",), tracker=_exact())
    assert lik.defaults() == {"beta": 1.0, "robot.soft_rationality": LAMBDA_R,
                              "reward.f.a": WEIGHTS[0], "reward.f.b": WEIGHTS[1]}
    assert lik.param_names == ALL + ("reward.f.b",) and lik.num_traces == 2
    assert "exact" in lik.tracker_description


def test_unknown_names_and_bad_values_are_named(tiny):
    with pytest.raises(FitError, match=r"unknown parameter 'reward\.nope'.*reward\.f\.a"):
        build_likelihood(tiny, _cfg(1), ("beta", "reward.nope"), tracker=_exact())
    with pytest.raises(FitError, match="robot.beta_r"):
        build_likelihood(tiny, _cfg(1), ("robot.beta_r",), tracker=_exact())
    lik = build_likelihood(tiny, _cfg(1), ALL, tracker=_exact())
    with pytest.raises(FitError, match="reward.f.b"):
        lik.log_lik_table({"reward.f.b": torch.tensor(1.0)})
    with pytest.raises(ValueError, match="robot.soft_rationality.*> 0"):
        lik.log_lik_table({"robot.soft_rationality": torch.tensor(-1.0)})
    with pytest.raises(ValueError, match="reward.f.a.*0-d"):
        lik.log_lik_table({"reward.f.a": torch.ones(2)})


def test_trace_log_likelihood_params(tiny):
    cfg, st = _cfg(1), _exact()
    got = trace_log_likelihood(tiny, cfg, params=_vals(), tracker=st)
    assert abs(float(got) - sum(_naive(1, 1.3, 2.0, (0.6, WEIGHTS[1])))) < 1e-6
    # params=None: the β likelihood as before; β as the argument beside params
    assert float(trace_log_likelihood(tiny, cfg, 1.3, tracker=st)) == pytest.approx(
        float(trace_log_likelihood(tiny, cfg, 1.3, params={}, tracker=st)), abs=1e-12)


# ====================================================================== gradients
@pytest.mark.parametrize("depth", [0, 1, 2])
@pytest.mark.parametrize("name", ALL)
def test_gradcheck_every_parameter_kind(tiny, depth, name):
    # through value iteration (the weight), the depth-d planner and the soft robot (λ_R at
    # depth ≥ 1), and the exact tracker (λ_R and the weight reach the robot model in it)
    lik = build_likelihood(tiny, _cfg(depth), ALL, tracker=_exact())
    base = _vals()

    def f(x):
        return lik.log_marginal(lik.log_lik_table({**base, name: x}))

    x = base[name].clone().requires_grad_(True)
    if depth == 0 and name == "robot.soft_rationality":
        # λ_R does not enter the depth-0 likelihood (no robot model in Q⁰ = Q*)
        assert not f(x).requires_grad
        torch.testing.assert_close(f(x), f(x + 5.0), atol=0, rtol=0)
        return
    assert torch.autograd.gradcheck(f, (x,))
    (g,) = torch.autograd.grad(f(x).sum(), x)
    assert abs(float(g)) > 1e-3, float(g)  # not vacuous


def test_tracker_carries_part_of_the_gradient(tiny):
    # the exact tracker depends on λ_R and the weights: its share of the gradient is seen
    # by comparing with the tracker run at the model file's values (held fixed)
    cfg = _cfg(1)
    lik = build_likelihood(tiny, cfg, ALL, tracker=_exact())
    v = _vals(grad=True)
    g_full = torch.autograd.grad(lik.log_marginal(lik.log_lik_table(v)).sum(),
                                 [v["robot.soft_rationality"], v["reward.f.a"]])
    grp = lik.groups["tiny-features"]
    m = grp.model
    plan_h, _ = grp._models_at(v)
    b_fixed, _ = m.track(m._beta_r_arg(m.beta_r))  # the file's λ_R and weights
    table = m.table_of(m.log_pi_at(plan_h, b_fixed.detach(), v["beta"]))
    g_plan = torch.autograd.grad(lik.log_marginal(table).sum(),
                                 [v["robot.soft_rationality"], v["reward.f.a"]])
    for a, b in zip(g_full, g_plan):
        assert abs(float(a - b)) > 1e-3, (float(a), float(b))


def _smc_grads(tiny_one, name: str, *, seeds: int, n: int, resampling="scibior-wood",
               move=None, kappa=None):
    st = TrackerSettings(num_particles=n, kappa=kappa, atoms=_atoms(), enumerate_atoms=False,
                         resampling=resampling, move=move)
    lik = build_likelihood(tiny_one, _cfg(1), ALL, tracker=st)
    out = []
    for s in range(seeds):
        v = _vals(grad=True)
        (g,) = torch.autograd.grad(lik.log_marginal(lik.log_lik_table(v, seed=s)).sum(),
                                   v[name])
        out.append(float(g))
    return torch.tensor(out, dtype=F64)


@pytest.mark.parametrize("name", ["robot.soft_rationality", "reward.f.a"])
def test_smc_gradient_matches_exact(tiny, name):
    # Ścibior–Wood resampling: seed-mean within 3 s.e. of the exact gradient (60 seeds,
    # N = 100; measured z = +0.73 for λ_R, +0.40 for the weight); stop-gradient resampling
    # drops the ancestors' score and fails the same check (measured z = +18.4, +15.4)
    one = TraceSet([tiny[0]], tiny.game)
    lik = build_likelihood(one, _cfg(1), ALL, tracker=_exact())
    v = _vals(grad=True)
    (g_exact,) = torch.autograd.grad(lik.log_marginal(lik.log_lik_table(v)).sum(), v[name])
    z = {}
    for scheme in ("scibior-wood", "stop-gradient"):
        g = _smc_grads(one, name, seeds=60, n=100, resampling=scheme)
        se = float(g.std() / math.sqrt(len(g)))
        z[scheme] = (float(g.mean()) - float(g_exact)) / se
        assert float(g.std()) > 0  # the particle tracker is random
    assert abs(z["scibior-wood"]) < 3, (z, float(g_exact))
    assert abs(z["stop-gradient"]) > 3, (z, float(g_exact))


def test_move_gradient_is_the_seeded_functions_derivative(tiny):
    # the resample-move with its choices held fixed: the gradient of the seeded function
    # (stop-gradient resampling: no score terms) equals its central finite difference
    one = TraceSet([tiny[0]], tiny.game)
    move = ResampleMove(every=2, growth=1.0, steps=2)
    st = TrackerSettings(num_particles=30, kappa=None, move=move, resampling="stop-gradient")
    lik = build_likelihood(one, _cfg(1), ALL, tracker=st)
    for name in ("robot.soft_rationality", "reward.f.a"):
        def f(x, name=name):
            return lik.log_marginal(lik.log_lik_table({**_vals(), name: x}, seed=3)).sum()

        x = _vals()[name].clone().requires_grad_(True)
        (g,) = torch.autograd.grad(f(x), x)
        h = 1e-6
        with torch.no_grad():
            fd = (f(x + h) - f(x - h)) / (2 * h)
        assert abs(float(g - fd)) < 1e-6 * max(1.0, abs(float(fd))), (name, float(g), float(fd))


# ====================================================================== Monte-Carlo error
def test_tracker_log_lik_exact_has_no_error_particles_do(tiny):
    lik = build_likelihood(tiny, _cfg(1), ALL, tracker=_exact())
    rows = lik.tracker_log_lik(_vals(), range(4))
    assert rows.shape == (4, 2)
    assert float(rows.std(0).max()) == 0.0
    torch.testing.assert_close(rows[0], lik.log_marginal(lik.log_lik_table(_vals())))
    pf = build_likelihood(tiny, _cfg(1), ALL, tracker=TrackerSettings(
        num_particles=20, kappa=200.0, atoms=_atoms()))
    rows = pf.tracker_log_lik(_vals(), range(8))
    assert float(rows.std(0).min()) > 0.0
    # β alone: the tracker runs once for the likelihood, but its error is still measured
    pb = build_likelihood(tiny, _cfg(1), ("beta",), tracker=TrackerSettings(
        num_particles=20, kappa=200.0, atoms=_atoms()))
    assert float(pb.tracker_log_lik({}, range(8)).std(0).min()) > 0.0


def test_tracker_log_lik_mean_approaches_exact(tiny):
    # the atom prior's particle filter (no jitter) tends to the exact mixture as N grows;
    # measured |mean over 30 seeds − exact| summed over the 2 traces: 0.059 at N = 3,
    # 0.0019 at N = 300 (there the seed-mean's own error, sd/√30 ≈ 0.002, dominates)
    exact = build_likelihood(tiny, _cfg(1), ALL, tracker=_exact())
    ref = exact.log_marginal(exact.log_lik_table(_vals()))
    err = {}
    for n in (3, 300):
        lik = build_likelihood(tiny, _cfg(1), ALL, tracker=TrackerSettings(
            num_particles=n, kappa=None, atoms=_atoms(), enumerate_atoms=False))
        rows = lik.tracker_log_lik(_vals(), range(30))
        err[n] = float((rows.mean(0) - ref).abs().sum())
    assert err[300] < 0.25 * err[3] and err[300] < 0.02, err


# ====================================================================== many games
def test_many_games_table_is_each_games(tiny):
    cfg0, cfg1 = _cfg(0), _cfg(0)
    cfg1.name = "other"
    g1 = _game("other")
    mixed = TraceSet([tiny[0], _trace("c", HISTORIES[1])],
                     games={"tiny-features": tiny.game, "other": g1},
                     game_keys=["tiny-features", "other"])
    lik = build_likelihood(mixed, {"tiny-features": cfg0, "other": cfg1}, ALL,
                           tracker=_exact())
    tab = lik.log_lik_table(_vals())
    for i, (k, c) in enumerate((("tiny-features", cfg0), ("other", cfg1))):
        sub = mixed.by_game()[k]
        own = build_likelihood(sub, c, ALL, tracker=_exact()).log_lik_table(_vals())
        torch.testing.assert_close(tab[i], own[0], atol=1e-12, rtol=0)


# ====================================================================== masked maze
def test_masked_maze_weights_at_depth_0_and_1():
    # maze-v0 masks moves into walls: the likelihood in the weights takes π_H over the
    # offered actions only (the β-only likelihood at the file's weights, and gradcheck)
    cfg = parse_model({"name": "tiles", "game": {
        "env": "maze-v0", "layout": ["#######", "#S.a..#", "#.#.#.#", "#..a.G#", "#######"],
        "tile_costs": {"a": 0.5}, "goal_reward": 1.0}, "human": {"beta": 1.5, "depth": 0}})
    game = cfg.build_game(F64)
    assert game.action_mask_h is not None and not bool(game.action_mask_h.all())
    from pfhdp_torch.envs.maze import boltzmann_walks

    walks = boltzmann_walks(game, 1.5, num_walks=6, max_steps=12, model=cfg.name,
                            generator=torch.Generator().manual_seed(0))
    ts = TraceSet(walks, game)
    names = ("beta", "reward.step_cost", "reward.tile_cost.a")
    for depth in (0, 1):
        c = replace(cfg, human=replace(cfg.human, depth=depth))
        lik = build_likelihood(ts, c, names)
        beta_only = build_likelihood(ts, c, ("beta",))
        b = torch.tensor(1.5, dtype=F64)
        torch.testing.assert_close(lik.log_lik_table({"beta": b}),
                                   beta_only.log_lik_table({"beta": b}), atol=1e-9, rtol=0)

        def f(w, lik=lik, b=b):
            return lik.log_marginal(lik.log_lik_table({"beta": b, "reward.tile_cost.a": w}))

        assert torch.autograd.gradcheck(f, (torch.tensor(0.7, dtype=F64, requires_grad=True),))


def test_many_games_beta_only_with_trackers():
    # depth 1: each game's own tracker model (the fit's multi-game model); the Monte-Carlo
    # error re-runs every game's tracker
    cfg0, cfg1 = _cfg(1), _cfg(1)
    cfg1.name = "other"
    mixed = TraceSet([_trace("a", HISTORIES[0]), _trace("c", HISTORIES[1])],
                     games={"tiny-features": _game(), "other": _game("other")},
                     game_keys=["tiny-features", "other"])
    cfgs = {"tiny-features": cfg0, "other": cfg1}
    b = {"beta": torch.tensor(1.3, dtype=F64)}
    lik = build_likelihood(mixed, cfgs, ("beta",), tracker=_exact())
    full = build_likelihood(mixed, cfgs, ALL, tracker=_exact())
    torch.testing.assert_close(lik.log_lik_table(b), full.log_lik_table(b), atol=1e-10, rtol=0)
    rows = lik.tracker_log_lik(b, range(2))
    torch.testing.assert_close(rows[1], lik.log_marginal(lik.log_lik_table(b)))
    pf = build_likelihood(mixed, cfgs, ("beta",), tracker=TrackerSettings(
        num_particles=10, kappa=200.0, atoms=_atoms()))
    assert float(pf.tracker_log_lik(b, range(6)).std(0).min()) > 0.0
