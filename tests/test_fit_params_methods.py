"""The fitting methods over named parameters (inference/methods/) against exact posteriors.

Every method runs on small analytic likelihoods with the likelihood interface
(tests/reference/analytic_lik.py) whose posterior is known: a linear-Gaussian one (the
posterior of two correlated weights is exactly Gaussian) and a Poisson mixture over two
positive parameters with θ̂ summed out (non-Gaussian; brute-force quadrature on a fine grid
written independently in NumPy).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize
from scipy.special import gammaln, logsumexp

from pfhdp_torch.errors import FitError
from pfhdp_torch.inference.methods import Objective, run_method
from pfhdp_torch.inference.methods.hierarchical import PersonLayout
from pfhdp_torch.inference.params import Prior
from tests.reference.analytic_lik import (
    LinearGaussianLik,
    PoissonMixtureLik,
    brute_force_moments,
    quantile,
)

Z90 = 1.6448536269514722


@pytest.fixture(scope="module")
def gauss():
    g = torch.Generator().manual_seed(0)
    x = 1.5 + torch.randn(20, generator=g, dtype=torch.float64)
    y = 0.7 - 1.2 * x + 0.5 * torch.randn(20, generator=g, dtype=torch.float64)
    lik = LinearGaussianLik(x, y, 0.5)
    pri = {"reward.a": Prior("Normal", 0.0, 2.0), "reward.b": Prior("Normal", 0.3, 1.5)}
    mean, cov = lik.exact_posterior(pri)
    return Objective(lik, pri), mean, cov


def _data_poisson(n=30, seed=1):
    rng = np.random.default_rng(seed)
    x, z = rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    theta = rng.random(n) < 0.4
    y = rng.poisson((1.5 * x + 0.8 * z) * np.where(theta, 2.0, 1.0))
    return x, z, y


PRI_P = {"beta": Prior("LogNormal", 0.0, 1.0),
         "robot.soft_rationality": Prior("LogNormal", 0.2, 0.8)}


def _np_log_post(x, z, y):
    """log p(u₁ = log β, u₂ = log λ, D) in NumPy (the reference, written apart from the
    package): LogNormal priors as Normals on u, Poisson rates (β x + λ z) c_θ, θ summed."""
    def f(u1, u2):
        b, lam = np.exp(u1)[..., None], np.exp(u2)[..., None]
        lp = -0.5 * (u1 / 1.0) ** 2 - 0.5 * ((u2 - 0.2) / 0.8) ** 2 - math.log(0.8) \
            - math.log(2 * math.pi)
        mu = b * x + lam * z  # [..., trace]
        ll0 = y * np.log(mu) - mu - gammaln(y + 1) + math.log(0.6)
        ll1 = y * np.log(2 * mu) - 2 * mu - gammaln(y + 1) + math.log(0.4)
        return lp + logsumexp(np.stack([ll0, ll1]), axis=0).sum(-1)
    return f


@pytest.fixture(scope="module")
def poisson():
    x, z, y = _data_poisson()
    obj = Objective(PoissonMixtureLik(x, z, y), PRI_P)
    f = _np_log_post(x, z, y)
    axes = [np.linspace(-1.5, 2.0, 500), np.linspace(-4.0, 1.5, 500)]
    mean, cov, cdfs, best = brute_force_moments(f, axes)
    res = minimize(lambda u: -f(np.array(u[0]), np.array(u[1])), best, method="Nelder-Mead",
                   options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 5000})
    mode = res.x
    h = 1e-4
    H = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * h, np.eye(2)[j] * h
            H[i, j] = (f(*(mode + ei + ej)) - f(*(mode + ei - ej)) - f(*(mode - ei + ej))
                       + f(*(mode - ei - ej))) / (4 * h * h)
    return {"obj": obj, "f": f, "mean": mean, "cov": cov, "cdfs": cdfs, "mode": mode,
            "laplace_cov": np.linalg.inv(-H), "x": x, "z": z, "y": y}


# ------------------------------------------------------------------ Gaussian: exact answers
def test_map_laplace_exact_on_gaussian_posterior(gauss):
    """Normal priors, Gaussian likelihood: the posterior is N(mean, cov) exactly, so the
    Laplace approximation is exact (mode, sd, interval, correlation)."""
    obj, mean, cov = gauss
    r = run_method(obj, "map")
    sd = cov.diagonal().sqrt()
    for j, n in enumerate(obj.names):
        p = r.params[n]
        assert p["mode"] == pytest.approx(float(mean[j]), abs=1e-8)
        assert p["sd"] == pytest.approx(float(sd[j]), rel=1e-5)
        assert p["lo"] == pytest.approx(float(mean[j] - Z90 * sd[j]), abs=1e-5)
        assert p["hi"] == pytest.approx(float(mean[j] + Z90 * sd[j]), abs=1e-5)
    rho = float(cov[0, 1] / sd.prod())
    assert rho < -0.5  # the two weights are strongly correlated
    assert float(r.correlation[0, 1]) == pytest.approx(rho, abs=1e-5)
    assert r.diagnostics["converged"]


def test_grid_exact_on_gaussian_posterior(gauss):
    obj, mean, cov = gauss
    r = run_method(obj, "grid")
    sd = cov.diagonal().sqrt()
    for j, n in enumerate(obj.names):
        p = r.params[n]
        assert p["mean"] == pytest.approx(float(mean[j]), abs=2e-3 * float(sd[j]))
        assert p["sd"] == pytest.approx(float(sd[j]), rel=2e-3)
        assert p["lo"] == pytest.approx(float(mean[j] - Z90 * sd[j]), abs=1e-2 * float(sd[j]))
        assert p["hi"] == pytest.approx(float(mean[j] + Z90 * sd[j]), abs=1e-2 * float(sd[j]))
    assert float(r.correlation[0, 1]) == pytest.approx(float(cov[0, 1] / sd.prod()), abs=2e-3)


def test_svi_multivariate_guide_recovers_gaussian_posterior(gauss):
    """The multivariate normal guide contains the exact posterior: SVI reaches it, up to
    the optimiser's noise (means within 0.1 sd, sds within 10 %, correlation within 0.05);
    a mean-field guide could not reach the correlation (−0.8)."""
    obj, mean, cov = gauss
    r = run_method(obj, "svi", num_steps=1000)
    sd = cov.diagonal().sqrt()
    for j, n in enumerate(obj.names):
        assert r.params[n]["mean"] == pytest.approx(float(mean[j]), abs=0.1 * float(sd[j]))
        assert r.params[n]["sd"] == pytest.approx(float(sd[j]), rel=0.1)
    assert float(r.correlation[0, 1]) == pytest.approx(float(cov[0, 1] / sd.prod()), abs=0.05)


def test_map_any_number_of_parameters():
    """Three correlated weights (a polynomial regression): Laplace = the exact Gaussian."""
    g = torch.Generator().manual_seed(3)
    x = torch.rand(25, generator=g, dtype=torch.float64) * 2

    class Poly(LinearGaussianLik):
        def log_lik_table(self, values, *, seed=0):
            a, b, c = (values[n] for n in self.param_names)
            r = (self.y - a - b * self.x - c * self.x ** 2) / self.sigma
            return (-0.5 * r * r - math.log(self.sigma) - 0.5 * math.log(2 * math.pi))[:, None]

    y = 1 - x + 0.5 * x ** 2 + 0.3 * torch.randn(25, generator=g, dtype=torch.float64)
    names = ("reward.a", "reward.b", "reward.c")
    lik = Poly(x, y, 0.3, names=names)
    pri = {n: Prior("Normal", 0.0, 3.0) for n in names}
    r = run_method(Objective(lik, pri), "map")
    X = torch.stack([torch.ones_like(x), x, x * x], 1)
    prec = torch.eye(3, dtype=torch.float64) / 9 + X.T @ X / 0.09
    cov = torch.linalg.inv(prec)
    mean = cov @ (X.T @ y / 0.09)
    for j, n in enumerate(names):
        assert r.params[n]["mode"] == pytest.approx(float(mean[j]), abs=1e-7)
        assert r.params[n]["sd"] == pytest.approx(float(cov[j, j].sqrt()), rel=1e-5)
    sd = cov.diagonal().sqrt()
    assert torch.allclose(r.correlation, cov / (sd[:, None] * sd), atol=1e-5)


# ------------------------------------------------------------------ Poisson mixture: quadrature
def test_map_laplace_against_brute_force(poisson):
    """The MAP is the mode of the log density of u = (log β, log λ) (found apart by
    Nelder–Mead on the NumPy density) and its covariance the inverse negative Hessian
    there (NumPy second differences)."""
    r = run_method(poisson["obj"], "map")
    mode, lc = poisson["mode"], poisson["laplace_cov"]
    for j, n in enumerate(poisson["obj"].names):
        p = r.params[n]
        assert math.log(p["mode"]) == pytest.approx(mode[j], abs=1e-5)
        s = math.sqrt(lc[j, j])
        assert math.log(p["lo"]) == pytest.approx(mode[j] - Z90 * s, abs=1e-4)
        assert math.log(p["hi"]) == pytest.approx(mode[j] + Z90 * s, abs=1e-4)
        mean = math.exp(mode[j] + s * s / 2)  # LogNormal mean, sd
        assert p["mean"] == pytest.approx(mean, rel=1e-4)
        assert p["sd"] == pytest.approx(mean * math.sqrt(math.expm1(s * s)), rel=1e-3)
    rho = lc[0, 1] / math.sqrt(lc[0, 0] * lc[1, 1])
    assert rho < -0.3
    assert float(r.correlation[0, 1]) == pytest.approx(rho, abs=1e-3)


def test_grid_against_brute_force(poisson):
    """Two-parameter grid quadrature = the fine brute-force quadrature: means, sds and 90 %
    quantiles of β and λ, the correlation of (log β, log λ)."""
    obj = poisson["obj"]
    r = run_method(obj, "grid", size=81)
    f = poisson["f"]
    axes = [np.linspace(-1.5, 2.0, 500), np.linspace(-4.0, 1.5, 500)]
    mesh = np.meshgrid(*axes, indexing="ij")
    w = np.exp(f(*mesh) - f(*mesh).max())
    w /= w.sum()
    for j, n in enumerate(obj.names):
        xj = np.exp(mesh[j])
        m = float((w * xj).sum())
        sd = math.sqrt(float((w * (xj - m) ** 2).sum()))
        p = r.params[n]
        assert p["mean"] == pytest.approx(m, abs=0.01 * sd)
        assert p["sd"] == pytest.approx(sd, rel=0.01)
        ax, cdf = poisson["cdfs"][j]
        su = math.sqrt(poisson["cov"][j, j])
        assert math.log(p["lo"]) == pytest.approx(quantile(ax, cdf, 0.05), abs=0.02 * su)
        assert math.log(p["hi"]) == pytest.approx(quantile(ax, cdf, 0.95), abs=0.02 * su)
    c = poisson["cov"]
    assert float(r.correlation[0, 1]) == pytest.approx(c[0, 1] / math.sqrt(c[0, 0] * c[1, 1]),
                                                       abs=0.01)
    # θ̂ posterior: the grid's mass-weighted average is a distribution per trace
    assert torch.allclose(r.theta_posterior.sum(-1), torch.ones(30, dtype=torch.float64))


def test_nuts_moments_within_mc_error(poisson):
    """NUTS means of u = (log β, log λ) within 4 Monte-Carlo standard errors
    (posterior sd / √ESS) of the brute-force means, sds within 15 %."""
    obj = poisson["obj"]
    r = run_method(obj, "nuts", num_warmup=300, num_samples=400, num_chains=2, seed=0)
    for j, n in enumerate(obj.names):
        u = r.draws[:, obj.index(n)]
        sd = math.sqrt(poisson["cov"][j, j])
        ess = r.diagnostics["ess_bulk"][n]
        assert float(u.mean()) == pytest.approx(poisson["mean"][j], abs=4 * sd / math.sqrt(ess))
        assert float(u.std()) == pytest.approx(sd, rel=0.15)
        assert r.diagnostics["r_hat"][n] < 1.05


def test_svi_against_brute_force(poisson):
    """The Gaussian guide on u = (log β, log λ): its mean within 0.15 posterior sd of the
    brute-force mean; as the ELBO's maximiser over Gaussians its ELBO is at least the
    Laplace Gaussian's (both estimated with the same 4000 standard-normal draws, within 3
    MC s.e.); its sds within 25 % (reverse-KL fits shrink a skewed posterior's spread:
    measured 0.225 against the exact 0.278 for log λ)."""
    obj = poisson["obj"]
    r = run_method(obj, "svi", num_steps=600, seed=1)
    for j, n in enumerate(obj.names):
        sd = math.sqrt(poisson["cov"][j, j])
        assert float(r.point[obj.index(n)]) == pytest.approx(poisson["mean"][j], abs=0.15 * sd)
        assert math.sqrt(float(r.cov[j, j])) == pytest.approx(sd, rel=0.25)
    lap = run_method(obj, "map", num_draws=10)
    z = torch.randn(4000, 2, generator=torch.Generator().manual_seed(5), dtype=torch.float64)

    def elbo(mu, cov):
        L = torch.linalg.cholesky(cov)
        with torch.no_grad():
            lp = torch.stack([obj.log_joint(mu + L @ e) for e in z])
        ent = float(L.diagonal().log().sum()) + math.log(2 * math.pi * math.e)  # k = 2
        return float(lp.mean()) + ent, float(lp.std()) / math.sqrt(len(z))

    e_svi, se_svi = elbo(r.point, r.cov)
    e_lap, se_lap = elbo(lap.point, lap.cov)
    assert e_svi >= e_lap - 3 * math.hypot(se_svi, se_lap)


# ------------------------------------------------------------------ per person
def test_person_layout_log_prior_is_the_hierarchical_density():
    """m ~ N(μ, σ), s ~ HalfNormal(τ) (with the Jacobian of log s), z ~ N(0, 1)."""
    lay = PersonLayout("beta", 3, Prior("LogNormal", 0.4, 0.7), hyper_scale=0.8)
    w = torch.tensor([0.3, -0.5, 0.2, -1.1, 0.7], dtype=torch.float64)
    s = math.exp(-0.5)
    want = (torch.distributions.Normal(0.4, 0.7).log_prob(torch.tensor(0.3))
            + torch.distributions.HalfNormal(0.8).log_prob(torch.tensor(s)) - 0.5
            + torch.distributions.Normal(0.0, 1.0).log_prob(w[2:]).sum())
    assert float(lay.log_prior(w)) == pytest.approx(float(want), abs=1e-6)
    assert torch.allclose(lay.person_u(w), 0.3 + s * w[2:])


def test_per_person_nuts_against_brute_force():
    """β per person (2 people, λ_R fixed at 1) under the hierarchical prior: NUTS means of
    m and of each person's log β within 4 MC s.e. of 4-D quadrature over (m, log s, z₁, z₂)."""
    x, z, y = _data_poisson(n=12, seed=5)
    person = torch.tensor([0] * 6 + [1] * 6)
    y = y.copy()
    y[6:] = np.random.default_rng(9).poisson(0.3 * x[6:] + z[6:])  # person 2: β ≈ 0.3
    lik = PoissonMixtureLik(x, z, y, names=("beta",))
    obj = Objective(lik, {"beta": Prior("LogNormal", 0.0, 1.0)}, per_person=("beta",),
                    person_index=person, person_names=["p1", "p2"])
    r = run_method(obj, "nuts", num_warmup=250, num_samples=400, num_chains=2, seed=2)
    pi = person.numpy()

    def logp(m, ls, z1, z2):
        s = np.exp(ls)
        lp = (-0.5 * m ** 2 + 0.5 * math.log(2 / math.pi) - 0.5 * s ** 2 + ls
              - 0.5 * z1 ** 2 - 0.5 * z2 ** 2)
        b = np.exp(np.stack([m + s * z1, m + s * z2], -1))[..., pi]  # [..., trace]
        mu = b * x + z
        ll0 = y * np.log(mu) - mu - gammaln(y + 1) + math.log(0.6)
        ll1 = y * np.log(2 * mu) - 2 * mu - gammaln(y + 1) + math.log(0.4)
        return lp + logsumexp(np.stack([ll0, ll1]), axis=0).sum(-1)

    axes = [np.linspace(-2, 2, 36), np.linspace(-6, 1.5, 36), np.linspace(-4, 4, 36),
            np.linspace(-4, 4, 36)]
    mesh = np.meshgrid(*axes, indexing="ij")
    lp = logp(*mesh)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    want = {"beta.loc": (w * mesh[0]).sum()}
    for j in (1, 2):
        u = mesh[0] + np.exp(mesh[1]) * mesh[1 + j]
        want[f"p{j}"] = ((w * u).sum(), math.sqrt((w * (u - (w * u).sum()) ** 2).sum()))
    sd_m = math.sqrt((w * (mesh[0] - want["beta.loc"]) ** 2).sum())
    m_draws = r.draws[:, obj.index("beta")]
    ess = r.diagnostics["ess_bulk"]["beta.loc"]
    assert float(m_draws.mean()) == pytest.approx(want["beta.loc"], abs=4 * sd_m / math.sqrt(ess))
    person_u = obj.person_draws(r.draws)["beta"]
    for j in (1, 2):
        mean, sd = want[f"p{j}"]
        assert float(person_u[:, j - 1].mean()) == pytest.approx(mean, abs=4 * sd / math.sqrt(200))
    assert set(r.persons["beta"]) == {"p1", "p2"}
    assert r.persons["beta"]["p1"]["mode"] > r.persons["beta"]["p2"]["mode"]


