"""The tracker against the exact posterior of the robot's belief given its actions.

Given a history (s⁽ᵗ⁾, a_R⁽ᵗ⁾, a_H⁽ᵗ⁾) of one of the project's own runs (`simulate` with
the model file's PFHDP agents, seed 0), the human's exact estimate is
E[b_R⁽ᵗ⁾ | a_R⁽⁰:ᵗ⁾] = ∫ F_t(z) π_t(z) dz with π_t(z) ∝ p_0(z) Π_τ π_R(a_R⁽ᵗ⁾ | s⁽ᵗ⁾, F_τ(z))
(docs/model.md §2.5), computed by the dense numpy reference of
``tests/reference/dense.py`` (independent of the library's planner and tracker):

* |Θ| = 2 (the model's game restricted to its first two θ): a midpoint grid of ``--grid``
  points over b_R⁽⁰⁾(θ₀) ∈ (0, 1), the flat prior;
* |Θ| > 2: two-stage self-normalised importance sampling — ``--draws`` / 5 draws from the
  prior, then per step t ``--draws`` draws from a Student-t (5 degrees of freedom) in
  alr coordinates with the first stage's weighted mean and twice its covariance.

The tracker (float64, the model file's tracker with N_b particles) runs ``--replicas``
independent replicas on the same history; bias = ‖mean over replicas − exact‖₂, its
z-score the largest |mean − exact| / s.e. over θ (s.e. over replicas). Prints one row per
(|Θ|, N_b, rejuvenation, t)::

    python benchmarks/bench_move_exact.py --rejuvenation move,none \
        --out benchmarks/results_move_exact.jsonl         # the table of docs/model.md §2.5
    python benchmarks/bench_move_exact.py --smoke         # a quick run

``--out`` writes the rows as JSON lines, the stored result that
``python -m pfhdp_torch.experiments.tables`` renders into docs/model.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from reference.dense import DenseDepth1, posterior_mean_path  # noqa: E402
from reference.naive import NaiveGame, naive_value_iteration  # noqa: E402

from pfhdp_torch import build_agents, load_model, simulate  # noqa: E402
from pfhdp_torch.game import CIRLGame  # noqa: E402

F64 = torch.float64


def restricted_game(cfg, thetas: int) -> CIRLGame:
    """The model's game (float64) with only its first ``thetas`` θ, under a flat prior."""
    game = cfg.build_game(F64)
    if thetas == game.num_thetas:
        return game
    if not 2 <= thetas <= game.num_thetas:
        raise ValueError(f"--thetas must lie in [2, {game.num_thetas}], got {thetas}")
    return CIRLGame.from_tensors(
        reward=game.reward[..., :thetas], next_state=game.next_state, next_prob=game.next_prob,
        terminal=game.terminal, initial=game.initial, gamma=game.gamma,
        prior=torch.full((thetas,), 1.0 / thetas, dtype=F64), name=f"{game.name}-th{thetas}",
        dtype=F64)


def make_case(model: str, thetas: int, steps: int, seed: int = 0):
    """(config, game, the tracker's robot, history, dense reference) for one model."""
    cfg = load_model(model)
    game = restricted_game(cfg, thetas)
    agents = build_agents(cfg, game=game)
    res = simulate(agents, steps=steps, seeds=[seed])
    history = list(zip(res.state[0].tolist(), res.action_r[0].tolist(),
                       res.action_h[0].tolist()))
    robot = agents.tracker.robot  # the human's model of the robot
    if cfg.robot_depth != 1 or cfg.human.robot_model != "soft":
        raise ValueError("the dense reference is the depth-1 soft robot model")
    ns, npb = game.next_state.numpy(), game.next_prob.numpy()
    term = (game.terminal.numpy() if game.terminal is not None
            else np.zeros(game.num_states, dtype=bool))
    if ns.shape[-1] != 1:
        raise ValueError("the naive value iteration here takes deterministic games")
    ngame = NaiveGame.from_arrays(reward=game.reward.numpy(), next_state=ns[..., 0],
                                  terminal=term, gamma=game.gamma)
    dense = DenseDepth1(next_state=ns, next_prob=npb, reward=game.reward.numpy(),
                        terminal=term, qstar=np.array(naive_value_iteration(ngame)),
                        gamma=game.gamma, beta=float(robot.beta_r),
                        lam=robot.soft_rationality)
    return cfg, game, robot, history, dense


def _alr(b):
    lb = np.log(np.maximum(b, 1e-300))
    return lb[:, :-1] - lb[:, -1:]


def _alr_inv(y):
    z = np.concatenate([y, np.zeros((len(y), 1))], 1)
    z = np.exp(z - z.max(1, keepdims=True))
    return z / z.sum(1, keepdims=True)


