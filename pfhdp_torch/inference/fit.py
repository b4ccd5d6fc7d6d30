"""Fitting the human's rationality β (and θ̂) to recorded traces (docs/model.md §7).

Four methods on the Pyro model of :mod:`.model` and the likelihood of :mod:`.likelihood`:

* ``"map"``: the mode of the posterior density of log β (found from the
  :class:`~pyro.infer.autoguide.AutoDelta` mode with ``TraceEnum_ELBO``, θ̂ summed out
  exactly, refined by Newton steps in log β) and the 90% interval of the Laplace
  approximation there: the point is the centre (in log β) of its own interval. Where the
  log density at the interval's ends is far from the Gaussian's, a note says so;
* ``"svi"``: an :class:`~pyro.infer.autoguide.AutoNormal` posterior (a Normal on log β);
* ``"grid"``: the exact 1-D posterior of log β on a grid (one β for all traces);
* ``"nuts"``: Pyro's NUTS on the unconstrained latents (log β), θ̂ summed out exactly
  inside the potential; several chains, with R̂ and ESS (ArviZ) in the diagnostics.

:func:`fit_beta` returns a :class:`FitResult`: β point estimate, 90% interval, θ̂ posterior
per trace, diagnostics (ELBO trace, the tracker's ESS, the importance-sampling ESS of the
approximate posterior), export to ArviZ ``InferenceData``, a plot, and a model file with
the fitted β that ``pfhdp simulate`` runs. When every recorded action is optimal the
likelihood never decreases as β grows (no finite β maximises it): the fit then
issues :class:`~pfhdp_torch.errors.RationalityUnidentifiedWarning` and says so in the
result instead of returning a large β silently.
"""

from __future__ import annotations

import copy
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.distributions as dist  # Pyro's Normal/HalfNormal are these (same log_prob)

from .._numerics import flush_denormal
from ..config import ModelConfig
from ..errors import FitError, RationalityUnidentifiedWarning
from ..planning import BeliefSpacePlanner, value_iteration
from .likelihood import group_log_likelihood
from .model import BetaModel, TrackerSettings, describe_tracker, tracker_settings
from .model import uniform_setting as _uniform
from .traces import TraceSet

__all__ = ["METHODS", "FitResult", "build_beta_model", "fit_beta"]

#: the fitting methods
METHODS = ("map", "svi", "grid", "nuts")
#: fewest NUTS draws per chain: ArviZ's R̂ and ESS need at least 4
MIN_NUTS_SAMPLES = 4
_Z90 = 1.6448536269514722  # Φ⁻¹(0.95)