# ------------------------------------------------------------------ refusals
def test_grid_refuses_three_parameters_and_per_person(gauss, poisson):
    lik = LinearGaussianLik([1.0, 2.0], [0.0, 1.0], 1.0, names=("reward.a", "reward.b",
                                                                  "reward.c"))
    obj = Objective(lik, {n: Prior("Normal", 0, 1) for n in lik.param_names})
    with pytest.raises(FitError, match="one or two parameters, got 3"):
        run_method(obj, "grid")
    pp = Objective(poisson["obj"].lik, PRI_P, per_person=("beta",),
                   person_index=torch.zeros(30, dtype=torch.long), person_names=["p"])
    with pytest.raises(FitError, match="per-person"):
        run_method(pp, "grid")


def test_objective_refusals(poisson):
    lik = poisson["obj"].lik
    with pytest.raises(FitError, match="no prior for"):
        Objective(lik, {"beta": PRI_P["beta"]})
    with pytest.raises(FitError, match="not fitted"):
        Objective(lik, PRI_P, per_person=("reward.x",))
    with pytest.raises(FitError, match="method must be one of"):
        run_method(poisson["obj"], "mcmc")


# ------------------------------------------------------------------ the real likelihood
@pytest.fixture(scope="module")
def tiles():
    """A 3 × 5 maze with one tile type (cost 2), slip 0.1, depth 0: 30 Boltzmann walks."""
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.envs.maze import boltzmann_walks
    from pfhdp_torch.inference import TraceSet

    cfg = parse_model({"name": "tiles", "game": {
        "env": "maze-v0", "layout": ["S.aa.", ".#a#.", "..a.G"], "slip": 0.1,
        "tile_costs": {"a": 2.0}}, "human": {"depth": 0}})
    game = cfg.build_game(torch.float64)
    g = torch.Generator().manual_seed(3)
    trs = boltzmann_walks(game, 1.5, depth=0, num_walks=30, max_steps=20, generator=g,
                          model="tiles", prefix="w", person=None)
    return cfg, TraceSet(trs, game)


