"""The per-person hierarchical prior of one parameter, in non-centred coordinates.

For a parameter p with prior Normal(μ, σ) on its unconstrained u (a LogNormal on β is a
Normal on log β), people j = 1..P get

    m_p ~ Normal(μ, σ),   s_p ~ HalfNormal(τ),   z_pj ~ Normal(0, 1),
    u_pj = m_p + s_p z_pj                                   (person j's value, unconstrained)

with the coordinates (m_p, log s_p, z_p1 … z_pP): the density of log s carries the
Jacobian |ds / d log s| = s. ``exp(m_p)`` (positive p) is the population median.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from ..params import Prior

__all__ = ["PersonLayout"]


class PersonLayout:
    """The coordinates (m, log s, z [person]) of one parameter's per-person prior.

    Args:
        name: the parameter.
        num_persons: P.
        prior: Normal(μ, σ) of m (the parameter's own prior, on u).
        hyper_scale: τ of s ~ HalfNormal(τ).
    """

    def __init__(self, name: str, num_persons: int, prior: Prior, hyper_scale: float = 1.0):
        if not (hyper_scale > 0 and math.isfinite(hyper_scale)):
            raise ValueError(f"hyper_scale must be a finite number > 0, got {hyper_scale!r}")
        self.name, self.num_persons, self.prior, self.tau = name, num_persons, prior, hyper_scale
        self.dim = 2 + num_persons

    def coord_names(self, persons: Sequence[str]) -> list[str]:
        return [f"{self.name}.loc", f"{self.name}.log_scale",
                *(f"{self.name}.z[{p}]" for p in persons)]

    def start(self) -> torch.Tensor:
        """(μ, log(τ/2), 0, …, 0) ``[2 + P]``."""
        return torch.cat([torch.tensor([self.prior.loc, math.log(self.tau / 2)],
                                       dtype=torch.float64),
                          torch.zeros(self.num_persons, dtype=torch.float64)])

    def person_u(self, w: torch.Tensor) -> torch.Tensor:
        """u_j = m + e^{log s} z_j: ``w [..., 2 + P]`` → ``[..., P]``."""
        return w[..., :1] + w[..., 1:2].exp() * w[..., 2:]

    def log_prior(self, w: torch.Tensor) -> torch.Tensor:
        """log N(m | μ, σ) + log HalfNormal(s | τ) + log s + Σ_j log N(z_j | 0, 1)
        for ``w [2 + P]`` → 0-d."""
        m, log_s, z = w[0], w[1], w[2:]
        s = log_s.exp()
        half = 0.5 * math.log(2 / math.pi) - math.log(self.tau) - 0.5 * (s / self.tau) ** 2
        std = -0.5 * z * z - 0.5 * math.log(2 * math.pi)
        return self.prior.log_prob_u(m) + half + log_s + std.sum()
