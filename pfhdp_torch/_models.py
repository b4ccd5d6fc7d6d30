"""The shipped model files and their one-line descriptions (standard library only, so that
``pfhdp models`` answers without importing torch)."""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["list_models", "model_description", "models_dir"]


def models_dir() -> Path:
    """The folder of the shipped model files.

    An installed wheel carries them inside the package (``pfhdp_torch/models/``); a
    checkout (and an editable install of it) keeps them in the repository's top-level
    ``models/`` beside the package. Either way they are found by name from any working
    directory."""
    here = Path(__file__).resolve().parent
    inside = here / "models"
    return inside if inside.is_dir() else here.parent / "models"


def model_description(path: str | Path) -> str:
    """A model file's one-line description: its first comment line (``# …``) before any
    TOML key, without the ``#``; ``""`` when it has none."""
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            text = line.strip()
            if not text:
                continue
            if not text.startswith("#"):
                break
            return text.lstrip("#").strip()
    return ""


def list_models() -> list[tuple[str, Path, str]]:
    """``(name, path, description)`` of every model a name finds: the shipped ones, and
    the files of ``./models`` (which take the place of a shipped model of the same name,
    see :func:`~pfhdp_torch.config.resolve_model_path`), in natural order of their names
    (``chefworld-4x3`` before ``chefworld-10x6``)."""
    found = {q.stem: q for q in sorted(models_dir().glob("*.toml"))}
    local = Path.cwd() / "models"
    if local.is_dir():
        found.update({q.stem: q for q in sorted(local.glob("*.toml")) if q.is_file()})
    return [(name, found[name], model_description(found[name]))
            for name in sorted(found, key=_natural)]


def _natural(name: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name)]
