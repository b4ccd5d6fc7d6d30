"""Model comparison by PSIS-LOO over traces (inference/compare.py, ``pfhdp compare``):
the true depth of a simulated person is recovered, the pointwise log-likelihood is the
per-trace marginal at each draw, and fits of different traces are refused."""

from __future__ import annotations

import copy

import pytest
import torch

from pfhdp_torch import FitError
from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
from pfhdp_torch.inference import TraceSet, build_beta_model, fit_beta, write_traces
from pfhdp_torch.inference.compare import (
    compare_idata,
    loo_inference_data,
    pointwise_log_likelihood,
)


def _dataset(depth, seed, walks=200):
    g = torch.Generator().manual_seed(seed)
    games, trs, cfgs = {}, [], {}
    for m in range(2):
        name = f"m{m}"
        cfgs[name] = parse_model({"name": name, "game": {
            "env": "maze-v0", "layout": random_layout(8, 8, seed=10 * seed + m), "slip": 0.1,
            "wall_moves": "stay"},  # the reading these data sizes were chosen on
            "human": {"depth": depth}})
        games[name] = cfgs[name].build_game(torch.float64)
        trs += boltzmann_walks(games[name], 1.0, depth=depth, num_walks=walks, max_steps=40,
                               generator=g, model=name, prefix=f"{name}-", person=f"p{m}")
    return TraceSet(trs, games=games), cfgs


def _fit(ts, cfgs, depth, **kw):
    c = copy.deepcopy(cfgs)
    for v in c.values():
        v.human.depth = depth
    model = build_beta_model(ts, c, **kw)
    return fit_beta(ts, c, method="map", model=model, num_draws=400, **kw), model


def test_loo_recovers_the_true_depth():
    """A depth-1 person (β = 1, two slippery mazes, ≈ 8 000 moves): PSIS-LOO over traces
    ranks depth 1 first, ahead of depth 0 and depth 2 by more than twice the s.e. of the
    difference. (Depths 1 and 2 differ by KL ≈ 0.005 nats per move here, so the data
    size is chosen for Δelpd ≈ 3 s.e. in expectation.)"""
    ts, cfgs = _dataset(depth=1, seed=0, walks=400)
    assert ts.num_moves > 7000
    idatas = {}
    for d in (0, 1, 2):
        res, model = _fit(ts, cfgs, d)
        idatas[f"depth {d}"] = loo_inference_data(res, model)
    table, loos = compare_idata(idatas)
    assert table.index[0] == "depth 1", table
    for lab in ("depth 0", "depth 2"):
        assert table.loc[lab, "elpd_diff"] > 2 * table.loc[lab, "dse"], table
    assert table["weight"].iloc[0] > 0.5
    assert not bool((loos["depth 1"].pareto_k.values > 0.7).any())


def test_pointwise_log_likelihood_is_the_per_trace_marginal():
    ts, cfgs = _dataset(depth=0, seed=1, walks=10)
    res, model = _fit(ts, cfgs, 0, per_person=True)
    ll = pointwise_log_likelihood(model, res, max_draws=3)
    assert ll.shape == (3, len(ts))
    for s in range(3):
        beta_p = res.draws["beta"][s]  # [person]
        for i in (0, len(ts) - 1):
            tr, key = ts[i], ts.game_keys[i]
            game = ts.games[key]
            b = float(beta_p[model.person_index[i]])
            # independent: Σ_t log softmax(β Q*) straight from value iteration
            from pfhdp_torch import value_iteration

            q = value_iteration(game)[:, :, 0, 0]
            lp = torch.log_softmax(b * q, -1)[tr.states, tr.actions_h].sum()
            torch.testing.assert_close(ll[s, i], lp.double())


def test_compare_cli_and_mismatched_traces(tmp_path, capsys):
    ts, cfgs = _dataset(depth=0, seed=2, walks=8)
    mdir = tmp_path / "models"
    mdir.mkdir()
    for name, c in cfgs.items():
        (mdir / f"{name}.toml").write_text(c.to_toml())
    f = write_traces(tmp_path / "t.jsonl", ts)
    for d in (0, 1):
        assert main(["fit-beta", str(f), "--models", str(mdir), "--depth", str(d), "--loo",
                     "--out", str(tmp_path / f"d{d}"), "--no-progress", "--steps", "30"]) == 0
    capsys.readouterr()
    plot = tmp_path / "cmp.png"
    assert main(["compare", str(tmp_path / "d0"), str(tmp_path / "d1"), "--plot", str(plot),
                 "--json", str(tmp_path / "cmp.json")]) == 0
    out = capsys.readouterr().out
    assert "PSIS-LOO over 16 traces" in out and "elpd_loo" in out and plot.stat().st_size > 0
    # "best: A; B: Δelpd = x ± s": x is B's elpd minus the best's (≤ 0), s the s.e. of it
    import json
    import re

    table = json.loads((tmp_path / "cmp.json").read_text())
    best = min(table, key=lambda k: table[k]["rank"])
    (line,) = [x for x in out.splitlines() if x.startswith("best: ")]
    found = re.findall(r"; (\S+): Δelpd = (-?[0-9.]+) ± ([0-9.]+)", line)
    assert line.startswith(f"best: {best};") and len(found) == 1, line
    lab, delta, se = found[0]
    assert lab != best and table[lab]["elpd_loo"] < table[best]["elpd_loo"]
    assert float(delta) == pytest.approx(table[lab]["elpd_loo"] - table[best]["elpd_loo"],
                                         abs=0.051)
    assert delta.startswith("-") and float(se) == pytest.approx(table[lab]["dse"], abs=0.051)
    # a fit of other traces: refused, naming both
    g = write_traces(tmp_path / "u.jsonl", ts.subset(range(10)))
    assert main(["fit-beta", str(g), "--models", str(mdir), "--loo", "--out",
                 str(tmp_path / "other"), "--no-progress", "--steps", "30"]) == 0
    with pytest.raises(FitError, match="are of different traces"):
        from pfhdp_torch.inference.compare import compare_fits

        compare_fits([tmp_path / "d0", tmp_path / "other"])
    assert main(["compare", str(tmp_path / "d0"), str(tmp_path / "nofit")]) == 2
