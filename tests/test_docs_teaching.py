"""docs/teaching.md runs as written: its Python blocks in order in one namespace and its
``$ pfhdp …`` lines through the CLI, in an empty folder; then checks of what the page
claims (the guesses replayed, the weighted model's gain where the demonstrators teach)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

from pfhdp_torch.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "teaching.md"


def _blocks():
    text = DOC.read_text()
    return [(m.group(1), m.group(2)) for m in
            re.finditer(r"```(python|console)\n(.*?)```", text, flags=re.S)]


def test_teaching_page_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    blocks = _blocks()
    assert sum(k == "python" for k, _ in blocks) >= 3
    assert sum(k == "console" for k, _ in blocks) >= 2
    for kind, body in blocks:
        if kind == "python":
            exec(compile(body, f"{DOC.name}:python", "exec"), ns)  # noqa: S102
            continue
        for line in body.splitlines():
            if line.startswith("$ pfhdp "):
                assert main(shlex.split(line[len("$ pfhdp "):])) == 0, line
    out = capsys.readouterr().out
    assert "record no robot actions: a_R replayed" in out
    assert '"action_r"' not in Path("demos.jsonl").read_text()
    fit = json.loads(Path("weighted/fit.json").read_text())
    assert set(fit["params"]) == {"beta", "reward.observer.cost"}
    groups = json.loads(Path("compare.json").read_text())["pairs"][0]["groups"]
    assert set(groups) == {"literal", "pedagogical"}
    assert groups["pedagogical"]["elpd_diff"] > groups["literal"]["elpd_diff"]
