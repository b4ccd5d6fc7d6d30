"""The differentiable tracker (docs/model.md §2.5 "Gradients") against exact enumeration.

With a finite prior over b_R⁽⁰⁾ (atoms) and no jitter the human's posterior over the
robot's belief is a finite mixture: :func:`exact_atom_tracker` computes it in torch
(differentiable in β_R) and is checked against the naive reference of
``tests/reference/naive.py``; ``torch.autograd.gradcheck`` runs on that exact path in
float64. The SMC gradients are then compared with the exact ones over many seeds
(Ścibior–Wood resampling: ∇Ẑ is unbiased, ∇ log Ẑ consistent).

Statistical tests use fixed seeds (deterministic); each states its z-score bound (3
standard errors) and the values measured when it was written.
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
from pfhdp_torch.inference import (
    DifferentiableTracker,
    ReparamSeededDirichlet,
    exact_atom_tracker,
    human_log_lik,
)
from pfhdp_torch.planning import BeliefSpacePlanner
from pfhdp_torch.robot import BayesianRobot
from pfhdp_torch.tracker import BeliefTracker, _SeededDirichlet

F64 = torch.float64
GAME_SEED, S, AH, AR, TH = 5, 3, 3, 2, 3
LAMBDA_R, BETA = 3.0, 1.3
STEPS = 6


def _arrays():
    return random_game_arrays(GAME_SEED, S, AH, AR, TH, kind="deterministic")


def _game(dtype=F64) -> CIRLGame:
    args = {k: (torch.as_tensor(v) if isinstance(v, np.ndarray) else v)
            for k, v in _arrays().items()}
    return CIRLGame.from_tensors(dtype=dtype, **args)


def _robot(game, beta_r=1.0, robot_model="soft") -> BayesianRobot:
    # one λ_R for the tracker's soft robot (Eq. 11) and the soft robot model in planning
    planner = BeliefSpacePlanner(game, depth=1, robot_model=robot_model,
                                 soft_rationality=LAMBDA_R)
    return BayesianRobot(planner, beta_r=beta_r, soft_rationality=LAMBDA_R)


def _history(seed=0, steps=STEPS):
    rng = np.random.default_rng(seed)
    arrays = _arrays()
    s, out = 0, []
    for _ in range(steps):
        a_r, a_h = int(rng.integers(AR)), int(rng.integers(AH))
        out.append((s, a_r, a_h))
        s = int(arrays["next_state"][s, a_h, a_r])
    return out


def _tensors(history, batch=1):
    st, ar, ah = (torch.tensor([[h[k] for h in history]]).expand(batch, -1) for k in range(3))
    return st, ar, ah


def _atoms(seed=1, n=5):
    rng = np.random.default_rng(seed)
    return (torch.as_tensor(rng.dirichlet(np.ones(TH), size=n)),
            torch.as_tensor(rng.dirichlet(2 * np.ones(n))))


@pytest.fixture(scope="module")
def case():
    game = _game()
    robot = _robot(game)
    history = _history()
    atoms = _atoms()
    st, ar, ah = _tensors(history)
    b = torch.tensor(BETA, dtype=F64, requires_grad=True)
    _, lz = exact_atom_tracker(robot, *atoms, st, ar, ah, beta_r=b)
    (g,) = torch.autograd.grad(lz[0, -1], b)
    return {"game": game, "robot": robot, "history": history, "atoms": atoms,
            "log_z": float(lz[0, -1].detach()), "grad_log_z": float(g)}


# ==================================================================== exact path
def test_exact_atom_tracker_matches_naive_enumeration(case):
    # the torch enumeration vs the pure-Python reference (independent code); measured
    # max differences 3e-8 (estimate) and 2e-7 (log-evidence), from the planners'
    # different value-iteration tolerances
    ngame = NaiveGame.from_arrays(**_arrays())
    naive = NaiveBeliefQ(ngame, naive_value_iteration(ngame), 1.0, robot_model="soft",
                         soft_rationality=LAMBDA_R)
    atoms, probs = case["atoms"]
    exact, log_z = exact_tracker_posterior(naive.robot_model(1), atoms.numpy(), probs.numpy(),
                                           case["history"], soft_rationality=LAMBDA_R,
                                           return_log_evidence=True)
    est, lz = exact_atom_tracker(case["robot"], atoms, probs, *_tensors(case["history"]))
    torch.testing.assert_close(est[0], torch.tensor(exact, dtype=F64), rtol=0, atol=1e-6)
    torch.testing.assert_close(lz[0], torch.tensor(log_z, dtype=F64), rtol=0, atol=1e-6)


def test_exact_path_gradcheck_float64(case):
    # every path β flows through: the tracker's robot model (Eqs. 6, 10, 11 with β_R = β),
    # the log-evidence, and the human's Eq. 1 likelihood at the exact estimate b_H(b_R)
    robot, atoms = case["robot"], case["atoms"]
    st, ar, ah = _tensors(case["history"])
    planner = robot.planner

    def log_z(beta):
        return exact_atom_tracker(robot, *atoms, st, ar, ah, beta_r=beta)[1][0, -1]

    def human(beta):
        b_h, _ = exact_atom_tracker(robot, *atoms, st, ar, ah, beta_r=beta)
        lp = human_log_lik(planner, st, b_h, ar, beta)  # [1, T, Θ, AH]
        return lp[0, torch.arange(STEPS), 1, ah[0]].sum()

    for beta in (0.7, BETA, 3.0):
        b = torch.tensor(beta, dtype=F64, requires_grad=True)
        assert torch.autograd.gradcheck(log_z, (b,))
        assert torch.autograd.gradcheck(human, (b,))
    assert abs(case["grad_log_z"]) > 0.1  # the check is not vacuous


# ============================================================ SMC vs exact gradients
def _smc_grads(case, *, n, seeds, resampling="scibior-wood", kappa=None):
    """log Ẑ_T and d log Ẑ_T / dβ per seed (β = β_R flows through the tracker)."""
    robot, atoms = case["robot"], case["atoms"]
    st, ar, ah = _tensors(case["history"], batch=len(seeds))
    b = torch.tensor(BETA, dtype=F64, requires_grad=True)
    tr = DifferentiableTracker(robot, num_particles=n, kappa=kappa, resampling=resampling)
    gens = [torch.Generator().manual_seed(s) for s in seeds]
    _, lz, _ = tr.run(st, ar, ah, gens, beta_r=b, atoms=atoms if kappa is None else None)
    grads = torch.stack([torch.autograd.grad(lz[i, -1], b, retain_graph=True)[0]
                         for i in range(len(seeds))])
    return lz[:, -1].detach(), grads


def test_smc_grad_log_evidence_matches_exact_within_3_se(case):
    # ∇ log Ẑ is consistent (bias O(1/N)): at N = 100 over 60 seeds the seed-mean is
    # within 3 standard errors of the exact gradient (measured: 0.6159 ± 0.0085 vs exact
    # 0.6184, z = −0.28; N = 1000: 0.6220 ± 0.0030, z = 1.2)
    _, g = _smc_grads(case, n=100, seeds=range(60))
    mean, se = float(g.mean()), float(g.std() / math.sqrt(len(g)))
    assert abs(mean - case["grad_log_z"]) < 3 * se, (mean, se, case["grad_log_z"])
    assert se < 0.05 * abs(case["grad_log_z"])  # precise enough to mean something


def test_smc_grad_evidence_is_unbiased_and_stop_gradient_is_not(case):
    # E[∇Ẑ] = ∇Z exactly for Ścibior–Wood resampling, at any N (here N = 8, 200 seeds:
    # measured z = −0.1). Plain stop-gradient resampling drops the score terms of the
    # ancestor choice and misses ∇Z by many standard errors (measured z ≈ −140).
    z_exact = math.exp(case["log_z"])
    g_exact = z_exact * case["grad_log_z"]  # ∇Z = Z ∇ log Z
    stats = {}
    robot, atoms = case["robot"], case["atoms"]
    st, ar, ah = _tensors(case["history"], batch=200)
    for scheme in ("scibior-wood", "stop-gradient"):
        b = torch.tensor(BETA, dtype=F64, requires_grad=True)
        tr = DifferentiableTracker(robot, num_particles=8, kappa=None, resampling=scheme)
        _, lz, _ = tr.run(st, ar, ah, [torch.Generator().manual_seed(s) for s in range(200)],
                          beta_r=b, atoms=atoms)
        z = lz[:, -1].exp().view(20, 10)  # 20 batch means of ∇Ẑ over 10 seeds each
        x = torch.stack([torch.autograd.grad(z[k].mean(), b, retain_graph=True)[0]
                         for k in range(20)])
        stats[scheme] = (float(x.mean()) - g_exact) / float(x.std() / math.sqrt(len(x)))
    assert abs(stats["scibior-wood"]) < 3, stats
    assert abs(stats["stop-gradient"]) > 10, stats


def test_gradients_flow_through_dirichlet_jitter(case):
    # κ > 0: the particles are reparameterised Dirichlet draws. E[∇Ẑ] = ∇E[Ẑ] still holds;
    # compare the seed-mean of ∇Ẑ (300 seeds, N = 20; standard error from 10 batch means)
    # with a central difference (h = 0.05) of the seed-mean of Ẑ under common random
    # numbers. Measured: 5.12e-3 ± 0.08e-3 vs 5.07e-3 (z = 0.55). A depth-0 robot model is
    # used: its Eq. 4 utility is smooth in b. (At depth ≥ 1 the utility jumps where the
    # robot's next argmax action changes, and pathwise gradients miss the jumps'
    # contribution to d E/dβ: measured z ≈ −3.8 there.)
    game = case["game"]
    robot0 = BayesianRobot(BeliefSpacePlanner(game, depth=0), beta_r=1.0,
                           soft_rationality=LAMBDA_R)
    seeds = list(range(300))
    st, ar, ah = _tensors(case["history"], batch=len(seeds))
    b = torch.tensor(BETA, dtype=F64, requires_grad=True)
    tr = DifferentiableTracker(robot0, num_particles=20, kappa=200.0)
    _, lz, _ = tr.run(st, ar, ah, [torch.Generator().manual_seed(s) for s in seeds], beta_r=b)
    z = lz[:, -1].exp().view(10, 30)
    batch_means = torch.stack([torch.autograd.grad(z[k].mean(), b, retain_graph=True)[0]
                               for k in range(10)])
    mean, se = float(batch_means.mean()), float(batch_means.std() / math.sqrt(10))
    h = 0.05
    zs = []
    for beta in (BETA - h, BETA + h):
        tr = DifferentiableTracker(robot0, num_particles=20, kappa=200.0)
        with torch.no_grad():
            _, lz2, _ = tr.run(st, ar, ah, [torch.Generator().manual_seed(s) for s in seeds],
                               beta_r=beta)
        zs.append(float(lz2[:, -1].exp().mean()))
    fd = (zs[1] - zs[0]) / (2 * h)
    assert abs(mean - fd) < 3 * se, (mean, se, fd)
    assert abs(fd) > 10 * se  # not vacuous


# ============================================================ forward = stock tracker
@pytest.mark.parametrize("backend", ["fused", "pyro"])
@pytest.mark.parametrize("kappa", [None, 200.0])
@pytest.mark.parametrize("prior", ["flat", "atoms"])
def test_forward_pass_equals_stock_tracker(case, backend, kappa, prior):
    # same generators → the same particles, weights, estimates and log-evidence as the
    # stock BeliefTracker: the stop-gradient trick leaves the forward pass unchanged
    robot = case["robot"]
    atoms = case["atoms"] if prior == "atoms" else None
    history = _history(seed=3)
    out = {}
    for cls in (BeliefTracker, DifferentiableTracker):
        tr = cls(robot, num_particles=16, kappa=kappa, backend=backend)
        gens = [torch.Generator().manual_seed(s) for s in (4, 5)]
        tr.reset(gens, atoms=atoms)
        est, lz, ess = [], [], []
        for s, a_r, a_h in history:
            est.append(tr.observe(torch.full((2,), s), torch.full((2,), a_r)))
            lz.append(tr.log_evidence.clone())
            ess.append(tr.ess.clone())
            tr.record_human_action(torch.full((2,), a_h))
        out[cls] = [torch.stack(x).detach() for x in (est, lz, ess)]
    for a, b in zip(out[BeliefTracker], out[DifferentiableTracker]):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-12)


def test_soft_resampling_keeps_the_evidence_unbiased(case):
    # ancestors a ~ q = α w̄ + (1 − α)/N reweighted by w̄_a / q_a: E_q[w̄_a / q_a] = 1, so
    # E[Ẑ] = Z exactly at any N. N = 4 over 400 seeds: measured z = −0.70 (bound 3 s.e.:
    # fails with probability ≈ 0.3 % for a fresh set of seeds). Without the 1 / q_a the
    # mean Ẑ is 0.00018 against Z = 0.0080 (z ≈ −185)
    z_exact = math.exp(case["log_z"])
    seeds = range(400)
    st, ar, ah = _tensors(case["history"], batch=len(seeds))
    tr = DifferentiableTracker(case["robot"], num_particles=4, kappa=None, resampling="soft")
    with torch.no_grad():
        _, lz, _ = tr.run(st, ar, ah, [torch.Generator().manual_seed(s) for s in seeds],
                          beta_r=BETA, atoms=case["atoms"])
    z = lz[:, -1].exp()
    se = float(z.std() / math.sqrt(len(z)))
    assert abs(float(z.mean()) - z_exact) < 3 * se, (float(z.mean()), se, z_exact)
    assert se < 0.05 * z_exact  # precise enough to mean something


def test_soft_resampling_is_an_option_not_the_default(case):
    tr = DifferentiableTracker(case["robot"], num_particles=8, kappa=None)
    assert tr.resampling == "scibior-wood"
    lz, g = _smc_grads(case, n=16, seeds=range(4), resampling="soft")
    assert torch.isfinite(lz).all() and torch.isfinite(g).all()
    with pytest.raises(ValueError, match="resampling"):
        DifferentiableTracker(case["robot"], resampling="multinomial")


# ============================================================ reparameterised jitter
def test_reparam_dirichlet_draws_equal_stock_and_have_the_implicit_gradient():
    conc = torch.tensor([[2.0, 3.0, 0.5], [1.0, 1.0, 4.0]], dtype=F64)
    gens = lambda: [torch.Generator().manual_seed(s) for s in (0, 1)]  # noqa: E731
    x_stock = _SeededDirichlet(conc, gens()).sample((3,))
    alpha = conc.clone().requires_grad_(True)
    x = ReparamSeededDirichlet(alpha, gens()).rsample((3,))
    torch.testing.assert_close(x.detach(), x_stock, rtol=0, atol=0)
    # ∂E[x_0]/∂α = ∂(α_0 / Σα)/∂α: the mean of the pathwise gradients over many draws
    # (4000 per row, sd of the mean ≈ 0.005) matches it within 0.03
    xs = ReparamSeededDirichlet(alpha, gens()).rsample((4000,))
    (g,) = torch.autograd.grad(xs[..., 0].mean(0).sum(), alpha)
    a0 = conc.sum(-1, keepdim=True)
    exact = -conc[:, :1] / a0**2 * torch.ones_like(conc)
    exact[:, 0] += 1 / a0[:, 0]
    torch.testing.assert_close(g, exact, rtol=0, atol=0.03)
    assert ReparamSeededDirichlet.has_rsample
