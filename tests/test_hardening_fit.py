"""The fitting and comparison side under hostile-but-fair use (``fit-beta``, ``compare``,
``reproduce``, ``sweep``): outputs checked before anything is computed and never an input,
a re-fit that replaces the earlier fit's files as a set, staging on each destination's
file system, a MAP inside its own interval, trackers that hold at high β, SIGTERM like
Ctrl-C, strict JSON and messages that name the place."""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.envs.maze import boltzmann_walks, random_layout
from pfhdp_torch.inference import TraceSet, write_traces


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("pfhdp: error:"), err
    return err[0]


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def mazes(tmp_path_factory):
    """Two small mazes (depth 0: the exact path, no tracker), their model folder and a
    trace file of 8 walks each; a trace file of the first maze alone."""
    d = tmp_path_factory.mktemp("mazes")
    g = torch.Generator().manual_seed(3)
    games, trs = {}, []
    (d / "models").mkdir()
    for m in range(2):
        name = f"m{m}"
        cfg = parse_model({"name": name, "game": {
            "env": "maze-v0", "layout": random_layout(6, 6, seed=m), "slip": 0.1,
            "wall_moves": "stay"},  # the reading these checks were sized on
            "human": {"depth": 0}})
        (d / "models" / f"{name}.toml").write_text(cfg.to_toml())
        games[name] = cfg.build_game(torch.float64)
        trs += boltzmann_walks(games[name], 1.0, depth=0, num_walks=8, max_steps=20,
                               generator=g, model=name, prefix=f"{name}-", person=f"p{m}")
    ts = TraceSet(trs, games=games)
    both = write_traces(d / "t.jsonl", ts)
    one = write_traces(d / "m0.jsonl", ts.subset([i for i, k in enumerate(ts.game_keys)
                                                  if k == "m0"]))
    return {"dir": d, "models": d / "models", "both": both, "one": one}


def _fit(mazes, out, *extra, traces=None):
    return main(["fit-beta", str(traces or mazes["both"]), "--models", str(mazes["models"]),
                 "--method", "grid", "--grid-size", "21", "--no-progress", "--out", str(out),
                 *extra])


@pytest.fixture(scope="module")
def fits(mazes, tmp_path_factory):
    """Two fit folders with loo.nc (depth 0 and depth 1 read of the same traces)."""
    d = tmp_path_factory.mktemp("fits")
    assert _fit(mazes, d / "d0", "--loo", "--depth", "0") == 0
    assert _fit(mazes, d / "d1", "--loo", "--depth", "1") == 0
    return d / "d0", d / "d1"


def _snapshot(*folders) -> dict:
    return {p: p.read_bytes() for f in folders for p in sorted(Path(f).iterdir())
            if p.is_file()}


# ------------------------------------------------- 1: compare's output paths
@pytest.mark.parametrize("flag, target", [("--plot", "loo.nc"), ("--json", "fit.json"),
                                          ("--plot", "fitted-model-m0.toml")])
def test_compare_never_overwrites_a_fit(fits, capsys, monkeypatch, flag, target):
    import pfhdp_torch.inference.compare as compare

    monkeypatch.setattr(compare, "compare_fits", lambda *a, **k: pytest.fail("computed"))
    d0, d1 = fits
    before = _snapshot(d0, d1)
    assert main(["compare", str(d0), str(d1), flag, str(d1 / target)]) == 2
    msg = _err(capsys)
    assert f"{flag} '{d1 / target}' would overwrite the file {d1 / target}" in msg
    assert capsys.readouterr().out == ""  # refused before the table
    assert _snapshot(d0, d1) == before


def test_compare_output_problems_come_first(fits, tmp_path, capsys, monkeypatch):
    import pfhdp_torch.inference.compare as compare

    monkeypatch.setattr(compare, "compare_fits", lambda *a, **k: pytest.fail("computed"))
    d0, d1 = fits
    args = ["compare", str(d0), str(d1)]
    assert main([*args, "--plot", "/proc/x.png"]) == 2
    assert "--plot '/proc/x.png': cannot write" in _err(capsys)
    assert main([*args, "--json", str(tmp_path)]) == 2
    assert "--json" in (msg := _err(capsys)) and "is a folder" in msg
    same = str(tmp_path / "c.out")
    assert main([*args, "--plot", same, "--json", same]) == 2
    assert "would overwrite the --json file" in _err(capsys)
    assert main([*args, "--labels", "a", "a"]) == 2
    assert "--labels names 'a' more than once" in _err(capsys)
    assert list(tmp_path.iterdir()) == []


