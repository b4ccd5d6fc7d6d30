"""Likelihoods of recorded human actions over named parameters of the human model
(docs/model.md §7.1): one small interface, :class:`ParamLikelihood`, over

* the exact tracker-free path (depth 0, |Θ| = 1 or a one-action robot),
* the tracker path (depth ≥ 1: the human's tracker b_H(b_R) run at the values),
* many games (each trace's game with its own model file),

built by :func:`build_likelihood`. Fitting methods take a :class:`ParamLikelihood` (or
any object with its methods) and need to know nothing of trackers, planners or games.

Example::

    >>> from pfhdp_torch import load_model, read_traces
    >>> from pfhdp_torch.inference.likelihoods import build_likelihood
    >>> cfg = load_model("chefworld-4x3")
    >>> traces = read_traces("runs/sim/traces.jsonl", cfg.build_game(torch.float64))
    >>> lik = build_likelihood(traces, cfg, params=("beta", "robot.soft_rationality"))
    >>> vals = {k: torch.tensor(v, dtype=torch.float64, requires_grad=True)
    ...         for k, v in lik.defaults().items()}
    >>> lik.log_marginal(lik.log_lik_table(vals)).sum().backward()
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ...config import ModelConfig
from ...errors import FitError
from ..model import describe_tracker
from ..traces import TraceSet
from .base import ParamLikelihood, check_param_names, log_prior_rows
from .groups import ExactGroup, ModelGroup, TrackerGroup

__all__ = ["ParamLikelihood", "build_likelihood"]


def _configs(traces: TraceSet, cfg) -> dict[str, ModelConfig]:
    configs = ({k: cfg for k in traces.games} if isinstance(cfg, ModelConfig) else dict(cfg))
    missing = [k for k in traces.games if k not in configs]
    if missing:
        raise FitError(f"no model file for game(s) {missing[:5]} of the traces")
    return {k: configs[k] for k in traces.games}


def build_likelihood(traces: TraceSet, cfg, params: Sequence[str] = ("beta",), *,
                     tracker=None, theta_known: bool = False, share_beta: bool = False,
                     num_particles: int | None = None, seed: int = 0) -> ParamLikelihood:
    """The :class:`ParamLikelihood` of traces and their model file(s).

    Args:
        traces: validated traces of one or several games.
        cfg: a :class:`~pfhdp_torch.config.ModelConfig`, or ``{game key: ModelConfig}``
            for traces of several games (their ``[human]`` settings must agree).
        params: the parameter names (``beta``, ``robot.soft_rationality``,
            ``reward.<feature>``), each valid for every game (else :class:`FitError`
            naming it and listing the valid ones).
        tracker: the human's tracker: ``None`` — the model file's ``[tracker]``
            (rejuvenation, κ, particles, prior; :func:`~..model.tracker_settings`);
            ``"exact"`` — b_H = b_R exactly (an atom at the game's prior); or a
            :class:`~..model.TrackerSettings`.
        theta_known: condition on each trace's recorded θ̂ instead of summing it out.
        share_beta: β_R = β (β then also flows through the tracker).
        num_particles: overrides N_b of the model file's tracker.
        seed: the tracker's seed.
    """
    from ..exact import ExactBetaModel
    from ..fit import build_beta_model

    configs = _configs(traces, cfg)
    names = check_param_names(params, traces.games)
    single = isinstance(cfg, ModelConfig) or len(configs) == 1
    one_cfg = cfg if isinstance(cfg, ModelConfig) else (next(iter(configs.values()))
                                                        if single else configs)
    kw = dict(theta_known=theta_known, share_beta=share_beta, num_particles=num_particles,
              seed=seed)
    games = traces.games
    first = next(iter(games.values()))
    dtype, dev = first.dtype, traces.device
    if names == ("beta",):  # the fit's own model: the numbers of fit-beta
        from ..datasets import common_setting

        model = build_beta_model(traces, one_cfg, tracker=tracker, **kw)
        desc = describe_tracker(model)
        beta = common_setting(configs, "human", "beta")
        rows = {"all": torch.arange(len(traces), device=dev)}
        groups = {"all": ModelGroup(model, beta=beta, tracker_description=desc)}
    else:
        rows = _rows(traces)
        groups = {}
        for k, sub in traces.by_game().items():
            c = configs[k]
            model = build_beta_model(sub, c, tracker=tracker, **kw)
            if isinstance(model, ExactBetaModel):
                lam = c.on_game_scale(sub.game).robot.soft_rationality
                groups[k] = ExactGroup(model, names, beta=c.human.beta, soft_rationality=lam,
                                       robot_model=c.human.robot_model)
            else:
                groups[k] = TrackerGroup(model, names, beta=c.human.beta)
    log_prior = log_prior_rows(games, _rows(traces), len(traces), dtype, dev)
    theta = None
    if theta_known:
        theta = traces.thetas().to(dev)
        if bool((theta < 0).any()):
            missing = [traces.ids[i] for i in (theta < 0).nonzero().flatten().tolist()]
            raise FitError(f"theta_known needs θ̂ for every trace; missing for {missing[:5]}")
    return ParamLikelihood(groups, rows, names, theta=theta, log_prior=log_prior)


def _rows(traces: TraceSet) -> dict[str, torch.Tensor]:
    rows: dict[str, list[int]] = {}
    for i, k in enumerate(traces.game_keys):
        rows.setdefault(k, []).append(i)
    return {k: torch.tensor(v, dtype=torch.long, device=traces.device) for k, v in rows.items()}
