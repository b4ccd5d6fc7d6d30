"""The parameter likelihood interface (docs/model.md §7.1): log p(D_i | θ, values) per trace
and θ for a vector of named parameters of the human model.

Parameters (names as in fitting):

    beta                       β of Eq. 1 (> 0; 0-d, or one per trace ``[trace]``)
    robot.soft_rationality     λ_R of the soft robot she assumes (> 0), in her tracker
                               (Eq. 11) and her planning (docs/model.md §2.3)
    reward.<feature>           the weight w_k of a reward feature, R = Σ_k w_k φ_k (signed)

For trace i of game g,

    table[i, θ] = Σ_t log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; values)                 (Eq. 1)
    log p(D_i | values) = log Σ_θ p_g(θ) exp(table[i, θ])   (or at the known θ̂_i)

with Qᵈ from the depth-d recursion on Q*(values) (value iteration of the game whose
reward has the given weights, differentiated at its fixed point) and b_H⁽ᵗ⁾ from the
human's tracker run with the robot model of those values. Parameters not listed keep the
model file's values. Every entry of the table is differentiable in every listed value.

:class:`ParamLikelihood` is that interface over one or several games; its groups
(:mod:`.exact`, :mod:`.tracker`) are the per-game computations. Methods that fit the
parameters need nothing else (they know nothing of trackers, planners or games).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import torch

from ...errors import FitError
from ...game import CIRLGame

__all__ = ["PARAM_BETA", "PARAM_LAMBDA", "REWARD_PREFIX", "ParamLikelihood",
           "check_param_names", "reward_feature_names"]

PARAM_BETA = "beta"
PARAM_LAMBDA = "robot.soft_rationality"
REWARD_PREFIX = "reward."
#: the parameters that must be > 0
POSITIVE = (PARAM_BETA, PARAM_LAMBDA)


def reward_feature_names(game: CIRLGame) -> tuple[str, ...]:
    """The game's named reward features (``()`` for a game built without them)."""
    return tuple(getattr(game, "reward_feature_names", None) or ())


def valid_param_names(game: CIRLGame) -> tuple[str, ...]:
    """Every parameter name a likelihood on ``game`` accepts."""
    return (PARAM_BETA, PARAM_LAMBDA,
            *(REWARD_PREFIX + f for f in reward_feature_names(game)))


def check_param_names(names: Sequence[str], games: Mapping[str, CIRLGame]) -> tuple[str, ...]:
    """``names`` as a tuple, each valid for every game; otherwise a :class:`FitError` naming
    the first unknown one (and the game that lacks it) and listing the valid names."""
    if isinstance(names, str):
        names = (names,)
    names = tuple(names)
    if not names:
        raise FitError("params: list at least one parameter (e.g. 'beta')")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise FitError(f"params: {dup[0]!r} is listed twice")
    for name in names:
        for key, game in games.items():
            valid = valid_param_names(game)
            if name not in valid:
                where = f" of game {key!r}" if len(games) > 1 else ""
                raise FitError(f"unknown parameter {name!r}{where}; valid parameters: "
                               f"{', '.join(valid)}")
    return names


