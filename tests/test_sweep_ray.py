"""The Ray executor against a real local Ray runtime (one for the whole module, 2 CPUs):
a 2-worker sweep and reproduction give the same bytes as the local executor, a stopped
sweep resumes without redoing finished units, a unit that raises in a task is reported
while the others are kept, and an unreachable cluster is an error at once, not a hang."""

from __future__ import annotations

import os
import signal
import socket
import sys
from pathlib import Path

import pytest

if os.environ.get("CI"):
    import ray  # CI installs the [ray] extra (make): a missing Ray is a failure there
else:
    ray = pytest.importorskip("ray", reason="the [ray] extra is not installed")

from pfhdp_torch.cli import main
from pfhdp_torch.experiments import Unit, reproduce, runner
from pfhdp_torch.experiments.executors import ExecutorError, RayExecutor
from pfhdp_torch.experiments.sweep import load_sweep, sweep

sys.path.insert(0, str(Path(__file__).parent))
from test_sweep import SPEC, _result_files  # noqa: E402

# the spec of tests/test_sweep.py with 4 units (N_b = 7 only), one CPU per task
SPEC = SPEC.replace("tracker.num_particles = [7, 30]", "tracker.num_particles = [7]") \
    .replace('name = "tiny"', 'name = "tiny-ray"') + "[resources]\nnum_cpus = 1\n"


def _same(a: Path, b: Path) -> None:
    fa, fb = _result_files(a), _result_files(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        assert fa[k] == fb[k], k


@pytest.fixture(scope="module", autouse=True)
def ray_runtime():
    """One local Ray runtime with 2 CPUs for every test here (start-up takes seconds)."""
    import logging

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             logging_level=logging.WARNING)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def spec_and_local(tmp_path_factory):
    d = tmp_path_factory.mktemp("ray-spec")
    (d / "spec.toml").write_text(SPEC)
    spec = load_sweep(d / "spec.toml")
    local = sweep(spec, out=d / "local", progress=False)
    return spec, local


def test_two_worker_sweep_is_byte_identical_to_local(spec_and_local, tmp_path):
    spec, local = spec_and_local
    run = sweep(spec, out=tmp_path / "ray", executor=RayExecutor(resources=spec.resources),
                progress=False)
    assert len(run.computed) == 4
    _same(local.folder, tmp_path / "ray")
    import json

    timings = json.loads((tmp_path / "ray" / "timings.json").read_text())
    assert timings["executor"] == "ray" and timings["cluster_cpus"] == 2.0
    assert ray.is_initialized()  # a runtime it did not start is left running


class _Stop(Exception):
    pass


def test_stopped_ray_sweep_resumes_without_redoing_units(spec_and_local, tmp_path):
    spec, local = spec_and_local
    out = tmp_path / "ray"
    done: list[Path] = []

    def stop_after_two(unit, path):
        done.append(path)
        if len(done) == 2:
            raise _Stop  # the driver stops; queued and running tasks are cancelled

    with pytest.raises(_Stop):
        sweep(spec, out=out, executor=RayExecutor(), progress=False,
              on_unit_done=stop_after_two)
    assert not (out / "summary.csv").exists()
    stamps = {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in done}
    written = sorted(p.name for p in (out / "units").glob("*.csv"))
    assert len(written) == 2
    run = sweep(spec, out=out, executor=RayExecutor(), progress=False)
    assert len(run.reused) == 2 and len(run.computed) == 2
    assert {runner.unit_path(out, u, [0, 1]) for u in run.reused} == set(done)
    for p, stamp in stamps.items():  # not recomputed, not rewritten
        assert (p.stat().st_mtime_ns, p.stat().st_ino) == stamp
    _same(local.folder, out)


