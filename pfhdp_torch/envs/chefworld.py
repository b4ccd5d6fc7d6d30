"""ChefWorld, the 1-D cooking game (paper, "Experiments → Environments → ChefWorld").

The paper adopts ChefWorld from Hadfield-Menell et al. (2016): N recipes, M raw
ingredients and a storage limit τ = 5. This module fixes one reading of it
(docs/model.md §3):

* **State.** The count vector ``c ∈ ℕ^M`` of stored raw items with ``Σ_i c_i ≤ τ``;
  there are ``C(M + τ, τ)`` of them (56 for M = 3, 462 for M = 6). States are ordered
  by total number of items, ties broken by the count vector in *descending*
  lexicographic order, so state 0 is the empty storage and states 1..M hold one unit
  of ingredient 0..M−1. For M = 3: ``(0,0,0), (1,0,0), (0,1,0), (0,0,1), (2,0,0),
  (1,1,0), (1,0,1), (0,2,0), …``. The game starts empty (P0 is a point mass on 0).
* **Actions** (the same for H and R): ``i ∈ [0, M)`` adds one unit of ingredient i
  (``"add:i"``), ``M`` waits (``"wait"``), ``M + 1`` cooks (``"cook"``).
* **Dynamics** (deterministic, independent of θ): H's addition applies first, then
  R's; an addition that would push the total above τ is refused (that agent's item is
  dropped). Then, if either agent cooks, the stored items (after the additions)
  become a dish and the storage empties.
* **Reward.** ``r(s, a_H, a_R; θ) = 1`` when a dish is cooked whose count vector
  equals recipe θ exactly, else 0. Cumulative reward therefore counts completed
  dishes, as in the paper. There are no terminal states.
* **Reward features** (:meth:`~pfhdp_torch.game.CIRLGame.with_reward_weights`): one,
  ``"dish"``: φ = +1 when a dish equal to recipe θ is cooked, weight 1 (the reward
  above). The game has no costs, so no other feature.
* **Θ.** θ indexes the N recipes (distinct multisets of 2..τ items); the prior is
  uniform and ``theta_features`` is one-hot.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from ..game import CIRLGame

__all__ = ["make_chefworld", "ENV_ID"]

ENV_ID = "chefworld-v0"


def _enumerate_storage(num_ingredients: int, storage_limit: int) -> torch.Tensor:
    """All count vectors with total ≤ τ, in the module's state order.

    Returns:
        ``[state, ingredient]`` long, row 0 the empty storage.
    """
    M, tau = num_ingredients, storage_limit
    # Every vector in {0..τ}^M, then keep the ones with total ≤ τ.
    grids = torch.meshgrid(*([torch.arange(tau + 1)] * M), indexing="ij")
    counts = torch.stack([g.reshape(-1) for g in grids], dim=-1)  # [(τ+1)^M, ingredient]
    counts = counts[counts.sum(-1) <= tau]
    # Sort key: (total ascending, count vector descending lexicographic). Encode it as
    # one integer: total · (τ+1)^M + Σ_i (τ − c_i) (τ+1)^(M−1−i).
    base = tau + 1
    weights = base ** torch.arange(M - 1, -1, -1)  # [ingredient]
    key = counts.sum(-1) * base**M + ((tau - counts) * weights).sum(-1)
    return counts[key.argsort()]


def _state_lookup(states: torch.Tensor, storage_limit: int) -> torch.Tensor:
    """Dense table from the mixed-radix code Σ_i c_i (τ+1)^i to the state index.

    Args:
        states: ``[state, ingredient]`` long.
    Returns:
        ``[(τ+1)^M]`` long, −1 where the code is not a state (total > τ).
    """
    base = storage_limit + 1
    M = states.shape[-1]
    table = torch.full((base**M,), -1, dtype=torch.long)
    table[_encode(states, base)] = torch.arange(states.shape[0])
    return table


def _encode(counts: torch.Tensor, base: int) -> torch.Tensor:
    """Mixed-radix code of count vectors ``[*, ingredient]`` → ``[*]``."""
    M = counts.shape[-1]
    return (counts * base ** torch.arange(M)).sum(-1)


def _add_items(counts: torch.Tensor, delta: torch.Tensor, storage_limit: int) -> torch.Tensor:
    """Storage after adding ``delta``; an addition that would exceed τ is refused.

    Args:
        counts, delta: broadcastable ``[..., ingredient]`` long.
    Returns:
        ``[..., ingredient]``: ``counts + delta`` where its total is ≤ τ, else ``counts``.
    """
    proposed = counts + delta
    fits = proposed.sum(-1, keepdim=True) <= storage_limit
    return torch.where(fits, proposed, counts)


def _validate_recipes(
    recipes: Sequence[Sequence[int]] | torch.Tensor, num_ingredients: int, storage_limit: int
) -> torch.Tensor:
    """Check a user-given recipe list and return it as ``[theta, ingredient]`` long."""
    if isinstance(recipes, torch.Tensor):
        if recipes.dim() != 2:
            raise ValueError(
                "recipes must be a list of count vectors (a [theta, ingredient] tensor), "
                f"but got a tensor of shape {tuple(recipes.shape)}"
            )
        recipes = list(recipes)
    recipes = list(recipes)
    if not recipes:
        raise ValueError("recipes must hold at least one recipe, but is empty")
    rows: list[tuple[int, ...]] = []
    for k, recipe in enumerate(recipes):
        try:
            vec = torch.as_tensor(recipe)
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(
                f"recipe {k} = {recipe!r} must be a count vector of {num_ingredients} ints"
            ) from err
        shown = tuple(vec.tolist()) if vec.dim() == 1 else recipe
        if vec.dim() != 1 or vec.shape[0] != num_ingredients:
            raise ValueError(
                f"recipe {k} = {shown} must be a count vector over the {num_ingredients} "
                f"ingredients, but has shape {tuple(vec.shape)}"
            )
        if vec.is_floating_point() or vec.is_complex() or vec.dtype == torch.bool:
            raise ValueError(
                f"recipe {k} = {shown} must hold integer counts, but has dtype {vec.dtype}"
            )
        if (vec < 0).any():
            raise ValueError(f"recipe {k} = {shown} must have non-negative counts")
        size = int(vec.sum())
        if not 2 <= size <= storage_limit:
            raise ValueError(
                f"recipe {k} = {shown} must have between 2 and storage_limit = "
                f"{storage_limit} items, but has {size}"
            )
        row = tuple(int(x) for x in vec)
        if row in rows:
            raise ValueError(
                f"recipes must be distinct, but recipe {k} = {row} repeats recipe "
                f"{rows.index(row)}"
            )
        rows.append(row)
    return torch.tensor(rows, dtype=torch.long)


def _draw_recipes(
    num_recipes: int, states: torch.Tensor, recipe_seed: int
) -> torch.Tensor:
    """N distinct recipes drawn uniformly among all multisets of 2..τ items.

    Rule: the candidates are the states with total ≥ 2, in state order; a
    ``torch.randperm`` of them under ``torch.Generator().manual_seed(recipe_seed)`` is
    taken and its first N entries, in that order, are the recipes. The recipes for a
    smaller N are thus a prefix of those for a larger N with the same seed.

    Args:
        states: ``[state, ingredient]`` long, from :func:`_enumerate_storage`.
    Returns:
        ``[theta, ingredient]`` long.
    """
    candidates = states[states.sum(-1) >= 2]  # [candidate, ingredient]
    if num_recipes > candidates.shape[0]:
        raise ValueError(
            f"num_recipes = {num_recipes} exceeds the {candidates.shape[0]} distinct "
            f"multisets of 2..{int(states.sum(-1).max())} items over "
            f"{states.shape[1]} ingredients"
        )
    gen = torch.Generator().manual_seed(int(recipe_seed))
    pick = torch.randperm(candidates.shape[0], generator=gen)[:num_recipes]
    return candidates[pick]


def _check_int(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an int ≥ {minimum}, but got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be ≥ {minimum}, but got {value}")
    return value


def make_chefworld(
    *,
    num_recipes: int | None = None,
    num_ingredients: int = 3,
    storage_limit: int = 5,
    recipes: Sequence[Sequence[int]] | torch.Tensor | None = None,
    recipe_seed: int = 0,
    gamma: float = 0.9,
) -> CIRLGame:
    """Build ChefWorld as a :class:`~pfhdp_torch.game.CIRLGame` (``"chefworld-v0"``).

    Paper sizes (N × M): 4×3, 6×4, 8×5, 10×6, all with τ = 5.

    Args:
        num_recipes: N = |Θ|. Defaults to 4, or to ``len(recipes)`` when ``recipes``
            is given (then an explicit value must agree with it).
        num_ingredients: M, the number of raw ingredients.
        storage_limit: τ, the most raw items the storage holds (≥ 2).
        recipes: optional fixed recipe list, N count vectors of length M, each a
            multiset of 2..τ items, all distinct. Without it N recipes are drawn from
            ``recipe_seed`` (rule in :func:`_draw_recipes`: the first N of a seeded
            ``torch.randperm`` over all multisets of 2..τ items in state order).
        recipe_seed: seed of the ``torch.Generator`` that draws the recipes.
        gamma: discount γ ∈ [0, 1).

    Returns:
        A deterministic game with ``C(M + τ, τ)`` states, M + 2 actions per agent and
        N thetas and one reward feature ``"dish"`` (weight 1); ``meta`` holds ``"env_id"``,
        ``"params"``, ``"recipes"`` (``[theta, ingredient]`` long) and ``"states"``
        (``[state, ingredient]`` long).

    Raises:
        ValueError: bad sizes, an invalid recipe (named by index), or more recipes
            than there are multisets of 2..τ items.
    """
    M = _check_int("num_ingredients", num_ingredients, 1)
    tau = _check_int("storage_limit", storage_limit, 2)
    states = _enumerate_storage(M, tau)  # [state, ingredient]

    if recipes is not None:
        recipe_t = _validate_recipes(recipes, M, tau)  # [theta, ingredient]
        if num_recipes is not None and num_recipes != recipe_t.shape[0]:
            raise ValueError(
                f"num_recipes = {num_recipes} disagrees with the {recipe_t.shape[0]} "
                "recipes given; pass one of them or make them agree"
            )
    else:
        N = _check_int("num_recipes", 4 if num_recipes is None else num_recipes, 1)
        recipe_t = _draw_recipes(N, states, recipe_seed)
    N = recipe_t.shape[0]

    # Additive effect of each action: one unit of ingredient i for "add:i", none else.
    A = M + 2
    cook = M + 1  # "add:0".."add:M-1" are 0..M-1, "wait" is M
    add = torch.zeros(A, M, dtype=torch.long)  # [action, ingredient]
    add[torch.arange(M), torch.arange(M)] = 1

    # H adds first, then R: after_h [state, action_h, ingredient],
    # stored [state, action_h, action_r, ingredient].
    after_h = _add_items(states[:, None, :], add[None, :, :], tau)
    stored = _add_items(after_h[:, :, None, :], add[None, None, :, :], tau)

    acts = torch.arange(A)
    cooks = (acts[:, None] == cook) | (acts[None, :] == cook)  # [action_h, action_r]
    table = _state_lookup(states, tau)
    kept = table[_encode(stored, tau + 1)]  # [state, action_h, action_r]
    next_state = torch.where(cooks[None], torch.zeros_like(kept), kept)

    # r = 1[cook] · 1[stored == recipe θ]: [state, action_h, action_r, theta].
    matches = (stored[..., None, :] == recipe_t).all(-1)
    reward = (matches & cooks[None, :, :, None]).to(torch.get_default_dtype())
    dish = reward.clone()  # φ_dish: [state, action_h, action_r, theta]

    action_names = tuple(f"add:{i}" for i in range(M)) + ("wait", "cook")
    theta_names = tuple(
        f"recipe{k}=(" + ",".join(str(int(c)) for c in recipe_t[k]) + ")" for k in range(N)
    )
    return CIRLGame.from_tensors(
        reward=reward,
        next_state=next_state,
        gamma=gamma,
        reward_features=dish[None],
        reward_feature_names=("dish",),
        reward_weights=torch.ones(1, dtype=reward.dtype),
        name=f"chefworld-{N}x{M}",
        action_h_names=action_names,
        action_r_names=action_names,
        theta_names=theta_names,
        meta=dict(
            env_id=ENV_ID,
        params=dict(
            num_recipes=N,
            num_ingredients=M,
            storage_limit=tau,
            recipes=[list(map(int, r)) for r in recipe_t],
            recipe_seed=None if recipes is not None else int(recipe_seed),
            gamma=float(gamma),
            ),
            recipes=recipe_t,
            states=states,
        ),
    )