def test_compare_without_plot_writes_nothing(fits, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "compare.png").write_bytes(b"mine")
    d0, d1 = fits
    assert main(["compare", str(d0), str(d1)]) == 0
    assert "PSIS-LOO over 16 traces" in capsys.readouterr().out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["compare.png"]
    assert (tmp_path / "compare.png").read_bytes() == b"mine"
    assert main(["compare", str(d0), str(d1), "--plot", "c.png", "--json", "c.json"]) == 0
    assert (tmp_path / "c.png").stat().st_size > 0
    table = json.loads((tmp_path / "c.json").read_text())  # strict JSON
    assert set(table) == {"d0", "d1"}


# ------------------------------------------------- 2: a re-fit replaces the set
def test_refit_replaces_the_earlier_fits_files(mazes, tmp_path, capsys):
    out = tmp_path / "fit"
    assert _fit(mazes, out, "--loo", "--plot", "--depth", "0") == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "fit.json", "fitted-model-m0.toml", "fitted-model-m1.toml", "loo.nc", "posterior.png"]
    # depth 1, no --loo, no --plot, one game: nothing of the first fit is left
    rc = main(["fit-beta", str(mazes["one"]), "--model", str(mazes["models"] / "m0.toml"),
               "--method", "grid", "--grid-size", "21", "--depth", "1", "--no-progress",
               "--out", str(out)])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["fit.json", "fitted-model.toml"]
    assert json.loads((out / "fit.json").read_text())["settings"]["depth"] == 1
    capsys.readouterr()
    assert main(["compare", str(out), str(out)]) == 2
    assert "no loo.nc (fit it with pfhdp fit-beta … --loo)" in _err(capsys)


def test_refit_never_removes_its_own_input(mazes, tmp_path, capsys):
    out = tmp_path / "fit"
    assert _fit(mazes, out) == 0
    model = out / "fitted-model-m0.toml"  # the user's model file under a fit's file name
    model.write_bytes((mazes["models"] / "m0.toml").read_bytes())
    before = _snapshot(out)
    # a one-game fit writes fitted-model.toml and would remove fitted-model-m0.toml
    rc = main(["fit-beta", str(mazes["one"]), "--model", str(model), "--method", "grid",
               "--grid-size", "21", "--no-progress", "--out", str(out)])
    assert rc == 2
    assert f"--out '{model}' would overwrite the model file {model}" in _err(capsys)
    assert _snapshot(out) == before


# ------------------------------------------------- 5: staging on each file system
def test_outputs_are_staged_on_their_own_file_system(tmp_path, monkeypatch):
    """``--traces`` on another file system that is full: the traces fail while they are
    staged there, before any file is renamed into --out (copying them across at the end
    would have replaced --out first)."""
    if not Path("/dev/shm").is_dir() or os.stat("/dev/shm").st_dev == tmp_path.stat().st_dev:
        pytest.skip("needs /dev/shm on another file system")
    other = Path(tempfile.mkdtemp(dir="/dev/shm"))
    try:
        full = os.stat(other).st_dev
        real_write = sys.modules["pfhdp_torch.inference.traces"].write_traces
        real_copy = shutil.copyfile

        def on_full(path):
            return os.stat(Path(path).parent).st_dev == full

        def write(path, *a, **k):
            if on_full(path):
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_write(path, *a, **k)

        def copy(src, dst, *a, **k):
            if on_full(dst):
                raise OSError(errno.ENOSPC, "No space left on device")
            return real_copy(src, dst, *a, **k)

        monkeypatch.setattr("pfhdp_torch.inference.traces.write_traces", write)
        monkeypatch.setattr(shutil, "copyfile", copy)
        out = tmp_path / "run"
        rc = main(["simulate", "chefworld-4x3", "--steps", "4", "--seeds", "1",
                   "--no-progress", "--out", str(out), "--traces", str(other / "t.jsonl")])
        assert rc == 2
        assert not out.exists() and list(tmp_path.iterdir()) == []
        assert list(other.iterdir()) == []  # no staging folder left there either
    finally:
        shutil.rmtree(other, ignore_errors=True)


