"""docs/teaching.md runs as written: its Python blocks in order in one namespace and its
``$ pfhdp …`` lines through the CLI, in an empty folder; then checks of what the page
claims (the guesses replayed, the weighted model's gain where the demonstrators teach)."""

from __future__ import annotations

import json
from pathlib import Path

from _docpage import blocks, run_page


def test_teaching_page_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    kinds = [k for k, _ in blocks("teaching.md")]
    assert kinds.count("python") >= 3 and kinds.count("console") >= 2
    run_page("teaching.md")
    out = capsys.readouterr().out
    assert "record no robot actions: a_R replayed" in out
    assert '"action_r"' not in Path("demos.jsonl").read_text()
    fit = json.loads(Path("weighted/fit.json").read_text())
    assert set(fit["params"]) == {"beta", "reward.observer.cost"}
    groups = json.loads(Path("compare.json").read_text())["pairs"][0]["groups"]
    assert set(groups) == {"literal", "pedagogical"}
    assert groups["pedagogical"]["elpd_diff"] > groups["literal"]["elpd_diff"]
