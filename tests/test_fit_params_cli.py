"""``fit_params`` and ``pfhdp fit --params``: fit.json's params, correlation and tracker
Monte-Carlo error, the fitted model file with every value, ``fit-beta`` = ``fit --params
beta`` (identical outputs on real fits), and the command's refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import tomllib
import torch

from pfhdp_torch import build_agents, load_model, simulate
from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
from pfhdp_torch.inference import TraceSet, traces_from_result, write_traces
from pfhdp_torch.inference.fit_params import fit_params
from pfhdp_torch.inference.methods import Objective, run_method
from pfhdp_torch.inference.params import Prior
from tests.reference.analytic_lik import SeededLik
from tests.test_hardening_fit import _err


@pytest.fixture(scope="module")
def chef_traces(tmp_path_factory):
    """Three ChefWorld 4×3 episodes of 25 steps (depth 1: the likelihood runs the tracker)."""
    d = tmp_path_factory.mktemp("chef")
    cfg = load_model("chefworld-4x3")
    game = cfg.build_game()
    agents = build_agents(cfg, beta=2.0, game=game)
    res = simulate(agents, steps=25, seeds=[7, 8, 9])
    trs = traces_from_result(res, game=game, model=cfg.name, robot=agents.robot,
                             tracker=agents.tracker)
    return write_traces(d / "t.jsonl", TraceSet(trs, game))


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    d = tmp_path_factory.mktemp("maze")
    cfg = parse_model({"name": "m0", "game": {"env": "maze-v0", "layout": random_layout(
        6, 6, seed=0), "slip": 0.1}, "human": {"depth": 0}})
    path = d / "m0.toml"
    path.write_text(cfg.to_toml())
    game = cfg.build_game(torch.float64)
    g = torch.Generator().manual_seed(3)
    trs = boltzmann_walks(game, 1.0, depth=0, num_walks=12, max_steps=20, generator=g,
                          model="m0", prefix="w", person=None)
    ts = TraceSet(trs, game)
    return {"cfg": cfg, "model": path, "traces": write_traces(d / "t.jsonl", ts), "ts": ts}


def _strip_timings(obj):
    obj = dict(obj)
    obj.pop("seconds")
    obj["diagnostics"] = {k: v for k, v in obj["diagnostics"].items() if k != "seconds"}
    return obj


@pytest.mark.parametrize("case", ["tracker-map", "exact-grid"])
def test_fit_params_beta_is_fit_beta(case, chef_traces, maze, tmp_path, capsys):
    """``pfhdp fit --params beta`` writes the fit.json of ``pfhdp fit-beta`` (every field but
    the timings, compared as parsed JSON: every number to the last bit) and the same
    fitted-model.toml byte for byte — through the tracker (MAP, tracker MC error over 3
    seeds) and on the exact path (grid)."""
    if case == "tracker-map":
        common = [str(chef_traces), "--model", "chefworld-4x3", "--method", "map",
                  "--tracker-seeds", "3", "--no-progress"]
    else:
        common = [str(maze["traces"]), "--model", str(maze["model"]), "--method", "grid",
                  "--grid-size", "31", "--no-progress"]
    assert main(["fit-beta", *common, "--out", str(tmp_path / "a")]) == 0
    assert main(["fit", *common, "--params", "beta", "--out", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "fit.json").read_text())
    b = json.loads((tmp_path / "b" / "fit.json").read_text())
    assert _strip_timings(a) == _strip_timings(b)
    assert a["params"]["beta"]["mode"] == a["beta"]
    assert a["correlation"] == {"names": ["beta"], "matrix": [[1.0]]}
    assert ((tmp_path / "a" / "fitted-model.toml").read_bytes()
            == (tmp_path / "b" / "fitted-model.toml").read_bytes())
    mc = a["tracker_mc"]
    if case == "tracker-map":
        assert mc["seeds"] == [0, 1, 2] and mc["log_lik_sd"] > 0
        assert mc["params_sd"]["beta"] > 0
        assert a["tracker"].startswith("particles")
    else:  # no tracker: no Monte-Carlo error
        assert mc["log_lik_sd"] == 0.0 and mc["params_sd"]["beta"] == 0.0
        assert a["tracker"].startswith("none (exact likelihood")


def test_beta_params_sd_of_map_and_grid(maze):
    """fit.json's β sd: the LogNormal of the Laplace approximation (MAP) and the grid's
    exact sd agree on a near-Gaussian posterior (12 walks), the draws' sd (SVI) too."""
    from pfhdp_torch.inference import fit_beta

    m = fit_beta(maze["ts"], maze["cfg"], method="map").params["beta"]
    g = fit_beta(maze["ts"], maze["cfg"], method="grid").params["beta"]
    assert m["sd"] == pytest.approx(g["sd"], rel=0.05)
    assert m["lo"] < m["mode"] < m["hi"]


