"""Devices: every module follows the game's device, ``--device`` checks, CPU/GPU draws.

On a machine without a GPU three checks stand in for a real accelerator: an explicit
``device="cpu"`` gives bit-identical results to the default; a ``TorchFunctionMode``
(:class:`device_audit.FactoryAudit`) sees every tensor factory call the library makes
during construction and a run and fails on any without ``device=`` (each would put a CPU
tensor into a GPU run); and the attribute walk finds every tensor of a run on the
requested device. Tests marked ``gpu`` (deselected by default; ``make test-gpu``) run
the same checks on CUDA and compare a CUDA run against the CPU one.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from device_audit import FAKE, DeviceMixError, FactoryAudit, FakeDevice, tensors_of

from pfhdp_torch import CIRLGame, build_agents, load_model, make_chefworld, simulate
from pfhdp_torch._numerics import episode_uniforms
from pfhdp_torch.cli import main
from pfhdp_torch.config import parse_model
from pfhdp_torch.devices import resolve_device
from pfhdp_torch.errors import DeviceError, GameValidationError
from pfhdp_torch.experiments.runner import unit_path
from pfhdp_torch.interaction import InteractionResult

ROOT = Path(__file__).resolve().parents[1]
CUDA = pytest.param("cuda", marks=pytest.mark.gpu)
STEPS = 11  # past the first resample-move (every 10 steps)
BASELINE_STEPS = 3
SEEDS = [0, 1]


def _maze_cfg():
    """A stochastic game (slip): the transition's draws are exercised too."""
    return parse_model({"name": "slippery", "game": {
        "env": "maze-v0", "layout": ["#####", "#S..#", "#.#G#", "#####"], "slip": 0.2}})


def _cfg(model: str, **tracker):
    cfg = _maze_cfg() if model == "maze" else load_model(model)
    for k, v in tracker.items():
        setattr(cfg.tracker, k, v)
    return cfg


# (model, algo, tracker settings): every path a run takes through the modules
CASES = [
    ("chefworld-4x3", "pfhdp", {}),
    ("chefworld-4x3", "pfhdp", {"rejuvenation": "jitter"}),
    ("chefworld-4x3", "pfhdp", {"human_guess": "random"}),
    ("chefworld-4x3", "pfhdp-d0", {}),
    ("chefworld-4x3", "oracle", {}),
    ("chefworld-4x3", "ecirl", {}),
    ("chefworld-4x3", "ecirl-r", {}),
    ("chefworld-4x3", "odec-airl", {}),
    ("gridworld-5x5-f3", "pfhdp", {"num_particles": 10}),
    ("maze", "pfhdp", {}),
]
WALKED = (0, 5, 7, 9)  # pfhdp, ecirl, odec-airl, the stochastic maze
IDS = [f"{m}-{a}" + ("-" + "-".join(map(str, t.values())) if t else "") for m, a, t in CASES]


def _run(cfg, algo, device, steps=STEPS, seeds=SEEDS):
    agents = build_agents(cfg, algo=algo, device=device)
    return agents, simulate(agents, steps=steps, seeds=list(seeds))


