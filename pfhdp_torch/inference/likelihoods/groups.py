"""The per-game computations behind :class:`~.base.ParamLikelihood`.

Each group holds one game's traces and the model file's human model, and gives
``table(values) -> [trace, theta]``, differentiable in the values:

* :class:`ExactGroup` — the tracker-free path (depth 0, |Θ| = 1 or a one-action robot:
  Qᵈ does not depend on the belief, docs/model.md §7): log π_H = log_softmax(β Qᵈ) at
  every recorded move, with Q⁰ = Q*(w) from value iteration (differentiated at its fixed
  point) and, at depth ≥ 1, the planner at the game's prior (any belief gives the same);
* :class:`TrackerGroup` — the tracker path (depth ≥ 1): the human's tracker b_H(b_R)⁽ᵗ⁾ run
  with her robot model at the values (λ_R, the reward weights, β_R = β with share-β),
  then Eq. 1 at her depth-d planner on that game;
* :class:`ModelGroup` — β alone: the fit's :class:`~..model.BetaModel` (of any kind) as it
  is, so that a β-only likelihood gives the numbers of ``fit-beta``.

A group whose listed values reach neither the game nor the robot model (β alone)
evaluates its base model, whose tracker ran once (unless share-β).
"""

from __future__ import annotations

import torch

from ...planning import BeliefSpacePlanner, value_iteration
from ..model import BetaModel, MultiGameBetaModel
from .base import PARAM_BETA, PARAM_LAMBDA, REWARD_PREFIX, reward_feature_names

__all__ = ["ExactGroup", "ModelGroup", "TrackerGroup", "game_at"]


def game_at(game, vals: dict):
    """The game with the listed reward weights (``reward.<feature>`` values) replaced,
    differentiable in them (``game.with_reward_weights``); ``game`` itself when none is
    listed."""
    weights = {k[len(REWARD_PREFIX):]: v for k, v in vals.items() if k.startswith(REWARD_PREFIX)}
    return game.with_reward_weights(weights) if weights else game


def _weight_defaults(game, names) -> dict[str, float]:
    return {n: float(game.reward_weight(n[len(REWARD_PREFIX):])) for n in names
            if n.startswith(REWARD_PREFIX) and n[len(REWARD_PREFIX):] in
            reward_feature_names(game)}


class _Group:
    """What the groups share: the listed names, the defaults, seeds for ``seed=None``."""

    def __init__(self, names: tuple[str, ...], defaults: dict[str, float]):
        self.names = names
        self._defaults = defaults
        self._generation = 0
        # the values reach the game or the robot model: re-plan (and re-track) per call
        self.replans = any(n != PARAM_BETA for n in names)

    def defaults(self) -> dict[str, float]:
        return dict(self._defaults)

    def _beta(self, vals: dict):
        return vals.get(PARAM_BETA, self._defaults[PARAM_BETA])

    def _fresh_seed(self, seed: int | None, base: int) -> int:
        if seed is not None:
            return seed
        self._generation += 1
        return base + self._generation


class ModelGroup(_Group):
    """β alone on the fit's model (a :class:`~..model.BetaModel`, its multi-game or exact
    kind): the same numbers as ``fit-beta``.

    Args:
        model: the model of :func:`~..fit.build_beta_model`.
        beta: the model file's β.
    """

    def __init__(self, model, *, beta: float, tracker_description: str):
        super().__init__((PARAM_BETA,), {PARAM_BETA: float(beta)})
        self.model = model
        self.tracker_description = tracker_description

    def table(self, vals: dict, *, seed: int | None = 0, retrack: bool = False):
        beta = self._beta(vals)
        if not retrack:
            return self.model.log_lik_table(beta, seed=seed)
        if not isinstance(self.model, MultiGameBetaModel):
            return _retracked_table(self.model, beta, seed)
        parts = self.model.parts
        TH = self.model.num_thetas
        tabs = []
        for k, part in parts.items():
            b = beta
            if isinstance(beta, torch.Tensor) and beta.dim() == 1:
                b = beta[self.model.index[k]]
            tab = _retracked_table(part, b, seed)
            tabs.append(torch.nn.functional.pad(tab, (0, TH - tab.shape[-1])))
        # the games' rows stacked in part order, then put back in the set's trace order
        return torch.cat(tabs).index_select(0, self.model._unstack)


def _retracked_table(part, beta, seed: int):
    """A part's table with its tracker re-run under ``seed`` (for the Monte-Carlo error)."""
    if type(part) is not BetaModel:
        return part.log_lik_table(beta, seed=seed)
    beta_r = _beta_r_of(part, beta)
    b_h, _ = part.track(beta_r, seed=seed)
    return part.table_of(part.log_pi_at(part.planner, b_h, beta))


def _beta_r_of(part: BetaModel, beta):
    """β_R the tracker runs with: β itself with share-β, else the recorded β_R."""
    if part.share_beta:
        if isinstance(beta, torch.Tensor):
            return beta
        return torch.tensor(float(beta), dtype=part.game.dtype, device=part.game.device)
    return part._beta_r_arg(part.beta_r)


