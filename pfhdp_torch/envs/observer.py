"""Observer games: a demonstrator and a learner who guesses her preference (``[observer]``).

A person who demonstrates a task *knowing that someone learns from her* is modelled as
a CIRL game with a learner robot whose only business is to know θ. From any robot-free
game (one robot action, e.g. a maze, docs/datasets.md) :func:`observer_game` builds:

* **The learner's actions** are guesses of θ: |A_R| = |Θ|, a_R = k guesses θ_k
  (``"guess:<θ name>"``). A guess changes nothing in the world: T(s' | s, a_H, a_R) =
  T(s' | s, a_H) of the base game for every guess.
* **The reward** gains one feature, ``observer.cost``:

      r(s, a_H, a_R; θ) = r_base(s, a_H; θ) + w · φ(s, a_R; θ),
      φ(s, a_R; θ)      = −[a_R ≠ θ]     at non-terminal s (0 at terminal states)

  so every step on which the learner's current guess is wrong costs her w: what the
  learner's knowledge is worth to her. w = 0 is a *literal* demonstrator ("doing"), w > 0
  a *pedagogical* one ("showing"); w is a reward weight, fitted as the parameter
  ``observer.cost`` (``reward.observer.cost``).
* **Recorded rewards** are the task's (:func:`task_reward`: r without the observer's
  term, what the world pays); the observer's cost is her preference, so the same traces
  can be fitted under any w.
* **The acting learner** plans on its own price of a wrong guess, ``learner_cost``
  (:func:`learner_game`): it guesses its most probable θ whatever her w, as the learner
  of a teaching experiment does (at w = 0 the shared reward would make every guess tie).
  Simulation and the replay of a_R for traces without it use that learner; the human's
  planning and tracker use her own w.

How this reads against the paper's equations. The learner is the paper's robot: its
belief b_R is updated from her actions by Eq. 6 and it acts by Eq. 4, i.e. it guesses
argmax_k Σ_θ b_R(θ) W(s, b_R, k, θ), which for this reward is its most probable θ (ties:
the lowest index). The human plans by Eqs. 1, 3, 7: at depth 0 (Q = Q*, the team
optimum, in which the learner always guesses right from the next step on) the cost of
the current guess is the same for every a_H and cancels in Eq. 1's softmax, so a depth-0
person is literal whatever w is. At depth ≥ 1 her action moves b_R' and so the learner's
*next* guess, whose cost −w [a' ≠ θ] enters Q¹ through W⁰(s', a', θ): she prefers actions
after which the learner guesses right, by an amount set by w (and, through the soft
robot model of Eq. 11 inside her planning, by λ_R). This is the per-step reading of
teaching by demonstration ("showing" vs "doing": the teacher picks demonstrations that
make the learner's inference right, weighed against the task's own reward); the
alternative reading, a learner that acts once after the demonstration, puts the whole
value of its knowledge on the final state only and needs the history in the state,
which the finite CIRL game of the paper does not have. The per-step learner keeps the
game finite and lets PFHDP's depth-d recursion (docs/model.md §2.3) carry the pedagogy.

A pedagogy test on teaching data is therefore a comparison of observer-game models with
w fitted or fixed at 0 (``pfhdp compare --pair``), not depth 1 against depth 0 of the
robot-free game: with a one-action robot nothing of her action reaches a learner, and
depth 1 differs from depth 0 only by the soft continuation E_π⁰[Q*] (docs/teaching.md).
"""

from __future__ import annotations

import torch

from ..game import CIRLGame

__all__ = ["OBSERVER_FEATURE", "learner_game", "observer_game", "task_reward"]

#: the name of the reward feature that prices the learner's wrong guesses
OBSERVER_FEATURE = "observer.cost"


