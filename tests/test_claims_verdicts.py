"""The claims table's three-way verdicts (pfhdp_torch/experiments/claims.py,
:data:`~pfhdp_torch.experiments.claims.VERDICT_RULE`): comparisons from paired standard
errors over seeds, on synthetic unit data with known answers — noiseless, with seed noise
far below the claimed differences (the verdicts stay), and with noise far above them
(nothing can be told: inconclusive)."""

from __future__ import annotations

import pytest
import torch
from test_mechanisms import _claims_world

from pfhdp_torch.experiments.claims import (
    RULES,
    Comparison,
    combine,
    compare,
    evaluate_claims,
    z_resolved,
)
from pfhdp_torch.experiments.runner import UnitData

F64 = torch.float64


def _sign(c: Comparison, k: int = 1) -> int:
    """The sign of one comparison among k (supported / unresolved / contradicted)."""
    others = [Comparison(float("inf"))] * (k - 1)
    return {"agree": 1, "inconclusive": 0, "disagree": -1}[combine([c] + others)]


def test_compare_uses_paired_standard_errors():
    g = torch.Generator().manual_seed(0)
    base = torch.randn(10, generator=g, dtype=F64) * 5.0  # large between-seed spread
    a, b = base + 0.3, base + 0.01 * torch.randn(10, generator=g, dtype=F64)
    assert _sign(compare(a, b)) == 1 and _sign(compare(b, a)) == -1  # the spread cancels
    # the same numbers as independent samples (different lengths) are not resolved
    assert _sign(compare(a, b[:9])) == 0 and _sign(compare(b[:9], a)) == 0
    # "≥" is contradicted only by a resolved deficit
    assert _sign(compare(b, a, at_least=True)) == -1
    assert _sign(compare(a, a, at_least=True)) == 1
    assert _sign(compare(base, base.flip(0))) == 0
    # no spread: any non-zero difference is resolved, equality is not
    c = torch.ones(4, dtype=F64)
    assert [_sign(compare(x, y)) for x, y in ((c + 1e-9, c), (c, c + 1e-9), (c, c))] == [1, -1, 0]


@pytest.mark.parametrize("k", [1, 6])
def test_threshold_is_bonferroni_over_the_claims_comparisons(k):
    d = torch.tensor([1.0, -1.0] * 8, dtype=F64)  # mean 0, s.e. = sd / 4
    se = float(d.std() / 4)
    zk = z_resolved(k)
    assert abs(zk - {1: 1.959964, 6: 2.638257}[k]) < 1e-5
    zero = torch.zeros(16, dtype=F64)
    for z, want in ((zk * 1.01, 1), (zk * 0.99, 0), (-zk * 1.01, -1), (-zk * 0.99, 0)):
        assert _sign(compare(d + z * se, zero), k) == want, (k, z)


def test_combine():
    yes, no, unsure = Comparison(3.0), Comparison(-3.0), Comparison(0.5)
    assert combine([yes, yes, yes]) == "agree"
    assert combine([yes, unsure, yes]) == "inconclusive"
    assert combine([yes, unsure, no]) == "disagree"
    assert combine([Comparison(-1.0, at_least=True)]) == "agree"
    assert combine([Comparison(-2.5, at_least=True)]) == "disagree"


def _noisy(world, sd: float, *, seeds: int = 10, seed: int = 0):
    """The world's unit data with ``seeds`` seeds: each unit's curves plus a per-seed offset
    N(0, sd²) and per-step noise N(0, (sd/4)²) (non-constant curves); cumulative rewards
    get the offset times t/T (a per-seed rate)."""
    available, specs = world
    g = torch.Generator().manual_seed(seed)
    out = {}
    for name, units in available.items():
        new = []
        for d in units:
            cols = {}
            for key, x in d.columns.items():
                x = x[:1].expand(seeds, -1)
                T = x.shape[1]
                off = sd * torch.randn(seeds, 1, generator=g, dtype=F64)
                if key == "cumulative_reward":
                    cols[key] = x + off * torch.linspace(0, 1, T, dtype=F64)
                else:
                    cols[key] = x + off + (sd / 4) * torch.randn(seeds, T, generator=g,
                                                                 dtype=F64)
            new.append(UnitData(unit=d.unit, seeds=list(range(seeds)),
                                theta=torch.zeros(seeds, dtype=torch.long), beta=d.beta,
                                columns=cols))
        out[name] = new
    return out, specs


@pytest.mark.parametrize("agree", [True, False])
def test_verdicts_hold_under_small_seed_noise(agree):
    # noise sd 0.002 against claimed differences ≥ 0.1 (and convergence steps 2 vs 25):
    # every comparison stays resolved, so the verdicts of the noiseless world stay
    available, specs = _noisy(_claims_world(agree), 0.002)
    want = "agree" if agree else "disagree"
    assert {c.id: c.verdict for c in evaluate_claims(available, specs)} == {
        rule[0]: want for rule in RULES}


def test_verdicts_are_inconclusive_when_the_noise_swamps_the_differences():
    """Noise sd 100 against claimed differences of 0.2–30, 10 seeds: no claim can be told,
    except that such noisy β = 0.5 curves indeed never settle (4a-beta05 agrees). The
    differences are null at this noise, and a claim is contradicted by chance with a
    probability ≈ k × the one-sided t₉ tail beyond z_k (normal quantiles with 10 seeds:
    1.5 % per comparison at z = 2.58); over generator seeds 0–19 the count of
    inconclusive claims was 6–8 of 9 (7 here), never an agree outside 4a-beta05 but for
    seed 15 (4b-5-vs-10)."""
    available, specs = _noisy(_claims_world(True), 100.0)
    verdicts = {c.id: c.verdict for c in evaluate_claims(available, specs)}
    assert verdicts.pop("4a-beta05") == "agree"
    assert "agree" not in verdicts.values(), verdicts
    assert sum(v == "inconclusive" for v in verdicts.values()) >= 6, verdicts
