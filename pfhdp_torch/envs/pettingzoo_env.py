"""Any CIRL game as a PettingZoo ``ParallelEnv`` (paper, "Experiments → Environments").

The paper's ChefWorld and GridWorld (and user-defined games) are two-player
simultaneous-move games: H and R act at once, share the reward r(s, a_H, a_R; θ̂) and
both see the state s; only H knows θ̂. :class:`CIRLParallelEnv` exposes a
:class:`~pfhdp_torch.game.CIRLGame` in that form for multi-agent RL code:

* agents ``["human", "robot"]``; ``action_space(agent)`` is ``Discrete(|A_H|)`` or
  ``Discrete(|A_R|)``; ``observation_space(agent)`` is ``Discrete(|S|)`` and the
  observation is the state index as ``numpy.int64``;
* ``reset`` draws s_0 ~ P0 and θ̂ ~ prior (or takes ``options={"theta": k}``); the
  human's info holds ``"theta"`` (θ̂), both infos hold ``"state"``;
* ``step`` draws s' ~ T(· | s, a_H, a_R) from the game's sparse successor table and
  pays both agents r(s, a_H, a_R; θ̂); an episode terminates on entering a terminal
  state and is truncated after ``max_steps`` steps, after which ``agents`` is empty;
* a game with a human action mask (``action_mask_h``, e.g. a maze's walls) follows
  PettingZoo's ``action_mask`` convention: every info holds ``"action_mask"``, an
  ``int8`` array over the agent's actions (1 = offered) at the current state — the
  human's from the mask, the robot's all ones (there is no robot mask) — and ``step``
  refuses a human action the state does not offer.

Randomness comes from a ``numpy.random.Generator`` created by ``reset(seed=...)``;
the same seed and actions give the same episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ..game import CIRLGame

__all__ = ["CIRLParallelEnv"]

HUMAN, ROBOT = "human", "robot"


def _draw(cdf: np.ndarray, rng: np.random.Generator) -> int:
    """Inverse-CDF draw of an index from an (unnormalised) cumulative sum ``[n]``.

    Zero-probability entries are never drawn; the total is rescaled so that float32
    rounding in the game's tensors cannot push the draw past the last entry.
    """
    k = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
    if k == cdf.shape[0]:  # u · total rounded up to the total: take the last positive entry
        k = int(np.searchsorted(cdf, cdf[-1], side="left"))
    return k


class CIRLParallelEnv(ParallelEnv):
    """A :class:`~pfhdp_torch.game.CIRLGame` as a two-agent PettingZoo ``ParallelEnv``.

    Args:
        game: the CIRL game to play.
        max_steps: episode length after which both agents are truncated (≥ 1).

    Attributes:
        game: the wrapped game.
        state_index: current state s (``None`` before the first reset).
        theta: θ̂ of the current episode (``None`` before the first reset).
        num_steps: steps taken in the current episode.
    """

    def __init__(self, game: CIRLGame, *, max_steps: int = 200) -> None:
        if not isinstance(game, CIRLGame):
            raise TypeError(f"game must be a CIRLGame, but got {type(game).__name__}")
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be an int ≥ 1, but got {max_steps!r}")
        self.game = game
        self.max_steps = max_steps
        self.metadata = {"name": game.meta.get("env_id", game.name), "render_modes": []}
        self.render_mode = None
        self.possible_agents = [HUMAN, ROBOT]
        self.agents: list[str] = []

        # numpy copies of the tables step() reads.
        self._next_state = game.next_state.numpy()  # [state, action_h, action_r, k]
        self._next_cdf = game.next_prob.double().cumsum(-1).numpy()  # [state, a_h, a_r, k]
        self._reward = game.reward.double().numpy()  # [state, action_h, action_r, theta]
        self._terminal = game.terminal.numpy()  # [state]
        self._initial_cdf = game.initial.double().cumsum(-1).numpy()  # [state]
        self._prior_cdf = game.prior.double().cumsum(-1).numpy()  # [theta]
        self._mask_h = (None if game.action_mask_h is None
                        else game.action_mask_h.numpy())  # [state, action_h]

        S = game.num_states
        self._action_spaces = {
            HUMAN: spaces.Discrete(game.num_actions_h),
            ROBOT: spaces.Discrete(game.num_actions_r),
        }
        self._observation_spaces = {agent: spaces.Discrete(S) for agent in self.possible_agents}
        self.state_space = spaces.Discrete(S)

        self._rng: np.random.Generator | None = None
        self.state_index: int | None = None
        self.theta: int | None = None
        self.num_steps = 0

    # ----------------------------------------------------------------- spaces
    def observation_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(num_states)``; the same object on every call."""
        return self._observation_spaces[self._check_agent(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(num_actions_h)`` for the human, ``Discrete(num_actions_r)`` for the robot."""
        return self._action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: str) -> str:
        if agent not in self.possible_agents:
            raise ValueError(f"agent must be one of {self.possible_agents}, but got {agent!r}")
        return agent

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.int64], dict[str, dict[str, Any]]]:
        """Start an episode: s_0 ~ P0, θ̂ ~ prior unless ``options["theta"]`` fixes it.

        Args:
            seed: seeds a fresh ``numpy.random.Generator``; ``None`` keeps drawing
                from the current one (or an OS-seeded one on the first reset).
            options: ``{"theta": k}`` fixes θ̂ = k; other keys are ignored.
        Returns:
            ``(observations, infos)`` keyed by agent.
        """
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        theta = None if options is None else options.get("theta")
        if theta is None:
            theta = _draw(self._prior_cdf, self._rng)
        else:
            n = self._prior_cdf.shape[0]
            if isinstance(theta, bool) or not isinstance(theta, (int, np.integer)) or not (
                0 <= theta < n
            ):
                raise ValueError(f'options["theta"] must be an int in [0, {n}), but got {theta!r}')
            theta = int(theta)
        self.theta = theta
        self.state_index = _draw(self._initial_cdf, self._rng)
        self.num_steps = 0
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(self, actions: dict[str, Any]) -> tuple[
        dict[str, np.int64],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Apply the joint action (a_H, a_R) and move to s' ~ T(· | s, a_H, a_R).

        Args:
            actions: ``{"human": a_H, "robot": a_R}``.
        Returns:
            ``(observations, rewards, terminations, truncations, infos)`` keyed by the
            agents live before the step; both rewards are r(s, a_H, a_R; θ̂). Once the
            episode is over ``agents`` is empty and a further call with no actions
            returns empty dicts.
        """
        if not self.agents:
            if actions:
                raise ValueError("the episode is over (no live agents); call reset() first")
            return {}, {}, {}, {}, {}
        if set(actions) != set(self.agents):
            raise ValueError(
                f"step needs one action for each of {self.agents}, but got keys {sorted(actions)}"
            )
        a_h = self._check_action(HUMAN, actions[HUMAN])
        a_r = self._check_action(ROBOT, actions[ROBOT])
        s = self.state_index
        if self._mask_h is not None and not self._mask_h[s, a_h]:
            offered = np.flatnonzero(self._mask_h[s]).tolist()
            raise ValueError(f"the human's action {a_h} is not offered at state {s} (the "
                             f"game's action mask); offered: {offered}")
        reward = float(self._reward[s, a_h, a_r, self.theta])
        k = _draw(self._next_cdf[s, a_h, a_r], self._rng)  # among the sparse successors
        self.state_index = int(self._next_state[s, a_h, a_r, k])
        self.num_steps += 1

        terminated = bool(self._terminal[self.state_index])
        truncated = not terminated and self.num_steps >= self.max_steps
        agents = list(self.agents)
        observations, infos = self._observations(), self._infos()
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.int64:
        """The global state s (the same as every agent's observation)."""
        if self.state_index is None:
            raise ValueError("the environment has no state yet; call reset() first")
        return np.int64(self.state_index)

    def render(self) -> None:
        """Rendering is not supported (``metadata["render_modes"]`` is empty)."""
        return None

    # -------------------------------------------------------------- helpers
    def _check_action(self, agent: str, action: Any) -> int:
        space = self._action_spaces[agent]
        if isinstance(action, np.ndarray) and action.shape == ():
            action = action.item()
        if isinstance(action, bool) or not isinstance(action, (int, np.integer)) or not (
            0 <= action < space.n
        ):
            raise ValueError(
                f"the {agent}'s action must be an int in [0, {space.n}), but got {action!r}"
            )
        return int(action)

    def _observations(self) -> dict[str, np.int64]:
        return {agent: np.int64(self.state_index) for agent in self.agents}

    def _infos(self) -> dict[str, dict[str, Any]]:
        infos: dict[str, dict[str, Any]] = {
            agent: {"state": self.state_index} for agent in self.agents
        }
        if HUMAN in infos:
            infos[HUMAN]["theta"] = self.theta
        if self._mask_h is not None:
            for agent in infos:
                infos[agent]["action_mask"] = (
                    self._mask_h[self.state_index].astype(np.int8) if agent == HUMAN
                    else np.ones(self.game.num_actions_r, dtype=np.int8))
        return infos
