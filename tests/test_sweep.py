"""`pfhdp sweep` with the local executor: the spec's validation (each error names the file
and key), the grid's expansion, that a unit's keys reach its run, the tables against
their unit files, resumption, Ctrl-C and the command line. The Ray executor is tested
in tests/test_sweep_ray.py."""

from __future__ import annotations

import csv
import math
import statistics
import sys
from pathlib import Path

import pytest

from pfhdp_torch.cli import main
from pfhdp_torch.experiments import Unit, runner
from pfhdp_torch.experiments.sweep import (
    SweepSpecError,
    estimate_sweep,
    load_sweep,
    parse_sweep,
    sweep,
)

sys.path.insert(0, str(Path(__file__).parent))
from test_hardening import _interrupted, _one_line  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TIMING = ("timings.json", ".time.json")

SPEC = """\
name = "tiny"
seeds = 2
steps = 6
[grid]
model = ["chefworld-4x3"]
algo = ["pfhdp", "oracle"]
"human.beta" = [1.0, 5.0]
tracker.num_particles = [7, 30]
"""


def _write(tmp_path: Path, text: str = SPEC, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _result_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.name.endswith(TIMING)}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    d = tmp_path_factory.mktemp("tiny")
    spec = _write(d)
    run = sweep(spec, out=d / "out", progress=False)
    return spec, run


# ------------------------------------------------------------------ the spec
def test_shipped_example_spec_is_valid():
    spec = load_sweep(REPO / "sweeps" / "example.toml")
    assert len(spec.cells) == 8 and spec.keys == ["human.beta", "tracker.num_particles"]
    assert spec.seeds == (0, 1, 2, 3) and spec.steps == 50
    assert spec.resources == {"num_cpus": 1}
    estimate_sweep(spec)  # sizes the run without error


def test_docs_show_the_shipped_example():
    doc = (REPO / "docs" / "sweeps.md").read_text()
    block = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    assert block == (REPO / "sweeps" / "example.toml").read_text()


def test_grid_is_the_product_in_file_order(tmp_path):
    spec = load_sweep(_write(tmp_path))
    got = [(c.values["algo"], c.values["human.beta"], c.values["tracker.num_particles"])
           for c in spec.cells]
    assert got == [(a, b, n) for a in ("pfhdp", "oracle") for b in (1.0, 5.0) for n in (7, 30)]
    c = spec.cells[3]
    assert c.unit == Unit("chefworld-4x3", "pfhdp", 6,
                          overrides=(("human.beta", 5.0), ("tracker.num_particles", 30)))
    assert c.cfg.human.beta == 5.0 and c.cfg.tracker.num_particles == 30
    assert c.cfg.human.depth == 1  # untouched keys keep the model file's values


def test_unit_files_of_overrides(tmp_path):
    plain = Unit("chefworld-4x3", "pfhdp", 12)
    assert "overrides" not in runner.unit_spec(plain, [0])["unit"]  # reproduce's hashes stay
    same_beta = Unit("chefworld-4x3", "pfhdp", 12, overrides=(("human.beta", 1.0),))
    other = Unit("chefworld-4x3", "pfhdp", 12, overrides=(("human.beta", 2.0),))
    paths = {runner.unit_path(tmp_path, u, [0]) for u in (plain, same_beta, other)}
    assert len(paths) == 3
    assert runner.unit_config(other).human.beta == 2.0
    many = Unit("chefworld-4x3", "pfhdp", 12, overrides=tuple(
        (f"tracker.key_{i}", "x" * 20) for i in range(10)))
    assert many.key.endswith("__overrides") and len(many.key) < 200
    assert "/" not in Unit("m", "pfhdp", 3, overrides=(("game.layout", "a/b"),)).key


def test_seeds_list_default_steps_and_model_file_relative_to_the_spec(tmp_path):
    (tmp_path / "m").mkdir()
    model = (REPO / "models" / "chefworld-4x3.toml").read_text()
    (tmp_path / "m" / "mine.toml").write_text(model.replace("steps = 200", "steps = 9"))
    spec = parse_sweep({"seeds": [3, 1], "grid": {"model": ["m/mine.toml"]}},
                       path=tmp_path / "s.toml")
    (cell,) = spec.cells
    assert spec.seeds == (3, 1) and cell.unit.steps == 9 and cell.values["algo"] == "pfhdp"
    assert cell.unit.key.startswith("mine__pfhdp__")


