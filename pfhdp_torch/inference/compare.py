"""Comparing human models fitted to the same traces by PSIS-LOO over traces (ArviZ).

"How rational is this person, and is she pedagogical?" Fit the same traces under several
human models — depth 0 / 1 / 2, one β or one per person, a soft or an argmax robot in her
planning — and compare their expected log predictive density for a *new trace*,

    elpd_loo = Σ_i log p(D_i | D_−i),

estimated by Pareto-smoothed importance sampling from the pointwise log-likelihood
log p(D_i | β⁽ˢ⁾) (θ̂ summed out) of every trace i at every posterior draw s. A trace is
the unit left out, so the comparison asks how well each model predicts another episode.

:func:`loo_inference_data` builds an ArviZ ``InferenceData`` with the ``posterior`` and
a ``log_likelihood`` group (variable ``traces``, dims ``chain, draw, trace``);
``pfhdp fit-beta --loo`` writes it as ``loo.nc``. :func:`compare_fits` loads several fit
folders and returns ArviZ's comparison table (elpd, s.e., differences and their s.e.,
stacking weights, p_loo, Pareto-k warnings); ``pfhdp compare`` prints it, and with
``--plot FILE`` / ``--json FILE`` also draws it / writes it (both checked before any fit is
read: writable, not a folder, not a file of the fits compared; written all or nothing).

The draws are the fit's: exact for ``--method grid``, approximate for MAP (Laplace) and
SVI (the Gaussian guide). ArviZ's Pareto k̂ flags traces whose importance weights are
unreliable; the printed table says how many.
"""

from __future__ import annotations

import argparse
import math
import warnings
from pathlib import Path

import torch

from ..errors import FitError
from ..outputs import atomic_write_with

__all__ = ["add_parser", "compare_fits", "compare_idata", "loo_inference_data",
           "pointwise_log_likelihood", "run", "write_loo"]


def _arviz():
    with warnings.catch_warnings():  # ArviZ announces its refactor with a FutureWarning
        warnings.simplefilter("ignore", FutureWarning)
        import arviz as az
    return az


#: the most Chebyshev intervals in log β at which the pointwise log-likelihood is
#: evaluated before it is interpolated to every posterior draw (16, 32, … up to this many
#: until the interpolant converges; :func:`pointwise_log_likelihood`)
INTERPOLATION_NODES = 128
#: largest error (nats, per trace and draw) the interpolation may make, beyond the
#: round-off of the game's dtype (16 ε |ℓ|); beyond it every draw is evaluated directly
INTERPOLATION_TOL = 1e-6


def _draw_betas(model, result, max_draws: int | None) -> torch.Tensor:
    """β of every draw at every trace, ``[draw, trace]`` (per person: the trace's person's)."""
    beta = result.draws["beta"]
    if max_draws is not None:
        beta = beta[:max_draws]
    beta = beta.double()
    if beta.dim() == 1:
        return beta[:, None].expand(-1, model.num_traces)
    return beta[:, model.person_index]


def _eval_at(model, beta_trace: torch.Tensor) -> torch.Tensor:
    """log p(D_i | β_i) ``[trace]`` at β per trace ``[trace]`` (a scalar when all equal)."""
    dtype = model.game.dtype
    b = beta_trace.to(dtype)
    if bool((b == b[0]).all()):
        b = b[0]
    return model.log_marginal(model.log_lik_table(b.to(model.game.device))).double().cpu()


def _chebyshev_interpolate(x_nodes: torch.Tensor, f_nodes: torch.Tensor, x: torch.Tensor
                           ) -> torch.Tensor:
    """Barycentric interpolation through Chebyshev points of the second kind.

    Args:
        x_nodes: the nodes ``[node, trace]`` (per trace the Chebyshev points of its
            interval, in the order x_j = mid + half · cos(jπ / n)); f_nodes: values
            ``[node, trace]``;
        x: where to interpolate, ``[draw, trace]`` (inside the interval).
    Returns:
        ``[draw, trace]``:  p(x) = Σ_j w_j f_j / (x − x_j) / Σ_j w_j / (x − x_j),
        w_j = (−1)ʲ (halved at both ends); exact at the nodes.
    """
    n = x_nodes.shape[0]
    w = torch.ones(n, dtype=x.dtype)
    w[1::2] = -1
    w[0] *= 0.5
    w[-1] *= 0.5
    d = x[..., None] - x_nodes.T  # [draw, trace, node]
    hit = d == 0
    d = torch.where(hit, torch.ones_like(d), d)
    c = w / d
    val = (c * f_nodes.T).sum(-1) / c.sum(-1)
    if bool(hit.any()):  # a draw on a node: the node's value
        j = hit.to(torch.int8).argmax(-1)  # [draw, trace]
        val = torch.where(hit.any(-1), f_nodes[j, torch.arange(x.shape[1])], val)
    return val


