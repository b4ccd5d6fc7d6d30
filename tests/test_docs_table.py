"""docs/model.md §8 (equation → function → test) stays true: every function it names
exists and every test it names is defined in its file; plus the metric it points here."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _rows():
    text = (ROOT / "docs" / "model.md").read_text()
    head = "## 8. Equations in the code"
    if head not in text:  # reported by test_the_table_is_there
        return []
    section = text.split(head, 1)[1]
    rows = re.findall(r"^\| [^|]+ \| .+? \| `([\w.]+)` \| `(tests/[\w/]+\.py)::(\w+)` \|$",
                      section, flags=re.M)
    return rows


def test_the_table_is_there():
    assert "## 8. Equations in the code" in (ROOT / "docs" / "model.md").read_text()
    rows = _rows()
    assert len(rows) >= 15
    eqs = " ".join((ROOT / "docs" / "model.md").read_text().split("## 8.")[1].splitlines())
    for eq in ("| 1 |", "| 3, 7 |", "| 4 |", "| 6 |", "| 8–15 |", "| 17, 18 |"):
        assert eq in eqs, eq


def _resolve(dotted: str):
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for name in parts[i:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


@pytest.mark.parametrize("function, path, test", _rows())
def test_row_names_an_existing_function_and_test(function, path, test):
    assert callable(_resolve(function)), function
    tree = ast.parse((ROOT / path).read_text())
    names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert test in names, f"{path} defines no {test}"


def test_difference_theta_by_hand():
    from pfhdp_torch.metrics import difference_theta

    phi = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]], dtype=torch.float64)
    b = torch.tensor([[[0.5, 0.25, 0.25]], [[0.0, 1.0, 0.0]]], dtype=torch.float64)
    theta = torch.tensor([0, 2])
    # episode 0, θ̂ = 0: 0.5·0 + 0.25·1 + 0.25·5; episode 1, θ̂ = 2: 1·‖(0, −2)‖² = 4
    want = torch.tensor([[0.25 + 1.25], [4.0]], dtype=torch.float64)
    torch.testing.assert_close(difference_theta(b, theta, phi), want, rtol=0, atol=1e-15)


# ------------------------------------------------ tests/MUTATIONS.md stays true
def _mutation_rows():
    import sys

    sys.path.insert(0, str(ROOT / "tests"))
    from run_mutations import mutations

    return mutations()


def test_the_mutation_table_is_there():
    ids = [r[0] for r in _mutation_rows()]
    assert len(ids) >= 20 and len(set(ids)) == len(ids)


@pytest.mark.parametrize("mid, path, old, new, tests", _mutation_rows(),
                         ids=[r[0] for r in _mutation_rows()])
def test_mutation_row_names_code_that_is_there_and_defined_tests(mid, path, old, new, tests):
    text = (ROOT / path).read_text()
    assert text.count(old) == 1, f"{mid}: {old!r} occurs {text.count(old)} times in {path}"
    assert new != old and tests, mid
    for node in tests:
        file, _, name = node.partition("::")
        tree = ast.parse((ROOT / file).read_text())
        names = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
        assert name in names, f"{mid}: {file} defines no {name}"
