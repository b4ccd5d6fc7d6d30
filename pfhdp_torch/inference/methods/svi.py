"""Stochastic variational inference with a multivariate normal guide (Pyro).

The Pyro model has one site ``v`` (an improper flat base measure on R^dim) and the factor
log p(v, D) of :mod:`.objective`; :class:`~pyro.infer.autoguide.AutoMultivariateNormal`
fits q(v) = N(μ, L Lᵀ) by maximising the ELBO E_q[log p(v, D)] + H[q] with Adam
(reparameterised gradients). The summaries are those of the Gaussian q (exact, no draw
noise), as for the Laplace approximation; the point is μ.
"""

from __future__ import annotations

import math

import torch

from ...errors import FitError
from .objective import Objective, correlation, gaussian_summary
from .result import ParamPosterior

__all__ = ["fit_svi"]


def fit_svi(obj: Objective, *, num_steps: int = 1000, lr: float = 0.05, num_particles: int = 4,
            num_draws: int = 1000, seed: int = 0, init: torch.Tensor | None = None,
            progress=None) -> ParamPosterior:
    """SVI with an ``AutoMultivariateNormal`` guide started at ``init`` (default the priors'
    locations) with scale 0.1; ``num_particles`` draws per ELBO estimate; Adam's ``lr``
    decays 20-fold over ``num_steps``."""
    import pyro
    import pyro.distributions as pdist
    from pyro.distributions import constraints
    from pyro.infer import SVI, Trace_ELBO
    from pyro.infer.autoguide import AutoMultivariateNormal, init_to_value
    from pyro.optim import ClippedAdam

    v0 = obj.start() if init is None else init.detach().to(torch.float64)

    def model():
        v = pyro.sample("v", pdist.ImproperUniform(constraints.real, (), (obj.dim,)))
        pyro.factor("log_joint", obj.log_joint(v))

    pyro.set_rng_seed(seed % 2**32)
    losses = []
    with pyro.get_param_store().scope():
        guide = AutoMultivariateNormal(model, init_loc_fn=init_to_value(values={"v": v0}),
                                       init_scale=0.1)
        optim = ClippedAdam({"lr": lr, "lrd": 0.05 ** (1 / max(num_steps, 1)),
                             "clip_norm": 10.0})
        svi = SVI(model, guide, optim, Trace_ELBO(num_particles=num_particles,
                                                  vectorize_particles=False))
        for i in range(num_steps):
            losses.append(float(svi.step()))
            if not math.isfinite(losses[-1]):
                raise FitError(f"the SVI loss became {losses[-1]} at step {i}; try a smaller lr")
            if progress is not None:
                progress(i + 1, num_steps, losses[-1])
        mu = guide.loc.detach().to(torch.float64).clone()
        # q = N(loc, L Lᵀ) with L = diag(scale) · (unit lower-triangular scale_tril)
        L = (guide.scale[..., None] * guide.scale_tril).detach().to(torch.float64)
        cov = L @ L.T
    g = torch.Generator().manual_seed(seed)
    draws = mu + torch.randn(num_draws, obj.dim, generator=g, dtype=torch.float64) @ L.T
    idx = obj.param_coords()
    params = {n: gaussian_summary(obj.specs[n], float(mu[i]), math.sqrt(float(cov[i, i])))
              for n, i in zip(obj.names, idx)}
    tail = losses[-max(1, num_steps // 10):]
    diag = {"svi_steps": num_steps, "elbo_final_mean": -sum(tail) / len(tail),
            "guide_sd": cov.diagonal().sqrt().tolist()}
    return ParamPosterior(method="svi", names=obj.names, coord_names=obj.coord_names,
                          params=params, correlation=correlation(cov[idx][:, idx]), cov=cov,
                          point=mu, draws=draws, theta_posterior=obj.theta_posterior(mu),
                          persons=obj.person_summary(draws), diagnostics=diag, elbo=losses,
                          notes=obj.undefined_note())
