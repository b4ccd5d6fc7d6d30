"""The per-person β fit (empirical Bayes, people integrated out by Laplace): closed-form
derivatives against autograd, the Laplace marginal of the population against brute-force
quadrature with three people, and recovery of a simulated population."""

from __future__ import annotations

import math

import pytest
import torch

from pfhdp_torch import load_model, make_maze
from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
from pfhdp_torch.inference import TraceSet, fit_beta, write_traces
from pfhdp_torch.inference.exact import ExactLikelihood, build_exact_model
from pfhdp_torch.inference.hierarchical import (
    PersonLikelihood,
    fit_population,
    population_log_marginal,
)

F64 = torch.float64


def _population(betas, *, mazes=3, walks=2, size=7, seed=0):
    """Walks of people with the given β on ``mazes`` random mazes (float64 games)."""
    g = torch.Generator().manual_seed(seed)
    layouts = {f"m{k}": random_layout(size, size, seed=100 * seed + k) for k in range(mazes)}
    # wall_moves = "stay": the reading these statistical checks were sized on
    games = {k: make_maze(lay, name=k, wall_moves="stay").to(F64) for k, lay in layouts.items()}
    trs = []
    for p, beta in enumerate(betas):
        for name, game in games.items():
            trs += boltzmann_walks(game, float(beta), num_walks=walks, max_steps=40,
                                   generator=g, model=name, person=f"p{p}",
                                   prefix=f"p{p}-{name}-")
    return TraceSet(trs, games=games), layouts


def _cfgs(ts):
    from pfhdp_torch.config import parse_model

    return {k: parse_model({"name": k, "game": {"env": "maze-v0", "layout": ["#S#", "#G#"]},
                            "human": {"depth": 0}}) for k in ts.games}


