"""Fitting β (and θ̂) to traces (docs/model.md §7): the Pyro model's enumeration, recovery on
simulated ChefWorld traces (a fast version of benchmarks/bench_fit_beta.py), games without
a robot, the all-optimal warning, per-person β, exports, and ``pfhdp fit-beta``."""

from __future__ import annotations

import json
import math
import warnings

import pyro
import pytest
import torch
from pyro.infer import Trace_ELBO, TraceEnum_ELBO

from pfhdp_torch import RationalityUnidentifiedWarning, build_agents, load_model, simulate
from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.inference import (
    TraceSet,
    build_beta_model,
    fit_beta,
    read_traces,
    traces_from_result,
    write_traces,
)
from pfhdp_torch.inference.fit import _log_joint


def _traces(cfg, beta, seeds, steps, *, person=None, game=None):
    game = game or cfg.build_game()
    agents = build_agents(cfg, beta=beta, game=game)
    res = simulate(agents, steps=steps, seeds=seeds)
    trs = traces_from_result(res, game=game, model=cfg.name, robot=agents.robot,
                             tracker=agents.tracker, person=person, prefix=f"{person}-s")
    return trs, res


@pytest.fixture(scope="module")
def chef():
    cfg = load_model("chefworld-4x3")
    game = cfg.build_game()
    trs, res = _traces(cfg, 2.0, [100, 101, 102, 103], 100, game=game)
    return cfg, TraceSet(trs, game), res


# ----------------------------------------------------------- a maze without a robot
def _maze_cfg(beta=1.5):
    """A corridor 0 … 6 with terminal ends; the goal θ is end 0 or end 6 (reward 1 on
    arriving there, −0.1 per step elsewhere); the robot has one no-op action; γ = 1."""
    S, goals = 7, (0, 6)
    moves = (-1, 1, 0)  # left, right, stay
    ns = [[[min(max(s + m, 0), S - 1)] for m in moves] for s in range(S)]
    reward = [[[[(1.0 if ns[s][a][0] == g else -0.1) for g in goals]] for a in range(3)]
              for s in range(S)]
    initial = [0.0] * S
    initial[3] = 1.0
    return parse_model({
        "name": "maze-7",
        "game": {"env": "tensors", "reward": reward, "next_state": ns,
                 "terminal": [s in goals for s in range(S)], "initial": initial,
                 "gamma": 1.0},
        "human": {"beta": beta, "depth": 1},
        "tracker": {"num_particles": 8},
    })


@pytest.fixture(scope="module")
def maze():
    cfg = _maze_cfg()
    game = cfg.build_game()
    assert game.num_actions_r == 1 and game.gamma == 1.0
    trs, res = [], None
    for k, (beta, person) in enumerate(((0.7, "ann"), (4.0, "bob"))):
        t, res = _traces(cfg, beta, list(range(10 * k, 10 * k + 10)), 40, person=person,
                         game=game)
        trs += t
    return cfg, TraceSet(trs, game)


# ======================================================================= the model
@pytest.mark.parametrize("theta_known", [False, True])
def test_enumerated_pyro_model_equals_the_marginal_log_joint(chef, theta_known):
    # TraceEnum_ELBO with the latents conditioned and an empty guide is −log p(β, data)
    # with θ̂ summed out exactly; _log_joint is the same in log-β coordinates (+ log β)
    cfg, ts, _ = chef
    model = build_beta_model(ts, cfg, theta_known=theta_known)
    elbo = Trace_ELBO() if theta_known else TraceEnum_ELBO(max_plate_nesting=2)
    for beta in (0.5, 2.0):
        cond = pyro.poutine.condition(model, data={"beta": torch.tensor(beta)})
        loss = torch.tensor(elbo.loss(cond, lambda: None))
        u = torch.tensor([math.log(beta)])
        torch.testing.assert_close(-loss, _log_joint(model, u) - u[0], rtol=1e-5, atol=1e-3)


