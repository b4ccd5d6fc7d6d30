"""Tests of the planners: θ-known value iteration (docs/model.md §2.2) and the depth-d
belief-space recursion (docs/model.md §2.3, Eqs. 1, 3, 4, 6, 7), with the robot's act/update
rules built on them.

Exact checks: value iteration against hand-solved MDPs and the naive scalar solver in
``tests/reference/naive.py``; :meth:`BeliefSpacePlanner.evaluate` against the naive
recursive solver for d = 0, 1, 2 on small random games in float64. Property tests
(hypothesis) cover random games of sizes 1–4.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from reference.naive import (
    NaiveBeliefQ,
    NaiveGame,
    naive_first_argmax,
    naive_value_iteration,
    random_game_arrays,
)

from pfhdp_torch.errors import GameValidationError, PlanningError
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.human import BoltzmannHuman
from pfhdp_torch.planning import (
    BeliefSpacePlanner,
    bayes_update,
    first_argmax,
    value_iteration,
)
from pfhdp_torch.robot import BayesianRobot

F64 = torch.float64
ATOL = 1e-10


def _cirl(arrays: dict, **kw) -> CIRLGame:
    """The library game of ``random_game_arrays``-style keyword arrays, in float64."""
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in arrays.items()}
    args.update(kw)
    return CIRLGame.from_tensors(dtype=F64, **args)


def _random_beliefs(rng: np.random.Generator, n: int, TH: int) -> np.ndarray:
    """``n`` beliefs: Dirichlet draws plus (when n ≥ 3) one vertex and one with a zero."""
    b = rng.dirichlet(np.ones(TH), size=n)
    if n >= 3:
        b[0] = np.eye(TH)[TH - 1]
        if TH >= 2:
            b[1, 0] = 0.0
            b[1] /= b[1].sum()
    return b


# =============================================================== value iteration
def _two_state_game(gamma: float) -> CIRLGame:
    """State 0 ("start"): the team moves to state 1 iff a_H = 1 or a_R = 1, else stays.
    r(0, ·, ·) = [[1, -0.5], [0, -0.5]] (rows a_H, columns a_R), θ-independent.
    State 1 ("absorbing"): stays forever; r(1, a_H, a_R; θ) = c_θ if a_H = a_R else 0,
    c = (2, 0.5)."""
    S, AH, AR, TH = 2, 2, 2, 2
    r = torch.zeros(S, AH, AR, TH, dtype=F64)
    r[0] = torch.tensor([[1.0, -0.5], [0.0, -0.5]], dtype=F64)[..., None]
    c = torch.tensor([2.0, 0.5], dtype=F64)
    r[1, 0, 0] = r[1, 1, 1] = c
    ns = torch.tensor([[[0, 1], [1, 1]], [[1, 1], [1, 1]]])
    return CIRLGame.from_tensors(reward=r, next_state=ns, gamma=gamma, dtype=F64)


def test_value_iteration_hand_solved_discounted():
    # γ = 0.9. State 1 (geometric series): V(1; θ) = c_θ / (1 − γ) = 20 (θ0), 5 (θ1);
    #   Q(1, a, a'; θ) = c_θ [a = a'] + γ V(1; θ):  θ0: 20 / 18,   θ1: 5 / 4.5.
    # State 0, θ0: moving is worth Q(0,1,0) = 0 + 0.9·20 = 18, Q(0,·,1) = −0.5 + 18 = 17.5;
    #   staying forever is worth 1/(1 − γ) = 10 < 18, so V(0) = 18 and
    #   Q(0,0,0) = 1 + 0.9·18 = 17.2.
    # State 0, θ1: moving: Q(0,1,0) = 0.9·5 = 4.5, Q(0,·,1) = 4.0; staying: V(0) = 10
    #   (> 4.5), so Q(0,0,0) = 1 + 0.9·10 = 10.
    q = value_iteration(_two_state_game(0.9))
    expect = torch.zeros(2, 2, 2, 2, dtype=F64)
    expect[0, :, :, 0] = torch.tensor([[17.2, 17.5], [18.0, 17.5]], dtype=F64)
    expect[0, :, :, 1] = torch.tensor([[10.0, 4.0], [4.5, 4.0]], dtype=F64)
    expect[1, :, :, 0] = torch.tensor([[20.0, 18.0], [18.0, 20.0]], dtype=F64)
    expect[1, :, :, 1] = torch.tensor([[5.0, 4.5], [4.5, 5.0]], dtype=F64)
    torch.testing.assert_close(q, expect, rtol=0, atol=1e-10)


def test_value_iteration_hand_solved_undiscounted_with_terminal():
    # γ = 1, state 2 terminal (its reward 7 must be ignored), A_R = 1.
    # State 0: a_H = 0 ("fast") → state 2 with reward 1; a_H = 1 ("slow") → state 1 with 0.3.
    # State 1: every action → state 2; reward (0.5, 1.0)[θ] for a_H = 0, 0 for a_H = 1.
    # So V(1) = (0.5, 1.0); Q(0, fast) = 1; Q(0, slow) = 0.3 + V(1) = (0.8, 1.3); Q(2) = 0.
    r = torch.zeros(3, 2, 1, 2, dtype=F64)
    r[0, 0, 0] = 1.0
    r[0, 1, 0] = 0.3
    r[1, 0, 0] = torch.tensor([0.5, 1.0], dtype=F64)
    r[2] = 7.0
    ns = torch.tensor([[[2], [1]], [[2], [2]], [[2], [2]]])
    game = CIRLGame.from_tensors(reward=r, next_state=ns, terminal=torch.tensor([0, 0, 1]),
                                 gamma=1.0, dtype=F64)
    q = value_iteration(game)
    expect = torch.zeros(3, 2, 1, 2, dtype=F64)
    expect[0, 0, 0] = torch.tensor([1.0, 1.0], dtype=F64)
    expect[0, 1, 0] = torch.tensor([0.8, 1.3], dtype=F64)
    expect[1, 0, 0] = torch.tensor([0.5, 1.0], dtype=F64)
    torch.testing.assert_close(q, expect, rtol=0, atol=1e-12)


def test_value_iteration_hand_solved_stochastic_geometric():
    # γ = 1; from state 0 the single joint action reaches the terminal state 1 with
    # probability p = 0.25 and stays otherwise, earning r0 = 1 per step:
    # V(0) = Σ_n (1 − p)^n r0 = r0 / p = 4 (θ0); with r0 = −2 (θ1): −8.
    T = torch.zeros(2, 1, 1, 2, dtype=F64)
    T[0, 0, 0] = torch.tensor([0.75, 0.25], dtype=F64)
    T[1, 0, 0, 1] = 1.0
    r = torch.zeros(2, 1, 1, 2, dtype=F64)
    r[0, 0, 0] = torch.tensor([1.0, -2.0], dtype=F64)
    game = CIRLGame.from_tensors(reward=r, transition=T, terminal=torch.tensor([False, True]),
                                 gamma=1.0, dtype=F64)
    q = value_iteration(game)
    torch.testing.assert_close(q[0, 0, 0], torch.tensor([4.0, -8.0], dtype=F64),
                               rtol=0, atol=1e-9)
    assert q[1].abs().max() == 0


def test_value_iteration_undiscounted_without_reachable_terminal_raises():
    # State 0 loops on itself with reward 1; the terminal state 1 is never reached, so V(0)
    # grows without bound under γ = 1.
    r = torch.zeros(2, 1, 2, 1)
    r[0] = 1.0
    ns = torch.zeros(2, 1, 2, dtype=torch.long)
    ns[1] = 1
    game = CIRLGame.from_tensors(reward=r, next_state=ns, terminal=torch.tensor([0, 1]),
                                 gamma=1.0, dtype=F64)
    with pytest.raises(PlanningError, match="did not converge"):
        value_iteration(game, max_iter=300)
    with pytest.raises(ValueError):  # PlanningError is a ValueError
        value_iteration(game, max_iter=300)


def test_gamma_one_without_terminal_states_is_rejected():
    r = torch.zeros(1, 1, 1, 1)
    with pytest.raises(GameValidationError, match="terminal"):
        CIRLGame.from_tensors(reward=r, next_state=torch.zeros(1, 1, 1, dtype=torch.long),
                              gamma=1.0)


@pytest.mark.parametrize(
    ("kind", "terminal", "seed"),
    [("deterministic", (), 0), ("stochastic", (), 1), ("deterministic", (3,), 2),
     ("stochastic", (0, 2), 3)],
)
def test_value_iteration_matches_naive(kind, terminal, seed):
    arrays = random_game_arrays(seed, 4, 3, 2, 3, kind=kind, terminal=terminal)
    q = value_iteration(_cirl(arrays))
    ref = naive_value_iteration(NaiveGame.from_arrays(**arrays))
    np.testing.assert_allclose(q.numpy(), ref, rtol=0, atol=1e-10)


def test_value_iteration_undiscounted_dag_matches_naive():
    # Every non-terminal state moves to a strictly higher index, so every policy reaches
    # the terminal last state and γ = 1 is legal.
    rng = np.random.default_rng(7)
    S, AH, AR, TH = 5, 2, 3, 2
    ns = np.stack([rng.integers(min(s + 1, S - 1), S, size=(AH, AR)) for s in range(S)])
    arrays = {"reward": rng.normal(size=(S, AH, AR, TH)), "next_state": ns, "gamma": 1.0,
              "terminal": np.arange(S) == S - 1}
    q = value_iteration(_cirl(arrays))
    ref = naive_value_iteration(NaiveGame.from_arrays(**arrays))
    np.testing.assert_allclose(q.numpy(), ref, rtol=0, atol=1e-12)


# ===================================================== belief-space recursion
GAMES = {
    "deterministic": dict(seed=10, S=3, AH=2, AR=3, TH=3, kind="deterministic"),
    "stochastic": dict(seed=11, S=3, AH=3, AR=2, TH=3, kind="stochastic"),
    "terminal": dict(seed=12, S=4, AH=2, AR=2, TH=3, kind="deterministic", terminal=(1,)),
    "stochastic-terminal": dict(seed=13, S=3, AH=2, AR=2, TH=2, kind="stochastic",
                                terminal=(2,)),
}


def _game_pair(name: str):
    spec = dict(GAMES[name])
    seed, S, AH, AR, TH = (spec.pop(k) for k in ("seed", "S", "AH", "AR", "TH"))
    arrays = random_game_arrays(seed, S, AH, AR, TH, **spec)
    return _cirl(arrays), NaiveGame.from_arrays(**arrays)


ROBOT_MODELS = ("soft", "argmax")
LAMBDA_R = 3.0  # the soft robot model's λ_R in these tests: far from the argmax limit


def _naive_for(planner: BeliefSpacePlanner, ngame: NaiveGame, beta: float) -> NaiveBeliefQ:
    """The naive solver with the planner's model of the robot (independent code)."""
    return NaiveBeliefQ(ngame, naive_value_iteration(ngame), beta,
                        robot_model=planner.robot_model,
                        soft_rationality=planner.soft_rationality)


