"""Depth 1 over the distinct outcomes of each state's joint actions (the compact path).

Many joint actions (a_H, a_R) of a state are interchangeable in the depth-1 recursion
(docs/model.md §2.3): in ChefWorld an addition to a full storage is refused, so it does
what waiting does; in a grid a move into a wall stays put. :class:`CompactTables` finds,
per state and once per β, the groups of *equal numbers* (nothing approximate is merged):

* **a' classes** of a successor s': robot actions with equal W⁰(s', a', ·) columns. The
  soft robot's softmax over a' and its expectation of W⁰ are sums over a', so a class of
  c equal columns enters once with weight c. The argmax takes the lowest index, the
  class's first member; classes are kept in the order of their first members.
* **units** u = (successor s'_k, scaled π̃_H⁰ column) of a joint action and successor:
  b' = update⁰(b, s, a_R, a_H) depends on the joint action only through π̃ (Eq. 6), so
  V⁰(s'_k, b', θ) is one number per unit, belief and θ.
* **classes** p of joint actions: equal (units, successor probabilities, reward column),
  so Q¹ is one row per class. π_H¹ at a_R is a softmax over a_H, i.e. over the classes of
  column a_R with cnt[a_R, p] = #{a_H in class p}:

      e_p = exp(β (Q¹_p − h)),   Z_H(a_R) = Σ_p cnt[a_R, p] e_p              (Eq. 1)
      W¹(a_R) = h + Σ_p cnt[a_R, p] e_p (Q¹_p − h) / Z_H(a_R)

  — one batched matmul by the count matrix gives both sums. h = h(s, θ) bounds Q¹ from
  above at every joint action of the state (:meth:`BeliefSpacePlanner._q1_shift`), so
  e_p ≤ 1; the planner takes this path only while β times the spread of the bounds stays
  below ``SHIFT_RANGE`` of the dtype, so that no e_p falls below the smallest normal
  number either.

The inner soft robot is the fused path's (:meth:`BeliefSpacePlanner._fused_chunk`) on
units × a' classes instead of joint actions × a'. Per belief, ChefWorld 10×6 visits
states with 15 units and 77 unit × a' entries on average instead of 64 and 512.
"""

from __future__ import annotations

import math
import threading

import numpy as np
import torch

from ._common import first_argmax, first_argmax_outer, scaled_pi, z_floor

__all__ = ["CompactTables", "SHIFT_RANGE", "compact_loop"]

#: largest β (h − a lower bound of Q¹) for which exp(β (Q¹ − h)) stays a normal number
SHIFT_RANGE = {torch.float32: 60.0, torch.float64: 500.0}


