"""What a fitting method returns: :class:`ParamPosterior`."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["ParamPosterior"]


@dataclass
class ParamPosterior:
    """The (approximate) posterior a method found over named parameters.

    Attributes:
        method: ``"map"``, ``"grid"``, ``"svi"`` or ``"nuts"``.
        names: the fitted parameters, in the likelihood's order.
        coord_names: the unconstrained coordinates (``names``, with per-person
            parameters as ``name.loc``, ``name.log_scale``, ``name.z[person]``).
        params: ``{name: {mode, mean, lo, hi, sd}}`` of each constrained value (a
            per-person parameter: its population location, exp(m) for a positive one);
            ``lo``/``hi`` bound the 90 % interval.
        correlation: ``[name, name]`` posterior correlation of the unconstrained
            coordinates u_p (log β, log λ_R, w) of ``names``.
        cov: ``[coord, coord]`` posterior covariance of all unconstrained coordinates.
        point: ``[coord]`` the unconstrained point estimate (the mode for MAP, the
            guide's mean for SVI, the best grid point or the highest-density draw).
        draws: ``[draw, coord]`` draws of the unconstrained coordinates (NUTS:
            chain-major).
        theta_posterior: ``[trace, theta]`` p(θ̂_i | D_i).
        persons: ``{name: {person: {mode, mean, lo, hi, sd}}}`` for per-person ones.
    """

    method: str
    names: tuple
    coord_names: tuple
    params: dict
    correlation: torch.Tensor
    cov: torch.Tensor
    point: torch.Tensor
    draws: torch.Tensor
    theta_posterior: torch.Tensor
    persons: dict | None = None
    diagnostics: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    elbo: list = field(default_factory=list)
    grid: tuple | None = None

    def correlation_dict(self) -> dict:
        """``{"names": [...], "matrix": [[...]]}`` (JSON-ready)."""
        return {"names": list(self.names),
                "matrix": [[float(x) for x in row] for row in self.correlation]}