def pointwise_log_likelihood(model, result, *, max_draws: int | None = None,
                             interpolate: bool = True) -> torch.Tensor:
    """log p(D_i | β⁽ˢ⁾) for every posterior draw s and trace i, ``[draw, trace]``.

    Each trace's log-likelihood is a smooth function of u = log β (when the tracker does
    not re-run at β), so it is evaluated at the n + 1 Chebyshev points of the interval of
    u the draws span and interpolated to every draw (barycentric form), n = 16, 32, …
    (nested points: each doubling reuses every evaluation) until the interpolants on n
    and n/2 intervals agree at every draw to :data:`INTERPOLATION_TOL` (the usual
    estimate of the coarser one's error, so the finer one is within it). It is then
    checked once more against direct evaluation at three draws (the smallest β, the
    largest, one in between). When it does not converge within
    :data:`INTERPOLATION_NODES` intervals and a quarter of the draws' evaluations, or
    fails that check, every draw is evaluated directly, as with ``interpolate=False``
    (a likelihood with sharp features in β, e.g. a near-argmax soft robot whose
    predicted action switches as β moves, can need that; the attempt then costs at most
    a quarter more).

    Args:
        model: the fit's model (:class:`~.model.BetaModel` or
            :class:`~.exact.ExactBetaModel`), evaluated at each draw's β.
        result: the :class:`~.fit.FitResult` (its ``draws["beta"]``: ``[draw]`` or, per
            person, ``[draw, person]``).
        max_draws: use only the first draws.
    """
    with torch.no_grad():
        beta = _draw_betas(model, result, max_draws)  # [draw, trace]
        ll = None
        if (interpolate and not getattr(model, "share_beta", False)
                and float(beta.max()) > float(beta.min())):
            ll = _interpolated(model, beta)
        if ll is None:
            ll = torch.stack([_eval_at(model, beta[s]) for s in range(beta.shape[0])])
    return ll


