"""The command's start-up and packaging: Ctrl-C while the imports run prints one line and
exits 130; ``python -m pfhdp_torch`` is ``pfhdp``; ``pfhdp models`` lists the shipped
models by name with a description, from any folder; the wheel's package list covers every
subpackage and the shipped models."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import tomllib

from pfhdp_torch._models import list_models, model_description, models_dir
from pfhdp_torch.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.stem for p in (ROOT / "models").glob("*.toml"))


def _interpreter_start_up() -> float:
    """Seconds this interpreter takes to reach its first line of user code (site and the
    virtual environment included): a SIGINT before that lands in Python's own start-up."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    return time.perf_counter() - t0


def _loaded_libtorch(pid: int) -> bool:
    try:
        return "libtorch" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


#: the command, with a finder that holds the first import of numpy (inside torch's import,
#: which swallows an error raised there and runs on half-imported) until the test's SIGINT
_HELD_NUMPY = """
import importlib.abc, pathlib, runpy, sys, time
class Hold(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "numpy":
            sys.meta_path.remove(self)
            pathlib.Path(sys.argv.pop(1)).write_text("importing numpy")
            time.sleep(60)
        return None
sys.meta_path.insert(0, Hold())
runpy.run_module("pfhdp_torch", run_name="__main__", alter_sys=True)
"""


def _interrupt(tmp_path: Path, launcher: list[str], ready, sig=signal.SIGINT) -> tuple:
    """Start ``launcher simulate …``, send SIGINT once ``ready(proc)`` holds; return the
    exit code, stderr, stdout and whether ``--out`` was left empty."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [*launcher, "simulate", "chefworld-4x3", "--steps", "5", "--seeds", "1",
         "--out", str(out), "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 120
        while not ready(proc) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        assert proc.poll() is None, ("finished before the signal", proc.communicate())
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stderr, stdout, not out.exists() or list(out.iterdir()) == []


_INTERRUPTED = (130, "pfhdp: interrupted\n", "", True)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_ctrl_c_inside_a_library_import_still_prints_one_line_and_exits_130(tmp_path):
    marker = tmp_path / "marker"
    got = _interrupt(tmp_path, [sys.executable, "-c", _HELD_NUMPY, str(marker)],
                     lambda proc: marker.exists())
    assert got == _INTERRUPTED


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_sigterm_inside_a_library_import_prints_one_line_and_exits_143(tmp_path):
    marker = tmp_path / "marker"
    got = _interrupt(tmp_path, [sys.executable, "-c", _HELD_NUMPY, str(marker)],
                     lambda proc: marker.exists(), sig=signal.SIGTERM)
    assert got == (143, "pfhdp: terminated\n", "", True)


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
@pytest.mark.parametrize("when", ["0.2 s", "inside import torch"])
def test_ctrl_c_during_start_up_prints_one_line_and_exits_130(tmp_path, when):
    if when == "0.2 s":
        # 0.2 s after the start, or just after the interpreter's own start-up where a
        # loaded machine makes that longer (no pfhdp code runs before it)
        delay = max(0.2, 1.5 * _interpreter_start_up())
        t0 = time.monotonic()
        ready = lambda proc: time.monotonic() - t0 >= delay  # noqa: E731
    else:
        if not Path("/proc/self/maps").exists():
            pytest.skip("needs /proc to see the import")
        ready = lambda proc: _loaded_libtorch(proc.pid)  # noqa: E731
    assert _interrupt(tmp_path, [sys.executable, "-m", "pfhdp_torch"], ready) == _INTERRUPTED


def test_python_dash_m_is_the_pfhdp_command(tmp_path):
    res = subprocess.run([sys.executable, "-m", "pfhdp_torch", "models"], capture_output=True,
                         text=True, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout == _models_output(tmp_path)
    bad = subprocess.run([sys.executable, "-m", "pfhdp_torch", "simulate", "no-such-model",
                          "--out", str(tmp_path / "o")], capture_output=True, text=True,
                         cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.startswith("pfhdp: error: no model named")


def _models_output(cwd: Path) -> str:
    old = os.getcwd()
    os.chdir(cwd)
    try:
        rows = list_models()
    finally:
        os.chdir(old)
    width = max(len(n) for n, _, _ in rows)
    return "".join(f"{n:<{width}}  {d}\n" for n, _, d in rows)


def test_pfhdp_models_lists_every_shipped_model_with_its_description(tmp_path, monkeypatch,
                                                                     capsys):
    monkeypatch.chdir(tmp_path)  # any folder: the shipped files are found by name
    assert main(["models"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [ln.split()[0] for ln in lines]
    assert sorted(names) == SHIPPED
    assert names.index("chefworld-4x3") < names.index("chefworld-10x6")  # natural order
    for ln in lines:
        name, description = ln.split(None, 1)
        first = (models_dir() / f"{name}.toml").read_text().splitlines()[0]
        assert first == f"# {description}"  # the file's first comment line
    assert "ChefWorld, 4 recipes × 3 ingredients" in lines[names.index("chefworld-4x3")]


def test_pfhdp_models_shows_a_local_file_that_takes_a_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "mine.toml").write_text('name = "mine"\n')  # no description
    (tmp_path / "models" / "chefworld-4x3.toml").write_text("# my own copy\nname = 'x'\n")
    assert main(["models"]) == 0
    out = {ln.split()[0]: ln for ln in capsys.readouterr().out.splitlines()}
    assert "(no description)" in out["mine"] and "models/mine.toml]" in out["mine"]
    assert "my own copy" in out["chefworld-4x3"]
    assert out["chefworld-6x4"].endswith("the paper's hyperparameters.")  # no path: shipped


def test_model_description_is_the_first_comment_before_any_key(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("\n#  a game  \n# more\nname = 'm'\n")
    assert model_description(p) == "a game"
    p.write_text("name = 'm'  # not a description\n# nor this\n")
    assert model_description(p) == ""


def test_models_dir_is_the_packaged_folder_when_installed(tmp_path, monkeypatch):
    import pfhdp_torch._models as m

    assert models_dir() == ROOT / "models"  # a checkout (or an editable install of it)
    pkg = tmp_path / "site" / "pfhdp_torch"
    (pkg / "models").mkdir(parents=True)
    monkeypatch.setattr(m, "__file__", str(pkg / "_models.py"))
    assert m.models_dir() == pkg / "models"  # the wheel's layout


def test_the_wheel_lists_every_subpackage_and_ships_the_models():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = sorted(".".join(p.parent.relative_to(ROOT).parts)
                   for p in (ROOT / "pfhdp_torch").rglob("__init__.py"))
    assert sorted(set(cfg["packages"]) - {"pfhdp_torch.models"}) == found
    assert cfg["package-dir"] == {"pfhdp_torch.models": "models"}
    assert cfg["package-data"]["pfhdp_torch.models"] == ["*.toml"]
    assert SHIPPED  # what the mapping packages
