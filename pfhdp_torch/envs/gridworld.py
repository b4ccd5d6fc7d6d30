"""GridWorld, the 2-D navigation game (paper, "Experiments → Environments → GridWorld").

The paper adopts GridWorld from Hadfield-Menell et al. (2016): H and R move on a
Size × Size grid holding F feature points; H likes (+1) or dislikes (−1) each feature.
This module fixes one reading of it (docs/model.md §3):

* **Cells.** ``cell = row · Size + col``; row 0 is the top row. The centre cell is
  ``(Size // 2, Size // 2)``. Feature cells ``c_f`` are F distinct non-centre cells:
  the first F entries of a ``torch.randperm`` of the non-centre cells (in cell order)
  under ``torch.Generator().manual_seed(feature_seed)``.
* **State.** The joint position, ``state = cell_H · Size² + cell_R``. Both agents
  start in the centre cell (P0 is a point mass there).
* **Actions** (the same for H and R, applied simultaneously): 0 ``"left"`` (col − 1),
  1 ``"right"`` (col + 1), 2 ``"up"`` (row − 1), 3 ``"down"`` (row + 1), 4 ``"stay"``.
  A move off the grid leaves the agent in place. Agents may share a cell.
* **Θ.** θ ∈ {−1, +1}^F, |Θ| = 2^F, in ``itertools.product((-1, +1), repeat=F)``
  order: index k has θ_f = +1 iff bit (F − 1 − f) of k is set, so θ 0 dislikes every
  feature and θ 2^F − 1 likes every one. ``theta_features[θ] = θ``; uniform prior.
* **Reward.** The paper's feature map (the reading fixed in docs/model.md §3):

      ρ(x; θ) = θ_f                                   if x = c_f,
      ρ(x; θ) = Σ_f θ_f · exp(−‖x − c_f‖² / 2σ²)      otherwise,

  with ‖·‖ the Euclidean distance between (row, col) coordinates. The per-step reward
  is ``r(s, a_H, a_R; θ) = ρ(x_H'; θ) + ρ(x_R'; θ)``, evaluated at the positions
  *after* the move (the reward for stepping onto a cell). Deterministic, no terminal
  states.
* **Reward features** (:meth:`~pfhdp_torch.game.CIRLGame.with_reward_weights`): one per
  feature point, ``"feature.<f>"`` for f = 0 … F − 1, each of weight 1:

      φ_f(s, a_H, a_R; θ) = θ_f · (κ_f(x_H') + κ_f(x_R')),
      κ_f(x) = [x = c_f] at a feature cell x, exp(−‖x − c_f‖² / 2σ²) elsewhere,

  so that r = Σ_f φ_f. A weight w_f scales what feature point f is worth to H (the sign
  stays θ's). Memory: F times the reward tensor.

Paper sizes (Size, F): (5, 3), (7, 4), (9, 5), all with σ = 1.
"""

from __future__ import annotations

import torch

from ..game import CIRLGame

__all__ = ["make_gridworld", "ENV_ID", "ACTION_NAMES"]

ENV_ID = "gridworld-v0"
ACTION_NAMES = ("left", "right", "up", "down", "stay")
# (Δrow, Δcol) of each action, in ACTION_NAMES order: [action, 2].
_MOVES = torch.tensor([[0, -1], [0, 1], [-1, 0], [1, 0], [0, 0]])


def _theta_grid(num_features: int) -> torch.Tensor:
    """All θ ∈ {−1, +1}^F in ``itertools.product((-1, 1), repeat=F)`` order.

    Returns:
        ``[theta, feature]`` float, entries ±1.
    """
    k = torch.arange(2**num_features)[:, None]  # [theta, 1]
    bit = 2 ** torch.arange(num_features - 1, -1, -1)  # [feature], most significant first
    return torch.where((k & bit) > 0, 1.0, -1.0).to(torch.get_default_dtype())


def _feature_map(
    coords: torch.Tensor, feature_cells: torch.Tensor, thetas: torch.Tensor, sigma: float
) -> torch.Tensor:
    """ρ(x; θ) for every cell and θ.

    Args:
        coords: ``[cell, 2]`` (row, col) of every cell.
        feature_cells: ``[feature]`` long, the cells c_f.
        thetas: ``[theta, feature]`` ±1.
        sigma: kernel width σ.
    Returns:
        ``[cell, theta]``.
    """
    xy = coords.to(thetas.dtype)
    d2 = ((xy[:, None, :] - xy[feature_cells][None, :, :]) ** 2).sum(-1)  # [cell, feature]
    kernel = torch.exp(-d2 / (2 * sigma**2))  # exp(−‖x − c_f‖² / 2σ²)
    rho = kernel @ thetas.T  # Σ_f θ_f · kernel_f: [cell, theta]
    rho[feature_cells] = thetas.T  # ρ(c_f; θ) = θ_f at a feature cell
    return rho


