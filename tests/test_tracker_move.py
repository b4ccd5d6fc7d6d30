"""The tracker's resample-move rejuvenation (docs/model.md §2.5, :class:`ResampleMove`).

Exact checks on a tiny game (3 states, |A_H| = 3, |A_R| = 2, |Θ| = 3, depth 1, float64):

* with a finite prior over b_R⁽⁰⁾ (atoms) the human's posterior over the robot's belief is
  a finite mixture, enumerated by the naive reference of ``tests/reference/naive.py``; the
  tracker *with the move* must converge to it as N_b grows, at β_R = 1 and β_R ≠ 1;
* invariance: the move alone, run on exact posterior samples of b_R⁽⁰⁾ under a
  Dirichlet prior (drawn by rejection from the prior), must leave their law unchanged —
  two-sample Kolmogorov–Smirnov tests against an independent exact sample. The same
  tests run on deliberately broken moves (no accept/reject, no prior term, no Jacobian)
  and must reject them.

Statistical tests use fixed seeds (deterministic); bounds and measured values are stated.
"""

from __future__ import annotations

import math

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

import pfhdp_torch.tracker as tracker_mod
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import BayesianRobot
from pfhdp_torch.tracker import BeliefTracker, ResampleMove, alr, alr_inv

F64 = torch.float64
GAME_SEED, S, AH, AR, TH = 5, 3, 3, 2, 3
DEPTH, LAMBDA_R = 1, 3.0


def _arrays():
    return random_game_arrays(GAME_SEED, S, AH, AR, TH, kind="deterministic")


def _game(dtype=F64) -> CIRLGame:
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in _arrays().items()}
    return CIRLGame.from_tensors(dtype=dtype, **args)


def _robot(game, beta_r) -> BayesianRobot:
    # the default reading: the soft robot (λ_R) also inside the planning, as the reference
    return BayesianRobot(BeliefSpacePlanner(game, depth=DEPTH), beta_r=beta_r,
                         soft_rationality=LAMBDA_R, robot_model="soft")


def _naive(beta_r) -> NaiveBeliefQ:
    ngame = NaiveGame.from_arrays(**_arrays())
    return NaiveBeliefQ(ngame, naive_value_iteration(ngame), beta_r, robot_model="soft",
                        soft_rationality=LAMBDA_R)


def _history(seed, steps):
    rng = np.random.default_rng(seed)
    arrays, s, out = _arrays(), 0, []
    for _ in range(steps):
        a_r, a_h = int(rng.integers(AR)), int(rng.integers(AH))
        out.append((s, a_r, a_h))
        s = int(arrays["next_state"][s, a_h, a_r])
    return out


def _run(tracker, seeds, history, **reset_kw):
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    E = len(seeds)
    tracker.reset(gens, **reset_kw)
    est = []
    for s, a_r, a_h in history:
        est.append(tracker.observe(torch.full((E,), s), torch.full((E,), a_r)))
        tracker.record_human_action(torch.full((E,), a_h))
    return torch.stack(est)  # [time, batch, theta]