@dataclass
class FitResult:
    """What :func:`fit_beta` found.

    Attributes:
        method: ``"map"``, ``"svi"``, ``"grid"`` or ``"nuts"``.
        beta: point estimate of β (MAP: exp of the mode of the posterior of log β, the
            centre of its Laplace interval; SVI/grid/NUTS: the posterior median); with a
            per-person β, the population median exp(m).
        beta_mean, beta_lo, beta_hi: posterior mean and 90% interval (5%, 95%) of β.
        theta_posterior: p(θ̂_i | data) per trace, ``[trace, theta]``.
        trace_ids: the traces, in order.
        draws: posterior (or approximate posterior) draws of the latent sites in their
            unconstrained coordinates: ``{"log_beta": [draw]}``, or with a per-person β
            ``{"log_beta_loc": [draw], "log_beta_scale_log": [draw], "log_beta_z":
            [draw, person]}``; ``beta`` ``[draw]`` or ``[draw, person]`` is added.
        person_beta: per person ``{"beta", "lo", "hi"}`` (per-person fits only).
        elbo: the loss (−ELBO) per optimisation step (MAP/SVI).
        diagnostics: tracker ESS (mean/min), importance-sampling ESS of the draws,
            grid details, the steps taken, …
        all_optimal: every action is optimal at the estimate (β is not identified).
        notes: human-readable remarks (e.g. the all-optimal warning).
        grid: ``(log β grid [g], posterior density of log β [g])`` (grid method).
    """

    method: str
    beta: float
    beta_mean: float
    beta_lo: float
    beta_hi: float
    theta_posterior: torch.Tensor
    trace_ids: list[str]
    draws: dict
    person_beta: dict | None = None
    elbo: list[float] = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)
    all_optimal: bool = False
    notes: list[str] = field(default_factory=list)
    grid: tuple[torch.Tensor, torch.Tensor] | None = None
    settings: dict = field(default_factory=dict)
    config: ModelConfig | None = None
    seconds: float = 0.0
    tracker: str = ""
    tracker_mc: dict = field(default_factory=dict)

    # ------------------------------------------------------------ outputs
    @property
    def params(self) -> dict:
        """``{"beta": {mode, mean, lo, hi, sd}}``, the form of
        :attr:`~.fit_params.ParamFitResult.params` (``mode`` = the point estimate
        :attr:`beta`; sd exact for the MAP's LogNormal and the grid, else the draws')."""
        d = self.diagnostics
        if self.grid is not None:
            u, dens = self.grid
            w = dens.double() / dens.double().sum()
            b = u.double().exp()
            sd = math.sqrt(max(float((w * (b - (w * b).sum()) ** 2).sum()), 0.0))
        elif self.method == "map" and self.person_beta is None and d.get("laplace_sd"):
            s = float(d["laplace_sd"][0])
            sd = self.beta_mean * math.sqrt(math.expm1(s * s))
        else:
            b = (self.draws["beta"] if self.person_beta is None
                 else self.draws["log_beta_loc"].exp())
            sd = float(b.double().std())
        return {"beta": {"mode": self.beta, "mean": self.beta_mean, "lo": self.beta_lo,
                         "hi": self.beta_hi, "sd": sd}}

    def summary(self) -> dict:
        """A JSON-ready dictionary (what ``pfhdp fit-beta`` writes to ``fit.json``)."""
        out = {
            "method": self.method,
            "beta": self.beta,
            "beta_mean": self.beta_mean,
            "beta_lo": self.beta_lo,
            "beta_hi": self.beta_hi,
            "interval": 0.9,
            "theta_posterior": {tid: [float(x) for x in row]
                                for tid, row in zip(self.trace_ids, self.theta_posterior)},
            "theta_map": {tid: int(row.argmax())
                          for tid, row in zip(self.trace_ids, self.theta_posterior)},
            "all_optimal": self.all_optimal,
            "notes": list(self.notes),
            "settings": dict(self.settings),
            "diagnostics": dict(self.diagnostics),
            "elbo": [float(x) for x in self.elbo],
            "seconds": self.seconds,
            "params": self.params,
            "correlation": {"names": ["beta"], "matrix": [[1.0]]},
            "tracker": self.tracker,
            "tracker_mc": dict(self.tracker_mc),
        }
        if self.person_beta is not None:
            out["person_beta"] = self.person_beta
        if self.config is not None:
            out["model"] = self.config.name
        return out

    def to_inference_data(self, *, chains: int | None = None):
        """The draws as an ArviZ ``InferenceData`` (groups ``posterior``, ``observed_data``,
        ``constant_data``; θ̂ draws are taken from each trace's posterior).

        ``chains``: NUTS fits keep their real chains (default: the fit's number); other
        methods' independent draws are split into ``chains`` pseudo-chains (default 4).

        Needs ``arviz`` (a dependency of the package).
        """
        with warnings.catch_warnings():  # ArviZ 0.2x announces its refactor once a day
            warnings.simplefilter("ignore", FutureWarning)
            import arviz as az
        data = self._data
        if chains is None:
            chains = int(self.diagnostics.get("num_chains", 4))
        n_draw = next(iter(self.draws.values())).shape[0] // chains
        if n_draw < 1:
            raise ValueError(f"need at least {chains} draws for {chains} chains")

        def shape(x):
            x = x[: chains * n_draw].detach().cpu().numpy()
            return x.reshape(chains, n_draw, *x.shape[1:])

        post = {k: shape(v) for k, v in self.draws.items()}
        g = torch.Generator().manual_seed(0)
        th = torch.multinomial(self.theta_posterior.clamp_min(0), chains * n_draw,
                               replacement=True, generator=g).T  # [draw, trace]
        post["theta"] = shape(th)
        dims = {"theta": ["trace"], "action_h": ["trace", "time"], "state": ["trace", "time"],
                "action_r": ["trace", "time"], "mask": ["trace", "time"]}
        coords = {"trace": list(self.trace_ids)}
        if self.person_beta is not None:
            coords["person"] = list(self.person_beta)
            dims.update({"beta": ["person"], "log_beta_z": ["person"]})
        states, actions_r, actions_h, mask = data
        ah = torch.where(mask, actions_h, torch.full_like(actions_h, -1))
        coords["time"] = list(range(states.shape[1]))
        return az.from_dict(
            posterior=post,
            observed_data={"action_h": ah.numpy()},
            constant_data={"state": states.numpy(), "action_r": actions_r.numpy(),
                           "mask": mask.numpy()},
            coords=coords, dims=dims,
            attrs={"method": self.method, "inference_library": "pyro",
                   "model": self.config.name if self.config else ""},
        )

    def to_model_config(self, cfg: ModelConfig | None = None, *, name: str | None = None
                        ) -> ModelConfig:
        """A model file with the fitted β (the human's ``[human] beta``), ready for
        ``pfhdp simulate``. The robot keeps the traces' β_R unless β was shared."""
        cfg = cfg or self.config
        if cfg is None:
            raise ValueError("to_model_config needs the ModelConfig the fit was based on")
        new = copy.deepcopy(cfg)
        new.name = name or f"{cfg.name}-fit-{self.method}"
        new.path = None
        new.human.beta = float(self.beta)
        br = self.settings.get("beta_r")
        if self.settings.get("share_beta"):
            new.robot.beta_r = None
        elif br is not None:
            new.robot.beta_r = float(br)
        return new

    def header(self) -> str:
        """The comment line a fitted model file starts with."""
        return (f"# fitted by pfhdp fit-beta ({self.method}): β = {self.beta:.6g}, "
                f"90% interval [{self.beta_lo:.6g}, {self.beta_hi:.6g}]\n")

    def save_model(self, path: str | Path | None = None, *, cfg: ModelConfig | None = None,
                   name: str | None = None) -> Path:
        """Write :meth:`to_model_config` as TOML (atomically). ``path`` defaults to
        ``models/<name>.toml`` in the working directory, where ``pfhdp simulate NAME``
        finds it."""
        new = self.to_model_config(cfg, name=name)
        path = Path.cwd() / "models" / f"{new.name}.toml" if path is None else Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(self.header() + new.to_toml())
        tmp.replace(path)
        return path

    def plot(self, path: str | Path | None = None, *, truth: float | None = None):
        """Posterior of β (left) and θ̂ posterior per trace (right); saved to ``path`` if
        given. Returns the matplotlib ``Figure``."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(10, 3.8), layout="constrained")
        ax, ax2 = fig.subplots(1, 2, width_ratios=[3, 2])
        if self.grid is not None:
            u, dens = self.grid
            beta = u.exp()
            ax.plot(beta.numpy(), (dens / beta).numpy(), color="C0")  # density of β
            ax.set_ylabel("posterior density of β")
        else:
            b = self.draws["beta"]
            b = b if b.dim() == 1 else self.draws["log_beta_loc"].exp()
            ax.hist(b.numpy(), bins=40, density=True, color="C0", alpha=0.6)
            ax.set_ylabel("density (draws)")
        ax.axvspan(self.beta_lo, self.beta_hi, color="C0", alpha=0.15, label="90% interval")
        ax.axvline(self.beta, color="C0", label=f"estimate {self.beta:.3g}")
        if truth is not None:
            ax.axvline(truth, color="k", ls="--", label=f"truth {truth:g}")
        ax.set_xlabel("β" if self.person_beta is None else "population median β")
        ax.set_title(f"β posterior ({self.method})")
        ax.legend(fontsize=8)
        im = ax2.imshow(self.theta_posterior.numpy(), aspect="auto", vmin=0, vmax=1,
                        cmap="viridis", interpolation="nearest")
        ax2.set_xlabel("θ")
        ax2.set_ylabel("trace")
        ax2.set_title("p(θ̂ | trace)")
        fig.colorbar(im, ax=ax2)
        if path is not None:
            fig.savefig(path, dpi=110)
        return fig

    _data: tuple = ()


# ------------------------------------------------------------------ building
def build_beta_model(traces: TraceSet, cfg: ModelConfig, *, theta_known: bool = False,
                     per_person: bool = False, share_beta: bool = False,
                     prior_loc: float = 0.0, prior_scale: float = 1.0,
                     num_particles: int | None = None,
                     tracker: TrackerSettings | str | None = None,
                     seed: int = 0, qstar: torch.Tensor | None = None) -> BetaModel:
    """The :class:`~.model.BetaModel` of a model file and traces: the human's depth from
    ``cfg``; the robot's settings from the traces' metadata where recorded, else from
    ``cfg``; the human's tracker from :func:`~.model.tracker_settings` (``tracker=None``:
    the model file's, rejuvenation included; ``"exact"``: b_H = b_R exactly).

    When nothing in the likelihood depends on the human's tracker (depth 0, |Θ| = 1 or a
    one-action robot) the model is an :class:`~.exact.ExactBetaModel`: no tracker, moves
    packed over every game of the traces. Otherwise, for traces of several games (``cfg``
    mapping each game to its model file), a :class:`~.model.MultiGameBetaModel`: each
    game's own model on its traces, their log-likelihoods summed."""
    from .exact import build_exact_model

    exact = build_exact_model(traces, cfg, theta_known=theta_known, per_person=per_person,
                              share_beta=share_beta, prior_loc=prior_loc,
                              prior_scale=prior_scale)
    if exact is not None:
        return exact
    if not isinstance(cfg, ModelConfig):  # several games: one model per game, summed
        return _build_multi_game(traces, cfg, theta_known=theta_known, per_person=per_person,
                                 share_beta=share_beta, prior_loc=prior_loc,
                                 prior_scale=prior_scale, num_particles=num_particles,
                                 tracker=tracker, seed=seed)
    game = traces.game
    cfg = cfg.on_game_scale(game, qstar=qstar)  # λ_R on the game's scale unless the file's
    depth_h = cfg.human.depth
    depth_r = _uniform(traces, "robot", "depth", cfg.robot_depth)
    lam = _uniform(traces, "robot", "soft_rationality", cfg.robot.soft_rationality)
    hm = _uniform(traces, "robot", "human_model", cfg.robot.human_model)
    qstar = value_iteration(game) if qstar is None else qstar
    opts = {"robot_model": cfg.human.robot_model, "soft_rationality": lam}
    plan_h = BeliefSpacePlanner(game, depth=depth_h, qstar=qstar, **opts)
    plan_r = plan_h if depth_r == depth_h else BeliefSpacePlanner(game, depth=depth_r,
                                                                  qstar=qstar, **opts)
    default_br = cfg.robot_beta
    beta_r = torch.tensor([t.robot.get("beta_r", default_br) for t in traces], dtype=game.dtype,
                          device=game.device)
    from ..robot import BayesianRobot

    robot = BayesianRobot(plan_r, beta_r=float(beta_r[0]), soft_rationality=lam, human_model=hm)
    tracker = tracker_settings(traces, cfg, tracker, num_particles=num_particles, seed=seed)
    return BetaModel(traces, plan_h, robot, tracker=tracker, beta_r=beta_r,
                     theta_known=theta_known, per_person=per_person, share_beta=share_beta,
                     prior_loc=prior_loc, prior_scale=prior_scale)


def _build_multi_game(traces: TraceSet, cfg, *, theta_known, per_person, share_beta,
                      prior_loc, prior_scale, num_particles, tracker, seed):
    """A :class:`~.model.MultiGameBetaModel` over traces of several games whose likelihood
    needs the tracker: each game's :func:`build_beta_model` (its own model file's planner,
    robot and tracker settings) on its traces, one β (or one per person) across them."""
    from .datasets import common_setting
    from .model import MultiGameBetaModel

    configs = dict(cfg)
    missing = [k for k in traces.games if k not in configs]
    if missing:
        raise FitError(f"no model file for game(s) {missing[:5]} of the traces")
    used = {k: configs[k] for k in traces.games}
    depth = common_setting(used, "human", "depth")  # one human model for every game
    common_setting(used, "human", "robot_model")
    parts = {k: build_beta_model(sub, configs[k], theta_known=theta_known,
                                 share_beta=share_beta, prior_loc=prior_loc,
                                 prior_scale=prior_scale, num_particles=num_particles,
                                 tracker=tracker, seed=seed)
             for k, sub in traces.by_game().items()}
    return MultiGameBetaModel(traces, parts, depth=depth, theta_known=theta_known,
                              per_person=per_person, share_beta=share_beta,
                              prior_loc=prior_loc, prior_scale=prior_scale)


# ------------------------------------------------------------------ fitting
def _latent_names(model: BetaModel) -> list[str]:
    return ["log_beta_loc", "log_beta_scale", "log_beta_z"] if model.per_person else ["beta"]