def _naive_tables(naive: NaiveBeliefQ, k: int, s: int, b) -> dict:
    """q, log π_H ``[AH, AR, Θ]``, w ``[AR, Θ]``, util ``[AR]`` from the naive solver."""
    g = naive.game
    rng = [range(g.AH), range(g.AR), range(g.TH)]
    q = np.array([[[naive.Q(k, s, b, ah, ar, th) for th in rng[2]] for ar in rng[1]]
                  for ah in rng[0]])
    pi = np.array([[[naive.pi_h(k, ah, s, b, ar, th) for th in rng[2]] for ar in rng[1]]
                   for ah in rng[0]])
    w = np.array([[naive.W(k, s, b, ar, th) for th in rng[2]] for ar in rng[1]])
    return {"q": q, "log_pi_h": np.log(pi), "w": w, "util": np.array(naive.util(k, s, b))}


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [0, 1, 2])
@pytest.mark.parametrize("name", list(GAMES))
def test_evaluate_matches_naive_recursion(name, depth, robot_model):
    game, ngame = _game_pair(name)
    beta = 1.3
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    naive = _naive_for(planner, ngame, beta)
    rng = np.random.default_rng(100 + depth)
    beliefs = _random_beliefs(rng, 4, game.num_thetas)
    states = np.repeat(np.arange(game.num_states), len(beliefs))
    bs = np.tile(beliefs, (game.num_states, 1))
    plan = planner.evaluate(torch.as_tensor(states), torch.as_tensor(bs), beta)
    for i, (s, b) in enumerate(zip(states.tolist(), bs.tolist())):
        ref = _naive_tables(naive, depth, s, tuple(b))
        for field in ("q", "log_pi_h", "w", "util"):
            np.testing.assert_allclose(
                getattr(plan, field)[i].numpy(), ref[field], rtol=0, atol=ATOL,
                err_msg=f"{field} at game={name}, depth={depth}, s={s}, b={b}",
            )


