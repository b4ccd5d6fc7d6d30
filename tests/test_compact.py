"""The compact depth-1 path (pfhdp_torch/planning/compact.py): the fused evaluation over
the distinct outcomes of each state's joint actions, checked against the naive recursion
on games with interchangeable actions, where the merging actually happens."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from reference.naive import NaiveGame, random_game_arrays
from test_planning import ATOL, LAMBDA_R, _cirl, _naive_for, _naive_tables, _random_beliefs

from pfhdp_torch import load_model
from pfhdp_torch.planning import BeliefSpacePlanner, compact
from pfhdp_torch.planning.compact import _classes

ROBOT_MODELS = ("soft", "argmax")


def _duplicated(arrays: dict) -> dict:
    """The game with a copy of human action 0 appended (as action AH) and a copy of robot
    action 1 appended (as action AR): both copies are exact duplicates, so the compact
    tables merge them (one a' class of 2 at every successor, two a_H per class)."""
    out = dict(arrays)
    for key in ("reward", "next_state", "transition"):
        if key not in arrays:
            continue
        x = arrays[key]
        x = np.concatenate([x, x[:, :1]], axis=1)
        out[key] = np.concatenate([x, x[:, :, 1:2]], axis=2)
    return out


GAMES = {
    "deterministic": dict(seed=20, S=4, AH=2, AR=2, TH=3, kind="deterministic"),
    "stochastic": dict(seed=21, S=3, AH=2, AR=2, TH=3, kind="stochastic"),
    "terminal": dict(seed=22, S=4, AH=2, AR=3, TH=2, kind="deterministic", terminal=(1,)),
    "ties": dict(seed=23, S=3, AH=2, AR=3, TH=2, kind="deterministic"),
}


def _with_ties(arrays: dict) -> dict:
    """Robot actions 1 and 2 the same (and the best) at the last θ, different elsewhere: at
    the vertex belief on that θ the argmax robot model ties between two *different* a'
    classes, and the lower index must win (the classes keep their first members' order)."""
    out = dict(arrays)
    r = arrays["reward"].copy()
    r[:, :, 1, -1] = r[:, :, 2, -1] = r[:, :, 1, -1] + 3.0
    ns = arrays["next_state"].copy()
    ns[:, :, 2] = ns[:, :, 1]
    out.update(reward=r, next_state=ns)
    return out


def _pair(name: str):
    spec = dict(GAMES[name])
    seed, S, AH, AR, TH = (spec.pop(k) for k in ("seed", "S", "AH", "AR", "TH"))
    arrays = random_game_arrays(seed, S, AH, AR, TH, **spec)
    # the duplicate of robot action 1 comes last, so its class's last member is the
    # highest index: ordering the classes by anything but their first members shows
    arrays = _duplicated(_with_ties(arrays) if name == "ties" else arrays)
    return _cirl(arrays), NaiveGame.from_arrays(**arrays)


@pytest.fixture(autouse=True)
def _compact_at_any_size(monkeypatch):
    """The compact path from one belief on (the library takes it from 512 per evaluation)."""
    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT_MIN_BELIEFS", 0)


def _spy(monkeypatch) -> list:
    """Record the groups that each compact_loop call evaluates."""
    seen = []
    loop = compact.compact_loop

    def spy(planner, tab, state, belief, beta, budget, states, groups, **kw):
        seen.append(groups.copy())
        return loop(planner, tab, state, belief, beta, budget, states, groups, **kw)

    monkeypatch.setattr("pfhdp_torch.planning.belief_q.compact_loop", spy)
    return seen


def test_classes_number_equal_rows_by_first_member():
    keys = torch.tensor([[[1.0, 2.0], [0.5, 0.0], [1.0, 2.0], [0.5, 0.0], [3.0, 3.0]],
                         [[7.0, 7.0], [7.0, 7.0], [7.0, 7.0], [7.0, 7.0], [7.0, 7.0]]])
    local, count = _classes(keys)
    assert local.tolist() == [[0, 1, 0, 1, 2], [0, 0, 0, 0, 0]]
    assert count.tolist() == [3, 1]


def test_classes_keep_rows_apart_that_differ_below_float32_precision():
    # π̃ columns and rewards of float64 games are compared exactly: two rows 1e-12 apart
    # are two classes (keys rounded to float32 would merge them)
    keys = torch.tensor([[[0.1, 2.0], [0.1 + 1e-12, 2.0], [0.1, 2.0]]], dtype=torch.float64)
    local, count = _classes(keys)
    assert local.tolist() == [[0, 1, 0]] and count.tolist() == [2]


@pytest.mark.parametrize("beta", [1.0, 1.3])
@pytest.mark.parametrize("budget", [None, 1])
@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("name", list(GAMES))
def test_compact_path_matches_naive_on_games_with_duplicate_actions(name, robot_model, budget,
                                                                    beta, monkeypatch):
    # Every state on the compact path (COMPACT_FRACTION above any ratio): util and log π_H
    # at one a_R per group (given, or the argmax at one belief), and the full tables, against
    # the naive recursion; in one chunk and one group per chunk (budget 1).
    game, ngame = _pair(name)
    monkeypatch.setattr(compact, "COMPACT_FRACTION", 10.0)
    seen = _spy(monkeypatch)
    planner = BeliefSpacePlanner(game, depth=1, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    if budget is not None:
        planner._FUSED_CHUNK = budget
    rng = np.random.default_rng(7)
    G, N, TH = game.num_states, 12, game.num_thetas
    AH, AR = game.num_actions_h, game.num_actions_r
    # every state twice, in a shuffled order (the loop sorts the groups by size)
    state = torch.as_tensor(rng.permutation(np.repeat(np.arange(G), 2)))
    belief = torch.as_tensor(np.stack([_random_beliefs(rng, N, TH) for _ in range(2 * G)]))
    naive = _naive_for(planner, ngame, beta)
    refs = [[_naive_tables(naive, 1, int(state[g]), tuple(belief[g, n].tolist()))
             for n in range(N)] for g in range(2 * G)]
    tab = planner._compact_tables(planner._leaf_entry(beta), beta)
    given = torch.as_tensor(rng.integers(0, AR, 2 * G))
    for action_r, act_on in ((given, None), (None, N - 1), (None, 2)):
        out = planner.evaluate_at_action(state, belief, beta, action_r, act_on=act_on)
        for g in range(2 * G):
            a = (int(given[g]) if act_on is None
                 else int(np.argmax(refs[g][act_on]["util"])))
            assert int(out.action_r[g]) == a
            for n in range(N):
                np.testing.assert_allclose(out.util[g, n].numpy(), refs[g][n]["util"],
                                           rtol=0, atol=ATOL)
                np.testing.assert_allclose(out.log_pi_h[g, n].numpy(),
                                           refs[g][n]["log_pi_h"][:, a], rtol=0, atol=ATOL)
    full = planner.evaluate_grouped(state, belief, beta)
    for g in range(2 * G):
        for n in range(N):
            for field in ("q", "log_pi_h", "w", "util"):
                np.testing.assert_allclose(getattr(full, field)[g, n].numpy(),
                                           refs[g][n][field], rtol=0, atol=ATOL,
                                           err_msg=f"{field} g={g} n={n}")
    # the compact path ran on every group, and it merged the duplicated actions
    assert len(seen) == 4 and all(sorted(s.tolist()) == list(range(2 * G)) for s in seen)
    U, A, P = tab.sizes.T
    K = game.next_state.shape[-1]
    assert (A < AR).all() and (U < AH * AR * K).all() and (P < AH * AR).all()


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
def test_compact_and_fused_groups_share_one_evaluation(robot_model, monkeypatch):
    # ChefWorld 4×3: its states compress by different amounts, so one evaluation sends some
    # groups to the compact path and the others to the fused one; every row must hold its
    # own group's numbers (the same as with the compact path switched off).
    game = load_model("chefworld-4x3").build_game(dtype=torch.float64)
    planner = BeliefSpacePlanner(game, depth=1, robot_model=robot_model)
    seen = _spy(monkeypatch)
    rng = np.random.default_rng(3)
    G, N = 40, 9
    state = torch.as_tensor(rng.integers(0, game.num_states, G))
    belief = torch.as_tensor(rng.dirichlet(np.ones(game.num_thetas), size=(G, N)))
    got = planner.evaluate_at_action(state, belief, 1.0, act_on=0)
    full = planner.evaluate_grouped(state, belief, 2.0)
    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT", False)
    ref = planner.evaluate_at_action(state, belief, 1.0, act_on=0)
    ref_full = planner.evaluate_grouped(state, belief, 2.0)
    assert 0 < seen[0].size < G and 0 < seen[1].size < G
    assert torch.equal(got.action_r, ref.action_r)
    torch.testing.assert_close(got.util, ref.util, rtol=0, atol=1e-12)
    torch.testing.assert_close(got.log_pi_h, ref.log_pi_h, rtol=0, atol=1e-12)
    for field in ("q", "log_pi_h", "w", "util"):
        torch.testing.assert_close(getattr(full, field), getattr(ref_full, field), rtol=0,
                                   atol=1e-12)


def test_small_evaluations_stay_on_the_fused_path(monkeypatch):
    # below _COMPACT_MIN_BELIEFS beliefs per evaluation (one episode) the compact chunk's
    # extra operations do not pay: the fused path runs alone
    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT_MIN_BELIEFS", 512)
    game = load_model("chefworld-4x3").build_game()
    planner = BeliefSpacePlanner(game, depth=1)
    seen = _spy(monkeypatch)
    belief = torch.full((6, 101, game.num_thetas), 1.0 / game.num_thetas)  # 606 beliefs
    planner.evaluate_at_action(torch.zeros(6, dtype=torch.long) + 40, belief, 1.0, act_on=0)
    assert seen and seen[0].size == 6
    planner.evaluate_at_action(torch.tensor([40]), belief[:1], 1.0, act_on=0)
    assert len(seen) == 1


def test_games_with_few_compressible_states_keep_the_fused_path(monkeypatch):
    # GridWorld 5 × 5: about a sixth of its states compress (corners, walls), too few to pay
    # for the tables' upkeep at the default share; ChefWorld 4 × 3 (about 70 %) takes them
    grid = BeliefSpacePlanner(load_model("gridworld-5x5-f3").build_game(), depth=1)
    chef = BeliefSpacePlanner(load_model("chefworld-4x3").build_game(), depth=1)
    assert grid._compact_tables(grid._leaf_entry(1.0), 1.0) is None
    assert chef._compact_tables(chef._leaf_entry(1.0), 1.0) is not None
    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT_MIN_SHARE", 0.1)
    assert grid._compact_tables(grid._leaf_entry(2.0), 2.0) is not None


def test_compact_tables_step_aside_when_the_fixed_shift_could_underflow():
    # exp(β (Q¹ − h)) needs β (max Q¹ − min Q¹) below the dtype's SHIFT_RANGE; beyond it
    # the planner keeps the per-column max of the fused path
    game = load_model("chefworld-4x3").build_game()
    planner = BeliefSpacePlanner(game, depth=1)
    assert planner._compact_tables(planner._leaf_entry(1.0), 1.0) is not None
    assert planner._compact_tables(planner._leaf_entry(1e3), 1e3) is None


@pytest.fixture
def one_thread():
    """torch on one thread for the test (the float64 GridWorld reference takes 0.6 s on one
    thread, and 20 s and more on two threads of a busy two-core machine)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_shift_guard_is_the_widest_state_not_the_narrowest(one_thread):
    # GridWorld 5 × 5 in float32: β (h − lower bound) spans 0.70 β … 9.2 β over the states,
    # so for 6.5 < β < 86 some states but not all are within SHIFT_RANGE (60). At β = 50 a
    # guard on the narrowest state would shift the softmax everywhere, and at the widest
    # states exp(β (Q¹ − h)) underflows: measured 370 non-finite log π_H of 200 000 and
    # errors up to 0.64 nats. The guard must fall back to the max per column; the float32
    # run then agrees with float64 (measured max error 0.027 at log π_H down to −301, the
    # rounding of float32 Q¹ times β = 50).
    beta = 50.0
    g64 = load_model("gridworld-5x5-f3").build_game(torch.float64)
    g32 = g64.to(dtype=torch.float32)
    planner = BeliefSpacePlanner(g32, depth=1)
    assert planner._q1_shift(planner._leaf_entry(beta), beta) is None
    assert planner._q1_shift(planner._leaf_entry(5.0), 5.0) is not None  # not vacuous
    rng = np.random.default_rng(0)
    state = torch.arange(g64.num_states)
    belief = torch.as_tensor(rng.dirichlet(np.ones(g64.num_thetas), size=(len(state), 5)))
    with torch.no_grad():
        got = planner.evaluate_at_action(state, belief.float(), beta, act_on=0)
        ref = BeliefSpacePlanner(g64, depth=1).evaluate_at_action(state, belief, beta,
                                                                  action_r=got.action_r)
    assert torch.isfinite(got.log_pi_h).all()
    assert float((got.log_pi_h.double() - ref.log_pi_h).abs().max()) < 0.05


@pytest.mark.parametrize("robot_model", ROBOT_MODELS)
@pytest.mark.parametrize("name", ["stochastic", "terminal"])
def test_q1_shift_bounds_q1_from_above_at_every_belief(name, robot_model):
    # Eq. 1 runs shifted by h instead of a max per column: h must bound Q¹ from above, per
    # (s, a_R, θ) column (fused path) and per (s, θ) (compact path), at any belief
    game, _ = _pair(name)
    planner = BeliefSpacePlanner(game, depth=1, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    h_col, h_state = planner._q1_shift(planner._leaf_entry(1.3), 1.3)
    rng = np.random.default_rng(11)
    G, N = game.num_states, 200
    belief = torch.as_tensor(np.stack([_random_beliefs(rng, N, game.num_thetas)
                                       for _ in range(G)]))
    with torch.no_grad():
        q = planner.evaluate_grouped(torch.arange(G), belief, 1.3).q  # [G, N, AH, AR, Θ]
    q_max = q.amax(dim=(1, 2))  # [G, AR, Θ]
    assert (q_max <= h_col + 1e-12).all() and (q_max.amax(1) <= h_state + 1e-12).all()
    # and it is the bound of the recursion's own terms: at a vertex belief the soft robot
    # puts almost all its mass on one a', so Q¹ nearly reaches r + γ max W⁰ somewhere
    assert (h_col - q_max).min() < 0.5


def test_shifted_softmax_stays_finite_where_beta_q_would_overflow_float32(monkeypatch):
    # rewards offset by 40: Q¹ ≈ 400, β Q¹ ≈ 120 > log(float32 max) ≈ 88.7, while the spread
    # β (h − lower bound) stays small; the shifted Eq. 1 of either path (compact, fused) is
    # finite and gives the numbers of the max-per-column softmax (SHIFT_RANGE 0: no shift)
    arrays = _duplicated(random_game_arrays(24, 3, 2, 2, 3))
    arrays["reward"] = arrays["reward"] + 40.0
    game = _cirl(arrays).to(dtype=torch.float32)
    rng = np.random.default_rng(5)
    state = torch.arange(game.num_states).repeat(3)
    belief = torch.as_tensor(rng.dirichlet(np.ones(game.num_thetas), size=(len(state), 9)),
                             dtype=torch.float32)
    monkeypatch.setattr(compact, "COMPACT_FRACTION", 10.0)
    got = {}
    for flag in (True, False):
        planner = BeliefSpacePlanner(game, depth=1)
        planner._COMPACT = flag
        assert planner._q1_shift(planner._leaf_entry(0.3), 0.3) is not None
        got[flag] = planner.evaluate_at_action(state, belief, 0.3, act_on=0)
    monkeypatch.setitem(compact.SHIFT_RANGE, torch.float32, 0.0)
    planner = BeliefSpacePlanner(game, depth=1)
    assert planner._q1_shift(planner._leaf_entry(0.3), 0.3) is None
    ref = planner.evaluate_at_action(state, belief, 0.3, act_on=0)
    for out in got.values():
        assert torch.isfinite(out.util).all() and torch.isfinite(out.log_pi_h).all()
        torch.testing.assert_close(out.util, ref.util, rtol=1e-6, atol=0)
        torch.testing.assert_close(out.log_pi_h, ref.log_pi_h, rtol=0, atol=2e-5)
