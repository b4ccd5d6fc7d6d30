"""The per-person β fit of the hierarchical prior by empirical Bayes, the people
integrated out by adaptive Gauss–Hermite quadrature (docs/model.md §7, docs/datasets.md).

The model (:class:`~.model.BetaModel`, ``per_person=True``), with b_p = log β_p:

    b_p = m + s · z_p,  z_p ~ N(0, 1),  m ~ N(μ₀, σ₀),  s ~ HalfNormal(τ),
    p(D | b) = Π_p exp(ℓ_p(b_p)),  ℓ_p(b) = Σ_{traces i of p} log p(D_i | β = e^b).

**Why not the joint mode.** In the centred coordinates (m, s, b) the joint density is
unbounded as s → 0 with every b_p = m (the funnel), so its "mode" is degenerate. In the
non-centred coordinates (m, s, z) the mode exists, but it is a property of those
coordinates: the density of z carries the Jacobian s^P of b → z, which pushes s up (with
150 people it sits near 2 where the people's spread is 0.3), and m then lies on a long,
flat ridge m + s z_p = b_p along which Adam does not converge (exp(m) = 1.12 for a
population median of 2).

**What this fits instead.** The mode of the marginal posterior of the population
parameters, the people integrated out:

    p(m, s | D) ∝ p(m) p(s) Π_p ∫ exp(ℓ_p(b)) N(b | m, s²) db,

each one-dimensional integral by adaptive Gauss–Hermite quadrature
(:func:`population_log_marginal`, :data:`QUADRATURE_NODES` nodes) at the person's
conditional mode b̂_p(m, s) = argmax_b f_p(b), f_p(b) = ℓ_p(b) − (b − m)² / (2 s²), scaled
by her curvature H_p = −f_p''(b̂_p); one node is Laplace's method,
exp(f_p(b̂_p)) / (s √H_p). This is well defined (bounded as s → 0), and matches
brute-force quadrature to about 10⁻³ nats per person with 60–110 moves each (the tests;
Laplace alone is off by ~10⁻² there, and far more for a person whose every move is
optimal: her likelihood is a plateau in log β, not a peak). The b̂_p come from
one-dimensional Newton steps vectorised over people; on the exact depth-0 path ℓ_p and
its first two derivatives are in closed form (one pass over the moves,
:meth:`~.exact.ExactLikelihood.log_marginal_derivs`), elsewhere ℓ_p' by autograd and ℓ_p''
by central differences of it (the Hessian in b is diagonal: people are independent
given β) — but :func:`applies` keeps this fit to the exact depth-0 path. (m, log s) is
found by Newton's method on the log marginal (derivatives by central differences, 2-D),
its posterior approximated by a Gaussian there (Laplace); given (m, s) each b_p's
posterior is approximated by the Gaussian N(μ̃_p, 1/(λ_p + s⁻²)) of her likelihood's
curvature λ_p = −ℓ_p''(b̂_p) at her mode and the population prior (the fit's draws: a
Gaussian at the mode, whose mean is off the exact conditional mean by the posterior's
skew, about 0.2 sd with 60–110 moves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .model import BetaModel

__all__ = ["PersonLikelihood", "applies", "PopulationFit", "conditional_modes", "fit_population",
           "population_log_marginal"]


def applies(model: BetaModel) -> bool:
    """True where this fit is used: a per-person model on the exact depth-0 likelihood
    (ℓ_p and its derivatives in closed form, in float64). Elsewhere each derivative would
    cost a planner (and tracker) run in the game's float32, too slow and too coarse for
    the central differences here; those fits keep Adam on the joint mode."""
    lik = getattr(model, "lik", None)
    return bool(model.per_person and not model.share_beta and lik is not None
                and lik.depth == 0)


class PersonLikelihood:
    """ℓ_p(b_p) for every person as a function of b ``[person]``, with its derivatives in
    closed form, on the exact depth-0 path (:func:`applies`) in float64: a maze game is
    float32, and Newton's method and the central differences over (m, log s) below need the
    precision, so the per-trace tables are rebuilt in float64 where needed."""

    #: central-difference step in (m, log s); Newton's stopping steps in b and (m, log s)
    h, tol, outer_tol = 1e-3, 1e-10, 1e-5
    dtype = torch.float64
    slack = 4 * torch.finfo(torch.float64).eps  # relative round-off of f

    def __init__(self, model: BetaModel):
        if not applies(model):
            raise ValueError("PersonLikelihood needs a per-person model on the exact depth-0 "
                             "likelihood (see hierarchical.applies)")
        self.person_index = model.person_index
        self.num_persons = len(model.person_names)
        lik = model.lik
        if lik.dtype != torch.float64:
            from .exact import ExactLikelihood

            lik = ExactLikelihood(model.traces, depth=0, dtype=torch.float64)
        theta = model.theta if model.theta_known else None
        self._per_trace = lambda beta: lik.log_marginal(lik.log_lik_table(beta), theta)
        self._analytic = lambda beta: lik.log_marginal_derivs(beta, theta)

    def _per_person(self, per_trace: torch.Tensor) -> torch.Tensor:
        """Σ over each person's traces, ``[trace]`` → float64 ``[person]`` on the CPU."""
        out = torch.zeros(self.num_persons, dtype=torch.float64)
        return out.index_add(0, self.person_index, per_trace.to("cpu", torch.float64))

    def __call__(self, b: torch.Tensor) -> torch.Tensor:
        """ℓ_p(b_p) = Σ_{traces of p} log p(D_i | β = e^{b_p}) (θ̂ summed out), float64
        ``[person]``; ``b`` ``[person]``."""
        return self._per_person(self._per_trace(b.to(self.dtype).exp()[self.person_index]))

    def derivs(self, b: torch.Tensor):
        """(ℓ_p, ℓ_p', ℓ_p'') at ``b`` ``[person]``, in closed form
        (:meth:`~.exact.ExactLikelihood.log_marginal_derivs`)."""
        with torch.no_grad():
            parts = self._analytic(b.detach().to(self.dtype).exp()[self.person_index])
        return tuple(self._per_person(x) for x in parts)


