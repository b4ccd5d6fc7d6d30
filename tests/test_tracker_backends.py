"""The fused tracker backend runs the same Pyro model without tracing: identical results."""

import pytest
import torch

from pfhdp_torch import BayesianRobot, BeliefSpacePlanner, BeliefTracker, CIRLGame
from pfhdp_torch.tracker import ResampleMove

# rejuvenation variants: jitter κ, none, resample-move (every 3 steps, geometric)
REJUVENATION = {
    "none": {"kappa": None},
    "jitter": {"kappa": 200.0},
    "move-every": {"kappa": None, "move": ResampleMove(every=3, growth=1.0, steps=2)},
    "move-geometric": {"kappa": None, "move": ResampleMove(every=2, growth=2.0)},
}


def _game(dtype):
    g = torch.Generator().manual_seed(3)
    S, AH, AR, TH = 4, 3, 3, 3
    return CIRLGame.from_tensors(
        reward=torch.rand(S, AH, AR, TH, generator=g),
        next_state=torch.randint(0, S, (S, AH, AR), generator=g), dtype=dtype)


_CASES = [(r, p) for r in REJUVENATION for p in ("flat", "guess", "atoms")]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("rejuvenation, prior", _CASES)
def test_fused_equals_pyro_smcfilter(dtype, rejuvenation, prior):
    game = _game(dtype)
    robot = BayesianRobot(BeliefSpacePlanner(game, depth=1), soft_rationality=5.0)
    seeds = [0, 1, 2]
    g = torch.Generator().manual_seed(9)
    hist = [(int(torch.randint(0, 4, (), generator=g)), int(torch.randint(0, 3, (), generator=g)),
             int(torch.randint(0, 3, (), generator=g))) for _ in range(8)]
    runs = {}
    for backend in ("pyro", "fused"):
        tr = BeliefTracker(robot, num_particles=12, **REJUVENATION[rejuvenation],
                           prior_concentration=5.0 if prior == "guess" else None,
                           backend=backend)
        gens = [torch.Generator().manual_seed(s) for s in seeds]
        kw = {}
        if prior == "guess":
            kw["initial_guess"] = torch.tensor([[0.6, 0.3, 0.1]] * 3, dtype=dtype)
        if prior == "atoms":
            kw["atoms"] = (torch.eye(3, dtype=dtype) * 0.7 + 0.1, torch.tensor([0.5, 0.3, 0.2]))
        tr.reset(gens, **kw)
        out = []
        for s, a_r, a_h in hist:
            est = tr.observe(torch.full((3,), s), torch.full((3,), a_r))
            out.append((est.clone(), tr.particles.clone(), tr.weights.clone(), tr.ess.clone(),
                        tr.log_evidence.clone(), tr.acceptance.clone()))
            tr.record_human_action(torch.full((3,), a_h))
        runs[backend] = out
    for a, b in zip(runs["pyro"], runs["fused"]):
        for x, y in zip(a, b):
            assert torch.equal(x, y) or (x.isnan().all() and y.isnan().all())
    if "move" in rejuvenation:  # the moves ran and accepted some proposals
        assert (runs["fused"][-1][-1] > 0).any()


def test_backend_is_validated():
    robot = BayesianRobot(BeliefSpacePlanner(_game(torch.float32), depth=0))
    with pytest.raises(ValueError, match="backend must be 'fused' or 'pyro'"):
        BeliefTracker(robot, backend="numpy")
