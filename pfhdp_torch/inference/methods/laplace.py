"""MAP and the Laplace approximation over any number of named parameters.

The mode v̂ of log p(v, D) in the unconstrained coordinates (:mod:`.objective`) is found by
Newton's method with backtracking (a gradient step where the Hessian is not negative
definite), H = ∇² log p(v̂, D) by central differences of autograd gradients, and the
posterior approximated by N(v̂, (−H)⁻¹). Each parameter's summary is that of
x = T(u), u ~ N(v̂_p, Σ_pp): the mode T(v̂_p) is the centre of its 90 % interval
(as ``fit-beta``'s MAP).
"""

from __future__ import annotations

import math

import torch

from ...errors import FitError, PlanningError
from .objective import Objective, correlation, gaussian_summary
from .result import ParamPosterior

__all__ = ["find_mode", "fit_map", "laplace_posterior", "scan_start"]


#: the prior sds along each shared coordinate at which :func:`scan_start` looks
SCAN_OFFSETS = (-2.0, -1.0, 1.0, 2.0)


def scan_start(obj: Objective) -> torch.Tensor:
    """A start for Newton's method: the priors' locations, then along each shared
    coordinate in turn (the others at the best so far) the best of the location ±
    1 and 2 prior sds, by the log joint (no gradients: 4 evaluations per coordinate).

    Newton from the priors' location alone can climb a local mode: e.g. an observer's
    cost at w = 0, where every guess ties and the log-likelihood has a kink whose
    one-sided slope points away from the global mode (docs/teaching.md)."""
    v = obj.start()
    with torch.no_grad():
        best = float(obj.log_joint(v))
        for s in obj.slots:
            if s.layout is not None:
                continue
            sd = obj.priors[s.name].scale
            for k in SCAN_OFFSETS:
                x = v.clone()
                x[s.start] = obj.priors[s.name].loc + k * sd
                try:
                    f = float(obj.log_joint(x))
                except PlanningError:  # e.g. a reward whose values are unbounded there
                    continue
                if math.isfinite(f) and f > best:
                    best, v = f, x
    return v


def find_mode(obj: Objective, v0: torch.Tensor | None = None, *, max_iter: int = 100,
              tol: float = 1e-7, rtol: float = 1e-3, max_step: float = 2.0, progress=None):
    """The mode of log p(v, D) by Newton's method from ``v0`` (default
    :func:`scan_start`).

    Each iteration takes g = ∇f and H = ∇²f at v; the step is (−H)⁻¹ g where −H is
    positive definite, else g / max(1, |g|) (gradient ascent), shortened to at most
    ``max_step`` in every coordinate and halved until f does not decrease.
    The Hessian is over the default step, or over half the last sd per coordinate where
    that one is not negative definite (:func:`_concave_hessian`). Converged when every
    step component is below max(``tol``, ``rtol`` · sd_j), sd_j from the last Hessian.

    Returns:
        ``(v̂ [dim], H [dim, dim] at v̂, converged, iterations)``.
    """
    v = (scan_start(obj) if v0 is None else v0.detach().to(torch.float64)).clone()
    f, g = obj.value_and_grad(v)
    if not math.isfinite(f):
        raise FitError(f"the log posterior is {f} at the start {v.tolist()}")
    converged, it = False, 0
    sd = _prior_sd(obj)
    for it in range(1, max_iter + 1):
        H = _concave_hessian(obj, v, sd)
        try:
            torch.linalg.cholesky(-H)
            step = torch.linalg.solve(-H, g)
            sd = torch.linalg.inv(-H).diagonal().clamp_min(0).sqrt()
        except RuntimeError:
            step = g / max(1.0, float(g.norm()))
        if not bool(torch.isfinite(step).all()):
            step = g / max(1.0, float(g.norm()))
        step = step * min(1.0, max_step / max(float(step.abs().max()), 1e-300))
        for _ in range(40):
            with torch.no_grad():
                f_new = float(obj.log_joint(v + step))
            if math.isfinite(f_new) and f_new >= f - 1e-12 * abs(f):
                break
            step = step / 2
        else:
            break  # no ascent step: v is a (numerical) maximum along every tried direction
        v = v + step
        f, g = obj.value_and_grad(v)
        if progress is not None:
            progress(it, max_iter, -f)
        if bool((step.abs() < torch.clamp(rtol * sd, min=tol)).all()):
            converged = True
            break
    H = obj.hessian(v)
    try:
        torch.linalg.cholesky(-H)
    except RuntimeError:
        converged = False
    return v, H, converged, it


def _prior_sd(obj: Objective) -> torch.Tensor:
    sd = torch.ones(obj.dim, dtype=torch.float64)
    for n in obj.names:
        sd[obj.index(n)] = obj.priors[n].scale
    return sd