def conditional_modes(lik: PersonLikelihood, m: float, s: float, b0: torch.Tensor, *,
                      steps: int = 50):
    """b̂_p(m, s) = argmax_b ℓ_p(b) − (b − m)²/(2 s²) for every person by Newton's method
    (vectorised; a step that lowers a person's f_p is halved for that person).

    Returns:
        ``(b̂ [person], ℓ_p(b̂), ℓ_p'(b̂), ℓ_p''(b̂))``, float64.
    """
    inv = 1.0 / (s * s)
    b = b0.detach().double().clone()
    ll, g, h = lik.derivs(b)
    f = ll - 0.5 * inv * (b - m) ** 2
    for _ in range(steps):
        fg = g - inv * (b - m)
        fh = h - inv
        # Newton where f_p is concave at b_p, else a step of the prior's scale (s² f')
        step = torch.where(fh < 0, -fg / fh.clamp(max=-1e-300), fg / inv).clamp(-1.0, 1.0)
        for _ in range(30):  # the derivatives at the new point also check it
            ll_n, g_n, h_n = lik.derivs(b + step)
            f_n = ll_n - 0.5 * inv * (b + step - m) ** 2
            worse = ~(f_n >= f - lik.slack * f.abs())
            if not bool(worse.any()):
                break
            step = torch.where(worse, step / 2, step)
        b, ll, g, h, f = b + step, ll_n, g_n, h_n, f_n
        if float(step.abs().max()) < lik.tol:
            break
    return b, ll, g, h


#: nodes of the adaptive Gauss–Hermite rule per person (1 would be Laplace's method)
QUADRATURE_NODES = 5


def population_log_marginal(lik: PersonLikelihood, model: BetaModel, m: float,
                            log_s: float, b0: torch.Tensor, *, nodes: int | None = None):
    """log p(m, log s | D) up to a constant, each person integrated out by adaptive
    Gauss–Hermite quadrature at her conditional mode (module docstring), in the
    coordinates (m, log s) (the Jacobian s included):

        log ∫ e^{f_p(b)} db ≈ log(√2 σ_p) + log Σ_k w_k e^{x_k²} e^{f_p(b̂_p + √2 σ_p x_k)},
        f_p(b) = ℓ_p(b) + log N(b | m, s²),  σ_p = H_p^{-1/2}

    (x_k, w_k the Gauss–Hermite nodes and weights; one node is Laplace's method).

    Returns:
        ``(value, b̂ [person], ℓ_p'' at b̂ [person])``.
    """
    import numpy as np

    f64 = torch.float64
    s = math.exp(log_s)
    b, ll, _, h = conditional_modes(lik, m, s, b0)
    H = (-h + 1.0 / (s * s)).clamp_min(1e-300)  # −f_p''(b̂_p)
    sig = H.rsqrt()
    x, w = (torch.tensor(a, dtype=f64) for a in np.polynomial.hermite.hermgauss(
        nodes or QUADRATURE_NODES))

    def f(bb, llb):
        return llb - 0.5 * (bb - m) ** 2 / (s * s) - log_s - 0.5 * math.log(2 * math.pi)

    terms = []
    with torch.no_grad():
        for xk, wk in zip(x.tolist(), w.tolist()):
            bk = b + math.sqrt(2.0) * sig * xk
            llk = ll if xk == 0.0 else lik(bk)
            terms.append(math.log(wk) + xk * xk + f(bk, llk))
    per = (math.sqrt(2.0) * sig).log() + torch.logsumexp(torch.stack(terms), 0)
    prior_m = torch.distributions.Normal(torch.tensor(model.prior_loc, dtype=f64),
                                         model.prior_scale).log_prob(torch.tensor(m, dtype=f64))
    prior_s = torch.distributions.HalfNormal(torch.tensor(model.hyper_scale, dtype=f64)
                                             ).log_prob(torch.tensor(s, dtype=f64))
    return float(per.sum() + prior_m + prior_s) + log_s, b, h


