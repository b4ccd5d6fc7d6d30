"""Final b_R(θ̂) of PFHDP and its variants on a model (default ChefWorld 4 × 3, β = 1).

Runs 200-step episodes for the given seeds and prints, per variant, the final b_R(θ̂)
(mean ± s.e.), the final ‖b_H(b_R) − b_R‖₂, the mean tracker ESS and how often θ_max = θ̂:
PFHDP as in the model file, depth 0, the oracle human, no tracker jitter, N_b = 1000.

    python benchmarks/pfhdp_variants.py [--model chefworld-4x3] [--seeds 20] [--steps 200]
                                        [--robot-model soft|argmax]

``--robot-model`` overrides the model file's ``[human] robot_model`` (the human's model of
the robot inside her planning, docs/model.md §2.3). Single-threaded torch.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from pfhdp_torch import BeliefTracker, build_agents, load_model, simulate


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-4x3")
    p.add_argument("--seeds", type=int, default=20)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--robot-model", choices=["soft", "argmax"], default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_model(args.model)
    if args.robot_model is not None:
        cfg.human.robot_model = args.robot_model
    print(f"{cfg.name}, robot model in the human's planning: {cfg.human.robot_model}")
    game = cfg.build_game()
    seeds = list(range(args.seeds))
    t = cfg.tracker
    variants = [
        ("pfhdp", "pfhdp", {}),
        ("pfhdp-d0", "pfhdp-d0", {}),
        ("oracle", "oracle", {}),
        ("pfhdp, no jitter (kappa=None)", "pfhdp", {"kappa": None}),
        ("pfhdp, N_b = 1000", "pfhdp", {"num_particles": 1000}),
    ]
    for name, algo, over in variants:
        ag = build_agents(cfg, algo=algo, game=game)
        if over:
            kw = dict(num_particles=t.num_particles, kappa=t.kappa or None,
                      jitter_floor=t.jitter_floor,
                      prior_concentration=t.prior_concentration or None)
            kw.update(over)
            ag.tracker = BeliefTracker(ag.robot, **kw)
        t0 = time.perf_counter()
        res = simulate(ag, steps=args.steps, seeds=seeds)
        bt, d, n = res.belief_true[:, -1], res.discrepancy[:, -1], len(seeds)
        ok = (res.theta_max == res.theta).float().mean()
        print(f"{name:30s} final b_R(θ̂) {bt.mean():.3f} ± {bt.std() / n ** 0.5:.3f}   "
              f"final discrepancy {d.nanmean():.3f}   mean ESS {res.ess.nanmean():6.1f}   "
              f"θ_max = θ̂ {ok:.2f}   ({time.perf_counter() - t0:.1f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