@pytest.mark.parametrize("change, message", [
    ("bogus = 1\n", "unknown top-level key 'bogus'"),
    ('"human.betta" = [1.0]\n', "unknown key 'human.betta': [human] has no key 'betta'"),
    ('"humans.beta" = [1.0]\n', "no model-file section [humans]"),
    ("beta = [1.0]\n", "unknown key 'beta': expected 'model', 'algo' or a model-file key"),
    ('"human.beta" = [-1.0]\n', "'human.beta' = -1 for model 'chefworld-4x3'"),
    ('"human.depth" = [1.5]\n', "depth must be an integer"),
    ('"human.beta" = []\n', "'human.beta' is an empty list"),
    ('"human.beta" = 2.0\n', "'human.beta' must be a list of values"),
    ('"human.beta" = [1.0, 1.0]\n', "'human.beta': 1.0 is listed more than once"),
    ('"tracker.rejuvenation" = ["move", "sometimes"]\n', "rejuvenation must be one of"),
    ('"tracker.move_growth" = [0.5]\n', "move_growth must be a number ≥ 1"),
    ('"game.num_dishes" = [3]\n', "[game] section of model 'chefworld-4x3'"),
    ('"game.env" = ["gridworld-v0"]\n', "'game.env' cannot be swept"),
    ('"run.steps" = [5]\n', "give the number of steps once"),
])
def test_bad_grid_keys_and_values_name_file_and_key(tmp_path, change, message):
    if change.startswith("bogus"):  # a top-level key goes before [grid]
        text = change + SPEC
    elif change.startswith('"human.beta"'):  # replaces the spec's own human.beta
        text = SPEC.replace('"human.beta" = [1.0, 5.0]\n', "") + change
    else:  # one more key at the end of [grid]
        text = SPEC + change
    p = _write(tmp_path, text)
    with pytest.raises(SweepSpecError) as exc:
        load_sweep(p)
    assert str(exc.value).startswith(f"{p}: "), exc.value
    assert message in str(exc.value), exc.value


@pytest.mark.parametrize("text, message", [
    ("seeds = 2\n", "needs a [grid] table"),
    ("[grid]\nalgo = ['pfhdp']\n", "[grid] needs a 'model' key"),
    ("[grid]\nmodel = []\n", "'model' is an empty list"),
    ("[grid]\nmodel = ['no-such-model']\n", "'model' 'no-such-model': no model named"),
    ("[grid]\nmodel = ['chefworld-4x3']\nalgo = ['pfhdp', 'magic']\n",
     "unknown algorithm 'magic'"),
    ("seeds = 0\n[grid]\nmodel = ['chefworld-4x3']\n", "seeds must be a number of seeds ≥ 1"),
    ("seeds = [1, 1]\n[grid]\nmodel = ['chefworld-4x3']\n", "seeds: [1] listed more than once"),
    ("seeds = [0.5]\n[grid]\nmodel = ['chefworld-4x3']\n", "seeds: 0.5 is not a seed"),
    ("steps = 0\n[grid]\nmodel = ['chefworld-4x3']\n", "steps must be an integer ≥ 1"),
    ("[grid]\nmodel = ['chefworld-4x3']\n[resources]\ncpus = 1\n",
     "[resources] unknown key 'cpus'"),
    ("[grid]\nmodel = ['chefworld-4x3']\n[resources]\nnum_cpus = 0\n",
     "[resources] num_cpus must be a number > 0"),
    ("[grid\nmodel = 1\n", "not valid TOML"),
])
def test_bad_specs_name_file_and_key(tmp_path, text, message):
    p = _write(tmp_path, text)
    with pytest.raises(SweepSpecError) as exc:
        load_sweep(p)
    assert str(exc.value).startswith(f"{p}: ") and message in str(exc.value), exc.value


