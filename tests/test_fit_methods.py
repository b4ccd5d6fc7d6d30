"""``fit_beta`` on the trace likelihood (docs/model.md §7): NUTS with real chains, MAP
through the tracker with ``share_beta``, and the all-actions-optimal warning.

The tiny game and its exact (atom-prior, no-jitter) tracker are those of
``tests/test_likelihood.py``; there the exact 1-D posterior of log β on a fine grid is the
reference every method is compared with.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import warnings

import pytest
import torch
from test_likelihood import _arrays, _atoms, _cfg, _history, _trace

from pfhdp_torch import (
    RationalityUnidentifiedWarning,
    build_agents,
    load_model,
    simulate,
    trace_log_likelihood,
)
from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.inference import (
    TraceSet,
    TrackerSettings,
    build_beta_model,
    fit_beta,
    traces_from_result,
    write_traces,
)
from pfhdp_torch.inference.fit import _log_joint, _maximise_1d

F64 = torch.float64


@pytest.fixture(scope="module")
def tiny():
    cfg = _cfg(1)
    game = cfg.build_game(dtype=F64)
    ts = TraceSet([_trace(f"t{i}", _history(10 + i, 30)) for i in range(4)], game)
    return cfg, ts


def _fine_grid(model, lo=-3.0, hi=3.0, n=601, seed=None):
    """Brute-force posterior of u = log β on a fine grid: (u, normalised weights)."""
    u = torch.linspace(lo, hi, n, dtype=F64)
    with torch.no_grad():
        lj = torch.stack([_log_joint(model, x.reshape(1), seed=seed) for x in u])
    return u, torch.softmax(lj.double(), 0)


def _quantile(u, w, q):
    return float(u[int(torch.searchsorted(w.cumsum(0), torch.tensor(q, dtype=F64)))])


# ------------------------------------------------------------ fast reference checks
# The references below use only values of the public likelihood (checked against a brute
# force in tests/test_likelihood.py) and the prior written out here, never the fit's own
# log density or gradients.
def _log_density(ts, cfg, st, u: float, *, share_beta: bool, beta_density: bool) -> float:
    """log p(·, data) up to a constant at β = eᵘ, prior LogNormal(0, 1): the density of
    log β (−u²/2, the Jacobian included) or of β itself (−u²/2 − u)."""
    ll = float(trace_log_likelihood(ts, cfg, math.exp(u), share_beta=share_beta, tracker=st))
    return ll - 0.5 * u * u - (u if beta_density else 0.0)


def _derivatives(fn, u: float, h: float = 1e-2) -> tuple[float, float]:
    """(F′(u), F″(u)) by central differences of values (exact tracker: smooth in u)."""
    f0, fp, fm = fn(u), fn(u + h), fn(u - h)
    return (fp - fm) / (2 * h), (fp - 2 * f0 + fm) / (h * h)


@pytest.fixture(scope="module")
def through_tracker():
    # the tiny game with a sharp soft robot (λ_R = 20) and traces of a β = 1 human: here
    # the robot's model of her rationality moves her tracker's estimate enough that the
    # tracker's share of d log p / d log β matters at the mode (checked in the test)
    a = _arrays()
    cfg = parse_model({
        "name": "tiny-sharp",
        "game": {"env": "tensors", "reward": a["reward"].tolist(),
                 "next_state": a["next_state"].tolist(), "gamma": a["gamma"]},
        "human": {"depth": 1}, "robot": {"depth": 1, "soft_rationality": 20.0, "beta_r": 1.3},
        "tracker": {"num_particles": 50, "kappa": 0.0}})
    game = cfg.build_game(dtype=F64)
    ag = build_agents(cfg, beta=1.0, game=game)
    res = simulate(ag, steps=30, seeds=[0, 1, 2])
    ts = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                                     tracker=ag.tracker), game)
    return cfg, ts, TrackerSettings(kappa=None, atoms=_atoms())


def test_share_beta_per_person_map_takes_the_fixed_randomness_hessian(through_tracker,
                                                                      monkeypatch):
    # MAP with a β per person and β_R = β: Adam's mode, then the Laplace Hessian with the
    # tracker's random numbers held fixed (fit._fixed_hessian, once); a finite fit whose
    # interval holds its estimate, and the same fit again from the same seed
    import dataclasses

    from pfhdp_torch.inference import fit as fit_mod

    cfg, ts, st = through_tracker
    people = TraceSet([dataclasses.replace(t, person=f"p{i % 2}")
                       for i, t in enumerate(ts.traces)], ts.game)
    calls = []
    hessian = fit_mod._fixed_hessian
    monkeypatch.setattr(fit_mod, "_fixed_hessian",
                        lambda m, v: calls.append(v) or hessian(m, v))
    kw = dict(method="map", share_beta=True, per_person=True, num_steps=20, seed=0,
              tracker=st)
    fit = fit_beta(people, cfg, **kw)
    assert len(calls) == 1
    assert 0 < fit.beta_lo < fit.beta < fit.beta_hi < math.inf
    assert set(fit.person_beta) == {"p0", "p1"}
    again = fit_beta(people, cfg, **kw)
    assert (again.beta, again.beta_lo, again.beta_hi) == (fit.beta, fit.beta_lo, fit.beta_hi)


def test_share_beta_map_is_the_mode_through_the_tracker(through_tracker):
    cfg, ts, st = through_tracker
    fit = fit_beta(ts, cfg, method="map", share_beta=True, tracker=st)
    u_hat = math.log(fit.beta)

    def density(u):  # the shared-β density of log β (the MAP's objective), values only
        return _log_density(ts, cfg, st, u, share_beta=True, beta_density=False)

    d1, d2 = _derivatives(density, u_hat)
    assert d2 < 0
    sd_ref = 1 / math.sqrt(-d2)
    # first-order optimality: the MAP lies within 0.1 posterior sd of the mode
    assert abs(d1) * sd_ref < 0.1, (fit.beta, d1, sd_ref)
    # the Laplace sd is 1/√(−F″) (F″ of the log-β density = F″ of the β density)
    assert fit.diagnostics["laplace_sd"][0] == pytest.approx(sd_ref, rel=0.1)
    assert fit.beta_lo < fit.beta < fit.beta_hi
    # the test is sensitive to the tracker path: with β_R frozen at β̂ (traces recording
    # β_R = β̂, no share) the derivative at β̂ differs by the tracker's part, which alone
    # would move the mode by more than 0.15 sd (so dropping the gradient through the
    # tracker fails the 0.1 sd check above)
    frozen = TraceSet([dataclasses.replace(t, robot=dict(t.robot, beta_r=fit.beta))
                       for t in ts], ts.game)
    d1_frozen, _ = _derivatives(lambda u: _log_density(frozen, cfg, st, u, share_beta=False,
                                                       beta_density=False), u_hat)
    assert abs(d1 - d1_frozen) * sd_ref > 0.15, (d1, d1_frozen, sd_ref)


def test_nuts_matches_a_reference_posterior_of_log_beta():
    # few data: a wide posterior (sd ≈ 0.5), where a missing Jacobian of log β (a shift
    # of the mean by ≈ sd² ≈ 0.5 sd) is several Monte Carlo standard errors
    cfg = _cfg(1)
    game = cfg.build_game(dtype=F64)
    ts = TraceSet([_trace(f"w{i}", _history(20 + i, 12)) for i in range(2)], game)
    st = TrackerSettings(kappa=None, atoms=_atoms())
    fit = fit_beta(ts, cfg, method="nuts", tracker=st, num_warmup=60, num_samples=150,
                   num_chains=2, seed=3)
    u = torch.linspace(-4.0, 2.0, 241, dtype=F64)
    lp = torch.tensor([_log_density(ts, cfg, st, x, share_beta=False, beta_density=False)
                       for x in u.tolist()], dtype=F64)
    w = torch.softmax(lp, 0)
    mean = float((w * u).sum())
    sd = math.sqrt(float((w * u * u).sum()) - mean ** 2)
    draws = fit.draws["log_beta"]
    ess = fit.diagnostics["ess_bulk"]
    assert ess > 50 and fit.diagnostics["divergences"] == 0, fit.diagnostics
    assert abs(float(draws.mean()) - mean) < 3 * sd / math.sqrt(ess), (float(draws.mean()),
                                                                       mean, sd, ess)
    assert float(draws.std()) == pytest.approx(sd, rel=0.3)
    assert fit.draws["beta"].shape == (300,)
    assert torch.allclose(fit.draws["beta"], draws.exp())


def test_maximise_1d_finds_the_root_of_the_derivative_from_gradients_only():
    # F(u) = −a (u − 0.3)² / 2 − (u − 0.3)⁴: concave, mode 0.3, non-quadratic
    calls = []

    def value_and_grad(u):
        calls.append(u)
        x = u - 0.3
        return -40 * x * x / 2 - x ** 4, -40 * x - 4 * x ** 3

    for start, h0 in ((-2.0, None), (2.5, -10.0), (0.31, -40.0)):
        calls.clear()
        u, ok, info = _maximise_1d(value_and_grad, start, h0)
        assert ok and abs(u - 0.3) < 0.05 / math.sqrt(40), (start, u, info)
        assert info["evals"] == len(calls) <= 12, (start, calls)
    # a good start and curvature: one gradient
    calls.clear()
    u, ok, info = _maximise_1d(value_and_grad, 0.3 + 1e-4, -40.0)
    assert ok and len(calls) == 1


@pytest.mark.slow
def test_nuts_matches_the_exact_posterior_and_reports_chains(tiny):
    cfg, ts = tiny
    st = TrackerSettings(kappa=None, atoms=_atoms())
    model = build_beta_model(ts, cfg, tracker=st)
    fit = fit_beta(ts, cfg, method="nuts", model=model, num_warmup=150, num_samples=200,
                   num_chains=2, seed=1)
    d = fit.diagnostics
    assert d["num_chains"] == 2 and d["num_samples"] == 200
    assert d["r_hat"] < 1.05 and d["ess_bulk"] > 50, d
    idata = fit.to_inference_data()
    assert idata.posterior["beta"].shape == (2, 200)
    summary = fit.summary()
    assert {"r_hat", "ess_bulk", "ess_tail"} <= set(summary["diagnostics"])
    u, w = _fine_grid(model)
    sd = math.sqrt(float((w * u * u).sum() - (w * u).sum() ** 2))
    # the NUTS quantiles of log β agree with the brute-force grid to a fraction of the
    # posterior sd (Monte Carlo error of ~100 effective draws: ≈ 0.1–0.2 sd)
    for q, got in ((0.05, fit.beta_lo), (0.5, fit.beta), (0.95, fit.beta_hi)):
        assert abs(math.log(got) - _quantile(u, w, q)) < 0.35 * sd, (q, got, sd)


@pytest.mark.slow
def test_share_beta_map_optimises_through_the_tracker(tiny):
    # β_R = β on the exact tracker: the MAP is the mode of the brute-force posterior of
    # the shared-β model, not of the model with β_R fixed at the recorded value
    cfg, ts = tiny
    st = TrackerSettings(kappa=None, atoms=_atoms())
    shared = build_beta_model(ts, cfg, tracker=st, share_beta=True)
    fixed = build_beta_model(ts, cfg, tracker=st)
    fit = fit_beta(ts, cfg, method="map", model=shared)
    # the MAP is the mode of the posterior of log β (the centre of its Laplace interval)
    modes = {}
    for name, m in (("shared", shared), ("fixed", fixed)):
        u, w = _fine_grid(m)
        modes[name] = float(u[int(w.log().argmax())])
    assert abs(math.log(fit.beta) - modes["shared"]) < 0.02, (fit.beta, modes)
    # (the two modes differ by 0.03 here, too little to show that the tracker's share of
    # the gradient is used: test_share_beta_map_is_the_mode_through_the_tracker does)


@pytest.fixture(scope="module")
def rational_chef():
    # a β = 10⁶ human at depth 1: every action optimal (ChefWorld 4 × 3)
    # (the robot's model of her keeps β_R = 1: trace files cap a recorded β_R below 10⁶)
    cfg = load_model("chefworld-4x3")
    # λ_R = 20 (not the game's 137): there her depth-1 π_H hardly depends on her estimate
    # b_H, so the fit's own tracker finds every one of her actions optimal too; at 137 7 %
    # of them are not optimal at the fit's estimate (measured), and the flag is not raised
    cfg.robot.soft_rationality = 20.0
    game = cfg.build_game()
    sim = copy.deepcopy(cfg)
    sim.robot.beta_r = 1.0
    ag = build_agents(sim, beta=1e6, game=game)
    res = simulate(ag, steps=60, seeds=[0, 1, 2])
    trs = traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                             tracker=ag.tracker)
    return cfg, TraceSet(trs, game)


def test_all_optimal_beta_1e6_depth_1_is_flagged(rational_chef, tmp_path):
    cfg, ts = rational_chef
    assert cfg.human.depth == 1
    with pytest.warns(RationalityUnidentifiedWarning, match="no finite β maximises it"):
        fit = fit_beta(ts, cfg, method="grid", grid_size=41)
    assert fit.all_optimal and fit.diagnostics["optimal_fraction"] == 1.0
    # the CLI: the warning on stderr, and all_optimal / the note in fit.json
    path = write_traces(tmp_path / "t.jsonl", ts)
    # (the CLI re-emits the warning after its progress bar: Python prints it on stderr;
    # under pytest the warnings plugin records it instead)
    with pytest.warns(RationalityUnidentifiedWarning, match="no finite β maximises it"):
        rc = main(["fit-beta", str(path), "--model", "chefworld-4x3", "--method", "grid",
                   "--grid-size", "41", "--out", str(tmp_path / "fit"), "--no-progress"])
    assert rc == 0
    out = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert out["all_optimal"] is True
    assert any("no finite β maximises it" in n for n in out["notes"])


def test_a_beta_2_human_is_not_flagged(rational_chef):
    cfg, ts = rational_chef
    game = ts.game
    ag = build_agents(cfg, beta=2.0, game=game)
    res = simulate(ag, steps=60, seeds=[0, 1, 2])
    ts2 = TraceSet(traces_from_result(res, game=game, model=cfg.name, robot=ag.robot,
                                      tracker=ag.tracker), game)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RationalityUnidentifiedWarning)
        fit = fit_beta(ts2, cfg, method="grid", grid_size=41)
    assert not fit.all_optimal and fit.diagnostics["optimal_fraction"] < 0.9


@pytest.mark.slow
def test_cli_nuts_writes_rhat_and_ess(tiny, tmp_path):
    cfg, ts = tiny
    model_file = tmp_path / "tiny.toml"
    model_file.write_text(cfg.to_toml())
    tr_file = write_traces(tmp_path / "tiny.jsonl", ts)
    rc = main(["fit-beta", str(tr_file), "--model", str(model_file), "--method", "nuts",
               "--num-warmup", "60", "--num-samples", "60", "--num-chains", "2",
               "--num-particles", "20", "--out", str(tmp_path / "fit"), "--no-progress"])
    assert rc == 0
    out = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert out["method"] == "nuts" and out["diagnostics"]["num_chains"] == 2
    assert math.isfinite(out["diagnostics"]["r_hat"]) and out["diagnostics"]["ess_bulk"] > 0
