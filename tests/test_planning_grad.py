"""Gradients of the planning layer in the reward and in λ_R (docs/model.md §7.1).

* Q* (value iteration) is differentiated at its fixed point with the greedy policy held
  fixed: ``gradcheck`` in float64 in the reward weights on a maze at γ = 1 (deterministic
  and with slip; it has structural argmax ties) and on a random stochastic game at
  γ = 0.9; at an accidental tie the gradient is the lowest-index maximiser's (one-sided).
* Floats keep the fast paths: the same numbers and the value-iteration cache; a tensor
  λ_R or a reward in the graph takes the differentiable path (never the fused one) with
  the same numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from reference.naive import random_game_arrays

from pfhdp_torch.envs.maze import make_maze
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.planning import BeliefSpacePlanner, value_iteration
from pfhdp_torch.planning.belief_q import check_rationality

F64 = torch.float64
LAYOUT = """
#######
#S..a.#
#.#.#.#
#....G#
#######
"""


def _maze(slip: float = 0.0) -> CIRLGame:
    return make_maze(LAYOUT, slip=slip, tile_costs={"a": 0.5}, goal_reward=1.0).to(F64)


def _random_game() -> CIRLGame:
    a = random_game_arrays(3, 4, 3, 2, 2, kind="stochastic")
    rng = np.random.default_rng(4)
    phi = torch.as_tensor(np.stack([a["reward"], rng.normal(size=a["reward"].shape)]))
    return CIRLGame.from_tensors(reward_features=phi, reward_feature_names=("x", "y"),
                                 reward_weights=torch.tensor([1.0, 0.3], dtype=F64),
                                 transition=torch.as_tensor(a["transition"]), gamma=0.9)


def _greedy_ties(q: torch.Tensor) -> int:
    """Number of (state, θ) whose best joint action is tied (within 1e-9)."""
    flat = q.flatten(1, 2)
    return int(((flat >= flat.amax(1, keepdim=True) - 1e-9).sum(1) > 1).sum())


@pytest.mark.parametrize("make", [lambda: _maze(), lambda: _maze(0.1), _random_game],
                         ids=["maze", "maze-slip", "random-stochastic"])
def test_value_iteration_gradcheck_in_the_weights(make):
    game = make()
    names = game.reward_feature_names
    w0 = game.reward_weights.clone()

    def qstar(w):
        return value_iteration(game.with_reward_weights(dict(zip(names, w.unbind()))))

    w = w0.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(qstar, (w,))
    # the forward values are those of the float solve of the same reward
    const = game.with_reward_weights(dict(zip(names, w0.unbind())))
    assert torch.equal(qstar(w).detach(), value_iteration(const))


def test_maze_has_structural_ties_and_their_gradient_is_exact():
    # two shortest routes with the same tiles tie for every weight: whichever is chosen,
    # the weights' derivative is the same (checked by gradcheck above on this maze too)
    game = _maze()
    assert _greedy_ties(value_iteration(game)) > 0
    names = game.reward_feature_names
    w = game.reward_weights.clone().requires_grad_(True)
    q = value_iteration(game.with_reward_weights(dict(zip(names, w.unbind()))))
    (g,) = torch.autograd.grad(q[0].sum(), w)
    h = 1e-6
    for k in range(len(names)):
        e = torch.zeros_like(w)
        e[k] = h
        up = value_iteration(game.with_reward_weights(dict(zip(names, (w + e).detach()))))
        dn = value_iteration(game.with_reward_weights(dict(zip(names, (w - e).detach()))))
        fd = float((up[0].sum() - dn[0].sum()) / (2 * h))
        assert abs(float(g[k]) - fd) < 1e-6, (names[k], float(g[k]), fd)


def test_accidental_tie_takes_the_lowest_index_maximiser():
    # state 0: actions 0 and 1 reach the terminal state 1 with rewards w_a, w_b; state 2
    # steps to state 0. At w_a = w_b the tie breaks to action 0: ∂Q*(2)/∂w_a = γ,
    # ∂Q*(2)/∂w_b = 0 (the one-sided derivative that keeps action 0 best)
    S, AH, AR, TH = 3, 2, 1, 1
    ns = torch.tensor([[[1], [1]], [[1], [1]], [[0], [0]]])
    phi = torch.zeros(2, S, AH, AR, TH, dtype=F64)
    phi[0, 0, 0], phi[1, 0, 1] = 1.0, 1.0
    game = CIRLGame.from_tensors(reward_features=phi, reward_feature_names=("a", "b"),
                                 reward_weights=torch.tensor([0.5, 0.5], dtype=F64),
                                 next_state=ns, gamma=0.9,
                                 terminal=torch.tensor([False, True, False]))
    w = torch.tensor([0.5, 0.5], dtype=F64, requires_grad=True)
    q = value_iteration(game.with_reward_weights({"a": w[0], "b": w[1]}))
    (g,) = torch.autograd.grad(q[2, 0, 0, 0], w)
    assert g.tolist() == pytest.approx([0.9, 0.0], abs=1e-12)


def test_float_games_keep_the_cache_and_grad_games_are_not_cached():
    game = _maze()
    assert value_iteration(game) is value_iteration(game)  # cached per game
    w = game.reward_weights.clone().requires_grad_(True)
    g2 = game.with_reward_weights(dict(zip(game.reward_feature_names, w.unbind())))
    a, b = value_iteration(g2), value_iteration(g2)
    assert a is not b and a.requires_grad
    with torch.no_grad():  # no graph wanted: the float solve (and its cache)
        assert not value_iteration(g2).requires_grad


@pytest.mark.parametrize("depth", [1, 2])
def test_tensor_lambda_same_numbers_fast_path_only_without_grad(depth, monkeypatch):
    game = _random_game()
    st = torch.tensor([0, 1, 2])
    torch.manual_seed(0)
    b = torch.distributions.Dirichlet(torch.ones(2, dtype=F64)).sample((3, 6))  # N = 6
    ref = BeliefSpacePlanner(game, depth=depth, soft_rationality=3.0).evaluate_grouped(
        st, b, 1.3)
    lam = torch.tensor(3.0, dtype=F64)
    same = BeliefSpacePlanner(game, depth=depth, soft_rationality=lam).evaluate_grouped(
        st, b, 1.3)
    for x, y in zip(ref, same):
        assert torch.equal(x, y)  # a tensor λ_R without grad: the float numbers
    planner = BeliefSpacePlanner(game, depth=depth,
                                 soft_rationality=lam.clone().requires_grad_(True))
    assert planner.in_graph(1.3)

    def refuse(*args, **kwargs):
        raise AssertionError("the fused (in-place) path was taken with grad")

    monkeypatch.setattr(BeliefSpacePlanner, "_fused_loop", refuse)
    out = planner.evaluate_grouped(st, b, 1.3)
    for x, y in zip(ref, out):
        torch.testing.assert_close(x, y, atol=1e-12, rtol=0)
    assert out.log_pi_h.requires_grad


def test_rationality_is_validated():
    for bad in (0.0, -1.0, float("inf"), torch.tensor([1.0, 2.0]), torch.tensor(-2.0)):
        with pytest.raises(ValueError, match="soft_rationality"):
            check_rationality(bad, "soft_rationality", F64)
