"""Tests aimed at the core mechanisms, each written so that breaking the mechanism breaks
the test (the mutations they were checked against are named in each test):

- the human acts on her *estimate* b_H(b_R), not on the robot's b_R (Algorithm 1, step 3);
- the tracker resamples (Eqs. 12–13), checked against an independent systematic resampler
  and independently computed soft-robot weights (Eq. 11);
- the tracker raises :class:`TrackerFailed` when every particle has zero weight;
- the claims rules of ``experiments/claims.py`` on data with known verdicts, both ways;
- β recovered from traces drawn by an independent Boltzmann sampler (not the library's
  simulator) on a tiny game.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from reference.naive import NaiveBeliefQ, NaiveGame, naive_value_iteration, random_game_arrays

from pfhdp_torch import (
    BayesianRobot,
    BeliefSpacePlanner,
    BeliefTracker,
    BoltzmannHuman,
    CIRLGame,
    TrackerFailed,
    TrackerGuide,
    TrackerModel,
    fit_beta,
    load_model,
    read_traces,
    run_interaction,
)

F64 = torch.float64


def _games(seed=5, S=4, AH=3, AR=2, TH=3):
    arrays = random_game_arrays(seed, S, AH, AR, TH, kind="deterministic")
    game = CIRLGame.from_tensors(dtype=F64, **{k: torch.as_tensor(v) if isinstance(v, np.ndarray)
                                               else v for k, v in arrays.items()})
    return game, NaiveGame.from_arrays(**arrays)


# ------------------------------------------------- step 3: the human uses b_H
class _BeliefRuleHuman:
    """A stand-in human whose action is a deterministic function of the belief she is
    given: a_H = 0 if belief(θ₀) > belief(θ₁) else 1. It makes the belief the loop hands
    her visible in the recorded actions."""

    def log_policy(self, state, belief, action_r, theta):
        pick0 = belief[..., 0] > belief[..., 1]
        AH = 3
        logp = torch.full((*state.shape, AH), -math.inf, dtype=belief.dtype)
        logp[..., 0] = torch.where(pick0, 0.0, -math.inf)
        logp[..., 1] = torch.where(pick0, -math.inf, 0.0)
        return logp


def test_human_acts_on_her_estimate_not_on_the_robots_belief():
    # Mutation caught: interaction.py step 3 with human.log_policy(state, belief_r, …).
    game, _ = _games()
    planner = BeliefSpacePlanner(game, depth=1)
    robot = BayesianRobot(planner, beta_r=2.0)
    tracker = BeliefTracker(robot, num_particles=16, prior_concentration=500.0)
    b_r0 = torch.tensor([0.8, 0.1, 0.1], dtype=F64)  # the robot believes θ₀ …
    guess = torch.tensor([[0.1, 0.8, 0.1]], dtype=F64).expand(4, 3)  # … she thinks θ₁
    res = run_interaction(human=_BeliefRuleHuman(), robot=robot, tracker=tracker, steps=6,
                          seeds=[0, 1, 2, 3], initial_belief=b_r0, human_initial_guess=guess)
    rule_h = (res.belief_h[..., 0] <= res.belief_h[..., 1]).long()
    rule_r = (res.belief_r[:, :-1, 0] <= res.belief_r[:, :-1, 1]).long()
    assert (rule_h != rule_r).any()  # the two beliefs lead to different actions
    assert torch.equal(res.action_h, rule_h)  # and she took the one of her estimate


# ------------------------------------------------- tracker: resampling
def _systematic(weights: list[float], u: float) -> list[int]:
    """Systematic resampling written out: ancestor of position (u + k)/N is the first i
    with w_1 + … + w_i > (u + k)/N."""
    n = len(weights)
    total = sum(weights)
    out, cum, i = [], weights[0] / total, 0
    for k in range(n):
        pos = (u + k) / n
        while cum <= pos and i < n - 1:
            i += 1
            cum += weights[i] / total
        out.append(i)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tracker_resamples_by_the_soft_robot_weights(seed):
    # Mutations caught: no resampling (weights kept), resampling with the wrong weights
    # or ancestors, weights not reset to 1/N after resampling.
    game, ngame = _games(seed=seed)
    planner = BeliefSpacePlanner(game, depth=1)
    robot = BayesianRobot(planner, beta_r=2.0, soft_rationality=20.0)
    N = 12
    tracker = BeliefTracker(robot, num_particles=N, kappa=None)
    gen = torch.Generator().manual_seed(seed)
    tracker.reset([gen])
    before = tracker.particles[0].clone()  # [particle, theta]
    copy = torch.Generator()
    copy.set_state(gen.get_state())
    u = float(torch.rand((), generator=copy, dtype=F64))  # the resampling draw to come
    # Eq. 11 by hand: w_i ∝ softmax(λ_R · util(s, b_i))[a_R], util from the naive recursion;
    # observe the (s, a_R) whose weights are the most unequal
    naive = NaiveBeliefQ(ngame, naive_value_iteration(ngame), 2.0,
                         robot_model=planner.robot_model,
                         soft_rationality=planner.soft_rationality)

    def weights(s, a):
        w = []
        for b in before.tolist():
            z = [20.0 * x for x in naive.util(1, s, tuple(b))]
            m = max(z)
            w.append(math.exp(z[a] - m) / sum(math.exp(x - m) for x in z))
        return w

    def ess_of(w):
        return sum(w) ** 2 / sum(x * x for x in w)

    s0, a0 = min(((s, a) for s in range(game.num_states) for a in range(game.num_actions_r)),
                 key=lambda sa: ess_of(weights(*sa)))
    w = weights(s0, a0)
    tracker.observe(torch.tensor([s0]), torch.tensor([a0]))
    ess = sum(w) ** 2 / sum(x * x for x in w)
    assert ess < N - 0.5  # the weights are far from uniform: resampling must show
    torch.testing.assert_close(tracker.ess, torch.tensor([ess], dtype=F64), rtol=1e-6, atol=0)
    anc = _systematic(w, u)
    assert len(set(anc)) < N  # some particles were duplicated, others dropped
    torch.testing.assert_close(tracker.particles[0], before[anc], rtol=0, atol=0)
    torch.testing.assert_close(tracker.weights, torch.full((1, N), 1.0 / N, dtype=F64))


class _ArgmaxRobotModel(TrackerModel):
    """The tracker's model with a hard robot (λ_R → ∞): a_R is the argmax of the Eq. 4
    utility with probability 1, so any other observed action has probability 0."""

    def observation(self, s, b, a_r, plan=None):
        soft, ll = super().observation(s, b, a_r, plan)
        best = soft.logits.argmax(-1)  # [particle, batch]
        hot = torch.nn.functional.one_hot(best, soft.logits.shape[-1]).bool()
        logits = torch.zeros_like(soft.logits).masked_fill(~hot, -math.inf)
        return torch.distributions.Categorical(logits=logits, validate_args=False), ll


@pytest.mark.parametrize("backend", ["fused", "pyro"])
def test_tracker_failed_when_every_particle_has_zero_weight(backend):
    # a_R = 1 loses 1 under every θ: the hard robot never takes it
    S, AH, AR, TH = 2, 2, 2, 2
    reward = torch.zeros(S, AH, AR, TH, dtype=F64)
    reward[:, :, 0, 0] = 1.0
    reward[:, :, 0, 1] = 0.5
    reward[:, :, 1] = -1.0
    game = CIRLGame.from_tensors(reward=reward, dtype=F64,
                                 next_state=torch.zeros(S, AH, AR, dtype=torch.long))
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=1))
    tracker = BeliefTracker(robot, num_particles=8, backend=backend)
    tracker.model = _ArgmaxRobotModel(robot, kappa=200.0)
    tracker.guide = TrackerGuide(tracker.model)
    tracker.reset([torch.Generator().manual_seed(0)])
    tracker.observe(torch.tensor([0]), torch.tensor([0]))  # the robot's choice: fine
    tracker.record_human_action(torch.tensor([1]))
    with pytest.raises(TrackerFailed, match="every particle of batch element 0 has zero weight"):
        tracker.observe(torch.tensor([0]), torch.tensor([1]))


# ------------------------------------------------- claims rules
def _claims_world(agree: bool):
    """Unit data for every figure with known verdicts: every rule holds (``agree``) or
    every rule fails."""
    from pfhdp_torch.experiments import figures
    from pfhdp_torch.experiments.figures import CHEF_MODELS, GRID_MODELS, PAPER_ALGOS
    from pfhdp_torch.experiments.runner import UnitData

    specs = figures(smoke=False)
    rank = {a: i for i, a in enumerate(PAPER_ALGOS)}  # 0 = PFHDP best … 3 = ECIRL worst
    E, T = 3, 300
    t = torch.arange(T, dtype=F64)

    def curves(u):
        r = rank.get(u.algo, 1)
        flip = not agree
        belief = 0.9 - 0.2 * r
        if flip and u.algo in ("odec-airl", "ecirl"):  # ECIRL above oDec-AIRL
            belief = 0.9 - 0.2 * (5 - r)
        diff = 0.3 + r  # PFHDP smallest, ECIRL largest …
        if flip and u.algo == "ecirl":
            diff = 0.5  # … but not ECIRL when not agree (so "and" matters)
        if u.model in CHEF_MODELS:
            # not agree: PFHDP is the best at N = 8, M = 5 only (so "at both" fails)
            best = "pfhdp" if agree or u.model == "chefworld-8x5" else "odec-airl"
            # not agree: ECIRL is the highest at N = 4, M = 3 only (so "every scale" fails)
            reward = 20.0 if flip and u.algo == "ecirl" and u.model == CHEF_MODELS[0] \
                else 10.0 - r
            if u.model in ("chefworld-8x5", "chefworld-10x6") and u.algo == best:
                reward = 30.0
        else:
            scale = GRID_MODELS.index(u.model)
            # falling with the scale, except PFHDP's when not agree (so "every algorithm"
            # fails); not agree, the Difference order above is against this reward order
            rising = flip and u.algo == "pfhdp"
            reward = (100.0 - 10 * r) * (1 + 0.1 * scale if rising else 1 - 0.1 * scale)
        disc = torch.zeros(T, dtype=F64)
        if u.beta is not None:  # the ablation: convergence speed by β
            tau = {10.0: 2.0, 5.0: 6.0, 1.0: 25.0, 0.5: 1.0}[u.beta]
            if not agree:
                tau = {10.0: 25.0, 5.0: 6.0, 1.0: 2.0, 0.5: 1.0}[u.beta]
            disc = 0.6 * torch.exp(-t / tau)
            if u.beta == 0.5 and agree:  # oscillates to the end
                disc = 0.3 + 0.2 * torch.sin(t)
            belief = {10.0: 0.9, 5.0: 0.95, 1.0: 0.7, 0.5: 0.5}[u.beta]
            if not agree and u.beta == 5.0:
                belief = 0.85
        # the level curves start at the mirror image of their plateau and reach it half way
        # through: the first 10 % of the steps rank the algorithms the other way round, so
        # a plateau taken anywhere but over the last 10 % flips every level rule's verdict
        ramp = (t / (T // 2)).clamp(max=1.0)

        def level(value, mirror):
            return (mirror + (value - mirror) * ramp).expand(E, T).clone()

        cols = {
            "belief_true": level(belief, 2.0 - belief),
            "difference": level(diff, 10.0 - diff),
            "discrepancy": disc.expand(E, T).clone(),
            "cumulative_reward": (torch.linspace(0, 1, T, dtype=F64) * reward).expand(E, T),
        }
        return UnitData(unit=u, seeds=list(range(E)), theta=torch.zeros(E, dtype=torch.long),
                        beta=u.beta or 1.0, columns=cols)

    return {n: [curves(u) for u in f.units] for n, f in specs.items()}, specs


@pytest.mark.parametrize("agree", [True, False])
def test_every_claims_rule_on_known_data(agree):
    # Mutations caught: any comparison of a rule inverted or an order swapped.
    from pfhdp_torch.experiments.claims import evaluate_claims

    available, specs = _claims_world(agree)
    claims = evaluate_claims(available, specs)
    assert len(claims) == 9
    want = "agree" if agree else "disagree"
    assert {c.id: c.verdict for c in claims} == {c.id: want for c in claims}


@pytest.mark.parametrize("settles, verdict", [(270, "agree"), (269, "disagree")])
def test_beta05_rule_counts_settling_inside_the_plateau_window_as_not_converged(settles,
                                                                                verdict):
    # T = 300: the plateau is the mean over steps 270 … 299. A β = 0.5 discrepancy curve
    # that oscillates until step settles − 1 and is flat after it has its convergence step
    # at `settles`: inside the window (270) it has not converged before the last 10 % of
    # the steps, the paper's claim holds; one step earlier (269) it has converged
    from pfhdp_torch.experiments.claims import evaluate_claims
    from pfhdp_torch.metrics import convergence_step

    available, specs = _claims_world(True)
    for d in available["4a"]:
        if d.unit.beta == 0.5:
            T = d["discrepancy"].shape[1]
            t = torch.arange(T, dtype=F64)
            curve = torch.where(t < settles, 0.3 + 0.2 * (-1.0) ** t, torch.tensor(0.3,
                                                                                  dtype=F64))
            assert convergence_step(curve) == settles
            d.columns["discrepancy"] = curve.expand_as(d["discrepancy"]).clone()
    claims = {c.id: c.verdict for c in evaluate_claims(available, specs)}
    assert claims["4a-beta05"] == verdict


def test_claims_not_run_without_their_figures():
    from pfhdp_torch.experiments.claims import evaluate_claims

    available, specs = _claims_world(True)
    claims = evaluate_claims({"2b": available["2b"]}, specs)
    verdicts = {c.id: c.verdict for c in claims}
    assert verdicts.pop("2b-ecirl-lowest") == "agree" and verdicts.pop("2b-pfhdp-large") == "agree"
    assert set(verdicts.values()) == {"not run"}


# ------------------------------------------------- β from independent traces
def _independent_traces(path, *, beta, n_traces, steps, seed):
    """A tiny game (3 states, 3 human actions, a robot with one action, 2 θ), its Q* by a
    value iteration written here, and traces of a depth-0 Boltzmann human
    π(a_H | s, θ̂) ∝ exp(β Q*(s, a_H, 0; θ̂)) drawn with numpy; written as TOML and JSONL by
    hand. With one robot action her policy does not depend on any belief."""
    rng = np.random.default_rng(seed)
    S, AH, TH, gamma = 3, 3, 2, 0.9
    reward = rng.normal(size=(S, AH, 1, TH)).round(3)
    nxt = rng.integers(0, S, size=(S, AH, 1))
    q = np.zeros((S, AH, TH))
    for _ in range(2000):
        v = q.max(1)  # [S, TH]
        q = reward[:, :, 0, :] + gamma * v[nxt[:, :, 0]]
    model = path / "tiny.toml"
    model.write_text(
        'name = "tiny"\n[game]\nenv = "tensors"\n'
        f"reward = {json.dumps(reward.tolist())}\nnext_state = {json.dumps(nxt.tolist())}\n"
        f"initial = {json.dumps([1 / S] * S)}\ngamma = {gamma}\n"
        "[human]\nbeta = 1.0\ndepth = 0\n[tracker]\nnum_particles = 4\n")
    lines = []
    for i in range(n_traces):
        theta = int(rng.integers(TH))
        lines.append(json.dumps({"record": "trace", "trace": f"h{i}", "model": "tiny",
                                 "theta": theta}))
        s = int(rng.integers(S))
        for t in range(steps):
            logits = beta * q[s, :, theta]
            p = np.exp(logits - logits.max())
            a = int(rng.choice(AH, p=p / p.sum()))
            lines.append(json.dumps({"record": "step", "trace": f"h{i}", "step": t, "state": s,
                                     "action_r": 0, "action_h": a}))
            s = int(nxt[s, a, 0])
    traces = path / "human.jsonl"
    traces.write_text("\n".join(lines) + "\n")
    return model, traces


@pytest.mark.parametrize("beta", [0.7, 3.0])
def test_beta_recovered_from_traces_of_an_independent_sampler(tmp_path, beta):
    model, path = _independent_traces(tmp_path, beta=beta, n_traces=20, steps=60, seed=11)
    cfg = load_model(model)
    res = fit_beta(read_traces(path, cfg.build_game(), model_name="tiny"), cfg, method="grid",
                   theta_known=True)
    # the 90 % interval spans ±1.645 sd of log β: the truth within 4 sd fails with
    # probability ≈ 6e-5; and 1200 steps pin β to within 30 %
    sd = (math.log(res.beta_hi) - math.log(res.beta_lo)) / (2 * 1.645)
    assert abs(math.log(res.beta) - math.log(beta)) < 4 * sd, (res.beta, res.beta_lo,
                                                               res.beta_hi)
    assert abs(res.beta / beta - 1) < 0.3, res.beta


def test_a_wrong_beta_is_rejected_by_the_fit(tmp_path):
    # the same fit separates β = 0.7 from β = 3 (the test above is not vacuous)
    model, path = _independent_traces(tmp_path, beta=3.0, n_traces=20, steps=60, seed=11)
    cfg = load_model(model)
    res = fit_beta(read_traces(path, cfg.build_game()), cfg, method="grid", theta_known=True)
    assert res.beta_lo > 0.7 * 2


def test_human_helper_is_the_library_policy_at_depth_zero():
    # the independent sampler's π is the library's depth-0 Eq. 1 (same game, same β)
    game, _ = _games()
    human = BoltzmannHuman(BeliefSpacePlanner(game, depth=0), beta=1.5)
    q = human.planner.qstar
    s, a_r, th = torch.tensor([2]), torch.tensor([1]), torch.tensor([0])
    b = torch.full((1, 3), 1 / 3, dtype=F64)
    ref = torch.log_softmax(1.5 * q[2, :, 1, 0], 0)
    torch.testing.assert_close(human.log_policy(s, b, a_r, th)[0], ref)
