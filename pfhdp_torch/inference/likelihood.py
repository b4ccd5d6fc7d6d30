"""The log-likelihood of recorded human actions as a differentiable function of β
(docs/model.md §7).

For trace i with steps t = 0 … T_i − 1 and the human's estimate b_H⁽ᵗ⁾ = b_H(b_R)⁽ᵗ⁾ of the
robot's belief (her tracker run over the trace's history, docs/model.md §2.5):

    log p(D_i | β, θ)  = Σ_t log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β)          (Eq. 1)
    log p(D_i | β)     = log Σ_θ p(θ) p(D_i | β, θ)        (θ̂ unknown: marginalised)
                       = log p(θ̂_i) + log p(D_i | β, θ̂_i)  (θ̂ known, as the Pyro model's
                                                             observed θ̂ site)
    log p(D | β)       = Σ_i log p(D_i | β).

:func:`trace_log_likelihood` is the public entry point; :func:`group_log_likelihood` is
the computation for one group of traces that share a game and one
:class:`~.model.BetaModel` (today a :class:`~.traces.TraceSet` is one group). Alternative
computations of a group (e.g. an exact path that needs no tracker) plug in at
:func:`group_log_likelihood`.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict

import torch

from ..config import ModelConfig
from .model import BetaModel, TrackerSettings
from .traces import TraceSet

__all__ = ["group_log_likelihood", "trace_groups", "trace_log_likelihood"]


def group_log_likelihood(model: BetaModel, beta, *, seed: int | None = 0) -> torch.Tensor:
    """log p(D_i | β) for every trace of one group, ``[trace]``.

    Args:
        model: the group's :class:`~.model.BetaModel` (game, planner, tracker settings).
        beta: β as a float, a 0-d tensor (may require grad), or per trace ``[trace]``.
        seed: with ``model.share_beta`` the tracker re-runs at β; ``seed`` fixes its random
            numbers (the same β gives the same value: a deterministic, differentiable
            function), ``None`` draws fresh ones per call (unbiased stochastic gradients in
            the Ścibior–Wood sense). Ignored when the tracker does not depend on β.
    Returns:
        ``[trace]``, in the autograd graph of ``beta``.
    """
    return model.log_marginal(model.log_lik_table(beta, seed=seed))


_CACHE_SIZE = 4
_cache: OrderedDict = OrderedDict()


def _cached_model(traces: TraceSet, cfg: ModelConfig, *, share_beta: bool, theta_known: bool,
                  tracker: TrackerSettings | None, num_particles: int | None) -> BetaModel:
    """The :class:`~.model.BetaModel` of (traces, cfg, options), built once and reused while
    the same TraceSet object is alive (its tracker run is the expensive part)."""
    from .fit import build_beta_model

    text = (cfg.to_toml() if isinstance(cfg, ModelConfig)
            else tuple((k, c.to_toml()) for k, c in cfg.items()))  # one file per game
    key = (id(traces), text, share_beta, theta_known, repr(tracker), num_particles)
    hit = _cache.get(key)
    if hit is not None and hit[0]() is traces:
        _cache.move_to_end(key)
        return hit[1]
    model = build_beta_model(traces, cfg, theta_known=theta_known, share_beta=share_beta,
                             num_particles=num_particles, tracker=tracker)
    _cache[key] = (weakref.ref(traces), model)
    while len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return model


def trace_groups(traces: TraceSet, cfg: ModelConfig, *, share_beta: bool = False,
                 theta_known: bool = False, tracker: TrackerSettings | None = None,
                 num_particles: int | None = None) -> list[BetaModel]:
    """The groups of traces that are computed together, one :class:`~.model.BetaModel` each
    (today: one group, as a :class:`~.traces.TraceSet` holds the traces of one game)."""
    return [_cached_model(traces, cfg, share_beta=share_beta, theta_known=theta_known,
                          tracker=tracker, num_particles=num_particles)]


_PARAM_CACHE: OrderedDict = OrderedDict()


def _cached_likelihood(traces: TraceSet, cfg, names: tuple[str, ...], **kw):
    """The :class:`~.likelihoods.ParamLikelihood` of (traces, cfg, names, options), built once
    and reused while the same TraceSet object is alive."""
    from .likelihoods import build_likelihood

    text = (cfg.to_toml() if isinstance(cfg, ModelConfig)
            else tuple((k, c.to_toml()) for k, c in cfg.items()))
    key = (id(traces), text, names, tuple((k, repr(v)) for k, v in sorted(kw.items())))
    hit = _PARAM_CACHE.get(key)
    if hit is not None and hit[0]() is traces:
        _PARAM_CACHE.move_to_end(key)
        return hit[1]
    lik = build_likelihood(traces, cfg, names, **kw)
    _PARAM_CACHE[key] = (weakref.ref(traces), lik)
    while len(_PARAM_CACHE) > _CACHE_SIZE:
        _PARAM_CACHE.popitem(last=False)
    return lik


def trace_log_likelihood(traces: TraceSet, cfg: ModelConfig, beta=None, *,
                         params=None, share_beta: bool = False,
                         theta_known: bool = False, tracker: TrackerSettings | str | None = None,
                         num_particles: int | None = None, seed: int | None = 0
                         ) -> torch.Tensor:
    """log p(all recorded human actions | β), θ̂ marginalised when unknown (docs/model.md §7).

        log p(D | β) = Σ_i log Σ_θ p(θ) Π_t π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, b_H(b_R)⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β)

    with π_H of Eq. 1 at the human's depth-d belief-space Q (docs/model.md §2.3) and
    b_H(b_R)⁽ᵗ⁾ her tracker's estimate after weighing on a_R⁽ᵗ⁾ (§2.5). Differentiable in
    ``beta``: through the planner always, and with ``share_beta=True`` (the robot's model of
    the human has her β, β_R = β) also through the tracker's particles and weights (the
    differentiable SMC filter, Ścibior–Wood resampling).

    Args:
        traces: validated traces (:func:`~.traces.read_traces`), ``trace`` of them with
            ``time`` steps (padded internally; masked steps do not count).
        cfg: the model file (game, the human's depth and robot model, tracker defaults);
            for traces of several games ``{game key: ModelConfig}`` (then the likelihood
            must need no tracker: docs/datasets.md).
        beta: β > 0: a float or a 0-d tensor (it may require grad); with ``params`` it
            may be left out (then ``params["beta"]`` or the model file's β).
        params: ``{name: 0-d tensor}`` of parameters of the human model to evaluate at
            (``beta``, ``robot.soft_rationality``, ``reward.<feature>``; docs/model.md
            §7.1): the result is differentiable in every one, through value iteration,
            the depth-d planner, the soft robot and the tracker
            (:func:`~.likelihoods.build_likelihood`). Names left out keep the model
            file's values. ``None``: the β-only likelihood as before.
        share_beta: β_R = β (β then flows through the tracker); else β_R is the traces'
            recorded robot setting and the tracker runs once.
        theta_known: condition on the traces' recorded θ̂ instead of marginalising it.
        tracker, num_particles: the fit's tracker: ``None`` the model file's
            (:func:`~.model.tracker_settings`), ``"exact"`` (b_H = b_R exactly), or a
            :class:`~.model.TrackerSettings`.
        seed: the tracker's random numbers with ``share_beta`` (see
            :func:`group_log_likelihood`; ``None``: fresh ones per call).
    Returns:
        a 0-d tensor (the traces' dtype), in the autograd graph of ``beta``.

    The model of the traces (planner, tracker run) is built on the first call and reused
    while the same ``traces`` object is alive, so repeated calls cost one planner
    evaluation over ``[trace, time]`` (plus a tracker run with ``share_beta``).

    Example::

        >>> import torch
        >>> from pfhdp_torch import load_model, read_traces, trace_log_likelihood
        >>> cfg = load_model("chefworld-4x3")
        >>> traces = read_traces("runs/sim/traces.jsonl", cfg.build_game())
        >>> log_beta = torch.zeros((), dtype=torch.float64, requires_grad=True)
        >>> ll = trace_log_likelihood(traces, cfg, log_beta.exp())   # 0-d tensor
        >>> ll.backward()                                             # d log p / d log β
        >>> log_beta.grad
    """
    dtype = next(iter(traces.games.values())).dtype
    if params is not None:
        values = dict(params)
        if beta is not None:
            if "beta" in values:
                raise ValueError("give beta either as the argument or in params, not both")
            values["beta"] = beta
        names = tuple(sorted(values, key=lambda n: (n != "beta", n)))
        lik = _cached_likelihood(traces, cfg, names, share_beta=share_beta,
                                 theta_known=theta_known, tracker=tracker,
                                 num_particles=num_particles)
        return lik.log_marginal(lik.log_lik_table(values, seed=seed)).sum()
    if beta is None:
        raise ValueError("trace_log_likelihood needs beta (or params)")
    if isinstance(beta, torch.Tensor):
        if beta.dim() != 0:
            raise ValueError(f"beta must be a float or a 0-d tensor, got shape "
                             f"{tuple(beta.shape)}")
        beta = beta.to(dtype)
        bad = not bool(torch.isfinite(beta.detach()) & (beta.detach() > 0))
    else:
        bad = not (isinstance(beta, (int, float)) and 0 < float(beta) < float("inf"))
    if bad:
        raise ValueError(f"beta must be a finite number > 0, got {beta!r}")
    if share_beta and not isinstance(beta, torch.Tensor):
        beta = torch.tensor(float(beta), dtype=dtype)
    total = torch.zeros((), dtype=dtype)
    for model in trace_groups(traces, cfg, share_beta=share_beta, theta_known=theta_known,
                              tracker=tracker, num_particles=num_particles):
        total = total + group_log_likelihood(model, beta, seed=seed).sum()
    return total
