"""Tests of the human's belief-of-belief tracker b_H(b_R) (docs/model.md §2.5, Eqs. 8–15).

Exact check: with a finite prior over b_R⁽⁰⁾ (atoms) and no jitter, the human's posterior
over the robot's belief is a finite mixture that ``tests/reference/naive.py`` enumerates
with the naive belief-space solver; the SMC estimate must converge to it as N_b grows.
Also: systematic resampling (Eqs. 12–13), shapes and simplex constraints, determinism
and batch independence under explicit generators.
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

from pfhdp_torch.game import CIRLGame
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import BayesianRobot
from pfhdp_torch.tracker import BeliefTracker, systematic_resample

F64 = torch.float64

# the tiny game of the exact checks: 3 states, |A_H| = 3, |A_R| = 2, |Θ| = 3, float64
GAME_SEED, S, AH, AR, TH = 5, 3, 3, 2, 3
DEPTH, BETA_R, LAMBDA_R = 1, 1.0, 3.0
STEPS = 6


def _arrays():
    return random_game_arrays(GAME_SEED, S, AH, AR, TH, kind="deterministic")


def _game(arrays, dtype=F64) -> CIRLGame:
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in arrays.items()}
    return CIRLGame.from_tensors(dtype=dtype, **args)


def _robot(game, *, soft_rationality=LAMBDA_R, depth=DEPTH) -> BayesianRobot:
    # the argmax reading of the robot inside the planning, as the naive reference below
    # (NaiveBeliefQ's default) and the tolerances measured here
    return BayesianRobot(BeliefSpacePlanner(game, depth=depth, robot_model="argmax"),
                         beta_r=BETA_R, soft_rationality=soft_rationality)


def _history(arrays, seed=0, steps=STEPS):
    """A fixed trajectory (s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾): random actions, states by the game's
    deterministic transition from s⁽⁰⁾ = 0."""
    rng = np.random.default_rng(seed)
    s, out = 0, []
    for _ in range(steps):
        a_r, a_h = int(rng.integers(AR)), int(rng.integers(AH))
        out.append((s, a_r, a_h))
        s = int(arrays["next_state"][s, a_h, a_r])
    return out


def _atoms(seed=1, n=5):
    rng = np.random.default_rng(seed)
    return rng.dirichlet(np.ones(TH), size=n), rng.dirichlet(2 * np.ones(n))


def _run_tracker(tracker, seeds, history, atoms=None):
    """Drive the tracker along ``history`` for one episode per seed; per-step estimates
    ``[time, batch, theta]`` and log-evidences ``[time, batch]``."""
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    E = len(seeds)
    if atoms is None:
        tracker.reset(gens)
    else:
        tracker.reset(gens, atoms=tuple(torch.as_tensor(x) for x in atoms))
    est, log_z = [], []
    for s, a_r, a_h in history:
        est.append(tracker.observe(torch.full((E,), s), torch.full((E,), a_r)))
        log_z.append(tracker.log_evidence.clone())
        tracker.record_human_action(torch.full((E,), a_h))
    return torch.stack(est), torch.stack(log_z)


@pytest.fixture(scope="module")
def exact_case():
    arrays = _arrays()
    ngame = NaiveGame.from_arrays(**arrays)
    naive = NaiveBeliefQ(ngame, naive_value_iteration(ngame), BETA_R)
    atoms, probs = _atoms()
    history = _history(arrays)
    exact, log_z = exact_tracker_posterior(naive.robot_model(DEPTH), atoms, probs, history,
                                           soft_rationality=LAMBDA_R, return_log_evidence=True)
    return {"game": _game(arrays), "atoms": (atoms, probs), "history": history,
            "exact": torch.tensor(exact, dtype=F64), "log_z": torch.tensor(log_z, dtype=F64)}


# ============================================================ exact enumeration
def test_exact_case_is_informative(exact_case):
    # The reference must move away from the prior mean (weighing matters) and the atoms
    # must move (the Eq. 10 prediction matters), otherwise the comparison is vacuous.
    atoms, probs = exact_case["atoms"]
    prior_mean = torch.as_tensor(probs @ atoms)
    assert (exact_case["exact"] - prior_mean).abs().max() > 0.1
    assert len({s for s, _, _ in exact_case["history"]}) >= 2
    assert len({a for _, a, _ in exact_case["history"]}) == AR


def test_tracker_converges_to_exact_enumeration(exact_case):
    """SMC (no jitter, atom prior, resampling every step) vs the exact mixture posterior.

    The error statistic is the mean absolute error of b_H(b_R)⁽ᵗ⁾ over 20 seeds, 6 steps
    and 3 θ. Monte-Carlo error scales as N_b^{-1/2}, so 10 → 1000 particles should cut
    it about 10×; we require ≥ 4× and a bound of 0.015 at N_b = 1000 (measured with these
    seeds: 0.056 at N_b = 10, 0.017 at 100, 0.0041 at 1000; with seeds 100–119 and
    1000–1019: 0.049 / 0.014 / 0.0043 and 0.073 / 0.016 / 0.0039). The seeds are fixed,
    so the test is deterministic; the bounds leave a margin of more than 3× at N_b = 1000.
    """
    game, atoms, history = exact_case["game"], exact_case["atoms"], exact_case["history"]
    robot = _robot(game)
    seeds = range(20)
    mae = {}
    for n in (10, 100, 1000):
        est, _ = _run_tracker(BeliefTracker(robot, num_particles=n, kappa=None), seeds,
                              history, atoms)
        mae[n] = float((est - exact_case["exact"][:, None, :]).abs().mean())
    assert mae[1000] < 0.015, mae
    assert mae[10] > mae[100] > mae[1000], mae
    assert mae[1000] < mae[10] / 4, mae


def test_tracker_log_evidence_converges_to_exact(exact_case):
    # log Ẑ_t = Σ_τ log Σ_i w̄_i π_R(a_R⁽ᵗ⁾ | b_i) is consistent for the exact evidence
    # log p(a_R⁽⁰:ᵗ⁾ | s, a_H) of the atom mixture (biased low by Jensen, O(1/N_b)); at
    # N_b = 1000 the seed-mean is within 0.03 nats at every step (measured max error 0.011
    # with these seeds, 0.013 and 0.006 with seeds 100–119 and 1000–1019).
    game, atoms, history = exact_case["game"], exact_case["atoms"], exact_case["history"]
    tracker = BeliefTracker(_robot(game), num_particles=1000, kappa=None)
    _, log_z = _run_tracker(tracker, range(20), history, atoms)
    err = (log_z.mean(1) - exact_case["log_z"]).abs()
    assert err.max() < 0.03, err


def test_single_atom_follows_the_robots_own_update(exact_case):
    # With one atom and no jitter every particle is the robot's belief itself: the tracker
    # must reproduce the robot's Eq. 6 path exactly, and log Ẑ is the exact log-likelihood.
    game, history = exact_case["game"], exact_case["history"]
    robot = _robot(game)
    b0 = torch.tensor([[0.2, 0.5, 0.3]], dtype=F64)
    tracker = BeliefTracker(robot, num_particles=7, kappa=None)
    est, log_z = _run_tracker(tracker, [3, 4], history, (b0, torch.ones(1, dtype=F64)))
    b, ll = b0[0], 0.0
    for t, (s, a_r, a_h) in enumerate(history):
        torch.testing.assert_close(est[t], b.expand(2, -1), rtol=0, atol=1e-12)
        plan = robot.plan(torch.tensor(s), b)
        ll += float(robot.soft_log_policy(plan.util)[a_r])
        torch.testing.assert_close(log_z[t], torch.full((2,), ll, dtype=F64),
                                   rtol=0, atol=1e-10)
        b = robot.update(b, torch.tensor(s), torch.tensor(a_r), torch.tensor(a_h))
    # normalised log-weights: exp(-log 7) is not exactly 1/7, so ESS = 7 to round-off
    assert torch.allclose(tracker.ess, torch.full((2,), 7.0, dtype=F64), rtol=1e-12, atol=0)


def test_soft_robot_is_log_softmax_of_lambda_util(exact_case):
    # The observation model of Eq. 11 used by the exact reference.
    robot = _robot(exact_case["game"], soft_rationality=2.5)
    util = torch.tensor([[0.3, -1.0], [2.0, 2.0]], dtype=F64)
    e = torch.exp(2.5 * util)
    torch.testing.assert_close(robot.soft_log_policy(util).exp(), e / e.sum(-1, keepdim=True))


# ======================================================== systematic resampling
def _counts(idx: torch.Tensor, n: int) -> torch.Tensor:
    return torch.bincount(idx, minlength=n)


@pytest.mark.parametrize("n", [1, 2, 7, 50])
def test_systematic_resample_counts_are_floor_or_ceil(n):
    # Systematic resampling copies particle k either ⌊N w_k⌋ or ⌈N w_k⌉ times.
    g = torch.Generator().manual_seed(n)
    for _ in range(50):
        w = torch.rand(n, generator=g, dtype=F64) ** 3
        w = w / w.sum()
        u = torch.rand((), generator=g, dtype=F64)
        idx = systematic_resample(w, u)
        assert idx.shape == (n,) and idx.dtype == torch.long
        c = _counts(idx, n)
        assert ((c >= torch.floor(n * w)) & (c <= torch.ceil(n * w))).all(), (w, u, c)
        assert (idx[1:] >= idx[:-1]).all()  # ancestors come out sorted


def test_systematic_resample_batched_rows_are_independent():
    g = torch.Generator().manual_seed(0)
    w = torch.rand(4, 3, 9, generator=g, dtype=F64)
    w = w / w.sum(-1, keepdim=True)
    u = torch.rand(4, 3, generator=g, dtype=F64)
    idx = systematic_resample(w, u)
    assert idx.shape == (4, 3, 9)
    for i in range(4):
        for j in range(3):
            assert torch.equal(idx[i, j], systematic_resample(w[i, j], u[i, j]))


def test_systematic_resample_uniform_endpoints():
    # u ∈ [0, 1): u = 0 and the largest double below 1 are both valid draws. Weights
    # (0, .25, 0, .5, .25): N w = (0, 1.25, 0, 2.5, 1.25).
    w = torch.tensor([0.0, 0.25, 0.0, 0.5, 0.25], dtype=F64)
    u_max = torch.tensor(1.0, dtype=F64).nextafter(torch.tensor(0.0, dtype=F64))
    # u = 0: positions (0, .2, .4, .6, .8) → ancestors (1, 1, 3, 3, 4)
    assert systematic_resample(w, torch.tensor(0.0, dtype=F64)).tolist() == [1, 1, 3, 3, 4]
    # u → 1: positions (.2, .4, .6, .8, 1⁻) → ancestors (1, 3, 3, 4, 4)
    assert systematic_resample(w, u_max).tolist() == [1, 3, 3, 4, 4]
    # equal weights: every particle once, for any u off the boundary u = 0 (where
    # (u + i)/N meets C_{i-1} = i/N exactly and round-off decides)
    for u in (1e-9, 0.3, 0.999):
        eq = systematic_resample(torch.full((6,), 1 / 6, dtype=F64), torch.tensor(u, dtype=F64))
        assert eq.tolist() == list(range(6))


def test_systematic_resample_never_copies_a_zero_weight_particle():
    g = torch.Generator().manual_seed(1)
    for dtype in (torch.float32, F64):
        for n in (2, 5, 40):
            for _ in range(30):
                w = torch.rand(n, generator=g, dtype=dtype)
                w[torch.rand(n, generator=g) < 0.4] = 0.0
                w[0] += 1e-3
                if n > 2:
                    w[-1] = 0.0
                w = w / w.sum()
                for u in (torch.tensor(0.0, dtype=dtype), torch.rand((), generator=g,
                                                                       dtype=dtype)):
                    idx = systematic_resample(w, u)
                    assert (w[idx] > 0).all(), (w, u, idx)
                    c = _counts(idx, n).to(dtype)
                    assert ((c >= torch.floor(n * w)) & (c <= torch.ceil(n * w))).all()


def test_systematic_resample_never_returns_n_when_float32_weights_sum_below_one():
    # float32 softmax weights whose cumulative sum ends slightly below 1 (the case Pyro's
    # _systematic_sample gets wrong: it can return N), with u just below 1.
    g = torch.Generator().manual_seed(0)
    u_max = torch.tensor(1.0).nextafter(torch.tensor(0.0))  # largest float32 < 1
    found = 0
    for n in (3, 10, 100, 1000):
        for _ in range(20):
            w = torch.softmax(3 * torch.randn(n, generator=g), 0)
            if not float(w.cumsum(0)[-1]) < 1.0:
                continue
            found += 1
            for u in (u_max, torch.rand((), generator=g)):
                idx = systematic_resample(w, u)
                assert int(idx.max()) <= n - 1 and int(idx.min()) >= 0
    assert found >= 10  # the case was really exercised
    w = torch.tensor([0.5, 0.5 - 1e-7], dtype=torch.float32)
    assert float(w.sum()) < 1
    assert systematic_resample(w, u_max).tolist() == [0, 1]


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_systematic_resample_never_copies_a_trailing_zero_weight_particle(dtype):
    u_max = torch.tensor(1.0, dtype=dtype).nextafter(torch.tensor(0.0, dtype=dtype))
    w = torch.tensor([0.3, 0.7, 0.0], dtype=dtype)
    idx = systematic_resample(w, u_max)
    assert (w[idx] > 0).all(), idx


# ============================================================ shapes and ranges
@pytest.mark.parametrize("dtype", [torch.float32, F64])
@pytest.mark.parametrize("kappa", [None, 200.0])
def test_tracker_shapes_ess_and_simplex(dtype, kappa):
    game = _game(_arrays(), dtype=dtype)
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=1), soft_rationality=20.0)
    n, seeds = 16, [0, 1, 2]
    tracker = BeliefTracker(robot, num_particles=n, kappa=kappa)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    tracker.reset(gens)
    assert tracker.particles.shape == (3, n, TH) and tracker.weights.shape == (3, n)
    for s, a_r, a_h in _history(_arrays(), seed=2):
        est = tracker.observe(torch.full((3,), s), torch.full((3,), a_r))
        assert est.shape == (3, TH) and est.dtype == dtype
        assert tracker.particles.shape == (3, n, TH)
        assert tracker.weights.shape == (3, n)
        assert tracker.ess.shape == (3,)
        assert ((tracker.ess >= 1 - 1e-4) & (tracker.ess <= n * (1 + 1e-5))).all(), tracker.ess
        for x, shape in ((est, (3,)), (tracker.particles, (3, n)), (tracker.weights, (3,))):
            assert (x >= 0).all() and torch.isfinite(x).all()
            torch.testing.assert_close(x.sum(-1), torch.ones(shape, dtype=dtype))
        torch.testing.assert_close(est, (tracker.weights[..., None] * tracker.particles).sum(1))
        assert torch.isfinite(tracker.log_evidence).all() and (tracker.log_evidence <= 0).all()
        tracker.record_human_action(torch.full((3,), a_h))


def test_tracker_dirichlet_prior_around_initial_guess():
    game = _game(_arrays())
    tracker = BeliefTracker(_robot(game), num_particles=2000, kappa=None,
                            prior_concentration=50.0)
    guess = torch.tensor([[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]], dtype=F64)
    tracker.reset([torch.Generator().manual_seed(s) for s in (0, 1)], initial_guess=guess)
    # Dirichlet(50 · b + ε) has mean ≈ b and per-θ sd ≤ 0.07: the mean of 2000 particles is
    # within 0.01 of b (≈ 7 standard errors)
    torch.testing.assert_close(tracker.estimate(), guess, rtol=0, atol=1e-2)
    with pytest.raises(ValueError, match="initial_guess"):
        tracker.reset([torch.Generator()])


def test_tracker_requires_reset():
    tracker = BeliefTracker(_robot(_game(_arrays())), num_particles=4)
    with pytest.raises(RuntimeError, match="reset"):
        tracker.observe(torch.zeros(1, dtype=torch.long), torch.zeros(1, dtype=torch.long))
    with pytest.raises(ValueError):
        BeliefTracker(tracker.robot, num_particles=0)


# ================================================== determinism and batching
@pytest.mark.parametrize("kappa", [None, 200.0])
@pytest.mark.parametrize("use_atoms", [False, True])
def test_tracker_same_generators_same_estimates(kappa, use_atoms):
    game = _game(_arrays())
    history = _history(_arrays(), seed=3)
    atoms = _atoms() if use_atoms else None
    runs = [_run_tracker(BeliefTracker(_robot(game), num_particles=32, kappa=kappa), [5, 6],
                         history, atoms) for _ in range(2)]
    assert torch.equal(runs[0][0], runs[1][0]) and torch.equal(runs[0][1], runs[1][1])
    other, _ = _run_tracker(BeliefTracker(_robot(game), num_particles=32, kappa=kappa), [7, 8],
                            history, atoms)
    assert not torch.equal(other, runs[0][0])


@pytest.mark.parametrize("kappa", [None, 200.0])
@pytest.mark.parametrize("use_atoms", [False, True])
def test_tracker_batch_equals_episodes_alone(kappa, use_atoms):
    game = _game(_arrays())
    history = _history(_arrays(), seed=4)
    atoms = _atoms() if use_atoms else None
    seeds = [11, 12, 13]
    batch, batch_z = _run_tracker(BeliefTracker(_robot(game), num_particles=24, kappa=kappa),
                                  seeds, history, atoms)
    for e, seed in enumerate(seeds):
        alone, alone_z = _run_tracker(
            BeliefTracker(_robot(game), num_particles=24, kappa=kappa), [seed], history, atoms)
        torch.testing.assert_close(batch[:, e], alone[:, 0], rtol=0, atol=1e-12)
        torch.testing.assert_close(batch_z[:, e], alone_z[:, 0], rtol=0, atol=1e-12)


def test_tracker_leaves_global_rng_untouched():
    game = _game(_arrays())
    torch.manual_seed(123)
    before = torch.get_rng_state()
    _run_tracker(BeliefTracker(_robot(game), num_particles=8, kappa=200.0), [0],
                 _history(_arrays()))
    assert torch.equal(torch.get_rng_state(), before)


def test_tracker_failed_is_a_value_error():
    # (e) TrackerFailed needs every particle to give the observed a_R zero likelihood,
    # which the softmax observation model of Eq. 11 cannot do for finite utilities; we only
    # check its place in the hierarchy.
    from pfhdp_torch.errors import PFHDPError, TrackerFailed

    assert issubclass(TrackerFailed, ValueError) and issubclass(TrackerFailed, PFHDPError)
    assert math.isfinite(float(_robot(_game(_arrays()), soft_rationality=1e6).soft_log_policy(
        torch.tensor([0.0, 1.0], dtype=F64))[0]))
