"""Observer games (envs/observer.py) and traces whose robot actions are replayed
(inference/replay.py, ``read_traces(robot=)``).

- the observer game's reward is the base reward plus w · (−[a_R ≠ θ]) and its
  transitions ignore the guess; the planner on it equals the naive recursion;
- at depth 0 the cost of a guess cancels in Eq. 1 (w does not change π_H), at depth 1 it
  does: the person's action raises the learner's next posterior on the true θ more when
  her knowledge is worth more to her (the mechanism of pedagogy);
- a deterministic learner's actions are recovered from the human moves alone.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration  # noqa: E402

from pfhdp_torch import BayesianRobot, BeliefSpacePlanner, value_iteration  # noqa: E402
from pfhdp_torch.envs.maze import make_maze  # noqa: E402
from pfhdp_torch.envs.observer import OBSERVER_FEATURE, observer_game  # noqa: E402
from pfhdp_torch.errors import TraceFileError  # noqa: E402
from pfhdp_torch.inference import TraceSet, read_traces, write_traces  # noqa: E402
from pfhdp_torch.planning.belief_q import bayes_update  # noqa: E402

F64 = torch.float64
#: a corridor with two routes to the goal, one over tile a and one over tile b: which
#: route she takes tells which type is costly
LAYOUT = ["#######",
          "#S.a..#",
          "#.#.#.#",
          "#..b.G#",
          "#######"]


def _maze():
    return make_maze(LAYOUT, theta_tiles=["a", "b"], costly_tile_cost=3.0).to(F64)


def test_observer_game_reward_and_transitions():
    base = _maze()
    g = observer_game(base, cost=2.5)
    S, AH, _, TH = base.reward.shape
    assert g.reward.shape == (S, AH, TH, TH)
    assert g.reward_feature_names[-1] == OBSERVER_FEATURE
    assert g.reward_weight(OBSERVER_FEATURE) == 2.5
    live = ~base.terminal
    for k in range(TH):  # the guess k: base reward, minus w where k ≠ θ (live states)
        wrong = torch.tensor([float(k != t) for t in range(TH)], dtype=F64)
        want = base.reward[:, :, 0, :] - 2.5 * wrong * live[:, None, None]
        torch.testing.assert_close(g.reward[:, :, k, :], want)
        assert torch.equal(g.next_state[:, :, k], base.next_state[:, :, 0])
    assert g.action_r_names[0] == f"guess:{base.theta_names[0]}"
    with pytest.raises(ValueError, match="robot-free"):
        observer_game(g)
    with pytest.raises(ValueError, match="two preferences"):
        observer_game(make_maze(LAYOUT))


def _naive(game, beta, lam):
    arrays = {"reward": game.reward.numpy(), "transition": game.transition.numpy(),
              "terminal": game.terminal.numpy(), "gamma": game.gamma,
              "action_mask_h": (None if game.action_mask_h is None
                                else game.action_mask_h.numpy())}
    ng = NaiveGame.from_arrays(**arrays)
    return NaiveBeliefQ(ng, naive_value_iteration(ng), beta, robot_model="soft",
                        soft_rationality=lam)


def test_planner_on_observer_game_matches_the_naive_recursion():
    g = observer_game(_maze(), cost=2.0)
    beta, lam = 1.3, 4.0
    naive = _naive(g, beta, lam)
    planner = BeliefSpacePlanner(g, depth=1, soft_rationality=lam)
    b = torch.tensor([[0.4, 0.3, 0.2, 0.1]], dtype=F64)
    for s in (0, 3, 5):
        out = planner.evaluate(torch.tensor([s]), b, beta)
        pi = np.array([[[naive.pi_h(1, ah, s, tuple(b[0].tolist()), ar, th)
                         for th in range(g.num_thetas)] for ar in range(g.num_actions_r)]
                       for ah in range(g.num_actions_h)])
        np.testing.assert_allclose(out.log_pi_h[0].exp().numpy(), pi, atol=1e-10)


def _pi(game, depth, w, lam=4.0, beta=1.0):
    g = game.with_reward_weights({OBSERVER_FEATURE: w})
    planner = BeliefSpacePlanner(g, depth=depth, qstar=value_iteration(g),
                                 soft_rationality=lam)
    S = g.num_states
    states = torch.arange(S)
    prior = g.prior.expand(S, -1)
    return planner.evaluate(states, prior, beta).log_pi_h.exp()  # [S, AH, AR, Θ]


def test_depth_zero_is_literal_whatever_the_cost():
    """Eq. 1 at Q⁰ = Q*: the guess's cost is the same for every a_H, so π_H⁰ does not
    depend on w; at depth 1 it does."""
    g = observer_game(_maze())
    torch.testing.assert_close(_pi(g, 0, 0.0), _pi(g, 0, 5.0))
    assert float((_pi(g, 1, 0.0) - _pi(g, 1, 5.0)).abs().max()) > 1e-3


def test_a_costlier_wrong_guess_makes_her_more_informative():
    """The learner's posterior on the true θ after her action, averaged over her action
    under π_H¹ and over the live states and θ, grows with w: at w = 0 her depth-1 policy
    is the literal one, at w > 0 she favours moves after which the learner guesses right.
    (Fails if the observer feature is dropped or its sign is flipped.)"""
    g = observer_game(_maze())
    live = (~g.terminal).nonzero().flatten()

    def informativeness(w):
        pi = _pi(g, 1, w)[live, :, 0, :]  # [S, AH, Θ] at the first guess
        prior = g.prior
        post = bayes_update(prior.expand(len(live), g.num_actions_h, -1),
                            _pi(g, 0, w)[live, :, 0, :].log())  # the learner's Eq. 6
        true = torch.arange(g.num_thetas)
        p_true = post[:, :, true]  # [S, AH, Θ]: b'(θ) at the true θ
        # (an action a state does not offer has π = 0 and no posterior)
        return float(torch.where(pi > 0, pi * p_true, 0.0).sum(1).mean())

    vals = [informativeness(w) for w in (0.0, 1.0, 4.0)]
    assert vals[0] < vals[1] < vals[2], vals


# ------------------------------------------------------------ replayed robot actions
def _observer_traces(tmp_path, *, drop_action_r=True):
    """Simulated demonstrations on the observer maze: a depth-1 human, the learner an
    argmax Bayesian robot (w = 2); written with or without a_R."""
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.inference import traces_from_result
    from pfhdp_torch.simulate import build_agents, simulate

    cfg = parse_model({"name": "obs", "game": {"env": "maze-v0", "layout": LAYOUT,
                                               "theta_tiles": ["a", "b"],
                                               "costly_tile_cost": 3.0},
                       "human": {"depth": 1}, "robot": {"soft_rationality": 4.0},
                       "tracker": {"num_particles": 20, "kappa": 0.0}})
    game = observer_game(cfg.build_game(dtype=F64), cost=2.0)
    ag = build_agents(cfg, beta=2.0, game=game)
    res = simulate(ag, steps=12, seeds=range(8))
    trs = traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                             tracker=ag.tracker)
    path = write_traces(tmp_path / "demo.jsonl", trs)
    if drop_action_r:
        rows = [json.loads(x) for x in path.read_text().splitlines()]
        for r in rows:
            r.pop("action_r", None)
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path, game, ag.robot, TraceSet(trs, game)


def test_replayed_robot_actions_are_the_simulated_ones(tmp_path):
    path, game, robot, sim = _observer_traces(tmp_path)
    assert '"action_r"' not in path.read_text()
    with pytest.raises(TraceFileError, match="record no robot actions"):
        read_traces(path, game)
    ts = read_traces(path, game, robot=robot)
    assert ts.notes and "replayed" in ts.notes[0]
    for got, want in zip(ts, sim):
        assert got.robot_actions == "replayed"
        assert torch.equal(got.actions_r, want.actions_r)
    assert len({int(a) for t in ts for a in t.actions_r}) > 1  # the learner changes its mind


def test_robot_actions_may_be_left_out_only_where_they_do_not_move_the_world(tmp_path):
    """On ChefWorld (the robot acts on the world) a missing a_R is an error at its line;
    a trace that records a_R at some steps only is an error too."""
    from pfhdp_torch.config import load_model

    cfg = load_model("chefworld-4x3")
    game = cfg.build_game()
    path = tmp_path / "c.jsonl"
    path.write_text(json.dumps({"record": "trace", "trace": "t"}) + "\n"
                    + json.dumps({"record": "step", "trace": "t", "step": 0, "state": 0,
                                  "action_h": 0}) + "\n")
    with pytest.raises(TraceFileError, match="c.jsonl:2: action_r: missing: a_R may be left "
                       "out only on games whose transitions do not depend"):
        read_traces(path, game, robot=object())
    p2, ogame, robot, _ = _observer_traces(tmp_path, drop_action_r=False)
    rows = [json.loads(x) for x in p2.read_text().splitlines()]
    first_step = next(r for r in rows if r["record"] == "step")
    first_step.pop("action_r")
    p2.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(TraceFileError, match=r"records a_R at 5 of its 6 steps"):
        read_traces(p2, ogame, robot=robot)


def test_replay_uses_the_robots_belief_update(tmp_path):
    """Replaying with a robot that models another β_R changes its guesses somewhere:
    the replay follows the robot's Eq. 6 belief, not a fixed rule."""
    path, game, robot, sim = _observer_traces(tmp_path)
    other = BayesianRobot(robot.planner, beta_r=0.05, soft_rationality=4.0)
    a = read_traces(path, game, robot=robot)
    b = read_traces(path, game, robot=other)
    assert any(not torch.equal(x.actions_r, y.actions_r) for x, y in zip(a, b))


