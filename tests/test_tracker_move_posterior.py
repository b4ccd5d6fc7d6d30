"""The resample-move tracker against the exact posterior of the robot's belief
(docs/model.md §2.5).

Given a history (s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾), the human's exact estimate is
E[b_R⁽ᵗ⁾ | a_R⁽⁰:ᵗ⁾] = ∫ F_t(z) π_t(z) dz with π_t(z) ∝ p_0(z) Π_τ π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, F_τ(z)).
It is computed here by the dense numpy reference of ``tests/reference/dense.py`` (checked
against the pure-Python recursion of ``tests/reference/naive.py``; neither uses the
library's planner or tracker): on a midpoint grid over b_R⁽⁰⁾ for |Θ| = 2, by importance
sampling from the prior for |Θ| = 3. The tracker (float64) runs independent replicas on
the same history; the claim checked is that its estimate is unbiased up to Monte-Carlo
error: |mean over replicas − exact| ≤ 3 s.e. for every θ and checkpoint.

The histories come from the library's own robot: it acts by Eq. 4 on its own belief and
updates it (Eq. 6) on the actions of the Boltzmann human it models (θ̂ = θ₀).

The windowed move this replaced (a Gaussian summary of the evidence before a 10-step
window) fails both tracker tests (measured z = 4.2 and 4.5 at t = 20). Breaking the move
on purpose: without its accept/reject step or its prior term both fail (z ≥ 13); a
replay that drops the likelihood of the first 10 steps fails the |Θ| = 2 test (z = 3.4),
one with the human's actions shifted by a step the |Θ| = 3 test (z = 12.6); dropping only
the first step's likelihood goes unseen.
The full table on ChefWorld 4 × 3 is the ``slow`` test below and
``benchmarks/bench_move_exact.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from _bench import BENCHMARKS
from reference.dense import DenseDepth1, posterior_mean_path
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration, random_game_arrays

from pfhdp_torch.game import CIRLGame
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import BayesianRobot
from pfhdp_torch.tracker import BeliefTracker, ResampleMove

F64 = torch.float64
# a tiny game on which the robot's actions say much about its belief: a noisy modelled
# human (β_R = 0.2) moves the belief slowly, a sharp soft robot (λ_R = 20) shows it
GAME_SEED, S, AH, AR = 7, 3, 3, 3
LAMBDA_R, BETA_R, STEPS = 20.0, 0.2, 50


@pytest.fixture(autouse=True)
def _one_thread():
    # small tensors in many sequential steps: extra threads only add synchronisation
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _case(thetas: int, *, terminal=()):
    arrays = random_game_arrays(GAME_SEED, S, AH, AR, thetas, terminal=terminal)
    game = CIRLGame.from_tensors(dtype=F64, **{
        k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v) for k, v in arrays.items()})
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=1), beta_r=BETA_R,
                          soft_rationality=LAMBDA_R, robot_model="soft")
    ngame = NaiveGame.from_arrays(**arrays)
    qstar = naive_value_iteration(ngame)
    term = arrays.get("terminal", np.zeros(S, dtype=bool))
    dense = DenseDepth1(next_state=arrays["next_state"][..., None],
                        next_prob=np.ones((S, AH, AR, 1)), reward=arrays["reward"],
                        terminal=term, qstar=np.array(qstar), gamma=arrays["gamma"],
                        beta=BETA_R, lam=LAMBDA_R)
    return arrays, robot, dense, (ngame, qstar)


def _robot_history(arrays, robot, steps, seed=GAME_SEED):
    """The robot acting (Eq. 4) and updating (Eq. 6) on its modelled human's actions."""
    g = torch.Generator().manual_seed(seed)
    th = robot.game.num_thetas
    b, s, out = torch.full((1, th), 1.0 / th, dtype=F64), torch.zeros(1, dtype=torch.long), []
    ns = torch.as_tensor(arrays["next_state"])
    for _ in range(steps):
        plan = robot.plan(s, b)
        a_r = robot.act(s, b, plan)
        a_h = torch.multinomial(robot.human_log_lik(plan, a_r)[0, :, 0].exp(), 1, generator=g)
        out.append((int(s), int(a_r), int(a_h)))
        b = robot.update(b, s, a_r, a_h, plan)
        s = ns[s, a_h, a_r]
    return out


def _tracker_estimates(robot, history, *, particles, replicas, move):
    tr = BeliefTracker(robot, num_particles=particles, kappa=None, move=move)
    tr.reset([torch.Generator().manual_seed(1000 + r) for r in range(replicas)])
    est = []
    for s, a_r, a_h in history:
        est.append(tr.observe(torch.full((replicas,), s), torch.full((replicas,), a_r)))
        tr.record_human_action(torch.full((replicas,), a_h))
    return torch.stack(est).numpy(), tr  # [time, replica, θ]


def _z(est_t, exact_t):
    m = est_t.mean(0)
    se = est_t.std(0, ddof=1) / math.sqrt(est_t.shape[0])
    return np.abs(m - exact_t) / se, se