def _unpack(model: BetaModel, v: torch.Tensor) -> dict:
    """Unconstrained vector(s) ``[..., dim]`` → constrained latent values."""
    if not model.per_person:
        return {"beta": v[..., 0].exp()}
    return {"log_beta_loc": v[..., 0], "log_beta_scale": v[..., 1].exp(),
            "log_beta_z": v[..., 2:]}


def _log_joint(model: BetaModel, v: torch.Tensor, *, seed: int | None = None) -> torch.Tensor:
    """log p(v, data) in unconstrained coordinates v (θ̂ summed out; Jacobians included):
    the prior plus :func:`~.likelihood.group_log_likelihood`. The same density as the
    Pyro model (checked against ``TraceEnum_ELBO`` in the tests). ``seed``: the tracker's
    random numbers with ``share_beta`` (``None``: fresh ones per call)."""
    dtype = model.game.dtype
    loc = torch.tensor(model.prior_loc, dtype=dtype)
    scale = torch.tensor(model.prior_scale, dtype=dtype)
    lat = _unpack(model, v)
    if model.per_person:
        lp = dist.Normal(loc, scale).log_prob(v[0])
        lp = lp + dist.HalfNormal(torch.tensor(model.hyper_scale, dtype=dtype)).log_prob(
            lat["log_beta_scale"]) + v[1]  # |d s / d log s| = s
        lp = lp + dist.Normal(0.0, 1.0).log_prob(v[2:]).sum()
    else:
        lp = dist.Normal(loc, scale).log_prob(v[0])  # LogNormal(β) · β = Normal(log β)
    beta = model.beta_per_trace(lat)
    # the latents (and the prior) stay on the CPU; the likelihood runs on the game's device
    return lp + group_log_likelihood(model, beta, seed=seed).sum().to(lp.device)


def _optimise(model: BetaModel, guide, *, num_steps: int, lr: float, progress) -> list[float]:
    from pyro.infer import SVI, Trace_ELBO, TraceEnum_ELBO
    from pyro.optim import ClippedAdam

    # θ̂ is summed out exactly by TraceEnum_ELBO; observed (theta_known) nothing is left to
    # enumerate and the plain ELBO is the same objective
    # (the exact model sums θ̂ out inside its factor: nothing to enumerate either)
    plain = (model.theta_known or getattr(model, "lik", None) is not None
             or getattr(model, "factor_only", False))
    elbo = Trace_ELBO() if plain else TraceEnum_ELBO(max_plate_nesting=2)
    optim = ClippedAdam({"lr": lr, "lrd": 0.02 ** (1 / max(num_steps, 1)), "clip_norm": 10.0})
    svi = SVI(model, guide, optim, elbo)
    losses = []
    for i in range(num_steps):
        losses.append(float(svi.step()))
        if not math.isfinite(losses[-1]):
            raise FitError(f"the loss became {losses[-1]} at step {i}; try a smaller lr")
        if progress is not None:
            progress(i + 1, num_steps, losses[-1])
    return losses


def _grad(f, v: torch.Tensor) -> torch.Tensor:
    x = v.detach().clone().requires_grad_(True)
    return torch.autograd.grad(f(x), x)[0]


def _hessian(f, v: torch.Tensor, h: float = 2e-2) -> torch.Tensor:
    """Hessian by central differences of autograd gradients (error O(h²)); cheaper than
    double backward through the planner and the tracker."""
    cols = []
    for j in range(v.shape[0]):
        e = torch.zeros_like(v)
        e[j] = h
        cols.append((_grad(f, v + e) - _grad(f, v - e)) / (2 * h))
    H = torch.stack(cols, 1)
    return (H + H.T) / 2


def _newton(model: BetaModel, v: torch.Tensor, *, delta: bool, steps: int = 8):
    """Newton's method on a log density in the unconstrained coordinates v.

    ``delta=False``: log p(v, data) (the density of log β, Jacobians included: the Laplace
    approximation's mode). ``delta=True``: the AutoDelta objective, the density of the
    constrained values (β rather than log β). Returns ``(v, Hessian, converged)``.
    """
    jac = 1 if model.per_person else 0  # the coordinate that is a log

    def f(x):
        lp = _log_joint(model, x)
        return lp - x[jac] if delta else lp

    v = v.detach().clone()
    H = None
    with torch.no_grad():
        fv = float(f(v))
    for _ in range(steps):
        g = _grad(f, v)
        H = _hessian(f, v)
        try:
            torch.linalg.cholesky(-H.double())
            step = torch.linalg.solve(-H.double(), g.double()).to(v.dtype)
        except RuntimeError:
            return v, H, False
        if not bool(torch.isfinite(step).all()):
            return v, H, False
        step = step.clamp(-1.0, 1.0)
        for _ in range(20):  # backtracking: never accept a step that lowers f
            with torch.no_grad():
                f_new = float(f(v + step))
            if f_new >= fv - 1e-9 * abs(fv):
                break
            step = step / 2
        else:
            break
        v, fv = v + step, f_new
        if float(step.abs().max()) < 1e-6:
            break
    H = _hessian(f, v)
    try:
        torch.linalg.cholesky(-H.double())
    except RuntimeError:
        return v, H, False
    return v, H, True


def _interval_normal(mu: float, sd: float) -> tuple[float, float, float, float]:
    """(median, mean, lo, hi) of β = exp(u), u ~ N(mu, sd²)."""
    return (math.exp(mu), math.exp(mu + sd * sd / 2), math.exp(mu - _Z90 * sd),
            math.exp(mu + _Z90 * sd))


#: how far (nats) the log density at an end of the 90% Laplace interval may differ from the
#: Gaussian's fall of z²/2 = 1.35 before a fit notes that the posterior is far from Gaussian
GAUSSIAN_SLACK = 0.5


def _gaussian_note(log_density, u: float, sd: float) -> list[str]:
    """``[note]`` when the posterior of u = log β is far from the Gaussian N(u, sd²) of the
    Laplace interval, else ``[]``: log p at the interval's ends u ∓ z·sd (z = Φ⁻¹(0.95))
    lies below log p(u) by z²/2 for a Gaussian; a fall more than :data:`GAUSSIAN_SLACK`
    nats off at either end is noted. ``log_density(v [1]) → 0-d``."""
    with torch.no_grad():
        lp = [float(log_density(torch.tensor([x], dtype=torch.float64)))
              for x in (u - _Z90 * sd, u, u + _Z90 * sd)]
    fall = (lp[1] - lp[0], lp[1] - lp[2])
    gauss = _Z90 * _Z90 / 2
    if all(math.isfinite(f) and abs(f - gauss) <= GAUSSIAN_SLACK for f in fall):
        return []
    return [f"the posterior of log β is far from Gaussian: at the ends of the 90% interval "
            f"its log density lies {fall[0]:.2f} (low end) and {fall[1]:.2f} (high end) nats "
            f"below the mode, a Gaussian's {gauss:.2f}; the Laplace interval is a rough "
            "guide here (--method grid or nuts gives the posterior itself)"]


def _quantiles(x: torch.Tensor) -> tuple[float, float, float, float]:
    q = torch.quantile(x.to(torch.float64), torch.tensor([0.5, 0.05, 0.95], dtype=torch.float64))
    return float(q[0]), float(x.mean()), float(q[1]), float(q[2])


def _grid_posterior(model: BetaModel, grid_size: int, width: float, progress):
    """Exact posterior of u = log β on a grid.

    A first grid spans prior mean ± width · prior sd; a second grid of the same size then
    spans the region holding all but e⁻³⁰ of the first grid's posterior mass (plus one
    step either side). With hundreds of traced steps the posterior of log β is far
    narrower than the prior (sd ≈ 0.04 at β = 2 with 2000 steps), so the first grid alone
    would put about one point per posterior sd and blur the quantiles.
    """
    mu, sd = model.prior_loc, model.prior_scale
    u = torch.linspace(mu - width * sd, mu + width * sd, grid_size, dtype=torch.float64)
    logp, tables = _grid_eval(model, u, progress, done=0, total=2 * grid_size)
    keep = (logp >= logp.max() - 30).nonzero().squeeze(-1)
    lo, hi = max(int(keep[0]) - 1, 0), min(int(keep[-1]) + 1, grid_size - 1)
    u = torch.linspace(float(u[lo]), float(u[hi]), grid_size, dtype=torch.float64)
    logp, tables = _grid_eval(model, u, progress, done=grid_size, total=2 * grid_size)
    du = float(u[1] - u[0])
    dens = torch.softmax(logp, 0) / du  # density of log β
    return u, dens, logp, tables  # tables [g, trace, Θ]