# ------------------------------------------------- depth 2: the robot-inert recursion
def test_robot_inert_is_detected_exactly_where_it_holds():
    g = observer_game(_maze())
    assert BeliefSpacePlanner(g, depth=2).robot_inert
    from pfhdp_torch.config import load_model

    chef = load_model("chefworld-4x3").build_game()
    assert not BeliefSpacePlanner(chef, depth=2).robot_inert
    # a reward that couples the guess with the move is not separable
    r = g.reward.clone()
    r[1, 0, 2, 0] += 0.5
    coupled = type(g).from_tensors(reward=r, next_state=g.next_state, next_prob=g.next_prob,
                                   terminal=g.terminal, initial=g.initial, prior=g.prior,
                                   gamma=g.gamma)
    assert not BeliefSpacePlanner(coupled, depth=2).robot_inert


def test_depth_two_on_an_observer_game_equals_the_full_recursion_and_the_naive_one():
    """The robot-inert depth-2 recursion against the recursion over every a_R (the same
    planner with the shortcut off) at every live state and random beliefs, and against
    the naive recursion of tests/reference at two (state, belief) pairs."""
    g = observer_game(_maze(), cost=2.0)
    lam, beta = 4.0, 1.5
    fast = BeliefSpacePlanner(g, depth=2, soft_rationality=lam)
    slow = BeliefSpacePlanner(g, depth=2, soft_rationality=lam)
    slow._robot_inert = False
    live = (~g.terminal).nonzero().flatten()
    gen = torch.Generator().manual_seed(1)
    b = torch.rand(len(live), 3, g.num_thetas, generator=gen, dtype=F64)
    b = b / b.sum(-1, keepdim=True)
    a, c = fast.evaluate_grouped(live, b, beta), slow.evaluate_grouped(live, b, beta)
    assert fast.robot_inert
    for x, y in zip(a, c):
        torch.testing.assert_close(x, y, rtol=0, atol=1e-10)
    naive = _naive(g, beta, lam)
    for s, bb in ((0, (0.4, 0.3, 0.2, 0.1)), (3, (0.1, 0.1, 0.1, 0.7))):
        out = fast.evaluate(torch.tensor([s]), torch.tensor([bb], dtype=F64), beta)
        pi = np.array([[[naive.pi_h(2, ah, s, bb, ar, th) for th in range(g.num_thetas)]
                        for ar in range(g.num_actions_r)] for ah in range(g.num_actions_h)])
        np.testing.assert_allclose(out.log_pi_h[0].exp().numpy(), pi, atol=1e-10)


