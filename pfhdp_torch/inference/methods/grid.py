"""The exact posterior of one or two parameters on a grid (quadrature).

On a regular grid over the unconstrained coordinates (u₁[, u₂]) the posterior mass of a
cell is ∝ exp(log p(u, D)) (midpoint rule). A first grid spans each prior's
loc ± ``width`` · scale; a second grid of the same size then spans the box holding every
point within 30 nats of the first grid's maximum (one step wider either side), so that
a posterior far narrower than the prior gets its points. Marginal quantiles come from
each axis's marginal (midpoint-rule CDF, linear between points), means, sds and the
correlation from the cell masses.
"""

from __future__ import annotations

import math

import torch

from ...errors import FitError, PlanningError
from .objective import INTERVAL, Objective, correlation
from .result import ParamPosterior

__all__ = ["MAX_GRID_PARAMS", "fit_grid", "grid_quantile"]

#: the grid method's most parameters (its cost is size^k likelihood evaluations)
MAX_GRID_PARAMS = 2


def _axes_eval(obj: Objective, axes: list[torch.Tensor], progress, done: int, total: int):
    mesh = torch.meshgrid(*axes, indexing="ij")
    pts = torch.stack([m.reshape(-1) for m in mesh], 1)  # [cell, k]
    logp = torch.empty(pts.shape[0], dtype=torch.float64)
    thetas = []
    with torch.no_grad():
        for i, v in enumerate(pts):
            try:
                table = obj.lik.log_lik_table(obj.values(v), seed=obj.seed)
            except PlanningError as exc:  # the model is undefined here: density 0
                obj.undefined += 1
                obj.undefined_reason = str(exc)
                logp[i] = -math.inf
                thetas.append(None)
            else:
                logp[i] = obj.log_prior(v) + obj.lik.log_marginal(table).sum().double()
                thetas.append(obj.lik.theta_posterior(table).double())
            if progress is not None:
                progress(done + i + 1, total, None)
    if not bool(torch.isfinite(logp).any()):
        raise FitError(f"the likelihood is undefined at every grid point ({obj.undefined_reason})")
    like = next(t for t in thetas if t is not None)
    thetas = [torch.zeros_like(like) if t is None else t for t in thetas]
    return pts, logp, torch.stack(thetas)


def grid_quantile(u: torch.Tensor, mass: torch.Tensor, q: float) -> float:
    """The q-quantile of a smooth density known at regular points u ``[g]`` through the
    midpoint-rule masses m_i = f(u_i) Δ (``mass [g]``, summing to 1).

    The CDF at the points, C_i = ∫_{−∞}^{u_i} f, is the trapezoid sum of f from C_0 = m_0/2
    with the Euler–Maclaurin correction −Δ²/12 f′(u_i) (f′ by central differences), and
    between points the cubic Hermite interpolant of C with the exact slopes C′ = f: error
    O(Δ⁴) for a smooth density, where linear interpolation of midpoint sums is O(Δ²)
    (2 % of a posterior sd with 60 points over ± 8 sd). C(x) = q is solved by bisection."""
    d = float(u[1] - u[0])
    f = mass.double() / d
    fp = torch.zeros_like(f)
    fp[1:-1] = (f[2:] - f[:-2]) / (2 * d)
    trap = torch.cat([f.new_zeros(1), torch.cumsum((f[1:] + f[:-1]) / 2 * d, 0)])
    C = mass[0].double() / 2 + trap - d * d / 12 * (fp - fp[0])
    i = int(torch.searchsorted(C, torch.tensor(q, dtype=C.dtype)).clamp(1, len(u) - 1))
    c0, c1, f0, f1 = float(C[i - 1]), float(C[i]), float(f[i - 1]) * d, float(f[i]) * d

    def hermite(t):  # C(u_{i-1} + t Δ), t ∈ [0, 1]
        h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
        h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
        return h00 * c0 + h10 * f0 + h01 * c1 + h11 * f1

    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        if hermite(mid) < q:
            lo = mid
        else:
            hi = mid
    return float(u[i - 1]) + (lo + hi) / 2 * d


