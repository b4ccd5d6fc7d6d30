"""The tracker's Monte-Carlo error of a fit, from any likelihood with ``tracker_log_lik``.

At the point estimate v̂ over K tracker seeds s (the likelihood's ``seed``): the sd over
seeds of log p_s(D | x̂) = Σ_i log p_s(D_i | x̂), and of each estimate, by one Newton
step from v̂ under each seed's likelihood,

    v̂_s = v̂ + Σ ∇_v log p_s(v̂, D),

Σ the posterior covariance of the unconstrained coordinates (the Laplace (−H)⁻¹ for MAP,
the guide's or the draws' otherwise): to first order in the seed's perturbation the
estimate a fit with tracker seed s would find (a common shift of the gradients does not
change the sd). Where the Monte-Carlo shifts are not small against the posterior sd
along a curved ridge, it understates the re-fits' spread (tests/test_fit_params_cli.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .objective import Objective

__all__ = ["DEFAULT_TRACKER_SEEDS", "log_lik_spread", "tracker_mc_error"]

#: K, the tracker seeds of the Monte-Carlo error (``--tracker-seeds``): enough for its sd
#: to be known to about ±25 % (the sd of a sample sd from K normal draws is ≈ 1/√(2(K−1)))
DEFAULT_TRACKER_SEEDS = 8


def log_lik_spread(ll: torch.Tensor, seeds: Sequence[int]) -> dict:
    """``{"seeds", "log_lik", "log_lik_sd", "log_lik_trace_sd_max"}`` from per-seed
    log-likelihoods ``ll [seed, trace]`` (sds ``None`` with one seed)."""
    ll = ll.double()
    tot = ll.sum(1)
    out = {"seeds": [int(s) for s in seeds], "log_lik": [float(x) for x in tot]}
    many = len(seeds) > 1
    out["log_lik_sd"] = float(tot.std()) if many else None
    out["log_lik_trace_sd_max"] = float(ll.std(0).max()) if many else None
    return out


def tracker_mc_error(obj: Objective, point: torch.Tensor, cov: torch.Tensor,
                     seeds: Sequence[int]) -> dict:
    """The tracker's Monte-Carlo error at ``point`` ``[coord]`` (module docstring); ``cov``
    ``[coord, coord]`` the posterior covariance.

    Returns :func:`log_lik_spread`'s dictionary and ``"params_sd": {name: sd over seeds of
    the one-step estimate}`` (``None`` with one seed, 0 where the likelihood does not
    depend on the seed: an exact tracker or none).
    """
    seeds = [int(s) for s in seeds]
    with torch.no_grad():
        ll = obj.lik.tracker_log_lik(obj.values(point), seeds).double()  # [seed, trace]
    out = log_lik_spread(ll, seeds)
    if len(seeds) < 2:
        out["params_sd"] = {n: None for n in obj.names}
    elif bool((ll == ll[0]).all()):  # the likelihood does not depend on the tracker's seed
        out["params_sd"] = {n: 0.0 for n in obj.names}
    else:
        grads = torch.stack([obj.value_and_grad(point, seed=s)[1] for s in seeds])
        moved = point + grads @ cov.T  # one Newton step per seed, [seed, coord]
        out["params_sd"] = {n: float(obj.specs[n].to_constrained(moved[:, obj.index(n)]).std())
                            for n in obj.names}
    return out