def exact_means(dense, history, checkpoints, thetas, *, grid, draws, seed=1):
    """E[b_R⁽ᵗ⁾ | a_R⁽⁰:ᵗ⁾] ``[checkpoint, θ]`` and the effective sample size per checkpoint."""
    steps = [t - 1 for t in checkpoints]
    if thetas == 2:
        x = (np.arange(grid) + 0.5) / grid
        b0 = np.stack([x, 1 - x], 1)
        return posterior_mean_path(dense, b0, np.zeros(grid), history, steps)
    rng = np.random.default_rng(seed)
    d, df = thetas - 1, 5.0
    pilot = rng.dirichlet(np.ones(thetas), size=max(1000, draws // 5))
    _, ll = dense.replay(pilot, history, keep=steps)
    means, ess = [], []
    for i, t in enumerate(steps):
        w = np.exp(ll[i] - ll[i].max())
        w /= w.sum()
        y = _alr(pilot)
        mu = w @ y
        cov = 2.0 * ((y - mu).T * w) @ (y - mu) + 1e-6 * np.eye(d)
        chol = np.linalg.cholesky(cov)
        # multivariate t: y = μ + L ε / sqrt(χ²_df / df)
        eps = rng.standard_normal((draws, d))
        scale = np.sqrt(rng.chisquare(df, size=draws) / df)
        yq = mu + (eps @ chol.T) / scale[:, None]
        u = np.linalg.solve(chol, (yq - mu).T).T
        log_q = -0.5 * (df + d) * np.log1p((u * u).sum(1) / df)
        bq = _alr_inv(yq)
        # flat Dirichlet prior in alr coordinates: density ∝ Π_θ b_θ (the Jacobian)
        log_p = np.log(np.maximum(bq, 1e-300)).sum(1)
        m, e = posterior_mean_path(dense, bq, log_p - log_q, history, [t])
        means.append(m[0])
        ess.append(e[0])
    return np.array(means), np.array(ess)


def run_tracker(cfg, robot, history, *, particles, replicas, rejuvenation, steps, seed=1000):
    """The model file's tracker with ``particles`` on ``history``: the estimates
    ``[time, replica, θ]`` and the run's seconds."""
    tr = cfg.tracker.build(robot, num_particles=particles) if rejuvenation == "move" else \
        type(cfg.tracker)(**{**vars(cfg.tracker), "rejuvenation": rejuvenation}).build(
            robot, num_particles=particles)
    gens = [torch.Generator().manual_seed(seed + r) for r in range(replicas)]
    tr.reset(gens)
    t0, est = time.perf_counter(), []
    for s, a_r, a_h in history[:steps]:
        est.append(tr.observe(torch.full((replicas,), s), torch.full((replicas,), a_r)))
        tr.record_human_action(torch.full((replicas,), a_h))
    return torch.stack(est).numpy(), time.perf_counter() - t0


def bias_rows(est, exact, checkpoints):
    """Per checkpoint: (bias ‖mean − exact‖₂, largest z over θ, largest s.e. over θ)."""
    rows = []
    for i, t in enumerate(checkpoints):
        x = est[t - 1]
        m, se = x.mean(0), x.std(0, ddof=1) / math.sqrt(x.shape[0])
        z = np.abs(m - exact[i]) / np.maximum(se, 1e-300)
        rows.append((float(np.linalg.norm(m - exact[i])), float(z.max()), float(se.max())))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="chefworld-4x3")
    p.add_argument("--thetas", default="2,4")
    p.add_argument("--particles", default="100,1000")
    p.add_argument("--replicas", type=int, default=40)
    p.add_argument("--checkpoints", default="20,50,100")
    p.add_argument("--rejuvenation", default="move")
    p.add_argument("--grid", type=int, default=20_000)
    p.add_argument("--draws", type=int, default=100_000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="also write the rows as JSON lines here")
    p.add_argument("--smoke", action="store_true", help="|Θ| = 2, N_b = 100, 4 replicas, t = 20")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.smoke:
        args.thetas, args.particles, args.replicas = "2", "100", 4
        args.checkpoints, args.grid = "20", 2000
    checkpoints = [int(x) for x in args.checkpoints.split(",")]
    T = max(checkpoints)
    records = []
    print("| |Θ| | N_b | tracker | t | exact n_eff | bias | z | s.e. | s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for thetas in (int(x) for x in args.thetas.split(",")):
        cfg, game, robot, history, dense = make_case(args.model, thetas, T)
        t0 = time.perf_counter()
        exact, ess = exact_means(dense, history, checkpoints, thetas, grid=args.grid,
                                 draws=args.draws)
        print(f"<!-- |Θ| = {thetas}: exact in {time.perf_counter() - t0:.0f} s -->")
        for n in (int(x) for x in args.particles.split(",")):
            for rej in args.rejuvenation.split(","):
                est, secs = run_tracker(cfg, robot, history, particles=n,
                                        replicas=args.replicas, rejuvenation=rej, steps=T)
                for (bias, z, se), t, e in zip(bias_rows(est, exact, checkpoints),
                                               checkpoints, ess):
                    print(f"| {thetas} | {n} | {rej} | {t} | {e:.0f} | {bias:.4f} | {z:.1f} "
                          f"| {se:.4f} | {secs:.0f} |", flush=True)
                    records.append({"model": args.model, "thetas": thetas,
                                    "lam": robot.soft_rationality, "particles": n,
                                    "tracker": rej, "replicas": args.replicas, "t": t,
                                    "n_eff": float(e), "bias": bias, "z": z, "se": se})
    if args.out:
        Path(args.out).write_text("".join(json.dumps(r) + "\n" for r in records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
