"""`pfhdp reproduce`: the smoke reproduction of every figure, resumption (a killed and
resumed run is byte-identical to an uninterrupted one and recomputes nothing finished),
unit hashing, the claims rules and the command line."""

from __future__ import annotations

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from pfhdp_torch import load_model
from pfhdp_torch.cli import main
from pfhdp_torch.experiments import (
    FIGURE_NAMES,
    Unit,
    figures,
    random_initial_guess,
    reproduce,
    unit_path,
)
from pfhdp_torch.experiments import runner as runner_mod
from pfhdp_torch.metrics import convergence_step

#: files that record wall-clock time, not results
TIMING = ("timings.json", ".time.json")


def _result_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and not p.name.endswith(TIMING)}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    runs = reproduce("all", out=out, seeds=2, smoke=True, progress=False)
    return out, runs


def test_smoke_reproduction_writes_every_figure(smoke):
    out, runs = smoke
    assert list(runs) == list(FIGURE_NAMES)
    specs = figures(smoke=True)
    for name in FIGURE_NAMES:
        folder = out / name
        for f in ("metrics.csv", "summary.json", "manifest.json", "figure.png", "timings.json"):
            assert (folder / f).is_file(), (name, f)
        assert (folder / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        manifest = json.loads((folder / "manifest.json").read_text())
        assert manifest["seeds"] == [0, 1] and manifest["smoke"] is True
        assert set(manifest["versions"]) >= {"torch", "pyro-ppl", "numpy", "python"}
        assert "commit" in manifest["git"]
        assert len(manifest["units"]) == len(specs[name].units)
        for u in manifest["units"]:  # the listed hashes are those of the unit files
            assert hashlib.sha256((folder / u["file"]).read_bytes()).hexdigest() == u["sha256"]
        with open(folder / "metrics.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == sum(2 * u.steps for u in specs[name].units)
        assert {r["algo"] for r in rows} == {u.algo for u in specs[name].units}
        assert {int(r["seed"]) for r in rows} == {0, 1}
    # shared units are computed once: 2a is a slice of 2b, 4b the same runs as 4a
    assert len(runs["2b"].reused) == len(runs["2a"].computed) == 6
    assert runs["4b"].computed == [] and len(runs["4b"].reused) == 4
    claims = (out / "claims.md").read_text().splitlines()
    assert len(claims) == 2 + 9 + 2 and claims[-1].startswith("Verdict rule: ")
    verdicts = {c["id"]: c["verdict"] for c in json.loads((out / "claims.json").read_text())}
    assert set(verdicts.values()) <= {"agree", "disagree", "inconclusive", "not run"}
    assert verdicts["2b-pfhdp-large"] == "not run"  # smoke sizes lack the large scales


def test_metrics_have_the_paper_protocol(smoke):
    out, runs = smoke
    ab = runs["4a"]
    assert sorted(d.beta for d in ab.data) == [0.5, 1.0, 5.0, 10.0]
    assert all(d.unit.init == "random-guess" and d.unit.algo == "pfhdp" for d in ab.data)
    for d in runs["2b"].data:
        assert d["belief_true"].shape == (2, 12)
        assert ((d["belief_true"] >= 0) & (d["belief_true"] <= 1)).all()
        torch.testing.assert_close(d["cumulative_reward"], d["reward"].cumsum(1), rtol=1e-5,
                                   atol=1e-4)
    odec = next(d for d in runs["2a"].data if d.unit.algo == "odec-airl")
    assert torch.isnan(odec["discrepancy"]).all()  # that human holds no estimate of b_R
    oracle = next(d for d in runs["2a"].data if d.unit.algo == "oracle")
    assert (oracle["discrepancy"] == 0).all()


class _Stop(Exception):
    pass


def test_killed_and_resumed_run_is_byte_identical(tmp_path):
    names = ["2a", "4b"]
    full, part = tmp_path / "full", tmp_path / "part"
    reproduce(names, out=full, seeds=2, smoke=True, progress=False)

    done: list[Path] = []

    def stop_after_three(unit, path):
        done.append(path)
        if len(done) == 3:
            raise _Stop  # the process dies right after its third unit file

    with pytest.raises(_Stop):
        reproduce(names, out=part, seeds=2, smoke=True, progress=False,
                  on_unit_done=stop_after_three)
    assert not (part / "2a" / "metrics.csv").exists()  # the figure was never assembled
    stamps = {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in done}
    # a kill in the middle of a write leaves only a temporary file behind
    (part / "units" / ".half-written.csv.abc123.tmp").write_text("seed,step\n0,")
    runs = reproduce(names, out=part, seeds=2, smoke=True, progress=False)
    assert [u.key for u in runs["2a"].reused] == [runner_mod_key(p) for p in done]
    assert len(runs["2a"].computed) == 3 and len(runs["4b"].computed) == 4
    for p, stamp in stamps.items():  # nothing finished was recomputed
        assert (p.stat().st_mtime_ns, p.stat().st_ino) == stamp
    assert not list(part.rglob("*.tmp"))
    a, b = _result_files(full), _result_files(part)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name] == b[name], name


def runner_mod_key(path: Path) -> str:
    """The unit key of a unit file name ``<key>-<hash>.csv``."""
    return path.name.rsplit("-", 1)[0]


@pytest.mark.slow
def test_sigkilled_run_resumes_byte_identically(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    cmd = [sys.executable, "-m", "pfhdp_torch.cli", "reproduce", "--figure", "2b", "--smoke",
           "--out"]
    subprocess.run([*cmd, str(full), "--no-progress"], check=True, capture_output=True)
    proc = subprocess.Popen([*cmd, str(part), "--no-progress"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((part / "units").glob("*.csv"))) < 4:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = list((part / "units").glob("*.csv"))
    assert 4 <= len(finished) < 12
    for p in finished:  # every file present is complete
        assert len(p.read_text().splitlines()) == 1 + 2 * 12
    subprocess.run([*cmd, str(part), "--no-progress"], check=True, capture_output=True)
    a, b = _result_files(full), _result_files(part)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)


def test_unit_files_depend_on_everything_that_changes_numbers(tmp_path):
    u = Unit("chefworld-4x3", "pfhdp", 12)
    p = unit_path(tmp_path, u, [0, 1])
    assert p == unit_path(tmp_path, Unit("chefworld-4x3", "pfhdp", 12), [0, 1])
    others = [unit_path(tmp_path, u, [0, 1, 2]), unit_path(tmp_path, u, [1, 0]),
              unit_path(tmp_path, Unit("chefworld-4x3", "pfhdp", 13), [0, 1]),
              unit_path(tmp_path, Unit("chefworld-4x3", "pfhdp", 12, beta=2.0), [0, 1]),
              unit_path(tmp_path, Unit("chefworld-4x3", "ecirl", 12), [0, 1]),
              unit_path(tmp_path, Unit("chefworld-4x3", "pfhdp", 12, init="random-guess"),
                        [0, 1])]
    assert len({p, *others}) == 7
    # a run with other seeds in the same folder reuses nothing
    reproduce(["4a"], out=tmp_path, seeds=1, smoke=True, progress=False)
    runs = reproduce(["4a"], out=tmp_path, seeds=[0, 1], smoke=True, progress=False)
    assert len(runs["4a"].computed) == 4


def test_unit_files_depend_on_the_model_files_contents(tmp_path):
    # a unit of a model file: editing the file (not its name) gives the unit another file,
    # so a run after the edit recomputes it instead of reusing numbers of the old model
    model = tmp_path / "mine.toml"
    text = load_model("chefworld-4x3").to_toml()
    model.write_text(text)
    u = Unit(str(model), "oracle", 4)
    before = unit_path(tmp_path, u, [0, 1])
    assert "\n[human]\nbeta = 1.0\n" in text
    model.write_text(text.replace("\n[human]\nbeta = 1.0\n", "\n[human]\nbeta = 2.5\n"))
    assert load_model(str(model)).human.beta == 2.5
    assert unit_path(tmp_path, u, [0, 1]) != before
    model.write_text(text)
    assert unit_path(tmp_path, u, [0, 1]) == before


def test_units_computed_on_another_device_get_their_own_files(tmp_path):
    # units computed on an accelerator hash its type into their files; the executor's
    # device below is only what the hash sees (it computes on the CPU), so a CPU run in the
    # same folder reuses none of them, and the claims read the device's files
    ex = runner_mod.LocalExecutor()
    ex.device = torch.device("cuda", 0)
    fig = figures(smoke=True)["4b"]
    first = reproduce(["4b"], out=tmp_path, seeds=1, smoke=True, progress=False, executor=ex)
    assert len(first["4b"].computed) == 4
    files = set((tmp_path / "units").glob("*.csv"))
    assert files == {unit_path(tmp_path, u, [0], ex.device) for u in fig.units}
    verdicts = {c["id"]: c["verdict"]
                for c in json.loads((tmp_path / "claims.json").read_text())}
    assert verdicts["4b-5-vs-10"] != "not run"
    again = reproduce(["4b"], out=tmp_path, seeds=1, smoke=True, progress=False)
    assert len(again["4b"].computed) == 4


def test_ablation_units_use_a_random_guess_and_a_uniform_robot(monkeypatch):
    seen = {}

    def fake_simulate(agents, **kwargs):
        seen.update(kwargs, tracker=agents.tracker)
        raise _Stop

    monkeypatch.setattr(runner_mod, "simulate", fake_simulate)
    with pytest.raises(_Stop):
        runner_mod.run_unit(Unit("chefworld-4x3", "pfhdp", 5, beta=5.0, init="random-guess"),
                            [3, 4])
    torch.testing.assert_close(seen["initial_belief"], torch.full((4,), 0.25))
    guess = seen["human_initial_guess"]
    torch.testing.assert_close(guess, torch.stack([random_initial_guess(3, 4),
                                                   random_initial_guess(4, 4)]))
    assert seen["tracker"].prior_concentration == 200.0


def test_random_initial_guess_is_on_the_simplex_and_per_seed():
    torch.manual_seed(0)
    a = random_initial_guess(7, 5)
    torch.manual_seed(1)
    assert torch.equal(a, random_initial_guess(7, 5))  # independent of the global RNG
    assert not torch.equal(a, random_initial_guess(8, 5))
    assert (a > 0).all() and abs(float(a.sum()) - 1) < 1e-6


def test_convergence_step_band_is_relative_to_range():
    t = torch.arange(300, dtype=torch.float64)
    decay = 0.6 * torch.exp(-t / 20)  # falls to a plateau of ≈ 0: the band is 5 % of the range
    step = convergence_step(decay)
    assert step is not None and 50 <= step <= 70  # 0.6 e^{−t/20} < 0.03 from t ≈ 60
    rise = 0.9 - 0.65 * torch.exp(-t / 30)  # plateau ≥ range: 5 % of the plateau
    band = 0.05 * float(rise[-30:].mean())
    assert convergence_step(rise) == int(((rise - rise[-30:].mean()).abs() > band).nonzero()[-1]) + 1
    wiggle = 0.5 + 0.3 * torch.sin(t)
    assert convergence_step(wiggle) is None


def test_cli_reproduce(tmp_path, capsys):
    assert main(["reproduce", "--figure", "4b", "--smoke", "--out", str(tmp_path),
                 "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "Fig. 4b: 4 units run, 0 reused" in out and "claims" in out
    assert (tmp_path / "4b" / "figure.png").is_file()
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--figure", "5c", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "pfhdp: error" in capsys.readouterr().err
