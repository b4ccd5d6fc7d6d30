"""A differentiable version of the human's tracker b_H(b_R) (docs/model.md §2.5, "Gradients").

The stock :class:`~pfhdp_torch.tracker.BatchedSMCFilter` (like Pyro's ``SMCFilter``)
updates its weights under ``torch.no_grad()`` and keeps them normalised, so neither the
estimate b_H(b_R)⁽ᵗ⁾ (Eq. 14) nor the log-evidence log Ẑ carry gradients with respect to
the parameters of the tracker's model — here the rationality β_R that the human ascribes
to the robot's model of her (it enters the prediction, Eq. 10 = the robot's Eq. 6, and the
soft robot policy of Eq. 11). :class:`DifferentiableSMCFilter` keeps them in the graph:

* weights: log W_t^i = log W_{t−1}^i + log p(a_R⁽ᵗ⁾ | b_R^(t,i)) (Eq. 11; bootstrap proposal),
  stored as an in-graph part plus a stop-gradient offset (no underflow, same gradients);
* evidence: log Ẑ_t = log (1/N Σ_i W_t^i), exposed as :attr:`log_evidence` (``[batch]``);
* resampling (Eqs. 12–13, systematic) with the estimator of Ścibior & Wood (2021):
  the copy of ancestor a gets the weight  sg(W̄) · W_a / sg(W_a)  (W̄ the mean weight),
  which has the forward value of ordinary resampling (every weight W̄) and whose
  gradient carries the score ∇ log W_a of the discrete ancestor choice, so that ∇Ẑ is
  unbiased and gradients of weighted averages are consistent. Plain stop-gradient
  resampling (weight sg(W̄), as in VSMC/AESMC/FIVO) and soft resampling (Karkus et al.
  2018) are available as ``resampling="stop-gradient"`` / ``"soft"``; both are biased
  for model parameters and are not the default.
* particle values keep their graph through the gather of resampling, so gradients flow
  through the prediction of Eq. 10. The jitter Dirichlet is reparameterised with
  implicit reparameterisation gradients (Figurnov et al. 2018) because the draw the stock
  tracker uses, ``torch._sample_dirichlet``, has no derivative.
* no resample-move: the differentiable filter does not rejuvenate by MCMC (an MH
  accept/reject step is not differentiable in β_R); it runs the jitter model or the
  exact no-jitter model. Model and resampling differ from the stock tracker only
  through the parent's hooks (``dirichlet_cls``, ``beta_r``, ``_ancestors``,
  ``_resampled_log_weights``, ``_grad_resampling``).

:func:`exact_atom_tracker` is the exact counterpart when the human's prior over b_R⁽⁰⁾ is a
finite set of atoms and there is no jitter: each atom follows the robot's update
deterministically and the posterior is a finite mixture. It is differentiable in β_R and
is the reference for the gradient checks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from ..robot import BayesianRobot
from ..tracker import (
    BatchedSMCFilter,
    BeliefTracker,
    TrackerGuide,
    TrackerModel,
    _check_alive,
    _SeededDirichlet,
    systematic_resample,
)

__all__ = [
    "RESAMPLING",
    "DifferentiableSMCFilter",
    "DifferentiableTracker",
    "ReparamSeededDirichlet",
    "exact_atom_tracker",
]

#: resampling schemes of :class:`DifferentiableSMCFilter` (the first is the default)
RESAMPLING = ("scibior-wood", "stop-gradient", "soft")


# ------------------------------------------------------------ reparameterised jitter
class _DirichletDraw(torch.autograd.Function):
    """x ~ Dirichlet(α) from an explicit generator, with the implicit reparameterisation
    gradient ∂x/∂α (``torch._dirichlet_grad``, Figurnov et al. 2018)."""

    @staticmethod
    def forward(ctx, concentration, generator):
        x = torch._sample_dirichlet(concentration, generator=generator)
        ctx.save_for_backward(x, concentration)
        return x

    @staticmethod
    def backward(ctx, grad_out):
        x, conc = ctx.saved_tensors
        total = conc.sum(-1, keepdim=True).expand_as(conc)
        dx_dconc = torch._dirichlet_grad(x, conc, total)
        # the simplex constraint: project the incoming gradient onto Σ dx = 0
        return dx_dconc * (grad_out - (x * grad_out).sum(-1, keepdim=True)), None


class ReparamSeededDirichlet(_SeededDirichlet):
    """The tracker's seeded Dirichlet with a reparameterised ``rsample``.

    Draws are identical to :class:`pfhdp_torch.tracker._SeededDirichlet` (same generator
    calls in the same order, same clamping), so a filter using it has the same forward
    values as the stock tracker; only the backward pass is added.
    """

    has_rsample = True

    def expand(self, batch_shape, _instance=None):
        conc = self.concentration.expand(torch.Size(batch_shape) + self.event_shape)
        return ReparamSeededDirichlet(conc, self._generators, validate_args=False)

    def rsample(self, sample_shape=torch.Size()):
        conc = self.concentration.expand(self._extended_shape(sample_shape))
        cols = [_DirichletDraw.apply(conc[..., e, :].contiguous(), g)
                for e, g in enumerate(self._generators)]
        x = torch.stack(cols, dim=-2)
        x = x.clamp_min(torch.finfo(x.dtype).tiny)
        return x / x.sum(-1, keepdim=True)


# ----------------------------------------------------------------------- model
class _DiffTrackerModel(TrackerModel):
    """:class:`TrackerModel` whose robot plans with :attr:`beta_r` (``None``: the robot's
    own β_R; else a float, a 0-d tensor that may require grad, or ``[batch]``) and whose
    jitter Dirichlet is reparameterised (both through the parent's hooks)."""

    dirichlet_cls = ReparamSeededDirichlet
    beta_r = None


# ---------------------------------------------------------------------- filter
class DifferentiableSMCFilter(BatchedSMCFilter):
    """:class:`~pfhdp_torch.tracker.BatchedSMCFilter` (a :class:`pyro.infer.SMCFilter`)
    whose weights, evidence and particles stay in the autograd graph.

    Args:
        model, guide, num_particles, batch_size, generators, ess_threshold, dtype: as
            :class:`~pfhdp_torch.tracker.BatchedSMCFilter`.
        resampling: ``"scibior-wood"`` (default; unbiased ∇Ẑ), ``"stop-gradient"``
            or ``"soft"`` (both biased, for comparison).
        soft_mixing: α of soft resampling: ancestors are drawn from α w̄ + (1 − α)/N and
            reweighted by w̄_a / (α w̄_a + (1 − α)/N).
        move: the exact resample-move (:class:`~pfhdp_torch.tracker.ResampleMove`) or
            ``None``. Its Metropolis–Hastings step cannot carry gradients; see
            :meth:`_move` for the gradient it gives.

    Attributes:
        log_evidence: log Ẑ_t = log (1/N Σ_i W_t^i), ``[batch]``, in the graph.
        last_ess: ESS before the last resampling, ``[batch]`` (no graph).
    """

    def __init__(self, model, guide, num_particles: int, batch_size: int, *,
                 generators: Sequence[torch.Generator], ess_threshold: float = 1.0,
                 dtype: torch.dtype = torch.float32, resampling: str = "scibior-wood",
                 soft_mixing: float = 0.5, move=None):
        if resampling not in RESAMPLING:
            raise ValueError(f"resampling must be one of {RESAMPLING}, got {resampling!r}")
        if not 0 < soft_mixing <= 1:
            raise ValueError(f"soft_mixing must lie in (0, 1], got {soft_mixing!r}")
        super().__init__(model, guide, num_particles, batch_size, generators=generators,
                         ess_threshold=ess_threshold, dtype=dtype, move=move)
        self.resampling = resampling
        self.soft_mixing = float(soft_mixing)
        # log Ẑ = offset + logsumexp(state._log_weights); offset is a stop-gradient shift
        # and the log-weights are normalised in value (logsumexp = 0), as in the parent
        self._offset = torch.zeros(batch_size, dtype=dtype, device=self.device)
        self._log_n = math.log(num_particles)

    # log Ẑ with gradients; the parent's __init__ assigns a zero tensor to it
    @property
    def log_evidence(self) -> torch.Tensor:
        return self._offset + torch.logsumexp(self.state._log_weights, 0)

    @log_evidence.setter
    def log_evidence(self, value) -> None:  # only the parent's initial zero
        pass

    def _update_weights(self, model_trace, guide_trace):
        # the parent's increment, outside torch.no_grad so it stays in the graph
        self._weigh(self._log_increment(model_trace, guide_trace))

    def _accumulate(self, inc: torch.Tensor) -> None:
        # W_t^i = W_{t−1}^i · p(a_R⁽ᵗ⁾ | b_R^(t,i))   (Eq. 11), in the graph
        lw = self.state._log_weights + inc
        lse = _check_alive(torch.logsumexp(lw, 0))
        shift = lse.detach()  # stop-gradient shift: same gradients, no underflow
        self._offset = self._offset + shift
        self.state._log_weights = lw - shift

    def _move(self) -> None:
        """The parent's resample-move, then (in grad mode) each particle's path replayed in
        the autograd graph from its anchor b_R⁽⁰⁾ (:meth:`TrackerModel.replay`).

        The gradient it gives: the move's random choices — proposals, accept decisions and
        so the anchors b_R⁽⁰,ⁱ⁾ — are held fixed, and every particle's beliefs b_R⁽ᵗ,ⁱ⁾ and
        the modelled human's log-likelihood at them are differentiated along the replayed
        path (in λ_R, the reward weights, β_R). That is the derivative of the seeded
        function wherever no accept decision flips (tested against finite differences of
        it). It is biased as an estimate of the gradient of the exact filter: the
        acceptance probability depends on the parameters and its score term is dropped
        (the Ścibior–Wood correction covers the resampling only)."""
        super()._move()
        if not torch.is_grad_enabled() or self.state["b_anchor"].shape[-1] < 2:
            return
        t = self.num_steps - 1
        states = torch.stack(self._hist_s[:t + 1], 1)  # [batch, time]
        actions_r = torch.stack(self._hist_ar[:t + 1], 1)
        z = self.state["b_anchor"]
        actions_h = (torch.stack(self._hist_ah[:t], 1) if t > 0
                     else torch.zeros(self.batch_size, 0, dtype=torch.long, device=z.device))
        b, hl, _ = self.model.replay(z.detach(), states, actions_r, actions_h)
        dict.__setitem__(self.state, "b_R", b)
        dict.__setitem__(self.state, "human_log_lik", hl)

    # resampling in the graph: the parent's systematic resampling with two hooks
    _grad_resampling = True

    def _ancestors(self, log_weights, probs, uniform):
        if self.resampling == "soft":  # ancestors from α w̄ + (1 − α)/N
            return systematic_resample(self._soft_mixture(log_weights).detach().T, uniform).T
        return super()._ancestors(log_weights, probs, uniform)

    def _soft_mixture(self, log_weights):
        """q = α w̄ + (1 − α)/N of soft resampling, ``[particle, batch]``, in the graph."""
        w_bar = (log_weights - torch.logsumexp(log_weights, 0)).exp()
        return self.soft_mixing * w_bar + (1 - self.soft_mixing) / self.num_particles

    def _resampled_log_weights(self, log_weights, idx):
        lw, cols = log_weights, torch.arange(self.batch_size, device=log_weights.device)
        lse = torch.logsumexp(lw, 0)
        lw_a = lw[idx, cols]
        mean_w = (lse - self._log_n).detach()  # log sg(W̄) relative to the offset
        if self.resampling == "scibior-wood":
            # sg(W̄) · W_a / sg(W_a): forward W̄, gradient ∇ log W_a (Ścibior & Wood 2021)
            return mean_w + lw_a - lw_a.detach()
        if self.resampling == "stop-gradient":
            return mean_w.expand_as(lw_a)
        # W̄ · w̄_a / q_a with w̄ the normalised weight (soft resampling)
        # (E_q[w̄_a / q_a] = 1, so the mean weight W̄ is kept in expectation)
        return lse - self._log_n + (lw_a - lse) - self._soft_mixture(lw)[idx, cols].log()


# --------------------------------------------------------------------- wrapper
class DifferentiableTracker(BeliefTracker):
    """:class:`~pfhdp_torch.tracker.BeliefTracker` on :class:`DifferentiableSMCFilter`.

    The estimate b_H(b_R)⁽ᵗ⁾ = Σ_i w̄_i b_R^(t,i) (Eq. 14) and :attr:`log_evidence` are in the
    autograd graph of β_R when :meth:`reset` is given a ``beta_r`` tensor that requires
    grad. With ``beta_r=None`` the robot's own β_R is used.

    Args:
        robot, num_particles, kappa, jitter_floor, prior_concentration: as
            :class:`~pfhdp_torch.tracker.BeliefTracker`.
        ess_threshold, backend: as :class:`~pfhdp_torch.tracker.BeliefTracker` (both
            backends keep the graph: ``"fused"`` runs the model code directly, ``"pyro"``
            through ``SMCFilter.step``).
        resampling, soft_mixing, move: as :class:`DifferentiableSMCFilter` (``move``
            needs ``kappa=None``).
    """

    def __init__(self, robot: BayesianRobot, *, num_particles: int = 100,
                 kappa: float | None = 200.0, jitter_floor: float = 1e-3,
                 prior_concentration: float | None = None, ess_threshold: float = 1.0,
                 backend: str = "fused", resampling: str = "scibior-wood",
                 soft_mixing: float = 0.5, move=None):
        super().__init__(robot, num_particles=num_particles, kappa=kappa,
                         jitter_floor=jitter_floor, prior_concentration=prior_concentration,
                         ess_threshold=ess_threshold, backend=backend, move=move)
        if resampling not in RESAMPLING:
            raise ValueError(f"resampling must be one of {RESAMPLING}, got {resampling!r}")
        self.resampling = resampling
        self.soft_mixing = soft_mixing
        self.model = _DiffTrackerModel(robot, kappa=kappa, jitter_floor=jitter_floor)
        self.guide = TrackerGuide(self.model)

    def reset(self, generators: Sequence[torch.Generator], *,
              initial_guess: torch.Tensor | None = None,
              atoms: tuple[torch.Tensor, torch.Tensor] | None = None,
              beta_r: float | torch.Tensor | None = None) -> None:
        """Sample b_R⁽⁰,ⁱ⁾ for ``len(generators)`` episodes (Algorithm 1, line 2).

        Args:
            generators, initial_guess, atoms: as :meth:`BeliefTracker.reset`.
            beta_r: β_R used by the tracker's robot model (Eqs. 6, 4 inside Eqs. 10, 11):
                a float, a 0-d tensor (may require grad) or ``[batch]``.
        """
        E = len(generators)
        if isinstance(beta_r, torch.Tensor) and beta_r.dim() > 0 and beta_r.shape != (E,):
            raise ValueError(f"beta_r must be a scalar or have shape [batch] = ({E},), "
                             f"got {tuple(beta_r.shape)}")
        self.model.beta_r = beta_r
        super().reset(generators, initial_guess=initial_guess, atoms=atoms)

    def _new_filter(self, batch_size: int, generators) -> DifferentiableSMCFilter:
        return DifferentiableSMCFilter(
            self.model, self.guide, self.num_particles, batch_size, generators=generators,
            ess_threshold=self.ess_threshold, dtype=self.robot.game.dtype,
            resampling=self.resampling, soft_mixing=self.soft_mixing, move=self.move,
        )

    def predict_with(self, state, belief_r, robot):
        """Not used here: the tracker's robot model may have its own β_R (see reset)."""
        return None

    @property
    def weights(self) -> torch.Tensor:
        """Normalised particle weights w̄, ``[batch, particle]``, in the graph."""
        return torch.softmax(self._require().state._log_weights, 0).T

    @property
    def log_evidence(self) -> torch.Tensor:
        """log Ẑ_t, ``[batch]``, in the graph."""
        return self._require().log_evidence

    def run(self, states: torch.Tensor, actions_r: torch.Tensor, actions_h: torch.Tensor,
            generators: Sequence[torch.Generator], *, beta_r=None, atoms=None,
            initial_guess=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Filter whole recorded histories.

        Args:
            states, actions_r, actions_h: s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾, ``[batch, time]`` long.
            generators: one per batch element.
            beta_r, atoms, initial_guess: as :meth:`reset`.
        Returns:
            ``(b_H [batch, time, theta], log Ẑ [batch, time], ess [batch, time])``: the
            estimate after weighing and resampling on a_R⁽ᵗ⁾ (what the human acts on at t),
            the running log-evidence, and the ESS before resampling.
        """
        self.reset(generators, beta_r=beta_r, atoms=atoms, initial_guess=initial_guess)
        est, log_z, ess = [], [], []
        for t in range(states.shape[1]):
            est.append(self.observe(states[:, t], actions_r[:, t]))
            log_z.append(self.log_evidence)
            ess.append(self.ess)
            self.record_human_action(actions_h[:, t])
        return torch.stack(est, 1), torch.stack(log_z, 1), torch.stack(ess, 1)


# ------------------------------------------------------------------ exact path
def exact_atom_tracker(robot: BayesianRobot, atoms: torch.Tensor, probs: torch.Tensor,
                       states: torch.Tensor, actions_r: torch.Tensor,
                       actions_h: torch.Tensor, *, beta_r=None
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Exact b_H(b_R)⁽ᵗ⁾ and log-evidence for an atom prior and no jitter (docs/model.md §2.5).

    Atom j evolves by the robot's own update, b_j⁽ᵗ⁺¹⁾ = update(b_j⁽ᵗ⁾, s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾)
    (Eq. 10 without jitter, the robot's Eq. 6), and its weight is multiplied by the soft
    robot likelihood π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, b_j⁽ᵗ⁾) (Eq. 11); b_H⁽ᵗ⁾ = Σ_j w̄_j b_j⁽ᵗ⁾ (Eq. 14).
    Differentiable in ``beta_r``.

    Args:
        robot: the human's model of the robot.
        atoms: ``[atom, theta]`` beliefs; probs: ``[atom]`` their prior probabilities.
        states, actions_r, actions_h: ``[batch, time]`` long.
        beta_r: β_R (float, 0-d tensor, or ``[batch]``); the robot's own by default.
    Returns:
        ``(b_H [batch, time, theta], log p(a_R⁽⁰:ᵗ⁾ | …) [batch, time])``.
    """
    E, T = states.shape
    b = atoms.to(robot.game.dtype).expand(E, *atoms.shape).clone()  # [batch, atom, Θ]
    log_w = probs.to(b.dtype).log().expand(E, -1)  # [batch, atom]
    est, log_z = [], []
    for t in range(T):
        s, a_r, a_h = states[:, t], actions_r[:, t], actions_h[:, t]
        plan = robot.plan_grouped(s, b, beta_r=beta_r)
        lp_r = robot.soft_log_policy(plan.util)  # [batch, atom, AR]
        log_w = log_w + lp_r.gather(-1, a_r[:, None, None].expand(E, b.shape[1], 1))[..., 0]
        lse = torch.logsumexp(log_w, -1)
        log_z.append(lse)
        est.append((torch.softmax(log_w, -1).unsqueeze(-1) * b).sum(-2))
        ll = robot.human_log_lik(plan, a_r[:, None])  # [batch, atom, AH, Θ]
        idx = a_h[:, None, None, None].expand(E, b.shape[1], 1, ll.shape[-1])
        b = robot.update_from_log_lik(b, ll.gather(-2, idx).squeeze(-2))
    return torch.stack(est, 1), torch.stack(log_z, 1)
