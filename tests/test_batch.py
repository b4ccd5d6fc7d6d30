"""Batched episodes: E episodes in one call are the E single-episode runs (same seeds), for
both rejuvenations of the tracker and both robot models inside the human's planning, on a
real model file; the per-episode cost falls with the batch size (a ratio measured in this
process); and benchmarks/bench_batch.py, bench_planner.py and bench_fused.py run (smoke mode)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import torch
from _bench import run_benchmark

from pfhdp_torch import build_agents, load_model, simulate

ROOT = Path(__file__).resolve().parents[1]
EXACT = ("theta", "state", "final_state", "action_r", "action_h", "theta_max", "policy")
CLOSE = ("reward", "belief_r", "belief_h", "ess")


def _agents(model: str, rejuvenation: str, robot_model: str, particles: int = 24):
    cfg = load_model(model)
    cfg.tracker.rejuvenation = rejuvenation
    cfg.tracker.num_particles = particles
    cfg.human.robot_model = robot_model
    return build_agents(cfg, algo="pfhdp")


@pytest.mark.parametrize("robot_model", ["soft", "argmax"])
@pytest.mark.parametrize("rejuvenation", ["move", "jitter"])
def test_batched_episodes_equal_single_episode_runs(rejuvenation, robot_model):
    # 12 steps: the resample-move runs after step 10 (a replay of the window); 24 particles
    # (+ the robot's own belief): the planner's many-beliefs path for either robot model
    seeds = [3, 4, 5, 6, 7]
    batch = simulate(_agents("chefworld-4x3", rejuvenation, robot_model), steps=12, seeds=seeds)
    for e, seed in enumerate(seeds):
        alone = simulate(_agents("chefworld-4x3", rejuvenation, robot_model), steps=12,
                         seeds=[seed])
        for f in EXACT:
            assert torch.equal(getattr(batch, f)[e], getattr(alone, f)[0]), (f, seed)
        for f in CLOSE:
            # float32: the same arithmetic up to the order of float sums (a reduction over
            # particles runs along a strided dim in a batch): a few ulps
            torch.testing.assert_close(getattr(batch, f)[e], getattr(alone, f)[0],
                                       rtol=1e-6, atol=1e-7, equal_nan=True, msg=f)


def _cost_per_episode_step(agents, episodes: int, steps: int) -> float:
    """Least CPU time per episode-step over three runs (CPU time: steadier under load)."""
    best = float("inf")
    for _ in range(3):
        c0 = time.thread_time()
        simulate(agents, steps=steps, seeds=list(range(episodes)))
        best = min(best, (time.thread_time() - c0) / (episodes * steps))
    return best


@pytest.mark.parametrize("robot_model", ["soft", "argmax"])
@pytest.mark.parametrize("model", ["chefworld-4x3", "gridworld-5x5-f3"])
def test_fused_planner_path_gives_the_unfused_runs(model, robot_model, monkeypatch):
    # whole runs on real model files (the move after step 10 included): the fused path (log
    # π_H at a_R only, reused workspaces, lazily filled tables on GridWorld, the compact
    # tables on ChefWorld, Eq. 1 shifted by a bound instead of a max) takes the same actions
    # as the unfused one, in float32 as in float64, and in float64 its beliefs agree to
    # round-off. (In float32 the tracker's weights amplify round-off by λ_R = 20 per step,
    # and resample-move decisions near their threshold can go either way: a comparison of
    # float32 beliefs would test that luck, not the planner.)
    from pfhdp_torch.planning import BeliefSpacePlanner

    seeds = [0, 1, 2, 3]
    runs = {}
    # the compact tables at this small batch too (4 episodes × 25 beliefs)
    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT_MIN_BELIEFS", 0)
    for dtype in (torch.float32, torch.float64):
        for fused in (True, False):
            monkeypatch.setattr(BeliefSpacePlanner, "_FUSED", fused)
            cfg = load_model(model)
            cfg.tracker.rejuvenation, cfg.tracker.num_particles = "move", 24
            cfg.human.robot_model = robot_model
            agents = build_agents(cfg, algo="pfhdp", game=cfg.build_game(dtype=dtype))
            runs[dtype, fused] = simulate(agents, steps=12, seeds=seeds)
    for dtype in (torch.float32, torch.float64):
        for name in EXACT:
            torch.testing.assert_close(getattr(runs[dtype, True], name),
                                       getattr(runs[dtype, False], name), rtol=0, atol=0,
                                       msg=f"{name} {dtype}")
    for name in CLOSE:
        torch.testing.assert_close(getattr(runs[torch.float64, True], name),
                                   getattr(runs[torch.float64, False], name), rtol=1e-9,
                                   atol=1e-10, equal_nan=True, msg=name)


@pytest.mark.parametrize("robot_model", ["soft", "argmax"])
@pytest.mark.parametrize("model", ["chefworld-4x3", "gridworld-5x5-f3"])
def test_the_step_plans_particle_sets_at_one_robot_action(model, robot_model, monkeypatch):
    # the filter's weighing, the robot's own step and the move's replays plan each particle
    # set through evaluate_at_action's fused path (util and log π_H at a_R only): no
    # evaluation of a particle set writes Q and π_H for every robot action out
    from pfhdp_torch.planning import BeliefSpacePlanner

    calls = {"fused": 0, "full": 0}
    fused, full = BeliefSpacePlanner._fused_loop, BeliefSpacePlanner.evaluate_grouped

    def count_fused(self, *args, **kwargs):
        calls["fused"] += kwargs.get("at") is not None
        return fused(self, *args, **kwargs)

    def count_full(self, state, belief, *args, **kwargs):
        calls["full"] += belief.shape[-2] > 1  # a particle set (the human plans at one b_H)
        return full(self, state, belief, *args, **kwargs)

    monkeypatch.setattr(BeliefSpacePlanner, "_fused_loop", count_fused)
    monkeypatch.setattr(BeliefSpacePlanner, "evaluate_grouped", count_full)
    simulate(_agents(model, "move", robot_model), steps=12, seeds=[0, 1])
    assert calls["full"] == 0
    assert calls["fused"] == 12 + 10  # one per step, and the replay of 10 steps after step 10


def test_plan_at_action_is_plan_grouped_then_act_and_human_log_lik():
    # the robot's at-action plan (the tracker's and the step's) against the full plan
    # followed by the robot's own act and human_log_lik; a plan made at other robot actions
    # is refused rather than read at the wrong a_R
    robot = _agents("chefworld-4x3", "move", "soft").robot
    g = torch.Generator().manual_seed(0)
    state = torch.randint(0, robot.game.num_states, (3,), generator=g)
    belief = torch.distributions.Dirichlet(torch.ones(robot.game.num_thetas)).sample((3, 9))
    with torch.no_grad():
        at = robot.plan_at_action(state, belief, act_on=8)
        full = robot.plan_grouped(state, belief)
    a_r = robot.act(state, belief[:, 8])
    assert torch.equal(at.action_r, a_r)
    torch.testing.assert_close(at.util, full.util, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(robot.human_log_lik(at, a_r[:, None]),
                               robot.human_log_lik(full, a_r[:, None]), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="other robot actions"):
        robot.human_log_lik(at, ((a_r + 1) % robot.game.num_actions_r)[:, None])


@pytest.mark.slow
def test_per_episode_cost_falls_with_the_batch_size():
    # ChefWorld 10 × 6, N_b = 100, jitter tracker, one thread: 50 batched episodes cost well
    # under one episode's cost per episode-step, and no more per episode than 10 do
    # (measured ≈ 0.3 and ≈ 0.9); the bounds leave room for a noisy machine
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ag = _agents("chefworld-10x6", "jitter", "soft", particles=100)
        simulate(ag, steps=2, seeds=[0])  # warm-up: leaf tables
        one = _cost_per_episode_step(ag, 1, 10)
        ten = _cost_per_episode_step(ag, 10, 5)
        fifty = _cost_per_episode_step(ag, 50, 3)
    finally:
        torch.set_num_threads(before)
    assert fifty <= 0.6 * one, (one, ten, fifty)
    assert fifty <= 1.25 * ten, (one, ten, fifty)


def test_bench_batch_smoke(capsys):
    assert run_benchmark("bench_batch", "--smoke") == 0
    out = capsys.readouterr().out
    assert "E=    1" in out and "E=    3" in out and "ratio" in out and "threads 1" in out


def test_bench_planner_smoke(capsys):
    assert run_benchmark("bench_planner", "--smoke") == 0
    out = capsys.readouterr().out
    assert "chefworld-4x3: 1225 multiply-adds per belief" in out and "contractions" in out


def test_bench_fused_smoke(capsys):
    assert run_benchmark("bench_fused", "--smoke") == 0
    out = capsys.readouterr().out
    assert "chefworld-4x3 E=2: default" in out and "unfused / default" in out
    assert run_benchmark("bench_fused", "--smoke", "--against", "no-compact") == 0
    out = capsys.readouterr().out
    assert "no-compact / default" in out
    # the switches are restored
    from pfhdp_torch.planning import BeliefSpacePlanner
    assert BeliefSpacePlanner._FUSED and BeliefSpacePlanner._COMPACT