# ============================================== tracker with moves vs enumeration
@pytest.mark.parametrize("beta_r", [1.0, pytest.param(0.4, marks=pytest.mark.slow), 3.0])
def test_tracker_with_move_converges_to_exact_enumeration(beta_r):
    """Atom prior, no jitter, moves after every second step (independence proposals from
    the prior): the estimate must converge to the exact mixture posterior (naive
    enumeration at the same β_R). Mean absolute error over 20 seeds × 8 steps × 3 θ;
    Monte-Carlo error ∝ N_b^{-1/2}. Measured (β_R = 1, 0.4, 3): N_b = 10: 0.035, 0.057,
    0.025; 100: 0.011, 0.018, 0.0083; 1000: 0.0036, 0.0054, 0.0025 (without the move:
    0.062 / 0.013 / 0.0042, 0.093 / 0.026 / 0.0075, 0.029 / 0.010 / 0.0030); acceptance
    0.32–0.69."""
    naive = _naive(beta_r)
    rng = np.random.default_rng(1)
    atoms, probs = rng.dirichlet(np.ones(TH), size=5), rng.dirichlet(2 * np.ones(5))
    history = _history(0, 8)
    exact = torch.tensor(exact_tracker_posterior(naive.robot_model(DEPTH), atoms, probs,
                                                 history, soft_rationality=LAMBDA_R), dtype=F64)
    prior_mean = torch.as_tensor(probs @ atoms)
    assert (exact - prior_mean).abs().max() > 0.1  # the reference is informative
    robot = _robot(_game(), beta_r)
    mae, acc = {}, {}
    for n in (10, 100, 1000):
        tr = BeliefTracker(robot, num_particles=n, kappa=None,
                           move=ResampleMove(every=2, growth=1.0))
        est = _run(tr, range(20), history, atoms=(torch.as_tensor(atoms), torch.as_tensor(probs)))
        mae[n] = float((est - exact[:, None, :]).abs().mean())
        acc[n] = float(tr.acceptance.mean())
    assert mae[1000] < 0.015, mae
    assert mae[10] > mae[100] > mae[1000], mae
    assert mae[1000] < mae[10] / 4, mae
    assert all(a > 0.05 for a in acc.values()), acc  # the move really moves particles


def test_replay_matches_naive_reference_at_beta_r_not_one():
    # The move's replay of the deterministic model (the robot's update and the soft robot
    # likelihood) against the pure-Python reference, for random anchor beliefs.
    beta_r = 2.0
    fn = _naive(beta_r).robot_model(DEPTH)
    history = _history(3, 5)
    rng = np.random.default_rng(7)
    b0 = rng.dirichlet(np.ones(TH), size=6)
    tr = BeliefTracker(_robot(_game(), beta_r), num_particles=6, kappa=None)
    st, ar, ah = (torch.tensor([[h[k] for h in history]]) for k in range(3))
    b_last, _, log_lik = tr.model.replay(torch.as_tensor(b0)[:, None, :], st, ar, ah[:, :-1])
    for i in range(6):
        b, ll = tuple(b0[i]), 0.0
        for t, (s, a_r, a_h) in enumerate(history):
            util, upd = fn(s, b)
            z = [LAMBDA_R * u for u in util]
            m = max(z)
            ll += z[a_r] - m - math.log(sum(math.exp(x - m) for x in z))
            if t < len(history) - 1:
                b = upd(a_r, a_h)
        assert abs(float(log_lik[i, 0]) - ll) < 1e-6
        torch.testing.assert_close(b_last[i, 0], torch.tensor(b, dtype=F64), rtol=0, atol=1e-6)


# ============================================================= invariance of the move
BETA_R_INV, HIST_STEPS = 2.0, 5
GUESS, CONC = (0.5, 0.3, 0.2), 6.0


def _ks_pvalue(x: np.ndarray, y: np.ndarray) -> float:
    """Two-sample Kolmogorov–Smirnov test: asymptotic p-value of D = sup |F_x − F_y|."""
    x, y = np.sort(x), np.sort(y)
    grid = np.concatenate([x, y])
    d = np.abs(np.searchsorted(x, grid, side="right") / len(x)
               - np.searchsorted(y, grid, side="right") / len(y)).max()
    ne = len(x) * len(y) / (len(x) + len(y))
    lam = (math.sqrt(ne) + 0.12 + 0.11 / math.sqrt(ne)) * d
    p = 2 * sum((-1) ** (k - 1) * math.exp(-2 * k * k * lam * lam) for k in range(1, 101))
    return float(min(max(p, 0.0), 1.0))


def test_ks_pvalue_is_calibrated():
    # under H0 the p-value is ≈ uniform: about 5 % of 400 tests fall below 0.05
    rng = np.random.default_rng(0)
    ps = [_ks_pvalue(rng.normal(size=300), rng.normal(size=400)) for _ in range(400)]
    assert 0.02 < np.mean(np.array(ps) < 0.05) < 0.09
    assert _ks_pvalue(rng.normal(size=500), rng.normal(0.3, 1, size=500)) < 1e-4