@pytest.mark.parametrize("depth", [1, 2])
def test_evaluate_tensor_beta_matches_float_beta(depth):
    # β may be a 0-d tensor that requires grad, or a per-element tensor: the same numbers.
    game, _ = _game_pair("stochastic")
    planner = BeliefSpacePlanner(game, depth=depth)
    rng = np.random.default_rng(3)
    b = torch.as_tensor(_random_beliefs(rng, 3, game.num_thetas))
    s = torch.tensor([0, 1, 2])
    ref = planner.evaluate(s, b, 0.7)
    grad_beta = torch.tensor(0.7, dtype=F64, requires_grad=True)
    for beta in (grad_beta, torch.full((3,), 0.7, dtype=F64)):
        got = planner.evaluate(s, b, beta)
        for field in ref._fields:
            torch.testing.assert_close(getattr(got, field), getattr(ref, field),
                                       rtol=0, atol=1e-12)
    # a per-element β acts per element
    betas = torch.tensor([0.7, 2.0, 0.3], dtype=F64)
    got = planner.evaluate(s, b, betas)
    for i in range(3):
        alone = planner.evaluate(s[i:i + 1], b[i:i + 1], float(betas[i]))
        torch.testing.assert_close(got.q[i], alone.q[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [0, 1, 2])
@pytest.mark.parametrize("name", ["stochastic", "terminal"])
def test_evaluate_grouped_matches_naive_and_evaluate(name, depth, robot_model):
    # N beliefs sharing one state per group (a particle set): every (group, n) entry is
    # the naive recursion at (state[group], belief[group, n]); β as a float and per group.
    game, ngame = _game_pair(name)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    rng = np.random.default_rng(200 + depth)
    G, N, TH_ = game.num_states, 4, game.num_thetas
    state = torch.arange(G)
    belief = torch.as_tensor(np.stack([_random_beliefs(rng, N, TH_) for _ in range(G)]))
    betas = [0.6 + 0.4 * g for g in range(G)]
    for beta in (1.3, torch.tensor(betas, dtype=F64)):
        out = planner.evaluate_grouped(state, belief, beta)
        assert out.q.shape == out.log_pi_h.shape == (G, N, *game.reward.shape[1:])
        assert out.w.shape == (G, N, game.num_actions_r, TH_)
        assert out.util.shape == (G, N, game.num_actions_r)
        for g in range(G):
            b_g = float(beta) if isinstance(beta, float) else betas[g]
            naive = _naive_for(planner, ngame, b_g)
            flat = planner.evaluate(torch.full((N,), g), belief[g], b_g)
            for n in range(N):
                ref = _naive_tables(naive, depth, g, tuple(belief[g, n].tolist()))
                for field in ("q", "log_pi_h", "w", "util"):
                    got = getattr(out, field)[g, n]
                    np.testing.assert_allclose(got.numpy(), ref[field], rtol=0, atol=ATOL,
                                               err_msg=f"{field} g={g} n={n} beta={beta}")
                    torch.testing.assert_close(got, getattr(flat, field)[n], rtol=0,
                                               atol=1e-12)


@pytest.mark.parametrize("chunk", [None, 1])
@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [1, 2])
@pytest.mark.parametrize("name", ["stochastic", "terminal"])
def test_wide_grouped_path_matches_naive_and_one_belief_at_a_time(name, depth, robot_model,
                                                                   chunk):
    # Many beliefs per group (N = 12 > the wide path's threshold of either robot model),
    # in one chunk of groups or one group per chunk: every (group, n) entry equals the
    # naive recursion and the one-belief evaluation (a different code path); β as a float,
    # per group, and a 0-d tensor in the autograd graph.
    game, ngame = _game_pair(name)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    if chunk is not None:
        planner._WIDE_CHUNK = planner._FUSED_CHUNK = chunk
    rng = np.random.default_rng(300 + depth)
    G, N, TH_ = game.num_states, 12, game.num_thetas
    state = torch.arange(G)
    belief = torch.as_tensor(np.stack([_random_beliefs(rng, N, TH_) for _ in range(G)]))
    betas = [0.6 + 0.4 * g for g in range(G)]
    grad_beta = torch.tensor(1.3, dtype=F64, requires_grad=True)
    per_group = torch.tensor(betas, dtype=F64)
    out = planner.evaluate_grouped(state, belief, 1.3)
    for g in range(G):
        naive = _naive_for(planner, ngame, 1.3)
        for n in range(N):
            ref = _naive_tables(naive, depth, g, tuple(belief[g, n].tolist()))
            for field in ("q", "log_pi_h", "w", "util"):
                np.testing.assert_allclose(getattr(out, field)[g, n].numpy(), ref[field],
                                           rtol=0, atol=ATOL, err_msg=f"{field} g={g} n={n}")
    for beta in (per_group, grad_beta):
        out = planner.evaluate_grouped(state, belief, beta)
        for g in range(G):
            b_g = betas[g] if beta is per_group else 1.3
            # one belief at a time: the narrow code path
            flat = planner.evaluate(torch.full((N,), g), belief[g], b_g)
            for field in ("q", "log_pi_h", "w", "util"):
                torch.testing.assert_close(getattr(out, field)[g].detach(),
                                           getattr(flat, field), rtol=0, atol=1e-12)
    # gradients flow to β through the wide path: d util / d β by finite differences
    out = planner.evaluate_grouped(state, belief, grad_beta)
    (g_auto,) = torch.autograd.grad(out.util.sum(), grad_beta)
    eps = 1e-6
    up = planner.evaluate_grouped(state, belief, 1.3 + eps).util.sum()
    down = planner.evaluate_grouped(state, belief, 1.3 - eps).util.sum()
    np.testing.assert_allclose(float(g_auto), float((up - down) / (2 * eps)), rtol=1e-5,
                               atol=1e-8)