def _fields(result: InteractionResult) -> dict:
    return {k: v for k, v in vars(result).items() if isinstance(v, torch.Tensor)}


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Bit-identical (NaNs included)."""
    return (a.dtype == b.dtype and a.shape == b.shape
            and a.cpu().numpy().tobytes() == b.cpu().numpy().tobytes())


# ------------------------------------------------------------------ devices
def test_resolve_device_accepts_the_cpu_and_names_the_flag_otherwise(monkeypatch):
    assert resolve_device(None) == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for spec, why in (("cuda", "CUDA is not available"), ("cuda:1", "CUDA is not available"),
                      ("meta", "not supported"), ("gpu", "not a device"),
                      ("cpu:1", "no index")):
        with pytest.raises(DeviceError, match=why) as exc:
            resolve_device(spec, where="--device")
        assert str(exc.value).startswith(f"--device {spec}:")


def test_resolve_device_checks_the_cuda_index(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    with pytest.raises(DeviceError, match=r"2 CUDA device\(s\), cuda:0 … cuda:1"):
        resolve_device("cuda:2", where="--device")


def test_game_to_device_and_dtype():
    game = make_chefworld(num_recipes=3, num_ingredients=2)
    assert game.device == torch.device("cpu")
    assert game.to("cpu") is game and game.to(device="cpu") is game and game.cpu() is game
    g64 = game.to(torch.float64)
    assert g64.dtype == torch.float64 and g64.device == game.device
    both = game.to(device="cpu", dtype=torch.float64)
    for k in ("reward", "next_prob", "initial", "prior", "theta_features"):
        assert torch.equal(getattr(both, k), getattr(g64, k))
    assert torch.equal(both.next_state, game.next_state)


def test_game_with_tensors_on_two_devices_is_refused():
    game = make_chefworld(num_recipes=3, num_ingredients=2)
    with pytest.raises(GameValidationError, match="reward is on cpu and prior on meta"):
        CIRLGame(next_state=game.next_state, next_prob=game.next_prob, reward=game.reward,
                 terminal=game.terminal, initial=game.initial,
                 prior=game.prior.to("meta"), gamma=game.gamma,
                 theta_features=game.theta_features)


def test_from_tensors_builds_defaults_on_the_given_device():
    r = torch.zeros(3, 2, 2, 2)
    ns = torch.zeros(3, 2, 2, dtype=torch.long)
    game = CIRLGame.from_tensors(reward=r, next_state=ns, device="cpu")
    assert {t.device for t in (game.terminal, game.initial, game.prior,
                               game.theta_features)} == {torch.device("cpu")}
    with FactoryAudit() as audit:
        CIRLGame.from_tensors(reward=r, next_state=ns, device="cpu")
    assert audit.missing == [], audit.report


def test_draws_are_made_on_the_generators_device_and_moved():
    gens = [torch.Generator().manual_seed(s) for s in (3, 4)]
    u = episode_uniforms(gens, torch.float32, (5,))
    ref = torch.stack([torch.rand(5, generator=torch.Generator().manual_seed(s))
                       for s in (3, 4)])
    assert torch.equal(u, ref)  # the numbers of the plain per-generator draws
    moved = episode_uniforms([torch.Generator().manual_seed(s) for s in (3, 4)],
                             torch.float32, (5,), device=torch.device("meta"))
    assert moved.device.type == "meta" and moved.shape == (2, 5)


def test_interaction_result_cpu_is_a_no_op_on_the_cpu():
    _, res = _run(load_model("chefworld-4x3"), "pfhdp", None, steps=2)
    assert res.cpu() is res and res.to("cpu") is res
    meta = res.to("meta")
    assert all(t.device.type == "meta" for t in _fields(meta).values())
    assert meta.seeds == res.seeds


# --------------------------------------- bit-identity, the audit, the fake device
@pytest.mark.parametrize("model,algo,tracker", CASES, ids=IDS)
def test_every_device_path_on_a_machine_without_a_gpu(model, algo, tracker):
    """Against the default run:

    - ``device="cpu"`` gives the same results bit for bit, and every factory call of the
      library while agents are built on its game and the run goes names its device
      (:class:`FactoryAudit`; else it would land on the CPU in a GPU run);
    - on the fake device (:class:`FakeDevice`: computes on the CPU, refuses any CPU
      tensor mixed into its operations as a GPU would) the run goes through, its results
      copied back with ``.cpu()`` are the same bit for bit, and every tensor the agents
      and the result hold is on the fake device.
    """
    # the move (every 10 steps) on ChefWorld and the maze; a few steps cover the rest
    steps = STEPS if algo.startswith("pfhdp") and "grid" not in model else BASELINE_STEPS
    _, ref = _run(_cfg(model, **tracker), algo, None, steps=steps)
    cfg = _cfg(model, **tracker)
    game = cfg.build_game(device="cpu")
    with FactoryAudit() as audit:
        agents = build_agents(cfg, algo=algo, game=game)
        cpu = simulate(agents, steps=steps, seeds=SEEDS)
    assert audit.calls > 0
    assert audit.missing == [], "factory calls without device=:\n" + audit.report
    with FakeDevice():
        agents = build_agents(cfg, algo=algo, game=game.to(FAKE))
        fake = simulate(agents, steps=steps, seeds=SEEDS)
        held = [(p, t.device) for obj, name in ((agents, "agents"), (fake, "result"))
                for p, t in tensors_of(obj, name) if ".meta[" not in p]
        back = fake.cpu()
    off = [(p, d) for p, d in held if d != FAKE]
    assert len(held) > 10 and off == [], off[:10]
    for k, v in _fields(ref).items():
        assert _same_bits(v, _fields(cpu)[k]), k
        assert _fields(back)[k].device.type == "cpu" and _same_bits(v, _fields(back)[k]), k


def test_compact_planner_path_on_the_fake_device(monkeypatch):
    """The compact depth-1 path (forced on at this small batch) keeps its tables on the
    game's device and only its chunk plan on the host: the fake-device run gives the CPU
    run's results bit for bit, and every tensor the agents hold is on the fake device."""
    from pfhdp_torch.planning import BeliefSpacePlanner, belief_q

    monkeypatch.setattr(BeliefSpacePlanner, "_COMPACT_MIN_BELIEFS", 0)
    ran = []
    loop = belief_q.compact_loop

    def spy(*args, **kwargs):
        ran.append(args[3].device)
        return loop(*args, **kwargs)

    monkeypatch.setattr(belief_q, "compact_loop", spy)
    cfg = _cfg("chefworld-4x3")
    _, ref = _run(cfg, "pfhdp", None)
    game = cfg.build_game(device="cpu")
    with FactoryAudit() as audit:
        simulate(build_agents(cfg, algo="pfhdp", game=game), steps=STEPS, seeds=SEEDS)
    assert audit.missing == [], "factory calls without device=:\n" + audit.report
    with FakeDevice():
        agents = build_agents(cfg, algo="pfhdp", game=game.to(FAKE))
        fake = simulate(agents, steps=STEPS, seeds=SEEDS)
        off = [p for p, t in tensors_of(agents, "agents")
               if t.device != FAKE and ".meta[" not in p]
        back = fake.cpu()
    assert FAKE in ran, ran
    assert off == [], off[:10]
    for k, v in _fields(ref).items():
        assert _same_bits(v, _fields(back)[k]), k