def _grid_eval(model: BetaModel, u: torch.Tensor, progress, *, done: int, total: int):
    """log p(u, data) at every grid point (θ̂ summed out) and the per-trace tables."""
    mu, sd = model.prior_loc, model.prior_scale
    logp = torch.empty(u.shape[0], dtype=torch.float64)
    tables = []
    for i, ui in enumerate(u.tolist()):
        beta = math.exp(ui)
        # a shared β re-runs the tracker at every point, with the same random numbers
        # (the deterministic density NUTS and MAP use, not fresh noise per point)
        tab = model.log_lik_table(beta if not model.share_beta else
                                  torch.tensor(beta, dtype=model.game.dtype),
                                  seed=model.settings.seed if model.share_beta else None)
        tables.append(tab)
        prior = dist.Normal(torch.tensor(mu, dtype=torch.float64), sd).log_prob(torch.tensor(ui))
        logp[i] = prior + model.log_marginal(tab).sum().double()
        if progress is not None:
            progress(done + i + 1, total, None)
    return logp, torch.stack(tables)


def _grid_quantile(u: torch.Tensor, dens: torch.Tensor, q: float) -> float:
    du = float(u[1] - u[0])
    cdf = torch.cumsum(dens * du, 0)
    cdf = cdf - 0.5 * dens * du  # midpoint rule: cdf at the grid points
    i = int(torch.searchsorted(cdf, torch.tensor(q, dtype=cdf.dtype)).clamp(1, len(u) - 1))
    c0, c1 = float(cdf[i - 1]), float(cdf[i])
    w = 0.0 if c1 == c0 else (q - c0) / (c1 - c0)
    return float(u[i - 1] + w * (u[i] - u[i - 1]))


def _all_optimal(model: BetaModel, beta_trace) -> tuple[bool, float]:
    """Is every recorded action optimal under the fitted model? Then the likelihood never
    decreases in β (it rises towards its limit, or is flat where the actions tie), and no
    finite β maximises it.

    Optimal means Qᵈ(s, b_H, a_H, a_R, θ) within round-off (10³ ulps of max_a Qᵈ) of the
    best action's, in Q rather than in log π_H (a gap in log π_H scales with the fitted
    β, which the prior holds finite). Checked per trace under the known θ̂, or under some
    θ of positive prior probability, at the point estimate.

    Returns:
        ``(flag, fraction of the recorded steps whose action is optimal)`` (for the θ
        that makes the most of them optimal, per trace).
    """
    if hasattr(model, "all_optimal"):  # the exact model checks its packed moves
        return model.all_optimal(beta_trace)
    with torch.no_grad():
        beta = beta_trace  # on the game's device (the latents may be on the CPU)
        if isinstance(beta, torch.Tensor):
            beta = beta.to(model.game.device)
        b_h = model.beliefs(beta, seed=model.settings.seed)
        if isinstance(beta, torch.Tensor) and beta.dim() == 1:
            beta = beta[:, None].expand(model.num_traces, model.num_steps)
        q = model.planner.evaluate(model.states, b_h, beta).q  # [trace, time, AH, AR, Θ]
        idx = model.actions_r[..., None, None, None].expand(*q.shape[:-2], 1, q.shape[-1])
        q = q.gather(-2, idx).squeeze(-2)  # [trace, time, AH, Θ]
        chosen = q.gather(-2, model.actions_h[..., None, None].expand(
            *q.shape[:-2], 1, q.shape[-1])).squeeze(-2)  # [trace, time, Θ]
        offered = model.game.action_mask_h
        if offered is not None:  # the best among the actions the state offers
            q = q.masked_fill(~offered[model.states][..., None], -math.inf)
        best = q.amax(-2)
        tol = 1e3 * torch.finfo(q.dtype).eps * best.abs().clamp_min(1.0)
        opt = (chosen >= best - tol) & model.mask[..., None]  # [trace, time, Θ]
        n_opt = opt.sum(1)  # [trace, Θ]
        steps = model.mask.sum(1)  # [trace]
        if model.theta_known:
            n = n_opt.gather(-1, model.theta[:, None]).squeeze(-1)
        else:
            n = n_opt.masked_fill(~(model.game.prior > 0), -1).amax(-1)
        frac = float(n.sum()) / max(int(steps.sum()), 1)
        return bool((n == steps).all()), frac


def fit_beta(traces: TraceSet, cfg: ModelConfig, *, method: str = "map",
             theta_known: bool = False, per_person: bool = False, share_beta: bool = False,
             prior_loc: float = 0.0, prior_scale: float = 1.0, num_steps: int | None = None,
             lr: float = 0.05, num_particles: int | None = None,
             tracker: TrackerSettings | str | None = None, grid_size: int | None = None,
             grid_width: float = 5.0, num_draws: int = 1000, seed: int = 0,
             progress: Callable[[int, int, float | None], None] | None = None,
             model: BetaModel | None = None, num_warmup: int = 500, num_samples: int = 500,
             num_chains: int = 4, tracker_seeds: int | None = None) -> FitResult:
    """Fit β (and θ̂) to traces (docs/model.md §7).

    Args:
        traces: validated traces (:func:`~.traces.read_traces`).
        cfg: the model file (game, the human's depth, default robot/tracker settings).
        method: ``"map"`` (AutoDelta), ``"svi"`` (AutoNormal), ``"grid"`` (exact 1-D) or
            ``"nuts"`` (Pyro's NUTS on the unconstrained latents, θ̂ summed out).
        theta_known: use the traces' recorded θ̂ instead of inferring it.
        per_person: one β per person, hierarchical prior (MAP/SVI only).
        share_beta: the robot's model of the human has the human's β (β_R = β).
        prior_loc, prior_scale: μ₀, σ₀ of the LogNormal prior of β.
        num_steps: optimisation steps (default 100 for MAP, 400 for SVI).
        lr: Adam learning rate (decayed 50× over the run). (Neither is used by the MAP of
            one shared β, ``share_beta`` without ``per_person``: a Newton–secant search
            on log β through the tracker, :func:`_fit_shared_map`.)
        num_particles: N_b of the fit's tracker (default: the traces' recorded N_b, else
            the model file's).
        tracker: the fit's tracker: ``None`` the model file's ``[tracker]`` (rejuvenation,
            κ, particles, prior; :func:`~.model.tracker_settings`), ``"exact"`` (b_H = b_R
            exactly), or full :class:`~.model.TrackerSettings` (overrides
            ``num_particles``).
        grid_size, grid_width: grid points (default 201; 41 with ``share_beta``) over
            prior mean ± width · prior sd of log β.
        num_draws: posterior draws kept in the result.
        seed: seeds the tracker and the draws.
        progress: ``progress(step, total, loss)`` after every optimisation step / grid point.
        model: reuse an already built :class:`~.model.BetaModel` (its tracker run).
        num_warmup, num_samples, num_chains: NUTS warm-up steps, draws kept per chain and
            chains (run one after the other).
        tracker_seeds: K tracker seeds (seed, …, seed + K − 1) of the tracker's
            Monte-Carlo error at the estimate (:mod:`.methods.mc_error`; default
            :data:`~.methods.mc_error.DEFAULT_TRACKER_SEEDS`); nothing is re-run when the
            likelihood needs no tracker.

    ``traces`` may span several games (each trace's ``model``); ``cfg`` is then
    ``{game key: ModelConfig}``: one likelihood, one posterior across the games — the
    exact tracker-free one when no game needs the tracker (depth 0, |Θ| = 1 or a
    one-action robot), else the sum of each game's tracker likelihood
    (:class:`~.model.MultiGameBetaModel`). With ``per_person`` and ``method="map"`` on the
    exact depth-0 path the population (m, log s) is fitted by empirical Bayes
    (:mod:`.hierarchical`).
    Returns:
        :class:`FitResult`.
    """
    if method not in METHODS:
        raise FitError(f"method must be one of {METHODS}, got {method!r}")
    if method == "grid" and per_person:
        raise FitError("the grid method is one-dimensional: it cannot fit a per-person β "
                       "(use --method map or svi)")
    if method == "nuts" and num_samples < MIN_NUTS_SAMPLES:
        raise FitError(f"NUTS needs at least {MIN_NUTS_SAMPLES} draws per chain for R̂ and "
                       f"the ESS (--num-samples), got {num_samples}")
    t0 = time.perf_counter()
    with flush_denormal():
        if model is None:
            model = build_beta_model(traces, cfg, theta_known=theta_known, per_person=per_person,
                                     share_beta=share_beta, prior_loc=prior_loc,
                                     prior_scale=prior_scale, num_particles=num_particles,
                                     tracker=tracker, seed=seed)
        nuts = {"num_warmup": num_warmup, "num_samples": num_samples, "num_chains": num_chains}
        result = _fit(model, method, num_steps=num_steps, lr=lr, grid_size=grid_size,
                      grid_width=grid_width, num_draws=num_draws, seed=seed, progress=progress,
                      nuts=nuts)
    result.config = cfg if isinstance(cfg, ModelConfig) else None
    result.trace_ids = traces.ids
    if getattr(model, "lik", None) is not None:  # the exact, tracker-free likelihood
        result.notes.append(f"exact likelihood without a tracker: {model.reason}")
        result.diagnostics["likelihood"] = "exact"
        result.settings["models"] = list(traces.games)
    # a fit's result is on the CPU, whatever device the likelihood ran on
    result._data = tuple(x.cpu() for x in (model.states, model.actions_r, model.actions_h,
                                           model.mask))
    br = model.beta_r
    result.settings.update({
        "theta_known": model.theta_known, "per_person": model.per_person,
        "share_beta": model.share_beta, "prior_loc": model.prior_loc,
        "prior_scale": model.prior_scale, "depth": model.planner.depth,
        "beta_r": float(br[0]) if bool((br == br[0]).all()) else None,
        "num_particles": model.settings.num_particles, "kappa": model.settings.kappa,
        "tracker": describe_tracker(model), "num_traces": model.num_traces,
        "num_steps": int(model.mask.sum()), "seed": seed,
    })
    if model.tracker_ess is not None and bool(torch.isfinite(model.tracker_ess).any()):
        ess = model.tracker_ess[model.mask]
        result.diagnostics.update({"tracker_ess_mean": float(ess.mean()),
                                   "tracker_ess_min": float(ess.min())})
    from .methods.mc_error import DEFAULT_TRACKER_SEEDS

    k = DEFAULT_TRACKER_SEEDS if tracker_seeds is None else tracker_seeds
    if k < 1:
        raise FitError(f"tracker_seeds must be ≥ 1, got {k}")
    with flush_denormal():
        result.tracker, result.tracker_mc = _beta_tracker_mc(model, result, k)
    result.seconds = time.perf_counter() - t0
    result.diagnostics["seconds"] = result.seconds
    return result