@pytest.mark.parametrize("tables", ["cached", "lazy", "per-chunk"])
@pytest.mark.parametrize("chunk", [None, 1])
@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [1, 2])
@pytest.mark.parametrize("name", ["stochastic", "terminal"])
def test_evaluate_at_action_is_log_pi_at_the_chosen_robot_action(name, depth, robot_model,
                                                                  chunk, tables):
    # util and log π_H at one a_R per group (given, or the argmax at one belief of the
    # group) against the naive recursion; the fused path (depth 1, soft, no autograd) never
    # writes log π_H out, the others gather it. Every state is a group, so groups with
    # different a_R share a chunk. The per-state tables precomputed, filled state by state
    # (a game too large to precompute them), or built for every chunk.
    game, ngame = _game_pair(name)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    if chunk is not None:
        planner._WIDE_CHUNK = planner._FUSED_CHUNK = chunk
    if tables != "cached":
        planner._M_TABLE_MAX = 0
    if tables == "per-chunk":
        planner._LAZY_TABLE_MAX = 0
    rng = np.random.default_rng(500 + depth)
    G, N, TH_ = game.num_states, 12, game.num_thetas
    AR = game.num_actions_r
    state = torch.arange(G)
    belief = torch.as_tensor(np.stack([_random_beliefs(rng, N, TH_) for _ in range(G)]))
    naive = _naive_for(planner, ngame, 1.3)
    refs = [[_naive_tables(naive, depth, g, tuple(belief[g, n].tolist())) for n in range(N)]
            for g in range(G)]
    given = torch.as_tensor(rng.integers(0, AR, G))
    for action_r, act_on in ((given, None), (None, N - 1), (None, 3)):
        out = planner.evaluate_at_action(state, belief, 1.3, action_r, act_on=act_on)
        assert out.util.shape == (G, N, AR)
        assert out.log_pi_h.shape == (G, N, game.num_actions_h, TH_)
        for g in range(G):
            util_on = None if act_on is None else refs[g][act_on]["util"]
            a = int(given[g]) if act_on is None else int(np.argmax(util_on))
            assert int(out.action_r[g]) == a
            for n in range(N):
                np.testing.assert_allclose(out.util[g, n].numpy(), refs[g][n]["util"],
                                           rtol=0, atol=ATOL)
                np.testing.assert_allclose(out.log_pi_h[g, n].numpy(),
                                           refs[g][n]["log_pi_h"][:, a], rtol=0, atol=ATOL,
                                           err_msg=f"g={g} n={n} a_R={a}")
    # under autograd (the gathering path) the same numbers, with a gradient to β
    beta = torch.tensor(1.3, dtype=F64, requires_grad=True)
    got = planner.evaluate_at_action(state, belief, beta, given)
    ref = planner.evaluate_at_action(state, belief, 1.3, given)
    torch.testing.assert_close(got.log_pi_h.detach(), ref.log_pi_h, rtol=0, atol=1e-12)
    assert torch.autograd.grad(got.log_pi_h.sum(), beta)[0].abs() > 0
    with pytest.raises(PlanningError, match="exactly one"):
        planner.evaluate_at_action(state, belief, 1.3)
    with pytest.raises(PlanningError, match="act_on"):
        planner.evaluate_at_action(state, belief, 1.3, act_on=N)


@pytest.mark.parametrize("n", [1, 12])
@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [1, 2])
@pytest.mark.parametrize("name", ["stochastic", "terminal"])
def test_w_at_theta_is_the_w_column_of_evaluate(name, depth, robot_model, n):
    # the final policy's shortcut (W at one θ per belief) against evaluate_grouped's W
    # gathered at θ, in one chunk of states and one state per chunk
    game, _ = _game_pair(name)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    rng = np.random.default_rng(400 + n)
    G = game.num_states
    belief = torch.as_tensor(_random_beliefs(rng, n, game.num_thetas))
    beliefs = belief.unsqueeze(0).expand(G, n, -1)
    theta = torch.as_tensor(rng.integers(0, game.num_thetas, n))
    w = planner.evaluate_grouped(torch.arange(G), beliefs, 1.3).w  # [G, n, AR, Θ]
    ref = w.gather(-1, theta[None, :, None, None].expand(G, n, w.shape[-2], 1)).squeeze(-1)
    for chunk in (None, 1):
        if chunk is not None:
            planner._WIDE_CHUNK = chunk
        got = planner.w_at_theta(torch.arange(G), beliefs, 1.3, theta)
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)


def test_depth_zero_is_qstar_for_every_belief():
    game, _ = _game_pair("terminal")
    planner = BeliefSpacePlanner(game, depth=0)
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(0), 3, game.num_thetas))
    for s in range(game.num_states):
        plan = planner.evaluate(torch.full((3,), s), b, 2.0)
        torch.testing.assert_close(plan.q, planner.qstar[s].expand(3, -1, -1, -1))


def test_terminal_states_have_zero_q_at_every_depth():
    game, _ = _game_pair("terminal")
    assert game.reward[1].abs().max() > 0  # the terminal state's reward is masked
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(1), 3, game.num_thetas))
    for depth in (0, 1, 2):
        plan = BeliefSpacePlanner(game, depth=depth).evaluate(torch.ones(3, dtype=torch.long),
                                                              b, 1.0)
        assert plan.q.abs().max() == 0 and plan.util.abs().max() == 0