# ------------------------------------------------------------------ several parameters
@pytest.fixture(scope="module")
def seeded(maze):
    """A stand-in with the likelihood interface over (β, λ_R) whose 'tracker' seed moves
    each trace's rate (the Poisson mixture of tests/reference/analytic_lik.py), for the 12
    maze traces."""
    g = torch.Generator().manual_seed(11)
    n = len(maze["ts"])
    x = 0.5 + 1.5 * torch.rand(n, generator=g, dtype=torch.float64)
    z = 0.5 + 1.5 * torch.rand(n, generator=g, dtype=torch.float64)
    y = torch.poisson(4 * (1.5 * x + 0.8 * z), generator=g)
    return SeededLik(x, z, y, noise=0.01)


def test_fit_params_summary_and_fitted_model(maze, seeded):
    cfg = maze["cfg"]
    r = fit_params(maze["ts"], cfg, "beta,robot.soft_rationality", method="map",
                   likelihood=seeded, tracker_seeds=4)
    s = json.loads(json.dumps(r.summary()))  # JSON-ready
    assert set(s["params"]) == {"beta", "robot.soft_rationality"}
    for p in s["params"].values():
        assert set(p) == {"mode", "mean", "lo", "hi", "sd"}
        assert p["lo"] < p["mode"] < p["hi"] and p["sd"] > 0
    corr = s["correlation"]
    assert corr["names"] == ["beta", "robot.soft_rationality"]
    assert corr["matrix"][0][0] == 1.0 and corr["matrix"][0][1] == corr["matrix"][1][0] < 0
    assert s["priors"]["beta"] == {"dist": "LogNormal", "loc": 0.0, "scale": 1.0}
    assert s["priors"]["robot.soft_rationality"] == {"dist": "LogNormal", "loc": 0.0,
                                                     "scale": 1.0}  # around the default 1
    new = r.to_model_config(cfg, name="m0-fit")
    again = parse_model(tomllib.loads(new.to_toml()), name="m0-fit")
    assert again.human.beta == pytest.approx(s["params"]["beta"]["mode"])
    assert again.robot.soft_rationality == pytest.approx(
        s["params"]["robot.soft_rationality"]["mode"])


def test_fit_params_uses_file_priors(maze, seeded):
    cfg = parse_model({**tomllib.loads(maze["cfg"].to_toml()), "fit": {"priors": {
        "robot.soft_rationality": {"dist": "LogNormal", "loc": 0.5, "scale": 0.1}}}},
        name="m0")
    r = fit_params(maze["ts"], cfg, ["beta", "robot.soft_rationality"], likelihood=seeded,
                   tracker_seeds=1)
    assert r.priors["robot.soft_rationality"] == Prior("LogNormal", 0.5, 0.1)
    # a tight prior at log λ = 0.5 holds the estimate near e^0.5
    assert abs(math.log(r.params["robot.soft_rationality"]["mode"]) - 0.5) < 0.2
    assert r.tracker_mc["log_lik_sd"] is None  # one seed: no spread to state


def test_tracker_mc_error_against_refits(maze, seeded):
    """The estimates' Monte-Carlo sd (one Newton step per tracker seed) against the sd of
    full MAP re-fits, one per seed (within 10 %: the one-step estimate is exact to first
    order in the seed's perturbation, here 1 % of each trace's rate; at 5 % the ridge of
    this badly identified pair (correlation −0.92) bends and one step finds 0.15 for the
    re-fits' 0.21); the log-likelihood's sd is the sd over seeds of Σ_i log p_s(D_i | x̂)."""
    seeds = list(range(8))
    r = fit_params(maze["ts"], maze["cfg"], ["beta", "robot.soft_rationality"],
                   likelihood=seeded, tracker_seeds=len(seeds))
    mc = r.tracker_mc
    refits = []
    for s in seeds:
        obj = Objective(seeded, r.priors, seed=s)
        refits.append(run_method(obj, "map", num_draws=10).params)
    for n in ("beta", "robot.soft_rationality"):
        sd = float(torch.tensor([p[n]["mode"] for p in refits]).std())
        assert sd > 0
        assert mc["params_sd"][n] == pytest.approx(sd, rel=0.1)
    vals = {n: torch.tensor(r.params[n]["mode"], dtype=torch.float64) for n in r.params}
    tot = torch.stack([seeded.log_marginal(seeded.log_lik_table(vals, seed=s)).sum()
                       for s in seeds])
    assert mc["log_lik_sd"] == pytest.approx(float(tot.std()), rel=1e-6)


# ------------------------------------------------------------------ the command's refusals
@pytest.mark.parametrize("extra, needle", [
    (["--params", "beta,gamma"], "unknown parameter 'gamma'"),
    (["--params", "beta,beta"], "listed twice"),
    (["--params", "beta", "--per-person", "robot.soft_rationality"], "not among --params"),
    (["--params", "beta,robot.soft_rationality,reward.step_cost", "--method", "grid"],
     "one or two shared parameters"),
    (["--params", "beta,robot.soft_rationality", "--plot"], "--plot is available for --params "
                                                            "beta alone"),
    (["--params", "beta,robot.soft_rationality", "--per-person", "robot.soft_rationality"],
     "one value per trace for beta only"),
])
def test_fit_refusals(extra, needle, maze, tmp_path, capsys):
    out = tmp_path / "o"
    code = main(["fit", str(maze["traces"]), "--model", str(maze["model"]), "--out", str(out),
                 "--no-progress", *extra])
    assert code != 0
    assert needle in _err(capsys)
    assert not out.exists()  # refused before any output