def test_bad_spec_on_the_command_line_is_one_line_and_writes_nothing(tmp_path, capsys):
    p = _write(tmp_path, SPEC + '"robot.soft_rationality" = [0.0]\n')
    assert main(["sweep", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"pfhdp: error: {p}: [grid] "
                                               "'robot.soft_rationality' = 0"), err
    assert not (tmp_path / "o").exists()
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "missing.toml" in capsys.readouterr().err


# ------------------------------------------------------------------ the run
def test_a_units_keys_reach_its_run(tiny):
    """The unit with human.beta = 5 is, byte for byte, the reproduce runner's unit with
    β = 5 (β_R follows β in both); N_b bounds the tracker's ESS."""
    spec, run = tiny
    cell = next(c for c in run.spec.cells if c.values == {
        "model": "chefworld-4x3", "algo": "pfhdp", "human.beta": 5.0,
        "tracker.num_particles": 30})
    direct = Unit("chefworld-4x3", "pfhdp", 6, beta=5.0,
                  overrides=(("tracker.num_particles", 30),))
    rows = runner.run_unit(direct, [0, 1])
    path = runner.unit_path(run.folder, cell.unit, [0, 1])
    assert path.read_bytes() == runner.unit_csv(rows)
    for c, d in zip(run.spec.cells, run.data):
        if c.values["algo"] == "pfhdp":
            n = c.values["tracker.num_particles"]
            assert float(d["ess"].max()) <= n + 1e-6
            if n == 30:  # more than 7 particles really were there
                assert float(d["ess"][:, 0].min()) > 7


def test_tables_summarise_the_unit_files(tiny):
    spec, run = tiny
    out = run.folder
    steps = _rows(out / "steps.csv")
    assert len(steps) == 8 * 6
    summary = _rows(out / "summary.csv")
    assert len(summary) == 8
    assert list(summary[0])[:6] == ["unit", "model", "algo", "human.beta",
                                    "tracker.num_particles", "beta"]
    for c, s in zip(run.spec.cells, summary):
        unit_file = runner.unit_path(out, c.unit, [0, 1])
        assert s["unit"] == unit_file.stem and s["algo"] == c.values["algo"]
        per_seed = _rows(unit_file)
        for t in (0, 5):
            vals = [float(r["belief_true"]) for r in per_seed if int(r["step"]) == t]
            row = next(r for r in steps if r["unit"] == s["unit"] and int(r["step"]) == t)
            assert math.isclose(float(row["belief_true_mean"]), statistics.mean(vals),
                                rel_tol=1e-5)
            assert math.isclose(float(row["belief_true_se"]),
                                statistics.stdev(vals) / math.sqrt(2), rel_tol=1e-5,
                                abs_tol=1e-7)
        finals = [float(r["belief_true"]) for r in per_seed if int(r["step"]) == 5]
        assert math.isclose(float(s["final_belief_true_mean"]), statistics.mean(finals),
                            rel_tol=1e-5)
        assert float(s["beta"]) == c.values["human.beta"]
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import json

    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["spec"] == spec.read_text() and len(manifest["units"]) == 8
    assert set(manifest["model_files"]) == {"chefworld-4x3"}


class _Stop(Exception):
    pass


def test_stopped_sweep_resumes_without_redoing_units(tmp_path, tiny):
    spec, full = tiny
    done = []

    def stop_after_three(unit, path):
        done.append(path)
        if len(done) == 3:
            raise _Stop

    part = tmp_path / "part"
    with pytest.raises(_Stop):
        sweep(spec, out=part, progress=False, on_unit_done=stop_after_three)
    assert not (part / "summary.csv").exists()
    stamps = {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in done}
    run = sweep(spec, out=part, progress=False)
    assert len(run.reused) == 3 and len(run.computed) == 5
    assert {runner.unit_path(part, u, [0, 1]) for u in run.reused} == set(done)
    for p, stamp in stamps.items():
        assert (p.stat().st_mtime_ns, p.stat().st_ino) == stamp
    again = sweep(spec, out=part, progress=False)
    assert again.computed == [] and len(again.reused) == 8
    a, b = _result_files(full.folder), _result_files(part)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)