# ====================================================================== Eq. 1
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_eq1_pi_h_sums_to_one_and_is_softmax_of_beta_q(depth):
    game, _ = _game_pair("stochastic")
    beta = 2.5
    planner = BeliefSpacePlanner(game, depth=depth)
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(5), 3, game.num_thetas))
    plan = planner.evaluate(torch.tensor([0, 1, 2]), b, beta)
    pi = plan.log_pi_h.exp()  # [batch, AH, AR, Θ]
    torch.testing.assert_close(pi.sum(-3), torch.ones_like(pi.sum(-3)), rtol=0, atol=1e-12)
    # π_H(a_H | ·) = exp(β Q(a_H)) / Σ_a exp(β Q(a)), written out with exp
    e = torch.exp(beta * plan.q)
    torch.testing.assert_close(pi, e / e.sum(-3, keepdim=True), rtol=0, atol=1e-12)
    # W = Σ_{a_H} π_H Q and util = Σ_θ b(θ) W
    torch.testing.assert_close(plan.w, (pi * plan.q).sum(-3), rtol=0, atol=1e-12)
    torch.testing.assert_close(plan.util, (plan.w * b[:, None, :]).sum(-1), rtol=0, atol=1e-12)


def test_eq1_human_log_policy_gathers_the_observed_robot_action_and_theta():
    game, ngame = _game_pair("deterministic")
    planner = BeliefSpacePlanner(game, depth=1)
    human = BoltzmannHuman(planner, beta=1.7)
    naive = _naive_for(planner, ngame, 1.7)
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(6), 4, game.num_thetas))
    s = torch.tensor([0, 1, 2, 1])
    a_r = torch.tensor([0, 2, 1, 1])
    th = torch.tensor([2, 0, 1, 2])
    lp = human.log_policy(s, b, a_r, th)
    assert lp.shape == (4, game.num_actions_h)
    for i in range(4):
        ref = [naive.pi_h(1, ah, int(s[i]), tuple(b[i].tolist()), int(a_r[i]), int(th[i]))
               for ah in range(game.num_actions_h)]
        np.testing.assert_allclose(lp[i].exp().numpy(), ref, rtol=0, atol=ATOL)


def test_eq1_large_beta_concentrates_on_the_best_action():
    game, _ = _game_pair("deterministic")
    planner = BeliefSpacePlanner(game, depth=0)
    plan = planner.evaluate(torch.tensor([0]), game.prior[None], 1e4)
    best = planner.qstar[0].argmax(0)  # [AR, Θ]
    pi = plan.log_pi_h[0].exp()
    torch.testing.assert_close(pi.gather(0, best[None]).squeeze(0),
                               torch.ones_like(best, dtype=F64))


# ====================================================================== Eq. 4
def test_eq4_first_argmax_breaks_ties_to_the_lowest_index():
    x = torch.tensor([[0.0, 2.0, 2.0], [3.0, 1.0, 3.0], [1.0, 1.0, 1.0], [-1.0, -2.0, -1.0]],
                     dtype=F64)
    assert first_argmax(x).tolist() == [1, 0, 0, 0]
    eps = torch.finfo(F64).eps
    # within a few ulps counts as a tie; a visible difference does not
    assert int(first_argmax(torch.tensor([1.0, 1.0 + 4 * eps], dtype=F64))) == 0
    assert int(first_argmax(torch.tensor([1.0, 1.0 + 1e-9], dtype=F64))) == 1
    assert int(first_argmax(torch.tensor([1e6, 1e6 * (1 + 4 * eps)], dtype=F64))) == 0


@pytest.mark.parametrize("depth", [0, 1, 2])
def test_eq4_robot_act_is_first_argmax_of_util(depth):
    game, ngame = _game_pair("terminal")
    planner = BeliefSpacePlanner(game, depth=depth)
    robot = BayesianRobot(planner, beta_r=0.8)
    naive = _naive_for(planner, ngame, 0.8)
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(8), 5, game.num_thetas))
    for s in range(game.num_states):
        st_ = torch.full((5,), s)
        plan = robot.plan(st_, b)
        act = robot.act(st_, b)
        assert torch.equal(act, first_argmax(plan.util))
        assert torch.equal(act, robot.act(st_, b, plan=plan))
        assert act.tolist() == [naive.robot(depth, s, tuple(bi)) for bi in b.tolist()]


@pytest.mark.parametrize("depth", [0, 1])
def test_eq4_robot_ties_go_to_the_lowest_index(depth):
    # a_R = 1 and a_R = 2 are copies of each other (same reward, same successor); a_R = 0
    # is a_R = 1 with 5 less reward. The Eq. 4 utility ties exactly between 1 and 2.
    arrays = random_game_arrays(21, 3, 2, 3, 2, kind="deterministic")
    r, ns = arrays["reward"], arrays["next_state"]
    r[:, :, 2] = r[:, :, 1]
    r[:, :, 0] = r[:, :, 1] - 5.0
    ns[:, :, 2] = ns[:, :, 1]
    ns[:, :, 0] = ns[:, :, 1]
    game = _cirl(arrays)
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=depth))
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(9), 4, 2))
    for s in range(3):
        plan = robot.plan(torch.full((4,), s), b)
        assert torch.equal(plan.util[:, 1], plan.util[:, 2])
        assert robot.act(torch.full((4,), s), b).tolist() == [1] * 4
    # with every action a copy of a_R = 0 the robot picks 0
    arrays["reward"][:, :, 1:] = arrays["reward"][:, :, :1]
    arrays["next_state"][:, :, 1:] = arrays["next_state"][:, :, :1]
    robot = BayesianRobot(BeliefSpacePlanner(_cirl(arrays), depth=depth))
    assert robot.act(torch.zeros(4, dtype=torch.long), b).tolist() == [0] * 4