def test_a_full_disk_names_the_output_file(tmp_path, capsys, monkeypatch):
    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(sys.modules["pfhdp_torch.simulate"], "write_csv", full)
    out = tmp_path / "run"
    assert main(["simulate", "chefworld-4x3", "--steps", "3", "--seeds", "1",
                 "--no-progress", "--out", str(out)]) == 2
    assert _err(capsys) == (f"pfhdp: error: cannot write '{out / 'metrics.csv'}': "
                            "No space left on device")
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------- 4: trackers at high β
@pytest.mark.parametrize("beta", ["1e3", "1e6"])
def test_simulate_at_high_beta_keeps_its_particles(tmp_path, beta):
    out = tmp_path / "run"
    assert main(["simulate", "chefworld-4x3", "--beta", beta, "--steps", "12", "--seeds", "3",
                 "--no-progress", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["final_belief_true"]["mean"] > 0.9


def test_concentrated_particles_at_high_beta_plan_as_one_belief():
    """The depth-1 planner's many-belief path (a particle set) gives the numbers of its
    one-belief path at a belief concentrated on one θ at β = 100, where Z underflows: the
    soft robot's λ_R / Z overflowed to inf there and U · inf gave NaN utilities."""
    from pfhdp_torch.config import load_model
    from pfhdp_torch.simulate import build_agents

    agents = build_agents(load_model("chefworld-4x3"), algo="pfhdp", beta=100.0)
    robot = agents.robot
    b = torch.tensor([1.0, 0.0, 0.0, 2.7e-38])
    s = torch.tensor([20])
    with torch.no_grad():
        one = robot.planner.evaluate_grouped(s, b.view(1, 1, 4), robot.beta_r)
        many = robot.planner.evaluate_grouped(s, b.expand(1, 8, 4).contiguous(), robot.beta_r)
    # log π_H = β (Q − log Σ e^{βQ}/β) carries β = 100 times Q's float32 round-off
    for name, tol in (("util", 1e-5), ("w", 1e-5), ("log_pi_h", 100 * 1e-6)):
        x, y = getattr(many, name), getattr(one, name)
        assert bool(torch.isfinite(x).all()), name
        torch.testing.assert_close(x, y.expand_as(x), rtol=1e-5, atol=tol)


# ------------------------------------------------- 3: a MAP inside its own interval
@pytest.mark.slow
def test_map_point_is_the_centre_of_its_interval_and_skew_is_noted(tmp_path):
    """The issue's case (ChefWorld 4 × 3, 2 traces × 8 steps at β = 2): the MAP reported
    β = 0.3765 (the mode of the β density) with the Laplace interval 0.5686–8.355 in log
    β around another point. Now the point is the log-β mode, the centre of its interval,
    and the skewed posterior is noted."""
    from pfhdp_torch import fit_beta, load_model, read_traces

    traces = tmp_path / "tiny.jsonl"
    assert main(["simulate", "chefworld-4x3", "--beta", "2", "--steps", "8", "--seeds", "2",
                 "--no-progress", "--out", str(tmp_path / "sim"), "--traces",
                 str(traces)]) == 0
    cfg = load_model("chefworld-4x3")
    res = fit_beta(read_traces(traces, cfg.build_game()), cfg, method="map")
    assert res.beta_lo < res.beta < res.beta_hi
    assert res.beta == pytest.approx((res.beta_lo * res.beta_hi) ** 0.5, rel=1e-9)
    assert any("far from Gaussian" in n for n in res.notes), res.notes
    if any("no mode of the log-β density" in n for n in res.notes):
        # Newton found no log-β mode from the β-density mode: the point and interval are
        # at the β-density mode, and the note says so
        assert res.diagnostics["beta_density_mode"] == res.beta
    else:
        assert res.diagnostics["beta_density_mode"] < res.beta


@pytest.mark.parametrize("walks", [1, 8])
def test_map_point_is_the_centre_of_its_interval_on_the_exact_path(mazes, walks):
    """The point is the log-β mode, the centre (in log β) of its Laplace interval; with one
    walk of 4 moves the posterior is skewed and a note says so, with 8 walks it is not and
    the Laplace interval is within 15 % of the exact (grid) one."""
    from pfhdp_torch import fit_beta
    from pfhdp_torch.inference.datasets import load_dataset

    data = load_dataset([mazes["one"]], models_dir=mazes["models"])
    ts = data.traces.subset(range(walks))
    res = fit_beta(ts, data.configs, method="map")
    assert res.beta_lo < res.beta < res.beta_hi
    assert res.beta == pytest.approx((res.beta_lo * res.beta_hi) ** 0.5, rel=1e-9)
    skewed = any("far from Gaussian" in n for n in res.notes)
    assert skewed == (walks == 1), res.notes
    if not skewed:
        grid = fit_beta(ts, data.configs, method="grid")
        assert res.beta_lo == pytest.approx(grid.beta_lo, rel=0.15)
        assert res.beta_hi == pytest.approx(grid.beta_hi, rel=0.15)


@pytest.fixture(scope="module")
def high_beta_traces(tmp_path_factory):
    """Traces of 2 episodes × 6 steps simulated at β = 10³ and at β = 10⁶."""
    d = tmp_path_factory.mktemp("high")
    files = {}
    for beta in ("1e3", "1e6"):
        files[beta] = d / f"t{beta}.jsonl"
        assert main(["simulate", "chefworld-4x3", "--beta", beta, "--steps", "6", "--seeds",
                     "2", "--no-progress", "--out", str(d / beta), "--traces",
                     str(files[beta])]) == 0
    return files


@pytest.mark.parametrize("method", ["grid", pytest.param("nuts", marks=pytest.mark.slow)])
@pytest.mark.parametrize("beta", ["1e3", "1e6"])
def test_share_beta_fits_at_high_beta(high_beta_traces, method, beta):
    """--share-beta runs the tracker at every β of the fit (β_R = β): at β = 10³ and 10⁶
    (prior centred there) it keeps its particles and the estimate is finite, near the
    prior's centre or above (every action is optimal: the likelihood rises with β)."""
    import math
    import warnings

    from pfhdp_torch import RationalityUnidentifiedWarning, fit_beta, load_model, read_traces

    cfg = load_model("chefworld-4x3")
    ts = read_traces(high_beta_traces[beta], cfg.build_game())
    kw = {"grid_size": 9} if method == "grid" else {"num_warmup": 3, "num_samples": 4,
                                                     "num_chains": 1}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RationalityUnidentifiedWarning)
        res = fit_beta(ts, cfg, method=method, share_beta=True, num_particles=10,
                       prior_loc=math.log(float(beta)), prior_scale=0.5, **kw)
    assert math.isfinite(res.beta) and res.beta > 0.2 * float(beta)
    assert 0 < res.beta_lo <= res.beta <= res.beta_hi < math.inf


# ------------------------------------------------- 9: SIGTERM like Ctrl-C
def test_sigterm_in_fit_beta(tmp_path, mazes):
    from test_hardening import _interrupted, _one_line

    rc, text = _interrupted(["fit-beta", str(mazes["both"]), "--models", str(mazes["models"]),
                             "--method", "svi", "--per-person", "--steps", "100000",
                             "--out", "fit"], tmp_path, b"fit-beta svi", sig=signal.SIGTERM)
    assert rc == 143
    _one_line(text, "pfhdp: terminated")
    assert list(tmp_path.iterdir()) == []


def test_sigterm_while_writing_removes_the_staging_folder(tmp_path):
    """SIGTERM while an output is half-written in its staging folder: one line, exit code
    143 and nothing left (the default action killed the process and left the folder)."""
    import subprocess
    import time

    script = tmp_path / "slow_write.py"
    script.write_text(
        "import sys, time\n"
        "import pfhdp_torch.simulate\n"
        "mod = sys.modules['pfhdp_torch.simulate']\n"
        "def slow(path, rows):\n"
        "    path.write_text('half a file')\n"
        "    print('writing', file=sys.stderr, flush=True)\n"
        "    time.sleep(120)\n"
        "mod.write_csv = slow\n"
        "from pfhdp_torch.cli import main\n"
        "sys.exit(main(['simulate', 'chefworld-4x3', '--steps', '2', '--seeds', '1',\n"
        "               '--no-progress', '--out', 'run']))\n")
    work = tmp_path / "work"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.Popen([sys.executable, str(script)], cwd=work, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr.readline().strip() == "writing"
        assert [p.name.startswith(".") for p in work.iterdir()] == [True]  # the staging
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        rest = proc.stderr.read()
        assert proc.wait(timeout=60) == 143
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()
    assert rest.strip().splitlines() == ["pfhdp: terminated"], rest
    assert list(work.iterdir()) == []


# ------------------------------------------------- 8: records that do not lie
def _strict_json(path: Path):
    def bad(name):
        raise ValueError(f"{path}: {name} is not JSON")

    return json.loads(path.read_text(), parse_constant=bad)


def test_nuts_with_one_chain_writes_strict_json(mazes, tmp_path):
    out = tmp_path / "fit"
    assert main(["fit-beta", str(mazes["one"]), "--models", str(mazes["models"]), "--method",
                 "nuts", "--num-chains", "1", "--num-warmup", "10", "--num-samples", "4",
                 "--no-progress", "--out", str(out)]) == 0
    fit = _strict_json(out / "fit.json")
    assert fit["diagnostics"]["r_hat"] is None
    assert any("R̂ needs at least 2 chains" in n for n in fit["notes"])


def test_json_files_are_strict():
    from pfhdp_torch.outputs import json_bytes

    text = json_bytes({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -float("inf")}})
    assert json.loads(text, parse_constant=pytest.fail) == {"a": None, "b": [1.0, None],
                                                            "c": {"d": None}}


def test_nuts_with_fewer_than_four_draws_is_refused_up_front(mazes, tmp_path, capsys,
                                                           monkeypatch):
    import pfhdp_torch.inference.fit as fit_mod
    from pfhdp_torch import FitError, fit_beta
    from pfhdp_torch.inference.datasets import load_dataset

    with pytest.raises(SystemExit) as exc:
        main(["fit-beta", str(mazes["one"]), "--models", str(mazes["models"]), "--method",
              "nuts", "--num-samples", "3", "--out", str(tmp_path / "f")])
    assert exc.value.code == 2
    assert "argument --num-samples: NUTS needs at least 4 draws per chain" in _err(capsys)
    data = load_dataset([mazes["one"]], models_dir=mazes["models"])
    monkeypatch.setattr(fit_mod, "_fit", lambda *a, **k: pytest.fail("sampled"))
    with pytest.raises(FitError, match="NUTS needs at least 4 draws per chain"):
        fit_beta(data.traces, data.configs, method="nuts", num_samples=3)
    assert not (tmp_path / "f").exists()


def test_a_smoke_run_never_replaces_a_full_run(tmp_path, capsys, monkeypatch):
    import pfhdp_torch.experiments.runner as runner

    monkeypatch.setattr(runner, "run_units", lambda *a, **k: pytest.fail("computed"))
    out = tmp_path / "paper"
    (out / "2a").mkdir(parents=True)
    (out / "2a" / "manifest.json").write_text(json.dumps({"figure": "2a", "smoke": False}))
    (out / "claims.md").write_text("the full run's claims\n")
    before = _snapshot(out, out / "2a")
    assert main(["reproduce", "--figure", "4b", "--smoke", "--out", str(out)]) == 2
    msg = _err(capsys)
    assert f"'{out}' holds the full run of Fig. 2a" in msg and "--smoke" in msg
    with pytest.raises(ValueError, match="holds the full run of Fig. 2a"):
        runner.reproduce(["4b"], out=out, seeds=2, smoke=True, progress=False)
    assert _snapshot(out, out / "2a") == before


def test_smoke_notebooks_default_to_their_own_folder(monkeypatch):
    """The figure notebooks under SMOKE_TEST (without PFHDP_NOTEBOOK_OUT) write into another
    folder than their full runs."""
    repo = Path(__file__).resolve().parents[1]
    monkeypatch.delenv("PFHDP_NOTEBOOK_OUT", raising=False)
    for nb in sorted((repo / "notebooks").glob("fig*.ipynb")):
        cells = [c for c in json.loads(nb.read_text())["cells"] if c["cell_type"] == "code"]
        setup = "".join(cells[0]["source"]).replace(
            "from IPython.display import Image, Markdown, display\n", "")
        setup = setup.replace("from pfhdp_torch.experiments import figure_report, reproduce\n",
                              "")
        outs = {}
        for smoke in ("", "1"):
            monkeypatch.setenv("SMOKE_TEST", smoke)
            ns: dict = {}
            exec(compile(setup, str(nb), "exec"), ns)  # noqa: S102
            outs[smoke] = ns["OUT"]
        assert outs[""] != outs["1"], nb.name


def test_the_sweep_manifest_records_the_model_the_units_ran_with(tmp_path):
    from pfhdp_torch.config import load_model
    from pfhdp_torch.experiments.sweep import sweep

    model = tmp_path / "mine.toml"
    cfg = load_model("chefworld-4x3")
    model.write_text(cfg.to_toml())
    ran_with = model.read_text()
    spec = tmp_path / "spec.toml"
    spec.write_text('name = "edit"\nseeds = 1\nsteps = 2\n[grid]\nmodel = ["mine.toml"]\n'
                    'algo = ["pfhdp"]\n')

    def edit(unit, path):  # the model file is edited while the sweep runs
        model.write_text(ran_with.replace("beta = 1.0", "beta = 7.0"))

    run = sweep(spec, out=tmp_path / "out", progress=False, on_unit_done=edit)
    manifest = _strict_json(run.files["manifest.json"])
    assert manifest["model_files"]["mine.toml"] == ran_with


# ------------------------------------------------- 6: mazes keep every row
def test_a_row_of_spaces_in_a_maze_layout_is_a_row_of_free_cells():
    from pfhdp_torch.envs.maze import make_maze, parse_layout

    layout = "\nS...G\n     \n.....\n"  # a 3 × 5 maze; its middle row is spaces (free)
    wall, goals, starts = parse_layout(layout)
    assert wall.shape == (3, 5) and not bool(wall.any())
    assert goals == [(0, 4)] and starts == [(0, 0)]
    assert make_maze(layout).num_states == 15
    with pytest.raises(ValueError, match="layout row 1 has 0 characters"):
        parse_layout("S...G\n\n.....")


# ------------------------------------------------- 7, 10: inputs and messages
def _trace_lines(mazes) -> list[str]:
    return mazes["one"].read_text().splitlines()


@pytest.mark.parametrize("edit, match", [
    (lambda ls: [ls[0], ls[1].replace('"state": ', '"state": ' + "1" * 5000, 1), *ls[2:]],
     ":2: -: not valid here: an integer of more digits than Python converts"),
    (lambda ls: [ls[0], '{"record": "step", "a": ' + "[" * 100000 + "]" * 100000 + "}",
                 *ls[1:]], ":2: -: not valid here: JSON nested too deeply"),
    (lambda ls: [ls[0].replace('"model": "m0"', '"model": "m0", "robot": {"beta_r": 1e-300}'),
                 *ls[1:]], ":1: robot.beta_r: must be ≥ 1e-06"),
])
def test_trace_lines_that_break_the_parser_name_file_and_line(mazes, tmp_path, capsys, edit,
                                                              match):
    p = tmp_path / "bad.jsonl"
    p.write_text("\n".join(edit(_trace_lines(mazes))) + "\n")
    assert main(["fit-beta", str(p), "--models", str(mazes["models"]), "--no-progress",
                 "--out", str(tmp_path / "f")]) == 2
    msg = _err(capsys)
    assert f"{p}{match}" in msg, msg
    assert not (tmp_path / "f").exists()


def test_a_csv_field_beyond_the_limit_names_file_and_line(mazes, tmp_path, capsys):
    p = tmp_path / "long.csv"
    p.write_text("step,trace,state,action_r,action_h\n0,\"" + "a" * 200_000 + "\",0,0,0\n")
    assert main(["fit-beta", str(p), "--models", str(mazes["models"]), "--no-progress",
                 "--out", str(tmp_path / "f")]) == 2
    assert f"{p}:2: -: not valid CSV: field larger than field limit" in _err(capsys)


def test_only_regular_trace_files_within_the_memory_limit(mazes, tmp_path, capsys,
                                                         monkeypatch):
    args = ["--models", str(mazes["models"]), "--no-progress", "--out", str(tmp_path / "f")]
    assert main(["fit-beta", "/dev/zero", *args]) == 2  # grew to 21 GB
    assert "trace file '/dev/zero' is not a regular file" in _err(capsys)
    fifo = tmp_path / "pipe.jsonl"
    os.mkfifo(fifo)
    assert main(["fit-beta", str(fifo), *args]) == 2  # blocked for ever
    assert f"trace file '{fifo}' is not a regular file" in _err(capsys)
    size = mazes["one"].stat().st_size
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", str(size * 5 / 1e9))
    assert main(["fit-beta", str(mazes["one"]), *args]) == 2
    assert f"has {size:,} bytes, more than the" in _err(capsys)
    assert not (tmp_path / "f").exists()


def test_any_64_bit_fit_seed(mazes, tmp_path):
    assert main(["fit-beta", str(mazes["one"]), "--models", str(mazes["models"]), "--method",
                 "nuts", "--num-chains", "1", "--num-warmup", "5", "--num-samples", "4",
                 "--seed", "-5", "--no-progress", "--out", str(tmp_path / "f")]) == 0


def test_many_seeds_are_refused_before_they_are_listed(tmp_path, capsys):
    assert main(["simulate", "chefworld-4x3", "--seeds", "100000000000", "--no-progress",
                 "--out", str(tmp_path / "o")]) == 2  # a MemoryError before the guard
    assert "--seeds = 100000000000" in _err(capsys)


@pytest.mark.parametrize("cmd", [
    ["simulate", "chefworld-4x3", "--steps", "2", "--seeds", "1", "--threads", "100000"],
    ["reproduce", "--figure", "4b", "--smoke", "--workers", "100000"]])
def test_threads_and_workers_are_capped_at_the_machine(tmp_path, capsys, cmd, monkeypatch):
    from pfhdp_torch._argtypes import cpu_count
    from pfhdp_torch.cli import build_parser

    args = build_parser(cmd[0]).parse_args([*cmd, "--out", str(tmp_path / "o")])
    flag = "--threads" if "--threads" in cmd else "--workers"
    assert getattr(args, flag[2:]) == cpu_count()
    assert capsys.readouterr().err == (f"pfhdp: warning: {flag} 100000 is more than the "
                                       f"{cpu_count()} CPUs of this machine; using "
                                       f"{cpu_count()}\n")


def test_a_huge_sweep_grid_is_refused_before_it_is_expanded(tmp_path, capsys, monkeypatch):
    import pfhdp_torch.experiments.sweep as sweep_mod

    monkeypatch.setattr(sweep_mod, "_expand", lambda *a, **k: pytest.fail("expanded"))
    betas = ", ".join(f"{0.5 + i / 100:g}" for i in range(400))
    spec = tmp_path / "huge.toml"
    spec.write_text(f'[grid]\nmodel = ["chefworld-4x3"]\n"human.beta" = [{betas}]\n'
                    f'tracker.num_particles = [{", ".join(str(n) for n in range(1, 401))}]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o")]) == 2
    msg = _err(capsys)
    assert "pfhdp sweep would take about" in msg
    assert f"160000 units of model 'chefworld-4x3' × 200 steps in the grid of {spec}" in msg
    assert not (tmp_path / "o").exists()


# ------------------------------------- 7: building the game and the exact path are counted
@pytest.fixture(scope="module")
def huge_maze(tmp_path_factory):
    """A 3000×3000 maze model file (9 MB of layout; building it takes minutes and
    gigabytes), never built by these tests."""
    n = 3000
    rows = ["#" * n, *["#" + "." * (n - 2) + "#"] * (n - 3), "#" + "." * (n - 3) + "G#",
            "#" * n]
    path = tmp_path_factory.mktemp("huge") / "big.toml"
    path.write_text('name = "big"\n[game]\nenv = "maze-v0"\nlayout = '
                    + json.dumps(rows) + '\n[human]\ndepth = 0\n')
    return path


def _never_build(monkeypatch, below: int = 0):
    """Building a registered game fails the test (the guard must refuse first), except
    a GridWorld of size < ``below``."""
    import pfhdp_torch.envs as envs

    real = envs.make_game

    def make_game(env_id, **params):
        if env_id == "gridworld-v0" and params.get("size", 5) < below:
            return real(env_id, **params)
        pytest.fail(f"the game {env_id} {list(params)} was built before the guard")

    monkeypatch.setattr(envs, "make_game", make_game)


@pytest.mark.parametrize("cmd", ["simulate", "fit-beta", "sweep"])
def test_a_huge_maze_is_refused_before_it_is_built(huge_maze, mazes, tmp_path, capsys,
                                                   monkeypatch, cmd):
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "2")
    _never_build(monkeypatch)
    out = str(tmp_path / "o")
    if cmd == "simulate":
        argv = ["simulate", str(huge_maze), "--seeds", "1", "--steps", "2", "--out", out]
    elif cmd == "fit-beta":
        argv = ["fit-beta", str(mazes["one"]), "--model", str(huge_maze), "--method",
                "grid", "--out", out]
    else:
        spec = tmp_path / "s.toml"
        spec.write_text(f'[grid]\nmodel = ["{huge_maze}"]\nalgo = ["pfhdp-d0"]\n')
        argv = ["sweep", str(spec), "--out", out]
    assert main([*argv, "--no-progress"]) == 2
    msg = _err(capsys)
    assert "the 3000×3000 maze layout ([game] layout)" in msg, msg
    assert "GB of memory" in msg and "the limit is 2 GB" in msg and "--force" in msg
    assert not (tmp_path / "o").exists()


def test_a_game_grid_axis_is_counted_before_each_game_is_built(tmp_path, capsys,
                                                               monkeypatch):
    _never_build(monkeypatch, below=6)
    spec = tmp_path / "s.toml"
    spec.write_text('[grid]\nmodel = ["gridworld-5x5-f3"]\n"game.size" = [5, 200]\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "size = 200 with num_features = 3 ([game], 1600000000 states" in _err(capsys)


def test_reproduce_counts_its_games(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "1e-6")
    _never_build(monkeypatch)
    assert main(["reproduce", "--figure", "4b", "--smoke", "--no-progress",
                 "--out", str(tmp_path / "o")]) == 2
    msg = _err(capsys)
    assert msg.startswith("pfhdp: error: pfhdp reproduce needs about")
    assert "its tables and value iteration" in msg


def test_force_builds_a_game_above_the_limit(tmp_path, capsys, monkeypatch):
    rows = random_layout(12, 12, seed=1)
    model = tmp_path / "m.toml"
    model.write_text(parse_model({"name": "m", "game": {"env": "maze-v0", "layout": rows},
                                  "human": {"depth": 0}}).to_toml())
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "1e-5")  # 10 kB
    argv = ["simulate", str(model), "--seeds", "1", "--steps", "2", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 2
    assert "the 12×12 maze layout" in _err(capsys)
    assert main([*argv, "--out", str(tmp_path / "b"), "--force"]) == 0
    assert (tmp_path / "b" / "summary.json").is_file()


def test_the_exact_fit_counts_its_tables(mazes, tmp_path, capsys, monkeypatch):
    from pfhdp_torch.config import load_model
    from pfhdp_torch.resources import estimate_exact, estimate_game

    model = mazes["models"] / "m0.toml"
    cfg = load_model(model)
    game = cfg.build_game(torch.float64)
    walks = boltzmann_walks(game, 1.0, depth=0, num_walks=300, max_steps=20,
                            generator=torch.Generator().manual_seed(5), model="m0")
    ts = TraceSet(walks, games={"m0": game})
    traces = write_traces(tmp_path / "many.jsonl", ts)
    game_bytes = estimate_game(cfg).memory
    exact = estimate_exact(ts.games, depth=0, num_moves=sum(t.num_steps for t in ts),
                           num_traces=len(ts)).memory
    assert exact > 2 * game_bytes  # a limit between them passes the game, refuses the fit
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", str((game_bytes + exact) / 2e9))
    import pfhdp_torch.inference.traces as traces_mod  # the file's own bounds: tested above

    monkeypatch.setattr(traces_mod, "max_trace_bytes", lambda: 10**9)
    monkeypatch.setattr(traces_mod, "max_trace_records", lambda: 10**9)
    argv = ["fit-beta", str(traces), "--model", str(model), "--method", "grid",
            "--grid-size", "21", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a")]) == 2
    msg = _err(capsys)
    assert "(the exact likelihood's tables)" in msg and "300 traces" in msg, msg
    assert main([*argv, "--out", str(tmp_path / "b"), "--force"]) == 0


@pytest.mark.parametrize("suffix", ["jsonl", "csv"])
def test_a_file_of_many_short_lines_is_bounded_by_its_lines(mazes, tmp_path, capsys,
                                                            monkeypatch, suffix):
    from pfhdp_torch.inference.traces import max_trace_bytes, max_trace_records

    p = tmp_path / f"short.{suffix}"
    head = "step,trace,state,action_r,action_h\n" if suffix == "csv" else ""
    p.write_text(head + "0,a,0,0,0\n" * 20_000 if suffix == "csv" else "[]\n" * 20_000)
    monkeypatch.setenv("PFHDP_MEMORY_LIMIT_GB", "0.003")  # 6000 lines, 300 kB of file
    assert max_trace_records() < 20_000 and p.stat().st_size < max_trace_bytes()
    assert main(["fit-beta", str(p), "--models", str(mazes["models"]), "--no-progress",
                 "--out", str(tmp_path / "f")]) == 2
    line = max_trace_records() + 1
    assert f"{p}:{line}: more than {max_trace_records():,} lines" in _err(capsys)
