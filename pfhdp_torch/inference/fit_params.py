"""Fitting any subset of the human model's parameters to traces (docs/fitting.md).

:func:`fit_params` chooses and wires: the likelihood (the model file's, over the listed
parameters; :mod:`.likelihoods`), the priors (``[fit.priors]`` or the defaults of
:mod:`.params`), a method of :mod:`.methods` (``map``, ``grid``, ``svi``, ``nuts``, with
per-person hierarchical priors), and the tracker's Monte-Carlo error
(:func:`~.methods.mc_error.tracker_mc_error`).
β alone is :func:`~.fit.fit_beta` itself (the same numbers and ``fit.json``).

The tracker's Monte-Carlo error is measured at the point estimate over K tracker seeds
s = seed, …, seed + K − 1 (:mod:`.methods.mc_error`).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import torch

from .._numerics import flush_denormal
from ..config import ModelConfig
from ..errors import FitError
from .fit import FitResult
from .methods import METHODS, Objective, ParamPosterior, run_method
from .methods.mc_error import DEFAULT_TRACKER_SEEDS, tracker_mc_error
from .params import Prior, canonical_name, param_spec, priors_for
from .traces import TraceSet

__all__ = ["DEFAULT_TRACKER_SEEDS", "ParamFitResult", "fit_params", "fitted_config"]


# ------------------------------------------------------------------ result
@dataclass
class ParamFitResult:
    """What :func:`fit_params` found over several parameters.

    Attributes:
        posterior: the method's :class:`~.methods.ParamPosterior` (per-parameter
            summaries, correlation, draws of the unconstrained coordinates).
        trace_ids: the traces, in order.
        priors: ``{name: Prior}`` used.
        tracker_mc: :func:`~.methods.mc_error.tracker_mc_error`'s dictionary.
        settings, notes, config, seconds: as for :class:`~.fit.FitResult`.
    """

    posterior: ParamPosterior
    trace_ids: list[str]
    priors: dict
    tracker_mc: dict = field(default_factory=dict)
    tracker: str = ""
    settings: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    config: ModelConfig | None = None
    seconds: float = 0.0
    #: the fit's objective (its likelihood, priors and coordinates), for the pointwise
    #: log-likelihood at the draws (``pfhdp fit --loo``); not serialised
    objective: object = field(default=None, repr=False, compare=False)

    @property
    def method(self) -> str:
        return self.posterior.method

    @property
    def params(self) -> dict:
        """``{name: {mode, mean, lo, hi, sd}}`` (90 % interval)."""
        return self.posterior.params

    @property
    def theta_posterior(self) -> torch.Tensor:
        return self.posterior.theta_posterior

    def summary(self) -> dict:
        """A JSON-ready dictionary (``pfhdp fit``'s ``fit.json``)."""
        post = self.posterior
        out = {
            "method": post.method,
            "params": {n: dict(p) for n, p in post.params.items()},
            "correlation": post.correlation_dict(),
            "interval": 0.9,
            "priors": {n: p.as_dict() for n, p in self.priors.items()},
            "theta_posterior": {tid: [float(x) for x in row]
                                for tid, row in zip(self.trace_ids, post.theta_posterior)},
            "theta_map": {tid: int(row.argmax())
                          for tid, row in zip(self.trace_ids, post.theta_posterior)},
            "notes": list(self.notes) + list(post.notes),
            "settings": dict(self.settings),
            "diagnostics": _jsonable(post.diagnostics),
            "tracker": self.tracker,
            "tracker_mc": dict(self.tracker_mc),
            "elbo": [float(x) for x in post.elbo],
            "seconds": self.seconds,
        }
        if post.persons is not None:
            out["persons"] = post.persons
        if self.config is not None:
            out["model"] = self.config.name
        return out

    def to_model_config(self, cfg: ModelConfig | None = None, *, name: str | None = None
                        ) -> ModelConfig:
        """The model file with every fitted value (the mode): β → ``[human] beta``,
        λ_R → ``[robot] soft_rationality``, ``reward.x`` → ``[reward] x``."""
        cfg = cfg or self.config
        if cfg is None:
            raise ValueError("to_model_config needs the ModelConfig the fit was based on")
        return fitted_config(cfg, {n: p["mode"] for n, p in self.params.items()},
                             name=name or f"{cfg.name}-fit-{self.method}")

    def header(self) -> str:
        """The comment line a fitted model file starts with."""
        vals = ", ".join(f"{n} = {p['mode']:.6g} [{p['lo']:.6g}, {p['hi']:.6g}]"
                         for n, p in self.params.items())
        return f"# fitted by pfhdp fit ({self.method}, 90% intervals): {vals}\n"

    save_model = FitResult.save_model  # atomically, ``models/<name>.toml`` by default


def fitted_config(cfg: ModelConfig, values: Mapping[str, float], *, name: str) -> ModelConfig:
    """A copy of ``cfg`` with fitted values set (β, λ_R, reward weights by feature name)."""
    new = copy.deepcopy(cfg)
    new.name, new.path = name, None
    for n, v in values.items():
        if n == "beta":
            new.human.beta = float(v)
        elif n == "robot.soft_rationality":
            new.robot.soft_rationality = float(v)
        else:
            feature = n[len("reward."):]
            reward = getattr(new, "reward", None)
            if reward is None:
                raise FitError(f"{n}: this model file format has no [reward] section to "
                               "carry a fitted reward weight")
            reward[feature] = float(v)
    return new


def _jsonable(d):
    if isinstance(d, dict):
        return {str(k): _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, torch.Tensor):
        return d.tolist()
    return d


# ------------------------------------------------------------------ fitting
def _names(params) -> tuple[str, ...]:
    if isinstance(params, str):
        params = [p.strip() for p in params.split(",")]
    names = tuple(canonical_name(p) for p in params)
    if not names or any(not n for n in names):
        raise FitError(f"params: give one or more parameter names, got {params!r}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FitError(f"params: {dup} listed twice")
    for n in names:
        param_spec(n)
    return names


def fit_params(traces: TraceSet, cfg, params: Sequence[str] | str = ("beta",), *,
               method: str = "map", per_person: Sequence[str] = (),
               tracker=None, tracker_seeds: int = DEFAULT_TRACKER_SEEDS,
               theta_known: bool = False, priors: Mapping[str, Prior] | None = None,
               seed: int = 0, hyper_scale: float = 1.0, likelihood=None,
               progress: Callable[[int, int, float | None], None] | None = None,
               **method_options):
    """Fit the listed parameters (and θ̂) to traces.

    Args:
        traces: validated traces (:func:`~.traces.read_traces`).
        cfg: the model file (or ``{game key: ModelConfig}`` for many games).
        params: names (``"beta"``, ``"robot.soft_rationality"``, ``"reward.<feature>"``),
            or one comma-separated string.
        method: ``"map"`` (MAP + Laplace), ``"grid"`` (1–2 parameters), ``"svi"``,
            ``"nuts"``.
        per_person: the listed names with a per-person hierarchical prior.
        tracker: ``None`` (the model file's), ``"exact"`` or a ``TrackerSettings``.
        tracker_seeds: K of the Monte-Carlo error (:func:`~.methods.mc_error.tracker_mc_error`).
        theta_known: condition on the traces' recorded θ̂.
        priors: priors that replace ``[fit.priors]`` and the defaults, by name.
        seed: the tracker's seed (the fit's deterministic density) and the draws'.
        hyper_scale: τ of the per-person scales' HalfNormal(τ).
        likelihood: an object with the likelihood interface to fit instead of the model
            file's (e.g. a likelihood built once and reused).
        method_options: the method's keyword arguments (``num_steps``, ``lr``, ``size``,
            ``width``, ``num_warmup``, ``num_samples``, ``num_chains``, ``num_draws``).

    Returns:
        β alone (no ``likelihood``): :func:`~.fit.fit_beta`'s
        :class:`~.fit.FitResult`; otherwise a :class:`ParamFitResult`.
    """
    names = _names(params)
    per_person = tuple(canonical_name(n) for n in per_person)
    if method not in METHODS:
        raise FitError(f"method must be one of {METHODS}, got {method!r}")
    if tracker_seeds < 1:
        raise FitError(f"tracker_seeds must be ≥ 1, got {tracker_seeds}")
    if names == ("beta",) and likelihood is None:
        return _fit_beta_only(traces, cfg, method=method, per_person=per_person,
                              tracker=tracker, tracker_seeds=tracker_seeds,
                              theta_known=theta_known,
                              priors=priors, seed=seed, progress=progress, **method_options)
    t0 = time.perf_counter()
    with flush_denormal():
        lik = likelihood
        if lik is None:
            try:
                from .likelihoods import build_likelihood
            except ImportError as exc:  # pragma: no cover - the layer ships with the package
                raise FitError("fitting parameters other than β needs the likelihood layer "
                               "(pfhdp_torch.inference.likelihoods)") from exc
            other = [n for n in per_person if n != "beta"]
            if other:
                raise FitError(f"per-person values of {', '.join(other)}: the model's "
                               "likelihood takes one value per trace for beta only")
            lik = build_likelihood(traces, cfg, params=names, tracker=tracker,
                                   theta_known=theta_known, seed=seed)
        if tuple(lik.param_names) != names:
            raise FitError(f"the likelihood fits {list(lik.param_names)}, not {list(names)}")
        file_priors = cfg.fit_priors if isinstance(cfg, ModelConfig) else {}
        chosen = priors_for(names, lik.defaults(), {**file_priors, **dict(priors or {})})
        person_names, person_index = traces.persons()
        obj = Objective(lik, chosen, per_person=per_person, person_index=person_index.cpu(),
                        person_names=person_names, hyper_scale=hyper_scale, seed=seed)
        post = run_method(obj, method, seed=seed, progress=progress, **method_options)
        seeds = [seed + k for k in range(tracker_seeds)]
        mc = tracker_mc_error(obj, post.point, post.cov, seeds)
    result = ParamFitResult(posterior=post, trace_ids=traces.ids, priors=chosen,
                            tracker_mc=mc, tracker=getattr(lik, "tracker_description", ""),
                            config=cfg if isinstance(cfg, ModelConfig) else None,
                            objective=obj)
    result.settings = {"params": list(names), "per_person": list(per_person),
                       "theta_known": theta_known, "seed": seed, "tracker_seeds": tracker_seeds,
                       "num_traces": len(traces), "num_steps": int(traces.num_moves)}
    if mc.get("log_lik_sd"):
        result.notes.append(f"tracker Monte-Carlo error over {tracker_seeds} seeds: sd of the "
                            f"log-likelihood {mc['log_lik_sd']:.3g} nats")
    result.seconds = time.perf_counter() - t0
    return result


def _fit_beta_only(traces, cfg, *, method, per_person, tracker, tracker_seeds, theta_known,
                   priors, seed, progress, **options):
    """β alone: :func:`~.fit.fit_beta` with the prior of β from ``priors``,
    ``[fit.priors]`` or the default LogNormal(0, 1)."""
    from .fit import fit_beta

    if per_person not in ((), ("beta",)):
        raise FitError(f"per_person names {list(per_person)} that are not fitted; the fitted "
                       "parameters are ['beta']")
    file_priors = cfg.fit_priors if isinstance(cfg, ModelConfig) else {}
    prior = {**file_priors, **dict(priors or {})}.get("beta", Prior("LogNormal", 0.0, 1.0))
    rename = {"size": "grid_size", "width": "grid_width"}
    options = {rename.get(k, k): v for k, v in options.items()}
    return fit_beta(traces, cfg, method=method, per_person=bool(per_person),
                    theta_known=theta_known, prior_loc=prior.loc, prior_scale=prior.scale,
                    tracker=tracker, seed=seed, progress=progress, tracker_seeds=tracker_seeds,
                    **options)