@pytest.fixture(scope="module")
def invariance_case():
    """Exact posterior samples of b_R⁽⁰⁾ given a 5-step history, prior Dirichlet(α), by
    rejection from the prior with acceptance probability L(b0) ≤ 1."""
    robot = _robot(_game(), BETA_R_INV)
    tr = BeliefTracker(robot, num_particles=8, kappa=None, prior_concentration=CONC)
    alpha = CONC * torch.tensor(GUESS, dtype=F64) + tr.model.jitter_floor
    history = _history(11, HIST_STEPS)
    st, ar, ah = (torch.tensor([[h[k] for h in history]]) for k in range(3))
    rng = np.random.default_rng(2024)

    def exact_samples(m):
        cand = torch.as_tensor(rng.dirichlet(alpha.numpy(), size=m))[:, None, :]
        _, _, log_lik = tr.model.replay(cand, st, ar, ah[:, :-1])
        keep = torch.as_tensor(np.log(rng.uniform(size=m))) < log_lik[:, 0]
        return cand[keep, 0]

    return {"robot": robot, "alpha": alpha, "history": history,
            "start": exact_samples(120_000), "reference": exact_samples(120_000)}


def _moved(case, *, steps=5, seed=0):
    """Put exact samples into a tracker's filter (state after the weighing of the last step)
    and run its move ``steps`` times; return the moved anchor beliefs and their log L."""
    start = case["start"]
    n = start.shape[0]
    tr = BeliefTracker(case["robot"], num_particles=n, kappa=None, prior_concentration=CONC,
                       move=ResampleMove(every=HIST_STEPS, growth=1.0, steps=steps))
    tr.reset([torch.Generator().manual_seed(seed)],
             initial_guess=torch.tensor([GUESS], dtype=F64))
    f = tr.filter
    st, ar, ah = (torch.tensor([[h[k] for h in case["history"]]]) for k in range(3))
    b0 = start[:, None, :]
    b_t, hl, log_lik = tr.model.replay(b0, st, ar, ah[:, :-1])
    for key, value in (("b_anchor", b0), ("b_R", b_t), ("human_log_lik", hl),
                       ("log_lik", log_lik)):
        dict.__setitem__(f.state, key, value)
    f._hist_s, f._hist_ar = list(st.T), list(ar.T)
    f._hist_ah = list(ah[:, :-1].T)
    f.num_steps = HIST_STEPS
    f._move()
    return f.state["b_anchor"][:, 0], f.state["log_lik"][:, 0], float(f.last_accept[0])


def _ks_all(case, moved, log_lik):
    ref = case["reference"]
    st, ar, ah = (torch.tensor([[h[k] for h in case["history"]]]) for k in range(3))
    _, _, ref_ll = BeliefTracker(case["robot"], num_particles=1, kappa=None).model.replay(
        ref[:, None, :], st, ar, ah[:, :-1])
    return [_ks_pvalue(moved[:, 0].numpy(), ref[:, 0].numpy()),
            _ks_pvalue(moved[:, 1].numpy(), ref[:, 1].numpy()),
            _ks_pvalue(log_lik.numpy(), ref_ll[:, 0].numpy())]


def test_invariance_case_is_informative(invariance_case):
    # thousands of exact samples, and a posterior that differs from the prior (the
    # likelihood matters), so that dropping terms of the acceptance ratio shows
    start, alpha = invariance_case["start"], invariance_case["alpha"]
    assert start.shape[0] > 3000
    prior_mean = alpha / alpha.sum()
    assert (start.mean(0) - prior_mean).abs().max() > 0.03