def test_methods_on_the_real_likelihood_beta_alone_equal_fit_beta(tiles):
    """β alone through the likelihood layer: the methods' MAP/Laplace and grid give
    fit-beta's numbers (an independent implementation of the same posterior)."""
    from pfhdp_torch.inference import fit_beta
    from pfhdp_torch.inference.likelihoods import build_likelihood

    cfg, ts = tiles
    obj = Objective(build_likelihood(ts, cfg, ("beta",)), {"beta": Prior("LogNormal", 0, 1)})
    for method in ("map", "grid"):
        ref = fit_beta(ts, cfg, method=method)
        p = run_method(obj, method).params["beta"]
        tol = 1e-5 if method == "map" else 2e-3
        assert p["mode" if method == "map" else "mean"] == pytest.approx(
            ref.beta if method == "map" else ref.beta_mean, rel=tol)
        assert p["lo"] == pytest.approx(ref.beta_lo, rel=tol)
        assert p["hi"] == pytest.approx(ref.beta_hi, rel=tol)


def test_laplace_on_the_real_likelihood_two_parameters(tiles):
    """β and a tile cost through value iteration: at the MAP the gradient vanishes and the
    Laplace covariance is the inverse of the Hessian from second differences of the log
    density's values (no autograd), within 1 %."""
    from pfhdp_torch.inference.likelihoods import build_likelihood

    cfg, ts = tiles
    lik = build_likelihood(ts, cfg, ("beta", "reward.tile_cost.a"))
    obj = Objective(lik, {"beta": Prior("LogNormal", 0, 1),
                          "reward.tile_cost.a": Prior("Normal", 2.0, 1.0)})
    r = run_method(obj, "map", num_draws=10)
    v = r.point
    assert float(obj.value_and_grad(v)[1].abs().max()) < 1e-6
    h = 1e-3
    f = [[float(obj.log_joint(v + torch.tensor([i * h, j * h], dtype=torch.float64)))
          for j in (-1, 0, 1)] for i in (-1, 0, 1)]
    H = torch.tensor([[f[2][1] - 2 * f[1][1] + f[0][1], (f[2][2] - f[2][0] - f[0][2] + f[0][0]) / 4],
                      [0.0, f[1][2] - 2 * f[1][1] + f[1][0]]], dtype=torch.float64) / h ** 2
    H[1, 0] = H[0, 1]
    cov = torch.linalg.inv(-H)
    assert torch.allclose(r.cov, cov, rtol=1e-2, atol=1e-4 * float(cov.diagonal().max()))
    assert float(r.correlation[0, 1]) != pytest.approx(0.0, abs=0.05)  # correlated


