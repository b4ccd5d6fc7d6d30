"""The paper's experiments (Figs. 2–4) as data: which runs make which figure.

A *unit* is one configuration — (model file, algorithm, β, steps, initial beliefs) — run
for all seeds at once as one batch; it is the grain of resumption (one finished unit =
one file). A *figure* is a list of units and how to draw them. Figures share units: Fig. 2a
is the 4 × 3 slice of Fig. 2b, Fig. 3a the 5 × 5 slice of Fig. 3b, and Figs. 4a/4b are
two views of the same four β runs, so each is computed once.

Protocol (paper, "Hyperparameters" and "Ablation Studies"; docs/model.md §6): γ = 0.9, T = 200,
N_b = 100, β = 1 (the shipped model files ``models/*.toml``); the ablation runs PFHDP on
ChefWorld with β ∈ {0.5, 1, 5, 10} (β_R = β), 500 steps, the robot's belief uniform and
the human's initial estimate b_H⁽⁰⁾ random on the simplex.

Readings fixed here where the paper is silent:

- Figs. 2a and 4 use ChefWorld 4 × 3 and Fig. 3a GridWorld 5 × 5 with 3 features (the
  paper does not say which scale; we take the smallest of each);
- b_H⁽⁰⁾ ~ Dirichlet(1, …, 1) (uniform on the simplex), drawn per seed from a generator
  of its own (:func:`random_initial_guess`), and the tracker's particle prior is
  Dirichlet(c · b_H⁽⁰⁾ + 10⁻³) with c = 200 (``prior_concentration``; the same
  concentration as the jitter κ), so the human starts out believing her guess;
- the four paper algorithms (PFHDP, ECIRL-R, oDec-AIRL, ECIRL) are joined by the two
  ablations of docs/model.md §4, ``oracle`` and ``pfhdp-d0``, drawn dashed.

``--smoke`` keeps every figure and algorithm but cuts seeds (2), steps (12; ablation 24)
and the scales (the two smallest of each environment), to check the pipeline fast.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import torch

__all__ = [
    "ABLATION_BETAS",
    "ALGO_LABELS",
    "CHEF_MODELS",
    "EXTRA_ALGOS",
    "FIGURE_NAMES",
    "Figure",
    "GRID_MODELS",
    "PAPER_ALGOS",
    "Unit",
    "figures",
    "random_initial_guess",
]

CHEF_MODELS = ("chefworld-4x3", "chefworld-6x4", "chefworld-8x5", "chefworld-10x6")
GRID_MODELS = ("gridworld-5x5-f3", "gridworld-7x7-f4", "gridworld-9x9-f5")
PAPER_ALGOS = ("pfhdp", "ecirl-r", "odec-airl", "ecirl")
EXTRA_ALGOS = ("oracle", "pfhdp-d0")
ABLATION_BETAS = (0.5, 1.0, 5.0, 10.0)
ABLATION_MODEL = "chefworld-4x3"
ABLATION_PRIOR_CONCENTRATION = 200.0
FIGURE_NAMES = ("2a", "2b", "3a", "3b", "4a", "4b")
#: longest unit key (file names stay well below the usual 255-byte limit)
KEY_MAX = 160

ALGO_LABELS = {
    "pfhdp": "PFHDP",
    "ecirl-r": "ECIRL-R",
    "odec-airl": "oDec-AIRL",
    "ecirl": "ECIRL",
    "oracle": "Oracle (H sees $b_R$)",
    "pfhdp-d0": "PFHDP depth 0",
}

#: x-axis labels of the scale panels, in the paper's notation
SCALE_LABELS = {
    "chefworld-4x3": "N=4, M=3", "chefworld-6x4": "N=6, M=4",
    "chefworld-8x5": "N=8, M=5", "chefworld-10x6": "N=10, M=6",
    "gridworld-5x5-f3": "5×5, F=3", "gridworld-7x7-f4": "7×7, F=4",
    "gridworld-9x9-f5": "9×9, F=5",
}


@dataclass(frozen=True)
class Unit:
    """One configuration, run for every seed as one batch.

    Attributes:
        model: a model file name in ``models/``.
        algo: a name in :data:`pfhdp_torch.simulate.ALGOS`.
        steps: T.
        beta: the human's β (and β_R); ``None`` keeps the model file's.
        init: ``"prior"`` (b_R⁽⁰⁾ = prior, flat particle prior) or ``"random-guess"``
            (b_H⁽⁰⁾ random on the simplex, particle prior around it).
        overrides: model-file keys set on top of the file, ``(("human.depth", 2), …)``
            (``pfhdp sweep``; docs/sweeps.md).
    """

    model: str
    algo: str
    steps: int
    beta: float | None = None
    init: str = "prior"
    overrides: tuple[tuple[str, bool | int | float | str], ...] = ()

    @property
    def key(self) -> str:
        """A readable file-name stem (at most :data:`KEY_MAX` characters; the unit file's
        hash tells units apart whose overrides do not fit)."""
        beta = "file" if self.beta is None else f"{self.beta:g}"
        model = Path(self.model).stem if self.model.endswith(".toml") else self.model
        key = f"{model}__{self.algo}__beta-{beta}__T{self.steps}__{self.init}"
        extra = "".join(f"__{k}={v:g}" if isinstance(v, float) else f"__{k}={v}"
                        for k, v in self.overrides)
        extra = re.sub(r"[^A-Za-z0-9._=+-]", "_", extra)
        return key + (extra if len(key) + len(extra) <= KEY_MAX else "__overrides")


@dataclass(frozen=True)
class Figure:
    """A figure of the paper and the units it is drawn from.

    Attributes:
        name: ``"2a"`` … ``"4b"``.
        caption: the paper's sub-figure caption.
        kind: ``"curve"`` (metric over steps) or ``"bars"`` (cumulative reward per scale).
        metric: a column of the metrics CSV.
        ylabel: the y-axis label.
        units: the runs, in drawing order.
        series: ``"algo"`` or ``"beta"``: what one line / bar colour stands for.
    """

    name: str
    caption: str
    kind: str
    metric: str
    ylabel: str
    units: tuple[Unit, ...]
    series: str = "algo"
    notes: tuple[str, ...] = field(default=())


def random_initial_guess(seed: int, num_thetas: int, dtype=torch.float32) -> torch.Tensor:
    """b_H⁽⁰⁾ ~ Dirichlet(1, …, 1) for one seed, ``[theta]``.

    Drawn from a generator of its own, seeded by a hash of the episode seed, so it is the
    same whenever that seed runs and takes no draw from the episode's own stream.
    """
    digest = hashlib.sha256(f"pfhdp-initial-guess:{int(seed)}".encode()).digest()
    g = torch.Generator().manual_seed(int.from_bytes(digest[:8], "little"))
    alpha = torch.ones(num_thetas, dtype=torch.float64)
    return torch._sample_dirichlet(alpha, generator=g).to(dtype)


def figures(*, smoke: bool = False) -> dict[str, Figure]:
    """The six panels of Figs. 2–4 (module docstring), full or ``smoke`` size."""
    steps = 12 if smoke else 200
    ab_steps = 24 if smoke else 500
    chef = CHEF_MODELS[:2] if smoke else CHEF_MODELS
    grid = GRID_MODELS[:2] if smoke else GRID_MODELS
    algos = PAPER_ALGOS + EXTRA_ALGOS

    def grid_of(models):
        return tuple(Unit(m, a, steps) for m in models for a in algos)

    ablation = tuple(Unit(ABLATION_MODEL, "pfhdp", ab_steps, beta=b, init="random-guess")
                     for b in ABLATION_BETAS)
    return {
        "2a": Figure("2a", "(a) Evolution of belief in true value preference over interactions",
                     "curve", "belief_true", r"$b_R(\hat\theta)$", grid_of(chef[:1]),
                     notes=(f"ChefWorld {SCALE_LABELS[chef[0]]} (the paper does not name the "
                            "scale)",)),
        "2b": Figure("2b", "(b) Experimental results of cumulative rewards across different "
                     "environment scales", "bars", "cumulative_reward",
                     "mean cumulative reward", grid_of(chef)),
        "3a": Figure("3a", "(a) Difference between estimated and true values over interaction "
                     "steps", "curve", "difference", r"Difference($\theta$)", grid_of(grid[:1]),
                     notes=(f"GridWorld {SCALE_LABELS[grid[0]]} (the paper does not name the "
                            "scale)",)),
        "3b": Figure("3b", "(b) Cumulative rewards across varying environment scales", "bars",
                     "cumulative_reward", "mean cumulative reward", grid_of(grid)),
        "4a": Figure("4a", "(a) Belief alignment performance under varied rationality "
                     "coefficients", "curve", "discrepancy", r"$\|b_H(b_R) - b_R\|_2$", ablation,
                     series="beta"),
        "4b": Figure("4b", "(b) True value belief over interaction steps under different "
                     "rationality coefficients", "curve", "belief_true", r"$b_R(\hat\theta)$",
                     ablation, series="beta"),
    }