def fit_grid(obj: Objective, *, size: int | None = None, width: float = 5.0,
             num_draws: int = 1000, seed: int = 0, progress=None) -> ParamPosterior:
    """Grid posterior of 1 or 2 shared parameters (``size`` points per axis; default 201
    for one parameter, 61 per axis for two). Refuses per-person priors and more than
    :data:`MAX_GRID_PARAMS` parameters."""
    if obj.per_person:
        raise FitError("the grid method needs shared parameters: it cannot fit per-person "
                       f"values ({', '.join(obj.per_person)}); use map, svi or nuts")
    k = obj.dim
    if k > MAX_GRID_PARAMS:
        raise FitError(f"the grid method fits one or two parameters, got {k} "
                       f"({', '.join(obj.names)}); use map, svi or nuts")
    size = size or (201 if k == 1 else 61)
    if size < 3:
        raise FitError(f"the grid needs at least 3 points per axis, got {size}")
    total = 2 * size ** k
    axes = [torch.linspace(obj.priors[n].loc - width * obj.priors[n].scale,
                           obj.priors[n].loc + width * obj.priors[n].scale, size,
                           dtype=torch.float64) for n in obj.names]
    pts, logp, _ = _axes_eval(obj, axes, progress, 0, total)
    keep = pts[logp >= logp.max() - 30]
    new = []
    for j, ax in enumerate(axes):
        du = float(ax[1] - ax[0])
        lo = max(float(keep[:, j].min()) - du, float(ax[0]))
        hi = min(float(keep[:, j].max()) + du, float(ax[-1]))
        new.append(torch.linspace(lo, hi, size, dtype=torch.float64))
    axes = new
    pts, logp, thetas = _axes_eval(obj, axes, progress, size ** k, total)
    mass = torch.softmax(logp, 0)  # [cell]: the cells are of equal size
    notes = []
    grid_shape = (size,) * k
    m = mass.reshape(grid_shape)
    edge = 0.0
    band = max(1, size // 40)
    for j in range(k):
        mj = m.sum(tuple(i for i in range(k) if i != j)) if k > 1 else m
        edge = max(edge, float(mj[:band].sum() + mj[-band:].sum()))
    if edge > 1e-3:
        notes.append(f"{edge:.2%} of the posterior mass lies at the ends of the grid; widen "
                     "it (grid_width) for an accurate interval")
    mean_u = (mass[:, None] * pts).sum(0)
    cu = pts - mean_u
    cov = (mass[:, None, None] * cu[:, :, None] * cu[:, None, :]).sum(0)
    best = int(logp.argmax())
    params = {}
    for j, n in enumerate(obj.names):
        spec = obj.specs[n]
        ax = axes[j]
        mj = m.sum(tuple(i for i in range(k) if i != j)) if k > 1 else m
        x = spec.to_constrained(ax)
        mean = float((mj * x).sum())
        sd = math.sqrt(max(float((mj * (x - mean) ** 2).sum()), 0.0))
        lo, hi = (grid_quantile(ax, mj, q) for q in (0.5 - INTERVAL / 2, 0.5 + INTERVAL / 2))
        params[n] = {"mode": float(spec.to_constrained(pts[best, j])), "mean": mean,
                     "lo": float(spec.to_constrained(lo)), "hi": float(spec.to_constrained(hi)),
                     "sd": sd}
    g = torch.Generator().manual_seed(seed)
    idx = torch.multinomial(mass, num_draws, replacement=True, generator=g)
    du = torch.tensor([float(a[1] - a[0]) for a in axes], dtype=torch.float64)
    draws = pts[idx] + (torch.rand(num_draws, k, generator=g, dtype=torch.float64) - 0.5) * du
    theta_post = (mass[:, None, None] * thetas).sum(0)
    diag = {"grid_size": size, "grid_edge_mass": edge,
            "grid_bounds": {n: [float(a[0]), float(a[-1])] for n, a in zip(obj.names, axes)}}
    return ParamPosterior(method="grid", names=obj.names, coord_names=obj.coord_names,
                          params=params, correlation=correlation(cov), cov=cov,
                          point=pts[best], draws=draws, theta_posterior=theta_post,
                          diagnostics=diag, notes=notes + obj.undefined_note(),
                          grid=(axes, mass.reshape(grid_shape)))
