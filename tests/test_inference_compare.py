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


def _depth_fits(tmp_path, ts, cfgs, *extra):
    """The traces and their model folder in ``tmp_path``, fitted at depth 0 and 1 with
    ``--loo`` into ``d0`` and ``d1``; returns ``(trace file, model folder)``."""
    mdir = tmp_path / "models"
    mdir.mkdir()
    for name, c in cfgs.items():
        (mdir / f"{name}.toml").write_text(c.to_toml())
    f = write_traces(tmp_path / "t.jsonl", ts)
    for d in (0, 1):
        assert main(["fit-beta", str(f), "--models", str(mdir), "--depth", str(d), "--loo",
                     "--out", str(tmp_path / f"d{d}"), "--no-progress", *extra]) == 0
    return f, mdir


def test_compare_cli_and_mismatched_traces(tmp_path, capsys):
    ts, cfgs = _dataset(depth=0, seed=2, walks=8)
    f, mdir = _depth_fits(tmp_path, ts, cfgs, "--steps", "30")
    capsys.readouterr()
    plot = tmp_path / "cmp.png"
    assert main(["compare", str(tmp_path / "d0"), str(tmp_path / "d1"), "--plot", str(plot),
                 "--json", str(tmp_path / "cmp.json")]) == 0
    out = capsys.readouterr().out
    assert "PSIS-LOO over 16 traces" in out and "elpd_loo" in out and plot.stat().st_size > 0
    # "best: A; B: Δelpd = x ± s": x is B's elpd minus the best's (≤ 0), s the s.e. of it
    import json
    import re

    table = json.loads((tmp_path / "cmp.json").read_text())["models"]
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


# ------------------------------------------------------------ interpolated pointwise values
def _tracker_fit(num_draws=400):
    """A depth-1 ChefWorld 4×3 fit on simulated traces (float64): the tracker's path."""
    from pfhdp_torch.config import load_model
    from pfhdp_torch.inference import traces_from_result
    from pfhdp_torch.simulate import build_agents, simulate

    cfg = load_model("chefworld-4x3")
    cfg.tracker.num_particles = 20
    game = cfg.build_game(dtype=torch.float64)
    ag = build_agents(cfg, game=game)
    res = simulate(ag, steps=20, seeds=range(10))
    ts = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                                     tracker=ag.tracker), game)
    model = build_beta_model(ts, cfg)
    return ts, cfg, model, fit_beta(ts, cfg, method="map", model=model, num_draws=num_draws)


