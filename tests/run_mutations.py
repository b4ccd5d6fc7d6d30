"""Apply each mutation of tests/MUTATIONS.md in turn, run the tests of its row, restore.

    python tests/run_mutations.py            # every row
    python tests/run_mutations.py --only Q3 K1

A row is *caught* when its tests fail (pytest exit code 1) with the change applied and
*survived* when they pass; anything else (an error collecting them, a time-out) is
reported as it is. The file is restored after each row, also on Ctrl-C. Run it on a clean
work tree: a row whose "from" text is not in its file exactly once is reported, not run.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "tests" / "MUTATIONS.md"
ROW = re.compile(r"^\| (\S+) \| `([^`]+)` \| `([^`]+)` \| `([^`]+)` \| (.+) \|$", re.M)


def mutations(text: str | None = None) -> list[tuple[str, str, str, str, list[str]]]:
    """``(id, file, from, to, [test node ids])`` per row of the table."""
    text = TABLE.read_text() if text is None else text
    return [(mid, path, old, new, re.findall(r"`(tests/[^`]+)`", tests))
            for mid, path, old, new, tests in ROW.findall(text)]


def run_one(path: str, old: str, new: str, tests: list[str], timeout: float) -> str:
    """Apply one change, run its tests, restore the file; the verdict."""
    file = ROOT / path
    original = file.read_text()
    if original.count(old) != 1:
        return f"not applied: the text occurs {original.count(old)} times in {path}"
    try:
        file.write_text(original.replace(old, new))
        try:
            proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x",
                                   "-p", "no:cacheprovider", *tests], cwd=ROOT,
                                  capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return f"timed out after {timeout:g} s"
    finally:
        file.write_text(original)
    if proc.returncode == 1:
        failed = [ln for ln in proc.stdout.splitlines() if ln.startswith("FAILED")]
        return "caught" + (f" ({failed[0][7:].split(' - ')[0]})" if failed else "")
    if proc.returncode == 0:
        return "SURVIVED"
    return f"pytest exit code {proc.returncode}: {proc.stdout.strip().splitlines()[-1:]}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", nargs="+", default=None, help="mutation ids to run")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per row")
    args = p.parse_args(argv)
    rows = mutations()
    if args.only:
        unknown = set(args.only) - {r[0] for r in rows}
        if unknown:
            p.error(f"no mutation {sorted(unknown)} in {TABLE}")
        rows = [r for r in rows if r[0] in args.only]
    bad = 0
    for mid, path, old, new, tests in rows:
        verdict = run_one(path, old, new, tests, args.timeout)
        bad += not verdict.startswith("caught")
        print(f"{mid:10s} {verdict}", flush=True)
    print(f"{len(rows) - bad} of {len(rows)} caught")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
