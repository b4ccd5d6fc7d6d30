"""The command line under hostile-but-fair use: outputs that must not be clobbered or
half-written, checks before the computation, Ctrl-C, resource guards, thread counts and
one-line messages for bad input (each naming the flag, file, line or key)."""

from __future__ import annotations

import json
import os
import re
import select
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from _bench import run_benchmark

from pfhdp_torch import ModelFileError, load_model, read_traces
from pfhdp_torch.cli import main
from pfhdp_torch.config import ModelShadowWarning, parse_model

SMALL = ["--steps", "6", "--seeds", "2", "--no-progress"]


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pfhdp: error:"), err
    return err[0]


def _usage_error(capsys, args) -> str:
    """An argparse error in-process: exit code 2 and one line on stderr."""
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    return _err(capsys)


def _run_cli(*args, cwd, env=None):
    return subprocess.run([sys.executable, "-m", "pfhdp_torch.cli", *args], cwd=cwd,
                          capture_output=True, text=True, env=env)


@pytest.fixture(scope="module")
def traces_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("traces")
    assert main(["simulate", "chefworld-4x3", "--steps", "12", "--seeds", "2", "--no-progress",
                 "--out", str(d / "sim"), "--traces", str(d / "t.jsonl")]) == 0
    return d / "t.jsonl"


# ------------------------------------------------------------- A: data loss
@pytest.mark.parametrize("target", ["metrics.csv", "summary.json", "belief.png"])
def test_traces_over_the_runs_own_output_is_refused(tmp_path, capsys, target):
    out = tmp_path / "run"
    rc = main(["simulate", "chefworld-4x3", *SMALL, "--out", str(out),
               "--traces", str(out / target)])
    assert rc == 2
    msg = _err(capsys)
    assert "--traces" in msg and "would overwrite the run's own output" in msg
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_traces_over_the_model_file_is_refused(tmp_path, capsys):
    model = tmp_path / "m.toml"
    model.write_text(load_model("chefworld-4x3").to_toml())
    before = model.read_bytes()
    assert main(["simulate", str(model), *SMALL, "--out", str(tmp_path / "run"),
                 "--traces", str(model)]) == 2
    assert "--traces" in _err(capsys) and model.read_bytes() == before
    assert not (tmp_path / "run").exists()


def test_unwritable_traces_fail_before_computing_and_leave_nothing(tmp_path, capsys,
                                                                  monkeypatch):
    calls = []
    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "run_interaction",
                        lambda **kw: calls.append(kw) or pytest.fail("computed"))
    out = tmp_path / "run"
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(out),
                 "--traces", "/proc/x.jsonl"]) == 2
    assert "--traces '/proc/x.jsonl': cannot write" in _err(capsys)
    assert not out.exists() and not calls
    (tmp_path / "folder").mkdir()
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(out),
                 "--traces", str(tmp_path / "folder")]) == 2
    assert "is a folder" in _err(capsys)


def test_failed_traces_write_leaves_nothing_in_out(tmp_path, monkeypatch):
    out = tmp_path / "run"

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr("pfhdp_torch.inference.traces.write_traces", boom)
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(out),
                 "--traces", str(tmp_path / "t.jsonl")]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no out, no staging folder


def test_ctrl_c_during_the_renames_takes_effect_after_them(tmp_path, monkeypatch):
    # SIGINT after the first of three files is renamed into place: the other two still
    # follow, then the signal's handler runs (no folder is left with part of its files)
    from pfhdp_torch import outputs

    real, moved = outputs._move, []

    def move_then_interrupt(src, dst):
        real(src, dst)
        moved.append(dst.name)
        if len(moved) == 1:
            signal.raise_signal(signal.SIGINT)

    class Interrupted(Exception):
        pass

    def handler(signum, frame):
        raise Interrupted

    monkeypatch.setattr(outputs, "_move", move_then_interrupt)
    old = signal.signal(signal.SIGINT, handler)
    try:
        with pytest.raises(Interrupted):
            outputs.write_outputs(tmp_path / "o", {n: (lambda p, n=n: p.write_text(n))
                                                   for n in ("a", "b", "c")})
    finally:
        signal.signal(signal.SIGINT, old)
    assert moved == ["a", "b", "c"]
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["a", "b", "c"]