def observer_game(game: CIRLGame, *, cost: float | torch.Tensor = 1.0,
                  learner_cost: float = 1.0, name: str | None = None) -> CIRLGame:
    """The CIRL game of ``game`` with a learner that guesses θ (module docstring).

    Args:
        game: a robot-free game (``num_actions_r == 1``) with |Θ| ≥ 2, with or without
            reward features (without them its reward becomes one feature ``"task"`` of
            weight 1).
        cost: w, the weight of ``observer.cost`` (≥ 0 is the reading above; a tensor that
            requires grad makes the reward differentiable in it).
        learner_cost: what a wrong guess costs the *acting* learner (> 0): the learner
            that acts in simulation and whose actions are replayed plans on
            :func:`learner_game`, so that it guesses its most probable θ whatever her w
            (at w = 0 Eq. 4 ties every guess); the human's model of it uses w.
        name: the new game's name (default ``"<game>+observer"``).
    Returns:
        A game with ``[state, action_h, Θ, theta]`` reward, the base game's transitions
        repeated over the guesses, the base features (repeated likewise) plus
        ``observer.cost``, ``meta["observer"] = {"base": game.name, "learner_cost": …}``.
    Raises:
        ValueError: the game has a robot (|A_R| > 1) or a single θ (nothing to learn).
    """
    S, AH, AR, TH = game.reward.shape
    if AR != 1:
        raise ValueError(f"observer_game needs a robot-free game (one robot action); "
                         f"{game.name!r} has {AR} robot actions")
    if TH < 2:
        raise ValueError(f"observer_game needs at least two preferences θ to learn; "
                         f"{game.name!r} has {TH}")
    dev, dt = game.device, game.dtype
    if game.reward_features is not None:
        base_phi, base_names = game.reward_features, tuple(game.reward_feature_names)
        base_w = game.reward_weights
    else:
        base_phi, base_names = game.reward[None], ("task",)
        base_w = torch.ones(1, dtype=dt, device=dev)
    if OBSERVER_FEATURE in base_names:
        raise ValueError(f"{game.name!r} already has an {OBSERVER_FEATURE!r} feature")
    # φ_obs[s, a_H, a_R, θ] = −[a_R ≠ θ] at non-terminal s
    wrong = ~torch.eye(TH, dtype=torch.bool, device=dev)  # [a_R, θ]
    phi_obs = -(wrong[None, None] & ~game.terminal[:, None, None, None]).to(dt)
    phi_obs = phi_obs.expand(S, AH, TH, TH)
    phi = torch.cat([base_phi.expand(-1, S, AH, TH, TH), phi_obs[None]], 0).contiguous()
    w = torch.cat([base_w, torch.as_tensor(cost, dtype=dt, device=dev).reshape(1)])
    names = (*base_names, OBSERVER_FEATURE)
    theta_names = game.theta_names or tuple(str(k) for k in range(TH))
    extra = {}
    mask = getattr(game, "action_mask_h", None)
    if mask is not None:
        extra["action_mask_h"] = mask
    return CIRLGame.from_tensors(
        reward_features=phi, reward_feature_names=names, reward_weights=w,
        next_state=game.next_state.expand(S, AH, TH, -1).contiguous(),
        next_prob=game.next_prob.expand(S, AH, TH, -1).contiguous(),
        terminal=game.terminal, initial=game.initial, prior=game.prior, gamma=game.gamma,
        theta_features=game.theta_features, name=name or f"{game.name}+observer",
        action_h_names=game.action_h_names,
        action_r_names=tuple(f"guess:{t}" for t in theta_names),
        theta_names=game.theta_names,
        meta={**game.meta, "observer": {"base": game.name,
                                        "learner_cost": float(learner_cost)}}, **extra)


def learner_game(game: CIRLGame) -> CIRLGame:
    """The game the acting learner of an observer game plans on: ``observer.cost`` at
    the learner's own price ``meta["observer"]["learner_cost"]``; any other game is
    returned as it is."""
    ob = game.meta.get("observer")
    if not ob or OBSERVER_FEATURE not in (game.reward_feature_names or ()):
        return game
    return game.with_reward_weights({OBSERVER_FEATURE: float(ob["learner_cost"])})


def task_reward(game: CIRLGame) -> torch.Tensor:
    """What the world pays: the reward without the observer's term,
    r − w · φ_obs ``[state, action_h, action_r, theta]`` (the game's reward when it has no
    ``observer.cost`` feature). The observer's cost is her preference over the learner's
    knowledge, not a payoff: simulations record this reward and trace files are checked
    against it, so the same traces can be fitted under any w."""
    names = game.reward_feature_names or ()
    if OBSERVER_FEATURE not in names:
        return game.reward
    k = names.index(OBSERVER_FEATURE)
    cache = game.__dict__.setdefault("_task_reward", {})
    if "r" not in cache:
        w = game.reward_weights.detach()
        keep = [j for j in range(len(names)) if j != k]
        cache["r"] = torch.tensordot(w[keep], game.reward_features[keep], dims=1)
    return cache["r"]
