"""Naive reference solvers, written straight from the equations of docs/model.md §2.

Everything here uses plain Python loops over floats (``math``), never the library, so
that the vectorised tensor code in :mod:`pfhdp_torch` can be checked against an
independent reading of the same equations:

* :func:`naive_value_iteration` — the θ-known team optimum Q* (docs/model.md §2.2);
* :class:`NaiveBeliefQ` — the depth-d belief-space recursion (docs/model.md §2.3, Eqs. 1, 3, 4,
  6, 7), one recursive call per (level, state, belief);
* :func:`exact_tracker_posterior` — the human's exact posterior over the robot's belief
  when its prior is a finite set of atoms and there is no jitter (docs/model.md §2.5).

Games are :class:`NaiveGame` objects holding nested lists (``T[s][a_h][a_r][s']``,
``R[s][a_h][a_r][θ]``), built from the same arrays the tests give the library.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "NaiveBeliefQ",
    "NaiveGame",
    "exact_tracker_posterior",
    "naive_first_argmax",
    "naive_value_iteration",
    "random_game_arrays",
]

#: utilities within TIE_TOL · max(1, |max|) of the maximum count as ties
TIE_TOL = 1e-9


# ------------------------------------------------------------------------ game
@dataclass
class NaiveGame:
    """A finite CIRL game as nested Python lists.

    Attributes:
        T: T[s][a_h][a_r][s'] transition probabilities.
        R: R[s][a_h][a_r][θ] rewards.
        terminal: terminal[s] (absorbing, value 0).
        gamma: discount γ.
        offered: offered[s][a_h], the human actions state s offers (``None``: all); a
            state offers only these: the human's softmax and the max of value iteration
            run over them alone.
    """

    T: list
    R: list
    terminal: list
    gamma: float
    offered: list | None = None

    def actions_h(self, s: int) -> list[int]:
        """The human actions state s offers."""
        if self.offered is None or self.terminal[s]:
            return list(range(self.AH))
        return [a for a in range(self.AH) if self.offered[s][a]]

    @property
    def S(self) -> int:
        return len(self.R)

    @property
    def AH(self) -> int:
        return len(self.R[0])

    @property
    def AR(self) -> int:
        return len(self.R[0][0])

    @property
    def TH(self) -> int:
        return len(self.R[0][0][0])

    @classmethod
    def from_arrays(cls, *, reward, transition=None, next_state=None, terminal=None,
                    gamma: float = 0.9, action_mask_h=None, **_ignored) -> NaiveGame:
        """Build from array-likes (numpy / torch / lists) with the library's shapes:
        ``reward [S, AH, AR, Θ]`` and either ``transition [S, AH, AR, S]`` or a
        deterministic ``next_state [S, AH, AR]`` table."""
        R = np.asarray(reward, dtype=float).tolist()
        S, AH, AR = len(R), len(R[0]), len(R[0][0])
        if transition is not None:
            T = np.asarray(transition, dtype=float).tolist()
        else:
            ns = np.asarray(next_state).tolist()
            T = [[[[1.0 if ns[s][ah][ar] == s2 else 0.0 for s2 in range(S)]
                   for ar in range(AR)] for ah in range(AH)] for s in range(S)]
        term = [False] * S if terminal is None else [bool(x) for x in np.asarray(terminal)]
        offered = (None if action_mask_h is None
                   else [[bool(x) for x in row] for row in np.asarray(action_mask_h)])
        return cls(T=T, R=R, terminal=term, gamma=float(gamma), offered=offered)


def random_game_arrays(seed: int, S: int, AH: int, AR: int, TH: int, *,
                       kind: str = "deterministic", terminal: Sequence[int] = (),
                       gamma: float = 0.9) -> dict:
    """Arrays of a random small game (numpy float64), as keyword arguments for both
    ``CIRLGame.from_tensors`` (after ``torch.as_tensor``) and :meth:`NaiveGame.from_arrays`.

    Args:
        kind: ``"deterministic"`` (a ``next_state`` table) or ``"stochastic"`` (a dense
            ``transition`` with some zero entries).
        terminal: indices of terminal states.
    """
    rng = np.random.default_rng(seed)
    out: dict = {"reward": rng.normal(size=(S, AH, AR, TH)), "gamma": gamma}
    if kind == "deterministic":
        out["next_state"] = rng.integers(0, S, size=(S, AH, AR))
    elif kind == "stochastic":
        T = rng.dirichlet(np.ones(S), size=(S, AH, AR))
        if S > 1:  # knock out some successors so that rows have different supports
            mask = rng.random((S, AH, AR, S)) < 0.3
            mask[..., 0] = False  # keep at least one successor
            T = np.where(mask, 0.0, T)
            T = T / T.sum(-1, keepdims=True)
        out["transition"] = T
    else:
        raise ValueError(kind)
    if terminal:
        mask = np.zeros(S, dtype=bool)
        mask[list(terminal)] = True
        out["terminal"] = mask
    return out


# ------------------------------------------------------------- small helpers
def naive_first_argmax(values: Sequence[float]) -> int:
    """argmax with ties (within TIE_TOL · max(1, |max|)) to the lowest index."""
    m = max(values)
    tol = TIE_TOL * max(1.0, abs(m))
    for i, v in enumerate(values):
        if v >= m - tol:
            return i
    raise AssertionError("unreachable")


def _softmax(xs: Sequence[float]) -> list[float]:
    m = max(xs)
    e = [math.exp(x - m) for x in xs]
    z = sum(e)
    return [x / z for x in e]


def _log_softmax(xs: Sequence[float]) -> list[float]:
    m = max(xs)
    lse = m + math.log(sum(math.exp(x - m) for x in xs))
    return [x - lse for x in xs]


# --------------------------------------------------------- value iteration
def naive_value_iteration(game: NaiveGame, *, tol: float = 1e-15,
                          max_iter: int = 1_000_000) -> np.ndarray:
    """Q*[s][a_h][a_r][θ] by Bellman backups until V stops changing (docs/model.md §2.2).

        Q*(s, a_H, a_R; θ) = r(s, a_H, a_R; θ) + γ Σ_{s'} T(s'|s, a_H, a_R) V*(s'; θ)
        V*(s; θ) = max_{a_H, a_R} Q*(s, a_H, a_R; θ),   Q* = 0 at terminal states.
    """
    S, AH, AR, TH = game.S, game.AH, game.AR, game.TH
    scale = max(1.0, max(abs(r) for a in game.R for b in a for c in b for r in c))
    V = [[0.0] * TH for _ in range(S)]

    def backup(V):
        Q = [[[[0.0] * TH for _ in range(AR)] for _ in range(AH)] for _ in range(S)]
        for s in range(S):
            if game.terminal[s]:
                continue
            for ah in range(AH):
                for ar in range(AR):
                    for th in range(TH):
                        future = 0.0
                        for s2 in range(S):
                            p = game.T[s][ah][ar][s2]
                            if p > 0.0:
                                future += p * V[s2][th]
                        Q[s][ah][ar][th] = game.R[s][ah][ar][th] + game.gamma * future
        return Q

    for _ in range(max_iter):
        Q = backup(V)
        newV = [[max(Q[s][ah][ar][th] for ah in game.actions_h(s) for ar in range(AR))
                 for th in range(TH)] for s in range(S)]
        delta = max(abs(newV[s][th] - V[s][th]) for s in range(S) for th in range(TH))
        V = newV
        if delta <= tol * scale:
            return np.array(backup(V))
    raise RuntimeError("naive value iteration did not converge")


# ------------------------------------------------------ belief-space recursion
class NaiveBeliefQ:
    """The depth-d belief-space recursion of docs/model.md §2.3, one level at a time.

        Q⁰(s, b, a_H, a_R, θ) = Q*(s, a_H, a_R, θ)
        π_Hᵏ(a_H | s, b, a_R, θ) ∝ exp(β Qᵏ(s, b, a_H, a_R, θ))                    (Eq. 1)
        robotᵏ(s, b) = argmax_{a_R} Σ_θ b(θ) Σ_{a_H} π_Hᵏ Qᵏ                        (Eq. 4)
        updateᵏ(b, s, a_R, a_H)(θ) ∝ π_Hᵏ(a_H | s, b, a_R, θ) b(θ)                   (Eq. 6)
        Qᵏ⁺¹(s, b, a_H, a_R, θ) = r + γ Σ_{s'} T(s'|s, a_H, a_R) Vᵏ(s', b', θ),
            b' = updateᵏ(b, s, a_R, a_H),
            Vᵏ(s', b', θ) = Σ_{a_H'} π_Hᵏ(a_H'|s', b', a*, θ) Qᵏ(s', b', a_H', a*, θ),
            a* = robotᵏ(s', b')                       (robot_model = "argmax"), or
            Vᵏ(s', b', θ) = Σ_{a'} softmax_{a'}(λ_R · utilᵏ(s', b', a')) Wᵏ(s', b', a', θ)
                                                          (robot_model = "soft"),
            utilᵏ(s', b', a') = Σ_θ b'(θ) Wᵏ(s', b', a', θ) with the normalised b';
        Q = 0 at terminal states. The robot's own decision :meth:`robot` is the argmax in
        both readings (Eq. 4); only the human's model of the robot's *next* actions inside
        the recursion differs.

    Args:
        game: a :class:`NaiveGame`.
        qstar: Q*[s][a_h][a_r][θ] (nested lists or an array).
        beta: β of Eq. 1.
        robot_model: ``"argmax"`` or ``"soft"``.
        soft_rationality: λ_R of the soft robot model.
    """

    def __init__(self, game: NaiveGame, qstar, beta: float, *, robot_model: str = "argmax",
                 soft_rationality: float = 20.0):
        if robot_model not in ("argmax", "soft"):
            raise ValueError(robot_model)
        self.game = game
        self.qstar = np.asarray(qstar, dtype=float).tolist()
        self.beta = float(beta)
        self.reading = robot_model  # the model of the robot's next actions
        self.soft_rationality = float(soft_rationality)
        self._memo: dict = {}

    # the full table of level k at (s, b), memoised on (k, s, b)
    def _q_table(self, k: int, s: int, b: tuple) -> list:
        key = (k, s, b)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        g = self.game
        AH, AR, TH = g.AH, g.AR, g.TH
        if g.terminal[s]:
            table = [[[0.0] * TH for _ in range(AR)] for _ in range(AH)]
        elif k == 0:
            table = [[list(self.qstar[s][ah][ar]) for ar in range(AR)] for ah in range(AH)]
        else:
            table = [[[0.0] * TH for _ in range(AR)] for _ in range(AH)]
            for ah in range(AH):
                for ar in range(AR):
                    b_next = self.update(k - 1, b, s, ar, ah)
                    for th in range(TH):
                        future = 0.0
                        for s2 in range(g.S):
                            p = g.T[s][ah][ar][s2]
                            if p > 0.0:
                                future += p * self.V(k - 1, s2, b_next, th)
                        table[ah][ar][th] = g.R[s][ah][ar][th] + g.gamma * future
        self._memo[key] = table
        return table

    def Q(self, k: int, s: int, b, aH: int, aR: int, th: int) -> float:
        """Qᵏ(s, b, a_H, a_R, θ)."""
        return self._q_table(k, s, tuple(b))[aH][aR][th]

    def pi_h(self, k: int, aH: int, s: int, b, aR: int, th: int) -> float:
        """π_Hᵏ(a_H | s, b, a_R, θ) ∝ exp(β Qᵏ) (Eq. 1) over the actions s offers (0 for
        one it does not offer)."""
        table = self._q_table(k, s, tuple(b))
        acts = self.game.actions_h(s)
        if aH not in acts:
            return 0.0
        col = [self.beta * table[a][aR][th] for a in acts]
        return _softmax(col)[acts.index(aH)]

    def W(self, k: int, s: int, b, aR: int, th: int) -> float:
        """Σ_{a_H} π_Hᵏ(a_H | s, b, a_R, θ) Qᵏ(s, b, a_H, a_R, θ)."""
        return sum(self.pi_h(k, a, s, b, aR, th) * self.Q(k, s, b, a, aR, th)
                   for a in range(self.game.AH))

    def util(self, k: int, s: int, b) -> list[float]:
        """The Eq. 4 objective Σ_θ b(θ) Wᵏ(s, b, a_R, θ) for every a_R."""
        return [sum(b[th] * self.W(k, s, b, ar, th) for th in range(self.game.TH))
                for ar in range(self.game.AR)]

    def robot(self, k: int, s: int, b) -> int:
        """robotᵏ(s, b), Eq. 4, ties to the lowest index."""
        return naive_first_argmax(self.util(k, s, b))

    def update(self, k: int, b, s: int, aR: int, aH: int) -> tuple:
        """updateᵏ(b, s, a_R, a_H)(θ) ∝ π_Hᵏ(a_H | s, b, a_R, θ) b(θ) (Eq. 6)."""
        un = [self.pi_h(k, aH, s, b, aR, th) * b[th] for th in range(self.game.TH)]
        z = sum(un)
        if z == 0.0 and aH not in self.game.actions_h(s):
            return tuple(b)  # a masked action: no update (its Q never carries weight)
        return tuple(x / z for x in un)

    def soft_robot(self, k: int, s: int, b) -> list[float]:
        """π_R(a_R | s, b) = softmax(λ_R · utilᵏ(s, b, ·)), the soft robot of the tracker."""
        return _softmax([self.soft_rationality * u for u in self.util(k, s, b)])

    def V(self, k: int, s: int, b, th: int) -> float:
        """Vᵏ(s, b, θ): Wᵏ at the robot's next action, Wᵏ(s, b, robotᵏ(s, b), θ) under
        ``"argmax"``, its expectation under the soft robot under ``"soft"``."""
        if self.reading == "argmax":
            return self.W(k, s, b, self.robot(k, s, b), th)
        p = self.soft_robot(k, s, b)
        return sum(p[ar] * self.W(k, s, b, ar, th) for ar in range(self.game.AR))

    def robot_model(self, k: int) -> Callable:
        """The robot of depth k as ``fn(s, b) -> (util [a_R], update(a_R, a_H) -> b')``,
        for :func:`exact_tracker_posterior`."""

        def fn(s, b):
            b = tuple(b)
            return self.util(k, s, b), (lambda aR, aH: self.update(k, b, s, aR, aH))

        return fn


# ------------------------------------------------------------- exact tracker
def exact_tracker_posterior(robot_model_fn: Callable, atoms, probs, history, *,
                            soft_rationality: float, return_log_evidence: bool = False):
    """Exact b_H(b_R)⁽ᵗ⁾ for a finite prior over b_R⁽⁰⁾ and no jitter (docs/model.md §2.5).

    Each atom b_j evolves deterministically by the robot's update (Eq. 10 = the robot's
    Eq. 6) and its weight is multiplied, at every step, by the soft-robot likelihood
    softmax(λ_R · util(s⁽ᵗ⁾, b_j⁽ᵗ⁾))[a_R⁽ᵗ⁾] (Eq. 11). The estimate after weighing on
    a_R⁽ᵗ⁾ is Σ_j w_j b_j⁽ᵗ⁾ (Eq. 14).

    Args:
        robot_model_fn: ``fn(s, b) -> (util [a_R], update(a_R, a_H) -> b')``.
        atoms: ``[atom][θ]`` beliefs; probs: ``[atom]`` their prior probabilities.
        history: sequence of ``(s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾)``.
        soft_rationality: λ_R.
        return_log_evidence: also return log p(a_R⁽⁰⁾, …, a_R⁽ᵗ⁾ | s, a_H) per step.
    Returns:
        one estimate ``[θ]`` per step (and, if asked, the list of log-evidences).
    """
    beliefs = [tuple(float(x) for x in a) for a in np.asarray(atoms, dtype=float)]
    log_w = [math.log(p) for p in np.asarray(probs, dtype=float)]
    out, log_z = [], []
    for s, a_r, a_h in history:
        updates = []
        for j, b in enumerate(beliefs):
            util, upd = robot_model_fn(int(s), b)
            log_w[j] += _log_softmax([soft_rationality * u for u in util])[int(a_r)]
            updates.append(upd)
        m = max(log_w)
        w = [math.exp(x - m) for x in log_w]
        z = sum(w)
        log_z.append(m + math.log(z))
        TH = len(beliefs[0])
        out.append([sum(w[j] * beliefs[j][th] for j in range(len(beliefs))) / z
                    for th in range(TH)])
        beliefs = [upd(int(a_r), int(a_h)) for upd in updates]
    return (out, log_z) if return_log_evidence else out
