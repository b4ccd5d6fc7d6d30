"""Tests of the PFHDP interaction loop (Algorithm 1) and the final policy (Eqs. 16–18):
record shapes, simplex constraints, the step order of docs/model.md §2.5 replayed with the
naive reference recursion (Eq. 4 action and Eq. 6 update computed independently), seeding (same seed → same episode, alone or inside a batch),
θ̂ drawn from the prior, the oracle human and bad arguments."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration, random_game_arrays

from pfhdp_torch.game import CIRLGame
from pfhdp_torch.human import BoltzmannHuman
from pfhdp_torch.interaction import InteractionResult, run_interaction
from pfhdp_torch.planning import BeliefSpacePlanner, first_argmax
from pfhdp_torch.robot import BayesianRobot
from pfhdp_torch.tracker import BeliefTracker

F64 = torch.float64
S, AH, AR, TH = 4, 3, 2, 3


def _game(prior=None, terminal=(3,)) -> CIRLGame:
    arrays = random_game_arrays(31, S, AH, AR, TH, kind="deterministic", terminal=terminal)
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in arrays.items()}
    if prior is not None:
        args["prior"] = torch.tensor(prior, dtype=F64)
    return CIRLGame.from_tensors(dtype=F64, **args)


def _agents(game, *, depth=1, particles=16, tracker=True, **tracker_kw):
    planner = BeliefSpacePlanner(game, depth=depth)
    human = BoltzmannHuman(planner, beta=2.0)
    robot = BayesianRobot(planner, beta_r=2.0)
    trk = BeliefTracker(robot, num_particles=particles, **tracker_kw) if tracker else None
    return {"human": human, "robot": robot, "tracker": trk}


FIELDS = ("theta", "state", "final_state", "action_r", "action_h", "reward", "belief_r",
          "belief_h", "ess", "theta_max", "policy")


def _assert_same(a: InteractionResult, b: InteractionResult, sel_a=slice(None),
                 sel_b=slice(None)):
    for f in FIELDS:
        x, y = getattr(a, f)[sel_a], getattr(b, f)[sel_b]
        assert torch.equal(x, y) or torch.allclose(x, y, rtol=0, atol=1e-12, equal_nan=True), f


@pytest.fixture(scope="module")
def episode():
    game = _game()
    agents = _agents(game)
    res = run_interaction(**agents, steps=8, seeds=[0, 1, 2])
    return game, agents, res


def test_record_shapes(episode):
    game, _, res = episode
    E, T = 3, 8
    assert res.theta.shape == (E,) and res.final_state.shape == (E,)
    for f in ("state", "action_r", "action_h"):
        assert getattr(res, f).shape == (E, T) and getattr(res, f).dtype == torch.long
    assert res.reward.shape == res.ess.shape == (E, T)
    assert res.belief_r.shape == (E, T + 1, TH) and res.belief_h.shape == (E, T, TH)
    assert res.belief_true.shape == res.discrepancy.shape == (E, T)
    assert res.theta_max.shape == (E,) and res.policy.shape == (E, S)
    assert res.seeds == (0, 1, 2)
    assert ((res.action_r >= 0) & (res.action_r < AR)).all()
    assert ((res.action_h >= 0) & (res.action_h < AH)).all()
    assert ((res.state >= 0) & (res.state < S)).all()
    assert ((res.ess >= 1 - 1e-9) & (res.ess <= 16 + 1e-9)).all()


def test_beliefs_are_on_the_simplex(episode):
    _, _, res = episode
    for b in (res.belief_r, res.belief_h):
        assert (b >= 0).all() and torch.isfinite(b).all()
        torch.testing.assert_close(b.sum(-1), torch.ones(b.shape[:-1], dtype=F64))
    torch.testing.assert_close(res.belief_r[:, 0], _game().prior.expand(3, -1))


def test_steps_follow_algorithm_1(episode):
    # Replay every step with the naive reference recursion (tests/reference/naive.py), not
    # the robot's own act/update: a_R = robotᵈ(s, b_R) (Eq. 4) and
    # b_R' ∝ π_Hᵈ(a_H | s, b_R, a_R, θ) b_R (Eq. 6), d = 1, β_R = 2.
    game, agents, res = episode
    arrays = random_game_arrays(31, S, AH, AR, TH, kind="deterministic", terminal=(3,))
    ngame = NaiveGame.from_arrays(**arrays)
    plan = agents["robot"].planner  # the human's model of the robot inside Qᵈ (§2.3)
    naive = NaiveBeliefQ(ngame, naive_value_iteration(ngame), 2.0,
                         robot_model=plan.robot_model, soft_rationality=plan.soft_rationality)
    for t in range(res.state.shape[1]):
        s, b = res.state[:, t], res.belief_r[:, t]
        a_r, a_h = res.action_r[:, t], res.action_h[:, t]
        for e in range(s.shape[0]):
            se, be = int(s[e]), tuple(b[e].tolist())
            assert int(a_r[e]) == naive.robot(1, se, be)  # 1. Eq. 4 at b_R⁽ᵗ⁾
            want = naive.update(1, be, se, int(a_r[e]), int(a_h[e]))  # 5. Eq. 6
            torch.testing.assert_close(res.belief_r[e, t + 1], torch.tensor(want, dtype=F64),
                                       rtol=0, atol=1e-9)
        r = game.reward[s, a_h, a_r, res.theta].masked_fill(game.terminal[s], 0.0)
        torch.testing.assert_close(res.reward[:, t], r, rtol=0, atol=0)  # 4.
        nxt = game.next_state[s, a_h, a_r, 0]
        expect_next = res.state[:, t + 1] if t + 1 < res.state.shape[1] else res.final_state
        assert torch.equal(nxt, expect_next)
    assert (res.reward[game.terminal[res.state]] == 0).all()
    # the replay is not vacuous: the robot's belief moved
    assert (res.belief_r[:, -1] - res.belief_r[:, 0]).abs().max() > 0.05


def test_same_seed_same_episode():
    game = _game()
    a = run_interaction(**_agents(game), steps=6, seeds=[3, 4])
    b = run_interaction(**_agents(game), steps=6, seeds=[3, 4])
    _assert_same(a, b)


def test_different_seeds_give_different_episodes():
    game = _game(terminal=())
    res = run_interaction(**_agents(game), steps=10, seeds=list(range(6)))
    traj = {tuple(res.action_h[e].tolist()) + tuple(res.theta[e:e + 1].tolist())
            for e in range(6)}
    assert len(traj) >= 5


@pytest.mark.parametrize("oracle", [False, True])
def test_episode_alone_equals_same_seed_in_batch(oracle):
    game = _game()
    kw = {"human_knows_belief": True, "tracker": None} if oracle else {}
    agents = {**_agents(game), **kw}
    batch = run_interaction(**agents, steps=6, seeds=[7, 8, 9])
    for e, seed in enumerate([7, 8, 9]):
        alone = run_interaction(**{**_agents(game), **kw}, steps=6, seeds=seed)
        _assert_same(batch, alone, slice(e, e + 1), slice(None))


def test_theta_drawn_from_the_prior_when_not_given():
    # 400 one-step oracle episodes with prior (0.75, 0.25, 0): the frequency of θ = 0 is
    # within 0.075 of 0.75 (≈ 3.5 standard errors, failure rate < 1e-3 for fresh seeds;
    # the seeds are fixed) and θ = 2 never occurs.
    game = _game(prior=[0.75, 0.25, 0.0])
    res = run_interaction(**_agents(game, tracker=False), human_knows_belief=True,
                          steps=1, seeds=list(range(400)))
    counts = torch.bincount(res.theta, minlength=TH)
    assert counts[2] == 0
    assert abs(float(counts[0]) / 400 - 0.75) < 0.075, counts
    # the draw is the episode's own: same seed → same θ̂, alone or in a batch
    alone = run_interaction(**_agents(game, tracker=False), human_knows_belief=True,
                            steps=1, seeds=[17])
    assert alone.theta[0] == res.theta[17]


def test_theta_given_is_used_and_broadcast():
    game = _game()
    res = run_interaction(**_agents(game), steps=3, seeds=[0, 1], theta=[2, 0])
    assert res.theta.tolist() == [2, 0]
    res = run_interaction(**_agents(game), steps=3, seeds=[0, 1], theta=1)
    assert res.theta.tolist() == [1, 1]
    torch.testing.assert_close(
        res.belief_true, res.belief_r[:, 1:, 1], rtol=0, atol=0)


def test_initial_belief_is_used():
    game = _game()
    b0 = torch.tensor([0.6, 0.3, 0.1], dtype=F64)
    res = run_interaction(**_agents(game), steps=2, seeds=[0, 1], initial_belief=b0)
    torch.testing.assert_close(res.belief_r[:, 0], b0.expand(2, -1), rtol=0, atol=0)


@pytest.mark.parametrize("with_tracker", [False, True])
def test_oracle_has_zero_discrepancy(with_tracker):
    game = _game()
    agents = _agents(game, tracker=with_tracker)
    res = run_interaction(**agents, steps=6, seeds=[0, 1], human_knows_belief=True)
    assert torch.equal(res.discrepancy, torch.zeros(2, 6, dtype=F64))
    assert torch.equal(res.belief_h, res.belief_r[:, :-1])
    # the tracked human does see a discrepancy
    tracked = run_interaction(**_agents(game), steps=6, seeds=[0, 1])
    assert (tracked.discrepancy > 0).any()


def test_final_policy_is_eq_17_and_18(episode):
    game, agents, res = episode
    robot = agents["robot"]
    b = res.belief_r[:, -1]
    assert torch.equal(res.theta_max, first_argmax(b))  # Eq. 17
    for e in range(b.shape[0]):
        for s in range(S):
            plan = robot.plan(torch.tensor([s]), b[e:e + 1])
            w = plan.w[0, :, int(res.theta_max[e])]  # W(s, b_R, a_R, θ_max)
            assert int(res.policy[e, s]) == int(first_argmax(w))  # Eq. 18
    assert ((res.policy >= 0) & (res.policy < AR)).all()


def test_progress_and_tracker_prior_around_initial_guess():
    game = _game()
    calls = []
    agents = _agents(game, prior_concentration=30.0)
    guess = torch.tensor([[0.8, 0.1, 0.1]], dtype=F64)
    res = run_interaction(**agents, steps=4, seeds=[0], human_initial_guess=guess,
                          progress=calls.append)
    assert calls == [1, 1, 1, 1]
    assert res.belief_h.shape == (1, 4, TH)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"steps": 0}, "steps"), ({"steps": -3}, "steps"), ({"steps": 2.5}, "steps"),
     ({"theta": [TH]}, "theta"), ({"theta": [-1]}, "theta"),
     ({"tracker": None}, "tracker"), ({"initial_belief": torch.ones(2, dtype=F64) / 2},
                                      "initial_belief"),
     ({"seeds": []}, "seed")],
)
def test_bad_arguments_raise_value_error(kwargs, match):
    game = _game()
    args = {**_agents(game), "steps": 2, "seeds": [0], **kwargs}
    with pytest.raises(ValueError, match=match):
        run_interaction(**args)
