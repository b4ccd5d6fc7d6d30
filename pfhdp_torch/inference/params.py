"""The fitted parameters of the human model: names, kinds, transforms and default priors.

A fit works on a vector of named parameters (docs/fitting.md, "Fitting several parameters"):

==========================  ========  ===========  ================================
name                        kind      u            default prior
==========================  ========  ===========  ================================
``beta``                    positive  log β        LogNormal(0, 1) (``fit-beta``'s)
``robot.soft_rationality``  positive  log λ_R      LogNormal(log λ_R⁽⁰⁾, 1)
``reward.<feature>``        signed    w            Normal(w⁽⁰⁾, max(|w⁽⁰⁾|, 1))
==========================  ========  ===========  ================================

λ_R⁽⁰⁾ and w⁽⁰⁾ are the model file's values (``[robot] soft_rationality``, or the game-scale
default; the game's reward weights). Every method works in the unconstrained coordinates u,
where each prior is a Normal: LogNormal(μ, σ) on x > 0 is Normal(μ, σ) on u = log x (the
Jacobian |dx/du| = x folded in), Normal(μ, σ) on a signed weight is itself. A model file
overrides defaults in ``[fit.priors]``::

    [fit.priors]
    beta = {dist = "LogNormal", loc = 0.5, scale = 0.7}
    "robot.soft_rationality" = {dist = "LogNormal", loc = 4.9, scale = 1.0}
    "reward.step_cost" = {dist = "Normal", loc = 1.0, scale = 0.5}

(``loc``/``scale`` of a LogNormal are those of log x.) Positive parameters take a
LogNormal only, signed ones a Normal only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from ..errors import FitError

__all__ = ["ALIASES", "POSITIVE", "REWARD_PREFIX", "ParamSpec", "Prior", "canonical_name",
           "default_prior", "param_spec",
           "parse_priors", "priors_for", "priors_to_toml"]

#: the positive parameters (log transform, LogNormal prior); every ``reward.<feature>`` is signed
POSITIVE = ("beta", "robot.soft_rationality")
#: the prefix of a reward weight's parameter name
REWARD_PREFIX = "reward."
#: the prior family of each kind
_FAMILY = {"positive": "LogNormal", "signed": "Normal"}
#: prior sd of log λ_R around the model file's value
SOFT_RATIONALITY_PRIOR_SCALE = 1.0
#: prior sd of a reward weight w is max(|w⁽⁰⁾|, this)
REWARD_PRIOR_MIN_SCALE = 1.0


@dataclass(frozen=True)
class Prior:
    """A prior on one parameter, stored as the Normal(loc, scale) of its unconstrained u.

    ``dist``: ``"LogNormal"`` (positive parameters: log x ~ Normal(loc, scale)) or
    ``"Normal"`` (signed: x ~ Normal(loc, scale))."""

    dist: str
    loc: float
    scale: float

    def log_prob_u(self, u: torch.Tensor) -> torch.Tensor:
        """log p(u), u the unconstrained coordinate (any shape): log N(u | loc, scale²)
        = −½ ((u − loc)/scale)² − log scale − ½ log 2π (for a LogNormal this is the
        density of log x, the Jacobian included)."""
        z = (u - self.loc) / self.scale
        return -0.5 * z * z - math.log(self.scale) - 0.5 * math.log(2 * math.pi)

    def as_dict(self) -> dict:
        return {"dist": self.dist, "loc": self.loc, "scale": self.scale}


@dataclass(frozen=True)
class ParamSpec:
    """One fitted parameter: ``name``, ``kind`` (``"positive"`` or ``"signed"``)."""

    name: str
    kind: str

    @property
    def positive(self) -> bool:
        return self.kind == "positive"

    def to_unconstrained(self, x):
        """u = log x (positive) or x (signed); floats or tensors."""
        if not self.positive:
            return x
        return x.log() if isinstance(x, torch.Tensor) else math.log(x)

    def to_constrained(self, u):
        """x = exp u (positive) or u (signed); floats or tensors."""
        if not self.positive:
            return u
        return u.exp() if isinstance(u, torch.Tensor) else math.exp(u)


#: short names accepted for parameters (``--params beta,observer.cost``)
ALIASES = {"observer.cost": "reward.observer.cost"}


def canonical_name(name: str) -> str:
    """A parameter's full name (:data:`ALIASES` resolved: ``observer.cost`` is the weight
    ``reward.observer.cost`` of an observer game, docs/teaching.md)."""
    return ALIASES.get(name, name) if isinstance(name, str) else name


def param_spec(name: str, *, where: str = "params") -> ParamSpec:
    """The :class:`ParamSpec` of a parameter name, or :class:`~pfhdp_torch.errors.FitError`
    naming it and the valid forms."""
    if not isinstance(name, str):
        raise FitError(f"{where}: a parameter name must be a string, got {name!r}")
    if name in POSITIVE:
        return ParamSpec(name, "positive")
    if name.startswith(REWARD_PREFIX) and len(name) > len(REWARD_PREFIX):
        return ParamSpec(name, "signed")
    raise FitError(f"{where}: unknown parameter {name!r}; the fitted parameters are "
                   f"{', '.join(POSITIVE)} and reward.<feature> (a reward weight by its "
                   "feature name, e.g. reward.step_cost)")


def default_prior(name: str, default: float) -> Prior:
    """The documented default prior of ``name`` given the model file's value ``default``
    (β: LogNormal(0, 1), the prior of ``fit-beta``; λ_R: LogNormal(log λ_R⁽⁰⁾, 1); a
    reward weight: Normal(w⁽⁰⁾, max(|w⁽⁰⁾|, 1)))."""
    spec = param_spec(name)
    if name == "beta":
        return Prior("LogNormal", 0.0, 1.0)
    if spec.positive:
        if not (default > 0 and math.isfinite(default)):
            raise FitError(f"{name}: the model's value {default!r} is not a positive number; "
                           "give its prior in [fit.priors]")
        return Prior("LogNormal", math.log(default), SOFT_RATIONALITY_PRIOR_SCALE)
    return Prior("Normal", float(default), max(abs(float(default)), REWARD_PRIOR_MIN_SCALE))


def parse_priors(raw, *, where: str) -> dict[str, Prior]:
    """Validate a ``[fit.priors]`` table: ``{name: {dist, loc, scale}}``. Errors name the
    file (``where``) and the key."""
    if not isinstance(raw, Mapping):
        raise FitError(f"{where}: [fit.priors] must be a table of name = {{dist, loc, scale}}")
    out = {}
    for name, spec in raw.items():
        key = f"{where}: [fit.priors] {name!r}"
        kind = param_spec(name, where=f"{where}: [fit.priors]").kind
        if not isinstance(spec, Mapping):
            raise FitError(f"{key} must be an inline table {{dist = ..., loc = ..., scale = ...}}, "
                           f"got {spec!r}")
        extra = set(spec) - {"dist", "loc", "scale"}
        if extra:
            raise FitError(f"{key}: unknown key(s) {sorted(extra)}; expected dist, loc, scale")
        missing = [k for k in ("dist", "loc", "scale") if k not in spec]
        if missing:
            raise FitError(f"{key}: missing {', '.join(missing)}")
        family = _FAMILY[kind]
        if spec["dist"] != family:
            raise FitError(f"{key}: dist must be {family!r} for a {kind} parameter, got "
                           f"{spec['dist']!r}")
        vals = {}
        for k in ("loc", "scale"):
            v = spec[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FitError(f"{key}: {k} must be a finite number, got {v!r}")
            vals[k] = float(v)
        if vals["scale"] <= 0:
            raise FitError(f"{key}: scale must be > 0, got {vals['scale']!r}")
        out[canonical_name(name)] = Prior(family, vals["loc"], vals["scale"])
    return out


def priors_to_toml(priors: Mapping[str, Prior]) -> list[str]:
    """The ``[fit.priors]`` lines of a model file (round-trips through :func:`parse_priors`)."""
    if not priors:
        return []
    lines = ["", "[fit.priors]"]
    for name, p in priors.items():
        key = name if name.isidentifier() else '"' + name + '"'
        lines.append(f'{key} = {{dist = "{p.dist}", loc = {p.loc!r}, scale = {p.scale!r}}}')
    return lines


def priors_for(names: Sequence[str], defaults: Mapping[str, float],
               given: Mapping[str, Prior] | None = None) -> dict[str, Prior]:
    """The prior of each name: ``given`` (``[fit.priors]`` or the caller's) where set, else
    :func:`default_prior` around ``defaults[name]``."""
    given = dict(given or {})
    return {n: given[n] if n in given else default_prior(n, float(defaults[n])) for n in names}
