"""The human's belief-of-belief tracker b_H(b_R) on Pyro's SMC (Eqs. 8–15).

The human does not see the robot's belief b_R⁽ᵗ⁾ ∈ Δ_Θ; she treats it as the latent
state of a state-space model and filters it from the robot's actions:

    b_R⁽⁰⁾        ~ Dirichlet(α₀)                            (Algorithm 1, line 2)
    b̃_R⁽ᵗ⁾        = update(b_R⁽ᵗ⁻¹⁾, s⁽ᵗ⁻¹⁾, a_R⁽ᵗ⁻¹⁾, a_H⁽ᵗ⁻¹⁾)          (Eq. 10, robot's Eq. 6)
    b_R⁽ᵗ⁾        ~ Dirichlet(κ · b̃_R⁽ᵗ⁾ + ε)     (optional jitter; κ = None: b_R⁽ᵗ⁾ = b̃_R⁽ᵗ⁾)
    a_R⁽ᵗ⁾ | b_R⁽ᵗ⁾ ~ Categorical(softmax(λ_R · util(s⁽ᵗ⁾, b_R⁽ᵗ⁾)))              (Eq. 11)

Rejuvenation. Without jitter b_R⁽ᵗ⁾ = F_t(b_R⁽⁰⁾) is a deterministic function of the
static b_R⁽⁰⁾ given the shared history (s, a_R, a_H), and the filtering posterior is
p(b_R⁽⁰⁾ | a_R⁽⁰:ᵗ⁾) ∝ p(b_R⁽⁰⁾) Π_τ π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, F_τ(b_R⁽⁰⁾)). The jitter (the
paper's literal reading) is an uncorrected random walk on top of it. The alternative,
:class:`ResampleMove` (Gilks & Berzuini 2001; Chopin 2002), is a Metropolis–Hastings
move on b_R⁽⁰⁾ run by the filter after resampling, with the whole history replayed: it
leaves this posterior invariant, and its moves are spaced geometrically so that their
replays cost a bounded number of filter steps per step (see its docstring).

:class:`TrackerModel` / :class:`TrackerGuide` are the Pyro model/guide pair with
``init(state, ...)`` and ``step(state, ...)``; :class:`BatchedSMCFilter` is a subclass
of :class:`pyro.infer.SMCFilter` that runs one independent filter per episode of a batch
(log-weights ``[particle, batch]``), resamples systematically (Eqs. 12–13) from explicit
per-episode generators, and records ESS and the log-evidence increments.
:class:`BeliefTracker` wraps both for the interaction loop; its estimate is the weighted
particle mean (Eq. 14) and the particle set stays available (Eq. 9).

Layout: Pyro puts the particle plate left of the batch plate, so SMC state tensors are
``[particle, batch, ...]``; the public properties of :class:`BeliefTracker` return
``[batch, particle, ...]``.

Predict-then-weigh: Pyro's ``SMCFilter.step`` runs the transition (Eq. 10) and the
weighting (Eq. 11) of one time step together, so the prediction from step t−1's
(s, a_R, a_H) happens at the start of step t's ``step`` call. This is the same filter
as Algorithm 1's "weigh, resample, …, predict" order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pyro
import pyro.distributions as dist
import torch
from pyro.infer import SMCFilter
from pyro.infer.smcfilter import SMCState
from pyro.poutine.util import prune_subsample_sites

from ._numerics import episode_uniforms, flush_denormal
from .errors import TrackerFailed
from .planning import ActionPlan
from .robot import BayesianRobot

__all__ = [
    "BatchedSMCFilter",
    "BeliefTracker",
    "HUMAN_GUESSES",
    "ResampleMove",
    "TrackerGuide",
    "TrackerModel",
    "alr",
    "alr_inv",
    "systematic_resample",
]

#: how the human's initial estimate b_H⁽⁰⁾ (the centre of the tracker's prior) is set:
#: "given" (passed to reset) or "random" (drawn from a flat Dirichlet per episode)
HUMAN_GUESSES = ("given", "random")


# --------------------------------------------------------------------- sampling
_BELOW_ONE = {  # the largest float below 1, per dtype
    dt: float(torch.tensor(1.0, dtype=dt).nextafter(torch.tensor(0.0, dtype=dt)))
    for dt in (torch.float16, torch.bfloat16, torch.float32, torch.float64)
}

def systematic_resample(probs: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
    """Systematic resampling (Eqs. 12–13).

    C_i = Σ_{k ≤ i} w_k; u_i = (u + i − 1)/N with u ~ U[0, 1); particle k is copied for
    every u_i with C_{k−1} ≤ u_i < C_k. Indices are clamped to N − 1, which guards
    against cumulative sums that round to slightly below 1.

    Args:
        probs: normalised weights ``[*batch, particle]``.
        uniform: ``[*batch]`` draws from U[0, 1).
    Returns:
        ``[*batch, particle]`` long ancestor indices.
    """
    n = probs.shape[-1]
    cdf = probs.cumsum(-1)
    cdf = cdf / cdf[..., -1:]  # exact 1 at the end, up to round-off
    pos = (uniform.unsqueeze(-1) + torch.arange(n, dtype=probs.dtype, device=probs.device)) / n
    # keep every position below 1: (u + N − 1)/N can round up to 1.0, which would select
    # a trailing particle of weight zero (its cumulative sum is exactly 1)
    pos = pos.clamp_(max=_BELOW_ONE[probs.dtype])
    idx = torch.searchsorted(cdf.contiguous(), pos.contiguous(), right=True)
    return idx.clamp_(max=n - 1)



class _SeededDirichlet(dist.Dirichlet):
    """Dirichlet whose draws come from per-episode generators (batch dim = -1 of batch_shape).

    Keeps episodes reproducible and independent of each other and of the global RNG.
    """

    def __init__(self, concentration, generators, validate_args=None):
        super().__init__(concentration, validate_args=validate_args)
        self._generators = generators

    def expand(self, batch_shape, _instance=None):
        conc = self.concentration.expand(torch.Size(batch_shape) + self.event_shape)
        return _SeededDirichlet(conc, self._generators, validate_args=False)

    def rsample(self, sample_shape=torch.Size()):
        conc = self.concentration.expand(self._extended_shape(sample_shape))
        # drawn where the generators are (the CPU) and moved: the same draws on any device
        cols = [
            torch._sample_dirichlet(conc[..., e, :].to(g.device).contiguous(), generator=g)
            for e, g in enumerate(self._generators)
        ]
        x = cols[0].unsqueeze(-2) if len(cols) == 1 else torch.stack(cols, dim=-2)
        x = x.to(conc.device)
        # components that underflow to 0 are lifted to the smallest normal float, so every
        # particle keeps full support (this moves the sum by < Θ · tiny)
        return x.clamp_min_(torch.finfo(x.dtype).tiny)

    def sample(self, sample_shape=torch.Size()):
        with torch.no_grad():
            return self.rsample(sample_shape)


class _SeededAtoms(dist.TorchDistribution):
    """Uniform-or-weighted choice among finitely many beliefs (atoms), per episode.

    ``atoms [atom, theta]``, ``probs [atom]``; batch shape ``[*, batch]``, event ``[theta]``.
    Used for exact cross-checks: with atoms and no jitter the human's posterior over the
    robot's belief is a finite mixture that can be enumerated.
    """

    arg_constraints = {}
    support = dist.constraints.simplex
    has_rsample = False

    def __init__(self, atoms, probs, batch_shape, generators, validate_args=None):
        self.atoms, self.probs, self._generators = atoms, probs, generators
        super().__init__(torch.Size(batch_shape), atoms.shape[-1:], validate_args=False)

    def expand(self, batch_shape, _instance=None):
        return _SeededAtoms(self.atoms, self.probs, batch_shape, self._generators)

    def sample(self, sample_shape=torch.Size()):
        shape = self._extended_shape(sample_shape)[:-1]  # [..., batch]
        n = int(math.prod(shape[:-1]))
        cols = [
            torch.multinomial(self.probs.to(g.device), n, replacement=True, generator=g)
            for g in self._generators
        ]
        idx = torch.stack(cols, -1).reshape(shape).to(self.atoms.device)
        return self.atoms[idx]

    def log_prob(self, value):
        d = (value.unsqueeze(-2) - self.atoms).abs().sum(-1)  # [..., atom]
        return self.probs.log()[d.argmin(-1)]


# ------------------------------------------------------------- resample-move
def alr(b: torch.Tensor) -> torch.Tensor:
    """Additive log-ratio coordinates y_j = log b_j − log b_Θ, ``[..., theta]`` →
    ``[..., theta − 1]`` (components are floored at the smallest normal float)."""
    lb = b.clamp_min(torch.finfo(b.dtype).tiny).log()
    return lb[..., :-1] - lb[..., -1:]


def alr_inv(y: torch.Tensor) -> torch.Tensor:
    """The point of the simplex with log-ratios ``y [..., theta − 1]``: softmax([y, 0]),
    floored at the smallest normal float (every component stays > 0)."""
    b = torch.softmax(torch.cat([y, torch.zeros_like(y[..., :1])], -1), -1)
    return b.clamp_min(torch.finfo(b.dtype).tiny)


def cloud_cholesky(y: torch.Tensor, log_w: torch.Tensor, floor: float) -> torch.Tensor:
    """Cholesky factor of the weighted covariance of a particle cloud (the random walk's
    shape): Σ = Σ_i w_i (y_i − ȳ)(y_i − ȳ)ᵀ + floor · I, ȳ = Σ_i w_i y_i.

    Args:
        y: ``[particle, batch, d]``; log_w: normalised log-weights ``[particle, batch]``.
        floor: added to the diagonal of the covariance (keeps a degenerate cloud regular).
    Returns:
        ``chol [batch, d, d]``, lower triangular with L Lᵀ = Σ.
    """
    w = log_w.exp().unsqueeze(-1)  # [N, E, 1]
    dev = y - (w * y).sum(0)
    cov = torch.einsum("nei,nej->eij", w * dev, dev)
    cov = cov + floor * torch.eye(y.shape[-1], dtype=y.dtype, device=y.device)
    return torch.linalg.cholesky(cov)


def dirichlet_alr_log_density(b: torch.Tensor, concentration: torch.Tensor) -> torch.Tensor:
    """log density of alr(b) when b ~ Dirichlet(α), up to a constant: Σ_θ α_θ log b_θ
    (the Dirichlet's Σ (α_θ − 1) log b_θ plus the Jacobian log Π_θ b_θ of alr⁻¹).

    ``b [particle, batch, theta]``, ``concentration [batch, theta]`` → ``[particle, batch]``."""
    return (concentration * b.clamp_min(torch.finfo(b.dtype).tiny).log()).sum(-1)


def _normals(generators, n: int, d: int, dtype) -> torch.Tensor:
    """``[particle, batch, d]`` standard normal draws, one generator per episode (on the
    generators' device)."""
    return torch.stack([torch.randn((n, d), generator=g, dtype=dtype, device=g.device)
                        for g in generators], 1)


def _log_uniforms(generators, n: int, dtype) -> torch.Tensor:
    """``[particle, batch]`` log U(0, 1] draws, one generator per episode (on the
    generators' device)."""
    u = episode_uniforms(generators, dtype, (n,)).T
    return torch.log1p(-u)  # U[0, 1) → log of a U(0, 1] draw: finite


class ResampleMove:
    """The resample-move rejuvenation of the tracker (Gilks & Berzuini 2001; Chopin 2002).

    Applies when the tracker has no jitter (κ = None): then b_R⁽ᵗ⁾ = F_t(b_R⁽⁰⁾) is a
    deterministic function of the robot's initial belief z = b_R⁽⁰⁾ given the shared
    history (s, a_R, a_H), and the filtering posterior of z after weighing on a_R⁽ᵗ⁾ is

        π_t(z) ∝ p_0(z) · Π_{τ=0}^{t} π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, F_τ(z))                     (Eq. 11)

    with p_0 the tracker's prior. After the weighing (and resampling) of a move step t,
    each particle makes ``steps`` Metropolis–Hastings moves on z: a Gaussian random walk
    y' = y + s L ε in additive log-ratio coordinates y = alr(z), with L Lᵀ the weighted
    covariance of the episode's cloud of y (the same for all its particles, so the
    proposal is symmetric) and s = ``scale`` · 2.38 / √(Θ − 1); the robot's updates
    (Eq. 6) are replayed from z' over the whole history 0 … t, and z' is accepted with
    probability min(1, π_t(z') / π_t(z)). In y a Dirichlet(α) prior has density
    ∝ Π_θ z_θ^{α_θ} (the Jacobian Π_θ z_θ of alr⁻¹ included). The particle's own
    log-likelihood since step 0 is carried along (state ``log_lik``), so only the
    proposals are replayed. An atom prior (exact checks) is its own independence proposal.
    Every move leaves π_t invariant: nothing in it is approximate.

    Schedule and cost. Moves follow the weighing of the steps t with t + 1 in

        m_0 = every,   m_{k+1} = m_k + max(every, ⌈(growth − 1) · m_k⌉),

    and a move after step t replays t + 1 steps (``steps`` times). Since m_{k+1} ≥
    growth · m_k, the replays of the moves up to step T add up to at most
    steps · T · growth / (growth − 1) particle-set evaluations: a bounded number per step
    (≤ 1.5 · steps at the default growth 3: moves after steps 10, 30, 90, 270, …), whatever
    T. The spacing grows like the posterior's concentration: for a static quantity with n
    observations the posterior's width shrinks like n^{-1/2}, so after a move at m_k the
    resampled cloud keeps a fixed share of distinct particles until about growth · m_k.
    ``growth = 1`` moves every ``every`` steps (a cost that grows with t).

    Args:
        every: the first move follows step ``every − 1``; the least spacing of moves.
        growth: how the spacing grows (≥ 1; > 1 bounds the cost per step).
        steps: Metropolis–Hastings iterations per move.
        scale: multiplies the random walk's standard step 2.38 / √(Θ − 1).
        floor: added to the diagonal of the clouds' covariances (in y units²).
    """

    def __init__(self, *, every: int = 10, growth: float = 3.0, steps: int = 1,
                 scale: float = 1.0, floor: float = 1e-4):
        for name, v in (("every", every), ("steps", steps)):
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"ResampleMove {name} must be an integer ≥ 1, got {v!r}")
        if not (isinstance(growth, (int, float)) and not isinstance(growth, bool)
                and math.isfinite(growth) and growth >= 1):
            raise ValueError(f"ResampleMove growth must be a finite number ≥ 1, got {growth!r}")
        for name, v in (("scale", scale), ("floor", floor)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ResampleMove {name} must be a finite number > 0, got {v!r}")
        self.every, self.growth, self.steps = every, float(growth), steps
        self.scale, self.floor = float(scale), float(floor)

    def __repr__(self) -> str:
        return (f"ResampleMove(every={self.every}, growth={self.growth}, steps={self.steps}, "
                f"scale={self.scale}, floor={self.floor})")

    def next_move(self, m: int) -> int:
        """m_{k+1} from m_k (the number of steps weighed at a move)."""
        return m + max(self.every, math.ceil((self.growth - 1.0) * m - 1e-9))

    def is_move_step(self, t: int) -> bool:
        """Whether a move follows the weighing of step t (0-based): t + 1 ∈ {m_k}."""
        m = self.every
        while m < t + 1:
            m = self.next_move(m)
        return m == t + 1

    def move_steps(self, horizon: int) -> list[int]:
        """The steps t < ``horizon`` after which a move runs."""
        out, m = [], self.every
        while m <= horizon:
            out.append(m - 1)
            m = self.next_move(m)
        return out

    def replayed_steps(self, horizon: int) -> int:
        """Σ over the moves of a run of ``horizon`` steps of the steps each replays
        (times ``steps``): the move's cost in particle-set evaluations."""
        return self.steps * sum(t + 1 for t in self.move_steps(horizon))


# ------------------------------------------------------------------ model/guide
class TrackerModel:
    """Pyro model of the robot's belief as seen by the human (Eqs. 10–11).

    Args:
        robot: the human's model of the robot (its planner, β_R, update rule, λ_R).
        kappa: jitter concentration κ of Dirichlet(κ·b̃ + ε); ``None`` disables jitter.
        jitter_floor: ε of the jitter Dirichlet.

    Hooks for subclasses (the differentiable tracker): :attr:`dirichlet_cls`, the seeded
    Dirichlet the jitter draws from, and :attr:`beta_r`, the β_R its robot plans with
    (``None``: the robot's own).
    """

    dirichlet_cls = _SeededDirichlet
    beta_r = None

    def __init__(self, robot: BayesianRobot, *, kappa: float | None = 200.0,
                 jitter_floor: float = 1e-3):
        if kappa is not None and not (math.isfinite(kappa) and kappa > 0):
            raise ValueError(f"kappa must be > 0 or None, got {kappa!r}")
        if not jitter_floor > 0:
            raise ValueError(f"jitter_floor must be > 0, got {jitter_floor!r}")
        self.robot = robot
        self.kappa = kappa
        self.jitter_floor = jitter_floor

    def prior(self, ctx: dict):
        return ctx["prior"]

    def transition(self, state, prev):
        """The robot's own update (Eq. 10) of each particle given a_H⁽ᵗ⁻¹⁾ ``prev [batch]``,
        ``[particle, batch, theta]``."""
        b = state["b_R"]
        a_h = prev  # [batch]
        ll = state["human_log_lik"]  # [particle, batch, AH, Θ] at (s⁽ᵗ⁻¹⁾, a_R⁽ᵗ⁻¹⁾)
        if ll.dim() == 4 and a_h.shape == ll.shape[1:2]:
            # rows (e, a_H⁽ᵉ⁾) of ll viewed as [particle, batch · AH, Θ]: contiguous copies
            n, e, ah, th = ll.shape
            rows = torch.arange(e, device=a_h.device) * ah + a_h
            ll_a = ll.reshape(n, e * ah, th).index_select(1, rows)
        else:
            idx = a_h.expand(ll.shape[:-2])[..., None, None].expand(*ll.shape[:-2], 1,
                                                                    ll.shape[-1])
            ll_a = ll.gather(-2, idx).squeeze(-2)
        return self.robot.update_from_log_lik(b, ll_a)

    def jitter_dist(self, state, prev_a_h, ctx):
        """Dirichlet(κ · update(b) + ε) around the predicted particles (Eq. 10 + jitter).

        The guide builds it first (it proposes from the model's own transition); the
        model reuses that object within the same step instead of recomputing it.
        """
        cached = ctx.get("_jitter")
        if cached is not None and cached[0] is state["b_R"]:
            return cached[1]
        b_pred = self.transition(state, prev_a_h)  # Eq. 10
        d = self.dirichlet_cls(self.kappa * b_pred + self.jitter_floor, ctx["generators"],
                               validate_args=False)
        ctx["_jitter"] = (state["b_R"], d)
        return d

    def init(self, state, ctx: dict):
        """b_R⁽⁰⁾ ~ prior (line 2 of Algorithm 1)."""
        with pyro.plate("batch", ctx["batch_size"], dim=-1):
            state["b_R"] = pyro.sample("b_R", self.prior(ctx))

    def step(self, state, ctx: dict, s, a_r, prev_a_h=None):
        """One filtering step: predict from step t−1 (Eq. 10), then weigh on a_R⁽ᵗ⁾ (Eq. 11).

        Args:
            ctx: per-run context (batch size, generators, prior).
            s: s⁽ᵗ⁾, ``[batch]``.
            a_r: a_R⁽ᵗ⁾, ``[batch]``.
            prev_a_h: a_H⁽ᵗ⁻¹⁾ ``[batch]`` (``None`` at t = 0: no prediction).
        """
        with pyro.plate("batch", ctx["batch_size"], dim=-1):
            b = self.predict(state, ctx, prev_a_h, lambda d: pyro.sample("b_R", d))
            obs, ll = self.observation(s, b, a_r)
            pyro.sample("a_R", obs, obs=a_r)  # Eq. 11
            state["b_R"] = b
            state["human_log_lik"] = ll

    def predict(self, state, ctx: dict, prev_a_h, draw):
        """b_R⁽ᵗ⁾ from b_R⁽ᵗ⁻¹⁾ (Eq. 10): the robot's update, then the jitter drawn by
        ``draw(distribution)``; unchanged at t = 0 (``prev_a_h is None``)."""
        if prev_a_h is None:
            return state["b_R"]
        if self.kappa is None:
            return self.transition(state, prev_a_h)
        b = draw(self.jitter_dist(state, prev_a_h, ctx))
        ctx.pop("_jitter", None)
        return b

    def observation(self, s, b, a_r, plan=None):
        """The soft robot's law of a_R⁽ᵗ⁾ at every particle (Eq. 11), and the cached
        log π(a_H | s⁽ᵗ⁾, b_i, a_R⁽ᵗ⁾, θ) for the next prediction.

        Args:
            s: ``[batch]``; b: particles ``[particle, batch, theta]``; a_r: ``[batch]``.
            plan: the robot's :class:`BeliefQ`, or its
                :class:`~pfhdp_torch.planning.ActionPlan` at a_r, at (s, b) with batch
                ``[batch, particle]`` when already computed.
        Returns:
            ``(Categorical with batch shape [particle, batch], [particle, batch, AH, theta])``.
        """
        if isinstance(plan, ActionPlan) and not torch.equal(plan.action_r, a_r):
            plan = None  # planned at other robot actions: plan again
        if plan is None:
            # all particles of an episode share s⁽ᵗ⁾: grouped evaluation [batch, particle, ...]
            # at a_R⁽ᵗ⁾ only (what the weight and the next prediction need)
            plan = self.robot.plan_at_action(s, b.transpose(0, 1), a_r, beta_r=self.beta_r)
        # softmax(λ_R · util): Categorical normalises the logits itself
        logits = (self.robot.soft_rationality * plan.util).transpose(0, 1)  # [particle, batch, AR]
        ll = self.robot.human_log_lik(plan, a_r[:, None])  # [batch, particle, AH, Θ]
        # contiguous [particle, batch, AH, Θ]: the next prediction and the resampling gather
        # from it
        return (dist.Categorical(logits=logits, validate_args=False),
                ll.transpose(0, 1).contiguous())

    def replay(self, b0: torch.Tensor, states: torch.Tensor, actions_r: torch.Tensor,
               actions_h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Replay the deterministic model (no jitter) from beliefs ``b0`` at an anchor step a
        over the recorded steps a … t (the move of :class:`ResampleMove`):

            b⁽ᵃ⁾ = b0,  log L = Σ_{τ=a}^{t} log π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, b⁽ᵗ⁾)           (Eq. 11)
            b⁽ᵗ⁺¹⁾ = update(b⁽ᵗ⁾, s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾)                 (Eq. 10, τ < t)

        The same :meth:`observation` and update as the filter's steps, so a replay of a
        particle's own anchor belief gives its path and log-likelihood.

        Args:
            b0: ``[particle, batch, theta]``.
            states, actions_r: s⁽ᵃ:ᵗ⁾, a_R⁽ᵃ:ᵗ⁾, ``[batch, time]``; actions_h: a_H⁽ᵃ:ᵗ⁻¹⁾,
                ``[batch, time − 1]``.
        Returns:
            ``(b⁽ᵗ⁾ [particle, batch, theta], log π(a_H | s⁽ᵗ⁾, b⁽ᵗ⁾, a_R⁽ᵗ⁾, θ)
            [particle, batch, AH, theta], log L [particle, batch])``.
        """
        b, log_lik = b0, torch.zeros(b0.shape[:-1], dtype=b0.dtype, device=b0.device)
        steps = states.shape[1]
        for tau in range(steps):
            obs, ll = self.observation(states[:, tau], b, actions_r[:, tau])
            log_lik = log_lik + obs.log_prob(actions_r[:, tau])
            if tau < steps - 1:
                b = self.transition({"b_R": b, "human_log_lik": ll}, actions_h[:, tau])
        return b, ll, log_lik

    # The same model without Pyro's tracing: identical draws and weights, used by the
    # "fused" backend of BeliefTracker (tests check it matches the SMCFilter run exactly).
    def init_fused(self, state, ctx: dict) -> None:
        prior = self.prior(ctx)
        state["b_R"] = prior.expand((state._num_particles, ctx["batch_size"]))()

    def step_fused(self, state, ctx: dict, s, a_r, prev_a_h=None, predicted=None) -> torch.Tensor:
        """:meth:`step` as plain tensor code; returns log p(a_R⁽ᵗ⁾ | b_i), ``[particle, batch]``.

        ``predicted = (particles, plan)`` supplies a prediction already made (and planned)
        for this step by :meth:`BeliefTracker.predict_with`.
        """
        if predicted is None:
            b, plan = self.predict(state, ctx, prev_a_h, lambda d: d()), None
        else:
            b, plan = predicted
        obs, ll = self.observation(s, b, a_r, plan)
        state["b_R"] = b
        state["human_log_lik"] = ll
        return obs.log_prob(a_r)


class TrackerGuide:
    """Bootstrap proposal: the guide samples the model's own prior and transition, so the
    incremental weight is the observation likelihood π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, b_R⁽ᵗ⁾) (Eq. 11)."""

    def __init__(self, model: TrackerModel):
        self.model = model

    def init(self, state, ctx: dict):
        with pyro.plate("batch", ctx["batch_size"], dim=-1):
            pyro.sample("b_R", self.model.prior(ctx))

    def step(self, state, ctx: dict, s, a_r, prev_a_h=None):
        if prev_a_h is None or self.model.kappa is None:
            return
        with pyro.plate("batch", ctx["batch_size"], dim=-1):
            pyro.sample("b_R", self.model.jitter_dist(state, prev_a_h, ctx))


# ----------------------------------------------------------------------- filter
class BatchedSMCFilter(SMCFilter):
    """:class:`pyro.infer.SMCFilter` with one independent filter per batch element.

    Differences from the stock filter: log-weights are ``[particle, batch]``; the ESS test
    and systematic resampling run per batch element with uniforms from explicit
    generators; each step records the ESS before resampling (:attr:`last_ess`,
    ``[batch]``) and the log-evidence increment log Σ_i w̄_i p(y|x_i) (:attr:`log_evidence`);
    with ``move`` a :class:`ResampleMove` step follows the resampling of the steps of its
    schedule (the model must have no jitter). The move needs the shared
    history: :meth:`record_step` and :meth:`record_human_action` feed it.

    Args:
        model, guide: objects with ``init(state, ...)`` / ``step(state, ...)``.
        num_particles: N_b.
        batch_size: number of independent episodes.
        generators: one ``torch.Generator`` per batch element (resampling draws).
        ess_threshold: resample when ESS < threshold · N_b (1.0: every step, as the paper).
        move: the resample-move rejuvenation (``None``: none).

    Hooks for subclasses: :meth:`_ancestors` and :meth:`_resampled_log_weights` (how
    ancestors are drawn and what weight a copy gets) and :attr:`_grad_resampling` (whether
    resampling runs in the autograd graph).
    """

    _grad_resampling = False

    def __init__(self, model, guide, num_particles: int, batch_size: int, *,
                 generators: Sequence[torch.Generator], ess_threshold: float = 1.0,
                 dtype: torch.dtype = torch.float32, move: ResampleMove | None = None,
                 device: torch.device | str | None = None):
        if not (isinstance(num_particles, int) and num_particles >= 1):
            raise ValueError(f"num_particles must be an integer ≥ 1, got {num_particles!r}")
        if not (0 < ess_threshold <= 1):
            raise ValueError(f"ess_threshold must lie in (0, 1], got {ess_threshold!r}")
        if len(generators) != batch_size:
            raise ValueError(
                f"need one generator per batch element: {batch_size} expected, "
                f"{len(generators)} given"
            )
        if move is not None and getattr(model, "kappa", None) is not None:
            raise ValueError("a ResampleMove needs a model without jitter (kappa=None)")
        super().__init__(model, guide, num_particles, max_plate_nesting=1,
                         ess_threshold=ess_threshold)
        self.batch_size = batch_size
        self.generators = list(generators)
        self.dtype = dtype
        self.move = move
        self.state = SMCState(num_particles)
        # normalised log-weights: logsumexp over particles is 0 (uniform to start)
        if device is None:  # the device of the model's game (the CPU without one)
            robot = getattr(model, "robot", None)
            device = robot.game.device if robot is not None else "cpu"
        self.device = dev = torch.device(device)
        self.state._log_weights = torch.full((num_particles, batch_size),
                                             -math.log(num_particles), dtype=dtype, device=dev)
        self.log_evidence = torch.zeros(batch_size, dtype=dtype, device=dev)
        self.last_ess = torch.full((batch_size,), float(num_particles), dtype=dtype, device=dev)
        #: acceptance rate of the last move per episode (NaN before the first move)
        self.last_accept = torch.full((batch_size,), float("nan"), dtype=dtype, device=dev)
        #: number of weighed observations so far (the next step's index t)
        self.num_steps = 0
        self._initialised = False
        self._ctx = None
        # the shared history (s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾), each a list of [batch] tensors
        self._hist_s: list[torch.Tensor] = []
        self._hist_ar: list[torch.Tensor] = []
        self._hist_ah: list[torch.Tensor] = []

    # ------------------------------------------------------------ history
    def record_step(self, state: torch.Tensor, action_r: torch.Tensor) -> None:
        """Remember s⁽ᵗ⁾, a_R⁽ᵗ⁾ ``[batch]`` of the step about to be weighed (moves only)."""
        if self.move is not None:
            self._hist_s.append(torch.as_tensor(state, dtype=torch.long).reshape(-1)
                                .expand(self.batch_size))
            self._hist_ar.append(torch.as_tensor(action_r, dtype=torch.long).reshape(-1)
                                 .expand(self.batch_size))

    def record_human_action(self, action_h: torch.Tensor) -> None:
        """Remember a_H⁽ᵗ⁾ ``[batch]`` (moves only)."""
        if self.move is not None:
            self._hist_ah.append(torch.as_tensor(action_h, dtype=torch.long).reshape(-1)
                                 .expand(self.batch_size))

    # ------------------------------------------------------------ weighing
    def init(self, ctx, *args, **kwargs):
        self._ctx = ctx
        super().init(ctx, *args, **kwargs)

    def step(self, ctx, *args, **kwargs):
        self._ctx = ctx
        super().step(ctx, *args, **kwargs)

    @torch.no_grad()
    def _update_weights(self, model_trace, guide_trace):
        # w_t ← w_{t−1} · p(y_t | z_t) · p(z_t | z_{t−1}) / q(z_t), per batch element
        self._weigh(self._log_increment(model_trace, guide_trace))

    def _log_increment(self, model_trace, guide_trace) -> torch.Tensor:
        """log p(y_t | z_t) + log p(z_t | z_{t−1}) − log q(z_t), ``[particle, batch]``."""
        n, e = self.num_particles, self.batch_size
        model_trace = prune_subsample_sites(model_trace)
        guide_trace = prune_subsample_sites(guide_trace)
        inc = torch.zeros_like(self.state._log_weights)
        for name, g_site in guide_trace.nodes.items():
            if g_site["type"] != "sample":
                continue
            m_site = model_trace.nodes[name]
            # the bootstrap guide proposes from the model: log p − log q is exactly 0
            if m_site["fn"] is g_site["fn"] or _same_dist(m_site["fn"], g_site["fn"]):
                continue
            log_p = m_site["fn"].log_prob(m_site["value"]).reshape(n, e, -1).sum(-1)
            log_q = g_site["fn"].log_prob(g_site["value"]).reshape(n, e, -1).sum(-1)
            inc = inc + log_p - log_q
        for site in model_trace.nodes.values():
            if site["type"] == "sample" and site["is_observed"]:
                inc = inc + site["fn"].log_prob(site["value"]).reshape(n, e, -1).sum(-1)
        return inc

    def _weigh(self, inc: torch.Tensor) -> None:
        """The weighing of one step (or of the prior draw, the first call): the move's
        bookkeeping, then :meth:`_accumulate`."""
        if self.move is not None:
            self._track_anchor(inc)
        if self._initialised:
            self.num_steps += 1
        self._initialised = True
        self._accumulate(inc)

    @torch.no_grad()
    def _track_anchor(self, inc: torch.Tensor) -> None:
        """Per particle: its initial belief z = b_R⁽⁰⁾ (``b_anchor``) and the log-likelihood
        log Π_τ π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, F_τ(z)) of the robot's actions so far (``log_lik``),
        ``[particle, batch(, theta)]``; resampling copies both with the particle."""
        st = self.state
        if not self._initialised:  # the prior draw
            dict.__setitem__(st, "b_anchor", st["b_R"])
            dict.__setitem__(st, "log_lik", torch.zeros_like(st._log_weights))
        else:
            dict.__setitem__(st, "log_lik", st["log_lik"] + inc)

    @torch.no_grad()
    def _accumulate(self, inc: torch.Tensor) -> None:
        """log w ← log w + inc (``[particle, batch]``); log Ẑ += log Σ_i w̄_i exp(inc_i)."""
        # log-weights are kept normalised (logsumexp over particles = 0), so the evidence
        # increment log Σ_i w̄_i p(y | x_i) is the logsumexp of the updated weights
        lw = self.state._log_weights + inc
        after = _check_alive(torch.logsumexp(lw, 0))
        self.log_evidence = self.log_evidence + after
        self.state._log_weights = lw - after

    def init_fused(self, ctx, *args, **kwargs):
        """:meth:`init` running the model's tensor code directly (no Pyro tracing)."""
        self._ctx = ctx
        self.model.init_fused(self.state, ctx, *args, **kwargs)
        self._weigh(torch.zeros_like(self.state._log_weights))
        self._maybe_importance_resample()

    def step_fused(self, ctx, *args, **kwargs):
        """:meth:`step` running the model's tensor code directly (no Pyro tracing); the
        bootstrap guide proposes from the model, so the increment is the observation term."""
        self._ctx = ctx
        self._weigh(self.model.step_fused(self.state, ctx, *args, **kwargs))
        self._maybe_importance_resample()

    # ---------------------------------------------------------- resampling
    def _maybe_importance_resample(self):
        if not self.state:
            return
        if self._grad_resampling:
            self._resample()
        else:
            with torch.no_grad():
                self._resample()
        if (self.move is not None and self.num_steps > 0
                and self.move.is_move_step(self.num_steps - 1)):
            self._move()

    def _resample(self) -> None:
        """Systematic resampling (Eqs. 12–13) of the episodes whose ESS is below the
        threshold; records :attr:`last_ess`."""
        lw = self.state._log_weights
        probs = lw.detach().exp()  # normalised weights [particle, batch]
        ess = 1.0 / (probs * probs).sum(0)
        self.last_ess = ess
        need = ess < self.ess_threshold * self.num_particles * (1 - 1e-6)
        # draw for every episode, resampled or not, so an episode's random stream does not
        # depend on the other episodes of the batch
        u = episode_uniforms(self.generators, probs.dtype, device=probs.device)
        if not bool(need.any()):
            return
        idx = self._ancestors(lw, probs, u)  # [particle, batch]
        ident = torch.arange(self.num_particles, device=idx.device).unsqueeze(-1).expand_as(idx)
        idx = torch.where(need, idx, ident)
        # ancestor i of episode e is row i · batch + e of each state tensor viewed as
        # [particle · batch, ...]: one contiguous copy per row
        n, e = idx.shape
        rows = (idx * e + torch.arange(e, device=idx.device)).reshape(-1)
        for key, value in list(self.state.items()):
            picked = value.reshape(n * e, *value.shape[2:]).index_select(0, rows)
            dict.__setitem__(self.state, key, picked.view(value.shape))
        self.state._log_weights = torch.where(need, self._resampled_log_weights(lw, idx), lw)

    def _ancestors(self, log_weights, probs, uniform) -> torch.Tensor:
        """Ancestor indices ``[particle, batch]`` from normalised ``probs`` (systematic)."""
        return systematic_resample(probs.T, uniform).T

    def _resampled_log_weights(self, log_weights, idx) -> torch.Tensor:
        """Log-weights of the copies (uniform: log 1/N), ``[particle, batch]``."""
        return torch.full_like(log_weights, -math.log(self.num_particles))

    # ---------------------------------------------------------------- move
    @torch.no_grad()
    def _move(self) -> None:
        """The Metropolis–Hastings move of :class:`ResampleMove` for every particle of
        every episode at once (after the weighing and resampling of step t): proposals z'
        for z = b_R⁽⁰⁾, the whole history replayed from them, accepted with probability
        min(1, p_0(z') L_t(z') / (p_0(z) L_t(z))) (densities of y = alr(z))."""
        mv, st = self.move, self.state
        n, gens, dtype = self.num_particles, self.generators, self.dtype
        t = self.num_steps - 1
        if len(self._hist_s) != t + 1 or len(self._hist_ah) < t:
            raise RuntimeError("the move needs the history: record_step before every step "
                               "and record_human_action after it")
        z, log_lik = st["b_anchor"], st["log_lik"]
        d = z.shape[-1] - 1
        if d == 0:
            return
        states = torch.stack(self._hist_s[:t + 1], 1)  # [batch, time]
        actions_r = torch.stack(self._hist_ar[:t + 1], 1)
        actions_h = (torch.stack(self._hist_ah[:t], 1) if t > 0
                     else torch.zeros(self.batch_size, 0, dtype=torch.long, device=z.device))
        prior = self._ctx["prior"]
        atoms = isinstance(prior, _SeededAtoms)

        def prior_log_density(b):  # log p_0 of alr(b), up to a constant
            if atoms:  # the independence proposal is the prior: it cancels
                return torch.zeros(b.shape[:-1], dtype=dtype, device=b.device)
            return dirichlet_alr_log_density(b, prior.concentration)

        log_p = prior_log_density(z)
        accepted = torch.zeros_like(log_lik)
        step = mv.scale * 2.38 / math.sqrt(d)
        for _ in range(mv.steps):
            if atoms:  # independence proposal from the prior: ratio = likelihood ratio
                z_new = prior.expand((n, self.batch_size)).sample()
            else:  # random walk in alr coordinates, scaled by the cloud's covariance
                y = alr(z)
                chol = cloud_cholesky(y, st._log_weights, mv.floor)
                # drawn on the generators' device and moved: the same draws on any device
                eps = _normals(gens, n, d, dtype).to(z.device).unsqueeze(-1)  # [N, E, d, 1]
                z_new = alr_inv(y + step * (chol @ eps).squeeze(-1))
            log_p_new = prior_log_density(z_new)
            b_new, hl_new, ll_new = self.model.replay(z_new, states, actions_r, actions_h)
            log_ratio = log_p_new + ll_new - log_p - log_lik  # log π_t(z') − log π_t(z)
            acc = _log_uniforms(gens, n, dtype).to(z.device) < log_ratio  # [N, E]
            z = torch.where(acc[..., None], z_new, z)
            log_p = torch.where(acc, log_p_new, log_p)
            log_lik = torch.where(acc, ll_new, log_lik)
            dict.__setitem__(st, "b_R", torch.where(acc[..., None], b_new, st["b_R"]))
            dict.__setitem__(st, "human_log_lik",
                             torch.where(acc[..., None, None], hl_new, st["human_log_lik"]))
            accepted = accepted + acc.to(dtype)
        dict.__setitem__(st, "b_anchor", z)
        dict.__setitem__(st, "log_lik", log_lik)
        self.last_accept = accepted.mean(0) / mv.steps

    def get_empirical(self):
        raise NotImplementedError(
            "BatchedSMCFilter has one filter per batch element; use BeliefTracker.particles "
            "and BeliefTracker.weights"
        )