def test_an_existing_output_folder_is_probed_itself(tmp_path, monkeypatch):
    # --out an existing folder: the write probe runs in it (not only in a parent)
    from pfhdp_torch import outputs

    seen = []
    monkeypatch.setattr(outputs, "_probe", lambda folder, flag, shown: seen.append(folder))
    (tmp_path / "out").mkdir()
    outputs.check_output_dir(tmp_path / "out")
    outputs.check_output_dir(tmp_path / "new" / "deeper")
    assert seen == [tmp_path / "out", tmp_path]


def test_out_problems_are_reported_first(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "run_interaction",
                        lambda **kw: pytest.fail("computed"))
    f = tmp_path / "file"
    f.write_text("x")
    # an existing file as --out, even with a depth that the resource guard would refuse
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(f)]) == 2
    assert "exists and is not a folder" in _err(capsys)
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(f / "sub")]) == 2
    assert "--out" in _err(capsys)
    assert main(["simulate", "chefworld-4x3", *SMALL, "--out", "/proc/nope/run"]) == 2
    assert "--out '/proc/nope/run': cannot write" in _err(capsys)


def test_trace_and_output_files_are_0644(tmp_path):
    old = os.umask(0o022)
    try:
        out = tmp_path / "run"
        assert main(["simulate", "chefworld-4x3", *SMALL, "--out", str(out),
                     "--traces", str(tmp_path / "t.csv")]) == 0
    finally:
        os.umask(old)
    for p in [tmp_path / "t.csv", *out.iterdir()]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o644, p


def test_save_model_never_shadows_a_shipped_model(tmp_path, capsys, monkeypatch, traces_file):
    monkeypatch.chdir(tmp_path)
    args = ["fit-beta", str(traces_file), "--model", "chefworld-4x3", "--method", "grid",
            "--grid-size", "21", "--no-progress"]
    assert main([*args, "--out", "fit", "--save-model", "chefworld-4x3"]) == 2
    assert "shipped model" in _err(capsys)
    assert not (tmp_path / "models").exists() and not (tmp_path / "fit").exists()
    assert main([*args, "--out", "fit", "--save-model", "mine"]) == 0
    saved = tmp_path / "models" / "mine.toml"
    assert saved.is_file() and (tmp_path / "fit" / "fit.json").is_file()
    capsys.readouterr()
    before = saved.read_bytes()
    assert main([*args, "--out", "fit2", "--save-model", "mine"]) == 2  # no overwrite
    assert "already exists" in _err(capsys) and saved.read_bytes() == before
    assert not (tmp_path / "fit2").exists()


def test_a_local_model_shadowing_a_shipped_one_warns(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "models").mkdir()
    cfg = load_model("chefworld-4x3")
    cfg.human.beta = 0.44
    (tmp_path / "models" / "chefworld-4x3.toml").write_text(cfg.to_toml())
    with pytest.warns(ModelShadowWarning, match="shadows the shipped model"):
        assert load_model("chefworld-4x3").human.beta == 0.44