def test_a_failing_unit_keeps_the_others(tmp_path, monkeypatch):
    spec = _write(tmp_path, SPEC.replace('algo = ["pfhdp", "oracle"]', 'algo = ["oracle"]'))
    real = runner.simulate

    def fail_for_beta5(agents, **kw):
        if float(agents.human.beta) == 5.0:
            raise ValueError("this unit cannot run")
        return real(agents, **kw)

    monkeypatch.setattr(runner, "simulate", fail_for_beta5)
    out = tmp_path / "o"
    with pytest.raises(runner.UnitsFailed) as exc:
        sweep(spec, out=out, progress=False)
    msg = str(exc.value)
    assert msg.startswith("2 of 4 units failed") and "human.beta=5" in msg
    assert "ValueError: this unit cannot run" in msg
    assert len(list((out / "units").glob("*.csv"))) == 2
    monkeypatch.setattr(runner, "simulate", real)
    run = sweep(spec, out=out, progress=False)
    assert len(run.reused) == 2 and len(run.computed) == 2


def test_a_sweep_on_another_device_gets_its_own_unit_files(tmp_path):
    # as tests/test_reproduce.py: the executor's device is only what the hash sees (the
    # units compute on the CPU); a CPU sweep in the same folder reuses none of its files
    import torch

    spec = _write(tmp_path, SPEC.replace('algo = ["pfhdp", "oracle"]', 'algo = ["oracle"]')
                  .replace("tracker.num_particles = [7, 30]", ""))
    ex = runner.LocalExecutor()
    ex.device = torch.device("cuda", 0)
    out = tmp_path / "o"
    assert len(sweep(spec, out=out, executor=ex, progress=False).computed) == 2
    cells = load_sweep(spec).cells
    assert set((out / "units").glob("*.csv")) == {
        runner.unit_path(out, c.unit, [0, 1], ex.device) for c in cells}
    assert len(sweep(spec, out=out, progress=False).computed) == 2


def test_cli_sweep_and_reuse(tmp_path, capsys):
    spec = _write(tmp_path, SPEC.replace('algo = ["pfhdp", "oracle"]', 'algo = ["oracle"]'))
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "sweep tiny: 4 units run, 0 reused" in text and "plateau b_R(θ̂)" in text
    assert main(["sweep", str(spec), "--out", str(out), "--no-progress"]) == 0
    assert "0 units run, 4 reused" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--address", "127.0.0.1:1"], "--address needs --executor ray"),
    (["--workers", "2"], "--workers needs --executor ray"),
    (["--task-cpus", "2"], "--task-cpus needs --executor ray"),
    (["--executor", "ray", "--address", "127.0.0.1:1", "--workers", "2"],
     "--workers sizes a local Ray runtime"),
])
def test_executor_flag_messages(tmp_path, capsys, args, message):
    spec = _write(tmp_path)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_missing_ray_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    spec = _write(tmp_path)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--executor", "ray"]) == 2
    err = capsys.readouterr().err
    assert "pip install 'pfhdp-torch[ray]'" in err and len(err.strip().splitlines()) == 1


def test_ctrl_c_in_sweep_keeps_finished_units(tmp_path):
    spec = _write(tmp_path, SPEC.replace("steps = 6", "steps = 150")
                  .replace('algo = ["pfhdp", "oracle"]', 'algo = ["pfhdp"]'))
    # interrupted once the first unit is written (the bar counts finished units)
    rc, text = _interrupted(["sweep", str(spec), "--out", "o"], tmp_path, b"1/4 units")
    assert rc == 130
    _one_line(text)
    out = tmp_path / "o"
    assert not list(out.rglob("*.tmp")) and not (out / "summary.csv").exists()
    cells = load_sweep(spec).cells
    states = [runner.verify_unit(runner.unit_path(out, c.unit, [0, 1]), c.unit, [0, 1])
              for c in cells]
    assert set(states) <= {None, "missing"}  # whatever was written is complete
    assert 1 <= states.count(None) < 4  # the finished units are kept