def _interpolated(model, beta: torch.Tensor) -> torch.Tensor | None:
    """:func:`pointwise_log_likelihood` by Chebyshev interpolation in log β, or ``None``
    when it does not reach the tolerance with fewer evaluations than draws."""
    u = beta.log()
    n_draw, n_trace = u.shape
    # each trace's own interval (per person β: its person's draws), [trace]
    lo, hi = u.amin(0), u.amax(0)
    mid, half = 0.5 * (lo + hi), (0.5 * (hi - lo)).clamp_min(1e-12)
    values: dict[int, torch.Tensor] = {}  # node index on the finest grid → [trace]
    n, finest = 16, INTERPOLATION_NODES
    coarse = None
    while n <= finest and 4 * (n + 1) <= n_draw:  # at most a quarter of the draws' cost
        js = torch.arange(n + 1, dtype=torch.float64)
        x = mid + half * torch.cos(js * math.pi / n)[:, None]  # [node, trace]
        step = finest // n
        for j in range(n + 1):  # node j of n is node j·step of the finest grid
            if j * step not in values:
                values[j * step] = _eval_at(model, x[j].exp())
        f = torch.stack([values[j * step] for j in range(n + 1)])  # [node, trace]
        fine = _chebyshev_interpolate(x, f, u)
        if coarse is not None:
            tol = INTERPOLATION_TOL + 16 * torch.finfo(model.game.dtype).eps * float(
                f.abs().max())  # the direct evaluation's own round-off bounds the check
            if float((fine - coarse).abs().max()) <= tol:
                flat = u.amin(1)
                checks = sorted({int(flat.argmin()), int(flat.argmax()), n_draw // 2})
                err = max(float((_eval_at(model, beta[s]) - fine[s]).abs().max())
                          for s in checks)
                return fine if err <= tol else None
        coarse, n = fine, 2 * n
    return None


def step_log_likelihood(model, beta) -> torch.Tensor | None:
    """The per-step log predictive density at one β, ``[trace, time]`` (NaN after a
    trace's end), or ``None`` when the model does not expose its steps.

        ℓ_t = log p(a_H⁽ᵗ⁾ | a_H⁽<ᵗ⁾, β) = L_t − L_{t−1},
        L_t = log Σ_θ p(θ) Π_{u ≤ t} π_H(a_H⁽ᵘ⁾ | …, θ; β)        (θ̂ fixed where known)

    so Σ_t ℓ_t is the trace's log p(D_i | β): the per-step figure of ``pfhdp compare``
    splits each trace's gain into its steps without approximation.
    """
    from .model import theta_log_marginal

    with torch.no_grad():
        steps = _step_table(model, beta)  # [trace, time, Θ], 0 after the end
        if steps is None:
            return None
        cum = steps.cumsum(1)  # [trace, time, Θ]
        known = getattr(model, "_known_theta", None)
        T = cum.shape[1]
        prior = model.game.prior.log() if hasattr(model, "game") else None
        lt = theta_log_marginal(cum.flatten(0, 1), prior,
                                None if known is None else known.repeat_interleave(T)
                                ).view(cum.shape[0], T)
        ell = torch.diff(lt, dim=1, prepend=torch.zeros_like(lt[:, :1]))
        lengths = torch.as_tensor(model.traces.lengths, device=ell.device)
        after = torch.arange(T, device=ell.device)[None, :] >= lengths[:, None]
        return ell.double().masked_fill(after, float("nan")).cpu()


def _step_table(model, beta) -> torch.Tensor | None:
    """log π_H(a_H⁽ᵗ⁾ | …, θ; β) per trace, step and θ, ``[trace, time, theta]`` (0 after
    a trace's end), for the library's three model kinds; ``None`` for others."""
    from .exact import ExactBetaModel
    from .model import BetaModel, MultiGameBetaModel

    dtype = model.game.dtype
    b = torch.as_tensor(beta, dtype=dtype, device=model.game.device)
    if isinstance(model, ExactBetaModel):
        lik = model.lik
        ll = lik.log_pi_moves(b)  # [move, Θ]
        T = int(model.traces.lengths.max())
        out = ll.new_zeros(model.num_traces, T, ll.shape[-1])
        out[lik.packed.trace, lik.packed.step] = ll
        return out
    if isinstance(model, MultiGameBetaModel):
        return None
    if isinstance(model, BetaModel):
        lp = model.log_pi(b)  # [trace, time, Θ, AH]
        idx = model.actions_h[..., None, None].expand(*lp.shape[:-1], 1)
        return lp.gather(-1, idx).squeeze(-1) * model.mask[..., None]
    return None


#: per-trace metadata written into ``loo.nc`` (coordinates ``trace_<key>`` on ``trace``)
#: for ``pfhdp compare --group-by KEY``: these fields of a trace, then every scalar key
#: of its ``meta``
TRACE_KEYS = ("person", "model", "theta")


def trace_metadata(traces) -> dict[str, list[str]]:
    """``{key: [value per trace]}`` of the traces' grouping keys, as strings (``""``
    where a trace has none): :data:`TRACE_KEYS`, then each scalar key of ``meta``."""
    out = {k: ["" if getattr(t, k) is None else str(getattr(t, k)) for t in traces]
           for k in TRACE_KEYS}
    keys = []
    for t in traces:
        for k, v in t.meta.items():
            if isinstance(v, (str, int, float, bool)) and k not in keys and k not in out:
                keys.append(k)
    for k in keys:
        out[k] = [str(t.meta[k]) if isinstance(t.meta.get(k), (str, int, float, bool))
                  else "" for t in traces]
    return out


def _loo_groups(result, model, *, chains: int, label: str | None, max_draws: int | None,
                tracker_log_lik: torch.Tensor | None = None) -> dict:
    """The groups of a fit's LOO file as xarray Datasets (what :func:`loo_inference_data`
    wraps and :func:`write_loo` writes without importing ArviZ):

    - ``posterior``: β (and the population location per person) ``[chain, draw, …]``;
    - ``log_likelihood``: ``traces [chain, draw, trace]``, with each trace's metadata as
      coordinates ``trace_<key>`` (:func:`trace_metadata`);
    - ``point_log_likelihood``: ``steps [trace, step]``, :func:`step_log_likelihood` at
      the fit's point estimate (when the model exposes its steps);
    - ``tracker_log_likelihood``: ``traces [seed, trace]`` at the point estimate under
      several tracker seeds (when given: the tracker's Monte-Carlo error).
    """
    import numpy as np
    import xarray as xr

    ll = pointwise_log_likelihood(model, result, max_draws=max_draws)
    n_draw, shape = _chain_layout(ll.shape[0], chains)

    cd = {"chain": np.arange(chains), "draw": np.arange(n_draw)}
    trace_ids = list(result.trace_ids)
    beta = result.draws["beta"]
    post = {"beta": (("chain", "draw"), shape(beta))}
    pcoords = dict(cd)
    if beta.dim() == 2:
        post["beta"] = (("chain", "draw", "person"), shape(beta))
        post["log_beta_loc"] = (("chain", "draw"), shape(result.draws["log_beta_loc"]))
        pcoords["person"] = list(model.person_names)
    s = result.settings
    attrs = {"label": label or "", "method": result.method, "inference_library": "pyro",
             "depth": int(s.get("depth", -1)), "per_person": int(bool(s.get("per_person"))),
             "robot_model": str(s.get("robot_model", "")),
             "likelihood": str(result.diagnostics.get("likelihood", "tracker"))}
    meta = trace_metadata(model.traces)
    lcoords = {**cd, "trace": trace_ids,
               **{f"trace_{k}": ("trace", v) for k, v in meta.items()}}
    groups = {
        "posterior": xr.Dataset(post, coords=pcoords, attrs=attrs),
        "log_likelihood": xr.Dataset({"traces": (("chain", "draw", "trace"), shape(ll))},
                                     coords=lcoords, attrs=attrs),
    }
    # per-step log predictive at the point estimate (per person: each person's median β)
    point = (torch.tensor(float(result.beta)) if beta.dim() == 1
             else beta.double()[:, model.person_index].median(0).values)
    steps = step_log_likelihood(model, point)
    if steps is not None:
        groups["point_log_likelihood"] = xr.Dataset(
            {"steps": (("trace", "step"), steps.numpy())},
            coords={"trace": trace_ids, "step": np.arange(steps.shape[1])}, attrs=attrs)
    if tracker_log_lik is not None:
        t = tracker_log_lik.detach().double().cpu().numpy()
        groups["tracker_log_likelihood"] = xr.Dataset(
            {"traces": (("seed", "trace"), t)},
            coords={"seed": np.arange(t.shape[0]), "trace": trace_ids}, attrs=attrs)
    return groups


def params_pointwise_log_likelihood(result, *, max_draws: int | None = None
                                    ) -> torch.Tensor:
    """log p(D_i | x⁽ˢ⁾) at the posterior draws of a fit of several parameters
    (:class:`~.fit_params.ParamFitResult`), ``[draw, trace]``: each draw's unconstrained
    coordinates mapped to the likelihood's values, one table per draw (the reward weights
    change Q* and the planner, so there is no one-dimensional shortcut)."""
    obj = result.objective
    if obj is None:
        raise FitError("this fit result carries no objective: the pointwise log-likelihood "
                       "needs the fit made in this process (fit_params)")
    draws = result.posterior.draws
    if max_draws is not None:
        draws = draws[:max_draws]
    seed = getattr(obj, "seed", 0)
    with torch.no_grad():
        rows = [obj.lik.log_marginal(obj.lik.log_lik_table(obj.values(v), seed=seed))
                .double().cpu() for v in draws]
    return torch.stack(rows)


def _chain_layout(num_draws: int, chains: int):
    """``(draws per chain, shape)``: ``shape(x)`` keeps the first chains · n draws of
    ``x [draw, …]`` as numpy ``[chain, draw, …]`` (the independent draws of MAP, SVI or
    a grid split into pseudo-chains)."""
    n_draw = num_draws // chains
    if n_draw < 1:
        raise FitError(f"need at least {chains} posterior draws, got {num_draws}")

    def shape(x):
        x = x[: chains * n_draw].detach().double().cpu().numpy()
        return x.reshape(chains, n_draw, *x.shape[1:])

    return n_draw, shape


def _params_loo_groups(result, traces, *, chains: int, label: str | None,
                       max_draws: int | None) -> dict:
    """:func:`_loo_groups` of a fit of several parameters: ``posterior`` holds each fitted
    parameter's constrained draws (``beta``, ``robot.soft_rationality``, ``reward.…``),
    ``log_likelihood`` the pointwise values and the traces' metadata."""
    import numpy as np
    import xarray as xr

    ll = params_pointwise_log_likelihood(result, max_draws=max_draws)
    n_draw, shape = _chain_layout(ll.shape[0], chains)

    obj = result.objective
    draws = result.posterior.draws[: chains * n_draw]
    vals = [obj.values(v) for v in draws]
    post = {}
    for name in result.params:
        x = torch.stack([torch.as_tensor(d[name]).double().reshape(-1)[0] for d in vals])
        post[name] = (("chain", "draw"), shape(x))
    cd = {"chain": np.arange(chains), "draw": np.arange(n_draw)}
    attrs = {"label": label or "", "method": result.method, "inference_library": "pyro",
             "params": ",".join(result.params), "likelihood": "params"}
    meta = trace_metadata(traces)
    lcoords = {**cd, "trace": list(result.trace_ids),
               **{f"trace_{k}": ("trace", v) for k, v in meta.items()}}
    return {"posterior": xr.Dataset(post, coords=cd, attrs=attrs),
            "log_likelihood": xr.Dataset({"traces": (("chain", "draw", "trace"), shape(ll))},
                                         coords=lcoords, attrs=attrs)}


def loo_inference_data(result, model, *, chains: int = 4, label: str | None = None,
                       max_draws: int | None = None, tracker_log_lik=None):
    """An ArviZ ``InferenceData`` with the posterior draws of β and the pointwise
    log-likelihood per trace (``log_likelihood["traces"]``, dims chain, draw, trace), at
    the first ``max_draws`` draws (default: all); the further groups of
    :func:`_loo_groups` ride along."""
    az = _arviz()
    groups = _loo_groups(result, model, chains=chains, label=label, max_draws=max_draws,
                         tracker_log_lik=tracker_log_lik)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the extra groups are not ArviZ's
        return az.InferenceData(**groups)


def write_loo(path, *, result, model, label: str | None = None, max_draws: int = 500,
              tracker_log_lik=None) -> Path:
    """Write the groups of :func:`loo_inference_data` (at ``max_draws`` draws) as NetCDF
    (groups ``posterior``, ``log_likelihood``, …; readable by ``arviz.from_netcdf``),
    atomically (temporary file + rename). Written with xarray alone: no ArviZ import.

    ``result`` is a β fit (``model`` its model) or a fit of several parameters
    (:class:`~.fit_params.ParamFitResult`; ``model`` is then its traces)."""
    path = Path(path)
    if getattr(result, "objective", None) is not None:  # a fit of several parameters
        groups = _params_loo_groups(result, model, chains=4, label=label,
                                    max_draws=max_draws)
    else:
        groups = _loo_groups(result, model, chains=4, label=label, max_draws=max_draws,
                             tracker_log_lik=tracker_log_lik)

    def write(tmp):
        mode = "w"
        for name, ds in groups.items():
            ds.to_netcdf(str(tmp), group=name, mode=mode, engine="h5netcdf")
            mode = "a"

    return atomic_write_with(path, write)


def _load(folder: Path):
    az = _arviz()
    f = folder / "loo.nc" if folder.is_dir() else folder
    if not f.is_file():
        hint = (" (fit it with pfhdp fit-beta … --loo)" if (folder / "fit.json").is_file()
                else "")
        raise FitError(f"{folder}: no loo.nc{hint}")
    try:
        idata = az.from_netcdf(f)
    except (OSError, ValueError, KeyError) as exc:
        raise FitError(f"{f}: cannot read: {exc}") from exc
    if "log_likelihood" not in idata.groups() or "traces" not in idata.log_likelihood:
        raise FitError(f"{f}: has no log_likelihood['traces'] group")
    return idata


def compare_fits(folders, *, labels=None, scale: str = "log"):
    """PSIS-LOO comparison of fits of the same traces.

    Args:
        folders: fit folders (each with ``loo.nc`` from ``pfhdp fit-beta --loo``) or the
            ``loo.nc`` files themselves.
        labels: a name per fit (default: the folder names, made unique).
        scale: ArviZ's scale (``"log"``: elpd, higher is better).
    Returns:
        ``(table, loos)``: ArviZ's comparison ``DataFrame`` (index: the labels; columns
        rank, elpd_loo, p_loo, elpd_diff, weight, se, dse, warning, scale) and
        ``{label: ELPDData}`` of each fit.
    Raises:
        FitError: fewer than two fits, or fits of different traces.
    """
    return compare_idata(load_fits(folders, labels=labels), scale=scale)


def load_fits(folders, *, labels=None) -> dict:
    """``{label: InferenceData}`` of fit folders (or their ``loo.nc`` files); labels
    default to the folder names, made unique."""
    folders = [Path(f) for f in folders]
    if len(folders) < 2:
        raise FitError("compare needs at least two fits")
    if labels is None:
        labels = []
        for f in folders:
            base = f.name if f.is_dir() else f.parent.name
            name, k = base, 2
            while name in labels:
                name, k = f"{base}-{k}", k + 1
            labels.append(name)
    return {lab: _load(f) for lab, f in zip(labels, folders)}


def compare_idata(idatas: dict, *, scale: str = "log"):
    """PSIS-LOO comparison of ``{label: InferenceData}`` (each with
    ``log_likelihood["traces"]`` over the same traces); returns ``(table, loos)`` as
    :func:`compare_fits`."""
    az = _arviz()
    if len(idatas) < 2:
        raise FitError("compare needs at least two fits")
    ref_lab, ref = next(iter(idatas.items()))
    ref_ids = list(ref.log_likelihood["traces"].coords["trace"].values)
    for lab, idata in idatas.items():
        ids = list(idata.log_likelihood["traces"].coords["trace"].values)
        if ids != ref_ids:
            diff = sorted(set(ids) ^ set(ref_ids))[:3]
            raise FitError(f"fits {ref_lab!r} and {lab!r} are of different traces "
                           f"({len(ref_ids)} vs {len(ids)} traces; e.g. {diff or 'order'}); "
                           "compare fits of the same trace files")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # k̂ warnings are in the table
        # ArviZ's own use of deprecated pandas / xarray keywords
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", FutureWarning)
        loos = {lab: az.loo(idata, var_name="traces", pointwise=True, scale=scale)
                for lab, idata in idatas.items()}
        table = az.compare(loos, ic="loo", scale=scale)
    return table, loos


def paired_difference(d) -> tuple[float, float]:
    """Σ_i d_i and its s.e. √(n · var d) (ArviZ's ``dse``), of pointwise differences
    ``d [trace]`` (numpy)."""
    import numpy as np

    d = np.asarray(d, dtype=float)
    return float(d.sum()), float(np.sqrt(d.size * d.var())) if d.size else float("nan")


def _mc_sd(idatas: dict, labels, subset=None) -> float | None:
    """The tracker's Monte-Carlo sd of Σ_i log p(D_i) over the traces ``subset`` (all when
    ``None``), combined over the fits ``labels`` (independent trackers: variances add);
    ``None`` when a fit carries no tracker replicates."""
    import numpy as np

    var = 0.0
    for lab in labels:
        idata = idatas[lab]
        if "tracker_log_likelihood" not in idata.groups():
            return None
        t = idata.tracker_log_likelihood["traces"].values  # [seed, trace]
        if subset is not None:
            t = t[:, subset]
        var += float(np.var(t.sum(1), ddof=1)) if t.shape[0] > 1 else float("nan")
    return float(np.sqrt(var))


def trace_groups(idata, key: str) -> list[str]:
    """The value of metadata ``key`` for every trace of a LOO file (its coordinate
    ``trace_<key>``); a clear error naming the keys the file has when it lacks this one."""
    ll = idata.log_likelihood
    name = f"trace_{key}"
    if name not in ll.coords:
        have = sorted(c[len("trace_"):] for c in ll.coords if c.startswith("trace_"))
        raise FitError(f"--group-by {key!r}: the fits' traces carry no such key (keys: "
                       f"{', '.join(have) or 'none'}; a key of a trace's meta is written "
                       "into loo.nc by pfhdp fit-beta --loo)")
    return [str(v) for v in ll.coords[name].values]


def compare_pair(idatas: dict, loos: dict, a: str, b: str, *, group_by: str | None = None
                 ) -> dict:
    """The paired PSIS-LOO difference elpd(a) − elpd(b) over the same traces,
    d_i = elpd_i(a) − elpd_i(b):

        Δ = Σ_i d_i,  s.e. = √(n · var d)                      (ArviZ's elpd_diff / dse)

    with the tracker's Monte-Carlo sd beside it when both fits carry replicates. With
    ``group_by`` the same per group g of traces (Δ_g over the group's traces), and the
    between-group difference of the mean paired gain per trace against the first group,

        δ_{g,g₀} = mean_{i∈g} d_i − mean_{i∈g₀} d_i,
        s.e. = √(var_g d / n_g + var_g₀ d / n_g₀)          (Welch; var with n − 1)

    Returns:
        ``{"a", "b", "elpd_diff", "se", "mc_sd", "per_trace": {id: d_i},
        "groups": {g: {"n", "elpd_a", "se_a", "elpd_b", "se_b", "elpd_diff", "se",
        "mean_gain", "mc_sd", "vs_first": {"group", "diff", "se"}}}}``.
    """
    import numpy as np

    for lab in (a, b):
        if lab not in loos:
            raise FitError(f"--pair: no fit labelled {lab!r} (fits: {', '.join(loos)})")
    if a == b:
        raise FitError(f"--pair {a} {b}: name two different fits")
    ea = loos[a].loo_i.values
    eb = loos[b].loo_i.values
    d = ea - eb
    ids = [str(v) for v in idatas[a].log_likelihood["traces"].coords["trace"].values]
    total, se = paired_difference(d)
    out = {"a": a, "b": b, "elpd_diff": total, "se": se, "mc_sd": _mc_sd(idatas, (a, b)),
           "per_trace": dict(zip(ids, map(float, d)))}
    if group_by is not None:
        keys = trace_groups(idatas[a], group_by)
        names = sorted(set(keys))
        groups, first = {}, None
        for g in names:
            sub = np.array([k == g for k in keys])
            n = int(sub.sum())
            ga, sa = paired_difference(ea[sub])
            gb, sb = paired_difference(eb[sub])
            gd, gse = paired_difference(d[sub])
            row = {"n": n, "elpd_a": ga, "se_a": sa, "elpd_b": gb, "se_b": sb,
                   "elpd_diff": gd, "se": gse, "mean_gain": float(d[sub].mean()),
                   "mc_sd": _mc_sd(idatas, (a, b), np.flatnonzero(sub))}
            if first is None:
                first = (g, d[sub])
            else:
                d0 = first[1]
                v = (d[sub].var(ddof=1) / n if n > 1 else float("nan")) + (
                    d0.var(ddof=1) / d0.size if d0.size > 1 else float("nan"))
                row["vs_first"] = {"group": first[0], "diff": float(d[sub].mean() - d0.mean()),
                                   "se": float(np.sqrt(v))}
            groups[g] = row
        out["group_by"] = group_by
        out["groups"] = groups
    return out


def pareto_summary(loos: dict, idatas: dict) -> dict:
    """Per fit: the largest Pareto k̂ and the traces whose k̂ > 0.7 (their importance
    weights are unreliable; ArviZ's threshold)."""
    out = {}
    for lab, loo in loos.items():
        k = loo.pareto_k.values
        ids = [str(v) for v in idatas[lab].log_likelihood["traces"].coords["trace"].values]
        out[lab] = {"max_k": float(k.max()), "bad": [i for i, kk in zip(ids, k) if kk > 0.7]}
    return out


def _plot(table, path: Path) -> None:
    """Draw the comparison table into ``path`` (PNG; a writer for ``write_outputs``)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 1.2 + 0.5 * len(table)), layout="constrained")
    ax = fig.subplots()
    names = list(table.index)[::-1]
    elpd = table["elpd_loo"].to_numpy()[::-1]
    se = table["se"].to_numpy()[::-1]
    dse = table["dse"].to_numpy()[::-1]
    y = range(len(names))
    ax.errorbar(elpd, y, xerr=se, fmt="o", color="k", capsize=3, label="elpd_loo ± s.e.")
    best = float(table["elpd_loo"].iloc[0])
    ax.errorbar(elpd[:-1], [v + 0.2 for v in list(y)[:-1]], xerr=dse[:-1], fmt="^",
                color="C1", capsize=3, label="difference to the best ± s.e.")
    ax.axvline(best, color="0.6", ls="--", lw=1)
    ax.set_yticks(list(y), names)
    ax.set_xlabel("elpd_loo over traces (higher is better)")
    ax.legend(fontsize=8, loc="lower left")
    fig.savefig(path, dpi=110, format="png")


def _group_colours(keys):
    names = sorted(set(keys))
    return names, {g: f"C{i % 10}" for i, g in enumerate(names)}


def _finish_pair_plot(fig, ax, pair: dict, keys, path: Path, xlabel: str, ylabel: str
                      ) -> None:
    """The common end of the pair figures: the zero line, labels, the groups' legend,
    written as PNG."""
    ax.axhline(0.0, color="0.6", lw=1)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if any(keys):
        ax.legend(fontsize=8, title=pair.get("group_by"))
    fig.savefig(path, dpi=110, format="png")


def _plot_traces(pair: dict, ks: dict, keys, path: Path) -> None:
    """Per-trace paired differences d_i of one pair, sorted, coloured by group; traces
    whose k̂ > 0.7 in either fit are drawn hollow."""
    from matplotlib.figure import Figure

    ids = list(pair["per_trace"])
    d = [pair["per_trace"][i] for i in ids]
    order = sorted(range(len(d)), key=d.__getitem__)
    fig = Figure(figsize=(7, 3.2), layout="constrained")
    ax = fig.subplots()
    bad = set(ks[pair["a"]]["bad"]) | set(ks[pair["b"]]["bad"])
    keys = keys or [""] * len(ids)
    names, col = _group_colours(keys)
    for g in names:
        xs = [r for r, i in enumerate(order) if keys[i] == g]
        ys = [d[order[r]] for r in xs]
        face = [("none" if ids[order[r]] in bad else col[g]) for r in xs]
        ax.scatter(xs, ys, s=14, edgecolors=col[g], facecolors=face, label=g or None)
    _finish_pair_plot(fig, ax, pair, keys, path, "trace (sorted by the difference)",
                      f"elpd_i({pair['a']}) − elpd_i({pair['b']})")


def _plot_steps(idatas: dict, pair: dict, keys, path: Path) -> None:
    """Mean cumulative per-step gain Σ_{u ≤ t} (ℓ_u(a) − ℓ_u(b)) over traces (per group),
    ± s.e., from each fit's per-step log predictive at its point estimate."""
    import numpy as np
    from matplotlib.figure import Figure

    steps = []
    for lab in (pair["a"], pair["b"]):
        if "point_log_likelihood" not in idatas[lab].groups():
            raise FitError(f"--plot-steps: the fit {lab!r} has no per-step log-likelihood "
                           "(its loo.nc predates it, or its model does not expose steps)")
        steps.append(idatas[lab].point_log_likelihood["steps"].values)
    T = min(x.shape[1] for x in steps)
    diff = np.nan_to_num(steps[0][:, :T] - steps[1][:, :T])  # 0 after a trace's end
    cum = diff.cumsum(1)
    keys = keys or [""] * cum.shape[0]
    names, col = _group_colours(keys)
    fig = Figure(figsize=(7, 3.2), layout="constrained")
    ax = fig.subplots()
    t = np.arange(1, T + 1)
    for g in names:
        c = cum[np.array([k == g for k in keys])]
        m = c.mean(0)
        se = c.std(0, ddof=1) / np.sqrt(c.shape[0]) if c.shape[0] > 1 else 0 * m
        ax.plot(t, m, color=col[g], label=g or None)
        ax.fill_between(t, m - se, m + se, color=col[g], alpha=0.2, lw=0)
    _finish_pair_plot(fig, ax, pair, keys, path, "step t",
                      f"mean Σ_(u≤t) ℓ_u({pair['a']}) − ℓ_u({pair['b']})")


# ---------------------------------------------------------------------------- CLI
_OUTPUT_FLAGS = ("--plot", "--json", "--plot-traces", "--plot-steps")


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``compare`` on the ``pfhdp`` subcommand parser."""
    p = subparsers.add_parser(
        "compare", help="compare human models fitted to the same traces (PSIS-LOO)",
        description="Compare fits of the same traces (pfhdp fit-beta … --loo) by PSIS-LOO "
                    "over traces: elpd, its s.e., differences to the best and weights; "
                    "paired differences of chosen fits, per group of traces.")
    p.add_argument("fits", nargs="+", help="fit folders (each with loo.nc)")
    p.add_argument("--labels", nargs="+", default=None, help="a name per fit")
    p.add_argument("--pair", nargs=2, action="append", metavar=("A", "B"), default=None,
                   help="also report elpd(A) − elpd(B), paired over traces (repeatable)")
    p.add_argument("--group-by", metavar="KEY", default=None,
                   help="with --pair: results per group of traces sharing the value of a "
                        "trace key (person, model, theta, or a key of the traces' meta, "
                        "e.g. condition) and each group's mean gain against the first")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="also draw the comparison into FILE (.png)")
    p.add_argument("--plot-traces", metavar="FILE", default=None,
                   help="with --pair: draw the first pair's per-trace differences")
    p.add_argument("--plot-steps", metavar="FILE", default=None,
                   help="with --pair: draw the first pair's mean cumulative per-step gain")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="also write the table (and pairs, k̂) as JSON")
    p.set_defaults(func=run)
    return p


def _fit_files(fits) -> dict[str, Path]:
    """``{description: path}`` of every file of the fits compared (the files of each fit
    folder; for a ``loo.nc`` given itself, the files beside it): what no output may
    replace."""
    files = {}
    for f in map(Path, fits):
        folder = f if f.is_dir() else f.parent
        for p in ([f] if f.is_file() else []) + (sorted(folder.iterdir()) if folder.is_dir()
                                                  else []):
            if p.is_file():
                files[f"the file {p} of the fit {f}"] = p
    return files


def _check_outputs(args) -> dict[str, Path]:
    """``{flag: path}`` of the output flags, each checked before any fit is read:
    writable, not a folder, not a file of the fits, not another output."""
    from ..outputs import check_output_file, refuse_clobber

    given = {flag: getattr(args, flag[2:].replace("-", "_"), None) for flag in _OUTPUT_FLAGS}
    outs = {flag: check_output_file(path, flag) for flag, path in given.items() if path}
    inputs = _fit_files(args.fits)
    for flag, path in outs.items():
        others = {f"the {f} file {p}": p for f, p in outs.items() if f != flag}
        refuse_clobber(path, flag, {**inputs, **others})
    return outs


def _check_args(args) -> None:
    """Argument errors found before any fit is read."""
    if args.labels is not None:
        if len(args.labels) != len(args.fits):
            raise ValueError(f"--labels has {len(args.labels)} names for {len(args.fits)} "
                             "fits")
        twice = sorted({lab for lab in args.labels if args.labels.count(lab) > 1})
        if twice:
            raise ValueError(f"--labels names {twice[0]!r} more than once; give each fit "
                             "its own name")
    for flag in ("--group-by", "--plot-traces", "--plot-steps"):
        if getattr(args, flag[2:].replace("-", "_")) and not args.pair:
            raise ValueError(f"{flag} needs --pair A B (the two fits to difference)")


def _fmt_mc(mc) -> str:
    return "" if mc is None else f" (tracker MC sd {mc:.2f})"


def run(args) -> int:
    """Run ``pfhdp compare`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from ..outputs import json_bytes, write_outputs

    _check_args(args)
    outs = _check_outputs(args)
    idatas = load_fits(args.fits, labels=args.labels)
    table, loos = compare_idata(idatas)
    ks = pareto_summary(loos, idatas)
    cols = ["rank", "elpd_loo", "se", "elpd_diff", "dse", "weight", "p_loo"]
    print(f"PSIS-LOO over {loos[table.index[0]].n_data_points} traces (higher elpd is better)")
    print(f"{'model':24s} " + " ".join(f"{c:>10s}" for c in cols) + "  k̂ > 0.7  max k̂")
    for lab, row in table.iterrows():
        vals = " ".join(f"{row[c]:10.0f}" if c == "rank" else f"{row[c]:10.2f}" for c in cols)
        print(f"{lab:24s} {vals}  {len(ks[lab]['bad']):7d}  {ks[lab]['max_k']:6.2f}")
    best = table.index[0]
    print(f"best: {best}" + "".join(
        f"; {lab}: Δelpd = {-row['elpd_diff']:.1f} ± {row['dse']:.1f}"
        + _fmt_mc(_mc_sd(idatas, (best, lab)))
        for lab, row in table.iloc[1:].iterrows()))
    for lab in ks:
        if ks[lab]["bad"]:
            print(f"k̂ > 0.7 in {lab}: {', '.join(ks[lab]['bad'][:8])}"
                  + (" …" if len(ks[lab]["bad"]) > 8 else ""))
    pairs = [compare_pair(idatas, loos, a, b, group_by=args.group_by)
             for a, b in (args.pair or [])]
    for pr in pairs:
        print(f"pair {pr['a']} − {pr['b']}: Δelpd = {pr['elpd_diff']:+.2f} ± {pr['se']:.2f}"
              + _fmt_mc(pr["mc_sd"]))
        for g, row in pr.get("groups", {}).items():
            vs = row.get("vs_first")
            print(f"  {pr['group_by']} = {g} ({row['n']} traces): "
                  f"elpd {pr['a']} {row['elpd_a']:.1f} ± {row['se_a']:.1f}, "
                  f"{pr['b']} {row['elpd_b']:.1f} ± {row['se_b']:.1f}; "
                  f"Δelpd = {row['elpd_diff']:+.2f} ± {row['se']:.2f}" + _fmt_mc(row["mc_sd"])
                  + ("" if vs is None else
                     f"; mean gain per trace vs {vs['group']}: {vs['diff']:+.3f} ± {vs['se']:.3f}"))
    keys = trace_groups(idatas[pairs[0]["a"]], args.group_by) if (
        pairs and args.group_by) else None
    writers = {}
    if "--plot" in outs:
        writers[outs["--plot"]] = lambda p: _plot(table, p)
    if "--plot-traces" in outs:
        writers[outs["--plot-traces"]] = lambda p: _plot_traces(pairs[0], ks, keys, p)
    if "--plot-steps" in outs:
        writers[outs["--plot-steps"]] = lambda p: _plot_steps(idatas, pairs[0], keys, p)
    if "--json" in outs:
        obj = {"models": {lab: {c: (float(row[c]) if c != "warning" else bool(row[c]))
                                for c in [*cols, "warning"]} for lab, row in table.iterrows()},
               "pareto_k": ks, "pairs": pairs}
        writers[outs["--json"]] = lambda p: p.write_bytes(json_bytes(obj))
    if writers:
        write_outputs(None, {}, extra=writers)
    for flag, what in (("--plot", "plot"), ("--plot-traces", "per-trace plot"),
                       ("--plot-steps", "per-step plot"), ("--json", "table")):
        if flag in outs:
            print(f"{what}: {outs[flag]}")
    return 0
