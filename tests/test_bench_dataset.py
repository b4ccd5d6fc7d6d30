"""benchmarks/bench_dataset.py: its numpy reference MLE (an independent re-implementation of
the maze rules, value iteration and the Boltzmann likelihood) agrees with the library's
exact likelihood, and the smoke mode runs end to end (slow: it starts CLI processes)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_dataset",
                                                  ROOT / "benchmarks" / "bench_dataset.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_numpy_reference_mle_agrees_with_the_exact_likelihood(tmp_path):
    from pfhdp_torch.inference import load_dataset
    from pfhdp_torch.inference.exact import ExactLikelihood

    bench = _bench()
    data = bench.make_dataset(tmp_path, mazes=2, people=4, walks=2, seed=1, min_size=6,
                              max_size=8)
    ref = bench.numpy_mle(data["models"], data["traces"])
    ds = load_dataset(data["traces"], models_dir=data["models"], dtype=torch.float64)
    assert ref["moves"] == ds.traces.num_moves == data["moves"]
    lik = ExactLikelihood(ds.traces, depth=0)
    u = torch.tensor(float(torch.tensor(ref["beta"]).log()), dtype=torch.float64,
                     requires_grad=True)
    ll = lik.log_lik_table(u.exp()).sum()
    (g,) = torch.autograd.grad(ll, u)
    assert abs(float(g)) < 1e-6 * ref["moves"]  # the numpy MLE is the library's stationary point
    assert float(ll.detach()) == pytest.approx(ref["loglik"], rel=1e-9)


@pytest.mark.slow
def test_smoke_mode_runs(tmp_path):
    bench = _bench()
    assert bench.main(["--smoke", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "results.json").read_text())
    for key in ("numpy_mle", "fit_map", "fit_map_per_person", "big_file"):
        assert res[key]["wall_s"] > 0 and res[key]["peak_mb"] > 0
    assert abs(res["fit_map"]["beta"] / res["numpy_mle"]["beta"] - 1) < 0.1


def test_fit_beta_on_the_exact_path_loads_no_optional_library(tmp_path):
    """``pfhdp fit-beta`` on a maze dataset (the exact path) imports torch and the library's
    own modules only: Pyro, ArviZ, matplotlib, pandas, xarray, SciPy, SymPy (torch's
    MultivariateNormal pulls it in) and PettingZoo load only where a path needs them."""
    import subprocess
    import sys

    bench = _bench()
    data = bench.make_dataset(tmp_path, mazes=2, people=3, walks=1, seed=3, min_size=6,
                              max_size=7)
    heavy = ("pyro", "arviz", "matplotlib", "pandas", "xarray", "scipy", "sympy",
             "pettingzoo", "pfhdp_torch.simulate", "pfhdp_torch.experiments")
    code = ("import sys, json; from pfhdp_torch.cli import main; "
            f"rc = main(['fit-beta', *{data['traces']!r}, '--models', {data['models']!r}, "
            f"'--method', 'map', '--out', {str(tmp_path / 'fit')!r}, '--no-progress']); "
            f"print(json.dumps([rc, sorted(m for m in sys.modules if m.split('.')[0] in "
            f"{heavy!r} or m in {heavy!r})]))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    rc, loaded = json.loads(res.stdout.strip().splitlines()[-1])
    assert rc == 0 and loaded == []
    assert (tmp_path / "fit" / "fit.json").is_file()
    assert not (tmp_path / "fit" / "posterior.png").exists()  # the figure is opt-in (--plot)
