"""The likelihood interface over β alone on the models ``fit-beta`` fits.

:class:`BetaModelLikelihood` wraps a :class:`~.model.BetaModel` (or the exact or the
many-games model) as a likelihood with ``param_names = ("beta",)``, for the methods of
:mod:`.methods` and the tracker's Monte-Carlo error (:mod:`.methods.mc_error`).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence

import torch

__all__ = ["BetaModelLikelihood", "has_tracker", "tracker_description"]


class BetaModelLikelihood:
    """The likelihood interface over β alone on a :class:`~.model.BetaModel` (or the exact
    or many-games models): what ``fit-beta`` fits, for the methods and the Monte-Carlo
    error. ``seed`` re-runs the human's tracker with that seed (the model's own seed
    reproduces its beliefs); a model without a tracker ignores it."""

    param_names = ("beta",)

    def __init__(self, model, *, default_beta: float = 1.0):
        self.model = model
        self.dtype = model.game.dtype
        self.num_traces = model.num_traces
        self._default = float(default_beta)
        self._reseeded: dict[int, object] = {}

    def defaults(self) -> dict[str, float]:
        return {"beta": self._default}

    @property
    def tracker_description(self) -> str:
        return tracker_description(self.model)

    def _model_for(self, seed):
        if seed is None or seed == self.model.settings.seed:
            return self.model
        if seed not in self._reseeded:
            self._reseeded[seed] = _reseed(self.model, int(seed))
        return self._reseeded[seed]

    def log_lik_table(self, values: Mapping[str, torch.Tensor], *, seed: int | None = 0
                      ) -> torch.Tensor:
        """``[trace, theta]``; ``values["beta"]`` 0-d or ``[trace]``."""
        m = self._model_for(seed)
        return m.log_lik_table(values["beta"], seed=seed if m.share_beta else None)

    def log_marginal(self, table: torch.Tensor) -> torch.Tensor:
        return self.model.log_marginal(table)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        return self.model.theta_posterior(table)

    def tracker_log_lik(self, values, seeds: Sequence[int]) -> torch.Tensor:
        """log p(D_i | β) under each tracker seed ``[seed, trace]``."""
        with torch.no_grad():
            return torch.stack([self.log_marginal(self.log_lik_table(values, seed=s))
                                for s in seeds])


def has_tracker(model) -> bool:
    if getattr(model, "lik", None) is not None:  # the exact, tracker-free likelihood
        return False
    parts = getattr(model, "parts", None)
    if parts is not None:
        return any(has_tracker(p) for p in parts.values())
    st = model.settings
    return not (st.atoms is not None and st.kappa is None and st.enumerate_atoms)


def tracker_description(model) -> str:
    if getattr(model, "lik", None) is not None:
        return f"none (exact likelihood: {model.reason})"
    parts = getattr(model, "parts", None)
    if parts is not None:
        return "; ".join(f"{k}: {tracker_description(p)}" for k, p in parts.items())
    st = model.settings
    if not has_tracker(model):
        return "exact (atom prior, enumerated)"
    return (f"particles (N_b = {st.num_particles}, kappa = {st.kappa}, "
            f"seed = {st.seed}{', through β (share_beta)' if model.share_beta else ''})")


def _reseed(model, seed: int):
    """``model`` with its human's tracker re-run under ``seed`` (the same object where the
    tracker is not random or re-runs at every evaluation, as with ``share_beta``)."""
    if not has_tracker(model) or model.share_beta:
        return model
    new = copy.copy(model)
    parts = getattr(model, "parts", None)
    if parts is not None:
        new.parts = {k: _reseed(p, seed) for k, p in parts.items()}
        return new
    with torch.no_grad():
        new.belief_h, new.tracker_ess = model.track(model._beta_r_arg(model.beta_r), seed=seed)
    return new
