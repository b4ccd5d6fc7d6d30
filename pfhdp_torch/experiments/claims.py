"""The paper's claims of §6 (docs/model.md §6) checked against what the runs measured.

Every claim states the paper's sentence, the numbers this code measured (mean ± standard
error over seeds) and a verdict by a rule fixed in advance, written in the row. Curves are
summarised by their *plateau*: per seed the mean over the last 10 % of steps, then mean ±
s.e. over seeds; cumulative reward is the total after T steps.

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
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from ..metrics import convergence_step, mean_se
from .figures import ALGO_LABELS, PAPER_ALGOS, SCALE_LABELS, Figure

__all__ = ["RULES", "Claim", "evaluate_claims", "figure_report", "write_claims"]


@dataclass
class Claim:
    """One row of the claims table."""

    id: str
    figure: str
    paper: str
    measured: str
    rule: str
    verdict: str  # "agree", "disagree" or "not run"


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


def _verdict(ok: bool) -> str:
    return "agree" if ok else "disagree"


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
# returns (what was measured, verdict: True agree / False disagree / None not run).

def _reward_table(data):
    models = list(dict.fromkeys(d.unit.model for d in data))
    return models, {(m, a): _ms(_by(data, model=m, algo=a)["cumulative_reward"][:, -1])
                    for m in models for a in PAPER_ALGOS}


def _order_2a(data, available, specs):
    v = {a: _ms(_plateau(_by(data, algo=a)["belief_true"])) for a in PAPER_ALGOS}
    ok = (v["pfhdp"][0] >= v["ecirl-r"][0] > v["odec-airl"][0] > v["ecirl"][0])
    return "plateau b_R(θ̂): " + "; ".join(f"{_label(a)} {_fmt(v[a])}" for a in PAPER_ALGOS), ok


def _ecirl_lowest(data, available, specs):
    models, r = _reward_table(data)
    ok = all(r[(m, "ecirl")][0] < min(r[(m, a)][0] for a in PAPER_ALGOS if a != "ecirl")
             for m in models)
    text = "; ".join(f"{SCALE_LABELS.get(m, m)}: ECIRL {_fmt(r[(m, 'ecirl')], 2)} vs best "
                     f"other {max(r[(m, a)][0] for a in PAPER_ALGOS if a != 'ecirl'):.2f}"
                     for m in models)
    return text, ok


def _pfhdp_large(data, available, specs):
    models, r = _reward_table(data)
    large = [m for m in models if m in ("chefworld-8x5", "chefworld-10x6")]
    if not large:
        return "the large scales were not run (smoke sizes)", None
    ok = all(r[(m, "pfhdp")][0] > max(r[(m, a)][0] for a in PAPER_ALGOS if a != "pfhdp")
             for m in large)
    text = "; ".join(
        f"{SCALE_LABELS[m]}: " + ", ".join(f"{_label(a)} {_fmt(r[(m, a)], 2)}"
                                           for a in PAPER_ALGOS) for m in large)
    return text, ok


def _order_3a(data, available, specs):
    v = {a: _ms(_plateau(_by(data, algo=a)["difference"])) for a in PAPER_ALGOS}
    others = [v[a][0] for a in PAPER_ALGOS]
    ok = v["pfhdp"][0] == min(others) and v["ecirl"][0] == max(others)
    return ("plateau Difference(θ): " + "; ".join(f"{_label(a)} {_fmt(v[a])}"
                                                  for a in PAPER_ALGOS)), ok


def _decline(data, available, specs):
    models, r = _reward_table(data)
    ok = all(all(r[(models[i], a)][0] > r[(models[i + 1], a)][0]
                 for i in range(len(models) - 1)) for a in PAPER_ALGOS)
    text = "; ".join(f"{_label(a)}: " + " → ".join(f"{r[(m, a)][0]:.1f}" for m in models)
                     for a in PAPER_ALGOS)
    return text + f" (scales {' → '.join(SCALE_LABELS.get(m, m) for m in models)})", ok


def _consistent(data, available, specs):
    if "3a" not in available:
        return "needs Fig. 3a", None
    model = specs["3a"].units[0].model
    _, r = _reward_table(data)
    rew = [r[(model, a)][0] for a in PAPER_ALGOS]
    diff = [_ms(_plateau(_by(available["3a"], algo=a)["difference"]))[0] for a in PAPER_ALGOS]
    rho = _spearman(rew, [-x for x in diff])
    rank_r = sorted(PAPER_ALGOS, key=lambda a: -rew[PAPER_ALGOS.index(a)])
    rank_d = sorted(PAPER_ALGOS, key=lambda a: diff[PAPER_ALGOS.index(a)])
    return (f"at {SCALE_LABELS.get(model, model)}: reward order "
            f"{' > '.join(map(_label, rank_r))}; Difference order (best first) "
            f"{' > '.join(map(_label, rank_d))}; Spearman ρ = {rho:.2f}"), rho >= 0.8


def _conv(data, metric, beta):
    return convergence_step(_by(data, beta=beta)[metric].mean(0))


def _conv_order(data, available, specs):
    c = {b: _conv(data, "discrepancy", b) for b in (1.0, 5.0, 10.0)}
    ok = all(v is not None for v in c.values()) and c[10.0] < c[5.0] < c[1.0]
    return ("convergence step of ‖b_H(b_R) − b_R‖₂: " + "; ".join(
        f"β = {b:g}: {c[b] if c[b] is not None else 'none'}" for b in (10.0, 5.0, 1.0))
        + " (paper ≈ 80, 140, 260)"), ok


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
    return text, c_d is None or c_d >= window


def _five_vs_ten(data, available, specs):
    v = {b: _ms(_plateau(_by(data, beta=b)["belief_true"])) for b in (5.0, 10.0)}
    return (f"plateau b_R(θ̂): β = 5 {_fmt(v[5.0])}, β = 10 {_fmt(v[10.0])}",
            v[5.0][0] > v[10.0][0])


#: (id, figure, the paper's statement, the rule, its function), in table order
RULES = (
    ("2a-order", "2a", "PFHDP ≥ ECIRL-R > oDec-AIRL > ECIRL on b(θ̂) (ChefWorld)",
     "the order holds for the plateau means", _order_2a),
    ("2b-ecirl-lowest", "2b", "ECIRL yields lower cumulative rewards (every scale)",
     "ECIRL has the lowest mean of the four paper algorithms at every scale", _ecirl_lowest),
    ("2b-pfhdp-large", "2b", "PFHDP achieves the highest mean cumulative reward at "
     "N = 8, M = 5 and N = 10, M = 6", "PFHDP's mean is the highest of the four at both",
     _pfhdp_large),
    ("3a-order", "3a", "ECIRL aligns worst (largest Difference(θ)); oDec-AIRL, ECIRL-R and "
     "PFHDP do better, PFHDP best (GridWorld)",
     "PFHDP has the smallest and ECIRL the largest plateau mean", _order_3a),
    ("3b-decline", "3b", "All algorithms' mean cumulative reward declines slightly as the "
     "scale increases", "every paper algorithm's mean decreases from each scale to the "
     "next", _decline),
    ("3b-consistent", "3b", "Reward rankings are broadly consistent with the Difference(θ) "
     "rankings of Fig. 3a", "Spearman ρ(reward, −Difference) ≥ 0.8 over the four paper "
     "algorithms at Fig. 3a's scale", _consistent),
    ("4a-order", "4a", "β = 10 converges at ≈ step 80, β = 5 at ≈ 140, β = 1 at ≈ 260",
     "the order 10 < 5 < 1 holds for the convergence steps", _conv_order),
    ("4a-beta05", "4a", "β = 0.5 oscillates persistently and does not converge",
     "the β = 0.5 discrepancy curve has no convergence step before the last 10 % of the "
     "steps (the window its plateau is averaged over)", _no_conv),
    ("4b-5-vs-10", "4b", "β = 5 ends with a higher b_R(θ̂) than β = 10",
     "plateau mean of β = 5 above that of β = 10", _five_vs_ten),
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
        measured, ok = fn(available[fig], available, specs)
        claims.append(Claim(cid, fig, paper, measured, rule,
                            "not run" if ok is None else _verdict(ok)))
    return claims


def write_claims(out: str | Path, claims: list[Claim]) -> None:
    """``DIR/claims.md`` (a Markdown table) and ``DIR/claims.json``."""
    from ..outputs import json_bytes, write_outputs

    out = Path(out)
    lines = ["| # | Fig. | Paper's statement | Measured (mean ± s.e. over seeds) | Rule "
             "| Verdict |", "|---|---|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        lines.append(f"| {i} | {c.figure} | {c.paper} | {c.measured} | {c.rule} | {c.verdict} |")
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