@dataclass
class PopulationFit:
    """What :func:`fit_population` found.

    Attributes:
        v: the mode (m̂, log ŝ) ``[2]``; cov: the Laplace covariance of (m, log s) ``[2, 2]``
            (``None`` if the log marginal is not concave there).
        b: b̂_p(m̂, ŝ) ``[person]``; curvature: λ_p = −ℓ_p''(b̂_p) ``[person]``;
        grad: ℓ_p'(b̂_p) ``[person]``; steps: Newton iterations on (m, log s);
        converged: Newton's method on (m, log s) stopped at a maximum.
    """

    v: torch.Tensor
    cov: torch.Tensor | None
    b: torch.Tensor
    curvature: torch.Tensor
    grad: torch.Tensor
    steps: int
    converged: bool

    def person_posterior(self, m: torch.Tensor, s: torch.Tensor):
        """The Gaussian approximation of b_p | m, s, D: the person's likelihood as the
        Gaussian N(μ_p, 1/λ_p) at her mode (μ_p = b̂_p + ℓ_p'/λ_p) times N(m, s²).

        Args:
            m, s: ``[draw]``.
        Returns:
            ``(mean [draw, person], sd [draw, person])``.
        """
        lam = self.curvature.clamp_min(0.0)  # a non-concave likelihood adds no information
        mu = self.b + torch.where(lam > 0, self.grad / lam.clamp_min(1e-300), 0.0)
        prec = lam + 1.0 / (s[:, None] ** 2)
        mean = (lam * mu + m[:, None] / s[:, None] ** 2) / prec
        return mean, prec.rsqrt()


def fit_population(model: BetaModel, *, steps: int = 30, progress=None) -> PopulationFit:
    """The mode of p(m, log s | D) (people integrated out by adaptive Gauss–Hermite) by
    Newton's method with central-difference derivatives, and its Laplace covariance.

    Starts from each person's own mode under the prior N(μ₀, σ₀): m their mean, s their
    spread (at least τ/20)."""
    lik = PersonLikelihood(model)
    P = lik.num_persons
    b0 = torch.full((P,), float(model.prior_loc), dtype=torch.float64)
    b_ind, *_ = conditional_modes(lik, model.prior_loc, model.prior_scale, b0)
    m = float(b_ind.mean())
    spread = float(b_ind.std()) if P > 1 else 0.0
    u = math.log(max(spread, 0.05 * model.hyper_scale))
    cache = {"b": b_ind}

    def L(m_, u_):
        val, b, _ = population_log_marginal(lik, model, m_, u_, cache["b"])
        return val, b

    v = torch.tensor([m, u], dtype=torch.float64)
    f0, cache["b"] = L(m, u)
    converged = False
    k = 0
    for k in range(1, steps + 1):
        g, H = _grad_hess_2d(L, v, f0, lik.h)
        try:
            torch.linalg.cholesky(-H)
            step = torch.linalg.solve(-H, g)
        except RuntimeError:  # not concave here: a gradient step
            step = g / max(float(g.abs().max()), 1.0)
        step = step.clamp(-1.0, 1.0)
        for _ in range(30):
            f_new, b_new = L(float(v[0] + step[0]), float(v[1] + step[1]))
            if f_new >= f0 - lik.slack * abs(f0):
                break
            step = step / 2
        v = v + step
        f0, cache["b"] = f_new, b_new
        if progress is not None:
            progress(k, steps, -f0)
        if float(step.abs().max()) < lik.outer_tol:
            converged = True  # (the curvature of the last step is the mode's, to O(step))
            break
    else:
        g, H = _grad_hess_2d(L, v, f0, lik.h)
    cov = None
    try:
        torch.linalg.cholesky(-H)
        cov = torch.linalg.inv(-H)
    except RuntimeError:
        converged = False
    s = math.exp(float(v[1]))
    b, _, grad, h = conditional_modes(lik, float(v[0]), s, cache["b"])
    return PopulationFit(v=v, cov=cov, b=b, curvature=-h, grad=grad, steps=k,
                         converged=converged)


def _grad_hess_2d(L, v: torch.Tensor, f0: float, h: float):
    """Gradient and Hessian of ``L(x, y)[0]`` at ``v`` by central differences (9 points)."""
    x, y = float(v[0]), float(v[1])
    f = {}
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            f[i, j] = f0 if i == j == 0 else L(x + i * h, y + j * h)[0]
    g = torch.tensor([(f[1, 0] - f[-1, 0]) / (2 * h), (f[0, 1] - f[0, -1]) / (2 * h)],
                     dtype=torch.float64)
    hxx = (f[1, 0] - 2 * f0 + f[-1, 0]) / h ** 2
    hyy = (f[0, 1] - 2 * f0 + f[0, -1]) / h ** 2
    hxy = (f[1, 1] - f[1, -1] - f[-1, 1] + f[-1, -1]) / (4 * h * h)
    return g, torch.tensor([[hxx, hxy], [hxy, hyy]], dtype=torch.float64)