def test_laplace_steps_over_jumps_finer_than_half_an_sd(gauss):
    """A log density with a fine ripple (1e-5 sin(10⁴ a): invisible in the values, but its
    curvature, 10³, swamps the posterior's, ~25) — as a particle tracker's resampling
    makes it under fixed random numbers: the Hessian over ± half an sd recovers the exact
    sds (within 5 %) and a note says the density is not smooth; a smooth density gets no
    such note (the Gaussian tests above)."""
    obj, mean, cov = gauss

    class Rippled(LinearGaussianLik):
        def log_lik_table(self, values, *, seed=0):
            t = super().log_lik_table(values, seed=seed)
            return t + 1e-5 * torch.sin(1e4 * values["reward.a"]) / self.num_traces

    lik = obj.lik
    r = run_method(Objective(Rippled(lik.x, lik.y, lik.sigma), obj.priors), "map")
    assert any("not smooth" in n for n in r.notes)
    sd = cov.diagonal().sqrt()
    for j, n in enumerate(obj.names):
        assert r.params[n]["sd"] == pytest.approx(float(sd[j]), rel=0.05)
    assert not any("not smooth" in n for n in run_method(obj, "map").notes)


class _TwoBumps:
    """One signed weight w, log-likelihood log(0.05 e^{−w²/(2·0.4²)} + e^{−(w−3)²/2}) (one
    trace, |Θ| = 1): a local mode at the prior's location 0 (where Newton starts) and
    the global one at 3 — the shape of an observer's cost, whose likelihood has a
    local mode at the guesses' tie w = 0 (docs/teaching.md)."""

    dtype = torch.float64
    tracker_description = "none (analytic)"
    param_names = ("reward.w",)
    num_traces = 1

    def defaults(self):
        return {"reward.w": 0.0}

    def log_lik_table(self, values, *, seed=0):
        w = values["reward.w"]
        comp = torch.stack([math.log(0.05) - 0.5 * (w / 0.4) ** 2,
                            -0.5 * (w - 3.0) ** 2])
        return torch.logsumexp(comp, 0).reshape(1, 1)

    def log_marginal(self, table):
        return table[:, 0]

    def theta_posterior(self, table):
        return torch.ones_like(table)

    def tracker_log_lik(self, values, seeds):
        return self.log_marginal(self.log_lik_table(values))[None].expand(len(seeds), -1)


def test_map_starts_from_the_best_scanned_point_not_a_local_mode():
    """With the prior Normal(0, 2) the MAP of the two-bump likelihood is near 2.4 (the
    brute-force maximum of the log joint on a fine grid); Newton from the prior's
    location alone stays at the local mode near 0. (Fails when find_mode starts at
    obj.start() instead of scan_start(obj), tried.)"""
    from pfhdp_torch.inference.methods.laplace import find_mode, scan_start

    obj = Objective(_TwoBumps(), {"reward.w": Prior("Normal", 0.0, 2.0)})
    grid = torch.linspace(-2, 6, 8001, dtype=torch.float64)
    with torch.no_grad():
        lj = torch.stack([obj.log_joint(g.reshape(1)) for g in grid[::10]])
    best = float(grid[::10][int(lj.argmax())])
    v, _, ok, _ = find_mode(obj)
    assert ok and float(v[0]) == pytest.approx(best, abs=0.02)
    assert float(scan_start(obj)[0]) == pytest.approx(2.0)  # loc + 1 sd: the best scanned
    local, _, _, _ = find_mode(obj, obj.start())  # the prior's location: the local mode
    assert abs(float(local[0])) < 0.5