def test_bench_observer_smoke(capsys):
    from _bench import run_benchmark

    assert run_benchmark("bench_observer", "--smoke") == 0
    assert "× depth 1" in capsys.readouterr().out


def _cfg(cost, **extra):
    from pfhdp_torch.config import parse_model

    return parse_model({"name": "obs", "game": {"env": "maze-v0", "layout": LAYOUT,
                                                "theta_tiles": ["a", "b"],
                                                "costly_tile_cost": 3.0},
                        "human": {"depth": 1}, "robot": {"soft_rationality": 4.0},
                        "tracker": {"num_particles": 20, "kappa": 0.0},
                        "observer": {"cost": cost, **extra}})


def test_observer_section_of_a_model_file_and_its_acting_learner():
    """``[observer]`` builds the observer game (round-tripping through to_toml); the
    simulated learner of a literal demonstrator (w = 0) still guesses its most probable
    θ (its own learner_cost), not a tie broken to guess 0."""
    from pfhdp_torch.config import ModelFileError, parse_model
    from pfhdp_torch.simulate import build_agents, simulate

    cfg = _cfg(0.0)
    game = cfg.build_game(dtype=F64)
    assert game.reward_weight(OBSERVER_FEATURE) == 0.0
    assert game.num_actions_r == game.num_thetas == 4
    import tomllib

    again = parse_model(tomllib.loads(cfg.to_toml()))
    assert again.observer == cfg.observer
    ag = build_agents(cfg, beta=2.0, game=game)
    assert ag.robot.game.reward_weight(OBSERVER_FEATURE) == 1.0  # the learner's own price
    assert ag.tracker.robot.game is game  # her model of it: her w
    res = simulate(ag, steps=8, seeds=range(6))
    assert int(res.action_r.max()) > 0
    with pytest.raises(ModelFileError, match=r"\[observer\]: learner_cost must be a number > 0"):
        _cfg(1.0, learner_cost=0.0)
    with pytest.raises(ModelFileError, match=r"\[observer\] unknown key 'costs'"):
        _cfg(1.0, costs=2)


