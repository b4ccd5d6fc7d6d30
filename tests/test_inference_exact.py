"""The exact, tracker-free likelihood (inference/exact.py): against a brute-force loop
over moves, against the tracker-based BetaModel where both are exact, across several
games at once, and its gradient against finite differences."""

from __future__ import annotations

import math

import pytest
import torch

from pfhdp_torch import CIRLGame, FitError, make_maze, value_iteration
from pfhdp_torch.inference import Trace, TraceSet
from pfhdp_torch.inference.exact import ExactLikelihood, exact_path_applies, why_exact
from pfhdp_torch.planning import BeliefSpacePlanner


@pytest.fixture(autouse=True, scope="module")
def _float64():
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)




def _random_game(seed, S=5, AH=3, AR=2, TH=2, K=2, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    ns = torch.randint(0, S, (S, AH, AR, K), generator=g)
    p = torch.rand(S, AH, AR, K, generator=g, dtype=dtype)
    p = p / p.sum(-1, keepdim=True)
    r = torch.randn(S, AH, AR, TH, generator=g, dtype=dtype)
    return CIRLGame.from_tensors(reward=r, next_state=ns, next_prob=p, gamma=0.8,
                                 initial=torch.full((S,), 1.0 / S, dtype=dtype),
                                 name=f"g{seed}")


def _random_traces(game, n, T, seed, key, theta=None, person=None):
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        s = [int(torch.randint(0, game.num_states, (1,), generator=g))]
        ah = torch.randint(0, game.num_actions_h, (T,), generator=g)
        ar = torch.randint(0, game.num_actions_r, (T,), generator=g)
        for t in range(T - 1 if game.action_mask_h is None else T):
            if game.action_mask_h is not None:  # a uniform draw among the offered actions
                ah[t] = int(torch.multinomial(game.action_mask_h[s[-1]].double(), 1,
                                              generator=g))
                if t == T - 1:
                    break
            s.append(game.successors(s[-1], int(ah[t]), int(ar[t]))[0])
        out.append(Trace(f"{key}-{i}", torch.tensor(s), ar, ah, model=key, theta=theta,
                         person=person))
    return out


def _brute_table(game, depth, traces, beta):
    """Σ_t log π(a_H | s, a_R, θ; β) per trace and θ by a Python loop over moves, with
    Qᵈ from the planner at the point-mass-free prior belief (depth 0: Q* directly)."""
    q0 = value_iteration(game)
    planner = BeliefSpacePlanner(game, depth=depth) if depth else None
    rows = []
    for tr in traces:
        acc = torch.zeros(game.num_thetas, dtype=torch.float64)
        for t in range(tr.num_steps):
            s, ah, ar = int(tr.states[t]), int(tr.actions_h[t]), int(tr.actions_r[t])
            if depth == 0:
                q = q0[s, :, ar, :]  # [AH, Θ]
            else:
                q = planner.evaluate(torch.tensor([s]), game.prior[None], beta).q[0, :, ar, :]
            if game.action_mask_h is not None:  # π ∝ mask · exp(β Q): offered actions only
                q = q[game.action_mask_h[s]]
                ah = int(game.action_mask_h[s, :ah].sum())
            acc += (beta * q[ah] - torch.logsumexp(beta * q, 0)).double()
        rows.append(acc)
    return torch.stack(rows)


def test_why_exact():
    g = _random_game(0)
    assert why_exact(g, 0) is not None and why_exact(g, 1) is None
    assert exact_path_applies(make_maze(["#S.G#"]), 2)
    assert not exact_path_applies({"x": g}, 1)
    trs = TraceSet(_random_traces(g, 2, 3, 0, "g0"), g)
    with pytest.raises(FitError, match="needs no tracker only when"):
        ExactLikelihood(trs, depth=1)


@pytest.mark.parametrize("depth, AR, TH", [(0, 2, 2), (1, 1, 2), (2, 1, 2), (1, 3, 1),
                                           (2, 3, 1)])
def test_eq1_table_matches_brute_force_loop(depth, AR, TH):
    # exact cases: depth 0; |A_R| = 1 (θ columns matter); |Θ| = 1 (a_R matters)
    g = _random_game(1, AR=AR, TH=TH)
    trs = _random_traces(g, 4, 5, 2, "g1")
    lik = ExactLikelihood(TraceSet(trs, g), depth=depth)
    for beta in (0.3, 2.0):
        torch.testing.assert_close(lik.log_lik_table(beta), _brute_table(g, depth, trs, beta))


def test_many_games_table_is_each_games_table():
    ga = _random_game(2, AH=3, TH=2)
    gb = _random_game(3, S=4, AH=2, TH=3)  # different |A_H| and |Θ|: padded columns
    ta, tb = _random_traces(ga, 3, 4, 5, "a"), _random_traces(gb, 2, 6, 6, "b")
    mixed = [ta[0], tb[0], ta[1], tb[1], ta[2]]
    ts = TraceSet(mixed, games={"a": ga, "b": gb})
    lik = ExactLikelihood(ts, depth=0)
    tab = lik.log_lik_table(1.3)
    ref_a = _brute_table(ga, 0, ta, 1.3)
    ref_b = _brute_table(gb, 0, tb, 1.3)
    torch.testing.assert_close(tab[[0, 2, 4], :2], ref_a)
    torch.testing.assert_close(tab[[1, 3]], ref_b)
    assert lik.log_prior[0, 2] == -math.inf and lik.valid_theta.sum() == 3 * 2 + 2 * 3
    # a β per trace (the per-person path) gives the same tables, and no probability on the
    # padding action columns of the game with the smaller |A_H|
    per_trace = torch.full((5,), 1.3)
    torch.testing.assert_close(lik.log_lik_table(per_trace), tab)
    rows = lik.log_pi_rows(per_trace)  # [move, AH, Θ]
    b_moves = lik._moves_of_game[1]
    assert bool((rows[b_moves, 2:] == -math.inf).all())
    torch.testing.assert_close(rows[:, :, :2].exp().sum(1), torch.ones(rows.shape[0], 2))
    torch.testing.assert_close(rows, lik.log_pi_rows(1.3))
    # marginal: θ summed under each game's own prior
    marg = lik.log_marginal(tab)
    torch.testing.assert_close(marg[1], torch.logsumexp(ref_b[0] + gb.prior.log(), 0))
    torch.testing.assert_close(marg[0], torch.logsumexp(ref_a[0] + ga.prior.log(), 0))


def test_per_trace_beta_and_gradient_against_finite_differences():
    g = _random_game(4, AR=1)
    trs = _random_traces(g, 3, 4, 7, "g4")
    for depth in (0, 1):
        lik = ExactLikelihood(TraceSet(trs, g), depth=depth)
        beta = torch.tensor([0.5, 1.0, 2.0], requires_grad=True)
        tab = lik.log_lik_table(beta)
        for i, b in enumerate((0.5, 1.0, 2.0)):
            torch.testing.assert_close(tab[i], lik.log_lik_table(b)[i])

        def f(x, lik=lik):
            return lik.log_marginal(lik.log_lik_table(x)).sum()

        (grad,) = torch.autograd.grad(f(beta), beta)
        h = 1e-5
        for i in range(3):
            e = torch.zeros(3)
            e[i] = h
            fd = (f(beta.detach() + e) - f(beta.detach() - e)) / (2 * h)
            assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-8)


