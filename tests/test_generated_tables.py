"""Tables of README.md and docs/*.md between ``<!-- generated:NAME -->`` markers are what
``python -m pfhdp_torch.experiments.tables`` renders from their stored results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pfhdp_torch.experiments.tables import TABLES, find_blocks, main, regenerate, render

ROOT = Path(__file__).resolve().parents[1]


def test_every_generated_block_equals_its_stored_result():
    docs = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    names = [name for d in docs for name, _ in find_blocks(d.read_text(encoding="utf-8"))]
    assert set(names) == set(TABLES), names  # every table is shown somewhere
    assert regenerate(ROOT, check=True) == []


def _root(tmp_path, verdict="agree"):
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "claims.json").write_text(json.dumps([
        {"id": "x", "figure": "2a", "paper": "P", "measured": "m", "rule": "r",
         "verdict": verdict}]))
    doc = tmp_path / "docs" / "claims.md"
    doc.write_text("intro\n<!-- generated:claims -->\nstale\n<!-- /generated -->\nend\n")
    return doc


def test_regenerate_rewrites_stale_blocks_and_check_reports_them(tmp_path, capsys):
    doc = _root(tmp_path)
    assert main(["--root", str(tmp_path), "--check"]) == 1
    assert "differs: docs/claims.md: claims" in capsys.readouterr().out
    assert "stale" in doc.read_text()  # --check writes nothing
    assert main(["--root", str(tmp_path)]) == 0
    text = doc.read_text()
    assert text.startswith("intro\n<!-- generated:claims -->\n| # | Fig.") and text.endswith(
        "<!-- /generated -->\nend\n")
    assert "| 1 | 2a | P | m | r | agree |" in text
    assert regenerate(tmp_path, check=True) == []
    # a changed stored result makes the block stale again
    (tmp_path / "docs" / "results" / "claims.json").write_text(json.dumps([
        {"id": "x", "figure": "2a", "paper": "P", "measured": "m", "rule": "r",
         "verdict": "inconclusive"}]))
    assert regenerate(tmp_path, check=True) == ["docs/claims.md: claims"]


def test_unknown_or_missing_tables_are_named(tmp_path):
    with pytest.raises(ValueError, match="unknown generated table 'nope'"):
        render("nope", tmp_path)
    with pytest.raises(FileNotFoundError, match="'claims': its stored result "
                                                "docs/results/claims.json is missing"):
        render("claims", tmp_path)