def test_interpolated_pointwise_equals_every_draw_evaluated(monkeypatch):
    """The Chebyshev interpolation in log β reproduces the direct evaluation at every
    one of 400 draws within its tolerance (float64), on the tracker path and on the
    exact path (one β per person), there with a quarter of the draws' evaluations; on
    the tracker path (a near-argmax soft robot: sharp in β, where it may fall back) with
    at most a quarter more; and a tolerance below 0 (never converged) evaluates every
    draw."""
    from pfhdp_torch.inference import compare

    calls = []
    real = compare._eval_at
    monkeypatch.setattr(compare, "_eval_at", lambda m, b: calls.append(1) or real(m, b))
    ts, cfgs = _dataset(depth=0, seed=2, walks=20)
    exact = _fit(ts, cfgs, 0, per_person=True)
    tracked = _tracker_fit()[2:][::-1]
    for (res, model), most in ((exact, 400 // 4), (tracked, 400 + 400 // 4 + 3)):
        calls.clear()
        fast = compare.pointwise_log_likelihood(model, res)
        assert len(calls) <= most, len(calls)
        slow = compare.pointwise_log_likelihood(model, res, interpolate=False)
        assert fast.shape == slow.shape == (400, model.num_traces)
        assert float((fast - slow).abs().max()) < compare.INTERPOLATION_TOL
    monkeypatch.setattr(compare, "INTERPOLATION_TOL", -1.0)
    calls.clear()
    compare.pointwise_log_likelihood(*exact[::-1])
    assert len(calls) >= 400


def test_interpolation_falls_back_when_its_check_fails(monkeypatch):
    """A wrong interpolant (off by 1e-3 nats at the draws) is caught by the check
    draws: every draw is then evaluated directly, and the values are exact."""
    from pfhdp_torch.inference import compare

    ts, cfgs = _dataset(depth=0, seed=3, walks=10)
    res, model = _fit(ts, cfgs, 0)
    good = compare.pointwise_log_likelihood(model, res, interpolate=False)
    real = compare._chebyshev_interpolate
    monkeypatch.setattr(compare, "_chebyshev_interpolate",
                        lambda *a: real(*a) + 1e-3)
    torch.testing.assert_close(compare.pointwise_log_likelihood(model, res), good)


def _truncated(ts, t):
    """The traces cut after step t (each trace's first t + 1 moves)."""
    import dataclasses

    out = []
    for tr in ts:
        n = min(t + 1, tr.num_steps)
        out.append(dataclasses.replace(
            tr, states=tr.states[:n], actions_r=tr.actions_r[:n], actions_h=tr.actions_h[:n],
            rewards=None if tr.rewards is None else tr.rewards[:n],
            belief_r=None if tr.belief_r is None else tr.belief_r[:n]))
    return out


def test_step_log_likelihood_is_the_difference_of_truncated_marginals():
    """ℓ_t = log p(a_≤t) − log p(a_<t): checked against the model's marginal of the
    traces cut after step t and after step t − 1 (an independent route: the per-step
    values come from one pass, the reference from fits of shorter traces), on the exact
    path; and Σ_t ℓ_t is the trace's marginal on the tracker path."""
    from pfhdp_torch.inference.compare import step_log_likelihood

    ts, cfgs = _dataset(depth=0, seed=4, walks=6)
    c = copy.deepcopy(cfgs)
    model = build_beta_model(ts, c)
    beta = torch.tensor(1.3)
    steps = step_log_likelihood(model, beta)
    T = steps.shape[1]
    prev = torch.zeros(len(ts), dtype=torch.float64)
    for t in range(T):
        cut = TraceSet(_truncated(ts, t), games=ts.games, game_keys=ts.game_keys)
        m = build_beta_model(cut, c)
        cur = m.log_marginal(m.log_lik_table(beta.to(m.game.dtype))).double()
        live = ts.lengths > t
        torch.testing.assert_close(steps[live, t], (cur - prev)[live])
        assert bool(steps[~live, t].isnan().all())
        prev = cur
    ts2, cfg, model2, res = _tracker_fit()
    st = step_log_likelihood(model2, torch.tensor(res.beta))
    full = model2.log_marginal(model2.log_lik_table(torch.tensor(res.beta, dtype=torch.float64)))
    torch.testing.assert_close(st.nansum(1), full.double())


# --------------------------------------------------------------- pairs, groups, k̂, MC error
def _fake_idata(elpd_like, groups, tracker=None):
    """An InferenceData with log_likelihood[chain, draw, trace] near ``elpd_like`` per
    trace (a small spread over draws) and a ``trace_condition`` coordinate."""
    import numpy as np
    import xarray as xr

    from pfhdp_torch.inference.compare import _arviz

    az = _arviz()
    rng = np.random.default_rng(0)
    n = len(elpd_like)
    ll = np.asarray(elpd_like)[None, None, :] + 0.01 * rng.standard_normal((4, 100, n))
    ids = [f"t{i}" for i in range(n)]
    g = {"log_likelihood": xr.Dataset(
        {"traces": (("chain", "draw", "trace"), ll)},
        coords={"chain": range(4), "draw": range(100), "trace": ids,
                "trace_condition": ("trace", groups)}),
        "posterior": xr.Dataset({"beta": (("chain", "draw"), np.ones((4, 100)))})}
    if tracker is not None:
        g["tracker_log_likelihood"] = xr.Dataset(
            {"traces": (("seed", "trace"), np.asarray(tracker))},
            coords={"seed": range(len(tracker)), "trace": ids})
    return az.InferenceData(**g)


def test_pair_matches_arviz_and_groups_add_up():
    """--pair's Δ and s.e. equal ArviZ's elpd_diff and dse for the pair (best, other);
    the groups' Δ add up to the total; the between-group difference of the mean gain and
    its Welch s.e. are the textbook formulas computed here by hand; the tracker's MC sd
    of a difference combines both fits' sd over seeds."""
    import numpy as np

    from pfhdp_torch.inference.compare import compare_idata, compare_pair

    rng = np.random.default_rng(1)
    n = 40
    cond = ["lit" if i % 3 else "ped" for i in range(n)]
    base = -20 + rng.standard_normal(n)
    gain = np.where(np.array(cond) == "ped", 1.0, 0.0) + 0.3 * rng.standard_normal(n)
    ta = base[None] + gain[None] + 0.2 * rng.standard_normal((5, n))
    tb = base[None] + 0.1 * rng.standard_normal((5, n))
    idatas = {"weighted": _fake_idata(base + gain, cond, ta), "literal": _fake_idata(base, cond, tb)}
    table, loos = compare_idata(idatas)
    pr = compare_pair(idatas, loos, "weighted", "literal", group_by="condition")
    other = [lab for lab in table.index if lab != table.index[0]][0]
    sign = 1 if table.index[0] == "weighted" else -1
    assert other in ("weighted", "literal")
    assert pr["elpd_diff"] * sign == pytest.approx(table.loc[other, "elpd_diff"], rel=1e-9)
    assert pr["se"] == pytest.approx(table.loc[other, "dse"], rel=1e-9)
    d = loos["weighted"].loo_i.values - loos["literal"].loo_i.values
    assert sum(r["elpd_diff"] for r in pr["groups"].values()) == pytest.approx(d.sum())
    lit, ped = (np.array(cond) == "lit"), (np.array(cond) == "ped")
    vs = pr["groups"]["ped"]["vs_first"]
    assert vs["group"] == "lit"
    assert vs["diff"] == pytest.approx(d[ped].mean() - d[lit].mean())
    assert vs["se"] == pytest.approx(np.sqrt(d[ped].var(ddof=1) / ped.sum()
                                             + d[lit].var(ddof=1) / lit.sum()))
    assert vs["diff"] > 2 * vs["se"]
    mc = np.sqrt(ta.sum(1).var(ddof=1) + tb.sum(1).var(ddof=1))
    assert pr["mc_sd"] == pytest.approx(mc)
    sub = np.flatnonzero(ped)
    assert pr["groups"]["ped"]["mc_sd"] == pytest.approx(
        np.sqrt(ta[:, sub].sum(1).var(ddof=1) + tb[:, sub].sum(1).var(ddof=1)))


def test_compare_pair_group_by_cli(tmp_path, capsys):
    """The command line: --pair and --group-by print per-group results, write the pair
    into the JSON and draw both figures; a missing key, an unknown label and --group-by
    without --pair are one-line errors before any output is written."""
    import json

    ts, cfgs = _dataset(depth=1, seed=5, walks=30)
    for i, tr in enumerate(ts):
        tr.meta["condition"] = "a" if i % 2 else "b"
    _depth_fits(tmp_path, ts, cfgs)
    capsys.readouterr()
    fits = [str(tmp_path / "d0"), str(tmp_path / "d1")]
    out = {k: tmp_path / f"{k}.{e}" for k, e in (("pt", "png"), ("ps", "png"), ("j", "json"))}
    assert main(["compare", *fits, "--pair", "d1", "d0", "--group-by", "condition",
                 "--plot-traces", str(out["pt"]), "--plot-steps", str(out["ps"]),
                 "--json", str(out["j"])]) == 0
    text = capsys.readouterr().out
    assert "pair d1 − d0: Δelpd" in text and "condition = a (" in text
    assert "mean gain per trace vs a" in text
    obj = json.loads(out["j"].read_text())
    assert set(obj["pairs"][0]["groups"]) == {"a", "b"}
    assert obj["pareto_k"]["d1"]["max_k"] >= 0
    assert out["pt"].stat().st_size > 0 and out["ps"].stat().st_size > 0
    for extra, msg in ((["--pair", "d1", "d0", "--group-by", "colour"], "keys: "),
                       (["--pair", "d1", "dx"], "no fit labelled 'dx'"),
                       (["--group-by", "condition"], "--group-by needs --pair")):
        for p in out.values():
            p.unlink(missing_ok=True)
        assert main(["compare", *fits, *extra, "--json", str(out["j"])]) == 2
        assert msg in capsys.readouterr().err
        assert not out["j"].exists()


def test_write_loo_needs_no_arviz(tmp_path):
    """Writing loo.nc imports xarray, not ArviZ (whose import costs seconds), and the
    file reads back with ArviZ with its trace metadata."""
    import subprocess
    import sys

    code = f"""
import sys, torch, copy
sys.path.insert(0, {str(__import__("pathlib").Path(__file__).parent)!r})
from test_inference_compare import _dataset, _fit
from pfhdp_torch.inference.compare import write_loo
ts, cfgs = _dataset(depth=0, seed=6, walks=5)
res, model = _fit(ts, cfgs, 0)
write_loo({str(tmp_path / "loo.nc")!r}, result=res, model=model)
print("arviz" in sys.modules)
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "False"
    from pfhdp_torch.inference.compare import _load

    idata = _load(tmp_path / "loo.nc")
    assert "trace_person" in idata.log_likelihood.coords
    assert "point_log_likelihood" in idata.groups()


def test_bench_loo_smoke(capsys):
    from _bench import run_benchmark

    assert run_benchmark("bench_loo", "--smoke") == 0
    out = capsys.readouterr().out
    assert out.count("ratio") == 2