def test_atom_prior_draws_on_the_fake_device():
    """The tracker's finite (atom) prior of the exact checks draws on the CPU and moves."""
    cfg = _cfg("chefworld-4x3", rejuvenation="none")
    game = cfg.build_game()
    TH = game.num_thetas
    atoms = (torch.eye(TH, dtype=game.dtype), torch.full((TH,), 1.0 / TH, dtype=game.dtype))
    out = {}
    for dev in ("cpu", FAKE):
        with FakeDevice():
            agents = build_agents(cfg, game=game.to(dev))
            gens = [torch.Generator().manual_seed(s) for s in SEEDS]
            agents.tracker.reset(gens, atoms=atoms)
            s0 = torch.zeros(len(SEEDS), dtype=torch.long, device=dev)
            est = agents.tracker.observe(s0, torch.zeros_like(s0))
            assert agents.tracker.particles.device == torch.device(dev)
            out[str(dev)] = est.cpu()
    assert _same_bits(out["cpu"], out["meta"])


def test_fake_device_refuses_a_cpu_tensor_in_its_operations():
    """The fake device itself: a CPU tensor beside fake-device tensors is refused (0-d
    CPU tensors and CPU index tensors are allowed, as on a GPU)."""
    with FakeDevice():
        x = torch.arange(4.0, device=FAKE)
        assert x.device == FAKE and (x + torch.tensor(1.0)).device == FAKE
        assert x[torch.tensor([0, 2])].tolist() == [0.0, 2.0]
        assert x.cpu().device.type == "cpu" and x.to("cpu").tolist() == [0.0, 1.0, 2.0, 3.0]
        with pytest.raises(DeviceMixError, match="mixed with tensors on the run's device"):
            x + torch.ones(4)
        with pytest.raises(DeviceMixError):
            x.index_select(0, torch.tensor([1]))


