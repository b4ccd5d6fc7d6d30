"""The trace log-likelihood (docs/model.md §7) and its gradients in β.

Exact checks on a tiny random game (3 states, 3 human and 2 robot actions, 3 θ) with an
atom prior over b_R⁽⁰⁾ and no jitter, where the human's tracker is an exact finite
mixture:

* :func:`pfhdp_torch.trace_log_likelihood` against an independent brute force (the naive
  recursive planner and the naive exact tracker of ``tests/reference/naive.py``, with θ̂
  marginalised by hand), at depth 1 and 2;
* ``torch.autograd.gradcheck`` in float64 of the log-likelihood w.r.t. β with
  ``share_beta=True`` (β flows through the planner, the tracker's particles and weights);
* on the particle-filter path, the seed-mean of the Ścibior–Wood gradient against the exact
  gradient (within 3 standard errors), with stop-gradient resampling as the negative
  control that must fail the same check.

Statistical tests use fixed seeds (deterministic) and state the values measured when
they were written.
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

from pfhdp_torch import trace_log_likelihood
from pfhdp_torch.config import parse_model
from pfhdp_torch.inference import (
    Trace,
    TraceSet,
    TrackerSettings,
    build_beta_model,
    group_log_likelihood,
)

F64 = torch.float64
GAME_SEED, S, AH, AR, TH = 5, 3, 3, 2, 3
LAMBDA_R = 3.0
BETA_R = 1.3  # the robot setting recorded in the traces


def _arrays():
    return random_game_arrays(GAME_SEED, S, AH, AR, TH, kind="deterministic")


def _cfg(depth: int, robot_model: str = "soft"):
    a = _arrays()
    return parse_model({
        "name": "tiny",
        "game": {"env": "tensors", "reward": a["reward"].tolist(),
                 "next_state": a["next_state"].tolist(), "gamma": a["gamma"]},
        "human": {"depth": depth, "robot_model": robot_model},
        "robot": {"depth": 1, "soft_rationality": LAMBDA_R, "beta_r": BETA_R},
        "tracker": {"num_particles": 50, "kappa": 0.0},
    })


def _history(seed: int, steps: int):
    rng = np.random.default_rng(seed)
    ns = _arrays()["next_state"]
    s, out = 0, []
    for _ in range(steps):
        a_r, a_h = int(rng.integers(AR)), int(rng.integers(AH))
        out.append((s, a_r, a_h))
        s = int(ns[s, a_h, a_r])
    return out


def _trace(name: str, history, theta=None) -> Trace:
    st, ar, ah = (torch.tensor([h[k] for h in history]) for k in range(3))
    return Trace(trace_id=name, states=st, actions_r=ar, actions_h=ah, theta=theta,
                 robot={"beta_r": BETA_R, "soft_rationality": LAMBDA_R, "depth": 1})


def _atoms(seed: int = 1, n: int = 5):
    rng = np.random.default_rng(seed)
    return (torch.as_tensor(rng.dirichlet(np.ones(TH), size=n)),
            torch.as_tensor(rng.dirichlet(2 * np.ones(n))))


def _exact_settings(**kw) -> TrackerSettings:
    return TrackerSettings(kappa=None, atoms=_atoms(), **kw)


@pytest.fixture(scope="module")
def tiny():
    game = _cfg(1).build_game(dtype=F64)
    histories = [_history(0, 5), _history(1, 4)]
    ts = TraceSet([_trace("a", histories[0], theta=1), _trace("b", histories[1], theta=2)],
                  game)
    return game, ts, histories


def _naive_log_lik(histories, depth: int, beta: float, beta_r: float, thetas=None) -> float:
    """Brute force: the naive exact tracker (robot model of depth 1, β_R) gives b_H⁽ᵗ⁾;
    the naive depth-d planner gives π_H; θ̂ is marginalised under the uniform prior."""
    ngame = NaiveGame.from_arrays(**_arrays())
    qstar = naive_value_iteration(ngame)
    robot = NaiveBeliefQ(ngame, qstar, beta_r, robot_model="soft", soft_rationality=LAMBDA_R)
    human = NaiveBeliefQ(ngame, qstar, beta, robot_model="soft", soft_rationality=LAMBDA_R)
    atoms, probs = (x.numpy() for x in _atoms())
    total = 0.0
    for i, hist in enumerate(histories):
        b_h = exact_tracker_posterior(robot.robot_model(1), atoms, probs, hist,
                                      soft_rationality=LAMBDA_R)
        per_theta = []
        for th in range(TH):
            ll = sum(math.log(human.pi_h(depth, a_h, s, tuple(b), a_r, th))
                     for (s, a_r, a_h), b in zip(hist, b_h))
            per_theta.append(math.log(1.0 / TH) + ll)
        if thetas is None:
            m = max(per_theta)
            total += m + math.log(sum(math.exp(x - m) for x in per_theta))
        else:
            total += per_theta[thetas[i]]
    return total


# ====================================================================== exact values
@pytest.mark.parametrize("depth", [1, 2])
def test_trace_log_likelihood_matches_brute_force(tiny, depth):
    # measured max difference ≈ 1e-7 (the two value iterations' tolerances)
    _, ts, histories = tiny
    cfg = _cfg(depth)
    st = _exact_settings()
    for beta in (0.6, 2.0):
        got = trace_log_likelihood(ts, cfg, beta, tracker=st)
        assert got.shape == () and got.dtype == F64
        ref = _naive_log_lik(histories, depth, beta, BETA_R)
        assert abs(float(got) - ref) < 1e-6, (float(got), ref)
        shared = trace_log_likelihood(ts, cfg, beta, share_beta=True, tracker=st)
        assert abs(float(shared) - _naive_log_lik(histories, depth, beta, beta)) < 1e-6
        known = trace_log_likelihood(ts, cfg, beta, theta_known=True, tracker=st)
        assert abs(float(known) - _naive_log_lik(histories, depth, beta, BETA_R,
                                                 thetas=[1, 2])) < 1e-6


def test_trace_log_likelihood_validates_beta(tiny):
    _, ts, _ = tiny
    for bad in (0.0, -1.0, float("nan"), torch.ones(2)):
        with pytest.raises(ValueError, match="beta"):
            trace_log_likelihood(ts, _cfg(1), bad, tracker=_exact_settings())


# ====================================================================== gradients
@pytest.mark.parametrize("depth", [1, 2])
def test_gradcheck_share_beta_exact_path(tiny, depth):
    # β flows through the human's planner and, with β_R = β, through the exact tracker's
    # atoms (the robot's Eq. 6 update) and weights (the soft robot, Eq. 11)
    _, ts, _ = tiny
    cfg = _cfg(depth)
    st = _exact_settings()

    def f(beta):
        return trace_log_likelihood(ts, cfg, beta, share_beta=True, tracker=st)

    for beta in (0.7, 2.5):
        b = torch.tensor(beta, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(f, (b,))
    # not vacuous: the path through the tracker carries a visible part of the gradient
    b = torch.tensor(1.3, dtype=F64, requires_grad=True)
    (g_shared,) = torch.autograd.grad(f(b), b)
    (g_fixed,) = torch.autograd.grad(trace_log_likelihood(ts, cfg, b, tracker=st), b)
    assert abs(float(g_shared - g_fixed)) > 1e-3, (float(g_shared), float(g_fixed))


def _smc_gradients(ts_one, cfg, *, resampling: str, seeds: int, n: int):
    """d log p(D | β) / dβ with β_R = β on the particle filter, one value per seed: the
    trace repeated ``seeds`` times, each copy with its own tracker generator and its own
    entry of a per-trace β (the copies are independent, so one backward pass gives every
    copy's gradient)."""
    tr = ts_one[0]
    copies = TraceSet([Trace(trace_id=f"c{i}", states=tr.states, actions_r=tr.actions_r,
                             actions_h=tr.actions_h, robot=tr.robot) for i in range(seeds)],
                      ts_one.game)
    st = TrackerSettings(num_particles=n, kappa=None, atoms=_atoms(), enumerate_atoms=False,
                         resampling=resampling)
    model = build_beta_model(copies, cfg, share_beta=True, tracker=st)
    beta = torch.full((seeds,), 1.3, dtype=F64, requires_grad=True)
    ll = group_log_likelihood(model, beta, seed=0)  # [trace]
    (g,) = torch.autograd.grad(ll.sum(), beta)
    return g


@pytest.mark.parametrize("depth", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_smc_gradient_matches_exact_and_stop_gradient_does_not(tiny, depth):
    # Ścibior–Wood resampling: the seed-mean of the gradient is within 3 s.e. of the exact
    # one (its bias is O(1/N)); plain stop-gradient resampling drops the score of the
    # ancestor choice and fails the same check. Measured at depth 1 (N = 100, 60 seeds):
    # see the assertion messages.
    _, ts, _ = tiny
    cfg = _cfg(depth)
    one = TraceSet([ts[0]], ts.game)
    b = torch.tensor(1.3, dtype=F64, requires_grad=True)
    exact = trace_log_likelihood(one, cfg, b, share_beta=True, tracker=_exact_settings())
    (g_exact,) = torch.autograd.grad(exact, b)
    z = {}
    for scheme in ("scibior-wood", "stop-gradient"):
        g = _smc_gradients(one, cfg, resampling=scheme, seeds=60, n=100)
        se = float(g.std() / math.sqrt(len(g)))
        z[scheme] = (float(g.mean()) - float(g_exact)) / se
    assert abs(z["scibior-wood"]) < 3, (z, float(g_exact))
    assert abs(z["stop-gradient"]) > 3, (z, float(g_exact))
