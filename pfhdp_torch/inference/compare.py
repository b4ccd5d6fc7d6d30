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


def pointwise_log_likelihood(model, result, *, max_draws: int | None = None) -> torch.Tensor:
    """log p(D_i | β⁽ˢ⁾) for every posterior draw s and trace i, ``[draw, trace]``.

    Args:
        model: the fit's model (:class:`~.model.BetaModel` or
            :class:`~.exact.ExactBetaModel`), evaluated at each draw's β.
        result: the :class:`~.fit.FitResult` (its ``draws["beta"]``: ``[draw]`` or, per
            person, ``[draw, person]``).
        max_draws: use only the first draws.
    """
    beta = result.draws["beta"]
    if max_draws is not None:
        beta = beta[:max_draws]
    dtype = model.game.dtype
    rows = []
    with torch.no_grad():
        for b in beta:
            bt = b.to(dtype) if b.dim() == 0 else b.to(dtype)[model.person_index]
            rows.append(model.log_marginal(model.log_lik_table(bt)).double())
    return torch.stack(rows)


def loo_inference_data(result, model, *, chains: int = 4, label: str | None = None,
                       max_draws: int | None = None):
    """An ArviZ ``InferenceData`` with the posterior draws of β and the pointwise
    log-likelihood per trace (``log_likelihood["traces"]``, dims chain, draw, trace), at
    the first ``max_draws`` draws (default: all)."""
    az = _arviz()
    ll = pointwise_log_likelihood(model, result, max_draws=max_draws)
    n_draw = ll.shape[0] // chains
    if n_draw < 1:
        raise FitError(f"need at least {chains} posterior draws, got {ll.shape[0]}")
    ll = ll[: chains * n_draw]

    def shape(x):
        x = x[: chains * n_draw].detach().double().cpu().numpy()
        return x.reshape(chains, n_draw, *x.shape[1:])

    beta = result.draws["beta"]
    post = {"beta": shape(beta)}
    dims = {"traces": ["trace"]}
    coords = {"trace": list(result.trace_ids)}
    if beta.dim() == 2:
        post["log_beta_loc"] = shape(result.draws["log_beta_loc"])
        dims["beta"] = ["person"]
        coords["person"] = list(model.person_names)
    s = result.settings
    attrs = {"label": label or "", "method": result.method, "inference_library": "pyro",
             "depth": int(s.get("depth", -1)), "per_person": int(bool(s.get("per_person"))),
             "robot_model": str(s.get("robot_model", "")),
             "likelihood": str(result.diagnostics.get("likelihood", "tracker"))}
    return az.from_dict(posterior=post, log_likelihood={"traces": shape(ll)}, coords=coords,
                        dims=dims, attrs=attrs)


def write_loo(path, *, result, model, label: str | None = None, max_draws: int = 500
              ) -> Path:
    """Write :func:`loo_inference_data` (at ``max_draws`` draws) as NetCDF, atomically
    (temporary file + rename)."""
    path = Path(path)
    idata = loo_inference_data(result, model, label=label, max_draws=max_draws)
    return atomic_write_with(path, lambda tmp: idata.to_netcdf(str(tmp)))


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
    return compare_idata({lab: _load(f) for lab, f in zip(labels, folders)}, scale=scale)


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


# ---------------------------------------------------------------------------- CLI
def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``compare`` on the ``pfhdp`` subcommand parser."""
    p = subparsers.add_parser(
        "compare", help="compare human models fitted to the same traces (PSIS-LOO)",
        description="Compare fits of the same traces (pfhdp fit-beta … --loo) by PSIS-LOO "
                    "over traces: elpd, its s.e., differences to the best and weights.")
    p.add_argument("fits", nargs="+", help="fit folders (each with loo.nc)")
    p.add_argument("--labels", nargs="+", default=None, help="a name per fit")
    p.add_argument("--plot", metavar="FILE", default=None,
                   help="also draw the comparison into FILE (.png)")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="also write the table as JSON")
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
    """``{flag: path}`` of ``--plot`` and ``--json``, each checked before any fit is read:
    writable, not a folder, not a file of the fits, not the other output."""
    from ..outputs import check_output_file, refuse_clobber

    outs = {flag: check_output_file(path, flag)
            for flag, path in (("--plot", args.plot), ("--json", args.json)) if path}
    inputs = _fit_files(args.fits)
    for flag, path in outs.items():
        others = {f"the {f} file {p}": p for f, p in outs.items() if f != flag}
        refuse_clobber(path, flag, {**inputs, **others})
    return outs


def run(args) -> int:
    """Run ``pfhdp compare`` (errors are raised as ``PFHDPError``/``ValueError``)."""
    from ..outputs import json_bytes, write_outputs

    if args.labels is not None:
        if len(args.labels) != len(args.fits):
            raise ValueError(f"--labels has {len(args.labels)} names for {len(args.fits)} "
                             "fits")
        twice = sorted({lab for lab in args.labels if args.labels.count(lab) > 1})
        if twice:
            raise ValueError(f"--labels names {twice[0]!r} more than once; give each fit "
                             "its own name")
    outs = _check_outputs(args)
    table, loos = compare_fits(args.fits, labels=args.labels)
    cols = ["rank", "elpd_loo", "se", "elpd_diff", "dse", "weight", "p_loo"]
    print(f"PSIS-LOO over {loos[table.index[0]].n_data_points} traces (higher elpd is better)")
    print(f"{'model':24s} " + " ".join(f"{c:>10s}" for c in cols) + "  k̂ > 0.7")
    for lab, row in table.iterrows():
        bad = int((loos[lab].pareto_k.values > 0.7).sum())
        vals = " ".join(f"{row[c]:10.0f}" if c == "rank" else f"{row[c]:10.2f}" for c in cols)
        print(f"{lab:24s} {vals}  {bad}")
    best = table.index[0]
    print(f"best: {best}" + "".join(
        f"; {lab}: Δelpd = {-row['elpd_diff']:.1f} ± {row['dse']:.1f}"
        for lab, row in table.iloc[1:].iterrows()))
    writers = {}
    if "--plot" in outs:
        writers[outs["--plot"]] = lambda p: _plot(table, p)
    if "--json" in outs:
        obj = {lab: {c: (float(row[c]) if c != "warning" else bool(row[c]))
                     for c in [*cols, "warning"]} for lab, row in table.iterrows()}
        writers[outs["--json"]] = lambda p: p.write_bytes(json_bytes(obj))
    if writers:
        write_outputs(None, {}, extra=writers)
    if "--plot" in outs:
        print(f"plot: {outs['--plot']}")
    if "--json" in outs:
        print(f"table: {outs['--json']}")
    return 0
