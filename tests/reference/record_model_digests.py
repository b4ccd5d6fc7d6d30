"""Record a digest of every shipped model's game tensors into ``model_digests.json``.

The digests pin what the shipped model files (and two mazes) mean: the reward tensor and the transition
(successor table and probabilities), as float64 sums and SHA-256 hashes of the bytes of
the game built at torch's default dtype. The file was written by the code *before* the
reward became a sum of named features; ``tests/test_reward_features.py`` checks the
current code against it. Rerun only when a model's meaning is meant to change::

    .venv/bin/python tests/reference/record_model_digests.py
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch

OUT = Path(__file__).with_name("model_digests.json")
FIELDS = ("reward", "next_state", "next_prob", "terminal", "initial", "prior")


def tensor_digest(x: torch.Tensor) -> dict:
    """``{"shape", "dtype", "sum", "sha256"}`` of a tensor (sum in float64)."""
    x = x.detach().cpu().contiguous()
    return {
        "shape": list(x.shape),
        "dtype": str(x.dtype),
        "sum": float(x.to(torch.float64).sum()),
        "sha256": hashlib.sha256(x.numpy().tobytes()).hexdigest(),
    }


def game_digest(game) -> dict:
    return {k: tensor_digest(getattr(game, k)) for k in FIELDS}


#: mazes whose reward and transition the same digests pin (``make_maze`` keyword arguments)
MAZES = {
    "maze:docs": dict(layout=["#######", "#S..#G#", "#.#.#.#", "#.#...#", "#######"],
                      step_cost=1.0),
    "maze:slip": dict(layout=["#####", "#S..#", "#.#G#", "#...#", "#####"], step_cost=0.5,
                      goal_reward=3.0, slip=0.2, allow_stay=True, gamma=0.95),
}


def maze_games() -> dict:
    from pfhdp_torch.envs import make_maze

    return {name: make_maze(**kw) for name, kw in MAZES.items()}


def shipped_digests() -> dict:
    from pfhdp_torch.config import list_models, load_model, models_dir

    out = {}
    for name, path, _ in list_models():
        if path.parent.resolve() != models_dir().resolve():
            continue
        out[name] = game_digest(load_model(path).build_game())
    out.update({name: game_digest(g) for name, g in maze_games().items()})
    return out


if __name__ == "__main__":
    OUT.write_text(json.dumps(shipped_digests(), indent=1, sort_keys=True) + "\n")
    print(f"wrote {OUT}")