def _check_alive(log_total: torch.Tensor) -> torch.Tensor:
    """Raise :class:`TrackerFailed` where the log of the total weight, ``[batch]``, is not
    finite (every particle has zero weight); return it unchanged otherwise."""
    if not bool(torch.isfinite(log_total).all()):
        bad = int((~torch.isfinite(log_total)).nonzero()[0])
        raise TrackerFailed(
            f"every particle of batch element {bad} has zero weight: the observed "
            "robot action is impossible under the tracker's model"
        )
    return log_total


def _same_dist(a, b) -> bool:
    """True when two site distributions are the same law (bootstrap proposal)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dist.Dirichlet):
        return a.concentration is b.concentration or torch.equal(a.concentration, b.concentration)
    return False


# ---------------------------------------------------------------------- wrapper
class BeliefTracker:
    """The human's particle estimate b_H(b_R) of the robot's belief, for a batch of episodes.

    Args:
        robot: the human's model of the robot.
        num_particles: N_b.
        kappa: jitter concentration κ (``None``: no jitter).
        jitter_floor: ε of the jitter Dirichlet.
        prior_concentration: ``None`` for a flat Dirichlet prior; a float c for
            Dirichlet(c · b_H⁽⁰⁾ + ε) around the human's initial guess.
        ess_threshold: resample when ESS < threshold · N_b (1: every step, the paper's).
        move: a :class:`ResampleMove` rejuvenation (needs ``kappa=None``); ``None``: none.
        human_guess: ``"given"`` (the ``initial_guess`` of :meth:`reset`) or ``"random"``,
            the Fig. 4 setting (needs ``prior_concentration``): b_H⁽⁰⁾ ~ Dirichlet(1, …, 1)
            per episode. :func:`~pfhdp_torch.interaction.run_interaction` then draws it
            per seed from a generator of its own (as ``pfhdp reproduce``) and starts the
            robot uniform; :meth:`reset` without ``initial_guess`` draws it from the
            episodes' generators.
        backend: ``"pyro"`` runs :class:`TrackerModel`/:class:`TrackerGuide` through
            ``SMCFilter.step`` (Pyro traces and replays every site); ``"fused"`` (default)
            runs the same model code without the tracing. Both give identical particles,
            weights and estimates for the same generators; the fused path saves Pyro's
            per-site overhead (about half of an interaction step on ChefWorld 10 × 6).
    """

    def __init__(self, robot: BayesianRobot, *, num_particles: int = 100,
                 kappa: float | None = 200.0, jitter_floor: float = 1e-3,
                 prior_concentration: float | None = None, ess_threshold: float = 1.0,
                 move: ResampleMove | None = None, human_guess: str = "given",
                 backend: str = "fused"):
        if not (isinstance(num_particles, int) and num_particles >= 1):
            raise ValueError(f"num_particles must be an integer ≥ 1, got {num_particles!r}")
        if backend not in ("fused", "pyro"):
            raise ValueError(f"backend must be 'fused' or 'pyro', got {backend!r}")
        self.backend = backend
        if prior_concentration is not None and not prior_concentration > 0:
            raise ValueError(f"prior_concentration must be > 0, got {prior_concentration!r}")
        if move is not None and not isinstance(move, ResampleMove):
            raise ValueError(f"move must be a ResampleMove or None, got {move!r}")
        if move is not None and kappa is not None:
            raise ValueError("move (resample-move) and jitter (kappa) exclude each other: "
                             "set kappa=None with a ResampleMove")
        if human_guess not in HUMAN_GUESSES:
            raise ValueError(f"human_guess must be one of {HUMAN_GUESSES}, got {human_guess!r}")
        if human_guess == "random" and prior_concentration is None:
            raise ValueError("human_guess='random' needs prior_concentration (the tracker's "
                             "prior is Dirichlet(c · b_H⁽⁰⁾ + ε) around the guess)")
        self.move = move
        self.human_guess = human_guess
        self.initial_guess: torch.Tensor | None = None
        self.robot = robot
        self.num_particles = num_particles
        self.prior_concentration = prior_concentration
        self.ess_threshold = ess_threshold
        self.model = TrackerModel(robot, kappa=kappa, jitter_floor=jitter_floor)
        self.guide = TrackerGuide(self.model)
        self.filter: BatchedSMCFilter | None = None
        self._prev_a_h: torch.Tensor | None = None
        self._predicted = None

    def reset(self, generators: Sequence[torch.Generator], *,
              initial_guess: torch.Tensor | None = None,
              atoms: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        """Sample the particles b_R⁽⁰,ⁱ⁾ (Algorithm 1, line 2) for ``len(generators)`` episodes.

        Args:
            generators: one generator per episode.
            initial_guess: b_H⁽⁰⁾ ``[batch, theta]``, the centre of the Dirichlet prior
                when ``prior_concentration`` is set (drawn here with
                ``human_guess="random"``; kept in :attr:`initial_guess`).
            atoms: ``(atoms [atom, theta], probs [atom])``: a finite prior (exact checks).
        """
        game = self.robot.game
        E, TH, dtype = len(generators), game.num_thetas, game.dtype
        self.initial_guess = None
        if atoms is not None:
            a, p = (torch.as_tensor(x, device=game.device) for x in atoms)
            if a.dim() != 2 or a.shape[-1] != TH or p.shape != a.shape[:1]:
                raise ValueError(
                    f"atoms must be (atoms [atom, theta={TH}], probs [atom]), got shapes "
                    f"{tuple(a.shape)} and {tuple(p.shape)}"
                )
            prior = _SeededAtoms(a.to(dtype), p.to(dtype), (E,), generators)
        elif self.prior_concentration is None:
            prior = _SeededDirichlet(torch.ones(E, TH, dtype=dtype, device=game.device),
                                     generators)
        else:
            if self.human_guess == "random" and initial_guess is None:
                initial_guess = torch.stack(
                    [torch._sample_dirichlet(torch.ones(TH, dtype=dtype, device=g.device),
                                             generator=g) for g in generators])
            if initial_guess is None:
                raise ValueError("prior_concentration needs initial_guess [batch, theta]")
            guess = torch.as_tensor(initial_guess, dtype=dtype, device=game.device)
            if guess.shape[-1] != TH or guess.dim() > 2 or (guess.dim() == 2
                                                             and guess.shape[0] not in (1, E)):
                raise ValueError(
                    f"initial_guess must have shape [batch={E}, theta={TH}] or [theta], "
                    f"got {tuple(guess.shape)}"
                )
            guess = guess.expand(E, TH)
            self.initial_guess = guess
            conc = self.prior_concentration * guess + self.model.jitter_floor
            prior = _SeededDirichlet(conc, generators)
        self._ctx = {"batch_size": E, "generators": list(generators), "prior": prior}
        self.filter = self._new_filter(E, generators)
        if self.backend == "pyro":
            self.filter.init(self._ctx)
        else:
            self.filter.init_fused(self._ctx)
        self._prev_a_h = None
        self._predicted = None

    def _new_filter(self, batch_size: int, generators) -> BatchedSMCFilter:
        """The SMC filter run by :meth:`reset` (subclasses swap in their own)."""
        return BatchedSMCFilter(
            self.model, self.guide, self.num_particles, batch_size, generators=generators,
            ess_threshold=self.ess_threshold, dtype=self.robot.game.dtype, move=self.move,
            device=self.robot.game.device,
        )

    def _require(self):
        if self.filter is None:
            raise RuntimeError("call BeliefTracker.reset(generators) first")
        return self.filter

    def observe(self, state: torch.Tensor, action_r: torch.Tensor) -> torch.Tensor:
        """Predict from the previous step (Eq. 10), weigh on a_R⁽ᵗ⁾ (Eq. 11), resample
        (Eqs. 12–13); return the estimate b_H(b_R)⁽ᵗ⁾ (Eq. 14), ``[batch, theta]``.

        Args:
            state: s⁽ᵗ⁾ ``[batch]``.
            action_r: a_R⁽ᵗ⁾ ``[batch]``.
        """
        f = self._require()
        f.record_step(state, action_r)
        with flush_denormal():
            if self.backend == "pyro":
                f.step(self._ctx, state, action_r, self._prev_a_h)
            elif self._predicted is not None:
                s_pred, b, plan = self._predicted
                if s_pred is not state and not torch.equal(s_pred, state):
                    raise ValueError("observe() got another state than predict_with()")
                f.step_fused(self._ctx, state, action_r, predicted=(b, plan))
            else:
                f.step_fused(self._ctx, state, action_r, self._prev_a_h)
        self._prev_a_h = None
        self._predicted = None
        return self.estimate()

    def predict_with(self, state: torch.Tensor, belief_r: torch.Tensor,
                     robot: BayesianRobot) -> ActionPlan | None:
        """Predict the particles for step t now (Eq. 10) and plan them in one grouped call
        together with the acting robot's own belief; the next :meth:`observe` weighs them.

        Only for the fused backend and when ``robot`` is the tracker's own model of the
        robot (same planner and β_R); returns ``None`` otherwise.

        Args:
            state: s⁽ᵗ⁾ ``[batch]``; belief_r: b_R⁽ᵗ⁾ ``[batch, theta]``.
        Returns:
            the robot's :class:`~pfhdp_torch.planning.ActionPlan` at (s⁽ᵗ⁾, b_R⁽ᵗ⁾), batch
            ``[batch]``: its utility, its own action a_R⁽ᵗ⁾ (Eq. 4) and the modelled human's
            log-likelihood there (Eq. 6).
        """
        if self.backend != "fused" or robot is not self.robot:
            return None
        f = self._require()
        n = self.num_particles
        with flush_denormal():
            b = self.model.predict(f.state, self._ctx, self._prev_a_h, lambda d: d())
            beliefs = torch.cat([b.transpose(0, 1), belief_r.unsqueeze(1)], dim=1)
            # [batch, particle + 1, ...] at the robot's own action at b_R (the last belief)
            plan = robot.plan_at_action(state, beliefs, act_on=n)
        self._prev_a_h = None
        self._predicted = (state, b, ActionPlan(plan.util[:, :n], plan.log_pi_h[:, :n],
                                                plan.action_r))
        return ActionPlan(plan.util[:, n], plan.log_pi_h[:, n], plan.action_r)

    def record_human_action(self, action_h: torch.Tensor) -> None:
        """Remember a_H⁽ᵗ⁾ ``[batch]``: the next :meth:`observe` predicts with it (Eq. 10)."""
        self._prev_a_h = torch.as_tensor(action_h, dtype=torch.long,
                                         device=self.robot.game.device)
        self._require().record_human_action(self._prev_a_h)

    # ----------------------------------------------------------------- views
    @property
    def particles(self) -> torch.Tensor:
        """b_R⁽ᵗ,ⁱ⁾, ``[batch, particle, theta]``."""
        return self._require().state["b_R"].transpose(0, 1)

    @property
    def weights(self) -> torch.Tensor:
        """Normalised particle weights, ``[batch, particle]``."""
        return self._require().state._log_weights.exp().T

    @property
    def ess(self) -> torch.Tensor:
        """ESS of the last weighting, before resampling, ``[batch]``."""
        return self._require().last_ess

    @property
    def acceptance(self) -> torch.Tensor:
        """Acceptance rate of the last resample-move per episode, ``[batch]`` (NaN before
        the first move or without moves)."""
        return self._require().last_accept

    @property
    def log_evidence(self) -> torch.Tensor:
        """Running log Ẑ = Σ_t log p̂(a_R⁽ᵗ⁾ | history), ``[batch]``."""
        return self._require().log_evidence

    def estimate(self) -> torch.Tensor:
        """b_H(b_R) = Σ_i w_i b_R⁽ⁱ⁾ (Eq. 14), ``[batch, theta]``."""
        return (self.weights.unsqueeze(-1) * self.particles).sum(-2)