class ParamLikelihood:
    """log p(D_i | θ, values) for traces of one or several games (the module docstring).

    Built by :func:`~pfhdp_torch.inference.likelihoods.build_likelihood`.

    Args:
        groups: ``{game key: group}``, each an :class:`~.exact.ExactGroup` or
            :class:`~.tracker.TrackerGroup` over that game's traces.
        rows: ``{game key: [n_g] long}``, the rows of the set's traces in each group.
        param_names: the listed parameters (validated).
        theta: θ̂ per trace ``[trace]`` long when ``theta_known``, else ``None``.
        log_prior: log p_g(θ) per trace ``[trace, theta]`` (−inf past a game's |Θ|).

    Attributes:
        param_names, num_traces, num_thetas, tracker_description.
    """

    def __init__(self, groups: dict, rows: dict, param_names: tuple[str, ...], *,
                 theta: torch.Tensor | None, log_prior: torch.Tensor):
        self.groups, self.rows = groups, rows
        self.param_names = tuple(param_names)
        self.theta = theta
        self.log_prior = log_prior
        self.num_traces, self.num_thetas = log_prior.shape
        self.dtype, self.device = log_prior.dtype, log_prior.device
        # trace i's row among the groups' tables stacked in group order
        self._unstack = torch.argsort(torch.cat([rows[k] for k in groups]))
        self._defaults = self._common_defaults()

    # ----------------------------------------------------------------- values
    def _common_defaults(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name in self.param_names:
            vals = {k: g.defaults()[name] for k, g in self.groups.items()}
            distinct = sorted(set(vals.values()))
            if len(distinct) > 1 and name != PARAM_BETA:
                raise FitError(f"the games' model files disagree on {name} "
                               f"({', '.join(f'{k}: {v:g}' for k, v in vals.items())}); one "
                               "fit has one value of it across games: fit the games apart")
            out[name] = next(iter(vals.values()))
        return out

    def defaults(self) -> dict[str, float]:
        """The model file's value of every listed parameter (β from ``[human] beta``, λ_R
        the file's or the game-scale default, or the traces' recorded one; a weight the
        game's)."""
        return dict(self._defaults)

    def _values(self, values: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The listed values as tensors of the likelihood's dtype and device, checked:
        known names, shapes (β 0-d or ``[trace]``, the others 0-d), positivity."""
        unknown = [k for k in values if k not in self.param_names]
        if unknown:
            raise FitError(f"value given for {unknown[0]!r}, which is not a listed parameter "
                           f"of this likelihood ({', '.join(self.param_names)})")
        out = {}
        for name in self.param_names:
            v = values.get(name, self._defaults[name])
            v = torch.as_tensor(v, dtype=self.dtype) if not isinstance(v, torch.Tensor) else v
            v = v.to(device=self.device, dtype=self.dtype)
            ok_shape = v.dim() == 0 or (name == PARAM_BETA and v.shape == (self.num_traces,))
            if not ok_shape:
                want = f"0-d or [{self.num_traces}]" if name == PARAM_BETA else "0-d"
                raise ValueError(f"value of {name!r} must be {want}, got shape "
                                 f"{tuple(v.shape)}")
            d = v.detach()
            if not bool(torch.isfinite(d).all()):
                raise ValueError(f"value of {name!r} must be finite, got {d.tolist()}")
            if name in POSITIVE and not bool((d > 0).all()):
                raise ValueError(f"value of {name!r} must be > 0, got {d.tolist()}")
            out[name] = v
        return out

    def _group_values(self, vals: dict, key: str) -> dict:
        b = vals.get(PARAM_BETA)
        if b is not None and b.dim() == 1:
            vals = dict(vals)
            vals[PARAM_BETA] = b[self.rows[key]]
        return vals

    # ----------------------------------------------------------------- tables
    def _stack(self, tabs: list[torch.Tensor]) -> torch.Tensor:
        pad = [torch.nn.functional.pad(t, (0, self.num_thetas - t.shape[-1])) for t in tabs]
        return torch.cat(pad, -2).index_select(-2, self._unstack)

    def log_lik_table(self, values: Mapping[str, torch.Tensor], *, seed: int | None = 0
                      ) -> torch.Tensor:
        """Σ_t log π_H(a_H⁽ᵗ⁾ | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; values), ``[trace, theta]`` (0 past a
        game's |Θ|), differentiable in every value.

        Args:
            values: ``{name: tensor}`` for (some of) :attr:`param_names`; ``beta`` 0-d or
                ``[trace]``, the others 0-d. Names left out keep the model file's value.
            seed: the tracker's random numbers where the tracker depends on a value (a
                fixed seed: a deterministic function of the values; ``None``: fresh ones
                per call); ignored where it does not.
        """
        vals = self._values(values)
        return self._stack([g.table(self._group_values(vals, k), seed=seed)
                            for k, g in self.groups.items()])

    def log_marginal(self, table: torch.Tensor) -> torch.Tensor:
        """log p(D_i | values) ``[trace]``: θ̂ summed out under each game's prior, or at the
        known θ̂_i with its prior term."""
        joint = table + self.log_prior
        if self.theta is not None:
            return joint.gather(-1, self.theta[:, None]).squeeze(-1)
        return torch.logsumexp(joint, -1)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        """p(θ̂_i | D_i, values) ``[trace, theta]`` (one-hot at a known θ̂_i)."""
        if self.theta is not None:
            return torch.nn.functional.one_hot(self.theta, self.num_thetas).to(table.dtype)
        return torch.softmax(table + self.log_prior, -1)

    def tracker_log_lik(self, values: Mapping[str, torch.Tensor], seeds: Sequence[int]
                        ) -> torch.Tensor:
        """log p(D_i | values) with the human's tracker re-run under each seed, ``[seed,
        trace]`` (its Monte-Carlo error: the spread over rows; every row is the same for
        an exact tracker or a game that needs none). No autograd graph is kept."""
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("tracker_log_lik needs at least one seed")
        with torch.no_grad():
            vals = self._values(values)
            rows = []
            for s in seeds:
                tabs = [g.table(self._group_values(vals, k), seed=s, retrack=True)
                        for k, g in self.groups.items()]
                rows.append(self.log_marginal(self._stack(tabs)))
            return torch.stack(rows)

    @property
    def tracker_description(self) -> str:
        """What tracker the likelihood runs, per game where they differ (for fit.json)."""
        desc = {k: g.tracker_description for k, g in self.groups.items()}
        distinct = sorted(set(desc.values()))
        if len(distinct) == 1:
            return distinct[0]
        return "; ".join(f"{k}: {d}" for k, d in desc.items())

    def __repr__(self) -> str:
        return (f"ParamLikelihood(params={self.param_names}, traces={self.num_traces}, "
                f"games={list(self.groups)})")


def log_prior_rows(games: Mapping[str, CIRLGame], rows: Mapping[str, torch.Tensor],
                   num_traces: int, dtype, device) -> torch.Tensor:
    """log p_g(θ) per trace ``[trace, max |Θ|]`` (−inf past a game's |Θ|)."""
    TH = max(g.num_thetas for g in games.values())
    out = torch.full((num_traces, TH), -math.inf, dtype=dtype, device=device)
    for k, g in games.items():
        out[rows[k], : g.num_thetas] = g.prior.to(dtype=dtype, device=device).log()
    return out
