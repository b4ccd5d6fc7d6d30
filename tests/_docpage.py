"""Running a docs page as written, for the tests: its ```python blocks in order in one
namespace and its ``$ pfhdp …`` lines through the CLI, in the current folder."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from pfhdp_torch.cli import main

DOCS = Path(__file__).resolve().parents[1] / "docs"


def blocks(page: str) -> list[tuple[str, str]]:
    """``[(kind, body)]`` of the page's ``python`` and ``console`` code blocks, in order."""
    text = (DOCS / page).read_text()
    return [(m.group(1), m.group(2)) for m in
            re.finditer(r"```(python|console)\n(.*?)```", text, flags=re.S)]


def run_page(page: str, *, extra_args=lambda line: []) -> dict:
    """Run every block of ``docs/<page>``; each ``$ pfhdp`` line must exit 0
    (``extra_args(line)``: flags appended to it). Returns the Python namespace."""
    ns: dict = {}
    for kind, body in blocks(page):
        if kind == "python":
            exec(compile(body, f"{page}:python", "exec"), ns)  # noqa: S102
            continue
        for line in body.splitlines():
            if line.startswith("$ pfhdp "):
                argv = shlex.split(line[len("$ pfhdp "):]) + list(extra_args(line))
                assert main(argv) == 0, line
    return ns
