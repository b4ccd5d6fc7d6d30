"""docs/datasets.md runs as written: its Python blocks in order in one namespace and its
``$ pfhdp …`` lines through the CLI, in an empty folder; then a few checks of what the
example claims (the conversion's traces, the per-person recovery, the comparison)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _docpage import blocks, run_page


def test_datasets_page_runs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    kinds = [k for k, _ in blocks("datasets.md")]
    assert kinds.count("python") >= 6 and "console" in kinds
    ns = run_page("datasets.md", extra_args=lambda line: ["--no-progress"] * (
        line.startswith("$ pfhdp fit-beta")))
    out = capsys.readouterr().out
    # the conversion: one trace per (participant, maze, episode), every move kept
    n_rows = len(Path("moves.csv").read_text().splitlines()) - 1
    assert ns["data"].traces.num_moves == n_rows
    assert len(ns["data"].traces) == len(ns["by_trace"])
    assert set(ns["data"].traces.games) == set(ns["names"])
    # per-person recovery: the 90% intervals cover most true β (6 people)
    covered = sum(est["lo"] <= ns["true_beta"][w] <= est["hi"]
                  for w, est in ns["res"].person_beta.items())
    assert covered >= 4, ns["res"].person_beta
    # the comparison ran on the same traces, and wrote its plot
    assert f"PSIS-LOO over {len(ns['data'].traces)} traces" in out
    assert Path("compare.png").stat().st_size > 0
    fit = json.loads(Path("fit-shared/fit.json").read_text())
    assert fit["diagnostics"]["likelihood"] == "exact" and len(fit["settings"]["models"]) == 3


def _set(rows, i, col, value):
    cells = rows[i].split(",")
    cells[col] = value
    rows[i] = ",".join(cells)


@pytest.mark.parametrize("bad, where", [
    (lambda rows: _set(rows, 3, 2, "99"), ":4: state: state = 99 is not a state"),
    (lambda rows: _set(rows, 3, 4, "7"), ":4: action_h: action_h = 7 is not an action"),
    (lambda rows: _set(rows, 1, 5, "maze-9"), ":2: model: cannot load model 'maze-9'"),
])
def test_datasets_page_bad_conversion_is_reported(tmp_path, monkeypatch, bad, where):
    """A broken converted file is reported by file, line and field (nothing loaded)."""
    from pfhdp_torch import TraceFileError
    from pfhdp_torch.inference import load_dataset

    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    for kind, body in blocks("datasets.md")[:5]:
        if kind == "python":
            exec(compile(body, "datasets.md:python", "exec"), ns)  # noqa: S102
    rows = Path("traces.csv").read_text().splitlines()
    bad(rows)
    Path("traces.csv").write_text("\n".join(rows) + "\n")
    with pytest.raises(TraceFileError, match=re.escape("traces.csv" + where)):
        load_dataset(["traces.csv"], models_dir="models")
