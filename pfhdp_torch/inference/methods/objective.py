"""The log posterior density every method works on, in unconstrained coordinates.

For a likelihood ``lik`` (the interface of :mod:`pfhdp_torch.inference.likelihoods`:
``param_names``, ``log_lik_table``, ``log_marginal``, ``theta_posterior``) and one prior per
parameter (:class:`~pfhdp_torch.inference.params.Prior`, a Normal on the unconstrained
u = log x or x), the coordinates v ``[dim]`` are, per parameter in ``lik.param_names``:

* one coordinate u_p (a shared value), or
* with a per-person prior (:mod:`.hierarchical`): (m_p, log s_p, z_p [person]),
  the person's u = m_p + s_p z_p.

The density (Jacobians included) is

    log p(v, D) = Σ_p log p(v_p) + Σ_i log Σ_θ p(θ) exp(Σ_t log π_H(a_H | …, θ; x(v)))

with the second term ``lik.log_marginal(lik.log_lik_table(x(v))).sum()``.
Nothing here knows what the likelihood runs (trackers, planners, games).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from ...errors import FitError, PlanningError
from ..params import Prior, param_spec
from .hierarchical import PersonLayout

__all__ = ["INTERVAL", "Objective", "Z_INTERVAL", "gaussian_summary", "draw_summary",
           "correlation"]

#: the central interval every fit reports (as ``fit-beta``: 5 % and 95 % quantiles)
INTERVAL = 0.9
Z_INTERVAL = 1.6448536269514722  # Φ⁻¹(0.95)


@dataclass(frozen=True)
class _Slot:
    name: str
    start: int
    layout: PersonLayout | None  # None: one shared coordinate


class Objective:
    """log p(v, D) over the unconstrained coordinates of a likelihood's parameters.

    Args:
        lik: the likelihood (interface above).
        priors: ``{name: Prior}`` for every name in ``lik.param_names``.
        per_person: the names with a per-person hierarchical prior.
        person_index: person of each trace ``[trace]`` (long), needed with ``per_person``.
        person_names: the people, in index order.
        hyper_scale: τ of each s_p ~ HalfNormal(τ).
        seed: the likelihood's random numbers (a deterministic density in v).
    """

    def __init__(self, lik, priors: Mapping[str, Prior], *, per_person: Sequence[str] = (),
                 person_index: torch.Tensor | None = None,
                 person_names: Sequence[str] | None = None, hyper_scale: float = 1.0,
                 seed: int | None = 0):
        self.lik = lik
        self.names = tuple(lik.param_names)
        if not self.names:
            raise FitError("no parameters to fit")
        missing = [n for n in self.names if n not in priors]
        if missing:
            raise FitError(f"no prior for {missing}")
        unknown = [p for p in per_person if p not in self.names]
        if unknown:
            raise FitError(f"per_person names {unknown} that are not fitted; the fitted "
                           f"parameters are {list(self.names)}")
        self.priors = {n: priors[n] for n in self.names}
        self.specs = {n: param_spec(n) for n in self.names}
        self.per_person = tuple(p for p in self.names if p in per_person)
        if self.per_person:
            if person_index is None or person_names is None:
                raise FitError("a per-person prior needs the person of every trace")
            self.person_index = torch.as_tensor(person_index, dtype=torch.long)
            self.person_names = list(person_names)
        else:
            self.person_index, self.person_names = None, []
        self.seed = seed
        self.dtype = getattr(lik, "dtype", torch.float64)
        self.undefined, self.undefined_reason = 0, ""
        slots, start, coords = [], 0, []
        for n in self.names:
            if n in self.per_person:
                lay = PersonLayout(n, len(self.person_names), self.priors[n], hyper_scale)
                slots.append(_Slot(n, start, lay))
                coords += lay.coord_names(self.person_names)
                start += lay.dim
            else:
                slots.append(_Slot(n, start, None))
                coords.append(n)
                start += 1
        self.slots, self.dim, self.coord_names = slots, start, tuple(coords)

    # ------------------------------------------------------------ coordinates
    def index(self, name: str) -> int:
        """The coordinate of ``name``'s shared value u_p, or of its population location m_p."""
        return next(s.start for s in self.slots if s.name == name)

    def start(self) -> torch.Tensor:
        """A starting point ``[dim]``: every prior's location (z = 0, s = τ/2)."""
        v = torch.zeros(self.dim, dtype=torch.float64)
        for s in self.slots:
            if s.layout is None:
                v[s.start] = self.priors[s.name].loc
            else:
                v[s.start:s.start + s.layout.dim] = s.layout.start()
        return v

    def unconstrained_values(self, v: torch.Tensor) -> dict[str, torch.Tensor]:
        """u per parameter: 0-d, or ``[trace]`` for a per-person one. ``v``: ``[dim]``."""
        out = {}
        for s in self.slots:
            if s.layout is None:
                out[s.name] = v[s.start]
            else:
                out[s.name] = s.layout.person_u(v[s.start:s.start + s.layout.dim])[
                    self.person_index]
        return out

    def values(self, v: torch.Tensor) -> dict[str, torch.Tensor]:
        """The constrained values x(v) the likelihood takes (in its dtype)."""
        return {n: self.specs[n].to_constrained(u).to(self.dtype)
                for n, u in self.unconstrained_values(v).items()}

    # ------------------------------------------------------------ density
    def log_prior(self, v: torch.Tensor) -> torch.Tensor:
        """Σ_p log p(v_p), the Jacobians of log s included; ``v``: ``[dim]`` → 0-d."""
        lp = v.new_zeros(())
        for s in self.slots:
            if s.layout is None:
                lp = lp + self.priors[s.name].log_prob_u(v[s.start])
            else:
                lp = lp + s.layout.log_prior(v[s.start:s.start + s.layout.dim])
        return lp

    def log_lik(self, v: torch.Tensor, *, seed: int | None | str = "default") -> torch.Tensor:
        """Σ_i log p(D_i | x(v)) (θ̂ summed out), 0-d float64.

        Where the model is undefined at x(v) (the likelihood raises
        :class:`~pfhdp_torch.errors.PlanningError`, e.g. value iteration diverges under
        a negative step cost with γ = 1) the density is 0: −∞ with a zero gradient
        (``undefined`` counts such points, ``undefined_reason`` keeps the last message)."""
        seed = self.seed if seed == "default" else seed
        vals = self.values(v)
        bad = [n for n, x in vals.items() if not bool(torch.isfinite(x.detach()).all())]
        if bad:  # exp(u) overflowed (a far excursion of a sampler or a line search)
            self.undefined += 1
            self.undefined_reason = f"{bad[0]} is not finite at u = {v.detach().tolist()}"
            return v.sum().to(torch.float64) * 0 - math.inf
        try:
            table = self.lik.log_lik_table(vals, seed=seed)
        except PlanningError as exc:
            self.undefined += 1
            self.undefined_reason = str(exc)
            return v.sum().to(torch.float64) * 0 - math.inf
        return self.lik.log_marginal(table).sum().to(torch.float64)

    def log_joint(self, v: torch.Tensor, *, seed: int | None | str = "default") -> torch.Tensor:
        """log p(v, D) = log prior + log likelihood; ``v``: ``[dim]`` → 0-d."""
        return self.log_prior(v) + self.log_lik(v, seed=seed).to(v.device)

    def value_and_grad(self, v: torch.Tensor, **kw) -> tuple[float, torch.Tensor]:
        """(log p(v, D), ∇_v log p(v, D) ``[dim]``) by one backward pass."""
        x = v.detach().to(torch.float64).clone().requires_grad_(True)
        f = self.log_joint(x, **kw)
        (g,) = torch.autograd.grad(f, x)
        return float(f.detach()), g

    def undefined_note(self) -> list[str]:
        """``[note]`` when the likelihood was undefined at some evaluated points."""
        if not self.undefined:
            return []
        return [f"the likelihood is undefined at {self.undefined} evaluated point(s) (the "
                f"last: {self.undefined_reason}); they count as zero posterior density"]

    def theta_posterior(self, v: torch.Tensor) -> torch.Tensor:
        """p(θ̂_i | D_i, x(v)) ``[trace, theta]`` at one point."""
        with torch.no_grad():
            return self.lik.theta_posterior(self.lik.log_lik_table(self.values(v),
                                                                   seed=self.seed)).double()

    @property
    def hessian_step(self) -> float:
        """The default step h of :meth:`hessian`: 10⁻³ in float64, 2·10⁻² otherwise."""
        return 1e-3 if self.dtype == torch.float64 else 2e-2

    def hessian(self, v: torch.Tensor, *, h: float | torch.Tensor | None = None
                ) -> torch.Tensor:
        """∇² log p(v, D) ``[dim, dim]`` by central differences of autograd gradients,
        H[:, j] = (∇f(v + h_j e_j) − ∇f(v − h_j e_j)) / 2h_j (error O(h²)), symmetrised;
        ``h``: one step or one per coordinate ``[dim]`` (default :attr:`hessian_step`)."""
        h = torch.as_tensor(self.hessian_step if h is None else h, dtype=torch.float64)
        h = h.expand(self.dim)
        v = v.detach().to(torch.float64)
        cols = []
        for j in range(self.dim):
            e = torch.zeros_like(v)
            e[j] = h[j]
            cols.append((self.value_and_grad(v + e)[1] - self.value_and_grad(v - e)[1])
                        / (2 * float(h[j])))
        H = torch.stack(cols, 1)
        return (H + H.T) / 2

    # ------------------------------------------------------------ summaries
    def param_coords(self) -> list[int]:
        """The coordinate of each parameter's u_p (or population m_p), in name order."""
        return [self.index(n) for n in self.names]

    def person_draws(self, draws: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-person u draws ``{name: [draw, person]}`` from draws ``[draw, dim]``."""
        out = {}
        for s in self.slots:
            if s.layout is not None:
                out[s.name] = s.layout.person_u(draws[:, s.start:s.start + s.layout.dim])
        return out

    def person_summary(self, draws: torch.Tensor) -> dict | None:
        """``{name: {person: {mode, mean, lo, hi, sd}}}`` from draws (``mode``: the
        constrained value at the draws' median of u), or ``None`` without per-person priors."""
        if not self.per_person:
            return None
        out = {}
        for name, u in self.person_draws(draws).items():
            spec = self.specs[name]
            out[name] = {p: draw_summary(spec, u[:, j], float(u[:, j].median()))
                         for j, p in enumerate(self.person_names)}
        return out


def gaussian_summary(spec, mu: float, sd: float) -> dict:
    """{mode, mean, lo, hi, sd} of x = T(u), u ~ N(mu, sd²): ``mode`` = T(mu) (the point
    at the centre of the interval), ``lo``/``hi`` = T(mu ∓ z sd) (the 90 % interval);
    positive x = e^u: mean e^{mu + sd²/2}, sd = mean · √(e^{sd²} − 1) (LogNormal)."""
    if spec.positive:
        mean = math.exp(mu + sd * sd / 2)
        return {"mode": math.exp(mu), "mean": mean, "lo": math.exp(mu - Z_INTERVAL * sd),
                "hi": math.exp(mu + Z_INTERVAL * sd), "sd": mean * math.sqrt(math.expm1(sd * sd))}
    return {"mode": mu, "mean": mu, "lo": mu - Z_INTERVAL * sd, "hi": mu + Z_INTERVAL * sd,
            "sd": sd}


def draw_summary(spec, u: torch.Tensor, u_mode: float, weights: torch.Tensor | None = None
                 ) -> dict:
    """{mode, mean, lo, hi, sd} of x = T(u) from draws u ``[draw]`` (``weights``: their
    probabilities; none: equal), ``mode`` = T(u_mode); lo/hi the 5 %/95 % quantiles."""
    x = spec.to_constrained(u.double())
    if weights is None:
        weights = torch.full_like(x, 1.0 / x.shape[0])
    w = weights.double() / weights.sum()
    mean = float((w * x).sum())
    sd = math.sqrt(max(float((w * (x - mean) ** 2).sum()), 0.0))
    lo, hi = weighted_quantiles(x, w, (0.5 - INTERVAL / 2, 0.5 + INTERVAL / 2))
    return {"mode": float(spec.to_constrained(u_mode)), "mean": mean, "lo": lo, "hi": hi,
            "sd": sd}


def weighted_quantiles(x: torch.Tensor, w: torch.Tensor, qs) -> list[float]:
    """Quantiles of a weighted sample (midpoint rule on the sorted cumulative weights,
    linear between; equal weights give the usual interpolated quantiles up to O(1/n))."""
    order = torch.argsort(x)
    xs, ws = x[order], w[order]
    cdf = torch.cumsum(ws, 0) - 0.5 * ws
    out = []
    for q in qs:
        i = int(torch.searchsorted(cdf, torch.tensor(q, dtype=cdf.dtype)).clamp(1, len(xs) - 1))
        c0, c1 = float(cdf[i - 1]), float(cdf[i])
        t = 0.0 if c1 == c0 else min(max((q - c0) / (c1 - c0), 0.0), 1.0)
        out.append(float(xs[i - 1] + t * (xs[i] - xs[i - 1])))
    return out


def correlation(cov: torch.Tensor) -> torch.Tensor:
    """corr_jk = cov_jk / √(cov_jj cov_kk), ``[k, k]``."""
    sd = cov.diagonal().clamp_min(0).sqrt()
    c = cov / (sd[:, None] * sd[None, :])
    return c.fill_diagonal_(1.0)