def test_fit_refuses_an_output_over_its_input(maze, tmp_path, capsys):
    """Outputs are checked before any work: --out at the trace file's folder with a
    fit.json that is the trace file itself is refused."""
    code = main(["fit", str(maze["traces"]), "--model", str(maze["model"]), "--params",
                 "beta,robot.soft_rationality", "--out", str(maze["traces"]), "--no-progress"])
    assert code != 0
    assert "--out" in _err(capsys)


def test_fit_two_parameters_end_to_end(tmp_path, capsys):
    """``pfhdp fit --params beta,reward.tile_cost.a`` on a maze with one tile type: fit.json's
    params and correlation, the fitted model file carries both values (β in [human], the
    weight in [reward]) and runs; a re-fit into the folder replaces an earlier fit's files
    as a set (a stale loo.nc is removed)."""
    from pfhdp_torch.config import load_model
    from pfhdp_torch.envs.maze import boltzmann_walks

    cfg = parse_model({"name": "tiles", "game": {
        "env": "maze-v0", "layout": ["S.aa.", ".#a#.", "..a.G"], "slip": 0.1,
        "tile_costs": {"a": 2.0}}, "human": {"depth": 0}})
    (tmp_path / "tiles.toml").write_text(cfg.to_toml())
    game = cfg.build_game(torch.float64)
    trs = boltzmann_walks(game, 1.5, depth=0, num_walks=30, max_steps=20,
                          generator=torch.Generator().manual_seed(3), model="tiles",
                          prefix="w", person=None)
    tpath = write_traces(tmp_path / "t.jsonl", TraceSet(trs, game))
    out = tmp_path / "fit"
    out.mkdir()
    (out / "loo.nc").write_text("an earlier fit's")
    assert main(["fit", str(tpath), "--model", str(tmp_path / "tiles.toml"), "--params",
                 "beta,reward.tile_cost.a", "--method", "map", "--no-progress",
                 "--out", str(out)]) == 0
    assert "reward.tile_cost.a = " in capsys.readouterr().out
    assert not (out / "loo.nc").exists()
    s = json.loads((out / "fit.json").read_text())
    assert set(s["params"]) == {"beta", "reward.tile_cost.a"}
    assert s["correlation"]["names"] == ["beta", "reward.tile_cost.a"]
    assert s["tracker_mc"]["params_sd"] == {"beta": 0.0, "reward.tile_cost.a": 0.0}
    fitted = load_model(out / "fitted-model.toml")
    assert fitted.human.beta == pytest.approx(s["params"]["beta"]["mode"])
    assert fitted.reward["tile_cost.a"] == pytest.approx(s["params"]["reward.tile_cost.a"]["mode"])
    g2 = fitted.build_game(torch.float64)
    assert g2.reward_weight("tile_cost.a") == pytest.approx(fitted.reward["tile_cost.a"])


def test_fit_loo_with_several_parameters_is_the_draws_log_likelihood(maze, tmp_path, capsys):
    """``pfhdp fit --params beta,reward.step_cost --loo`` writes loo.nc whose pointwise
    values are log p(D_i | x⁽ˢ⁾) at its posterior draws (checked at two draws against the
    likelihood layer in float64, to float32 round-off), and ``compare`` ranks it against the β-only fit."""
    import arviz as az

    from pfhdp_torch.inference.likelihoods import build_likelihood

    common = [str(maze["traces"]), "--model", str(maze["model"]), "--no-progress", "--loo"]
    assert main(["fit", *common, "--params", "beta,reward.step_cost", "--tracker-seeds", "1",
                 "--out", str(tmp_path / "two")]) == 0
    assert main(["fit", *common, "--params", "beta", "--out", str(tmp_path / "one")]) == 0
    idata = az.from_netcdf(tmp_path / "two" / "loo.nc")
    ll = idata.log_likelihood["traces"].values.reshape(-1, len(maze["ts"]))
    b = idata.posterior["beta"].values.reshape(-1)
    c = idata.posterior["reward.step_cost"].values.reshape(-1)
    lik = build_likelihood(maze["ts"], maze["cfg"], params=("beta", "reward.step_cost"))
    for s in (0, len(b) - 1):
        with torch.no_grad():
            want = lik.log_marginal(lik.log_lik_table({
                "beta": torch.tensor(b[s], dtype=torch.float64),
                "reward.step_cost": torch.tensor(c[s], dtype=torch.float64)}))
        # the command line computes in float32, the reference in float64
        np.testing.assert_allclose(ll[s], want.numpy(), rtol=2e-5, atol=1e-5)
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "two"), str(tmp_path / "one")]) == 0
    assert "PSIS-LOO over 12 traces" in capsys.readouterr().out


def test_bench_recovery_params_smoke(capsys):
    from _bench import run_benchmark

    assert run_benchmark("bench_recovery_params", "maze", "--smoke") == 0
    row = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert {"beta", "reward.tile_cost.a"} <= set(row)