def test_recorded_rewards_are_the_tasks(tmp_path):
    """Simulations on an observer game record what the task pays (r without w · φ_obs),
    so the same trace file reads under any w (its reward check passes at w = 0 and
    w = 5), while a wrong task reward is still caught."""
    from pfhdp_torch.envs.observer import task_reward

    path, game, robot, sim = _observer_traces(tmp_path, drop_action_r=False)
    base = _maze()
    for w in (0.0, 5.0):
        ts = read_traces(path, game.with_reward_weights({OBSERVER_FEATURE: w}))
        for tr in ts:
            want = base.reward[tr.states, tr.actions_h, 0, tr.theta]
            want = want.masked_fill(base.terminal[tr.states], 0.0)
            torch.testing.assert_close(tr.rewards, want)
    torch.testing.assert_close(task_reward(game)[:, :, 3], base.reward[:, :, 0])
    other = make_maze(LAYOUT, theta_tiles=["a", "b"], costly_tile_cost=1.0).to(F64)
    with pytest.raises(TraceFileError, match="reward"):
        read_traces(path, observer_game(other))


def test_bench_teaching_smoke(capsys):
    from _bench import run_benchmark

    assert run_benchmark("bench_teaching", "recovery", "--smoke") == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"literal", "pedagogical", "compare", "found"} <= set(row)