def _classes(keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Classes of equal rows within each group, numbered by their first member.

    Args:
        keys: ``[n, m, d]`` (n groups of m rows).
    Returns:
        ``(local [n, m] long: each row's class, numbered 0, 1, … in the order of the
        classes' first rows; count [n]: the number of classes per group)``.
    """
    n, m = keys.shape[:2]
    grp = torch.arange(n, device=keys.device).repeat_interleave(m)
    flat = torch.cat([grp[:, None].to(torch.float64), keys.reshape(n * m, -1).double()], 1)
    _, inv = torch.unique(flat, dim=0, return_inverse=True)
    pos = torch.arange(n * m, device=keys.device)
    first = torch.full((int(inv.max()) + 1,), n * m, dtype=torch.long, device=keys.device)
    first_pos = first.scatter_reduce(0, inv, pos, "amin")[inv]  # each row's first member
    is_first = (first_pos == pos).view(n, m)
    rank = is_first.cumsum(1).view(-1) - 1  # a first member's class number
    return rank[first_pos].view(n, m), is_first.sum(1)


def _members(local: torch.Tensor, size: int) -> torch.Tensor:
    """The first row of each class: ``local [n, m]`` → ``[n, size]`` (row 0 for the padding
    classes beyond a group's count, whose numbers are then class 0's)."""
    n, m = local.shape
    out = torch.zeros(n, size, dtype=torch.long, device=local.device)
    pos = torch.arange(m, device=local.device).expand(n, m)
    # the minimum row index per class is its first member
    return out.scatter_reduce(1, local, pos, "amin", include_self=False)


class CompactTables:
    """Per-state tables of the compact depth-1 path for one β (see the module docstring),
    filled state by state on first use. Storage is sized by the bounds (A_H·A_R·K units,
    A_R a' classes, A_H·A_R classes) and allocated empty, so on the CPU only the pages of
    visited states become resident.

    Per state s (padding rows repeat class/unit 0 with count 0):
        m ``[S, U, A, Θ]`` = π̃_u(θ) W⁰(s'_u, a'_c, θ);  z ``[S, U, Θ]`` = π̃_u(θ);
        w ``[S, U, Θ + 1, A]`` = [c · W⁰(s'_u, a'_c, θ) | c] (soft) or W⁰(s'_u, a'_c, θ)
        ``[S, U, Θ, A]`` (argmax); r ``[S, P, Θ]`` = r(s, a_H, a_R, θ) − h(s, θ) of each
        class (h ``[S, Θ]``, the bound of the module docstring);
        unit ``[S, P, K]``, prob ``[S, P, K]`` (K > 1); cnt ``[S, A_R, P]``;
        cls ``[S, A_H, A_R]``; and on the host (numpy, to plan the chunks) sizes ``[S, 3]``
        = (U_s, A_s, P_s) and filled ``[S]``.
    """

    def __init__(self, game, log_pi: torch.Tensor, w0: torch.Tensor, soft: bool,
                 h: torch.Tensor):
        S, AH, AR, TH = log_pi.shape
        K = game.next_state.shape[-1]
        dev, dt = log_pi.device, log_pi.dtype
        self.game, self.soft, self.h = game, soft, h  # h [S, Θ]
        self.log_pi, self.w0 = log_pi, w0
        J, P = AH * AR * K, AH * AR
        self.m = torch.empty(S, J, AR, TH, dtype=dt, device=dev)
        self.z = torch.empty(S, J, TH, dtype=dt, device=dev)
        self.w = torch.empty(S, J, TH + 1 if soft else TH, AR, dtype=dt, device=dev)
        self.r = torch.empty(S, P, TH, dtype=dt, device=dev)
        self.unit = torch.empty(S, P, K, dtype=torch.long, device=dev)
        self.prob = torch.empty(S, P, K, dtype=dt, device=dev) if K > 1 else None
        self.cnt = torch.empty(S, AR, P, dtype=dt, device=dev)
        self.cls = torch.empty(S, AH, AR, dtype=torch.long, device=dev)
        self.sizes = np.zeros((S, 3), dtype=np.int64)
        self.filled = np.zeros(S, dtype=bool)
        # a' classes per successor state, filled as successors come up: the representative
        # a' per slot, its count, and the number of classes
        self.a_rep = torch.zeros(S, AR, dtype=torch.long, device=dev)
        self.a_cnt = torch.zeros(S, AR, dtype=dt, device=dev)
        self.a_num = torch.zeros(S, dtype=torch.long, device=dev)
        self.a_done = np.zeros(S, dtype=bool)

    def _successor_classes(self, succ: torch.Tensor) -> None:
        """Fill the a' classes of the successor states ``succ`` not filled yet."""
        host = succ.cpu().numpy().reshape(-1)
        todo = np.unique(host[~self.a_done[host]])
        if todo.size == 0:
            return
        st = torch.as_tensor(todo, device=self.w0.device)
        local, num = _classes(self.w0.index_select(0, st))  # [n, AR], [n]
        self.a_rep[st] = _members(local, local.shape[1])
        ones = torch.ones(local.shape, dtype=self.a_cnt.dtype, device=st.device)
        self.a_cnt[st] = torch.zeros_like(ones).scatter_add_(1, local, ones)
        self.a_num[st] = num
        self.a_done[todo] = True

    def ensure(self, states: np.ndarray) -> None:
        """Build the tables of the ``states`` (host int array) not built yet."""
        missing = np.unique(states[~self.filled[states]])
        if missing.size:
            self._build(torch.as_tensor(missing, device=self.m.device))
            self.filled[missing] = True

    def _build(self, st: torch.Tensor) -> None:
        game = self.game
        n = st.shape[0]
        S, AH, AR, TH = self.log_pi.shape
        K = game.next_state.shape[-1]
        J, P = AH * AR * K, AH * AR
        pis = scaled_pi(self.log_pi.index_select(0, st))  # π̃ [n, AH, AR, Θ]
        nxt = game.next_state.index_select(0, st)  # [n, AH, AR, K]
        # units: (s'_k, π̃ column) per (a_H, a_R, k)
        ukey = torch.cat([nxt[..., None].to(pis.dtype),
                          pis[..., None, :].expand(n, AH, AR, K, TH)], -1).view(n, J, TH + 1)
        u_local, u_num = _classes(ukey)  # [n, J]
        first = _members(u_local, J)  # flat (a_H, a_R, k) of each unit's first member
        succ = nxt.view(n, J).gather(1, first)  # [n, J] s'_u
        self._successor_classes(succ)
        pi_u = pis.view(n, P, TH).gather(1, (first // K)[..., None].expand(n, J, TH))
        rep = self.a_rep[succ]  # [n, J, AR] representative a' per slot of s'_u
        w_u = self.w0[succ[..., None], rep]  # [n, J, AR, TH] W⁰(s'_u, a'_c, θ)
        self.m[st] = pi_u[:, :, None, :] * w_u
        self.z[st] = pi_u
        if self.soft:
            c = self.a_cnt[succ]  # [n, J, AR]
            self.w[st] = torch.cat([(c[..., None] * w_u).transpose(-1, -2), c[:, :, None]], -2)
        else:
            self.w[st] = w_u.transpose(-1, -2)
        a_num = self.a_num[succ].amax(1)  # padding units repeat unit 0
        # classes of joint actions: (units, probabilities, reward column) per (a_H, a_R)
        units = u_local.view(n, P, K)
        prob = game.next_prob.index_select(0, st).view(n, P, K)
        reward = game.reward.index_select(0, st).view(n, P, TH)
        ckey = torch.cat([units.to(reward.dtype), prob, reward], -1)
        p_local, p_num = _classes(ckey)  # [n, P]
        cp = _members(p_local, P)  # [n, P] the joint action of each class
        self.r[st] = (reward.gather(1, cp[..., None].expand(n, P, TH))
                      - self.h.index_select(0, st).unsqueeze(1))
        self.unit[st] = units.gather(1, cp[..., None].expand(n, P, K))
        if self.prob is not None:
            self.prob[st] = prob.gather(1, cp[..., None].expand(n, P, K))
        cls = p_local.view(n, AH, AR)
        self.cls[st] = cls
        cnt = torch.zeros(n, AR, P, dtype=reward.dtype, device=reward.device)
        self.cnt[st] = cnt.scatter_add_(2, cls.transpose(1, 2),
                                        torch.ones(n, AR, AH, dtype=reward.dtype,
                                                   device=reward.device))
        self.sizes[st.cpu().numpy()] = torch.stack([u_num, a_num, p_num], 1).cpu().numpy()


def per_belief(U: int, A: int, P: int, TH: int, AH: int, AR: int, K: int,
               soft: bool, full: bool) -> int:
    """Floats of :func:`_chunk`'s scratch per belief for a chunk of sizes (U, A, P)
    (``full``: it writes Q¹ and log π_H¹ at every a_R)."""
    n = (U * A + (U if soft else 0))  # U (and Z)
    if soft:
        n += U + U * A + U + U * (TH + 1)  # λ_R / Z, e, its max, [c·W⁰ | c] e
    else:
        n += U * TH  # V⁰
    n += P * K * (TH + 1) + P * TH + 2 * P * TH  # gathered V⁰, Q¹ − h, [e | e (Q¹ − h)]
    n += 2 * AR * TH + 2 * AR * TH + AR  # the count matmul's sums, W¹, W¹ b, util
    return n + AH * TH * (AR if full else 1)  # Q¹ − h gathered at every a_R, or at one


def per_group(U: int, A: int, P: int, TH: int, AH: int, AR: int, K: int) -> int:
    """Floats of :func:`_chunk`'s scratch copies of the tables per group: [m | z], w, cnt."""
    return (U * A + U) * TH + U * (TH + 1) * A + AR * P


class _Arena:
    """One flat scratch buffer cut into views, kept between evaluations."""

    def __init__(self):
        self.buf = None
        self.off = 0

    def reset(self, size: int, dtype, device) -> _Arena:
        if (self.buf is None or self.buf.numel() < size or self.buf.dtype != dtype
                or self.buf.device != torch.device(device)):
            self.buf = torch.empty(size, dtype=dtype, device=device)
        self.off = 0
        return self

    def __call__(self, *shape: int) -> torch.Tensor:
        n = math.prod(shape)
        out = self.buf[self.off:self.off + n].view(shape)
        self.off += n
        return out


_ARENAS = threading.local()


#: a group takes the compact path when its (U·A + P·Θ) is below this fraction of the
#: uncompressed (A_H·A_R·K·A_R + A_H·A_R·Θ); the compact chunk costs more per entry
#: (gathers, the count matmul), so nearly incompressible states stay on the fused path
COMPACT_FRACTION = 0.6


def split_groups(tab: CompactTables, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the groups at ``states [G]`` (host ints) worth the compact path, and of
    the others, after building the tables of their states."""
    tab.ensure(states)
    AH, AR, K = tab.game.next_state.shape[1:]
    TH = tab.log_pi.shape[-1]
    U, A, P = tab.sizes[states].T
    ok = (U * A + P * TH) < COMPACT_FRACTION * (AH * AR * K * AR + AH * AR * TH)
    return np.flatnonzero(ok), np.flatnonzero(~ok)


def compact_loop(planner, tab: CompactTables, state: torch.Tensor, belief: torch.Tensor,
                 beta: float, budget: int, states: np.ndarray, groups: np.ndarray, *,
                 full=None, at=None) -> None:
    """:meth:`BeliefSpacePlanner._fused_loop` on the compact tables for the groups at
    positions ``groups`` (of ``states``, the host copy of ``state``): sorted by their sizes
    (U, A, P) and cut into chunks of about ``budget`` scratch floats, so that a chunk pads
    its groups only to sizes near their own. Writes the rows ``groups`` of the outputs.

    Args: as :meth:`BeliefSpacePlanner._fused_loop` (β a constant).
    """
    game = planner.game
    N, TH = belief.shape[1:]
    G = groups.size
    AH, AR, K = game.next_state.shape[1:]
    soft, wide = tab.soft, full is not None
    U_, A_, P_ = tab.sizes[states[groups]].T  # sorted by the scratch they need per belief
    order = groups[np.argsort(per_belief(U_, A_, P_, TH, AH, AR, K, soft, wide),
                              kind="stable")]
    sz = tab.sizes[states[order]].tolist()
    chunks, lo = [], 0
    while lo < G:
        mu, ma, mp = sz[lo]
        hi = lo + 1
        while hi < G:
            u, a, p = (max(x, y) for x, y in zip((mu, ma, mp), sz[hi]))
            need = (hi + 1 - lo) * (N * per_belief(u, a, p, TH, AH, AR, K, soft, wide)
                                    + per_group(u, a, p, TH, AH, AR, K))
            if need > budget:
                break
            mu, ma, mp = u, a, p
            hi += 1
        chunks.append((lo, hi, mu, ma, mp))
        lo = hi
    space = max((hi - lo) * (N * per_belief(u, a, p, TH, AH, AR, K, soft, wide)
                             + per_group(u, a, p, TH, AH, AR, K))
                for lo, hi, u, a, p in chunks)
    arena = getattr(_ARENAS, "arena", None)
    if arena is None:
        arena = _ARENAS.arena = _Arena()
    order = torch.as_tensor(order, device=state.device)
    for lo, hi, U, A, P in chunks:
        arena.reset(space, belief.dtype, belief.device)
        idx = order[lo:hi]
        _chunk(planner, tab, state.index_select(0, idx), belief.index_select(0, idx), beta,
               (U, A, P), arena, idx, full=full, at=at)


def _chunk(planner, tab: CompactTables, s: torch.Tensor, b: torch.Tensor, beta: float,
           sizes: tuple[int, int, int], arena: _Arena, idx: torch.Tensor, *, full, at):
    """One chunk of :func:`compact_loop`: groups ``s [C]`` with beliefs ``b [C, N, Θ]``,
    written to rows ``idx [C]`` of the outputs.

        [U | Z] = [m | z] b                                            (one matmul)
      soft:   e = exp(λ_R U/Z − max_{a'} λ_R U/Z);  [Σ c W⁰ e | Σ c e] = w e    (bmm)
              V⁰ = (Σ c W⁰ e) / (Σ c e)
      argmax: V⁰ = W⁰(s'_u, a'*, θ),  a'* the first slot maximising U
        Q¹ − h = r − h + γ Σ_k T_k V⁰(unit_k)              (per class; 0 at terminals)
        [Z_H | Σ e (Q¹ − h)] = cnt [e | e (Q¹ − h)],  e = exp(β (Q¹ − h))         (bmm)
        W¹ = h + Σ e (Q¹ − h) / Z_H,  util = Σ_θ b W¹,  log π_H¹ = β (Q¹ − h) − log Z_H
    """
    game = planner.game
    C, N, TH = b.shape
    AH, AR, K = game.next_state.shape[1:]
    U, A, P = sizes
    soft = tab.soft
    b_t = b.transpose(1, 2)  # [C, Θ, N]
    rows_m = U * A + (U if soft else 0)
    m = arena(C, rows_m, TH)
    m[:, :U * A].view(C, U, A, TH).copy_(tab.m.index_select(0, s)[:, :U, :A])
    if soft:
        m[:, U * A:].copy_(tab.z.index_select(0, s)[:, :U])
    um = torch.matmul(m, b_t, out=arena(C, rows_m, N))
    wa = tab.w.index_select(0, s)[:, :U, :, :A]
    if soft:
        rz = torch.clamp_min(um[:, U * A:], z_floor(um.dtype, planner.soft_rationality),
                             out=arena(C, U, N))
        rz.reciprocal_().mul_(planner.soft_rationality)  # λ_R / Z
        e = torch.mul(um[:, :U * A].view(C, U, A, N), rz.view(C, U, 1, N),
                      out=arena(C, U, A, N))
        e.sub_(torch.amax(e, 2, keepdim=True, out=arena(C, U, 1, N))).exp_()
        w = arena(C, U, TH + 1, A)
        w.copy_(wa)
        v = torch.bmm(w.view(C * U, TH + 1, A), e.view(C * U, A, N),
                      out=arena(C * U, TH + 1, N))
        width = TH + 1
    else:
        best = first_argmax_outer(um.view(C * U, A, N))  # [C·U, N], ties to the lowest slot
        w = arena(C, U, TH, A)
        w.copy_(wa)
        v = torch.gather(w.view(C * U, TH, A), 2, best[:, None, :].expand(C * U, TH, N),
                         out=arena(C * U, TH, N))
        width = TH
    # V⁰ at each class's units: rows c·U + unit of [C·U, width·N]
    unit = tab.unit.index_select(0, s)[:, :P]  # [C, P, K]
    urows = (unit + (torch.arange(C, device=s.device) * U).view(C, 1, 1)).view(-1)
    g = torch.index_select(v.view(C * U, width * N), 0, urows,
                           out=arena(C * P * K, width * N)).view(C, P, K, width, N)
    r = tab.r.index_select(0, s)[:, :P].unsqueeze(-1)  # [C, P, Θ, 1]
    q = arena(C, P, TH, N)  # Q¹ − h
    if K == 1:
        if soft:
            torch.addcdiv(r, g[:, :, 0, :TH], g[:, :, 0, TH:], value=game.gamma, out=q)
        else:
            torch.add(r, g[:, :, 0], alpha=game.gamma, out=q)
    else:
        if soft:
            g = g[:, :, :, :TH].div_(g[:, :, :, TH:])
        g = g.mul_(tab.prob.index_select(0, s)[:, :P, :, None, None])
        torch.add(r, g.sum(2), alpha=game.gamma, out=q)
    if planner.has_terminal:
        # Q¹ = 0 there, and so is h
        q.masked_fill_(game.terminal.index_select(0, s).view(C, 1, 1, 1), 0.0)
    eq = arena(C, P, 2, TH * N)
    e_h = eq[:, :, 0].view(C, P, TH, N)
    if beta == 1.0:
        torch.exp(q, out=e_h)
    else:
        torch.mul(q, beta, out=e_h).exp_()
    torch.mul(e_h, q, out=eq[:, :, 1].view(C, P, TH, N))
    cnt = arena(C, AR, P)
    cnt.copy_(tab.cnt.index_select(0, s)[:, :, :P])
    zs = torch.bmm(cnt, eq.view(C, P, 2 * TH * N), out=arena(C, AR, 2 * TH * N))
    zs = zs.view(C, AR, 2, TH, N)
    zh = zs[:, :, 0]
    h = tab.h.index_select(0, s).view(C, 1, TH, 1)
    w1 = torch.div(zs[:, :, 1], zh, out=arena(C, AR, TH, N)).add_(h)  # W¹
    util = torch.sum(torch.mul(w1, b_t.unsqueeze(1), out=arena(C, AR, TH, N)), 2,
                     out=arena(C, AR, N))
    cls = tab.cls.index_select(0, s)  # [C, AH, AR]
    base = (torch.arange(C, device=s.device) * P).view(C, 1, 1)
    if full is not None:
        q_out, lp_out, w_out, util_out = full
        rows = (cls + base).view(-1)
        qg = torch.index_select(q.view(C * P, TH * N), 0, rows,
                                out=arena(C * AH * AR, TH * N)).view(C, AH, AR, TH, N)
        lp = torch.mul(qg, beta) if beta != 1.0 else qg.clone()
        lp.sub_(zh.log().unsqueeze(1))
        lp_out.index_copy_(0, idx, lp)
        q_out.index_copy_(0, idx, qg.add_(h.unsqueeze(1)))
        w_out.index_copy_(0, idx, w1)
        util_out.index_copy_(0, idx, util)
        return
    action_r, act_on, util_out, log_pi_at, chosen = at
    if action_r is None:  # the robot's own action at belief act_on (Eq. 4)
        a_c = first_argmax(util[:, :, act_on])
    else:
        a_c = action_r.index_select(0, idx)
    rows = (cls.gather(2, a_c.view(C, 1, 1).expand(C, AH, 1)) + base).view(-1)  # [C·AH]
    lp = torch.index_select(q.view(C * P, TH * N), 0, rows, out=arena(C * AH, TH * N))
    if beta != 1.0:
        lp.mul_(beta)
    z_rows = torch.arange(C, device=s.device) * AR + a_c
    log_z = zs.view(C * AR, 2 * TH * N)[:, :TH * N].index_select(0, z_rows).log_()
    lp = lp.view(C, AH, TH * N).sub_(log_z.unsqueeze(1))
    log_pi_at.index_copy_(0, idx, lp.view(C, AH, TH, N))
    util_out.index_copy_(0, idx, util)
    chosen.index_copy_(0, idx, a_c)