def _beta_tracker_mc(model: BetaModel, result: FitResult, k: int) -> tuple[str, dict]:
    """(the tracker's description, its Monte-Carlo error over ``k`` seeds at the estimate):
    :func:`~.methods.mc_error.tracker_mc_error` on β (log β's posterior variance: the
    Laplace one for MAP, the draws' otherwise); per person, the log-likelihood's spread
    at the per-person estimates only."""
    from .beta_likelihood import BetaModelLikelihood, has_tracker
    from .methods import Objective
    from .methods.mc_error import log_lik_spread, tracker_mc_error
    from .params import Prior

    lik = BetaModelLikelihood(model)
    base = model.settings.seed
    seeds = [base + i for i in range(k)]
    if model.per_person:
        beta = torch.tensor([result.person_beta[p]["beta"] for p in model.person_names],
                            dtype=lik.dtype)[model.person_index]
    else:
        beta = torch.tensor(result.beta, dtype=lik.dtype)
    if not has_tracker(model):  # deterministic: every seed gives the same likelihood
        out = log_lik_spread(lik.tracker_log_lik({"beta": beta}, seeds[:1]).expand(k, -1),
                             seeds)
        out["params_sd"] = {"beta": 0.0 if k > 1 else None}
        return lik.tracker_description, out
    if model.per_person:
        out = log_lik_spread(lik.tracker_log_lik({"beta": beta}, seeds), seeds)
        out["params_sd"] = {"beta": None}
        return lik.tracker_description, out
    obj = Objective(lik, {"beta": Prior("LogNormal", model.prior_loc, model.prior_scale)},
                    seed=base)
    d = result.diagnostics
    if result.method == "map" and d.get("laplace_sd"):
        var = float(d["laplace_sd"][0]) ** 2
    else:
        var = float(result.draws["log_beta"].double().var())
    point = torch.tensor([math.log(result.beta)], dtype=torch.float64)
    cov = torch.tensor([[var]], dtype=torch.float64)
    return lik.tracker_description, tracker_mc_error(obj, point, cov, seeds)


@dataclass
class _Posterior:
    """What one method found, before the summary common to all methods.

    ``draws_u`` are draws of the unconstrained latents ``[draw, dim]`` (chain-major for
    NUTS); ``point_trace`` is β per trace (or the shared β) at the point estimate."""

    point: float
    mean: float
    lo: float
    hi: float
    draws_u: torch.Tensor
    theta_post: torch.Tensor
    point_trace: object
    v_point: torch.Tensor | None = None
    diag: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    elbo: list = field(default_factory=list)
    grid: tuple | None = None


def _fit(model: BetaModel, method: str, *, num_steps, lr, grid_size, grid_width, num_draws,
         seed, progress, nuts=None) -> FitResult:
    """One fit: the method's posterior (:func:`_fit_grid`, :func:`_fit_optimised`,
    :func:`_fit_nuts`), then the summary common to all (:func:`_result`)."""
    g = torch.Generator().manual_seed(seed)
    if method == "grid":
        post = _fit_grid(model, g, size=grid_size or (41 if model.share_beta else 201),
                         width=grid_width, num_draws=num_draws, progress=progress)
    elif method == "nuts":
        post = _fit_nuts(model, g, seed=seed, progress=progress, **(nuts or {}))
    else:
        post = _fit_optimised(model, method, g, num_steps=num_steps, lr=lr,
                              num_draws=num_draws, seed=seed, progress=progress)
    return _result(model, method, post)