def test_a_unit_that_raises_in_its_task_keeps_the_others(tmp_path):
    good = Unit("chefworld-4x3", "oracle", 4)
    cfg = runner.unit_config(good)
    bad_cfg = runner.unit_config(good)
    bad_cfg.game = {**bad_cfg.game, "num_recipes": 0}  # the game cannot be built
    bad = Unit("chefworld-4x3", "oracle", 5)
    jobs = [runner.UnitJob(bad, bad_cfg, runner.unit_path(tmp_path, bad, [0])),
            runner.UnitJob(good, cfg, runner.unit_path(tmp_path, good, [0]))]
    with RayExecutor() as ex, pytest.raises(runner.UnitsFailed) as exc:
        runner.run_units(jobs, [0], executor=ex)
    msg = str(exc.value)
    assert msg.startswith("1 of 2 units failed") and bad.key in msg, msg
    assert "num_recipes" in msg
    from pfhdp_torch.errors import ModelFileError

    assert type(exc.value.failures[0][1]) is ModelFileError  # the worker's own error
    assert runner.verify_unit(jobs[1].path, good, [0]) is None
    assert not jobs[0].path.exists()


def test_reproduce_on_ray_is_byte_identical_to_local(tmp_path, capsys):
    reproduce(["4b"], out=tmp_path / "local", seeds=2, smoke=True, progress=False)
    assert main(["reproduce", "--figure", "4b", "--smoke", "--out", str(tmp_path / "ray"),
                 "--no-progress", "--executor", "ray"]) == 0
    assert "Fig. 4b: 4 units run, 0 reused" in capsys.readouterr().out
    _same(tmp_path / "local", tmp_path / "ray")


def test_unreachable_cluster_is_an_error_at_once(tmp_path, capsys, monkeypatch):
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (tmp_path / "spec.toml").write_text(SPEC)
    # "at once": refused by the connection probe before ray.init, whose retries are the hang
    init_calls = []
    monkeypatch.setattr(ray, "init", lambda *a, **k: init_calls.append(a or k))
    assert main(["sweep", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o"),
                 "--executor", "ray", "--address", f"127.0.0.1:{port}"]) == 2
    assert init_calls == []
    err = capsys.readouterr().err
    assert f"--address '127.0.0.1:{port}': cannot reach a Ray cluster there" in err
    with pytest.raises(ExecutorError, match="expected HOST:PORT"):
        RayExecutor(address="nonsense").__enter__()


def test_a_task_no_node_can_hold_is_refused_not_queued_forever(tmp_path):
    with pytest.raises(ExecutorError, match=r"num_cpus = 3 .* no node of the Ray cluster "
                                            r"has more than 2"):
        RayExecutor(resources={"num_cpus": 3}).__enter__()
    assert ray.is_initialized()  # the runtime it did not start is left as it was