def test_matches_the_tracker_model_on_a_maze():
    """|Θ| = 1, depth 1: the tracker's belief is the point mass, so BetaModel (with its
    tracker) and the tracker-free likelihood must agree exactly."""
    from pfhdp_torch.inference.model import BetaModel, TrackerSettings
    from pfhdp_torch.robot import BayesianRobot

    g = make_maze(["######", "#S...#", "#.##G#", "######"], slip=0.1).to(torch.float64)
    trs = _random_traces(g, 3, 6, 8, "m")
    ts = TraceSet(trs, g)
    planner = BeliefSpacePlanner(g, depth=1)
    robot = BayesianRobot(planner, beta_r=1.0)
    model = BetaModel(ts, planner, robot, tracker=TrackerSettings(num_particles=4, kappa=None))
    lik = ExactLikelihood(ts, depth=1, planners={g.name: planner})
    for beta in (0.4, 3.0):
        torch.testing.assert_close(lik.log_lik_table(beta), model.log_lik_table(beta))


def test_all_optimal():
    g = make_maze(["#####", "#S.G#", "#####"], wall_moves="stay")  # 'left' bumps: not optimal
    opt = Trace("o", torch.tensor([0, 1]), torch.zeros(2, dtype=torch.long), torch.tensor([1, 1]))
    bad = Trace("b", torch.tensor([0, 0]), torch.zeros(2, dtype=torch.long), torch.tensor([0, 1]))
    for depth in (0, 1):
        assert ExactLikelihood(TraceSet([opt], g), depth=depth).all_optimal(2.0) == (True, 1.0)
        assert ExactLikelihood(TraceSet([opt, bad], g), depth=depth).all_optimal(2.0) == (
            False, 0.75)


