"""Record the β likelihood and fit of simulated ChefWorld 4 × 3 traces with the fit's
tracker settings passed explicitly (``fit_tracker_golden.json``), so that a test can check
that they did not change when the default tracker became the model file's.

Regenerate (with the code whose numbers are the reference on ``PYTHONPATH``)::

    PYTHONPATH=<checkout> .venv/bin/python tests/reference/record_fit_tracker_golden.py

:func:`compute` is what the test runs with the current code.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

GOLDEN = Path(__file__).with_name("fit_tracker_golden.json")
BETAS = (0.7, 2.0)


def compute() -> dict:
    """The values of the record: log p(D | β) at :data:`BETAS` and the grid fit's β̂, with
    the jitter tracker of the earlier default (N_b = 100, κ = 200) given explicitly."""
    from pfhdp_torch import build_agents, load_model, simulate, trace_log_likelihood
    from pfhdp_torch.inference import TraceSet, TrackerSettings, fit_beta, traces_from_result

    torch.set_num_threads(1)
    cfg = load_model("chefworld-4x3")
    game = cfg.build_game(torch.float64)
    agents = build_agents(cfg, beta=2.0, game=game)
    res = simulate(agents, steps=40, seeds=[7, 8, 9])
    trs = traces_from_result(res, game=game, model=cfg.name, robot=agents.robot,
                             tracker=agents.tracker)
    ts = TraceSet(trs, game)
    old = TrackerSettings(num_particles=100, kappa=200.0, seed=0)
    out = {"log_lik": [float(trace_log_likelihood(ts, cfg, b, tracker=old)) for b in BETAS]}
    fit = fit_beta(ts, cfg, method="grid", tracker=old, grid_size=41)
    out["grid_beta"], out["grid_mean"] = float(fit.beta), float(fit.beta_mean)
    return out


if __name__ == "__main__":
    GOLDEN.write_text(json.dumps(compute(), indent=2) + "\n")
    print(GOLDEN.read_text())