def test_bench_sweep_smoke(capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_sweep

    assert bench_sweep.main(["--smoke"]) == 0
    out = capsys.readouterr().out
    assert out.count("same files") == 3 and "ray, 2 workers" in out


#: `pfhdp sweep` whose Ray tasks, except the one of unit FREE, wait until they are
#: cancelled: exactly one unit can finish before Ctrl-C, however fast the units are
BLOCKING_SWEEP = """\
import sys
import time

from pfhdp_torch.cli import main
from pfhdp_torch.experiments import executors

real = executors._ray_task


def task(unit, cfg, seeds):  # defined in __main__: shipped to the workers by value
    if unit.key != FREE:
        while True:  # until ray.cancel interrupts it
            time.sleep(0.05)
    return real(unit, cfg, seeds)


executors._ray_task = task
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig, rc_want, line", [
    (signal.SIGINT, 130, "pfhdp: interrupted"), (signal.SIGTERM, 143, "pfhdp: terminated")],
    ids=["SIGINT", "SIGTERM"])
def test_ctrl_c_in_a_ray_sweep_keeps_finished_units(tmp_path, sig, rc_want, line):
    """A second Ray runtime, in a child process on a terminal (slow: its own start-up).
    Ctrl-C (or a batch scheduler's SIGTERM) comes 0.5 s after the first unit finished,
    while the others are held in their tasks: that unit's file is kept whole, nothing
    else is written, and the terminal shows one line (no stack dump of Ray's runtime)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from test_hardening import _interrupted, _one_line

    (tmp_path / "spec.toml").write_text(SPEC)
    spec = load_sweep(tmp_path / "spec.toml")
    free = spec.cells[0].unit
    script = tmp_path / "blocking_sweep.py"
    script.write_text(BLOCKING_SWEEP.replace("FREE", repr(free.key)))
    rc, text = _interrupted(["sweep", "spec.toml", "--out", "o", "--executor", "ray",
                             "--workers", "2"], tmp_path, b"1/4 units", script=script,
                            sig=sig)
    assert "Stack trace" not in text and "*** SIG" not in text, text[-3000:]
    assert rc == rc_want
    _one_line(text, line)
    out = tmp_path / "o"
    states = {c.unit: runner.verify_unit(runner.unit_path(out, c.unit, [0, 1]), c.unit, [0, 1])
              for c in spec.cells}
    assert states.pop(free) is None and set(states.values()) == {"missing"}
    assert not list(out.rglob("*.tmp"))


def test_each_task_holds_its_resources_and_runs_torch_on_one_thread(tmp_path, monkeypatch):
    """Ray gives a task of 2 CPUs OMP_NUM_THREADS = 2 (unless the caller's environment sets
    it), so a worker's torch may start on 2 threads: the task below sets 2 itself, whatever
    the environment, and the unit still runs on one thread and gives the thread count back.
    The task holds the 2 CPUs the executor asked for (``.options(**resources)``)."""
    from pfhdp_torch.experiments import executors

    def probe(unit, cfg, seeds):  # shipped to the worker by value (a local function)
        import ray
        import torch

        from pfhdp_torch.experiments import executors

        torch.set_num_threads(2)
        res = executors._ray_task(unit, cfg, seeds)
        return res, ray.get_runtime_context().get_assigned_resources(), torch.get_num_threads()

    monkeypatch.setattr(executors, "_ray_task", probe)
    u = Unit("chefworld-4x3", "oracle", 3)
    job = runner.UnitJob(u, runner.unit_config(u), runner.unit_path(tmp_path, u, [0]))
    with RayExecutor(resources={"num_cpus": 2}) as ex:
        ((_, (res, assigned, after)),) = list(ex.map_units([job], [0]))
    assert res.threads == 1 and after == 2
    assert assigned == {"CPU": 2.0}


def test_rows_keep_the_order_of_the_seeds_given(tmp_path):
    # seeds [2, 0]: the rows of seed 2 come first, as the local executor writes them
    u = Unit("chefworld-4x3", "oracle", 3)
    seeds = [2, 0]
    job = runner.UnitJob(u, runner.unit_config(u), runner.unit_path(tmp_path, u, seeds))
    with RayExecutor() as ex:
        runner.run_units([job], seeds, executor=ex)
    with runner.LocalExecutor() as ex:
        ((_, local),) = list(ex.map_units([job], seeds))
    assert job.path.read_bytes() == local.data
    assert runner.verify_unit(job.path, u, seeds) is None


@pytest.mark.slow
def test_sweep_on_an_existing_cluster_by_address(tmp_path, spec_and_local):
    """`--address` joins a running Ray runtime (this module's, from another process) as a
    second driver, and the files are those of the local executor (slow: the second driver
    starts workers of its own)."""
    import subprocess

    spec, local = spec_and_local
    address = ray.get_runtime_context().gcs_address
    r = subprocess.run([sys.executable, "-m", "pfhdp_torch.cli", "sweep", str(spec.path),
                        "--out", str(tmp_path / "o"), "--no-progress", "--executor", "ray",
                        "--address", address], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "4 units run, 0 reused" in r.stdout
    _same(local.folder, tmp_path / "o")