def test_audit_reports_factory_calls_without_a_device():
    """The audit itself: the environment builders make their tables on the CPU without
    naming a device (by design: a game is built, then moved with ``game.to(device)``),
    and the audit lists each of those calls by file and line."""
    with FactoryAudit() as audit:
        make_chefworld(num_recipes=3, num_ingredients=2)
    assert any(m.startswith("pfhdp_torch/envs/chefworld.py:") and m.endswith(" arange")
               for m in audit.missing), audit.report
    with FactoryAudit() as audit:
        torch.zeros(3)  # not the library's code: not audited
    assert audit.calls == 0 and audit.missing == []


# ------------------------------------------------------------------ walk
@pytest.mark.parametrize("device", ["cpu", CUDA])
@pytest.mark.parametrize("model,algo,tracker", [CASES[i] for i in WALKED],
                         ids=[IDS[i] for i in WALKED])
def test_every_tensor_of_a_run_is_on_the_requested_device(device, model, algo, tracker):
    dev = resolve_device(device)
    agents, res = _run(_cfg(model, **tracker), algo, dev)
    found = [(p, t.device) for obj, name in ((agents, "agents"), (res, "result"))
             for p, t in tensors_of(obj, name)
             if ".meta[" not in p]  # a game's meta: descriptive CPU tensors by design
    assert len(found) > 10
    off = [(p, d) for p, d in found if d != dev]
    assert off == [], off[:10]


def test_walk_finds_tensors_deep_inside_the_tracker():
    agents, _ = _run(load_model("chefworld-4x3"), "pfhdp", "cpu", steps=2)
    paths = [p for p, _ in tensors_of(agents, "agents")]
    assert any("filter.state" in p and "b_R" in p for p in paths)
    assert any(p.endswith("._log_weights") for p in paths)
    assert any(p.endswith(".log_beta_r") for p in paths)
    assert any(p.endswith(".qstar") for p in paths)


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_run_draws_what_the_cpu_run_draws():
    """Same seeds, same draws: θ̂ and s⁽⁰⁾ identical, the first step's actions identical,
    the beliefs equal up to float arithmetic while the actions agree."""
    cfg = load_model("chefworld-4x3")
    _, cpu = _run(cfg, "pfhdp", "cpu", steps=4, seeds=range(8))
    _, gpu = _run(cfg, "pfhdp", "cuda", steps=4, seeds=range(8))
    gpu = gpu.cpu()
    assert torch.equal(cpu.theta, gpu.theta) and torch.equal(cpu.state[:, 0], gpu.state[:, 0])
    assert torch.equal(cpu.action_r[:, 0], gpu.action_r[:, 0])
    torch.testing.assert_close(cpu.belief_r[:, :2], gpu.belief_r[:, :2], rtol=1e-4, atol=1e-5)


# ------------------------------------------------------------------ fit-beta
@pytest.fixture(scope="module")
def recorded_traces():
    """Traces of three episodes (two people) of ChefWorld 4 × 3."""
    import dataclasses

    from pfhdp_torch.inference.traces import TraceSet, traces_from_result

    cfg = load_model("chefworld-4x3")
    agents = build_agents(cfg)
    res = simulate(agents, steps=6, seeds=[0, 1, 2])
    trs = traces_from_result(res, game=agents.game, model=cfg.name, robot=agents.robot,
                             tracker=agents.tracker)
    trs = [dataclasses.replace(t, person=f"p{i % 2}") for i, t in enumerate(trs)]
    return cfg, TraceSet(trs, agents.game)


FITS = [("map", {}, 1), ("grid", {}, 1), ("svi", {"per_person": True}, 1),
        ("nuts", {}, 1), ("map", {"theta_known": True}, 0), ("grid", {}, 0),
        ("map", {"per_person": True}, 0)]


@pytest.mark.parametrize("method,opts,depth", FITS,
                         ids=[f"{m}-{'-'.join(o) or 'plain'}-d{d}" for m, o, d in FITS])
