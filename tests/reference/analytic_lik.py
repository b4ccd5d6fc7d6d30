"""Small analytic likelihoods with the interface of ``pfhdp_torch.inference.likelihoods``
(``param_names``, ``defaults``, ``num_traces``, ``log_lik_table``, ``log_marginal``,
``theta_posterior``, ``tracker_log_lik``, ``tracker_description``), whose posteriors are
known by brute-force quadrature (:func:`brute_force_moments`): the exact checks of the
fitting methods.
"""

from __future__ import annotations

import math

import numpy as np
import torch


class LinearGaussianLik:
    """y_i ~ N(a + b x_i, σ²) with one θ (|Θ| = 1): under Normal priors on the signed
    weights a, b the posterior is exactly Gaussian (Laplace and a Gaussian guide are exact)
    and a, b are correlated through the mean of x."""

    dtype = torch.float64
    tracker_description = "none (analytic)"

    def __init__(self, x, y, sigma: float, names=("reward.a", "reward.b")):
        self.x = torch.as_tensor(x, dtype=torch.float64)
        self.y = torch.as_tensor(y, dtype=torch.float64)
        self.sigma = sigma
        self.param_names = tuple(names)
        self.num_traces = len(self.x)

    def defaults(self):
        return {n: 0.0 for n in self.param_names}

    def log_lik_table(self, values, *, seed=0):
        a, b = values[self.param_names[0]], values[self.param_names[1]]
        r = (self.y - a - b * self.x) / self.sigma
        return (-0.5 * r * r - math.log(self.sigma) - 0.5 * math.log(2 * math.pi))[:, None]

    def log_marginal(self, table):
        return table[:, 0]

    def theta_posterior(self, table):
        return torch.ones_like(table)

    def tracker_log_lik(self, values, seeds):
        return self.log_marginal(self.log_lik_table(values))[None].expand(len(seeds), -1)

    def exact_posterior(self, priors):
        """The Gaussian posterior of (a, b): (mean [2], cov [2, 2])."""
        X = torch.stack([torch.ones_like(self.x), self.x], 1)
        p0 = torch.diag(torch.tensor([1 / priors[n].scale ** 2 for n in self.param_names],
                                     dtype=torch.float64))
        m0 = torch.tensor([priors[n].loc for n in self.param_names], dtype=torch.float64)
        prec = p0 + X.T @ X / self.sigma ** 2
        cov = torch.linalg.inv(prec)
        return cov @ (p0 @ m0 + X.T @ self.y / self.sigma ** 2), cov


class PoissonMixtureLik:
    """Counts y_i ~ Poisson(μ_iθ) with μ_iθ = (β x_i + λ z_i) · c_θ, θ ∈ {0, 1} with prior
    (0.6, 0.4) and c = (1, 2): two positive parameters (``beta``,
    ``robot.soft_rationality``), negatively correlated (both raise the rate), θ̂ summed
    out, a non-Gaussian posterior. ``values["beta"]`` may be per trace ``[trace]``."""

    dtype = torch.float64
    tracker_description = "none (analytic)"
    param_names = ("beta", "robot.soft_rationality")

    def __init__(self, x, z, y, c=(1.0, 2.0), prior=(0.6, 0.4), names=None):
        self.x = torch.as_tensor(x, dtype=torch.float64)
        self.z = torch.as_tensor(z, dtype=torch.float64)
        self.y = torch.as_tensor(y, dtype=torch.float64)
        self.c = torch.tensor(c, dtype=torch.float64)
        self.log_prior = torch.tensor(prior, dtype=torch.float64).log()
        self.num_traces = len(self.x)
        if names is not None:
            self.param_names = tuple(names)
        self._lgy = torch.lgamma(self.y + 1)

    def defaults(self):
        return {"beta": 1.0, "robot.soft_rationality": 1.0}

    def log_lik_table(self, values, *, seed=0):
        beta = values["beta"]
        lam = values.get("robot.soft_rationality", torch.tensor(1.0, dtype=torch.float64))
        mu = (beta * self.x + lam * self.z)[:, None] * self.c  # [trace, theta]
        return self.y[:, None] * mu.log() - mu - self._lgy[:, None]

    def log_marginal(self, table):
        return torch.logsumexp(table + self.log_prior, -1)

    def theta_posterior(self, table):
        return torch.softmax(table + self.log_prior, -1)

    def tracker_log_lik(self, values, seeds):
        return self.log_marginal(self.log_lik_table(values))[None].expand(len(seeds), -1)


class SeededLik(PoissonMixtureLik):
    """The Poisson mixture with a 'tracker' whose seed moves each trace's rate by a small
    seed-dependent factor (1 + ε_is), ε ~ N(0, noise²): a stand-in with Monte-Carlo error."""

    tracker_description = "seeded analytic stand-in"

    def __init__(self, *args, noise=0.02, **kw):
        super().__init__(*args, **kw)
        self.noise = noise

    def _factor(self, seed):
        if seed is None:
            seed = 0
        g = torch.Generator().manual_seed(int(seed))
        return 1 + self.noise * torch.randn(self.num_traces, generator=g, dtype=torch.float64)

    def log_lik_table(self, values, *, seed=0):
        beta = values["beta"] * self._factor(seed)
        return super().log_lik_table({**values, "beta": beta})

    def tracker_log_lik(self, values, seeds):
        return torch.stack([self.log_marginal(self.log_lik_table(values, seed=s))
                            for s in seeds])


def brute_force_moments(log_density, axes):
    """Posterior moments by quadrature of a vectorised log density on a tensor grid.

    ``log_density(*mesh) -> array`` over ``np.meshgrid(*axes, indexing="ij")``; returns
    ``(mean [k], cov [k, k], marginal CDFs [(axis, cdf)], argmax point [k])`` of the
    coordinates (midpoint rule: every cell has equal width)."""
    mesh = np.meshgrid(*axes, indexing="ij")
    lp = log_density(*mesh)
    w = np.exp(lp - lp.max())
    w /= w.sum()
    pts = np.stack([m.ravel() for m in mesh], 1)
    mean = (w.ravel()[:, None] * pts).sum(0)
    c = pts - mean
    cov = (w.ravel()[:, None, None] * c[:, :, None] * c[:, None, :]).sum(0)
    cdfs = []
    for j in range(len(axes)):
        mj = w.sum(axis=tuple(i for i in range(len(axes)) if i != j))
        cdfs.append((axes[j], np.cumsum(mj) - 0.5 * mj))
    best = pts[int(np.argmax(lp))]
    return mean, cov, cdfs, best


def quantile(axis, cdf, q):
    """The q-quantile from a midpoint CDF on an axis (linear between points)."""
    return float(np.interp(q, cdf, axis))