def test_trace_log_likelihood_over_many_games_is_the_sum_over_games():
    from pfhdp_torch import trace_log_likelihood
    from pfhdp_torch.config import parse_model

    cfgs, games, trs = {}, {}, []
    for k, lay in enumerate((["#####", "#S.G#", "#####"], ["######", "#S..G#", "######"])):
        name = f"m{k}"
        cfgs[name] = parse_model({"name": name, "game": {"env": "maze-v0", "layout": lay,
                                                         "slip": 0.2},
                                  "human": {"depth": 1}})
        games[name] = cfgs[name].build_game(torch.float64)
        trs += _random_traces(games[name], 3, 4, 20 + k, name)
    ts = TraceSet(trs, games=games)
    beta = torch.tensor(1.7, dtype=torch.float64, requires_grad=True)
    total = trace_log_likelihood(ts, cfgs, beta)
    parts = sum(trace_log_likelihood(sub, cfgs[k], 1.7) for k, sub in ts.by_game().items())
    torch.testing.assert_close(total.detach(), parts)
    total.backward()
    assert torch.isfinite(beta.grad) and beta.grad != 0


def test_map_on_the_exact_path_is_the_posterior_mode_without_adam():
    """One β, exact likelihood: fit_beta's MAP (Newton from the prior median, no Adam
    steps) is the mode of the posterior density of log β, N(0, 1) prior × the brute-force
    likelihood, and the centre of its Laplace interval."""
    from pfhdp_torch.config import parse_model
    from pfhdp_torch.inference import fit_beta

    cfg = parse_model({"name": "m", "game": {"env": "maze-v0", "layout": [
        "######", "#S...#", "#.##G#", "######"], "slip": 0.1}, "human": {"depth": 0}})
    g = cfg.build_game(torch.float64)
    gen = torch.Generator().manual_seed(3)
    from pfhdp_torch.envs.maze import boltzmann_walks

    trs = boltzmann_walks(g, 1.5, num_walks=30, max_steps=30, generator=gen, model="m")
    ts = TraceSet(trs, g)
    res = fit_beta(ts, cfg, method="map")
    assert res.elbo == [] and res.diagnostics["likelihood"] == "exact"

    def log_post(b):  # density of log β: N(0, 1) prior × likelihood
        return -math.log(b) ** 2 / 2 + float(_brute_table(g, 0, trs, b).sum())

    lo, hi = 0.2, 10.0
    for _ in range(80):  # golden-section search for the mode
        a, c = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
        lo, hi = (lo, c) if log_post(a) > log_post(c) else (a, hi)
    assert res.beta == pytest.approx((lo + hi) / 2, rel=1e-4)
    assert res.beta_lo < res.beta < res.beta_hi
    assert res.beta == pytest.approx(math.sqrt(res.beta_lo * res.beta_hi), rel=1e-9)
