"""CPU against GPU: the cost of one PFHDP interaction step per episode, on each device.

The same workloads on the CPU (one thread) and, when CUDA is available, on the GPU:
ChefWorld 10 × 6 and GridWorld 9 × 9 (F = 5), N_b = 100, d = 1, the model files'
resample-move tracker, at 1 / 10 / 100 / 1000 episodes batched in one call. For each it
prints the median wall time of an interaction step (robot plan, tracker weigh / resample /
move, human plan, robot update; ``interaction.interaction_step``), that time per
episode-step, the CPU time (``time.thread_time``) on the CPU, and the GPU's speed-up. A
GPU step is timed between ``torch.cuda.synchronize()`` calls. Both devices start from the
same seeds and so the same random draws (drawn on the CPU, moved to the device); the last
columns say for how many episodes the two runs took the same actions over the measured
steps and the largest difference of b_R between them (floating-point arithmetic differs
across devices, so a near-tie can send an episode another way).

Without CUDA the CPU side runs, the script says "no CUDA device" and exits with code 0.

    python benchmarks/bench_device.py [--episodes 1 10 100 1000] [--steps 10] [--warmup 3]
        [--device cuda] [--models chefworld-10x6 gridworld-9x9-f5] [--smoke]

``--smoke``: tiny games (ChefWorld 4 × 3, GridWorld 5 × 5), 1 and 2 episodes, 2 steps,
to check the script (the tests run it).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import torch

from pfhdp_torch import build_agents, load_model
from pfhdp_torch._numerics import flush_denormal
from pfhdp_torch.devices import resolve_device
from pfhdp_torch.interaction import interaction_step, make_generators

MODELS = ("chefworld-10x6", "gridworld-9x9-f5")
SMOKE_MODELS = ("chefworld-4x3", "gridworld-5x5-f3")


def run_steps(cfg, device: torch.device, episodes: int, steps: int, warmup: int) -> dict:
    """Time ``warmup + steps`` interaction steps of ``episodes`` batched episodes.

    Returns:
        ``{"wall": [s per measured step], "cpu": [...], "actions": [batch, time] long,
        "belief": [batch, theta]}`` (actions and the last belief on the CPU).
    """
    agents = build_agents(cfg, algo="pfhdp", device=device)
    game = agents.game
    gens, _ = make_generators(range(episodes))
    theta = torch.arange(episodes, device=device) % game.num_thetas
    state = torch.zeros(episodes, dtype=torch.long, device=device)
    belief = game.prior.expand(episodes, -1).clone()
    agents.tracker.reset(gens)
    cuda = device.type == "cuda"
    wall, cpu, actions = [], [], []
    with torch.no_grad(), flush_denormal():
        for t in range(warmup + steps):
            if cuda:
                torch.cuda.synchronize(device)
            t0, c0 = time.perf_counter(), time.thread_time()
            out = interaction_step(human=agents.human, robot=agents.robot,
                                   tracker=agents.tracker, state=state, belief_r=belief,
                                   theta=theta, generators=gens)
            if cuda:
                torch.cuda.synchronize(device)
            if t >= warmup:
                wall.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
            actions.append(torch.stack([out.action_r, out.action_h], -1))
            state, belief = out.next_state, out.next_belief_r
    return {"wall": wall, "cpu": cpu, "actions": torch.stack(actions, 1).cpu(),
            "belief": belief.cpu()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, nargs="+", default=[1, 10, 100, 1000])
    p.add_argument("--steps", type=int, default=10, help="measured steps per size")
    p.add_argument("--warmup", type=int, default=3, help="unmeasured steps first")
    p.add_argument("--models", nargs="+", default=list(MODELS))
    p.add_argument("--device", default="cuda", help="the accelerator to compare (cuda, "
                   "cuda:N, mps)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (CPU)")
    p.add_argument("--smoke", action="store_true", help="tiny sizes to check the script")
    args = p.parse_args(argv)
    if args.smoke:
        args.models, args.episodes, args.steps, args.warmup = list(SMOKE_MODELS), [1, 2], 2, 1
    torch.set_num_threads(args.threads)
    try:
        accel = resolve_device(args.device, where="--device")
    except ValueError as exc:
        accel = None
        print(f"no CUDA device ({exc}): running the CPU side only")
    cpu_dev = torch.device("cpu")
    name = torch.cuda.get_device_name(accel) if accel is not None and accel.type == "cuda" \
        else (str(accel) if accel is not None else "none")
    print(f"torch {torch.__version__}, CPU threads = {args.threads}, accelerator: {name}; "
          f"{args.steps} measured steps after {args.warmup} warm-up, medians")
    med = statistics.median
    for model in args.models:
        cfg = load_model(model)
        print(f"\n{model}: N_b = {cfg.tracker.num_particles}, d = {cfg.human.depth}, "
              f"tracker {cfg.tracker.rejuvenation}")
        print(f"{'episodes':>8} {'cpu ms/step':>12} {'cpu ms/ep-step':>15} {'cpu-time/ep-step':>16}"
              + (f" {'gpu ms/step':>12} {'gpu ms/ep-step':>15} {'speed-up':>9}"
                 f" {'same actions':>13} {'max |Δb_R|':>11}" if accel is not None else ""))
        for e in args.episodes:
            c = run_steps(cfg, cpu_dev, e, args.steps, args.warmup)
            cw, cc = med(c["wall"]) * 1e3, med(c["cpu"]) * 1e3
            line = f"{e:>8} {cw:>12.3f} {cw / e:>15.4f} {cc / e:>16.4f}"
            if accel is not None:
                g = run_steps(cfg, accel, e, args.steps, args.warmup)
                gw = med(g["wall"]) * 1e3
                same = (c["actions"] == g["actions"]).all(-1).all(-1)  # [batch]
                diff = ((c["belief"] - g["belief"]).abs().amax(-1)[same].max().item()
                        if same.any() else float("nan"))
                line += (f" {gw:>12.3f} {gw / e:>15.4f} {cw / gw:>8.1f}x"
                         f" {int(same.sum()):>6d} / {e:<5d} {diff:>11.2e}")
            print(line, flush=True)
    if accel is None:
        print("\nno CUDA device: the GPU columns were not measured")
    return 0


if __name__ == "__main__":
    sys.exit(main())