def test_per_person_pyro_model_equals_the_marginal_log_joint(maze):
    cfg, ts = maze
    model = build_beta_model(ts, cfg, theta_known=True, per_person=True)
    v = torch.tensor([0.3, math.log(0.8), -0.5, 1.2])
    data = {"log_beta_loc": v[0], "log_beta_scale": v[1].exp(), "log_beta_z": v[2:]}
    loss = torch.tensor(Trace_ELBO().loss(
        pyro.poutine.condition(model, data=data), lambda: None))
    torch.testing.assert_close(-loss, _log_joint(model, v) - v[1], rtol=1e-5, atol=1e-3)


def test_tracker_runs_once_when_beta_r_is_fixed(chef, monkeypatch):
    cfg, ts, _ = chef
    model = build_beta_model(ts, cfg)
    calls = []
    monkeypatch.setattr(model, "track", lambda *a, **k: calls.append(1))
    for beta in (0.5, 1.0, torch.tensor(2.0, requires_grad=True)):
        tab = model.log_lik_table(beta)
        assert tab.shape == (4, 4)
    assert calls == []
    lp = model.log_pi(2.0)  # one batched expression over [trace, time]
    assert lp.shape == (4, 100, 4, 5)


# ==================================================================== recovery
@pytest.mark.parametrize("method", ["grid", pytest.param("map", marks=pytest.mark.slow)])
def test_fast_recovery_chefworld(chef, method):
    # fast version of benchmarks/bench_fit_beta.py: 4 traces × 100 steps at β = 2 with
    # θ̂ unknown; the 90% interval covers the truth, the point estimate is within 20%,
    # and every trace's θ̂ is recovered (deterministic: fixed seeds).
    cfg, ts, res = chef
    model = build_beta_model(ts, cfg)
    fit = fit_beta(ts, cfg, method=method, model=model)
    assert fit.beta_lo <= 2.0 <= fit.beta_hi, (method, fit.beta_lo, fit.beta_hi)
    assert abs(fit.beta - 2.0) / 2.0 < 0.2, (method, fit.beta)
    assert fit.beta_lo < fit.beta < fit.beta_hi
    assert (fit.theta_posterior.argmax(-1) == res.theta).all()
    torch.testing.assert_close(fit.theta_posterior.sum(-1), torch.ones(4))
    assert not fit.all_optimal
    assert fit.diagnostics["tracker_ess_min"] >= 1
    if method == "map":
        assert fit.elbo and fit.diagnostics["is_ess"] > 10


def test_svi_and_theta_known(chef):
    cfg, ts, res = chef
    fit = fit_beta(ts, cfg, method="svi", theta_known=True, num_steps=200)
    assert fit.beta_lo <= 2.0 <= fit.beta_hi and len(fit.elbo) == 200
    assert torch.equal(fit.theta_posterior.argmax(-1), res.theta)
    assert fit.theta_posterior.max(-1).values.eq(1).all()


# ======================================================================= intervals
#: Φ⁻¹(0.95), from torch's own normal quantile (not the constant of the code under test)
Z95 = float(torch.distributions.Normal(torch.tensor(0.0, dtype=torch.float64), 1.0)
            .icdf(torch.tensor(0.95, dtype=torch.float64)))


@pytest.mark.parametrize("method, key", [("map", "laplace_sd"), ("svi", "guide_sd")])
def test_normal_intervals_are_the_5_and_95_percent_quantiles(maze, method, key):
    # MAP (Laplace) and SVI (AutoNormal) report log β ~ N(m, sd²): the 90 % interval is
    # m ± Φ⁻¹(0.95) sd = m ± 1.6449 sd (not ± 1.96 sd, a 95 % interval)
    import copy

    cfg, ts = maze
    cfg = copy.deepcopy(cfg)
    cfg.human.depth = 0  # Q* only: the interval's arithmetic is what is checked
    fit = fit_beta(ts, cfg, method=method, theta_known=True, num_steps=30, num_draws=20)
    sd = fit.diagnostics[key][0]
    assert abs(Z95 - 1.6448536) < 1e-7 and sd > 0.01
    width = math.log(fit.beta_hi) - math.log(fit.beta_lo)
    assert width == pytest.approx(2 * Z95 * sd, rel=1e-6)