# ====================================================================== Eq. 6
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_eq6_robot_update_is_normalised_pi_times_b(depth):
    game, ngame = _game_pair("stochastic")
    beta_r = 1.1
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=depth), beta_r=beta_r)
    naive = _naive_for(robot.planner, ngame, beta_r)
    rng = np.random.default_rng(10)
    b = torch.as_tensor(_random_beliefs(rng, 6, game.num_thetas))
    s = torch.as_tensor(rng.integers(0, game.num_states, 6))
    a_r = torch.as_tensor(rng.integers(0, game.num_actions_r, 6))
    a_h = torch.as_tensor(rng.integers(0, game.num_actions_h, 6))
    new = robot.update(b, s, a_r, a_h)
    plan = robot.plan(s, b)
    i = torch.arange(6)
    lik = plan.log_pi_h[i, a_h, a_r].exp()  # π_H(a_H | s, b, a_R, θ): [batch, Θ]
    expect = lik * b / (lik * b).sum(-1, keepdim=True)
    torch.testing.assert_close(new, expect, rtol=0, atol=1e-12)
    torch.testing.assert_close(robot.update(b, s, a_r, a_h, plan=plan), new, rtol=0, atol=0)
    for j in range(6):
        ref = naive.update(depth, tuple(b[j].tolist()), int(s[j]), int(a_r[j]), int(a_h[j]))
        np.testing.assert_allclose(new[j].numpy(), ref, rtol=0, atol=ATOL)
    # θ outside the support of b stay outside it
    assert new[1, 0] == 0 and new[0, :-1].abs().max() == 0


def test_eq6_bayes_update_keeps_zeros_and_normalises():
    b = torch.tensor([[0.5, 0.0, 0.5], [0.2, 0.3, 0.5]], dtype=F64)
    ll = torch.log(torch.tensor([[0.1, 0.9, 0.3], [1.0, 0.5, 0.25]], dtype=F64))
    expect = torch.tensor([[0.05, 0.0, 0.15], [0.2, 0.15, 0.125]], dtype=F64)
    torch.testing.assert_close(bayes_update(b, ll), expect / expect.sum(-1, keepdim=True))


def _rational_game() -> CIRLGame:
    """S = 1, A_R = 1, γ = 0 (so Q = Q* = r), non-uniform prior. Rewards r(a_H; θ):
        θ0: (1, 0, 0, −1)   optimal {0}
        θ1: (1, 1, 0, −1)   optimal {0, 1}
        θ2: (0, .5, .5, −1) optimal {1, 2}
    a_H = 3 is optimal under no θ."""
    r = torch.tensor([[1.0, 0.0, 0.0, -1.0], [1.0, 1.0, 0.0, -1.0], [0.0, 0.5, 0.5, -1.0]],
                     dtype=F64).T
    return CIRLGame.from_tensors(reward=r[None, :, None, :],
                                 next_state=torch.zeros(1, 4, 1, dtype=torch.long),
                                 prior=torch.tensor([0.5, 0.3, 0.2], dtype=F64), gamma=0.0,
                                 dtype=F64)


@pytest.mark.parametrize("depth", [0, 1])
def test_eq6_rational_keeps_only_thetas_where_a_h_is_optimal(depth):
    game = _rational_game()
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=depth), human_model="rational")
    b = torch.tensor([0.2, 0.3, 0.5], dtype=F64)
    zero = torch.zeros((), dtype=torch.long)

    def upd(belief, a_h):
        return robot.update(belief, zero, zero, torch.tensor(a_h))

    # likelihood 1/|optimal set| for θ where a_H is optimal, 0 elsewhere
    def norm(x):
        x = torch.tensor(x, dtype=F64)
        return x / x.sum()

    torch.testing.assert_close(upd(b, 0), norm([0.2, 0.3 / 2, 0.0]))
    torch.testing.assert_close(upd(b, 1), norm([0.0, 0.3 / 2, 0.5 / 2]))
    torch.testing.assert_close(upd(b, 2), norm([0.0, 0.0, 1.0]))
    # no θ left: reset to the prior (the ECIRL rule)
    torch.testing.assert_close(upd(b, 3), game.prior)
    # the θ where a_H = 1 is optimal have zero belief: also reset
    torch.testing.assert_close(upd(torch.tensor([1.0, 0.0, 0.0], dtype=F64), 1), game.prior)
    # batched, mixed
    bb = torch.stack([b, b, torch.tensor([1.0, 0.0, 0.0], dtype=F64)])
    got = robot.update(bb, torch.zeros(3, dtype=torch.long), torch.zeros(3, dtype=torch.long),
                       torch.tensor([0, 3, 1]))
    torch.testing.assert_close(got, torch.stack([upd(b, 0), game.prior, game.prior]))


def test_eq6_rational_update_matches_argmax_rule_on_a_random_game():
    game, _ = _game_pair("deterministic")
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=1), human_model="rational")
    rng = np.random.default_rng(12)
    b = torch.as_tensor(_random_beliefs(rng, 8, game.num_thetas))
    s = torch.as_tensor(rng.integers(0, game.num_states, 8))
    a_r = torch.as_tensor(rng.integers(0, game.num_actions_r, 8))
    a_h = torch.as_tensor(rng.integers(0, game.num_actions_h, 8))
    got = robot.update(b, s, a_r, a_h)
    q = robot.plan(s, b).q
    for j in range(8):
        col = q[j, :, a_r[j]].tolist()  # [AH][Θ]
        lik = []
        for th in range(game.num_thetas):
            vals = [col[a][th] for a in range(game.num_actions_h)]
            m = max(vals)
            opt = [v >= m - 1e-12 * max(1.0, abs(m)) for v in vals]
            lik.append(1.0 / sum(opt) if opt[int(a_h[j])] else 0.0)
        un = [li * bi for li, bi in zip(lik, b[j].tolist())]
        ref = [x / sum(un) for x in un] if sum(un) > 0 else game.prior.tolist()
        np.testing.assert_allclose(got[j].numpy(), ref, rtol=0, atol=1e-12)


# ============================================================ property tests
BATCH_SHAPES = [(), (3,), (2, 3)]


@st.composite
def small_games(draw):
    """(library game, arrays) of a random game with 1–4 states/actions/thetas."""
    S, AH, AR, TH = (draw(st.integers(1, 4)) for _ in range(4))
    kind = draw(st.sampled_from(["deterministic", "stochastic"]))
    seed = draw(st.integers(0, 2**31 - 1))
    n_term = draw(st.integers(0, S - 1))
    arrays = random_game_arrays(seed, S, AH, AR, TH, kind=kind, terminal=tuple(range(n_term)),
                                gamma=draw(st.sampled_from([0.0, 0.5, 0.9])))
    return _cirl(arrays), arrays


