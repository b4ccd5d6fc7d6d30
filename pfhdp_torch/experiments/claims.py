"""The paper's claims of §6 (docs/model.md §6) checked against what the runs measured.

Every claim states the paper's sentence, the numbers this code measured (mean ± standard
error over seeds) and a verdict by a rule fixed in advance, written in the row. Curves are
summarised by their *plateau*: per seed the mean over the last 10 % of steps, then mean ±
s.e. over seeds; cumulative reward is the total after T steps.

Verdicts weigh each comparison a claim makes by its uncertainty (:data:`VERDICT_RULE`):
a comparison of two units is the mean of the per-seed differences (paired by seed, as
every unit of a figure runs the same seeds) and its standard error; of a claim's k
comparisons one is *resolved* when |mean| > z_k s.e. (:func:`z_resolved`, 5 % two-sided
with Bonferroni's correction, so that a claim of many comparisons is not contradicted by
chance more often than one of a single comparison). A claim *agrees* when every
comparison it makes is resolved in its direction, *disagrees* when one is resolved
against it, and is *inconclusive* otherwise. A claim of order "A ≥ B" is only
contradicted by A resolved below B. Convergence steps (one per curve of seed means) get
their standard errors from :data:`BOOTSTRAP` resamplings of the seeds (the same
resampled seeds for every unit of a comparison).

Convergence steps (Fig. 4a) are those of :func:`~pfhdp_torch.metrics.convergence_step` —
the first step after which the seed-mean curve stays within a band around its plateau
(the mean of its last 10 %), the band being 5 % of max(|plateau|, max − min of the
curve): the discrepancy curves fall to a plateau of ≈ 0, where a band relative to the
plateau alone shrinks to round-off and no curve ever "converges". For curves whose
plateau is at least their range (e.g. b_R(θ̂) rising from 0.25 to 0.9) the two readings
agree. Claims whose figure was not run read "not run".
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from statistics import NormalDist
from typing import NamedTuple

import torch

from ..metrics import convergence_step, mean_se
from .figures import ALGO_LABELS, PAPER_ALGOS, SCALE_LABELS, Figure

__all__ = ["BOOTSTRAP", "RULES", "VERDICT_RULE", "Claim", "Comparison", "combine", "compare",
           "evaluate_claims", "figure_report", "write_claims", "z_resolved"]

#: resamplings of the seeds for the standard error of a convergence step
BOOTSTRAP = 200
#: the verdict rule, stated once (docs/claims.md)
VERDICT_RULE = (
    "each comparison of two units is the mean ± s.e. of their per-seed differences (paired "
    "by seed; convergence steps: s.e. by bootstrap over seeds); of a claim's k comparisons "
    "one is resolved when |mean| > z_k s.e., z_k = Φ⁻¹(1 − 0.025/k) (5 % two-sided, "
    "Bonferroni: 1.96 for k = 1, 2.64 for k = 6). agree: every comparison is resolved in "
    "the claim's direction (\"A ≥ B\": A not resolved below B); disagree: one is resolved "
    "against it; inconclusive: otherwise")


@dataclass
class Claim:
    """One row of the claims table."""

    id: str
    figure: str
    paper: str
    measured: str
    rule: str
    verdict: str  # "agree", "disagree", "inconclusive" or "not run"


def _plateau(x: torch.Tensor) -> torch.Tensor:
    k = max(1, round(0.1 * x.shape[1]))
    return x[:, -k:].mean(1)


def _ms(x: torch.Tensor) -> tuple[float, float]:
    m, s = mean_se(x.to(torch.float64))
    return float(m), float(s)


def _fmt(ms: tuple[float, float], digits: int = 3) -> str:
    return f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def _by(data, **match):
    for d in data:
        if all(getattr(d.unit, k) == v for k, v in match.items()):
            return d
    raise KeyError(match)


class Comparison(NamedTuple):
    """One comparison "a > b" of a claim (or "a ≥ b" with ``at_least``): z = mean of the
    differences / its standard error (±inf for a non-zero difference without spread,
    0 for none)."""

    z: float
    at_least: bool = False


def z_resolved(k: int) -> float:
    """The |z| above which one of a claim's k comparisons counts as resolved: two-sided
    5 % with Bonferroni's correction for k, Φ⁻¹(1 − 0.025 / k) (1.96 for one, 2.64 for
    six, 2.77 for nine)."""
    return NormalDist().inv_cdf(1.0 - 0.025 / max(1, k))


def _z(m: float, se: float) -> float:
    if se > 0:
        return m / se
    return 0.0 if m == 0 else math.copysign(math.inf, m)


def compare(a: torch.Tensor, b: torch.Tensor, *, at_least: bool = False) -> Comparison:
    """The claim "a > b" (or "a ≥ b") from per-seed values ``a, b [seed]``: paired by
    position when both have as many seeds (the units of a figure run the same seeds; the
    per-seed differences' mean and s.e.), else as independent samples
    (s.e. = √(s.e.ₐ² + s.e.ᵦ²))."""
    a, b = a.to(torch.float64), b.to(torch.float64)
    if a.shape == b.shape:
        m, se = (float(v) for v in mean_se(a - b))
    else:
        (ma, sa), (mb, sb) = _ms(a), _ms(b)
        m, se = ma - mb, math.sqrt(sa * sa + sb * sb)
    return Comparison(_z(m, se), at_least)


def _signs(comparisons: list[Comparison]) -> list[int]:
    """+1 supported, −1 contradicted, 0 unresolved, at the threshold for their number."""
    zc = z_resolved(len(comparisons))
    return [-1 if c.z < -zc else 1 if (c.z > zc or c.at_least) else 0 for c in comparisons]


def combine(comparisons: list[Comparison]) -> str:
    """The verdict of a claim from its comparisons (:data:`VERDICT_RULE`)."""
    signs = _signs(comparisons)
    if any(x < 0 for x in signs):
        return "disagree"
    return "agree" if all(x > 0 for x in signs) else "inconclusive"


def _rank(values: list[float]) -> list[float]:
    order = sorted(range(len(values)), key=lambda i: values[i])
    ranks = [0.0] * len(values)
    for r, i in enumerate(order):
        ranks[i] = float(r)
    return ranks


def _spearman(a: list[float], b: list[float]) -> float:
    ra, rb = torch.tensor(_rank(a)), torch.tensor(_rank(b))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float((ra * rb).sum() / (ra.norm() * rb.norm()))


def _label(a: str) -> str:
    return ALGO_LABELS.get(a, a)


# ------------------------------------------------------------------ the rules
# Each rule takes the figure's unit data (and all available figures, and the specs) and
# returns (what was measured, its comparisons, or None: not run); a rule may return a
# verdict string instead when its claim is not a conjunction of comparisons.

def _final_reward(data, **match) -> torch.Tensor:
    return _by(data, **match)["cumulative_reward"][:, -1]


def _reward_table(data):
    models = list(dict.fromkeys(d.unit.model for d in data))
    return models, {(m, a): _ms(_final_reward(data, model=m, algo=a))
                    for m in models for a in PAPER_ALGOS}


def _order_2a(data, available, specs):
    x = {a: _plateau(_by(data, algo=a)["belief_true"]) for a in PAPER_ALGOS}
    v = {a: _ms(x[a]) for a in PAPER_ALGOS}
    signs = [compare(x["pfhdp"], x["ecirl-r"], at_least=True),
             compare(x["ecirl-r"], x["odec-airl"]), compare(x["odec-airl"], x["ecirl"])]
    return "plateau b_R(θ̂): " + "; ".join(f"{_label(a)} {_fmt(v[a])}" for a in PAPER_ALGOS), signs


def _ecirl_lowest(data, available, specs):
    models, r = _reward_table(data)
    signs = [compare(_final_reward(data, model=m, algo=a), _final_reward(data, model=m,
                                                                           algo="ecirl"))
             for m in models for a in PAPER_ALGOS if a != "ecirl"]
    text = "; ".join(f"{SCALE_LABELS.get(m, m)}: ECIRL {_fmt(r[(m, 'ecirl')], 2)} vs best "
                     f"other {max(r[(m, a)][0] for a in PAPER_ALGOS if a != 'ecirl'):.2f}"
                     for m in models)
    return text, signs


def _pfhdp_large(data, available, specs):
    models, r = _reward_table(data)
    large = [m for m in models if m in ("chefworld-8x5", "chefworld-10x6")]
    if not large:
        return "the large scales were not run (smoke sizes)", None
    signs = [compare(_final_reward(data, model=m, algo="pfhdp"),
                     _final_reward(data, model=m, algo=a))
             for m in large for a in PAPER_ALGOS if a != "pfhdp"]
    text = "; ".join(
        f"{SCALE_LABELS[m]}: " + ", ".join(f"{_label(a)} {_fmt(r[(m, a)], 2)}"
                                           for a in PAPER_ALGOS) for m in large)
    return text, signs


def _order_3a(data, available, specs):
    x = {a: _plateau(_by(data, algo=a)["difference"]) for a in PAPER_ALGOS}
    v = {a: _ms(x[a]) for a in PAPER_ALGOS}
    signs = [compare(x[a], x["pfhdp"]) for a in PAPER_ALGOS if a != "pfhdp"]
    signs += [compare(x["ecirl"], x[a]) for a in PAPER_ALGOS if a not in ("ecirl", "pfhdp")]
    return ("plateau Difference(θ): " + "; ".join(f"{_label(a)} {_fmt(v[a])}"
                                                  for a in PAPER_ALGOS)), signs


def _decline(data, available, specs):
    models, r = _reward_table(data)
    signs = [compare(_final_reward(data, model=models[i], algo=a),
                     _final_reward(data, model=models[i + 1], algo=a))
             for a in PAPER_ALGOS for i in range(len(models) - 1)]
    text = "; ".join(f"{_label(a)}: " + " → ".join(f"{r[(m, a)][0]:.1f}" for m in models)
                     for a in PAPER_ALGOS)
    return text + f" (scales {' → '.join(SCALE_LABELS.get(m, m) for m in models)})", signs


def _consistent(data, available, specs):
    if "3a" not in available:
        return "needs Fig. 3a", None
    model = specs["3a"].units[0].model
    _, r = _reward_table(data)
    rew = {a: _final_reward(data, model=model, algo=a) for a in PAPER_ALGOS}
    dif = {a: _plateau(_by(available["3a"], algo=a)["difference"]) for a in PAPER_ALGOS}
    rho = _spearman([r[(model, a)][0] for a in PAPER_ALGOS],
                    [-_ms(dif[a])[0] for a in PAPER_ALGOS])
    # per pair of algorithms: concordant when the higher reward goes with the smaller
    # Difference, both resolved
    pairs = [(a, b) for i, a in enumerate(PAPER_ALGOS) for b in PAPER_ALGOS[i + 1:]]
    zc = z_resolved(len(pairs))

    def sign(c: Comparison) -> int:  # resolved at the threshold for the 6 pairs
        return 1 if c.z > zc else -1 if c.z < -zc else 0

    concordant = discordant = 0
    for a, b in pairs:
        sr, sd = sign(compare(rew[a], rew[b])), sign(compare(dif[b], dif[a]))
        if sr and sd:
            concordant += sr == sd
            discordant += sr != sd
    pairs = len(pairs)
    rank_r = sorted(PAPER_ALGOS, key=lambda a: -r[(model, a)][0])
    rank_d = sorted(PAPER_ALGOS, key=lambda a: _ms(dif[a])[0])
    text = (f"at {SCALE_LABELS.get(model, model)}: reward order "
            f"{' > '.join(map(_label, rank_r))}; Difference order (best first) "
            f"{' > '.join(map(_label, rank_d))}; Spearman ρ = {rho:.2f}; resolved pairs "
            f"{concordant} concordant, {discordant} discordant of {pairs}")
    # "broadly": one discordant pair allowed (ρ = 0.8 for one adjacent swap of four)
    if discordant >= 2:
        return text, "disagree"
    return text, "agree" if concordant >= pairs - 1 else "inconclusive"


def _conv(data, metric, beta):
    return convergence_step(_by(data, beta=beta)[metric].mean(0))


def _conv_boot(data, metric, betas, seed: int = 0) -> dict[float, torch.Tensor]:
    """Convergence steps of the seed-mean curves of resampled seeds, ``{β: [BOOTSTRAP]}``
    (never converging counts as T); the same resampled seeds for every β."""
    curves = {b: _by(data, beta=b)[metric].to(torch.float64) for b in betas}
    n, T = next(iter(curves.values())).shape
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(0, n, (BOOTSTRAP, n), generator=g)
    out = {}
    for b, c in curves.items():
        ix = idx if c.shape[0] == n else torch.randint(0, c.shape[0], (BOOTSTRAP, c.shape[0]),
                                                      generator=g)
        steps = [convergence_step(c[row].mean(0)) for row in ix]
        out[b] = torch.tensor([T if x is None else x for x in steps], dtype=torch.float64)
    return out


def _conv_order(data, available, specs):
    c = {b: _conv(data, "discrepancy", b) for b in (1.0, 5.0, 10.0)}
    T = _by(data, beta=1.0)["discrepancy"].shape[1]
    boot = _conv_boot(data, "discrepancy", (1.0, 5.0, 10.0))
    point = {b: float(T if c[b] is None else c[b]) for b in c}
    # the point difference, with the bootstrap's standard error of the difference
    signs = [Comparison(_z(point[hi] - point[lo], float((boot[hi] - boot[lo]).std())))
             for lo, hi in ((10.0, 5.0), (5.0, 1.0))]
    return ("convergence step of ‖b_H(b_R) − b_R‖₂: " + "; ".join(
        f"β = {b:g}: {c[b] if c[b] is not None else 'none'} ± {float(boot[b].std()):.0f}"
        for b in (10.0, 5.0, 1.0)) + " (paper ≈ 80, 140, 260)"), signs


def _no_conv(data, available, specs):
    c_d = _conv(data, "discrepancy", 0.5)
    c_b = _conv(data, "belief_true", 0.5)
    d = _by(data, beta=0.5)
    text = (f"β = 0.5: convergence step of ‖b_H − b_R‖₂ "
            f"{c_d if c_d is not None else 'none'}, of b_R(θ̂) "
            f"{c_b if c_b is not None else 'none'}; plateau ‖b_H − b_R‖₂ "
            f"{_fmt(_ms(_plateau(d['discrepancy'])))}, b_R(θ̂) "
            f"{_fmt(_ms(_plateau(d['belief_true'])))}")
    T = d["discrepancy"].shape[1]
    window = T - max(1, round(0.1 * T))  # the plateau is the mean over steps ≥ window
    boot = _conv_boot(data, "discrepancy", (0.5,))[0.5]
    point = float(T if c_d is None else c_d)
    # "does not converge": the convergence step lies in the plateau window or is absent
    return text, [Comparison(_z(point - window + 0.5, float(boot.std())))]


def _five_vs_ten(data, available, specs):
    x = {b: _plateau(_by(data, beta=b)["belief_true"]) for b in (5.0, 10.0)}
    v = {b: _ms(x[b]) for b in x}
    return (f"plateau b_R(θ̂): β = 5 {_fmt(v[5.0])}, β = 10 {_fmt(v[10.0])}",
            [compare(x[5.0], x[10.0])])


#: (id, figure, the paper's statement, the rule, its function), in table order
RULES = (
    ("2a-order", "2a", "PFHDP ≥ ECIRL-R > oDec-AIRL > ECIRL on b(θ̂) (ChefWorld)",
     "plateau b_R(θ̂): ECIRL-R > oDec-AIRL > ECIRL, PFHDP not below ECIRL-R", _order_2a),
    ("2b-ecirl-lowest", "2b", "ECIRL yields lower cumulative rewards (every scale)",
     "ECIRL below each other paper algorithm at every scale", _ecirl_lowest),
    ("2b-pfhdp-large", "2b", "PFHDP achieves the highest mean cumulative reward at "
     "N = 8, M = 5 and N = 10, M = 6", "PFHDP above each of the other three at both",
     _pfhdp_large),
    ("3a-order", "3a", "ECIRL aligns worst (largest Difference(θ)); oDec-AIRL, ECIRL-R and "
     "PFHDP do better, PFHDP best (GridWorld)",
     "plateau Difference(θ): PFHDP below and ECIRL above each other paper algorithm",
     _order_3a),
    ("3b-decline", "3b", "All algorithms' mean cumulative reward declines slightly as the "
     "scale increases", "every paper algorithm's reward decreases from each scale to the "
     "next", _decline),
    ("3b-consistent", "3b", "Reward rankings are broadly consistent with the Difference(θ) "
     "rankings of Fig. 3a", "of the 6 pairs of paper algorithms at Fig. 3a's scale, those "
     "resolved in both reward and Difference(θ) are concordant (higher reward, smaller "
     "Difference): agree with ≥ 5 concordant, disagree with ≥ 2 discordant", _consistent),
    ("4a-order", "4a", "β = 10 converges at ≈ step 80, β = 5 at ≈ 140, β = 1 at ≈ 260",
     "convergence steps 10 < 5 < 1 (s.e. of each difference by bootstrap over seeds)",
     _conv_order),
    ("4a-beta05", "4a", "β = 0.5 oscillates persistently and does not converge",
     "the β = 0.5 discrepancy curve's convergence step lies in the last 10 % of the steps "
     "(the window its plateau is averaged over) or is absent (s.e. by bootstrap)", _no_conv),
    ("4b-5-vs-10", "4b", "β = 5 ends with a higher b_R(θ̂) than β = 10",
     "plateau b_R(θ̂) of β = 5 above that of β = 10", _five_vs_ten),
)


def evaluate_claims(available: dict[str, list], specs: dict[str, Figure]) -> list[Claim]:
    """The claims table (:data:`RULES`) from the figures whose units are all available.

    Args:
        available: ``{figure name: [UnitData]}``.
        specs: the figure specs (for the scales and the order of the units).
    """
    claims: list[Claim] = []
    for cid, fig, paper, rule, fn in RULES:
        if fig not in available:
            claims.append(Claim(cid, fig, paper, "—", rule, "not run"))
            continue
        measured, signs = fn(available[fig], available, specs)
        verdict = ("not run" if signs is None else signs if isinstance(signs, str)
                   else combine(signs))
        claims.append(Claim(cid, fig, paper, measured, rule, verdict))
    return claims


def write_claims(out: str | Path, claims: list[Claim]) -> None:
    """``DIR/claims.md`` (a Markdown table) and ``DIR/claims.json``."""
    from ..outputs import json_bytes, write_outputs

    out = Path(out)
    lines = ["| # | Fig. | Paper's statement | Measured (mean ± s.e. over seeds) | Rule "
             "| Verdict |", "|---|---|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        lines.append(f"| {i} | {c.figure} | {c.paper} | {c.measured} | {c.rule} | {c.verdict} |")
    lines += ["", f"Verdict rule: {VERDICT_RULE}."]
    md = ("\n".join(lines) + "\n").encode()
    js = json_bytes([asdict(c) for c in claims])
    write_outputs(out, {"claims.md": lambda p: p.write_bytes(md),
                        "claims.json": lambda p: p.write_bytes(js)})


def figure_report(out: str | Path, name: str) -> str:
    """A Markdown report of one reproduced figure: per unit the final and plateau values
    of its metric and the cumulative reward (mean ± s.e.), then its rows of the claims
    table. Reads ``DIR/<name>/summary.json`` and ``DIR/claims.json``."""
    out = Path(out)
    manifest = json.loads((out / name / "manifest.json").read_text())
    summary = json.loads((out / name / "summary.json").read_text())
    metric = manifest["metric"]
    key = "belief_true" if metric == "cumulative_reward" else metric

    def cell(ms):
        return "—" if ms["mean"] is None else f"{ms['mean']:.3f} ± {ms['se']:.3f}"

    lines = [f"**Fig. {name}** {manifest['caption']} — {len(manifest['seeds'])} seeds"
             + (" (smoke sizes)" if manifest["smoke"] else ""), "",
             f"| algorithm | model | β | final {key} | plateau {key} | cumulative reward |",
             "|---|---|---|---|---|---|"]
    for u in summary:
        lines.append(f"| {_label(u['algo'])} | {u['model']} | {u['beta']:g} | "
                     f"{cell(u['final_' + key])} | {cell(u['plateau_' + key])} | "
                     f"{cell(u['cumulative_reward'])} |")
    claims_path = out / "claims.json"
    rows = [c for c in json.loads(claims_path.read_text()) if c["figure"] == name] \
        if claims_path.exists() else []
    if rows:
        lines += ["", "| paper | measured | verdict |", "|---|---|---|"]
        lines += [f"| {c['paper']} | {c['measured']} | {c['verdict']} |" for c in rows]
    return "\n".join(lines) + "\n"