def test_dense_reference_matches_the_naive_recursion():
    # the vectorised reference against the pure-Python one, at every state (one terminal)
    arrays, _, dense, (ngame, qstar) = _case(2, terminal=(2,))
    naive = NaiveBeliefQ(ngame, qstar, BETA_R, robot_model="soft", soft_rationality=LAMBDA_R)
    fn = naive.robot_model(1)
    b = np.random.default_rng(0).dirichlet(np.ones(2), size=6)
    for s in range(S):
        log_pr, pi1 = dense.step(s, b)
        for g in range(len(b)):
            util, upd = fn(s, tuple(b[g]))
            z = [LAMBDA_R * u for u in util]
            m = max(z)
            ref = [x - m - math.log(sum(math.exp(y - m) for y in z)) for x in z]
            np.testing.assert_allclose(log_pr[g], ref, rtol=0, atol=1e-12)
            for a_r in range(AR):
                for a_h in range(AH):
                    post = b[g] * pi1[g, a_h, a_r]
                    np.testing.assert_allclose(post / post.sum(), upd(a_r, a_h), rtol=0,
                                               atol=1e-12)


def test_eq11_move_is_unbiased_against_the_exact_grid_posterior_two_thetas():
    """|Θ| = 2, flat prior, 4000-point midpoint grid; the default move (every 10, growth
    3: moves after steps 10 and 30), N_b = 300, 24 replicas, t = 20 and 50. Bound 3 for
    each of 2 checkpoints × 2 θ (deterministic seeds); measured z = 0.56 and 0.47 (the
    windowed move: 4.2 at t = 20)."""
    arrays, robot, dense, _ = _case(2)
    history = _robot_history(arrays, robot, STEPS)
    grid = 4000
    x = (np.arange(grid) + 0.5) / grid
    exact, n_eff = posterior_mean_path(dense, np.stack([x, 1 - x], 1), np.zeros(grid),
                                       history, [19, 49])
    assert n_eff.max() < 0.7 * grid  # the robot's actions inform the posterior of b_R⁽⁰⁾
    est, tr = _tracker_estimates(robot, history, particles=300, replicas=24,
                                 move=ResampleMove())
    assert float(tr.acceptance.mean()) > 0.1  # the move moves
    for i, t in enumerate((19, 49)):
        z, se = _z(est[t], exact[i])
        assert se.min() > 1e-4  # the replicas disagree: Monte-Carlo error to compare with
        assert z.max() < 3.0, (t + 1, z, est[t].mean(0), exact[i])


def test_eq11_move_is_unbiased_against_importance_sampling_three_thetas():
    """|Θ| = 3, flat prior, 60 000 prior draws weighted by the exact likelihood (n_eff
    18 700 and 14 600); N_b = 300, 24 replicas, t = 20 and 40. Measured z ≤ 2.07 (the
    windowed move: 4.5 at t = 20)."""
    arrays, robot, dense, _ = _case(3)
    history = _robot_history(arrays, robot, 40)
    b0 = np.random.default_rng(3).dirichlet(np.ones(3), size=60_000)
    exact, n_eff = posterior_mean_path(dense, b0, np.zeros(len(b0)), history, [19, 39])
    assert n_eff.min() > 3000  # the reference's own error is far below the tracker's s.e.
    assert n_eff.max() < 0.7 * len(b0)
    est, _ = _tracker_estimates(robot, history, particles=300, replicas=24,
                                move=ResampleMove())
    for i, t in enumerate((19, 39)):
        z, se = _z(est[t], exact[i])
        assert se.min() > 1e-4
        assert z.max() < 3.0, (t + 1, z, est[t].mean(0), exact[i])


@pytest.mark.slow
@pytest.mark.parametrize("thetas", [2, 4])
def test_move_against_the_exact_posterior_on_chefworld(thetas):
    """The table of docs/model.md §2.5 (``benchmarks/bench_move_exact.py``): ChefWorld
    4 × 3 (|Θ| = 2: its first two recipes), a history of the project's own PFHDP run,
    40 replicas, t = 20, 50, 100: bias within 3 s.e. at N_b = 1000, and the error of one
    replica shrinking from N_b = 100 to 1000."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_move_exact",
                                                  BENCHMARKS / "bench_move_exact.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    checkpoints = [20, 50, 100]
    cfg, _, robot, history, dense = bench.make_case("chefworld-4x3", thetas, 100)
    exact, _ = bench.exact_means(dense, history, checkpoints, thetas, grid=20_000,
                                 draws=100_000)
    rmse = {}
    for n in (100, 1000):
        est, _ = bench.run_tracker(cfg, robot, history, particles=n, replicas=40,
                                   rejuvenation="move", steps=100)
        rmse[n] = [float(np.sqrt(((est[t - 1] - exact[i]) ** 2).sum(-1).mean()))
                   for i, t in enumerate(checkpoints)]
        if n == 1000:
            for bias, z, se in bench.bias_rows(est, exact, checkpoints):
                assert z < 3.0, (bias, z, se)
    assert all(a < b for a, b in zip(rmse[1000], rmse[100])), rmse