def test_fit_beta_on_the_fake_device_matches_the_cpu(recorded_traces, method, opts, depth):
    """β fits with the likelihood on the fake device (the tracker's at depth 1, the exact
    one at depth 0): the same estimate, interval and θ̂ posterior as on the CPU, and a
    result on the CPU."""
    import copy
    import warnings

    from pfhdp_torch import fit_beta
    from pfhdp_torch.inference.exact import build_exact_model

    cfg, traces = recorded_traces
    cfg = copy.deepcopy(cfg)
    cfg.human.depth = depth
    kw = dict(method=method, seed=0, num_steps=3, grid_size=5, num_particles=10,
              num_warmup=2, num_samples=4, num_chains=1, num_draws=40, **opts)

    def fit(ts):
        exact = build_exact_model(ts, cfg, **opts) if depth == 0 else None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fit_beta(ts, cfg, model=exact, **kw)

    ref = fit(traces)
    with FakeDevice():
        got = fit(traces.to(FAKE))
    assert (got.beta, got.beta_lo, got.beta_hi) == (ref.beta, ref.beta_lo, ref.beta_hi)
    assert got.theta_posterior.device.type == "cpu"
    assert _same_bits(got.theta_posterior, ref.theta_posterior)


# --------------------------------------------------------------------- CLI
@pytest.mark.parametrize("argv", [
    ["simulate", "chefworld-4x3", "--steps", "2", "--seeds", "1"],
    ["reproduce", "--smoke", "--figure", "2a"],
    ["sweep", str(ROOT / "sweeps" / "example.toml")],
    ["fit-beta", str(ROOT / "tests" / "does-not-matter.jsonl"), "--model", "chefworld-4x3"],
], ids=["simulate", "reproduce", "sweep", "fit-beta"])
def test_device_cuda_without_cuda_fails_before_computing(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(out), "--device", "cuda"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pfhdp: error: argument --device: cuda: CUDA is not available")
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_device_values_are_validated(tmp_path, capsys):
    for bad, why in (("tpu", "not a device"), ("meta", "device type 'meta' is not supported")):
        with pytest.raises(SystemExit) as exc:
            main(["simulate", "chefworld-4x3", "--out", str(tmp_path / "o"), "--device", bad])
        assert exc.value.code == 2
        assert f"argument --device: {bad}: {why}" in capsys.readouterr().err


def test_simulate_device_cpu_writes_the_same_files(tmp_path):
    args = ["simulate", "chefworld-4x3", "--steps", "3", "--seeds", "2", "--no-progress"]
    assert main([*args, "--out", str(tmp_path / "a"), "--traces", str(tmp_path / "a.jsonl")]) == 0
    assert main([*args, "--out", str(tmp_path / "b"), "--traces", str(tmp_path / "b.jsonl"),
                 "--device", "cpu"]) == 0
    for name in ("metrics.csv", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert (tmp_path / "a.jsonl").read_bytes() == (tmp_path / "b.jsonl").read_bytes()


def test_reproduce_with_ray_and_an_accelerator_is_refused():
    from pfhdp_torch.experiments.cli import _executor

    args = argparse.Namespace(executor="ray", address=None, workers=None, task_cpus=None,
                              device=torch.device("cuda", 0))
    with pytest.raises(ValueError, match="--device cuda:0 needs --executor local"):
        _executor(args)


def test_unit_hash_names_a_device_other_than_the_cpu():
    from pfhdp_torch.experiments.figures import figures

    unit = figures(smoke=True)["2a"].units[0]
    cpu = unit_path("d", unit, [0, 1])
    assert unit_path("d", unit, [0, 1], torch.device("cpu")) == cpu  # CPU hashes unchanged
    assert unit_path("d", unit, [0, 1], torch.device("cuda", 0)) != cpu


# --------------------------------------------------------------- benchmark
def test_bench_device_smoke():
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_device.py"),
                           "--smoke"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    for model in ("chefworld-4x3", "gridworld-5x5-f3"):
        assert model in proc.stdout
    if not torch.cuda.is_available():
        assert "no CUDA device" in proc.stdout
        assert "gpu ms/step" not in proc.stdout
    else:
        assert "gpu ms/step" in proc.stdout
