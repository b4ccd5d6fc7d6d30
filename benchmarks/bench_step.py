"""Speed of one PFHDP interaction step (robot plan, tracker weigh/resample/predict, human
plan, robot update) on ChefWorld 10 × 6 with N_b = 100, d = 1.

Prints the median time per step of the library's vectorised step (tracker backend
"fused", the default, and "pyro", the same model/guide traced by ``SMCFilter.step``) and
of the per-particle reference (``reference_loop.py``), measured alternately in this
process, and their ratios. Wall-clock medians are the headline; CPU-time medians
(``time.thread_time``) are printed too, being less sensitive to other load on a shared
machine.

    python benchmarks/bench_step.py [--steps 200] [--model chefworld-10x6] [--particles 100]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from reference_loop import LoopTracker, loop_step  # noqa: E402

from pfhdp_torch import BeliefTracker, build_agents, load_model  # noqa: E402
from pfhdp_torch._numerics import flush_denormal  # noqa: E402
from pfhdp_torch.interaction import interaction_step  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-10x6")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--ref-steps", type=int, default=20)
    p.add_argument("--particles", type=int, default=100)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_model(args.model)
    cfg.tracker.num_particles = args.particles
    # the per-particle reference implements the jitter tracker: compare like with like
    # (the resample-move's cost: benchmarks/bench_alignment.py --cost)
    cfg.tracker.rejuvenation = "jitter"
    ag = build_agents(cfg, algo="pfhdp")
    game = ag.game
    theta = torch.tensor([0])

    gens = [torch.Generator().manual_seed(0)]
    ag.tracker.reset(gens)
    pyro_tracker = BeliefTracker(ag.robot, num_particles=args.particles,
                                 kappa=cfg.tracker.kappa, jitter_floor=cfg.tracker.jitter_floor,
                                 backend="pyro")
    gens_p = [torch.Generator().manual_seed(0)]
    pyro_tracker.reset(gens_p)
    ref = LoopTracker(ag.robot, num_particles=args.particles, kappa=cfg.tracker.kappa,
                      jitter_floor=cfg.tracker.jitter_floor)
    g_ref = torch.Generator().manual_seed(0)
    ref.reset(g_ref)
    vec_state = (torch.tensor([0]), game.prior[None].clone())
    pyro_state = (torch.tensor([0]), game.prior[None].clone())
    ref_state = (torch.tensor([0]), game.prior[None].clone())

    def vec():
        s, b = vec_state
        out = interaction_step(human=ag.human, robot=ag.robot, tracker=ag.tracker, state=s,
                               belief_r=b, theta=theta, generators=gens)
        return out.next_state, out.next_belief_r

    def vec_pyro():
        s, b = pyro_state
        out = interaction_step(human=ag.human, robot=ag.robot, tracker=pyro_tracker, state=s,
                               belief_r=b, theta=theta, generators=gens_p)
        return out.next_state, out.next_belief_r

    def loop():
        s, b = ref_state
        return loop_step(ag.human, ag.robot, ref, s, b, theta, g_ref)

    t_vec, t_pyro, t_ref = [], [], []
    c_vec, c_pyro, c_ref = [], [], []
    clock, cpu = time.perf_counter, time.thread_time
    with torch.no_grad(), flush_denormal():
        for _ in range(5):  # warm-up
            vec_state = vec()
            pyro_state = vec_pyro()
        rounds = max(1, args.steps // args.ref_steps)
        for _ in range(rounds):  # alternate so that machine noise hits all alike
            for _ in range(args.steps // rounds):
                t0, c0 = clock(), cpu()
                vec_state = vec()
                t_vec.append(clock() - t0)
                c_vec.append(cpu() - c0)
                t0, c0 = clock(), cpu()
                pyro_state = vec_pyro()
                t_pyro.append(clock() - t0)
                c_pyro.append(cpu() - c0)
            for _ in range(max(1, args.ref_steps // rounds)):
                t0, c0 = clock(), cpu()
                ref_state = loop()
                t_ref.append(clock() - t0)
                c_ref.append(cpu() - c0)
    med = statistics.median
    mv, mp, mr = (med(x) * 1e3 for x in (t_vec, t_pyro, t_ref))
    cv, cp, cr = (med(x) * 1e3 for x in (c_vec, c_pyro, c_ref))
    print(f"model {args.model}: {game.num_states} states, {game.num_actions_h} actions, "
          f"N_b = {args.particles}, d = {ag.human.planner.depth}, threads = {args.threads}")
    print("median per step             wall ms   cpu ms   steps")
    print(f"vectorised, fused tracker   {mv:8.3f} {cv:8.3f} {len(t_vec):7d}")
    print(f"vectorised, Pyro SMCFilter  {mp:8.3f} {cp:8.3f} {len(t_pyro):7d}")
    print(f"per-particle reference loop {mr:8.3f} {cr:8.3f} {len(t_ref):7d}")
    print(f"speed-up, reference / fused: {mr / mv:.1f}x wall, {cr / cv:.1f}x cpu; "
          f"reference / pyro: {mr / mp:.1f}x wall, {cr / cp:.1f}x cpu")
    return 0


if __name__ == "__main__":
    sys.exit(main())