def _kernel(coords: torch.Tensor, feature_cells: torch.Tensor, sigma: float,
            dtype: torch.dtype) -> torch.Tensor:
    """κ_f(x) of the module docstring, ``[cell, feature]``: the Gaussian kernel, replaced by
    the indicator [x = c_f] on the feature cells (so that ρ(x; θ) = Σ_f θ_f κ_f(x))."""
    xy = coords.to(dtype)
    d2 = ((xy[:, None, :] - xy[feature_cells][None, :, :]) ** 2).sum(-1)  # [cell, feature]
    kernel = torch.exp(-d2 / (2 * sigma**2))
    kernel[feature_cells] = torch.eye(feature_cells.shape[0], dtype=dtype)
    return kernel


def make_gridworld(
    *,
    size: int = 5,
    num_features: int = 3,
    sigma: float = 1.0,
    feature_seed: int = 0,
    gamma: float = 0.9,
) -> CIRLGame:
    """Build GridWorld as a :class:`~pfhdp_torch.game.CIRLGame` (``"gridworld-v0"``).

    Args:
        size: Size, the grid's side length (≥ 2, so that a non-centre cell exists).
        num_features: F, the number of feature points (1 ≤ F < Size²).
        sigma: σ > 0, width of the feature kernel exp(−‖x − c_f‖² / 2σ²).
        feature_seed: seed of the ``torch.Generator`` that places the features.
        gamma: discount γ ∈ [0, 1).

    Returns:
        A deterministic game with Size⁴ states, 5 actions per agent, 2^F thetas and F
        reward features ``"feature.<f>"`` (weight 1 each, module docstring);
        ``theta_features`` is ``[theta, feature]`` (θ itself). ``meta`` holds
        ``"env_id"``, ``"params"``, ``"feature_cells"`` (``[feature]`` long),
        ``"feature_coords"`` (``[feature, 2]`` long, (row, col)) and ``"rho"``
        (ρ, ``[cell, theta]``).

    Raises:
        ValueError: a size, feature count or σ out of range.
    """
    for name, value, lo in (("size", size, 2), ("num_features", num_features, 1)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{name} must be an int ≥ {lo}, but got {value!r}")
        if value < lo:
            raise ValueError(f"{name} must be ≥ {lo}, but got {value}")
    C = size * size
    if num_features > C - 1:
        raise ValueError(
            f"num_features = {num_features} exceeds the {C - 1} non-centre cells of a "
            f"{size}×{size} grid"
        )
    sigma = float(sigma)
    if not sigma > 0 or sigma == float("inf"):
        raise ValueError(f"sigma must be a finite number > 0, but got {sigma}")

    cells = torch.arange(C)
    coords = torch.stack([cells // size, cells % size], dim=-1)  # [cell, 2] (row, col)
    centre = (size // 2) * size + size // 2
    gen = torch.Generator().manual_seed(int(feature_seed))
    others = cells[cells != centre]
    feature_cells = others[torch.randperm(C - 1, generator=gen)[:num_features]]  # [feature]

    thetas = _theta_grid(num_features)  # [theta, feature]
    rho = _feature_map(coords, feature_cells, thetas, sigma)  # [cell, theta]

    # move[cell, action]: the cell reached, staying in place at the border.
    target = coords[:, None, :] + _MOVES[None, :, :]  # [cell, action, 2]
    target = target.clamp(0, size - 1)
    move = target[..., 0] * size + target[..., 1]  # [cell, action]

    S = C * C
    states = torch.arange(S)
    cell_h, cell_r = states // C, states % C  # [state]
    next_h = move[cell_h]  # [state, action_h]
    next_r = move[cell_r]  # [state, action_r]
    next_state = next_h[:, :, None] * C + next_r[:, None, :]  # [state, action_h, action_r]
    # r = ρ(x_H'; θ) + ρ(x_R'; θ): [state, action_h, action_r, theta].
    reward = rho[next_h][:, :, None, :] + rho[next_r][:, None, :, :]
    # φ_f = θ_f (κ_f(x_H') + κ_f(x_R')): [feature, state, action_h, action_r, theta]
    kappa = _kernel(coords, feature_cells, sigma, reward.dtype).T  # [feature, cell]
    both = kappa[:, next_h][:, :, :, None] + kappa[:, next_r][:, :, None, :]
    features = both[..., None] * thetas.T[:, None, None, None, :]

    initial = torch.zeros(S, dtype=reward.dtype)
    initial[centre * C + centre] = 1.0
    theta_names = tuple(
        "(" + ",".join("+1" if t > 0 else "-1" for t in row) + ")" for row in thetas.tolist()
    )
    return CIRLGame.from_tensors(
        reward=reward,
        next_state=next_state,
        initial=initial,
        gamma=gamma,
        theta_features=thetas,
        reward_features=features,
        reward_feature_names=tuple(f"feature.{f}" for f in range(num_features)),
        reward_weights=torch.ones(num_features, dtype=reward.dtype),
        name=f"gridworld-{size}x{size}-f{num_features}",
        action_h_names=ACTION_NAMES,
        action_r_names=ACTION_NAMES,
        theta_names=theta_names,
        meta=dict(
            env_id=ENV_ID,
            params=dict(
                size=size,
                num_features=num_features,
                sigma=sigma,
                feature_seed=int(feature_seed),
                gamma=float(gamma),
            ),
            feature_cells=feature_cells,
            feature_coords=coords[feature_cells],
            rho=rho,
        ),
    )