def test_reproduce_recomputes_damaged_unit_files(tmp_path, capsys):
    from pfhdp_torch.experiments import reproduce

    out = tmp_path / "r"
    first = reproduce(["4b"], out=out, seeds=2, smoke=True, progress=False)
    units = sorted((out / "units").glob("*.csv"))
    assert len(units) == 4
    good = {p: p.read_bytes() for p in units}
    lines = units[0].read_text().splitlines(keepends=True)
    T = first["4b"].data[0]["belief_true"].shape[1]
    units[0].write_text("".join(lines[:1 + T]))  # one seed's rows removed
    units[1].write_bytes(good[units[1]][:-40])  # truncated
    # edited: one number that no row check looks at (b_R(θ̂) of the first row), so only
    # the recorded SHA-256 tells
    from pfhdp_torch.experiments.runner import CSV_COLUMNS

    rows = good[units[2]].decode().split("\n")
    cells = rows[1].split(",")
    col = CSV_COLUMNS.index("belief_true")
    cells[col] = repr(float(cells[col]) + 0.125)
    rows[1] = ",".join(cells)
    units[2].write_text("\n".join(rows))
    capsys.readouterr()
    # on the command line, progress on, but stderr is not a terminal: notes and no bars
    assert main(["reproduce", "--figure", "4b", "--smoke", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    err = captured.err
    assert "Fig. 4b" not in err and "%|" not in err
    assert "Fig. 4b: 3 units run, 1 reused" in captured.out
    assert err.count("cannot be reused") == 3 and "recomputing" in err
    assert f"{units[2]} cannot be reused: its SHA-256 differs" in err
    for p, data in good.items():  # recomputed byte for byte
        assert p.read_bytes() == data
    summary = json.loads((out / "4b" / "summary.json").read_text())
    assert all(u["seeds"] == 2 for u in summary)


@pytest.mark.parametrize("size", ["1", "2", "20"])
def test_grid_size_lower_bound(tmp_path, capsys, traces_file, size):
    msg = _usage_error(capsys, ["fit-beta", str(traces_file), "--model", "chefworld-4x3",
                                "--method", "grid", "--grid-size", size,
                                "--out", str(tmp_path / "o")])
    assert "--grid-size needs at least 21 points" in msg and not (tmp_path / "o").exists()


TENSORS = {"reward": [[[[1.0, 0.0]], [[0.0, 1.0]]], [[[0.0, 0.0]], [[0.0, 0.0]]]],
           "next_state": [[[1], [1]], [[1], [1]]], "terminal": [False, True], "gamma": 0.9}


@pytest.mark.parametrize("change, match", [
    ({"next_state": [[[1.7], [1]], [[1], [1]]]},
     r"next_state must hold integer state indices, got 1.7 at next_state\[0\]\[0\]\[0\]"),
    ({"terminal": [0, 2]}, r"terminal must hold true/false \(or 0/1\), got 2 at terminal\[1\]"),
    ({"gamma": "0.9"}, r"gamma must be a number, got '0.9'"),
    ({"rewrd": [1.0]}, r"unknown key 'rewrd' for env = \"tensors\""),
    ({"reward": [[[[1.0, 0.0]], [[0.0]]], [[[0.0, 0.0]], [[0.0, 0.0]]]]},
     r"reward: ragged array: reward\[0\]\[0\] has shape \[1, 2\] but reward\[0\]\[1\] "
     r"has shape \[1, 1\]"),
    ({"reward": [[[["a", 0.0]], [[0.0, 1.0]]], [[[0.0, 0.0]], [[0.0, 0.0]]]]},
     r"reward must hold numbers, got 'a' at reward\[0\]\[0\]\[0\]\[0\]"),
    ({"reward": [[[[True, 0.0]], [[0.0, 1.0]]], [[[0.0, 0.0]], [[0.0, 0.0]]]]},
     r"reward must hold numbers, got True"),
])
def test_tensor_model_files_reject_and_name_the_key(change, match):
    game = {"env": "tensors", **TENSORS, **change}
    with pytest.raises(ModelFileError, match=match):
        parse_model({"game": game}, path=Path("bad.toml")).build_game()


def test_tensor_model_file_error_on_the_command_line(tmp_path, capsys):
    (tmp_path / "bad.toml").write_text(
        '[game]\nenv = "tensors"\nreward = [[[[1.0]]]]\nnext_state = [[[0.5]]]\n')
    assert main(["simulate", str(tmp_path / "bad.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml: [game] next_state must hold integer state indices" in _err(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_planning_errors_name_the_model_file(tmp_path, capsys, monkeypatch):
    # γ = 1 with a loop that never reaches the terminal state: value iteration cannot
    # converge (it gives up after 100 000 sweeps; here it gives up at once)
    p = tmp_path / "loop.toml"
    p.write_text('[game]\nenv = "tensors"\nreward = [[[[1.0]]], [[[0.0]]]]\n'
                 'next_state = [[[0]], [[1]]]\nterminal = [false, true]\ngamma = 1.0\n')
    real = sys.modules["pfhdp_torch.planning.value_iteration"].value_iteration
    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "value_iteration",
                        lambda game: real(game, max_iter=50))
    assert main(["simulate", str(p), *SMALL, "--out", str(tmp_path / "o")]) == 2
    msg = _err(capsys)
    assert f"{p}: value iteration did not converge" in msg and "gamma = 1" in msg
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------- B: Ctrl-C
def _interrupted(args, cwd, wait_for: bytes, timeout=180, *, script=None, sig=signal.SIGINT):
    """Run the CLI (or the Python file ``script`` with ``args``) with stderr on a terminal
    (progress bars on), send ``sig`` (Ctrl-C's SIGINT) once ``wait_for`` appeared there,
    return (exit code, terminal text)."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    # a terminal of 24 × 120 (tqdm draws nothing on a terminal of width 0)
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    launch = [str(script)] if script is not None else ["-m", "pfhdp_torch.cli"]
    proc = subprocess.Popen([sys.executable, *launch, *args], cwd=cwd,
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    buf = b""

    def read(wait):
        nonlocal buf
        r, _, _ = select.select([master], [], [], wait)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: no writer on the terminal (yet, or any more)
                time.sleep(0.1)
                return False
            buf += chunk
            return bool(chunk)
        return True

    try:
        deadline = time.time() + timeout
        while wait_for not in buf and time.time() < deadline and proc.poll() is None:
            read(0.2)
        assert wait_for in buf, buf[-2000:]
        time.sleep(0.5)
        proc.send_signal(sig)
        proc.wait(timeout=timeout)
        while read(0.2) and proc.poll() is None:
            pass
        while read(0.1):
            pass
    finally:  # never leave the child or the terminal behind, whatever failed above
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return proc.returncode, buf.decode(errors="replace")


def _one_line(text: str, line: str = "pfhdp: interrupted") -> None:
    assert "Traceback" not in text and "KeyboardInterrupt" not in text, text[-3000:]
    lines = [ln.split("\r")[-1].strip() for ln in text.replace("\r\n", "\n").split("\n")]
    lines = [ln for ln in lines if ln and "|" not in ln]  # progress bars contain '|'
    assert lines == [line], lines


def test_ctrl_c_in_simulate(tmp_path):
    rc, text = _interrupted(["simulate", "chefworld-4x3", "--steps", "100000", "--seeds", "2",
                             "--out", "run", "--traces", "t.jsonl"], tmp_path, b"step")
    assert rc == 130
    _one_line(text)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_in_fit_beta(tmp_path, traces_file):
    rc, text = _interrupted(["fit-beta", str(traces_file), "--model", "chefworld-4x3",
                             "--method", "map", "--steps", "100000", "--out", "fit"],
                            tmp_path, b"fit-beta map")
    assert rc == 130
    _one_line(text)
    assert list(tmp_path.iterdir()) == []


def test_ctrl_c_in_reproduce_keeps_only_whole_units(tmp_path):
    from pfhdp_torch.experiments import figures, unit_path
    from pfhdp_torch.experiments.runner import verify_unit

    rc, text = _interrupted(["reproduce", "--figure", "2a", "--seeds", "2", "--out", "r"],
                            tmp_path, b"Fig. 2a")
    assert rc == 130
    _one_line(text)
    out = tmp_path / "r"
    assert not list(out.rglob("*.tmp")) and not (out / "2a" / "metrics.csv").exists()
    for u in figures()["2a"].units:  # whatever was written is complete
        p = unit_path(out, u, [0, 1])
        assert verify_unit(p, u, [0, 1]) in (None, "missing")


# ------------------------------------------------------------- C: resources
def test_depth_five_is_refused_before_starting(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "run_interaction",
                        lambda **kw: pytest.fail("computed"))
    p = tmp_path / "deep.toml"
    cfg = load_model("chefworld-10x6")
    cfg.human.depth = 5
    p.write_text(cfg.to_toml())
    assert main(["simulate", str(p), *SMALL, "--out", str(tmp_path / "o")]) == 2
    msg = _err(capsys)
    assert "of memory, mostly for depth ([human]/[robot] depth of" in msg and "= 5" in msg
    assert "--force" in msg and "TB" in msg


def test_many_seeds_are_refused_naming_the_flag(tmp_path, capsys, monkeypatch):
    # a guard that let these runs through would start hours of work: fail at once instead
    from pfhdp_torch.experiments import runner

    def started(*a, **k):
        raise AssertionError("the resource guard let the run start")

    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "simulate", started)
    monkeypatch.setattr(runner, "reproduce", started)
    assert main(["simulate", "chefworld-4x3", "--seeds", "100000", "--no-progress",
                 "--out", str(tmp_path / "o")]) == 2
    msg = _err(capsys)
    assert "of memory, mostly for" in msg and "--seeds = 100000" in msg and "GB" in msg
    assert main(["reproduce", "--figure", "2a", "--seeds", "100000", "--out",
                 str(tmp_path / "r"), "--no-progress"]) == 2
    assert "pfhdp reproduce needs about" in _err(capsys)
    assert not (tmp_path / "o").exists() and not (tmp_path / "r").exists()


def test_force_overrides_the_guard(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "1e-6")
    args = ["simulate", "chefworld-4x3", *SMALL, "--out", str(tmp_path / "o")]
    assert main(args) == 2
    assert "the limit is 1 kB" in _err(capsys)
    assert main([*args, "--force"]) == 0
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "lots")
    assert main(args) == 2
    assert "PFHDP_MEMORY_LIMIT_GB must be a positive number" in _err(capsys)


@pytest.mark.parametrize("section, key, value, name", [
    ("tracker", "num_particles", 100000000, "tracker.num_particles (trace metadata) = 100000000"),
    ("robot", "depth", 30, "robot.depth (trace metadata) = 30"),
])
def test_trace_metadata_that_cannot_run_is_refused(tmp_path, capsys, traces_file, section,
                                                   key, value, name):
    lines = []
    for line in traces_file.read_text().splitlines():
        rec = json.loads(line)
        if rec["record"] == "trace":
            rec.setdefault(section, {})[key] = value
        lines.append(json.dumps(rec))
    p = tmp_path / "big.jsonl"
    p.write_text("\n".join(lines) + "\n")
    assert main(["fit-beta", str(p), "--model", "chefworld-4x3", "--out", str(tmp_path / "f"),
                 "--no-progress"]) == 2
    msg = _err(capsys)
    assert "pfhdp fit-beta (map)" in msg and name.replace(" = ", "") in msg.replace(" = ", "")


# ------------------------------------------------------------- D: messages
@pytest.mark.parametrize("args, match", [
    (["--beta", "1e38"], "β = 1e38 is too large"),
    (["--seed-start", "18446744073709551615"], "seeds must lie in [-2**63, 2**63 - 1]"),
    (["--threads", "0"], "expected a positive integer"),
])
def test_simulate_flag_messages(tmp_path, capsys, args, match):
    msg = _usage_error(capsys, ["simulate", "chefworld-4x3", "--steps", "3", "--seeds", "2",
                                *args, "--out", str(tmp_path / "o")])
    assert match in msg and not (tmp_path / "o").exists()


def test_last_seed_overflow(tmp_path, capsys):
    assert main(["simulate", "chefworld-4x3", *SMALL, "--seed-start", "9223372036854775807",
                 "--out", str(tmp_path / "o")]) == 2
    assert "--seed-start 9223372036854775807 with --seeds 2" in _err(capsys)


@pytest.mark.parametrize("args, match", [
    (["--lr", "1e6"], "argument --lr: expected a number in (0, 1]"),
    (["--prior-loc", "1e300"], "argument --prior-loc: expected a number in [-13.8155"),
    (["--prior-scale", "1e300"], "argument --prior-scale: expected a number in (0, 10]"),
])
def test_fit_flag_messages(tmp_path, capsys, traces_file, args, match):
    msg = _usage_error(capsys, ["fit-beta", str(traces_file), "--model", "chefworld-4x3",
                                *args, "--out", str(tmp_path / "o")])
    assert match in msg and not (tmp_path / "o").exists()


def test_model_beta_bound_in_files(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text('[game]\nenv = "chefworld-v0"\n[human]\nbeta = 1e38\n')
    with pytest.raises(ModelFileError, match=r"\[human\]: beta must be a number > 0 and ≤ 1e\+06"):
        load_model(p)


@pytest.mark.parametrize("key, value, match", [
    ("tracker", {"jitter_floor": 0.0}, "tracker.jitter_floor: must be > 0, got 0.0"),
    ("robot", {"beta_r": 1e300}, "robot.beta_r: must be ≤ 1e+06"),
])
def test_trace_settings_errors_name_file_and_line(tmp_path, capsys, traces_file, key, value,
                                                  match):
    lines = traces_file.read_text().splitlines()
    rec = json.loads(lines[0])
    assert rec["record"] == "trace"
    rec[key].update(value)
    lines[0] = json.dumps(rec)
    p = tmp_path / "t.jsonl"
    p.write_text("\n".join(lines) + "\n")
    game = load_model("chefworld-4x3").build_game()
    with pytest.raises(ValueError, match=re.escape(f"{p}:1: {match}")):
        read_traces(p, game)
    assert main(["fit-beta", str(p), "--model", "chefworld-4x3", "--out",
                 str(tmp_path / "f"), "--no-progress"]) == 2
    assert f"{p}:1: {match}" in _err(capsys) and not (tmp_path / "f").exists()


@pytest.mark.parametrize("fmt", ["jsonl", "csv"])
def test_utf8_bom_is_accepted(tmp_path, traces_file, fmt):
    from pfhdp_torch import write_traces

    game = load_model("chefworld-4x3").build_game()
    ts = read_traces(traces_file, game)
    plain = write_traces(tmp_path / f"plain.{fmt}", ts)
    bom = tmp_path / f"bom.{fmt}"
    bom.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    again = read_traces(bom, game)
    assert again.ids == ts.ids
    assert all(torch.equal(a.actions_h, b.actions_h) for a, b in zip(again, ts))
    if fmt == "csv":  # and on the command line
        assert main(["fit-beta", str(bom), "--model", "chefworld-4x3", "--method", "grid",
                     "--grid-size", "21", "--no-progress", "--out", str(tmp_path / "f")]) == 0
        assert (tmp_path / "f" / "fit.json").is_file()


def test_a_directory_as_model_path(tmp_path, capsys):
    (tmp_path / "mdl").mkdir()
    assert main(["simulate", str(tmp_path / "mdl"), "--out", str(tmp_path / "o")]) == 2
    assert "mdl' is a folder, not a model file" in _err(capsys)


def test_no_progress_bars_in_logs(tmp_path):
    # stderr is a pipe, not a terminal: no bar, nothing at all on stderr
    proc = _run_cli("simulate", "chefworld-4x3", "--steps", "3", "--seeds", "1", "--out", "o",
                    cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == ""


# ------------------------------------------------------------- E: threads
def test_thread_count_flag_env_and_default(tmp_path, monkeypatch, capsys):
    from pfhdp_torch import threads

    before = torch.get_num_threads()
    try:
        monkeypatch.delenv(threads.ENV_VAR, raising=False)
        assert threads.choose_num_threads(1e6, default=8) == 1
        assert threads.choose_num_threads(1e9, default=8) == 8
        args = ["simulate", "chefworld-4x3", *SMALL, "--out", str(tmp_path / "o")]
        assert main(args) == 0 and torch.get_num_threads() == 1  # small workload
        assert main([*args, "--threads", "2"]) == 0 and torch.get_num_threads() == 2
        monkeypatch.setenv(threads.ENV_VAR, "3")
        assert main(args) == 0 and torch.get_num_threads() == 3
        assert main([*args, "--threads", "1"]) == 0 and torch.get_num_threads() == 1
        monkeypatch.setenv(threads.ENV_VAR, "zero")
        capsys.readouterr()
        assert main(args) == 2
        assert "PFHDP_NUM_THREADS must be a positive integer, got 'zero'" in _err(capsys)
    finally:
        torch.set_num_threads(before)


def test_bench_threads_smoke(capsys):
    assert run_benchmark("bench_threads", "--smoke") == 0
    out = capsys.readouterr().out
    assert "default / one thread:" in out and "one (1)" in out


def test_resource_estimates_scale_with_their_settings():
    from pfhdp_torch.resources import estimate_fit, estimate_interaction

    game = load_model("chefworld-10x6").build_game()
    B = game.num_actions_h * game.num_actions_r  # deterministic: K = 1

    def mem(**kw):
        args = {"depth_h": 1, "depth_r": 1, "num_particles": 100, "episodes": 10,
                "steps": 200, "rows": False, **kw}
        return estimate_interaction(game, **args)

    d1, d2 = mem(), mem(depth_h=2, depth_r=2)
    planner = d1.memory_drivers[0][1], d2.memory_drivers[0][1]
    assert planner[1] / planner[0] == pytest.approx(B)  # one more level: × |A_H||A_R|K
    assert d2.seconds > 10 * d1.seconds
    rows = mem(rows=True).memory - d1.memory
    assert rows == pytest.approx(10 * 200 * 1000.0)  # ≈ 1 kB per metric row
    fit = estimate_fit(game, depth_h=1, depth_r=1, num_particles=100, traces=10, steps=200,
                       passes=100, keep_graph=True)
    grid = estimate_fit(game, depth_h=1, depth_r=1, num_particles=100, traces=10, steps=200,
                        passes=100, keep_graph=False)
    assert fit.memory == pytest.approx(200 * grid.memory)  # the graph keeps every step


def test_memory_limit_is_half_the_physical_memory(monkeypatch):
    from pfhdp_torch import resources

    monkeypatch.delenv("PFHDP_MEMORY_LIMIT_GB", raising=False)
    monkeypatch.setattr(resources, "_physical_memory", lambda: 64e9)
    assert resources.memory_limit() == 32e9
    monkeypatch.setattr(resources, "_physical_memory", lambda: None)  # unknown: 8 GB
    assert resources.memory_limit() == 8e9
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "3")
    assert resources.memory_limit() == 3e9


def test_estimates_of_runs_one_after_another_keep_the_largest_peak():
    # sequential runs: the peak is the largest one's (and its drivers), the times add up;
    # runs side by side: both add up. The reproduction's estimate is the largest unit's
    # memory over all its units (an estimate only: nothing runs)
    from pfhdp_torch.experiments.figures import figures
    from pfhdp_torch.experiments.runner import estimate_reproduce, estimate_units, unit_config
    from pfhdp_torch.resources import Estimate

    def est(what, nbytes, seconds):
        e = Estimate()
        e.add_memory(what, nbytes)
        e.add_time(what, seconds)
        return e

    for first, second in ((est("big", 5.0, 1.0), est("small", 2.0, 3.0)),
                          (est("small", 2.0, 3.0), est("big", 5.0, 1.0))):
        first.merge(second)
        assert first.memory == 5.0 and first.memory_drivers == [("big", 5.0)]
        assert first.seconds == 4.0
    both = est("a", 5.0, 1.0)
    both.merge(est("b", 2.0, 3.0), sequential=False)
    assert both.memory == 7.0 and both.seconds == 4.0
    n = 100000
    units = figures()["2a"].units
    each = [estimate_units([(u, unit_config(u), {"seeds": "--seeds"})], n) for u in units]
    total = estimate_reproduce(["2a"], seeds=n)
    assert len({e.memory for e in each}) > 1  # units of different sizes
    assert total.memory == max(e.memory for e in each)
    assert total.seconds == pytest.approx(sum(e.seconds for e in each))


def test_final_policy_memory_is_one_chunk_of_states_but_its_time_all_of_them():
    """The final policy plans the states in chunks (interaction.final_policy): at
    GridWorld 9 × 9 with 1000 seeds all states at once would be ≈ 70 GB, one chunk ≈ 1 GB
    (a run measured 1.7 GiB peak); the time still counts the work of every state."""
    from pfhdp_torch.resources import _RATE, _per_belief, estimate_interaction

    game = load_model("gridworld-9x9-f5").build_game()
    S, E = game.num_states, 1000
    est = estimate_interaction(game, depth_h=1, depth_r=1, num_particles=100, episodes=E,
                               steps=20, rows=False)
    policy_numbers = S * E * _per_belief(game, 1)
    assert policy_numbers * game.reward.element_size() > 50e9 and est.memory < 4e9
    assert est.seconds >= policy_numbers / _RATE


def test_resample_move_counts_in_the_time_estimate():
    from pfhdp_torch.resources import tracker_factor

    cfg = load_model("chefworld-4x3").tracker
    cfg.rejuvenation, cfg.move_every, cfg.move_growth, cfg.move_steps = "move", 10, 2.0, 1
    # moves after steps 10, 20, 40, 80, 160, each replaying the whole history
    assert tracker_factor(cfg, 200) == 1.0 + 310 / 200
    cfg.move_growth = 1.0  # a move every 10 steps: on average T / 2 steps each
    assert tracker_factor(cfg, 200) == 1.0 + sum(range(10, 201, 10)) / 200
    cfg.rejuvenation = "jitter"
    assert tracker_factor(cfg, 200) == 1.0


def test_fit_guard_over_traces_of_several_games(tmp_path, capsys, traces_file, monkeypatch):
    import argparse

    from pfhdp_torch.inference.cli import _guard
    from pfhdp_torch.inference.traces import TraceSet

    cfgs = {"a": load_model("chefworld-4x3"), "b": load_model("chefworld-6x4")}
    one = read_traces(traces_file, cfgs["a"].build_game())
    games = {"a": cfgs["a"].build_game(), "b": cfgs["a"].build_game()}
    both = TraceSet(list(one) + list(one), games=games,
                    game_keys=["a"] * len(one) + ["b"] * len(one))
    args = argparse.Namespace(method="map", steps=None, grid_size=None, share_beta=False,
                              num_particles=None, force=False)
    per_step = _guard(args, cfgs, both)
    assert per_step == pytest.approx(2 * _guard(args, cfgs["a"], one))  # two games' traces
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "1e-6")
    with pytest.raises(ValueError, match="pfhdp fit-beta \\(map\\) needs about"):
        _guard(args, cfgs, both)