def test_closed_form_derivatives_match_autograd_with_theta_summed_out():
    # ChefWorld at depth 0: |Θ| = 4 summed out per trace (the θ-mixture terms of the
    # second derivative), β per trace
    cfg = load_model("chefworld-4x3")
    game = cfg.build_game(F64)
    from pfhdp_torch import build_agents, run_interaction
    from pfhdp_torch.inference import traces_from_result

    ag = build_agents(cfg, game=game)
    res = run_interaction(human=ag.human, robot=ag.robot, tracker=ag.tracker, steps=15,
                          seeds=[0, 1, 2])
    ts = TraceSet(traces_from_result(res, game=game, model=cfg.name), game)
    lik = ExactLikelihood(ts, depth=0)
    b = torch.tensor([-0.3, 0.4, 1.1], dtype=F64)
    for theta in (None, ts.thetas()):
        value, d1, d2 = lik.log_marginal_derivs(b.exp(), theta)

        def f(x, theta=theta):
            return lik.log_marginal(lik.log_lik_table(x.exp()), theta)

        x = b.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(f(x).sum(), x, create_graph=True)
        (h,) = torch.autograd.grad(g.sum(), x)  # traces are independent: diagonal Hessian
        torch.testing.assert_close(value, f(b), rtol=1e-12, atol=1e-10)
        torch.testing.assert_close(d1, g.detach(), rtol=1e-9, atol=1e-9)
        torch.testing.assert_close(d2, h, rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def three():
    ts, _ = _population([0.7, 1.3, 2.2], mazes=3, walks=4, size=7, seed=1)
    model = build_exact_model(ts, _cfgs(ts), per_person=True)
    return ts, model


def _quadrature(model, lik, grid):
    """log ∫ exp(ℓ_p(b)) N(b | m, s²) db for every person, by the trapezoid rule on a fine
    grid of b, as a function of (m, log s): the brute-force marginal."""
    P = lik.num_persons
    with torch.no_grad():
        table = torch.stack([lik(torch.full((P,), float(x), dtype=F64)) for x in grid])
    db = float(grid[1] - grid[0])

    def log_marginal(m, u):
        s = math.exp(u)
        log_n = -0.5 * ((grid - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
        w = torch.full_like(grid, db)
        w[0] = w[-1] = db / 2
        per = torch.logsumexp(table + log_n[:, None] + w.log()[:, None], 0)  # [person]
        prior_m = torch.distributions.Normal(
            torch.tensor(model.prior_loc, dtype=F64), model.prior_scale).log_prob(
            torch.tensor(m, dtype=F64))
        prior_s = torch.distributions.HalfNormal(torch.tensor(model.hyper_scale, dtype=F64)
                                                 ).log_prob(torch.tensor(s, dtype=F64))
        return float(per.sum() + prior_m + prior_s) + u

    return log_marginal


def test_laplace_marginal_and_its_mode_against_quadrature(three):
    ts, model = three
    lik = PersonLikelihood(model)
    exact = _quadrature(model, lik, torch.linspace(-4.0, 4.0, 4001, dtype=F64))
    fit = fit_population(model)
    assert fit.converged and fit.cov is not None
    m_hat, u_hat = float(fit.v[0]), float(fit.v[1])
    sd = fit.cov.diagonal().sqrt()
    # the Laplace log marginal tracks the exact one over the posterior's bulk (up to a
    # constant): differences to the mode within 0.01 nats at ±2 sd
    b0 = fit.b
    ref_l = population_log_marginal(lik, model, m_hat, u_hat, b0)[0]
    ref_q = exact(m_hat, u_hat)
    for dm, du in ((-2, 0), (2, 0), (0, -2), (0, 2), (1, 1), (-1, 1)):
        m, u = m_hat + dm * float(sd[0]), u_hat + du * float(sd[1])
        lap = population_log_marginal(lik, model, m, u, b0)[0] - ref_l
        quad = exact(m, u) - ref_q
        assert abs(lap - quad) < 0.01, (dm, du, lap, quad)
    # the mode of the exact marginal (a fine grid around the fit's) is the fit's mode,
    # within a tenth of the posterior sd in each coordinate
    mg = m_hat + float(sd[0]) * torch.linspace(-1, 1, 41, dtype=F64)
    ug = u_hat + float(sd[1]) * torch.linspace(-1, 1, 41, dtype=F64)
    vals = torch.tensor([[exact(float(m), float(u)) for u in ug] for m in mg])
    i, j = divmod(int(vals.argmax()), len(ug))
    assert abs(float(mg[i]) - m_hat) <= 0.1 * float(sd[0]) + 1e-12, (float(mg[i]), m_hat)
    assert abs(float(ug[j]) - u_hat) <= 0.1 * float(sd[1]) + 1e-12, (float(ug[j]), u_hat)
    assert 1 <= i < len(mg) - 1 and 1 <= j < len(ug) - 1  # an interior maximum


def test_person_posterior_against_quadrature_given_the_population(three):
    ts, model = three
    lik = PersonLikelihood(model)
    fit = fit_population(model)
    m, s = fit.v[:1].double(), fit.v[1:].double().exp()
    mean, sd = fit.person_posterior(m, s)
    grid = torch.linspace(-4.0, 4.0, 4001, dtype=F64)
    P = lik.num_persons
    with torch.no_grad():
        table = torch.stack([lik(torch.full((P,), float(x), dtype=F64)) for x in grid])
    logw = table - 0.5 * ((grid[:, None] - m) / s) ** 2
    w = torch.softmax(logw, 0)  # [grid, person]
    q_mean = (w * grid[:, None]).sum(0)
    q_sd = ((w * (grid[:, None] - q_mean) ** 2).sum(0)).sqrt()
    # a Gaussian at the conditional mode: its mean is off the exact mean by the skew of a
    # person's posterior (about 0.17 sd with 60–110 moves here), its sd within 10 %
    assert ((mean[0] - q_mean).abs() < 0.25 * q_sd).all(), (mean[0], q_mean, q_sd)
    torch.testing.assert_close(sd[0], q_sd, rtol=0.1, atol=0)


def test_population_location_is_recovered(tmp_path):
    """30 simulated people, log β_p ~ N(log 2, 0.3²): the fitted population median exp(m)
    recovers the location, the fitted spread s is near 0.3, and the people's own β follow
    theirs (several trace files of several mazes)."""
    g = torch.Generator().manual_seed(7)
    log_beta = math.log(2.0) + 0.3 * torch.randn(30, generator=g, dtype=F64)
    ts, layouts = _population(log_beta.exp().tolist(), mazes=4, walks=2, size=8, seed=2)
    files = [write_traces(tmp_path / f"t{k}.jsonl", ts.traces[k::2]) for k in range(2)]
    mdir = tmp_path / "models"
    mdir.mkdir()
    for k, lay in layouts.items():  # the same mazes as model files
        rows = ", ".join(f'"{r}"' for r in lay)
        (mdir / f"{k}.toml").write_text(f'name = "{k}"\n[game]\nenv = "maze-v0"\n'
                                        f'layout = [{rows}]\nwall_moves = "stay"\n'
                                        '[human]\ndepth = 0\n')
    from pfhdp_torch.inference import load_dataset

    data = load_dataset(files, models_dir=mdir, dtype=F64)
    assert data.traces.num_moves == ts.num_moves
    fit = fit_beta(data.traces, data.configs, method="map", per_person=True)
    # the generating location log 2 within 3 posterior sd of m̂ (this draw of 30 people
    # has median 2.20, so the 90% interval [2.02, 2.47] just misses 2), and the drawn
    # people's own location exp(mean log β_p) inside the 90% interval
    sd_m = fit.diagnostics["laplace_sd"][0]
    assert abs(math.log(fit.beta) - math.log(2.0)) < 3 * sd_m, (fit.beta, sd_m)
    sample = math.exp(float(log_beta.mean()))
    assert fit.beta_lo < sample < fit.beta_hi, (sample, fit.beta_lo, fit.beta_hi)
    assert 0.15 < fit.diagnostics["log_beta_scale"] < 0.6
    est = torch.tensor([fit.person_beta[f"p{p}"]["beta"] for p in range(30)], dtype=F64)
    assert torch.corrcoef(torch.stack([est.log(), log_beta]))[0, 1] > 0.7
    assert not any("Adam" in n for n in fit.notes)