def _wide_step(obj: Objective, sd: torch.Tensor) -> torch.Tensor:
    """Steps of half an sd per coordinate, at least the default step, at most 0.5."""
    return (0.5 * sd).clamp(min=obj.hessian_step, max=0.5)


def _concave_hessian(obj: Objective, v: torch.Tensor, sd: torch.Tensor) -> torch.Tensor:
    """The Hessian over the default step, or, where that is not negative definite (jumps
    finer than the step), over half the last known sd per coordinate."""
    H = obj.hessian(v)
    try:
        torch.linalg.cholesky(-H)
        return H
    except RuntimeError:
        return obj.hessian(v, h=_wide_step(obj, sd))


def laplace_posterior(obj: Objective, v: torch.Tensor, H: torch.Tensor
                      ) -> tuple[torch.Tensor, list[str]]:
    """Σ = (−H)⁻¹ ``[dim, dim]`` (or, where −H is not positive definite, the priors'
    variances on the diagonal, with a note)."""
    try:
        cov = torch.linalg.inv(-H)
        torch.linalg.cholesky(cov)
        return (cov + cov.T) / 2, []
    except RuntimeError:
        sd = torch.ones(obj.dim, dtype=torch.float64)
        for n in obj.names:
            sd[obj.index(n)] = obj.priors[n].scale
        return torch.diag(sd * sd), ["the log posterior is not concave at the mode; the "
                                     "intervals fall back to the priors' spread"]


#: how far (relative) the posterior sds from the Hessian over ± half an sd may differ from
#: those over the default step before the log density counts as not smooth
SMOOTH_SLACK = 0.1


def _smoothness_check(obj: Objective, v: torch.Tensor, H: torch.Tensor,
                      cov: torch.Tensor | None):
    """The Hessian again with steps of half the Laplace sd per coordinate (at least the
    default step, at most 0.5; the priors' sds where the default-step Hessian is not
    concave, ``cov=None``): a likelihood with jumps finer than that (a particle tracker's
    resampling under fixed random numbers) gives a Hessian over the default step that
    says little about the posterior's width. Where the two sets of sds differ by more
    than :data:`SMOOTH_SLACK` (or only the wide one is concave), the wide one is kept
    with a note. Returns ``(H, notes)``."""
    sd = _prior_sd(obj) if cov is None else cov.diagonal().clamp_min(0).sqrt()
    H2 = obj.hessian(v, h=_wide_step(obj, sd))
    try:
        sd2 = torch.linalg.inv(-H2).diagonal().sqrt()
        torch.linalg.cholesky(-H2)
    except RuntimeError:
        return H, []  # neither is concave: the prior's spread (laplace_posterior's note)
    if cov is not None:
        rel = ((sd2 - sd) / sd).abs()
        if bool(torch.isfinite(rel).all()) and float(rel.max()) <= SMOOTH_SLACK:
            return H, []
    return H2, [f"the log posterior is not smooth at the scale of the Hessian's default step "
                f"(posterior sds {[round(float(x), 4) for x in sd]} over ± {obj.hessian_step:g}"
                f", {[round(float(x), 4) for x in sd2]} over ± half an sd): the Laplace "
                "approximation uses the latter; --method nuts or grid gives the posterior "
                "itself"]


def fit_map(obj: Objective, *, num_draws: int = 1000, seed: int = 0, max_iter: int = 100,
            progress=None) -> ParamPosterior:
    """MAP + Laplace: :func:`find_mode`, then N(v̂, (−H)⁻¹); ``num_draws`` draws of it
    (for the per-person summaries and the ArviZ export)."""
    v, H, ok, iters = find_mode(obj, max_iter=max_iter, progress=progress)
    cov, notes = laplace_posterior(obj, v, H)
    H2, smooth_notes = _smoothness_check(obj, v, H, cov if not notes else None)
    if smooth_notes:
        cov, notes = laplace_posterior(obj, v, H2)
        notes = smooth_notes + notes
    if not ok:
        notes.append(f"Newton's method did not converge in {iters} iterations (or the "
                     "Hessian at its last point is not negative definite); the estimate is "
                     "its last iterate")
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(num_draws, obj.dim, generator=g, dtype=torch.float64)
    draws = v + z @ torch.linalg.cholesky(cov).T
    idx = obj.param_coords()
    params = {n: gaussian_summary(obj.specs[n], float(v[i]), math.sqrt(float(cov[i, i])))
              for n, i in zip(obj.names, idx)}
    diag = {"newton_iterations": iters, "converged": ok,
            "laplace_sd": cov.diagonal().sqrt().tolist(),
            "log_joint": float(obj.log_joint(v).detach())}
    return ParamPosterior(method="map", names=obj.names, coord_names=obj.coord_names,
                          params=params, correlation=correlation(cov[idx][:, idx]), cov=cov,
                          point=v, draws=draws, theta_posterior=obj.theta_posterior(v),
                          persons=obj.person_summary(draws), diagnostics=diag,
                          notes=notes + obj.undefined_note())