def test_grid_quantiles_of_an_analytic_posterior():
    # a normal density of log β on a grid of 201 points (step du = 0.012 = 0.06 sd): the
    # quantiles interpolate the cdf at the grid points (the midpoint rule) and are exact to
    # O(du²) (measured 2.4e-4 at the 5 % and 95 % quantiles, 0 at the median by symmetry);
    # the cdf at the cells' right ends instead would be du / 2 = 0.006 off everywhere
    from pfhdp_torch.inference.fit import _grid_quantile

    m, s = 0.7, 0.2
    u = torch.linspace(m - 6 * s, m + 6 * s, 201, dtype=torch.float64)
    dens = torch.exp(-0.5 * ((u - m) / s) ** 2) / (s * math.sqrt(2 * math.pi))
    assert abs(_grid_quantile(u, dens, 0.5) - m) < 1e-8  # the mass past ± 6 sd: 2e-9
    for q, want in ((0.05, m - Z95 * s), (0.95, m + Z95 * s)):
        assert abs(_grid_quantile(u, dens, q) - want) < 1e-3, q


# ============================================================ games without a robot
def test_maze_without_robot_per_person(maze):
    cfg, ts = maze
    fit = fit_beta(ts, cfg, method="map", theta_known=True, per_person=True)
    pb = fit.person_beta
    assert set(pb) == {"ann", "bob"}
    assert pb["ann"]["beta"] < pb["bob"]["beta"]
    for name, truth in (("ann", 0.7), ("bob", 4.0)):
        assert pb[name]["lo"] < truth < pb[name]["hi"], (name, pb[name])
    single = fit_beta(TraceSet([t for t in ts if t.person == "bob"], ts.game), cfg,
                      method="grid", theta_known=True)
    assert single.beta_lo < 4.0 < single.beta_hi


def test_all_optimal_actions_warn_instead_of_a_silent_huge_beta():
    cfg = _maze_cfg()
    game = cfg.build_game()
    trs, _ = _traces(cfg, 200.0, list(range(6)), 30, game=game)
    ts = TraceSet(trs, game)
    with pytest.warns(RationalityUnidentifiedWarning, match="no finite β maximises it"):
        fit = fit_beta(ts, cfg, method="grid", theta_known=True)
    assert fit.all_optimal and any("set by the prior" in n for n in fit.notes)
    assert fit.summary()["all_optimal"] is True
    # the prior bounds the estimate (LogNormal(0, 1): the posterior sits in its tail)
    assert fit.beta_hi < math.exp(5)


# ====================================================================== outputs
def test_inference_data_plot_and_model_file(chef, tmp_path, monkeypatch):
    cfg, ts, _ = chef
    fit = fit_beta(ts, cfg, method="grid", num_draws=400)
    idata = fit.to_inference_data()
    assert set(idata.groups()) >= {"posterior", "observed_data", "constant_data"}
    assert idata.posterior["beta"].shape == (4, 100)
    assert idata.posterior["theta"].shape == (4, 100, 4)
    assert list(idata.posterior["trace"].values) == ts.ids
    fit.plot(tmp_path / "p.png", truth=2.0)
    assert (tmp_path / "p.png").stat().st_size > 1000
    monkeypatch.chdir(tmp_path)
    path = fit.save_model(name="cw-fitted")
    assert path == tmp_path / "models" / "cw-fitted.toml"
    again = load_model("cw-fitted")
    assert again.human.beta == pytest.approx(fit.beta) and again.robot.beta_r == 2.0
    rc = main(["simulate", "cw-fitted", "--seeds", "1", "--steps", "3", "--out",
               str(tmp_path / "sim"), "--no-progress"])
    assert rc == 0


@pytest.mark.slow
def test_share_beta_grid_and_map_run_through_the_tracker(chef):
    # β_R = β: each evaluation re-runs the differentiable tracker; the recorded β_R of
    # these traces was the true β, so the estimate agrees with the fixed-β_R fit
    cfg, ts, _ = chef
    short = TraceSet([t for t in ts][:2], ts.game)
    fixed = fit_beta(short, cfg, method="grid", num_particles=20)
    shared = fit_beta(short, cfg, method="grid", share_beta=True, num_particles=20,
                      grid_size=25)
    assert abs(math.log(shared.beta / fixed.beta)) < 0.25
    m = fit_beta(short, cfg, method="map", share_beta=True, num_particles=10)
    # one loss per gradient of the Newton–secant search, plus two for the Laplace curvature
    assert math.isfinite(m.beta) and len(m.elbo) == m.diagnostics["gradient_evaluations"] - 2


