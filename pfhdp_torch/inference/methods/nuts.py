"""NUTS (Pyro) on the unconstrained coordinates, potential −log p(v, D) of :mod:`.objective`.

``num_chains`` chains are run one after the other from over-dispersed starts (each prior
location plus ½ prior sd of noise); rank-normalised split R̂ and bulk/tail ESS per
coordinate from ArviZ. Summaries are the draws' (mean, sd, 5 %/95 % quantiles of each
constrained value); the point is the draw of highest log density among up to 200 evenly
spaced ones.
"""

from __future__ import annotations

import warnings

import torch

from ...errors import FitError
from .objective import Objective, correlation, draw_summary
from .result import ParamPosterior

__all__ = ["MIN_NUTS_SAMPLES", "fit_nuts", "run_chain"]

#: fewest draws per chain: ArviZ's R̂ and ESS need at least 4
MIN_NUTS_SAMPLES = 4


def fit_nuts(obj: Objective, *, num_warmup: int = 500, num_samples: int = 500,
             num_chains: int = 4, seed: int = 0, max_tree_depth: int = 8,
             progress=None) -> ParamPosterior:
    """NUTS with step-size and (diagonal) mass-matrix adaptation on −log p(v, D)."""
    import pyro

    if num_samples < MIN_NUTS_SAMPLES:
        raise FitError(f"NUTS needs at least {MIN_NUTS_SAMPLES} draws per chain for R̂ and "
                       f"the ESS, got {num_samples}")

    def potential(p):
        return -obj.log_joint(p["v"])

    g = torch.Generator().manual_seed(seed)
    prior_sd = torch.ones(obj.dim, dtype=torch.float64)
    for n in obj.names:
        prior_sd[obj.index(n)] = obj.priors[n].scale
    chains, divergences, steps = [], 0, []
    total = num_chains * (num_warmup + num_samples)
    for c in range(num_chains):
        pyro.set_rng_seed((seed * 1000 + c) % 2**32)
        start = obj.start() + 0.5 * prior_sd * torch.randn(obj.dim, generator=g,
                                                          dtype=torch.float64)
        draws_c, div, step = run_chain(potential, start, num_warmup=num_warmup,
                                       num_samples=num_samples, max_tree_depth=max_tree_depth,
                                       progress=progress, done=c * (num_warmup + num_samples),
                                       total=total)
        chains.append(draws_c)
        divergences += div
        steps.append(step)
    stacked = torch.stack(chains)  # [chain, draw, dim]
    draws = stacked.reshape(-1, obj.dim)
    sub = draws[torch.linspace(0, draws.shape[0] - 1, min(200, draws.shape[0])).long()]
    with torch.no_grad():
        lp = torch.stack([obj.log_joint(v) for v in sub])
    point = sub[int(lp.argmax())]
    idx = obj.param_coords()
    params = {n: draw_summary(obj.specs[n], draws[:, i], float(point[i]))
              for n, i in zip(obj.names, idx)}
    cov = torch.atleast_2d(torch.cov(draws.T))
    diag = {"num_chains": num_chains, "num_warmup": num_warmup, "num_samples": num_samples,
            "divergences": divergences, "step_size": steps}
    diag.update(_chain_diagnostics(stacked, obj.coord_names))
    notes = []
    worst = max((r for r in diag["r_hat"].values() if r is not None), default=None)
    if worst is None:
        notes.append("R̂ needs at least 2 chains; none is reported")
    elif worst > 1.01:
        notes.append(f"R̂ = {worst:.3f} > 1.01: the NUTS chains disagree; run longer")
    if divergences:
        notes.append(f"{divergences} divergent NUTS transitions")
    thin = draws[torch.randperm(draws.shape[0], generator=g)[:32]]
    theta_post = torch.stack([obj.theta_posterior(v) for v in thin]).mean(0)
    return ParamPosterior(method="nuts", names=obj.names, coord_names=obj.coord_names,
                          params=params, correlation=correlation(cov[idx][:, idx]), cov=cov,
                          point=point, draws=draws, theta_posterior=theta_post,
                          persons=obj.person_summary(draws), diagnostics=diag,
                          notes=notes + obj.undefined_note())


def run_chain(potential, start: torch.Tensor, *, num_warmup: int, num_samples: int,
              max_tree_depth: int = 8, progress=None, done: int = 0, total: int = 0):
    """One NUTS chain on ``potential({"v": v}) -> 0-d`` from ``start [dim]`` (step size and
    diagonal mass matrix adapted in the warm-up); ``progress(done + i, total, None)`` after
    every step. Returns ``(draws [num_samples, dim] float64, divergences, step size)``."""
    from pyro.infer.mcmc import MCMC, NUTS

    kernel = NUTS(potential_fn=potential, adapt_step_size=True, adapt_mass_matrix=True,
                  max_tree_depth=max_tree_depth)

    def hook(kernel, samples, stage, i):
        if progress is not None:
            progress(done + i + 1 + (num_warmup if stage == "Sample" else 0), total, None)

    mcmc = MCMC(kernel, num_samples=num_samples, warmup_steps=num_warmup,
                initial_params={"v": start}, disable_progbar=True, hook_fn=hook)
    mcmc.run()
    draws = mcmc.get_samples()["v"].detach().to(torch.float64).reshape(num_samples, -1)
    div = len(mcmc.diagnostics().get("divergences", {}).get("chain 0", []))
    return draws, div, float(kernel.step_size)


def _chain_diagnostics(x: torch.Tensor, names) -> dict:
    """R̂ (``None`` with one chain) and bulk/tail ESS per coordinate, ``x [chain, draw, dim]``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    arr = x.detach().cpu().numpy()
    out = {"r_hat": {}, "ess_bulk": {}, "ess_tail": {}}
    for j, n in enumerate(names):
        a = arr[..., j]
        out["r_hat"][n] = float(az.rhat(a)) if a.shape[0] > 1 else None
        out["ess_bulk"][n] = float(az.ess(a, method="bulk"))
        out["ess_tail"][n] = float(az.ess(a, method="tail"))
    return out