class ExactGroup(_Group):
    """The tracker-free path on one game (module docstring).

    Args:
        model: the game's :class:`~..exact.ExactBetaModel` (its packed moves; β alone
            evaluates it as it is).
        names: the listed parameters.
        beta, soft_rationality: the model file's β and λ_R (λ_R on the game's scale).
        robot_model: the human's reading of the robot in her planning.
    """

    tracker_description = "none (the likelihood does not depend on the tracker)"

    def __init__(self, model, names: tuple[str, ...], *, beta: float, soft_rationality: float,
                 robot_model: str):
        game = model.game
        defaults = {PARAM_BETA: float(beta), PARAM_LAMBDA: float(soft_rationality),
                    **_weight_defaults(game, names)}
        super().__init__(names, defaults)
        self.model, self.game, self.depth = model, game, model.depth
        self.robot_model = robot_model
        self.tracker_description = f"none: {model.reason}"
        pk = model.lik.packed
        self.states, self.actions_r, self.actions_h = pk.states, pk.actions_r, pk.actions_h
        self.trace_of_move = pk.trace

    def table(self, vals: dict, *, seed: int | None = 0, retrack: bool = False):
        beta = self._beta(vals)
        if not self.replans:
            return self.model.log_lik_table(beta)
        game = game_at(self.game, vals)
        qstar = value_iteration(game)  # in the graph of the weights
        bm = beta
        if isinstance(beta, torch.Tensor) and beta.dim() == 1:
            bm = beta[self.trace_of_move]  # β per move
        lam = vals.get(PARAM_LAMBDA, self._defaults[PARAM_LAMBDA])
        planner = BeliefSpacePlanner(game, depth=self.depth, qstar=qstar,
                                     robot_model=self.robot_model, soft_rationality=lam)
        # Eq. 1 over the offered actions at Qᵈ (Q⁰ = Q* at depth 0); any belief will do:
        # on this path Qᵈ does not depend on it
        belief = game.prior.expand(*self.states.shape, game.num_thetas)
        lp = planner.log_pi_h_at(self.states, belief, self.actions_r, bm)  # [move, AH, Θ]
        idx = self.actions_h[:, None, None].expand(lp.shape[0], 1, lp.shape[2])
        ll = lp.gather(1, idx).squeeze(1)  # [move, Θ]
        table = torch.zeros(self.model.num_traces, game.num_thetas, dtype=ll.dtype,
                            device=ll.device)
        return table.index_add(0, self.trace_of_move, ll)


class TrackerGroup(_Group):
    """The tracker path on one game (module docstring).

    Args:
        model: the game's :class:`~..model.BetaModel` (traces, tracker settings, the human's
            planner and her robot model at the model file's values).
        names: the listed parameters.
        beta: the model file's β.

    With λ_R or a reward weight listed, every evaluation builds Q*(w), her planner and her
    robot model at the values and re-runs the tracker (seeded: ``seed``); with β alone and
    no share-β the tracker's run at construction is reused.
    """

    def __init__(self, model: BetaModel, names: tuple[str, ...], *, beta: float):
        game = model.game
        defaults = {PARAM_BETA: float(beta),
                    PARAM_LAMBDA: float(model.robot.soft_rationality),
                    **_weight_defaults(game, names)}
        super().__init__(names, defaults)
        self.model, self.game = model, game
        self.tracker_description = model.settings.describe()

    def _models_at(self, vals: dict):
        """(her planner, her robot model) at the values."""
        from ...robot import BayesianRobot

        m = self.model
        game = game_at(self.game, vals)
        lam = vals.get(PARAM_LAMBDA, self._defaults[PARAM_LAMBDA])
        qstar = value_iteration(game) if game is not self.game else m.planner.qstar
        opts = dict(qstar=qstar, robot_model=m.planner.robot_model, soft_rationality=lam)
        plan_h = BeliefSpacePlanner(game, depth=m.planner.depth, **opts)
        depth_r = m.robot.planner.depth
        plan_r = plan_h if depth_r == plan_h.depth else BeliefSpacePlanner(
            game, depth=depth_r, **opts)
        robot = BayesianRobot(plan_r, beta_r=float(m.robot.beta_r), soft_rationality=lam,
                              human_model=m.robot.human_model)
        return plan_h, robot

    def table(self, vals: dict, *, seed: int | None = 0, retrack: bool = False):
        m = self.model
        beta = self._beta(vals)
        if not self.replans:
            if not retrack:
                return m.log_lik_table(beta, seed=seed)
            return _retracked_table(m, beta, seed)
        plan_h, robot = self._models_at(vals)
        seed = self._fresh_seed(seed, m.settings.seed)
        b_h, ess = m.track(_beta_r_of(m, beta), seed=seed, robot=robot)
        m.tracker_ess = ess.detach()
        return m.table_of(m.log_pi_at(plan_h, b_h, beta))