# ====================================================================== CLI
def test_cli_fit_beta(maze, tmp_path):
    cfg, ts = maze
    model_file = tmp_path / "maze-7.toml"
    model_file.write_text(cfg.to_toml())
    tr_file = write_traces(tmp_path / "maze.csv", ts)
    out = tmp_path / "fit"
    rc = main(["fit-beta", str(tr_file), "--model", str(model_file), "--method", "grid",
               "--theta-known", "--out", str(out), "--no-progress", "--plot"])
    assert rc == 0
    fit = json.loads((out / "fit.json").read_text())
    for key in ("beta_mean", "beta_lo", "beta_hi", "theta_posterior", "beta", "diagnostics"):
        assert key in fit
    assert fit["beta_lo"] < fit["beta_mean"] < fit["beta_hi"]
    assert set(fit["theta_posterior"]) == set(ts.ids)
    assert (out / "posterior.png").is_file() and (out / "fitted-model.toml").is_file()
    assert load_model(out / "fitted-model.toml").human.beta == pytest.approx(fit["beta"])


def test_cli_fit_beta_errors(maze, tmp_path, capsys):
    cfg, ts = maze
    model_file = tmp_path / "maze-7.toml"
    model_file.write_text(cfg.to_toml())
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"record": "step", "trace": "a", "step": 0, "state": 3, "action_r": 0, '
                   '"action_h": 7}\n')
    cases = [
        ([str(bad), "--model", str(model_file)], "action_h = 7 is not an action"),
        ([str(tmp_path / "none.jsonl"), "--model", str(model_file)], "does not exist"),
        ([str(bad), "--model", "no-such-model"], "no model named"),
        ([str(bad), "--model", str(model_file), "--method", "grid", "--per-person"],
         "cannot be combined"),
        ([str(bad), "--model", str(model_file), "--method", "mcmc"], "invalid choice"),
    ]
    for args, msg in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                rc = main(["fit-beta", *args, "--out", str(tmp_path / "o"), "--no-progress"])
            except SystemExit as exc:
                rc = exc.code
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("pfhdp: error:"), (args, err)
        assert msg in err[0], (msg, err)
    assert not (tmp_path / "o").exists()


def test_read_traces_then_fit_from_file(chef, tmp_path):
    cfg, ts, _ = chef
    p = write_traces(tmp_path / "t.jsonl", ts)
    again = read_traces(p, ts.game, model_name="chefworld-4x3")
    fit = fit_beta(again, cfg, method="grid")
    assert 1.5 < fit.beta < 2.8


def test_grid_posterior_resolves_a_narrow_posterior(chef):
    # the grid's 90% interval equals quantiles of the log joint evaluated directly on a
    # very fine grid over the same region (an independent brute-force integration)
    import math

    from pfhdp_torch.inference.fit import _log_joint

    cfg, ts, _ = chef
    model = build_beta_model(ts, cfg)
    fit = fit_beta(ts, cfg, method="grid", model=model)
    lo, hi = math.log(fit.beta_lo) - 0.3, math.log(fit.beta_hi) + 0.3
    u = torch.linspace(lo, hi, 1201, dtype=torch.float64)
    lj = torch.tensor([float(_log_joint(model, torch.tensor([float(x)]))) for x in u],
                      dtype=torch.float64)
    cdf = torch.softmax(lj, 0).cumsum(0)
    q05 = float(u[int(torch.searchsorted(cdf, torch.tensor(0.05, dtype=cdf.dtype)))])
    q95 = float(u[int(torch.searchsorted(cdf, torch.tensor(0.95, dtype=cdf.dtype)))])
    step = float(u[1] - u[0])
    assert abs(math.log(fit.beta_lo) - q05) < 3 * step + 0.01
    assert abs(math.log(fit.beta_hi) - q95) < 3 * step + 0.01