def _inputs(game: CIRLGame, shape: tuple, seed: int):
    rng = np.random.default_rng(seed)
    s = torch.as_tensor(rng.integers(0, game.num_states, size=shape))
    b = torch.as_tensor(rng.dirichlet(np.ones(game.num_thetas), size=shape))
    return s, b


@settings(max_examples=25, deadline=None)
@given(ga=small_games(), depth=st.integers(0, 2), shape=st.sampled_from(BATCH_SHAPES),
       beta=st.floats(0.1, 5.0), seed=st.integers(0, 2**31 - 1))
def test_property_distributions_finite_values_and_shapes(ga, depth, shape, beta, seed):
    game, _ = ga
    S, AH, AR, TH = game.reward.shape
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=depth), beta_r=beta)
    s, b = _inputs(game, shape, seed)
    plan = robot.plan(s, b)
    assert plan.q.shape == plan.log_pi_h.shape == (*shape, AH, AR, TH)
    assert plan.w.shape == (*shape, AR, TH) and plan.util.shape == (*shape, AR)
    for x in plan:
        assert torch.isfinite(x).all()
    pi = plan.log_pi_h.exp()
    torch.testing.assert_close(pi.sum(-3), torch.ones(*shape, AR, TH, dtype=F64),
                               rtol=0, atol=1e-12)
    a_r = robot.act(s, b, plan=plan)
    assert a_r.shape == shape and ((a_r >= 0) & (a_r < AR)).all()
    a_h = torch.as_tensor(np.random.default_rng(seed + 1).integers(0, AH, size=shape))
    new = robot.update(b, s, a_r, a_h, plan=plan)
    assert new.shape == (*shape, TH) and (new >= 0).all()
    torch.testing.assert_close(new.sum(-1), torch.ones(shape, dtype=F64), rtol=0, atol=1e-12)
    rational = BayesianRobot(robot.planner, beta_r=beta, human_model="rational")
    new_r = rational.update(b, s, a_r, a_h, plan=plan)
    assert (new_r >= 0).all()
    torch.testing.assert_close(new_r.sum(-1), torch.ones(shape, dtype=F64), rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(ga=small_games(), depth=st.integers(0, 2), shape=st.sampled_from(BATCH_SHAPES[1:]),
       seed=st.integers(0, 2**31 - 1))
def test_property_batch_elements_are_independent(ga, depth, shape, seed):
    game, _ = ga
    planner = BeliefSpacePlanner(game, depth=depth)
    s, b = _inputs(game, shape, seed)
    plan = planner.evaluate(s, b, 1.5)
    for idx in np.ndindex(*shape):
        alone = planner.evaluate(s[idx], b[idx], 1.5)  # batch shape ()
        for field in plan._fields:
            torch.testing.assert_close(getattr(plan, field)[idx], getattr(alone, field),
                                       rtol=0, atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(ga=small_games(), depth=st.integers(0, 2), shape=st.sampled_from(BATCH_SHAPES),
       n=st.integers(1, 3), seed=st.integers(0, 2**31 - 1))
def test_property_grouped_equals_one_belief_at_a_time(ga, depth, shape, n, seed):
    game, _ = ga
    planner = BeliefSpacePlanner(game, depth=depth)
    s, _ = _inputs(game, shape, seed)
    b = torch.as_tensor(np.random.default_rng(seed + 7).dirichlet(np.ones(game.num_thetas),
                                                                   size=(*shape, n)))
    out = planner.evaluate_grouped(s, b, 0.9)
    flat = planner.evaluate(s[..., None].expand(*shape, n), b, 0.9)
    for field in out._fields:
        assert getattr(out, field).shape == getattr(flat, field).shape
        torch.testing.assert_close(getattr(out, field), getattr(flat, field), rtol=0,
                                   atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(ga=small_games(), depth=st.integers(0, 1), beta=st.floats(0.1, 3.0),
       robot_model=st.sampled_from(ROBOT_MODELS), seed=st.integers(0, 2**31 - 1))
def test_property_evaluate_matches_naive(ga, depth, beta, robot_model, seed):
    game, arrays = ga
    ngame = NaiveGame.from_arrays(**arrays)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model)
    naive = _naive_for(planner, ngame, beta)
    s, b = _inputs(game, (3,), seed)
    plan = planner.evaluate(s, b, beta)
    for i in range(3):
        ref = _naive_tables(naive, depth, int(s[i]), tuple(b[i].tolist()))
        for field in ("q", "w", "util"):
            np.testing.assert_allclose(getattr(plan, field)[i].numpy(), ref[field],
                                       rtol=0, atol=1e-9)
        a = int(first_argmax(plan.util[i]))
        vals = ref["util"].tolist()
        # same action unless the naive utilities are a (near) tie
        assert a == naive_first_argmax(vals) or math.isclose(vals[a], max(vals),
                                                             rel_tol=0, abs_tol=1e-9)


# ============================================== the human's model of the robot (§2.3)
@pytest.mark.parametrize("depth", [1, 2])
@pytest.mark.parametrize("name", ["deterministic", "stochastic-terminal"])
def test_soft_robot_model_tends_to_argmax_as_lambda_grows(name, depth):
    # softmax(λ · util) → the argmax indicator as λ → ∞ (no exact ties in these random
    # games): Q under the soft model converges to Q under the hard one, and at a moderate
    # λ they differ (the soft reading is not the hard one in disguise)
    game, _ = _game_pair(name)
    rng = np.random.default_rng(30 + depth)
    b = torch.as_tensor(_random_beliefs(rng, 4, game.num_thetas))
    s = torch.arange(4) % game.num_states
    hard = BeliefSpacePlanner(game, depth=depth, robot_model="argmax").evaluate(s, b, 1.3)
    gaps = []
    for lam in (3.0, 30.0, 1e3, 1e7):
        soft = BeliefSpacePlanner(game, depth=depth, robot_model="soft",
                                  soft_rationality=lam).evaluate(s, b, 1.3)
        gaps.append(float((soft.q - hard.q).abs().max()))
    assert gaps[0] > 1e-3, gaps
    assert gaps[-1] < 1e-9, gaps
    assert gaps[0] > gaps[1] > gaps[2] >= gaps[3], gaps


def test_soft_robot_model_at_huge_beta_stays_finite():
    # β = 10⁶: π_H⁰ underflows to exact zeros, so Σ_θ b(θ) π_H⁰ can be 0 for actions that
    # are optimal under no θ; the normalised utility must not turn into 0/0
    game, _ = _game_pair("terminal")
    b = torch.as_tensor(_random_beliefs(np.random.default_rng(2), 4, game.num_thetas))
    for depth in (1, 2):
        for beta in (1e6, torch.tensor(1e6, dtype=F64, requires_grad=True)):
            plan = BeliefSpacePlanner(game, depth=depth).evaluate(
                torch.arange(4) % game.num_states, b, beta)
            for x in plan:
                assert torch.isfinite(x).all()


@pytest.mark.parametrize("depth", [1, 2])
def test_soft_robot_model_gives_belief_gradients_everywhere_on_chefworld(depth):
    # ChefWorld 4 × 3, λ_R = 20: ∂ log π_H / ∂ b_H (projected on the simplex's tangent
    # space) is non-zero at every non-terminal state. Under the argmax reading Qᵈ depends
    # on b only through an argmax, so the same derivative is exactly zero (the negative
    # control: this test's measurement distinguishes the readings).
    from pfhdp_torch.envs import make_chefworld

    game = make_chefworld(num_recipes=4, num_ingredients=3).to(F64)
    S = game.num_states if depth == 1 else 12
    states = torch.arange(S)
    b0 = torch.as_tensor(np.random.default_rng(4).dirichlet(np.ones(game.num_thetas), size=S))
    weights = torch.as_tensor(np.random.default_rng(5).normal(
        size=(S, game.num_actions_h, game.num_actions_r, game.num_thetas)))
    norms = {}
    for rm in ROBOT_MODELS:
        planner = BeliefSpacePlanner(game, depth=depth, robot_model=rm, soft_rationality=20.0)
        b = b0.clone().requires_grad_(True)
        lp = planner.evaluate(states, b, 1.0).log_pi_h  # [S, AH, AR, Θ]
        if lp.requires_grad:
            (g,) = torch.autograd.grad((lp * weights).sum(), b, allow_unused=True)
        else:  # no path from b to log π_H at all
            g = None
        g = torch.zeros_like(b) if g is None else g
        g = g - g.mean(-1, keepdim=True)  # tangent to the simplex
        norms[rm] = g.norm(dim=-1)  # [S]
    live = ~game.terminal[:S]
    assert bool(live.any())
    assert bool((norms["soft"][live] > 1e-6).all()), norms["soft"].min()
    assert float(norms["argmax"].max()) == 0.0


def test_robot_model_is_validated_and_shared_caches():
    game, _ = _game_pair("deterministic")
    with pytest.raises(PlanningError, match="robot_model"):
        BeliefSpacePlanner(game, robot_model="hard")
    with pytest.raises(PlanningError, match="soft_rationality"):
        BeliefSpacePlanner(game, soft_rationality=0.0)
    p = BeliefSpacePlanner(game, depth=1, robot_model="soft", soft_rationality=5.0)
    assert p.with_robot_model() is p and p.with_robot_model("soft", 5.0) is p
    h = p.with_robot_model("argmax")
    assert (h.robot_model, h.depth, h.qstar) == ("argmax", 1, p.qstar)
    assert h._leaf_cache is p._leaf_cache
    human = BoltzmannHuman(p, beta=1.0, robot_model="argmax")
    assert human.planner.robot_model == "argmax" and p.robot_model == "soft"
    robot = BayesianRobot(p, soft_rationality=7.0, robot_model="soft")
    assert robot.planner.soft_rationality == 7.0
    assert BayesianRobot(p).planner is p


def test_model_file_robot_model_key():
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.errors import ModelFileError

    base = {"game": {"env": "chefworld-v0"}}
    assert parse_model(base).human.robot_model == "soft"
    cfg = parse_model({**base, "human": {"robot_model": "argmax"}, "robot": {
        "soft_rationality": 4.0}})
    assert cfg.planner_options == {"robot_model": "argmax", "soft_rationality": 4.0}
    assert 'robot_model = "argmax"' in cfg.to_toml()
    with pytest.raises(ModelFileError, match=r"\[human\] robot_model"):
        parse_model({**base, "human": {"robot_model": "greedy"}})


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [0, 1, 2])
@pytest.mark.parametrize("name", ["stochastic-terminal", "deterministic"])
def test_log_pi_h_at_observed_action_equals_evaluate(name, depth, robot_model):
    # the likelihood's shortcut (one a_R per element) against evaluate() gathered, for a
    # float β and a 0-d β in the graph (values and gradients)
    game, _ = _game_pair(name)
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    rng = np.random.default_rng(40)
    b = torch.as_tensor(_random_beliefs(rng, 6, game.num_thetas))
    s = torch.as_tensor(rng.integers(0, game.num_states, 6))
    a_r = torch.as_tensor(rng.integers(0, game.num_actions_r, 6))
    i = torch.arange(6)
    for beta in (0.8, 2.0):
        ref = planner.evaluate(s, b, beta).log_pi_h[i, :, a_r]  # [6, AH, Θ]
        got = planner.log_pi_h_at(s, b, a_r, beta)
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)
        bt = torch.tensor(beta, dtype=F64, requires_grad=True)
        (g_ref,) = torch.autograd.grad(planner.evaluate(s, b, bt).log_pi_h[i, :, a_r].sum(), bt)
        got = planner.log_pi_h_at(s, b, a_r, bt)
        torch.testing.assert_close(got.detach(), ref, rtol=0, atol=1e-12)
        (g,) = torch.autograd.grad(got.sum(), bt)
        torch.testing.assert_close(g, g_ref, rtol=0, atol=1e-10)
