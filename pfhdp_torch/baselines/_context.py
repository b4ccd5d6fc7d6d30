"""What sits in the tracker slot of :func:`~pfhdp_torch.interaction.run_interaction` for
the baselines, whose humans do not track the robot's belief.

:func:`run_interaction` calls ``tracker.reset(generators, initial_guess=…)`` once per
batch of episodes, ``tracker.observe(state, a_R)`` (the human's estimate b_H(b_R)⁽ᵗ⁾),
``tracker.ess`` and ``tracker.record_human_action(a_H)`` every step. The baselines keep
that loop — the same step order, draws, rewards and metrics as PFHDP — and change only
the estimate:

- :class:`FixedEstimate`: b_H(b_R)⁽ᵗ⁾ = b_H⁽⁰⁾ for every t (ECIRL, ECIRL-R: "the human
  acts on the joint Q with a fixed estimate she never updates");
- :class:`NoEstimate`: the human holds no estimate of b_R at all (oDec-AIRL: she acts on
  her own value function); the recorded estimate is NaN, so the belief discrepancy is
  NaN (undefined) rather than a made-up number.

Both also hand the episodes' generators to robots that draw random numbers while they
plan (POMCP) or need to reset per-episode learning state (oDec-AIRL): a robot registers
a callback with :meth:`FixedEstimate.on_reset`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from ..game import CIRLGame

__all__ = ["FixedEstimate", "NoEstimate"]


class FixedEstimate:
    """The human's estimate of the robot's belief, frozen at her initial guess b_H⁽⁰⁾.

    Args:
        game: the game (its prior is b_H⁽⁰⁾ when ``reset`` gets no ``initial_guess``).
    """

    def __init__(self, game: CIRLGame):
        self.game = game
        self.generators: list[torch.Generator] = []
        self._estimate: torch.Tensor | None = None
        self._listeners: list[Callable[[Sequence[torch.Generator]], None]] = []

    def on_reset(self, fn: Callable[[Sequence[torch.Generator]], None]) -> None:
        """Call ``fn(generators)`` at every :meth:`reset` (a new batch of episodes)."""
        self._listeners.append(fn)

    def reset(self, generators: Sequence[torch.Generator], *,
              initial_guess: torch.Tensor | None = None) -> None:
        """Start a batch of ``len(generators)`` episodes.

        Args:
            generators: one per episode.
            initial_guess: b_H⁽⁰⁾ ``[batch, theta]`` or ``[theta]``; the game's prior if None.
        """
        E, TH, dtype = len(generators), self.game.num_thetas, self.game.dtype
        guess = self.game.prior if initial_guess is None else torch.as_tensor(
            initial_guess, dtype=dtype, device=self.game.device)
        if guess.shape[-1] != TH:
            raise ValueError(
                f"initial_guess must have {TH} entries over theta, got shape {tuple(guess.shape)}"
            )
        self._estimate = guess.expand(E, TH).clone()
        self.generators = list(generators)
        for fn in self._listeners:
            fn(self.generators)

    def _require(self) -> torch.Tensor:
        if self._estimate is None:
            raise RuntimeError("call reset(generators) first")
        return self._estimate

    def observe(self, state: torch.Tensor, action_r: torch.Tensor) -> torch.Tensor:
        """b_H(b_R)⁽ᵗ⁾ = b_H⁽⁰⁾, ``[batch, theta]`` (the robot's action is ignored)."""
        return self._require().clone()

    def record_human_action(self, action_h: torch.Tensor) -> None:
        """Nothing to predict: the estimate never changes."""

    @property
    def ess(self) -> torch.Tensor:
        """No particles: NaN, ``[batch]``."""
        est = self._require()
        return torch.full(est.shape[:1], float("nan"), dtype=est.dtype, device=est.device)

    def estimate(self) -> torch.Tensor:
        return self._require().clone()


class NoEstimate(FixedEstimate):
    """A human without any estimate of the robot's belief: ``observe`` returns NaN."""

    def observe(self, state: torch.Tensor, action_r: torch.Tensor) -> torch.Tensor:
        return torch.full_like(self._require(), float("nan"))

    def estimate(self) -> torch.Tensor:
        return torch.full_like(self._require(), float("nan"))