def test_move_leaves_the_exact_posterior_invariant(invariance_case):
    """KS p-values of b0(θ₀), b0(θ₁) and log L after 5 MH iterations against an independent
    exact sample (5447 and 5429 samples); Bonferroni over 3 tests at level 10⁻³.
    Measured p-values 0.62, 0.12, 0.26 (move seeds 1–4: min 0.21), acceptance 0.33."""
    moved, log_lik, acc = _moved(invariance_case)
    assert acc > 0.2  # the particles really moved
    assert (moved - invariance_case["start"]).abs().sum(-1).gt(1e-9).float().mean() > 0.8
    ps = _ks_all(invariance_case, moved, log_lik)
    assert min(ps) > 1e-3 / 3, ps


def _accept_always(generators, n, dtype):
    return torch.full((n, len(generators)), -torch.inf, dtype=dtype)


def _no_jacobian(b, concentration):  # Σ (α − 1) log b: the Dirichlet density in b, not y
    return ((concentration - 1) * b.clamp_min(1e-300).log()).sum(-1)


@pytest.mark.parametrize("mutation", ["accept-always", "no-prior", "no-jacobian"])
def test_invariance_test_rejects_a_broken_move(invariance_case, monkeypatch, mutation):
    """The invariance test must catch a broken move: no MH correction (every proposal
    accepted), the prior term dropped, or the alr Jacobian dropped. Measured min p-values:
    0 (underflow), 2e-126, 5e-35."""
    if mutation == "accept-always":
        monkeypatch.setattr(tracker_mod, "_log_uniforms", _accept_always)
    elif mutation == "no-prior":
        monkeypatch.setattr(tracker_mod, "dirichlet_alr_log_density",
                            lambda b, c: torch.zeros(b.shape[:-1], dtype=b.dtype))
    else:
        monkeypatch.setattr(tracker_mod, "dirichlet_alr_log_density", _no_jacobian)
    moved, log_lik, _ = _moved(invariance_case)
    assert min(_ks_all(invariance_case, moved, log_lik)) < 1e-6


# =============================================================== schedule and options
def test_moves_replay_the_whole_history_on_a_geometric_schedule(monkeypatch):
    robot = _robot(_game(), 1.0)
    lengths = []
    real = tracker_mod.TrackerModel.replay

    def spy(self, b0, states, actions_r, actions_h):
        lengths.append(states.shape[1])
        assert actions_h.shape[1] == states.shape[1] - 1
        return real(self, b0, states, actions_r, actions_h)

    monkeypatch.setattr(tracker_mod.TrackerModel, "replay", spy)
    tr = BeliefTracker(robot, num_particles=16, kappa=None, move=ResampleMove(every=4, growth=2))
    _run(tr, [0, 1], _history(5, 33))
    assert lengths == [4, 8, 16, 32], lengths  # m_0 = 4, m_{k+1} = m_k + max(4, m_k)
    assert tr.move.move_steps(33) == [3, 7, 15, 31]
    lengths.clear()
    tr = BeliefTracker(robot, num_particles=16, kappa=None, move=ResampleMove(every=3, growth=1))
    _run(tr, [0], _history(5, 9))
    assert lengths == [3, 6, 9]  # growth 1: every 3 steps


@pytest.mark.parametrize("growth", [1.2, 1.5, 2.0, 3.0])
def test_schedule_cost_per_step_is_bounded_in_T(growth):
    # Σ_k m_k ≤ T · growth / (growth − 1) for every horizon T (m_{k+1} ≥ growth · m_k)
    mv = ResampleMove(every=10, growth=growth, steps=2)
    bound = 2 * growth / (growth - 1)
    for horizon in range(1, 3000, 7):
        assert mv.replayed_steps(horizon) <= bound * horizon
        steps = mv.move_steps(horizon)
        assert all(mv.is_move_step(t) for t in steps)
        assert sum(mv.is_move_step(t) for t in range(horizon)) == len(steps)
    assert ResampleMove(every=10, growth=1.0).replayed_steps(1000) > 40 * 1000  # unbounded


