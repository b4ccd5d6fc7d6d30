"""Fitting methods over named parameters, each taking a likelihood (the interface of
:mod:`pfhdp_torch.inference.likelihoods`) and priors, and knowing nothing of what the
likelihood runs:

- :mod:`.objective` — log p(v, D) in the unconstrained coordinates (:class:`Objective`);
- :mod:`.hierarchical` — the per-person prior of one parameter (non-centred);
- :mod:`.laplace` — MAP + Laplace (any number of parameters);
- :mod:`.grid` — exact quadrature on a grid (one or two parameters);
- :mod:`.svi` — SVI with a multivariate normal guide (Pyro);
- :mod:`.nuts` — NUTS (Pyro) on the potential −log p(v, D).

:func:`run_method` picks one by name.
"""

from __future__ import annotations

from ...errors import FitError
from .objective import Objective
from .result import ParamPosterior

__all__ = ["METHODS", "Objective", "ParamPosterior", "run_method"]

#: the methods, by name
METHODS = ("map", "grid", "svi", "nuts")


def run_method(obj: Objective, method: str, **options) -> ParamPosterior:
    """Run ``method`` on ``obj`` (``options``: that method's keyword arguments)."""
    if method == "map":
        from .laplace import fit_map as fit
    elif method == "grid":
        from .grid import fit_grid as fit
    elif method == "svi":
        from .svi import fit_svi as fit
    elif method == "nuts":
        from .nuts import fit_nuts as fit
    else:
        raise FitError(f"method must be one of {METHODS}, got {method!r}")
    return fit(obj, **options)
