"""The human's per-state action sets (``CIRLGame.action_mask_h``).

Exact checks: a game whose action 2 is masked in every state equals the game in which
action 2 does not exist (π_H, W, util and Q at depth 0, 1, 2 under both robot models, on
every planner path, against the brute-force naive recursion too); a per-state mask
against the naive recursion with the mask; value iteration maximises over offered
actions; the robot's update, the tracker, the likelihoods (exact packed moves and the
tracker path) and simulation see the same numbers as the game without the action;
trace validation, PettingZoo and mazes (``wall_moves``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration, random_game_arrays

from pfhdp_torch import CIRLGame, TraceFileError, make_maze, value_iteration
from pfhdp_torch.errors import GameValidationError
from pfhdp_torch.inference import Trace, TraceSet, read_traces, write_traces
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import BayesianRobot

F64 = torch.float64
ATOL = 1e-10
LAMBDA_R = 3.0
ROBOT_MODELS = ("soft", "argmax")


def _arrays(seed=3, S=4, AH=3, AR=2, TH=2):
    return random_game_arrays(seed, S, AH, AR, TH, kind="stochastic", terminal=(S - 1,))


def _game(arrays, **kw):
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in arrays.items()}
    args.update(kw)
    return CIRLGame.from_tensors(dtype=F64, **args)


def _pair():
    """(the game with action 2 masked everywhere, the game without action 2, its arrays)."""
    a = _arrays()
    S, AH = a["reward"].shape[:2]
    mask = torch.ones(S, AH, dtype=torch.bool)
    mask[:, 2] = False
    small = dict(a, reward=a["reward"][:, :2], transition=a["transition"][:, :2])
    return _game(a, action_mask_h=mask), _game(small), small


def _beliefs(n, TH, seed=0):
    return torch.as_tensor(np.random.default_rng(seed).dirichlet(np.ones(TH), size=n))


def _planners(masked, small, depth, robot_model):
    kw = dict(depth=depth, robot_model=robot_model, soft_rationality=LAMBDA_R)
    return BeliefSpacePlanner(masked, **kw), BeliefSpacePlanner(small, **kw)


def _close(x, y, what):
    torch.testing.assert_close(x, y, rtol=0, atol=ATOL, msg=what)


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_masked_action_equals_a_game_without_it(depth, robot_model):
    masked, small, arrays = _pair()
    pm, ps = _planners(masked, small, depth, robot_model)
    S, TH, beta = masked.num_states, masked.num_thetas, 1.3
    b = _beliefs(3, TH)
    states = torch.arange(S).repeat_interleave(3)
    bs = b.repeat(S, 1)
    out_m, out_s = pm.evaluate(states, bs, beta), ps.evaluate(states, bs, beta)
    live = ~masked.terminal[states]  # (a terminal state offers every action: Q = 0 there)
    _close(out_m.q[:, :2], out_s.q, "q")
    _close(out_m.log_pi_h[live][:, :2], out_s.log_pi_h[live], "log π_H")
    _close(out_m.w, out_s.w, "W")
    _close(out_m.util, out_s.util, "util")
    assert (out_m.log_pi_h[live][:, 2].exp() == 0).all()  # π_H = 0 exactly
    assert torch.isfinite(out_m.q).all() and torch.isfinite(out_m.log_pi_h).all()
    # and the game without the action against the brute-force naive recursion
    ng = NaiveGame.from_arrays(**arrays)
    naive = NaiveBeliefQ(ng, naive_value_iteration(ng), beta, robot_model=robot_model,
                         soft_rationality=LAMBDA_R)
    for i in live.nonzero().flatten()[::2].tolist():
        s, bb = int(states[i]), tuple(bs[i].tolist())
        for ar in range(ng.AR):
            assert abs(float(out_m.util[i, ar]) - naive.util(depth, s, bb)[ar]) < ATOL
            for ah in range(2):
                for th in range(TH):
                    assert abs(float(out_m.log_pi_h[i, ah, ar, th].exp())
                               - naive.pi_h(depth, ah, s, bb, ar, th)) < ATOL
                    assert abs(float(out_m.q[i, ah, ar, th])
                               - naive.Q(depth, s, bb, ah, ar, th)) < ATOL


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [1, 2])
def test_every_planner_path_respects_the_mask(depth, robot_model):
    """Grouped beliefs (N > 4: the wide and fused paths of an unmasked game), the action
    plan of the tracker, log π_H at one a_R, W at θ_n, a β per group and a β in the
    autograd graph: all equal the game without the action."""
    masked, small, _ = _pair()
    pm, ps = _planners(masked, small, depth, robot_model)
    S, TH = masked.num_states, masked.num_thetas
    states = torch.arange(S)
    bel = _beliefs(S * 6, TH, seed=1).view(S, 6, TH)
    for beta in (0.7, torch.linspace(0.5, 2.0, S, dtype=F64)):
        gm, gs = pm.evaluate_grouped(states, bel, beta), ps.evaluate_grouped(states, bel, beta)
        live = ~masked.terminal
        _close(gm.log_pi_h[live][..., :2, :, :], gs.log_pi_h[live], "grouped log π_H")
        _close(gm.w, gs.w, "grouped W")
        _close(gm.util, gs.util, "grouped util")
        am = pm.evaluate_at_action(states, bel, beta, act_on=0)
        as_ = ps.evaluate_at_action(states, bel, beta, act_on=0)
        assert torch.equal(am.action_r, as_.action_r)
        _close(am.log_pi_h[live][..., :2, :], as_.log_pi_h[live], "action plan log π_H")
        _close(am.util, as_.util, "action plan util")
    a_r = torch.tensor([0, 1, 1, 0])
    live = ~masked.terminal
    _close(pm.log_pi_h_at(states, bel[:, 0], a_r, 1.1)[live][..., :2, :],
           ps.log_pi_h_at(states, bel[:, 0], a_r, 1.1)[live], "log_pi_h_at")
    th = torch.randint(0, TH, (6,), generator=torch.Generator().manual_seed(0))
    _close(pm.w_at_theta(states, bel, 1.1, th), ps.w_at_theta(states, bel, 1.1, th), "W at θ")
    grads = []
    for p in (pm, ps):
        beta = torch.tensor(1.4, dtype=F64, requires_grad=True)
        lp = p.evaluate_grouped(states, bel, beta).log_pi_h[..., :2, :, :]
        (g,) = torch.autograd.grad(lp[~masked.terminal].sum(), beta)
        grads.append(g)
    _close(grads[0], grads[1], "∂/∂β log π_H")


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("depth", [0, 1, 2])
def test_per_state_mask_against_the_naive_recursion(depth, robot_model):
    a = _arrays(seed=5)
    mask = np.array([[True, False, True], [False, True, True], [True, True, False],
                     [False, False, False]])  # the last state is terminal
    game = _game(a, action_mask_h=torch.as_tensor(mask))
    ng = NaiveGame.from_arrays(**a, action_mask_h=mask)
    beta = 0.9
    naive = NaiveBeliefQ(ng, naive_value_iteration(ng), beta, robot_model=robot_model,
                         soft_rationality=LAMBDA_R)
    _close(value_iteration(game), torch.as_tensor(naive_value_iteration(ng)), "Q*")
    planner = BeliefSpacePlanner(game, depth=depth, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    b = _beliefs(2, game.num_thetas, seed=2)
    for s in range(3):
        for bb in b:
            out = planner.evaluate(torch.tensor([s]), bb[None], beta)
            t = tuple(bb.tolist())
            for ar in range(ng.AR):
                assert abs(float(out.util[0, ar]) - naive.util(depth, s, t)[ar]) < ATOL
                for ah in range(3):
                    for th in range(ng.TH):
                        p = float(out.log_pi_h[0, ah, ar, th].exp())
                        assert abs(p - naive.pi_h(depth, ah, s, t, ar, th)) < ATOL
                        if mask[s, ah]:  # (Q of a masked action carries no weight)
                            assert abs(float(out.q[0, ah, ar, th])
                                       - naive.Q(depth, s, t, ah, ar, th)) < ATOL


def test_value_iteration_maximises_over_offered_actions():
    # one state looping to itself: a_H = 1 pays 5, a_H = 0 pays 1; masking 1 leaves V = 1/(1 − γ)
    reward = torch.tensor([[[[1.0]], [[5.0]]]], dtype=F64)
    ns = torch.zeros(1, 2, 1, dtype=torch.long)
    full = CIRLGame.from_tensors(reward=reward, next_state=ns, gamma=0.5)
    masked = CIRLGame.from_tensors(reward=reward, next_state=ns, gamma=0.5,
                                   action_mask_h=torch.tensor([[True, False]]))
    assert value_iteration(full)[0, :, 0, 0].tolist() == pytest.approx([6.0, 10.0], abs=1e-9)
    assert value_iteration(masked)[0, :, 0, 0].tolist() == pytest.approx([2.0, 6.0], abs=1e-9)


def test_mask_validation_and_to():
    a = _arrays()
    with pytest.raises(GameValidationError, match=r"shape \[state, action_h\] = \(4, 3\)"):
        _game(a, action_mask_h=torch.ones(4, 2, dtype=torch.bool))
    bad = torch.ones(4, 3, dtype=torch.bool)
    bad[1] = False
    with pytest.raises(GameValidationError, match="offers no action at non-terminal state 1"):
        _game(a, action_mask_h=bad)
    bad = torch.ones(4, 3, dtype=torch.bool)
    bad[3] = False  # a terminal state may offer nothing
    g = _game(a, action_mask_h=bad)
    f = g.to(torch.float32)
    assert f.action_mask_h.dtype == torch.bool and torch.equal(f.action_mask_h, bad)
    assert g.with_reward_weights is not None and g.offered_h(
        torch.tensor([0, 3]), torch.tensor([0, 0])).tolist() == [True, False]


def _history(game, T, seed):
    """(s, a_R, a_H) with a_H among the first two actions, following the game."""
    rng = np.random.default_rng(seed)
    s, out = 0, []
    for _ in range(T):
        a_r, a_h = int(rng.integers(game.num_actions_r)), int(rng.integers(2))
        out.append((s, a_r, a_h))
        s = game.successors(s, a_h, a_r)[0]
        if game.terminal[s]:
            s = 0
    return out


def test_robot_update_and_tracker_see_the_game_without_the_action():
    from pfhdp_torch.tracker import BeliefTracker

    masked, small, _ = _pair()
    hist = _history(small, 12, seed=4)
    outs = []
    for game in (masked, small):
        robot = BayesianRobot(BeliefSpacePlanner(game, depth=1, soft_rationality=LAMBDA_R),
                              beta_r=1.2)
        b = game.prior[None].clone()
        beliefs = []
        for s, a_r, a_h in hist:
            b = robot.update(b, torch.tensor([s]), torch.tensor([a_r]), torch.tensor([a_h]))
            beliefs.append(b)
        tracker = BeliefTracker(robot, num_particles=16, kappa=None)
        tracker.reset([torch.Generator().manual_seed(k) for k in (1, 2)])
        est = []
        for s, a_r, a_h in hist:
            est.append(tracker.observe(torch.full((2,), s), torch.full((2,), a_r)))
            tracker.record_human_action(torch.full((2,), a_h))
        outs.append((torch.stack(beliefs), torch.stack(est), tracker.log_evidence.clone()))
    for x, y, what in zip(outs[0], outs[1], ("robot belief", "tracker estimate", "evidence")):
        _close(x, y, what)


def _trace_set(game, hist, tid="t"):
    s, a_r, a_h = (torch.tensor(c) for c in zip(*hist))
    return TraceSet([Trace(tid, s, a_r, a_h)], game)


@pytest.mark.parametrize("depth", [0, 1])
def test_likelihoods_see_the_game_without_the_action(depth):
    from pfhdp_torch.inference.exact import ExactLikelihood
    from pfhdp_torch.inference.model import BetaModel, TrackerSettings

    masked, small, _ = _pair()
    hist = _history(small, 10, seed=6)
    tables = []
    for game in (masked, small):
        ts = _trace_set(game, hist)
        planner = BeliefSpacePlanner(game, depth=max(depth, 1), soft_rationality=LAMBDA_R)
        robot = BayesianRobot(planner, beta_r=1.0)
        model = BetaModel(ts, planner, robot,
                          tracker=TrackerSettings(num_particles=8, kappa=None))
        torch.manual_seed(0)
        tracked = model.log_lik_table(1.3)
        tables.append(tracked)
    _close(tables[0], tables[1], "tracker-path log-likelihood table")
    # the exact packed moves on a robot-free masked game: a maze in both readings, the
    # trace walking only offered moves
    lay = ["#####", "#S..#", "#.#G#", "#####"]
    mz, st = make_maze(lay).to(F64), make_maze(lay, wall_moves="stay").to(F64)
    walk = Trace("w", torch.tensor([0, 1, 2]), torch.zeros(3, dtype=torch.long),
                 torch.tensor([1, 1, 3]))
    lm = ExactLikelihood(TraceSet([walk], mz), depth=depth).log_lik_table(2.0)
    if depth == 0:
        q = value_iteration(mz)[:, :, 0, 0]
    else:  # Q¹ = r + γ E[W⁰(s')] of the masked game's planner (checked against naive above)
        q = BeliefSpacePlanner(mz, depth=1).evaluate(torch.arange(mz.num_states),
                                                     mz.prior.expand(mz.num_states, 1),
                                                     2.0).q[:, :, 0, 0]
    ref = 0.0
    for s, a in ((0, 1), (1, 1), (2, 3)):
        offered = mz.action_mask_h[s]
        z = 2.0 * q[s][offered]
        ref += float(2.0 * q[s, a] - torch.logsumexp(z, 0))
    assert float(lm[0, 0]) == pytest.approx(ref, abs=1e-10)
    ls = ExactLikelihood(TraceSet([walk], st), depth=depth).log_lik_table(2.0)
    assert float(ls[0, 0]) < ref - 0.1  # bumping moves take probability without a mask


def test_trace_validation_names_trace_step_state_and_action(tmp_path):
    g = make_maze(["#####", "#S.G#", "#####"])
    bad = Trace("walker", torch.tensor([0, 1]), torch.zeros(2, dtype=torch.long),
                torch.tensor([1, 2]))
    with pytest.raises(ValueError, match=r"trace 'walker', step 1: action_h = 2 \('up'\) is "
                                         r"not offered at state 1"):
        TraceSet([bad], g)
    path = write_traces(tmp_path / "t.jsonl", [bad])
    with pytest.raises(TraceFileError, match=r"t\.jsonl:3: action_h: trace 'walker', step 1: "
                                             r"action_h = 2 \('up'\) is not offered at state 1"):
        read_traces(path, g)
    assert read_traces(path, make_maze(["#####", "#S.G#", "#####"], wall_moves="stay")
                       ).num_moves == 2


def test_maze_wall_moves():
    lay = ["#####", "#S..#", "#.#G#", "#####"]
    g = make_maze(lay, allow_stay=True)
    so = g.meta["state_of"]
    left, right, up, down, stay = range(5)
    assert g.action_mask_h[so[1, 1]].tolist() == [False, True, False, True, True]
    assert g.action_mask_h[so[1, 3]].tolist() == [True, False, False, True, True]
    assert g.action_mask_h[so[2, 3]].all()  # the goal: every action (nothing happens)
    old = make_maze(lay, allow_stay=True, wall_moves="stay")
    assert old.action_mask_h is None
    assert torch.equal(old.next_state, g.next_state) and torch.equal(old.reward, g.reward)
    assert g.meta["params"]["wall_moves"] == "mask"
    with pytest.raises(ValueError, match="wall_moves must be 'mask' or 'stay'"):
        make_maze(lay, wall_moves="bump")


def test_simulated_walks_and_interactions_never_take_a_masked_action():
    from pfhdp_torch.envs.maze import boltzmann_walks
    from pfhdp_torch.human import BoltzmannHuman
    from pfhdp_torch.interaction import run_interaction
    from pfhdp_torch.tracker import BeliefTracker

    g = make_maze(["#######", "#S...##", "#.#.#G#", "#.....#", "#######"])
    walks = boltzmann_walks(g, 0.05, num_walks=40, max_steps=30,
                            generator=torch.Generator().manual_seed(0))
    for w in walks:
        assert g.action_mask_h[w.states, w.actions_h].all()
    # a game whose masked action would be the human's best: an interaction never plays it
    masked, _, _ = _pair()
    reward = masked.reward.clone()
    reward[:, 2] += 10.0
    game = CIRLGame.from_tensors(reward=reward, next_state=masked.next_state,
                                 next_prob=masked.next_prob, terminal=masked.terminal,
                                 gamma=masked.gamma, action_mask_h=masked.action_mask_h)
    planner = BeliefSpacePlanner(game, depth=1, soft_rationality=LAMBDA_R)
    robot = BayesianRobot(planner, beta_r=1.0)
    human = BoltzmannHuman(planner, beta=2.0)
    res = run_interaction(human=human, robot=robot,
                          tracker=BeliefTracker(robot, num_particles=8, kappa=None),
                          steps=15, seeds=[0, 1, 2])
    assert res.action_h.numel() and (res.action_h != 2).all()


def test_pettingzoo_action_mask_and_refusal():
    from pfhdp_torch.envs import CIRLParallelEnv

    g = make_maze(["#####", "#S.G#", "#####"])
    env = CIRLParallelEnv(g, max_steps=5)
    _, infos = env.reset(seed=0)
    assert infos["human"]["action_mask"].tolist() == [0, 1, 0, 0]
    assert infos["robot"]["action_mask"].tolist() == [1]
    assert infos["human"]["action_mask"].dtype == np.int8
    with pytest.raises(ValueError, match=r"human's action 0 is not offered at state 0.*"
                                         r"offered: \[1\]"):
        env.step({"human": 0, "robot": 0})
    _, _, _, _, infos = env.step({"human": 1, "robot": 0})
    assert infos["human"]["action_mask"].tolist() == [1, 1, 0, 0]
    _, infos = CIRLParallelEnv(make_maze(["#####", "#S.G#", "#####"], wall_moves="stay")
                               ).reset(seed=0)
    assert "action_mask" not in infos["human"]


def test_rational_human_model_ignores_masked_actions():
    """The robot's "rational" human model (uniform over the best actions) takes its argmax
    among the offered ones: a masked action with the highest Q is not 'optimal'."""
    masked, small, _ = _pair()
    reward = masked.reward.clone()
    reward[:, 2] += 10.0  # the masked action would be everyone's best
    game = CIRLGame.from_tensors(reward=reward, next_state=masked.next_state,
                                 next_prob=masked.next_prob, terminal=masked.terminal,
                                 gamma=masked.gamma, action_mask_h=masked.action_mask_h)
    plans = []
    for g in (game, small):
        robot = BayesianRobot(BeliefSpacePlanner(g, depth=0), human_model="rational")
        s = torch.arange(3)
        plan = robot.plan(s, g.prior.expand(3, -1))
        plans.append(robot.human_log_lik(plan, torch.zeros(3, dtype=torch.long)))
    assert (plans[0][:, 2] == -torch.inf).all()
    torch.testing.assert_close(plans[0][:, :2], plans[1])


def test_tensor_model_file_action_mask(tmp_path):
    from pfhdp_torch import load_model
    from pfhdp_torch.errors import ModelFileError

    text = ('[game]\nenv = "tensors"\nreward = [[[[0.0]], [[1.0]]], [[[0.0]], [[0.0]]]]\n'
            'next_state = [[[1], [0]], [[1], [1]]]\nterminal = [false, true]\ngamma = 1.0\n'
            'action_mask_h = [[true, false], [true, true]]\n')
    p = tmp_path / "m.toml"
    p.write_text(text)
    g = load_model(p).build_game()
    assert g.action_mask_h.tolist() == [[True, False], [True, True]]
    assert float(value_iteration(g)[0].max()) == 1.0  # Q of the masked action
    assert float(BeliefSpacePlanner(g, depth=0).evaluate(
        torch.tensor([0]), g.prior[None], 1.0).log_pi_h[0, 1].exp()) == 0.0
    p.write_text(text.replace("[true, false], [true, true]", "[false, false], [true, true]"))
    with pytest.raises(ModelFileError, match="offers no action at non-terminal state 0"):
        load_model(p).build_game()
    p.write_text(text.replace("[true, false]", "[true, 2]"))
    with pytest.raises(ModelFileError, match=r"action_mask_h must hold true/false"):
        load_model(p).build_game()


@pytest.mark.parametrize("depth", [0, 1])
def test_all_optimal_compares_with_offered_actions_only(depth):
    """A masked action with the highest Q does not make the offered best action
    'suboptimal' in the exact path's all-optimal check."""
    from pfhdp_torch.inference.exact import ExactLikelihood

    reward = torch.tensor([[[[0.0]], [[-1.0]], [[5.0]]], [[[0.0]], [[0.0]], [[0.0]]]],
                          dtype=F64)  # state 0: a_H = 2 pays most but is not offered
    ns = torch.tensor([[[1], [1], [1]], [[1], [1], [1]]])
    mask = torch.tensor([[True, True, False], [True, True, True]])
    game = CIRLGame.from_tensors(reward=reward, next_state=ns, terminal=torch.tensor(
        [False, True]), gamma=1.0, action_mask_h=mask)
    tr = Trace("t", torch.tensor([0]), torch.zeros(1, dtype=torch.long), torch.tensor([0]))
    assert ExactLikelihood(TraceSet([tr], game), depth=depth).all_optimal(1.0) == (True, 1.0)