def test_move_tracks_the_path_of_its_particles():
    # after every move each particle's b_R must be the replay of its initial belief over
    # the whole history, and its log_lik the replayed log-likelihood (consistent state)
    robot = _robot(_game(), 1.5)
    tr = BeliefTracker(robot, num_particles=32, kappa=None, move=ResampleMove(every=3, growth=1.5))
    history = _history(8, 14)
    gens = [torch.Generator().manual_seed(s) for s in (3, 4)]
    tr.reset(gens)
    checked = 0
    for t, (s, a_r, a_h) in enumerate(history):
        tr.observe(torch.full((2,), s), torch.full((2,), a_r))
        if tr.move.is_move_step(t):
            f = tr.filter
            st, ar, ah = (torch.tensor([[h[k] for h in history[:t + 1]]]).expand(2, -1)
                          for k in range(3))
            b, hl, ll = tr.model.replay(f.state["b_anchor"], st, ar, ah[:, :-1])
            torch.testing.assert_close(b, f.state["b_R"], rtol=0, atol=1e-12)
            torch.testing.assert_close(hl, f.state["human_log_lik"], rtol=0, atol=1e-12)
            torch.testing.assert_close(ll, f.state["log_lik"], rtol=0, atol=1e-10)
            checked += 1
        tr.record_human_action(torch.full((2,), a_h))
    assert checked == 4  # moves after steps 2, 5, 8, 13 (m = 3, 6, 9, 9 + ⌈0.5 · 9⌉ = 14)


def test_move_determinism_and_batch_independence():
    robot = _robot(_game(), 1.0)
    history = _history(4, 10)

    def run(seeds):
        return _run(BeliefTracker(robot, num_particles=24, kappa=None,
                                  move=ResampleMove(every=2, growth=1.5)), seeds, history)

    batch = run([11, 12, 13])
    assert torch.equal(batch, run([11, 12, 13]))
    for e, seed in enumerate([11, 12, 13]):
        torch.testing.assert_close(batch[:, e], run([seed])[:, 0], rtol=0, atol=1e-12)


def test_alr_round_trip():
    g = torch.Generator().manual_seed(0)
    b = torch._sample_dirichlet(torch.ones(50, 4, dtype=F64), generator=g)
    torch.testing.assert_close(alr_inv(alr(b)), b, rtol=0, atol=1e-12)


def test_random_human_guess():
    robot = _robot(_game(), 1.0)
    tr = BeliefTracker(robot, num_particles=2000, kappa=None, prior_concentration=50.0,
                       human_guess="random")
    gens = [torch.Generator().manual_seed(s) for s in (0, 1, 2)]
    tr.reset(gens)
    guess = tr.initial_guess
    assert guess.shape == (3, TH) and (guess > 0).all()
    torch.testing.assert_close(guess.sum(-1), torch.ones(3, dtype=F64))
    assert (guess[0] - guess[1]).abs().max() > 1e-3  # one draw per episode
    # the particles are centred on the guess: Dirichlet(50 b + ε), 2000 particles
    torch.testing.assert_close(tr.estimate(), guess, rtol=0, atol=1e-2)
    alone = BeliefTracker(robot, num_particles=2000, kappa=None, prior_concentration=50.0,
                          human_guess="random")
    alone.reset([torch.Generator().manual_seed(1)])
    assert torch.equal(alone.initial_guess[0], guess[1])
    with pytest.raises(ValueError, match="prior_concentration"):
        BeliefTracker(robot, kappa=None, human_guess="random")
    tr.reset(gens, initial_guess=guess.flip(-1))  # a given guess wins
    torch.testing.assert_close(tr.initial_guess, guess.flip(-1))


def test_move_options_are_validated():
    robot = _robot(_game(), 1.0)
    with pytest.raises(ValueError, match="kappa"):
        BeliefTracker(robot, kappa=200.0, move=ResampleMove())
    with pytest.raises(ValueError, match="growth"):
        ResampleMove(every=5, growth=0.9)
    with pytest.raises(ValueError, match="every"):
        ResampleMove(every=0)
    with pytest.raises(ValueError, match="scale"):
        ResampleMove(scale=-1.0)