def _fit_grid(model: BetaModel, g: torch.Generator, *, size: int, width: float,
              num_draws: int, progress) -> _Posterior:
    """The exact 1-D posterior of log β on a grid (:func:`_grid_posterior`): median,
    mean, 5–95 % quantiles, draws from the grid and the θ̂ posterior integrated over it."""
    u, dens, logp, tables = _grid_posterior(model, size, width, progress)
    du = float(u[1] - u[0])
    mass = dens * du
    edge = float(mass[:max(1, size // 40)].sum() + mass[-max(1, size // 40):].sum())
    notes = []
    if edge > 1e-3:
        notes.append(f"{edge:.2%} of the posterior mass lies at the ends of the log-β grid; "
                     "widen it (grid_width) for an accurate interval")
    med = math.exp(_grid_quantile(u, dens, 0.5))
    lo, hi = math.exp(_grid_quantile(u, dens, 0.05)), math.exp(_grid_quantile(u, dens, 0.95))
    idx = torch.multinomial(mass, num_draws, replacement=True, generator=g)
    jitter = (torch.rand(num_draws, generator=g, dtype=torch.float64) - 0.5) * du
    theta_post = (mass[:, None, None] * model.theta_posterior(tables.double()).cpu()).sum(0)
    diag = {"grid_size": size, "grid_log_beta": [float(u[0]), float(u[-1])],
            "grid_edge_mass": edge}
    return _Posterior(point=med, mean=float((mass * u.exp()).sum()), lo=lo, hi=hi,
                      draws_u=(u[idx] + jitter)[:, None], theta_post=theta_post,
                      point_trace=med, diag=diag, notes=notes, grid=(u, dens))


def _fit_optimised(model: BetaModel, method: str, g: torch.Generator, *, num_steps, lr,
                   num_draws, seed, progress) -> _Posterior:
    """MAP (AutoDelta, then the Laplace approximation on the unconstrained latents) or
    SVI (AutoNormal) on the enumerated Pyro model."""
    from . import hierarchical

    if method == "map" and hierarchical.applies(model):
        return _fit_per_person_map(model, g, num_draws=num_draws, progress=progress)
    if (method == "map" and model.share_beta and not model.per_person
            and getattr(model, "lik", None) is None
            and not getattr(model, "factor_only", False)):  # β through the tracker
        return _fit_shared_map(model, g, num_draws=num_draws, progress=progress)
    steps = num_steps or (100 if method == "map" else 400)
    v0 = _exact_newton_start(model) if method == "map" else None
    if (v0 is None and method == "map" and not model.per_person and not model.share_beta
            and getattr(model, "lik", None) is None and not num_steps
            and not getattr(model, "factor_only", False)):
        # one β, the tracker run once (not at β): the log-β density is a deterministic
        # function of one variable; a scan and Newton find its mode in ~30 planner passes
        # instead of Adam's hundred steps (and the optimiser's import)
        v0 = torch.tensor([_scan_newton(model)[0]], dtype=model.game.dtype)
    if v0 is not None:  # the exact one-β objective: Newton's mode, no Adam needed
        sd0, elbo = None, []
    else:
        v0, sd0, elbo = _run_autoguide(model, method, steps=steps, lr=lr, seed=seed,
                                       progress=progress)
    diag: dict = {"elbo_final": elbo[-1] if elbo else None}
    notes: list[str] = []
    if method == "map" and model.per_person:
        notes.append("per-person MAP by Adam on the joint mode in the non-centred "
                     "coordinates (the likelihood needs the planner or the tracker): the "
                     "population location exp(m) is poorly determined there; the "
                     "per-person β are the reliable part (docs/datasets.md)")
    if method == "map":
        v_hat, v, cov = _laplace(model, v0, notes)
        draws_u = _mvn_draws(v.double(), cov.double(), num_draws, g)
        sd = math.sqrt(float(cov[0, 0]))
        diag["laplace_sd"] = cov.diagonal().sqrt().tolist()
        diag["beta_density_mode"] = math.exp(float(v_hat[0]))
        point_trace = model.beta_per_trace(_unpack(model, v))
        point, mean, lo, hi = _interval_normal(float(v[0]), sd)
        if not model.per_person:
            notes.extend(_gaussian_note(lambda x: _log_joint(model, x), float(v[0]), sd))
    else:
        v_hat = v0
        draws_u = v0.double() + sd0.double() * torch.randn(num_draws, v0.shape[0], generator=g,
                                                          dtype=torch.float64)
        point, mean, lo, hi = _interval_normal(float(v0[0]), float(sd0[0]))
        point_trace = model.beta_per_trace(_unpack(model, v0))
        diag["guide_sd"] = sd0.tolist()
    theta_post, is_ess = _draw_diagnostics(model, draws_u, g, method, point_trace)
    if is_ess is not None:
        diag["is_ess"], diag["is_draws"] = is_ess
    return _Posterior(point=point, mean=mean, lo=lo, hi=hi, draws_u=draws_u,
                      theta_post=theta_post, point_trace=point_trace, v_point=v_hat,
                      diag=diag, notes=notes, elbo=elbo)


def _fit_per_person_map(model: BetaModel, g: torch.Generator, *, num_draws: int,
                        progress) -> _Posterior:
    """Per-person β on the exact depth-0 likelihood: the population (m, log s) at the mode
    of its marginal posterior with the people integrated out (adaptive Gauss–Hermite),
    each person's β at her conditional mode given it; draws from the Laplace
    approximation of (m, log s) and each person's Gaussian given it
    (:mod:`.hierarchical`, where the module docstring says why not the joint mode)."""
    from .hierarchical import fit_population

    fit = fit_population(model, progress=progress)
    notes: list[str] = []
    dtype = model.game.dtype
    v = fit.v.double()
    cov = fit.cov
    if cov is None:
        notes.append("the marginal posterior of the population (m, log s) is not concave at "
                     "its mode; its interval falls back to the prior's spread")
        cov = torch.diag(torch.tensor([model.prior_scale ** 2, 1.0], dtype=torch.float64))
    if not fit.converged:
        notes.append("Newton's method on the population (m, log s) did not converge")
    ms = _mvn_draws(v, cov, num_draws, g)  # [draw, 2]: m, log s
    s = ms[:, 1].exp()
    mean, sd = fit.person_posterior(ms[:, 0], s)
    b = mean + sd * torch.randn(mean.shape, generator=g, dtype=torch.float64)
    draws_u = torch.cat([ms, (b - ms[:, :1]) / s[:, None]], 1)  # (m, log s, z)
    s_hat = math.exp(float(v[1]))
    v_hat = torch.cat([v, (fit.b.double() - v[0]) / s_hat]).to(dtype)
    point_trace = fit.b.exp()[model.person_index].to(dtype)
    diag = {"per_person_fit": "empirical Bayes: (m, log s) at the mode of their marginal "
                              "posterior, the people integrated out by adaptive "
                              "Gauss-Hermite quadrature",
            "laplace_sd": cov.diagonal().sqrt().tolist(), "population_newton_steps": fit.steps,
            "log_beta_scale": s_hat}
    # θ̂ at the point estimate; no importance-sampling ESS: with 2 + P latents it is not
    # informative from a few dozen draws (and would cost 2 likelihoods per draw)
    with torch.no_grad():
        theta_post = model.theta_posterior(model.log_lik_table(point_trace))
    _, mean_b, lo, hi = _interval_normal(float(v[0]), math.sqrt(float(cov[0, 0])))
    return _Posterior(point=math.exp(float(v[0])), mean=mean_b, lo=lo, hi=hi,
                      draws_u=draws_u, theta_post=theta_post, point_trace=point_trace,
                      v_point=v_hat, diag=diag, notes=notes)


def _fit_shared_map(model: BetaModel, g: torch.Generator, *, num_draws: int, progress,
                    max_evals: int = 20) -> _Posterior:
    """MAP of one β shared by the human and the robot's model of her (β_R = β), through
    the tracker, and its Laplace interval.

    With the tracker's random numbers held fixed (``model.settings.seed``, common random
    numbers, as for NUTS and the grid) the log posterior density of u = log β,
    F(u) = log p(u, data), is a deterministic function of u, smooth
    but for small jumps where a resampling ancestor flips (≈ 0.1 nats, F′ by ≈ 1–3, on
    ChefWorld 4 × 3 with 10 × 200 steps: the mode is defined to ≈ 5 % of the posterior
    sd, the precision the search stops at), and its derivative F′(u) comes from one
    backward pass through the planner and the tracker.
    The mode is the root of F′, found by safeguarded Newton–secant steps
    (:func:`_maximise_1d`: each step takes one gradient; the curvature is the secant
    slope of the last two gradients) from the mode of the cheap model with β_R fixed at
    the traces' recorded value (:func:`_shared_start`). The Laplace approximation is
    N(û, (−F″(û))⁻¹) centred at that mode (as for every MAP: the point is the centre of its
    interval), F″ by central differences of gradients over ± half a posterior sd (two more
    passes). On ChefWorld 4 × 3, 10 traces × 200 steps: 3–5 passes through the tracker
    instead of an optimiser's hundred."""
    seed = model.settings.seed
    dtype = model.game.dtype

    def f(x):
        return _log_joint(model, x, seed=seed).reshape(())  # log-β density, [1] → 0-d

    losses: list[float] = []

    def value_and_grad(u: float) -> tuple[float, float]:
        x = torch.tensor([u], dtype=dtype, requires_grad=True)
        fx = f(x)
        (gx,) = torch.autograd.grad(fx, x)
        losses.append(-float(fx.detach()))
        if progress is not None:
            progress(len(losses), max_evals, losses[-1])
        return float(fx.detach()), float(gx[0])

    notes: list[str] = []
    u0, h0 = _shared_start(model)
    u_hat, ok, info = _maximise_1d(value_and_grad, u0, h0, max_evals=max_evals)
    if not ok:
        notes.append(f"the shared-β MAP search did not converge in {info['evals']} gradient "
                     f"evaluations (last step {info['step']:.3g}); the estimate is its last "
                     "iterate")
    v_hat = torch.tensor([u_hat], dtype=dtype)
    # central differences over ± half the sd (at least 0.02): wider than the jumps of F′
    h = min(max(0.5 / math.sqrt(-info["curvature"]), 0.02), 0.5)
    H = _hessian(lambda x: _log_joint(model, x, seed=seed), v_hat, h=h)
    if progress is not None:  # done: the search's gradients and the curvature's two
        progress(len(losses) + 2, len(losses) + 2, losses[-1] if losses else None)
    if bool(torch.isfinite(H).all()) and float(H[0, 0]) < 0:
        cov = torch.linalg.inv(-H.double())
    else:
        notes.append("the log posterior is not concave at the mode; the interval falls "
                     "back to the prior's spread")
        cov = torch.eye(1, dtype=torch.float64) * model.prior_scale ** 2
    sd = math.sqrt(float(cov[0, 0]))
    draws_u = u_hat + sd * torch.randn(num_draws, 1, generator=g, dtype=torch.float64)
    _, mean, lo, hi = _interval_normal(u_hat, sd)
    notes.extend(_gaussian_note(lambda x: _log_joint(model, x, seed=seed), u_hat, sd))
    point_trace = model.beta_per_trace(_unpack(model, v_hat))
    with torch.no_grad():
        theta_post = model.theta_posterior(model.log_lik_table(point_trace, seed=seed))
    diag = {"elbo_final": losses[-1] if losses else None, "laplace_sd": [sd],
            "start_log_beta": u0, "gradient_evaluations": info["evals"] + 2,
            "tracker_seed": seed}
    return _Posterior(point=math.exp(u_hat), mean=mean, lo=lo, hi=hi, draws_u=draws_u,
                      theta_post=theta_post, point_trace=point_trace, v_point=v_hat,
                      diag=diag, notes=notes, elbo=losses)


def _shared_start(model: BetaModel) -> tuple[float, float | None]:
    """A start for the shared-β search: the mode of the log-β density of the same traces
    with β_R fixed at the recorded robot setting (one no-grad tracker run; each evaluation then
    costs a planner pass only): the best of a coarse scan of log β over the prior's ± 5
    sd, polished by :func:`_newton`. Returns ``(u₀, curvature F″(u₀) or None)``."""
    fixed = BetaModel(model.traces, model.planner, model.robot, tracker=model.settings,
                      beta_r=model.beta_r, theta_known=model.theta_known,
                      prior_loc=model.prior_loc, prior_scale=model.prior_scale)
    return _scan_newton(fixed)


def _scan_newton(model: BetaModel) -> tuple[float, float | None]:
    """The mode of the log-β density of a model whose tracker does not depend on β (a
    deterministic function of log β): the best of a coarse scan of log β over the prior's
    ± 5 sd, polished by :func:`_newton`. Returns ``(u₀, F″(u₀) or None)``."""
    u = torch.linspace(model.prior_loc - 5 * model.prior_scale,
                       model.prior_loc + 5 * model.prior_scale, 21, dtype=model.game.dtype)
    with torch.no_grad():
        lp = torch.stack([_log_joint(model, x.reshape(1)) for x in u])
    v0 = u[int(lp.argmax())].reshape(1)
    v, H, ok = _newton(model, v0, delta=False, steps=20)
    if ok and bool(torch.isfinite(v).all()):
        return float(v[0]), float(H[0, 0])
    return float(v0[0]), None


def _maximise_1d(value_and_grad, u0: float, h0: float | None, *, max_evals: int = 20,
                 rtol: float = 0.05, max_step: float = 1.0):
    """Maximise a 1-D function F from its derivative: safeguarded Newton–secant iteration
    on F′(u) = 0.

    ``value_and_grad(u) → (F(u), F′(u))``. The curvature c is the secant slope of the last
    two derivatives when they lie at least 0.1 local sd (s = 1/√−c) apart and the slope is
    negative; before that ``h0`` (e.g. from a cheaper model), else −1. A bracket [lo, hi]
    with F′(lo) > 0 > F′(hi) is kept; a Newton step leaving it bisects the bracket instead,
    and no step is longer than ``max_step``. Converged when the step is below ``rtol`` · s
    or the bracket is narrower than 2 ``rtol`` · s: F need be smooth only on the scale of
    s (the shared-β objective with fixed tracker randomness jumps by ~0.1 nats where a
    resampling ancestor flips). Returns ``(u, converged, {"evals": n, "step": last
    step})``.
    """
    lo, hi = -math.inf, math.inf
    curv = h0 if (h0 is not None and h0 < 0) else -1.0
    u, prev, step = float(u0), None, math.inf
    for n in range(1, max_evals + 1):
        _, gu = value_and_grad(u)
        if not math.isfinite(gu):
            return u, False, {"evals": n, "step": step, "curvature": curv,
                              "reason": "non-finite gradient"}
        if gu > 0:
            lo = max(lo, u)
        else:
            hi = min(hi, u)
        if prev is not None and abs(u - prev[0]) >= 0.1 / math.sqrt(-curv):
            slope = (gu - prev[1]) / (u - prev[0])
            if slope < 0:
                curv = slope
        sd = 1.0 / math.sqrt(-curv)
        step = max(-max_step, min(max_step, -gu / curv))
        new = u + step
        if not lo < new < hi and math.isfinite(lo) and math.isfinite(hi):
            new = 0.5 * (lo + hi)  # (a step follows F′'s sign: only a finite side is left)
            step = new - u
        prev = (u, gu)
        if abs(step) < rtol * sd or hi - lo < 2 * rtol * sd:
            return new, True, {"evals": n, "step": step, "curvature": curv}
        u = new
    return u, False, {"evals": max_evals, "step": step, "curvature": curv}


def _exact_newton_start(model: BetaModel):
    """The AutoDelta mode of one β on the exact, tracker-free likelihood (deterministic and
    smooth in log β) by Newton's method from the prior median, or ``None`` (then Adam
    runs as for every other model) when that does not converge to a maximum."""
    if model.per_person or getattr(model, "lik", None) is None:
        return None
    v0 = torch.tensor([model.prior_loc], dtype=model.game.dtype)
    v, _, ok = _newton(model, v0, delta=True, steps=40)
    return v if ok and bool(torch.isfinite(v).all()) else None


def _run_autoguide(model: BetaModel, method: str, *, steps: int, lr: float, seed: int,
                   progress):
    """Adam on the ELBO of an AutoDelta (``map``) or AutoNormal (``svi``) guide (θ̂ summed
    out by ``TraceEnum_ELBO``). Returns (unconstrained location ``[dim]``, scale ``[dim]``
    or ``None``, the loss per step)."""
    import pyro
    from pyro.infer.autoguide import AutoDelta, AutoNormal, init_to_median

    dtype = model.game.dtype
    pyro.set_rng_seed(seed % 2**32)  # NumPy takes seeds in [0, 2**32)
    with pyro.get_param_store().scope():
        blocked = pyro.poutine.block(model, hide=["theta"])
        if method == "map":
            guide = AutoDelta(blocked, init_loc_fn=init_to_median)
        else:
            guide = AutoNormal(blocked, init_loc_fn=init_to_median, init_scale=0.1)
        elbo = _optimise(model, guide, num_steps=steps, lr=lr, progress=progress)
        names = _latent_names(model)
        if method == "map":
            med = guide.median()
            return (torch.cat([_to_unconstrained(n, med[n]).reshape(-1) for n in names]),
                    None, elbo)
        locs, scales = [], []
        for n in names:
            lc, sc = guide._get_loc_and_scale(n)
            locs.append(lc.detach().reshape(-1))
            scales.append(sc.detach().reshape(-1))
        return torch.cat(locs).to(dtype), torch.cat(scales).to(dtype), elbo


def _laplace(model: BetaModel, v0: torch.Tensor, notes: list):
    """The MAP estimate and the Laplace approximation N(v, (−H)⁻¹) of the posterior of the
    unconstrained latents. Returns ``(v̂, v, cov)``: the mode of the constrained density
    (the point estimate), the mode of the log-β density and the covariance."""
    dtype = model.game.dtype
    dim = v0.shape[0]
    if model.share_beta:
        # the objective is stochastic (the tracker re-runs): keep Adam's mode and take the
        # Laplace Hessian with the tracker's randomness held fixed
        v, H, ok = v0, _fixed_hessian(model, v0), True
    else:
        # polish Adam's AutoDelta mode with Newton steps on the same objective, then find
        # the mode of the log-β density for the Laplace approximation
        v_d, _, ok_d = _newton(model, v0, delta=True)
        if ok_d:
            v0 = v_d
        else:
            notes.append("Newton polishing of the MAP failed; the estimate is Adam's")
        v, H, ok = _newton(model, v0, delta=False)
        if not ok:  # fall back to the curvature at the AutoDelta mode
            v, H = v0, _hessian(lambda x: _log_joint(model, x), v0)
            ok = True
            notes.append("Newton's method found no mode of the log-β density; the point and "
                         "the Laplace interval are at the mode of the β density instead")
    cov = None
    if ok:
        try:
            cov = torch.linalg.inv(-H)
            torch.linalg.cholesky(cov)
        except RuntimeError:
            cov = None
    if cov is None:
        notes.append("the log posterior is not concave at the mode; the interval falls "
                     "back to the prior's spread")
        v = v0
        cov = torch.eye(dim, dtype=dtype) * model.prior_scale ** 2
    return v0, v, cov


def _fit_nuts(model: BetaModel, g: torch.Generator, *, seed: int, progress,
              num_warmup: int = 500, num_samples: int = 500, num_chains: int = 4,
              ) -> _Posterior:
    """Pyro's NUTS on the unconstrained latents (log β; θ̂ summed out exactly inside the
    potential −log p(v, data), :func:`_log_joint`), ``num_chains`` chains run one after
    the other from over-dispersed starts; R̂ and bulk/tail ESS from ArviZ.

    With ``share_beta`` the tracker re-runs at every β with its random numbers held
    fixed (common random numbers), so the potential is a deterministic, smooth function
    of β, as Hamiltonian Monte Carlo needs."""
    import pyro

    from .methods.nuts import run_chain

    dtype = model.game.dtype
    dim = 1 if not model.per_person else 2 + len(model.person_names)
    fixed = model.settings.seed if model.share_beta else None

    def potential(params):
        return -_log_joint(model, params["v"], seed=fixed)

    chains, stats = [], []
    total = num_chains * (num_warmup + num_samples)
    for c in range(num_chains):
        pyro.set_rng_seed((seed * 1000 + c) % 2**32)  # NumPy takes seeds in [0, 2**32)
        start = torch.zeros(dim, dtype=dtype)
        start[0] = model.prior_loc + 0.5 * model.prior_scale * float(
            torch.randn((), generator=g, dtype=torch.float64))
        draws_c, div, step = run_chain(potential, start, num_warmup=num_warmup,
                                       num_samples=num_samples, progress=progress,
                                       done=c * (num_warmup + num_samples), total=total)
        chains.append(draws_c)
        stats.append({"divergences": div, "step_size": step})
    draws_u = torch.cat(chains)  # [chain · draw, dim], chain-major
    beta = draws_u[:, 0].exp()
    point, mean, lo, hi = _quantiles(beta)
    diag = {"num_chains": num_chains, "num_warmup": num_warmup, "num_samples": num_samples,
            "divergences": sum(s["divergences"] for s in stats),
            "step_size": [s["step_size"] for s in stats]}
    diag.update(_chain_diagnostics(torch.stack(chains)[..., 0]))
    notes = []
    if diag["r_hat"] is None:
        notes.append("R̂ needs at least 2 chains (--num-chains); none is reported")
    elif diag["r_hat"] > 1.01:
        notes.append(f"R̂ = {diag['r_hat']:.3f} > 1.01: the NUTS chains disagree; run longer")
    if diag["divergences"]:
        notes.append(f"{diag['divergences']} divergent NUTS transitions")
    sub = draws_u[torch.randperm(draws_u.shape[0], generator=g)[:64]].to(dtype)
    with torch.no_grad():
        theta_post = torch.stack([model.theta_posterior(model.log_lik_table(
            model.beta_per_trace(_unpack(model, v)), seed=fixed)) for v in sub]).mean(0)
    point_trace = model.beta_per_trace(_unpack(model, draws_u[:, :].median(0).values.to(dtype)))
    return _Posterior(point=point, mean=mean, lo=lo, hi=hi, draws_u=draws_u,
                      theta_post=theta_post, point_trace=point_trace, diag=diag, notes=notes)


def _chain_diagnostics(x: torch.Tensor) -> dict:
    """Rank-normalised split R̂ and bulk/tail ESS (ArviZ) of draws ``[chain, draw]``; R̂ is
    ``None`` with one chain (ArviZ would give NaN: it compares chains)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    arr = x.detach().cpu().numpy()
    r_hat = float(az.rhat(arr)) if arr.shape[0] > 1 else None
    return {"r_hat": r_hat, "ess_bulk": float(az.ess(arr, method="bulk")),
            "ess_tail": float(az.ess(arr, method="tail"))}


def _result(model: BetaModel, method: str, post: _Posterior) -> FitResult:
    """The :class:`FitResult` of one method's posterior: draws in named coordinates,
    per-person summaries, and the all-actions-optimal check."""
    draws = _draw_dict(model, post.draws_u)
    point, mean, lo, hi = post.point, post.mean, post.lo, post.hi
    person_beta = None
    if model.per_person:
        pop = draws["log_beta_loc"].exp()
        if method == "map" and post.v_point is not None:
            point = math.exp(float(post.v_point[0]))
        else:
            point = math.exp(float(post.draws_u[:, 0].median()))
        _, mean, lo, hi = _quantiles(pop)
        person_beta = {}
        for j, name in enumerate(model.person_names):
            qm, _, ql, qh = _quantiles(draws["beta"][:, j])
            person_beta[name] = {"beta": qm, "lo": ql, "hi": qh}
    notes = list(post.notes)
    all_opt, frac = _all_optimal(model, post.point_trace)
    post.diag["optimal_fraction"] = frac
    if all_opt:
        msg = ("every human action in the traces is optimal under the fitted model, so the "
               "likelihood never decreases as β grows (it rises towards its limit, or stays "
               "flat where the actions tie): no finite β maximises it, and "
               f"the estimate (β = {point:.3g}) is set by the prior "
               f"(LogNormal({model.prior_loc:g}, {model.prior_scale:g})), not by the data")
        notes.append(msg)
        warnings.warn(msg, RationalityUnidentifiedWarning, stacklevel=4)
    return FitResult(method=method, beta=float(point), beta_mean=float(mean),
                     beta_lo=float(lo), beta_hi=float(hi),
                     theta_posterior=post.theta_post.to("cpu", model.game.dtype).detach(),
                     trace_ids=[], draws=draws, person_beta=person_beta, elbo=post.elbo,
                     diagnostics=post.diag, all_optimal=all_opt, notes=notes, grid=post.grid)


def _to_unconstrained(name: str, value: torch.Tensor) -> torch.Tensor:
    if name in ("beta", "log_beta_scale"):
        return value.detach().log()
    return value.detach()


# (torch.distributions.MultivariateNormal would do, but its first use imports SymPy
# through torch's shape checks: about a second of start-up)
def _mvn_draws(loc: torch.Tensor, cov: torch.Tensor, n: int, g: torch.Generator
               ) -> torch.Tensor:
    """``n`` draws of N(loc, cov) ``[n, dim]``: loc + L z, L L^T = cov, z ~ N(0, I)."""
    z = torch.randn(n, loc.shape[-1], generator=g, dtype=torch.float64)
    return loc + z @ torch.linalg.cholesky(cov).T


def _mvn_log_prob(x: torch.Tensor, loc: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """log N(x | loc, cov) for x ``[n, dim]``: −½ (k log 2π + |L⁻¹(x − loc)|²) − log det L."""
    L = torch.linalg.cholesky(cov)
    white = torch.linalg.solve_triangular(L, (x - loc).T, upper=False)  # [dim, n]
    k = loc.shape[-1]
    return -0.5 * (k * math.log(2 * math.pi) + white.pow(2).sum(0)) - L.diagonal().log().sum()


def _draw_dict(model: BetaModel, draws_u: torch.Tensor) -> dict:
    if not model.per_person:
        return {"log_beta": draws_u[:, 0], "beta": draws_u[:, 0].exp()}
    lat = _unpack(model, draws_u)
    log_bp = lat["log_beta_loc"][:, None] + lat["log_beta_scale"][:, None] * lat["log_beta_z"]
    return {"log_beta_loc": draws_u[:, 0], "log_beta_scale": lat["log_beta_scale"],
            "log_beta_z": draws_u[:, 2:], "beta": log_bp.exp()}


def _fixed_hessian(model: BetaModel, v: torch.Tensor) -> torch.Tensor:
    """Hessian of log p(v, data) with the tracker's randomness held fixed (shared β)."""
    gen = model._generation + 1  # the seed the next fresh call would take, on every call
    H = _hessian(lambda x: _log_joint(model, x, seed=model.settings.seed + gen), v.detach())
    model._generation = gen  # later calls go on as after one fresh call
    return H


def _draw_diagnostics(model: BetaModel, draws_u: torch.Tensor, g: torch.Generator,
                      method: str, point_trace, k: int = 64):
    """θ̂ posterior averaged over k draws and the importance-sampling ESS of the draws
    (MAP/SVI) — or, with a shared β (every evaluation re-runs the tracker), the θ̂
    posterior at the point estimate and no IS-ESS."""
    with torch.no_grad():
        if model.share_beta:
            return model.theta_posterior(model.log_lik_table(point_trace)), None
        sub = draws_u[torch.randperm(draws_u.shape[0], generator=g)[:k]].to(model.game.dtype)
        post, logp = [], []
        for v in sub:
            tab = model.log_lik_table(model.beta_per_trace(_unpack(model, v)))
            post.append(model.theta_posterior(tab))
            logp.append(_log_joint(model, v))
        logp = torch.stack(logp).double()
    return torch.stack(post).mean(0), _kish(logp, sub, draws_u)


def _kish(logp: torch.Tensor, sub: torch.Tensor, draws_u: torch.Tensor):
    """Kish ESS of importance weights p(v, data) / q(v), q the Gaussian fitted to the
    draws (the Laplace or AutoNormal approximation)."""
    mu = draws_u.mean(0)
    cov = torch.atleast_2d(torch.cov(draws_u.T))
    lw = logp - _mvn_log_prob(sub.double(), mu, cov + 1e-12 * torch.eye(len(mu),
                                                                      dtype=mu.dtype))
    w = torch.softmax(lw, 0)
    return float(1.0 / (w * w).sum()), int(len(lw))
