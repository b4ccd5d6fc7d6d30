"""The Pyro model of recorded human traces over the rationality β and the preference θ̂
(docs/model.md §7).

For trace i with steps t = 0 … T_i − 1 the observation model is Eq. 1 at the human's
estimate of the robot's belief:

    a_H⁽ᵗ⁾ ~ π_H(· | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ̂_i; β) ∝ exp(β Qᵈ(s⁽ᵗ⁾, b_H⁽ᵗ⁾, ·, a_R⁽ᵗ⁾, θ̂_i))

where b_H⁽ᵗ⁾ = b_H(b_R)⁽ᵗ⁾ is the tracker's estimate after weighing on a_R⁽ᵗ⁾ (Eqs. 10–15) over the
trace's history. Priors:

    β ~ LogNormal(μ₀, σ₀)                                   (one β for every trace), or
    log β_p = m + s · z_p,  z_p ~ N(0, 1),  m ~ N(μ₀, σ₀),  s ~ HalfNormal(τ)   (per person)
    θ̂_i ~ the game's prior (enumerated exactly, ``TraceEnum_ELBO``) unless known.

The per-person prior is written non-centred (z_p sampled, β_p a deterministic site): the
centred form has a funnel that MAP collapses into (s → 0) and SVI mixes badly in.

The tracker's robot model uses β_R. When β_R is fixed (the recorded robot setting) the
tracker does not depend on β: it runs once per trace at construction and its estimates
are reused, so one likelihood evaluation is a single batched call of
:meth:`~pfhdp_torch.planning.BeliefSpacePlanner.evaluate` over ``[trace, time]``. With
``share_beta=True`` the robot's model of the human has the human's β (β_R = β), so β also
flows through the tracker (the differentiable SMC of :mod:`.diff_smc`, fresh randomness
per evaluation) and the robot's update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from ..planning import BeliefSpacePlanner
from .traces import TraceSet

if TYPE_CHECKING:  # Pyro and the robot load only where the model is run
    from ..robot import BayesianRobot

__all__ = ["BetaModel", "MultiGameBetaModel", "TrackerSettings", "describe_tracker",
           "human_log_lik", "tracker_settings", "uniform_setting"]


def theta_log_marginal(table: torch.Tensor, log_prior: torch.Tensor,
                       theta: torch.Tensor | None = None) -> torch.Tensor:
    """log p(D_i | β) ``[trace]`` from log p(D_i | θ, β) ``table [trace, theta]`` and the
    log prior (``[theta]`` or per trace ``[trace, theta]``): θ summed out, or at the known
    θ̂_i (``theta [trace]``) with its prior term, as an observed site."""
    joint = table + log_prior.to(table.dtype)
    if theta is not None:
        return joint.gather(-1, theta[:, None]).squeeze(-1)
    return torch.logsumexp(joint, -1)


def theta_posterior(table: torch.Tensor, log_prior: torch.Tensor,
                    theta: torch.Tensor | None = None) -> torch.Tensor:
    """p(θ | D_i, β) ``[trace, theta]`` (one-hot at the known θ̂_i, ``theta [trace]``)."""
    if theta is not None:
        return torch.nn.functional.one_hot(theta, table.shape[-1]).to(table.dtype)
    return torch.softmax(table + log_prior.to(table.dtype), -1)


def human_log_lik(planner: BeliefSpacePlanner, states: torch.Tensor, belief_h: torch.Tensor,
                  actions_r: torch.Tensor, beta) -> torch.Tensor:
    """log π_H(a_H | s, b_H(b_R), a_R, θ; β) (Eq. 1) for every a_H and θ.

    Args:
        planner: the human's depth-d planner.
        states: ``[*batch]`` long (e.g. ``[trace, time]``).
        belief_h: b_H(b_R), ``[*batch, theta]``.
        actions_r: a_R, ``[*batch]`` long.
        beta: β: a float, a 0-d tensor (may require grad) or ``[*batch]``.
    Returns:
        ``[*batch, theta, action_h]`` log-probabilities (normalised over ``action_h``).
    """
    lp = planner.log_pi_h_at(states, belief_h, actions_r, beta)  # [*batch, AH, Θ]
    return lp.transpose(-1, -2)  # [*batch, Θ, AH]


@dataclass
class TrackerSettings:
    """How the human's tracker is run in the fit (docs/model.md §2.5).

    Attributes:
        num_particles: N_b of the fit's tracker (more particles: closer to the exact
            filter the human approximates).
        kappa: jitter κ (``None``: none); jitter_floor: ε; prior_concentration: c of
            Dirichlet(c · b_H⁽⁰⁾ + ε) (``None``: flat).
        initial_guess: b_H⁽⁰⁾ ``[theta]`` for ``prior_concentration``.
        atoms: ``(atoms [atom, theta], probs [atom])``: a finite prior over b_R⁽⁰⁾; with
            ``kappa=None`` the tracker is then exact (:func:`exact_atom_tracker`) unless
            ``enumerate_atoms=False``.
        seed: seed of the tracker's generators (one per trace: seed + trace index).
        resampling: the differentiable filter's resampling (``"scibior-wood"``, the
            default; ``"stop-gradient"`` and ``"soft"`` are biased, for comparison).
        enumerate_atoms: with atoms and no jitter, enumerate them exactly (True) or run
            the particle filter all the same (False; for checks of the SMC gradients).
        move: the exact resample-move rejuvenation
            (:class:`~pfhdp_torch.tracker.ResampleMove`, needs ``kappa=None``), or ``None``.
        ess_threshold: resample when ESS < threshold · N_b (1: every step).
    """

    num_particles: int = 100
    kappa: float | None = 200.0
    jitter_floor: float = 1e-3
    prior_concentration: float | None = None
    initial_guess: torch.Tensor | None = None
    atoms: tuple[torch.Tensor, torch.Tensor] | None = None
    seed: int = 0
    resampling: str = "scibior-wood"
    enumerate_atoms: bool = True
    move: object | None = None
    ess_threshold: float = 1.0

    @property
    def is_exact(self) -> bool:
        """The tracker is an exact finite mixture (:func:`exact_atom_tracker`): atoms, no
        jitter, enumerated (a resample-move leaves that posterior as it is)."""
        return self.atoms is not None and self.kappa is None and self.enumerate_atoms

    def describe(self) -> str:
        """One line: what the tracker runs (for fit.json)."""
        if self.is_exact:
            n = int(self.atoms[0].shape[0])
            return "exact (b_H = b_R)" if n == 1 else f"exact mixture of {n} atoms"
        kind = ("resample-move " + repr(self.move) if self.move is not None
                else f"jitter kappa={self.kappa:g}" if self.kappa is not None
                else "no rejuvenation")
        prior = ("atoms" if self.atoms is not None else "flat Dirichlet"
                 if self.prior_concentration is None
                 else f"Dirichlet(c={self.prior_concentration:g} around the guess)")
        return (f"particle filter, {self.num_particles} particles, {kind}, prior {prior}, "
                f"{self.resampling} resampling, seed {self.seed}")


def uniform_setting(traces: TraceSet, section: str, key: str, default):
    """The traces' recorded ``section.key`` (``robot`` or ``tracker``), the same for every
    trace, or ``default`` where none records it; a :class:`FitError` when they disagree."""
    from ..errors import FitError

    vals = {t.trace_id: getattr(t, section).get(key) for t in traces}
    given = {v for v in vals.values() if v is not None}
    if len(given) > 1:
        raise FitError(f"the traces disagree on {section}.{key} ({sorted(given)}); fit traces "
                       "recorded with one setting together")
    return given.pop() if given else default


def describe_tracker(model) -> str:
    """What tracker a fit's model runs, in one line (for fit.json): its settings'
    :meth:`TrackerSettings.describe`, ``none: <why>`` for the tracker-free likelihood, or
    per game for a model of several games."""
    reason = getattr(model, "reason", None)
    if reason is not None:
        return f"none: {reason}"
    parts = getattr(model, "parts", None)
    if parts is not None:
        desc = {k: describe_tracker(p) for k, p in parts.items()}
        distinct = sorted(set(desc.values()))
        return distinct[0] if len(distinct) == 1 else "; ".join(
            f"{k}: {d}" for k, d in desc.items())
    return model.settings.describe()


def tracker_settings(traces: TraceSet, cfg, tracker=None, *, num_particles: int | None = None,
                     seed: int = 0) -> TrackerSettings:
    """The human's tracker of a fit (docs/model.md §2.5, §7): one way to build it.

    Args:
        traces: the traces of one game.
        cfg: their :class:`~pfhdp_torch.config.ModelConfig`.
        tracker: ``None`` — the model file's ``[tracker]`` section: its rejuvenation
            (``"move"``: the exact resample-move on the file's schedule, no jitter;
            ``"jitter"``: Dirichlet jitter with κ = the traces' recorded κ where it is
            > 0, else the file's; ``"none"``), its ESS threshold, and the particles N_b,
            jitter floor and prior concentration the traces record (else the file's);
            ``"exact"`` — the exact tracker: one atom at the game's prior, no jitter, so
            that b_H = b_R exactly (:func:`~.diff_smc.exact_atom_tracker`); or a
            :class:`TrackerSettings`, used as given.
        num_particles: overrides N_b of the model file's tracker.
        seed: the tracker's seed.
    """
    from ..errors import FitError

    if isinstance(tracker, TrackerSettings):
        return tracker
    game = traces.game
    if isinstance(tracker, str) and tracker == "exact":
        atoms = (game.prior[None, :].clone(), torch.ones(1, dtype=game.dtype, device=game.device))
        return TrackerSettings(num_particles=1, kappa=None, atoms=atoms, seed=seed)
    if tracker is not None:
        raise FitError(f"tracker must be None (the model file's), 'exact' or a "
                       f"TrackerSettings, got {tracker!r}")
    from ..tracker import ResampleMove

    tc = cfg.tracker
    kappa, move = None, None
    if tc.rejuvenation == "move":
        move = ResampleMove(every=tc.move_every, growth=tc.move_growth, steps=tc.move_steps,
                            scale=tc.move_scale)
    elif tc.rejuvenation == "jitter":
        kappa = uniform_setting(traces, "tracker", "kappa", tc.kappa) or tc.kappa or None
    pc = uniform_setting(traces, "tracker", "prior_concentration", tc.prior_concentration)
    n = num_particles or uniform_setting(traces, "tracker", "num_particles", tc.num_particles)
    settings = TrackerSettings(
        num_particles=int(n), kappa=kappa, move=move, ess_threshold=tc.ess_threshold,
        jitter_floor=uniform_setting(traces, "tracker", "jitter_floor", tc.jitter_floor),
        prior_concentration=pc or None, seed=seed)
    if settings.prior_concentration is not None:
        raise FitError("traces recorded with a Dirichlet prior around the human's initial "
                       "guess (prior_concentration > 0) need that guess: pass "
                       "tracker=TrackerSettings(initial_guess=...)")
    return settings


class BetaModel:
    """Pyro model (callable) over β and θ̂ for a set of traces.

    Args:
        traces: validated traces.
        planner: the human's planner (depth d, Q*).
        robot: the human's model of the robot (its β_R is used unless ``share_beta``).
        tracker: :class:`TrackerSettings`.
        beta_r: β_R per trace ``[trace]`` (defaults to the robot's).
        theta_known: condition on the traces' θ̂ (each must have one) instead of
            enumerating it.
        per_person: one β per person with the hierarchical prior of the module docstring.
        share_beta: β_R = β (β flows through the tracker and the robot's update).
        prior_loc, prior_scale: μ₀, σ₀ of the LogNormal prior on β (or on the population
            location m); hyper_scale: τ of s ~ HalfNormal(τ).
    """

    def __init__(self, traces: TraceSet, planner: BeliefSpacePlanner, robot: BayesianRobot, *,
                 tracker: TrackerSettings | None = None, beta_r: torch.Tensor | None = None,
                 theta_known: bool = False, per_person: bool = False, share_beta: bool = False,
                 prior_loc: float = 0.0, prior_scale: float = 1.0, hyper_scale: float = 1.0):
        game = traces.game
        if planner.game is not game or robot.game is not game:
            raise ValueError("the planner, the robot and the traces must share one game")
        self._set_sites(traces, theta_known=theta_known, per_person=per_person,
                        prior_loc=prior_loc, prior_scale=prior_scale, hyper_scale=hyper_scale)
        self.traces, self.game, self.planner, self.robot = traces, game, planner, robot
        self.settings = tracker or TrackerSettings()
        self.states, self.actions_r, self.actions_h, self.mask = traces.padded()
        self.num_traces, self.num_steps = self.states.shape
        self.share_beta = share_beta
        n = self.num_traces
        if beta_r is None:
            beta_r = torch.full((n,), float(robot.beta_r), dtype=game.dtype, device=game.device)
        self.beta_r = torch.as_tensor(beta_r, dtype=game.dtype, device=game.device).expand(n)
        self._generation = 0
        self.belief_h = self.tracker_ess = None
        if not share_beta:
            with torch.no_grad():
                self.belief_h, self.tracker_ess = self.track(self._beta_r_arg(self.beta_r))

    def _set_sites(self, traces: TraceSet, *, theta_known: bool, per_person: bool,
                   prior_loc: float, prior_scale: float, hyper_scale: float) -> None:
        """The settings of the latent sites, checked: priors, θ̂ (known for every trace
        when ``theta_known``), the people."""
        for name, v in (("prior_scale", prior_scale), ("hyper_scale", hyper_scale)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not math.isfinite(prior_loc):
            raise ValueError(f"prior_loc must be finite, got {prior_loc!r}")
        theta = traces.thetas()
        if theta_known and bool((theta < 0).any()):
            missing = [traces.ids[i] for i in (theta < 0).nonzero().flatten().tolist()]
            raise ValueError(f"theta_known needs θ̂ for every trace; missing for {missing[:5]}")
        self.theta_known, self.theta = theta_known, theta
        self.per_person = per_person
        self.person_names, self.person_index = traces.persons()
        self.person_index = self.person_index.cpu()  # indexes the β sites, on the CPU
        self.prior_loc, self.prior_scale, self.hyper_scale = prior_loc, prior_scale, hyper_scale

    # ------------------------------------------------------------ tracker
    @staticmethod
    def _beta_r_arg(beta_r: torch.Tensor):
        if beta_r.dim() and not beta_r.requires_grad and bool((beta_r == beta_r[0]).all()):
            return float(beta_r[0])
        return beta_r

    def track(self, beta_r, *, seed: int | None = None, robot: BayesianRobot | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the human's tracker over every trace with β_R = ``beta_r``.

        Args:
            robot: the human's model of the robot to track with (default: this model's;
                another one e.g. on a game with other reward weights, or with λ_R a
                tensor in the graph).
        Returns:
            ``(b_H(b_R) [trace, time, theta], ESS [trace, time])``; in the graph of
            ``beta_r`` (and of the robot's λ_R and reward) when they require grad.
        """
        from .diff_smc import DifferentiableTracker, exact_atom_tracker

        st = self.settings
        robot = self.robot if robot is None else robot
        if st.is_exact:
            b_h, _ = exact_atom_tracker(robot, st.atoms[0], st.atoms[1], self.states,
                                        self.actions_r, self.actions_h, beta_r=beta_r)
            return b_h, torch.full(self.states.shape, float("nan"), dtype=self.game.dtype,
                                   device=self.game.device)
        base = st.seed if seed is None else seed
        gens = [torch.Generator().manual_seed(base * 100_003 + i) for i in range(self.num_traces)]
        tracker = DifferentiableTracker(
            robot, num_particles=st.num_particles, kappa=st.kappa,
            jitter_floor=st.jitter_floor, prior_concentration=st.prior_concentration,
            resampling=st.resampling, move=st.move, ess_threshold=st.ess_threshold)
        guess = None
        if st.initial_guess is not None:
            guess = torch.as_tensor(st.initial_guess, dtype=self.game.dtype,
                                    device=self.game.device).expand(
                self.num_traces, -1)
        b_h, _, ess = tracker.run(self.states, self.actions_r, self.actions_h, gens,
                                  beta_r=beta_r, atoms=st.atoms, initial_guess=guess)
        return b_h, ess

    # ------------------------------------------------------------ likelihood
    def beliefs(self, beta_trace, *, seed: int | None = None) -> torch.Tensor:
        """b_H(b_R) ``[trace, time, theta]`` at β (re-tracked when ``share_beta``).

        ``seed=None``: fresh tracker randomness per call (gradients stochastic but
        unbiased in the Ścibior–Wood sense); an int fixes the tracker's random numbers
        (common random numbers: a deterministic function of β)."""
        if not self.share_beta:
            return self.belief_h
        if seed is None:
            self._generation += 1
            seed = self.settings.seed + self._generation
        beta_r = beta_trace if isinstance(beta_trace, torch.Tensor) else torch.tensor(
            float(beta_trace), dtype=self.game.dtype, device=self.game.device)
        b_h, ess = self.track(beta_r, seed=seed)
        self.tracker_ess = ess.detach()
        return b_h

    def log_pi(self, beta_trace, *, seed: int | None = None) -> torch.Tensor:
        """log π_H(· | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) ``[trace, time, theta, action_h]``.

        Args:
            beta_trace: β as a float, a 0-d tensor, or per trace ``[trace]``.
            seed: the tracker's random numbers with ``share_beta`` (see :meth:`beliefs`).
        """
        if isinstance(beta_trace, torch.Tensor):  # latents may be on the CPU: β moves here
            beta_trace = beta_trace.to(self.game.device)
        b_h = self.beliefs(beta_trace, seed=seed)
        return self.log_pi_at(self.planner, b_h, beta_trace)

    def log_pi_at(self, planner: BeliefSpacePlanner, belief_h: torch.Tensor, beta_trace
                  ) -> torch.Tensor:
        """log π_H(· | s⁽ᵗ⁾, b_H⁽ᵗ⁾, a_R⁽ᵗ⁾, θ; β) ``[trace, time, theta, action_h]`` with a
        given planner (e.g. on a game with other reward weights) and tracker estimate
        ``belief_h [trace, time, theta]``; β a float, 0-d or ``[trace]``."""
        beta = beta_trace
        if isinstance(beta, torch.Tensor) and beta.dim() == 1:
            beta = beta[:, None].expand(self.num_traces, self.num_steps)
        return human_log_lik(planner, self.states, belief_h, self.actions_r, beta)

    def log_lik_table(self, beta_trace, *, seed: int | None = None) -> torch.Tensor:
        """Σ_t log π_H(a_H⁽ᵗ⁾ | …, θ; β) per trace and θ, ``[trace, theta]``."""
        return self.table_of(self.log_pi(beta_trace, seed=seed))

    def table_of(self, lp: torch.Tensor) -> torch.Tensor:
        """Σ_t over the recorded a_H⁽ᵗ⁾ of ``lp [trace, time, theta, action_h]`` (masked
        steps do not count), ``[trace, theta]``."""
        idx = self.actions_h[..., None, None].expand(*lp.shape[:-1], 1)
        ll = lp.gather(-1, idx).squeeze(-1)  # [trace, time, Θ]
        return (ll * self.mask[..., None]).sum(1)

    def log_marginal(self, table: torch.Tensor) -> torch.Tensor:
        """log p(D_i | β) from a :meth:`log_lik_table`, ``[trace]`` (θ̂ summed out, or
        fixed where known)."""
        return theta_log_marginal(table, self.game.prior.log(), self._known_theta)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        """p(θ̂_i | D_i, β) ``[trace, theta]`` from a :meth:`log_lik_table`."""
        return theta_posterior(table, self.game.prior.log(), self._known_theta)

    @property
    def _known_theta(self) -> torch.Tensor | None:
        """θ̂ per trace where it is known (``theta_known``), else ``None``."""
        return self.theta if self.theta_known else None

    def beta_per_trace(self, latents: dict) -> torch.Tensor:
        """β per trace ``[trace]`` (or the shared 0-d β) from the latent sites' values."""
        if not self.per_person:
            return latents["beta"]
        log_bp = latents["log_beta_loc"] + latents["log_beta_scale"] * latents["log_beta_z"]
        return log_bp.exp()[..., self.person_index]

    # ------------------------------------------------------------ the model
    def sample_beta(self) -> torch.Tensor:
        """The β sites: β ~ LogNormal(loc, scale) (inference on log β), or per person
        log β_p = m + s·z_p with m ~ Normal(loc, scale), s ~ HalfNormal, z_p ~ Normal(0, 1)
        (non-centred). Returns β per trace, a 0-d tensor or ``[trace]``."""
        import pyro
        import pyro.distributions as dist

        # the β sites live on the CPU (Pyro's draws and guides with them, the same on every
        # device); β moves to the game's device in log_pi
        dtype, dev = self.game.dtype, torch.device("cpu")
        loc = torch.tensor(self.prior_loc, dtype=dtype, device=dev)
        scale = torch.tensor(self.prior_scale, dtype=dtype, device=dev)
        if not self.per_person:
            return pyro.sample("beta", dist.LogNormal(loc, scale))
        m = pyro.sample("log_beta_loc", dist.Normal(loc, scale))
        s = pyro.sample("log_beta_scale",
                        dist.HalfNormal(torch.tensor(self.hyper_scale, dtype=dtype, device=dev)))
        with pyro.plate("persons", len(self.person_names), dim=-1):
            z = pyro.sample("log_beta_z",
                            dist.Normal(torch.zeros((), dtype=dtype, device=dev), 1.0))
        # β_p itself is no Pyro site: pyro.deterministic's zero log-density is float32,
        # which TraceEnum_ELBO refuses to combine with a float64 game's terms
        return (m + s * z).exp()[self.person_index]  # [trace]

    def __call__(self):
        import pyro
        import pyro.distributions as dist
        from pyro.ops.indexing import Vindex

        n, T = self.num_traces, self.num_steps
        beta_trace = self.sample_beta()
        lp = self.log_pi(beta_trace)  # [trace, time, Θ, AH]
        prior = self.game.prior
        with pyro.plate("traces", n, dim=-2):
            if self.theta_known:
                theta = pyro.sample("theta", dist.Categorical(prior), obs=self.theta[:, None])
            else:
                theta = pyro.sample("theta", dist.Categorical(prior),
                                    infer={"enumerate": "parallel"})
            with pyro.plate("time", T, dim=-1):
                logits = Vindex(lp)[..., theta, :]  # [(Θ,) trace, time, AH]
                pyro.sample("a_H", dist.Categorical(logits=logits).mask(self.mask),
                            obs=self.actions_h)  # Eq. 1


class PaddedLayout:
    """``states``, ``actions_r``, ``actions_h``, ``mask`` ``[trace, time]`` of
    ``self.traces``, padded on first use — for exports and diagnostics of models whose
    likelihood does not pad (the exact one packs moves; the many-game one pads per game)."""

    _padded = None

    def _pad(self):
        if self._padded is None:
            self._padded = self.traces.padded()
        return self._padded

    states = property(lambda self: self._pad()[0])
    actions_r = property(lambda self: self._pad()[1])
    actions_h = property(lambda self: self._pad()[2])
    mask = property(lambda self: self._pad()[3])


class MultiGameBetaModel(PaddedLayout, BetaModel):
    """One likelihood over traces of several games, each of whose likelihood may need the
    human's tracker: the sum over games of each game's :class:`BetaModel` (its own planner,
    robot settings and tracker run),

        log p(D | β) = Σ_games Σ_{traces i of the game} log p(D_i | β),

    with one β (or one per person, people spanning games) and the same priors and latent
    sites as :class:`BetaModel` (:meth:`sample_beta`). θ̂ is summed out exactly per trace
    under its game's prior (θ columns past a game's |Θ| have prior 0), so the Pyro model is
    one ``pyro.factor``.

    Args:
        traces: the whole set (trace order of the fit).
        parts: ``{game key: BetaModel}`` over ``traces.by_game()[key]`` (same trace order
            within a game).
        depth: the human's depth (the same in every game).
        theta_known, per_person, share_beta, prior_loc, prior_scale, hyper_scale: as for
            :class:`BetaModel`.
    """

    factor_only = True  # the likelihood enters as a factor: nothing to enumerate

    def __init__(self, traces: TraceSet, parts: dict, *, depth: int, theta_known: bool = False,
                 per_person: bool = False, share_beta: bool = False, prior_loc: float = 0.0,
                 prior_scale: float = 1.0, hyper_scale: float = 1.0):
        from types import SimpleNamespace

        self._set_sites(traces, theta_known=theta_known, per_person=per_person,
                        prior_loc=prior_loc, prior_scale=prior_scale, hyper_scale=hyper_scale)
        self.traces, self.parts = traces, dict(parts)
        self.games = traces.games
        first = next(iter(self.parts.values()))
        self.game = first.game  # dtype; the game of each trace is games[game_keys[i]]
        self.planner = SimpleNamespace(depth=depth)
        self.robot = None
        self.settings = first.settings
        rows: dict[str, list[int]] = {}
        for i, k in enumerate(traces.game_keys):
            rows.setdefault(k, []).append(i)
        dev = self.device = traces.device  # the games' device: every table lives there
        self.index = {k: torch.tensor(rows[k], dtype=torch.long, device=dev) for k in self.parts}
        # trace i's row among the parts' tables stacked in part order
        self._unstack = torch.argsort(torch.cat(list(self.index.values())))
        self.num_traces = len(traces)
        self.num_steps = int(traces.lengths.max())
        self.num_thetas = TH = max(g.num_thetas for g in self.games.values())
        self.share_beta = share_beta
        dtype = self.game.dtype
        self.log_prior = torch.full((self.num_traces, TH), -math.inf, dtype=dtype, device=dev)
        self.beta_r = torch.empty(self.num_traces, dtype=dtype, device=dev)
        for k, part in self.parts.items():
            g = self.games[k]
            self.log_prior[self.index[k], : g.num_thetas] = g.prior.to(dtype).log()
            self.beta_r[self.index[k]] = part.beta_r.to(dtype)

    @property
    def _generation(self) -> int:
        return next(iter(self.parts.values()))._generation

    @_generation.setter
    def _generation(self, value: int) -> None:
        for part in self.parts.values():
            part._generation = value

    @property
    def tracker_ess(self):
        """The tracker's ESS ``[trace, time]`` (NaN where a game runs no tracker)."""
        out = torch.full((self.num_traces, self.num_steps), math.nan, dtype=self.game.dtype,
                         device=self.device)
        for k, part in self.parts.items():
            ess = getattr(part, "tracker_ess", None)
            if ess is not None:
                out[self.index[k], : ess.shape[1]] = ess.to(out.dtype)
        return out

    def _beta_of(self, beta_trace, k: str):
        if isinstance(beta_trace, torch.Tensor) and beta_trace.dim() == 1:
            return beta_trace.to(self.device)[self.index[k]]
        return beta_trace

    def log_lik_table(self, beta_trace, *, seed: int | None = None) -> torch.Tensor:
        """log p(D_i | θ, β) ``[trace, theta]`` (0 past a game's |Θ|): each game's table."""
        tabs = []
        for k, part in self.parts.items():
            tab = part.log_lik_table(self._beta_of(beta_trace, k), seed=seed)
            tabs.append(torch.nn.functional.pad(tab.to(self.game.dtype),
                                                (0, self.num_thetas - tab.shape[1])))
        # the games' rows stacked in part order, then put back in the set's trace order
        return torch.cat(tabs).index_select(0, self._unstack)

    def log_marginal(self, table: torch.Tensor) -> torch.Tensor:
        return theta_log_marginal(table, self.log_prior, self._known_theta)

    def theta_posterior(self, table: torch.Tensor) -> torch.Tensor:
        return theta_posterior(table, self.log_prior, self._known_theta)

    def all_optimal(self, beta_trace) -> tuple[bool, float]:
        """Every game's all-optimal check (``fit._all_optimal``), the fraction over moves."""
        from .fit import _all_optimal

        flags, optimal, moves = [], 0.0, 0
        for k, part in self.parts.items():
            flag, frac = _all_optimal(part, self._beta_of(beta_trace, k))
            n = int(self.traces.lengths[self.index[k]].sum())
            flags.append(flag)
            optimal += frac * n
            moves += n
        return all(flags), optimal / max(moves, 1)

    def track(self, beta_r, *, seed=None):
        raise NotImplementedError("each game's part runs its own tracker (parts[key].track)")

    def __call__(self):
        import pyro

        beta_trace = self.sample_beta()
        pyro.factor("traces", self.log_marginal(self.log_lik_table(beta_trace)).sum())
