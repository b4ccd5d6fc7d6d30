"""A dense numpy reference of the depth-1 soft robot and its belief update, and the exact
posterior of the robot's initial belief given its actions (docs/model.md §2.3, §2.5).

Written from the equations, independently of the library's planner and tracker, and
vectorised over many beliefs (a grid over the simplex, or importance-sampling draws) so
that the tracker's resample-move can be checked against an exact posterior on histories
of 100 steps. Only the θ-known Q* (value iteration) is taken as an input; the tests check
this module against the pure-Python recursion of :mod:`reference.naive`.

For beliefs b ``[G, θ]`` at state s, with π⁰ = softmax_{a_H}(β Q*) and
W⁰(s, a_R, θ) = Σ_{a_H} π⁰ Q*:

    b'(a_H, a_R) ∝ b ⊙ π⁰(a_H | s, a_R, ·)                                   (Eq. 6, depth 0)
    V⁰(s', b', θ) = Σ_{a'} softmax_{a'}(λ_R Σ_θ b'(θ) W⁰(s', a', θ)) W⁰(s', a', θ)   (Eq. 7)
    Q¹(s, b, a_H, a_R, θ) = r + γ Σ_{s'} T(s' | s, a_H, a_R) V⁰(s', b', θ)          (Eq. 3)
    π¹ = softmax_{a_H}(β Q¹),  W¹ = Σ_{a_H} π¹ Q¹,  util¹(a_R) = Σ_θ b(θ) W¹(a_R, θ)   (Eqs. 1, 4)
    π_R(a_R | s, b) = softmax_{a_R}(λ_R util¹)                                  (Eq. 11)
    update¹(b, s, a_R, a_H) ∝ b ⊙ π¹(a_H | s, b, a_R, ·)                          (Eq. 6)

Terminal states have Q = 0 at every level.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DenseDepth1", "posterior_mean_path"]


def _softmax(x: np.ndarray, axis: int) -> np.ndarray:
    e = np.exp(x - x.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def _log_softmax(x: np.ndarray, axis: int) -> np.ndarray:
    m = x.max(axis=axis, keepdims=True)
    return x - m - np.log(np.exp(x - m).sum(axis=axis, keepdims=True))


class DenseDepth1:
    """The depth-1 robot with the soft robot model inside (robot_model = "soft").

    Args:
        next_state, next_prob: the successors s'_k and their probabilities
            ``[S, AH, AR, K]`` (a dense T[s, a_H, a_R, s'] is ``transition=``);
        reward ``[S, AH, AR, θ]``; terminal ``[S]`` bool; qstar Q* ``[S, AH, AR, θ]``;
        gamma; beta (β_R); lam (λ_R).
    """

    def __init__(self, *, reward, terminal, qstar, gamma, beta, lam, next_state=None,
                 next_prob=None, transition=None):
        if transition is not None:  # dense T: every s' as a successor
            T = np.asarray(transition, dtype=float)
            S = T.shape[-1]
            next_state = np.broadcast_to(np.arange(S), T.shape)
            next_prob = T
        self.ns = np.asarray(next_state, dtype=int)
        self.np = np.asarray(next_prob, dtype=float)
        self.R = np.asarray(reward, dtype=float)
        self.term = np.asarray(terminal, dtype=bool)
        q0 = np.where(self.term[:, None, None, None], 0.0, np.asarray(qstar, dtype=float))
        self.gamma, self.beta, self.lam = float(gamma), float(beta), float(lam)
        self.pi0 = _softmax(self.beta * q0, axis=1)  # [S, AH, AR, θ]
        self.w0 = (self.pi0 * q0).sum(1)  # [S, AR, θ]

    def step(self, s: int, b: np.ndarray):
        """At state s for beliefs ``b [G, θ]``: (log π_R ``[G, AR]``, π¹ ``[G, AH, AR, θ]``)."""
        if self.term[s]:
            q1 = np.zeros((b.shape[0],) + self.R.shape[1:])
        else:
            # b'(a_H, a_R) ∝ b ⊙ π⁰ (Eq. 6 at depth 0): [G, AH, AR, θ]
            bn = b[:, None, None, :] * self.pi0[s][None]
            bn = bn / bn.sum(-1, keepdims=True)
            future = np.zeros_like(bn)
            for k in range(self.ns.shape[-1]):
                p_k = self.np[s, :, :, k]  # [AH, AR]
                if not (p_k > 0).any():
                    continue
                w = self.w0[self.ns[s, :, :, k]]  # W⁰(s'_k, a', θ): [AH, AR, A', θ]
                util0 = np.einsum("gijt,ijat->gija", bn, w)
                p = _softmax(self.lam * util0, axis=-1)
                v0 = np.einsum("gija,ijat->gijt", p, w)  # V⁰(s', b', θ) (Eq. 7)
                future += p_k[None, :, :, None] * v0
            q1 = self.R[s][None] + self.gamma * future  # Eq. 3
        pi1 = _softmax(self.beta * q1, axis=1)  # Eq. 1
        w1 = (pi1 * q1).sum(1)  # [G, AR, θ]
        util = np.einsum("gt,gat->ga", b, w1)  # Eq. 4's objective
        return _log_softmax(self.lam * util, axis=-1), pi1

    def replay(self, b0: np.ndarray, history, keep=None):
        """Replay ``history`` = [(s, a_R, a_H)] from ``b0 [G, θ]``: at the steps ``keep``
        (default: all) the belief b⁽ᵗ⁾ at which a_R⁽ᵗ⁾ is weighed, ``[len(keep), G, θ]``, and
        log Π_{τ ≤ t} π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, b⁽ᵗ⁾), ``[len(keep), G]``."""
        keep = range(len(history)) if keep is None else keep
        b, ll = np.asarray(b0, dtype=float), np.zeros(len(b0))
        beliefs, loglik = [], []
        for t, (s, a_r, a_h) in enumerate(history[:max(keep) + 1]):
            log_pr, pi1 = self.step(int(s), b)
            ll = ll + log_pr[:, int(a_r)]
            if t in keep:
                beliefs.append(b)
                loglik.append(ll)
            b = b * pi1[:, int(a_h), int(a_r), :]  # Eq. 6
            b = b / b.sum(-1, keepdims=True)
        return np.stack(beliefs), np.stack(loglik)


def posterior_mean_path(model: DenseDepth1, b0: np.ndarray, log_w0: np.ndarray, history,
                        steps) -> tuple[np.ndarray, np.ndarray]:
    """E[b_R⁽ᵗ⁾ | a_R⁽⁰:ᵗ⁾] at the given steps from weighted points b0 ``[G, θ]`` with
    log-weights ``log_w0 [G]`` (a quadrature of the prior or importance weights), and the
    effective number of points per step. Returns ``([len(steps), θ], [len(steps)])``."""
    beliefs, loglik = model.replay(b0, history, keep=list(steps))
    means, ess = [], []
    for i in range(len(steps)):
        lw = log_w0 + loglik[i]
        w = np.exp(lw - lw.max())
        w = w / w.sum()
        means.append(w @ beliefs[i])
        ess.append(1.0 / (w * w).sum())
    return np.array(means), np.array(ess)
