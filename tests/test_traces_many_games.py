"""Trace sets over many files and games: each trace's model resolved by name, packing,
sparse validation, and errors that name the file."""

from __future__ import annotations

import json
import math

import pytest
import torch

from pfhdp_torch import CIRLGame, FitError, GameValidationError, TraceFileError, make_maze
from pfhdp_torch.inference import Trace, TraceSet, read_traces, write_traces

A = make_maze(["#####", "#S.G#", "#####"], name="a", wall_moves="stay")  # bumps recorded
B = make_maze(["######", "#S...#", "#.##G#", "######"], name="b", wall_moves="stay")
GAMES = {"a": A, "b": B}


def _trace(tid, model, states, actions, person=None):
    n = len(states)
    return Trace(tid, torch.tensor(states), torch.zeros(n, dtype=torch.long),
                 torch.tensor(actions), model=model, person=person)


def _files(tmp_path):
    f1 = write_traces(tmp_path / "one.jsonl", [
        _trace("a1", "a", [0, 1], [1, 1], "p"), _trace("b1", "b", [0, 1, 2], [1, 1, 1], "q")])
    f2 = write_traces(tmp_path / "two.csv", [_trace("b2", "b", [0, 4], [3, 1], "p")])
    return f1, f2


def test_many_files_many_games(tmp_path):
    ts = read_traces(_files(tmp_path), models=GAMES)
    assert ts.ids == ["a1", "b1", "b2"] and ts.game_keys == ["a", "b", "b"]
    assert list(ts.games) == ["a", "b"] and ts.games["b"] is B
    assert ts.game_index.tolist() == [0, 1, 1]
    with pytest.raises(FitError, match="span 2 games"):
        ts.game  # noqa: B018
    groups = ts.by_game()
    assert groups["a"].game is A and groups["b"].ids == ["b1", "b2"]
    pk = ts.packed()
    assert pk.offsets.tolist() == [0, 2, 5, 7] and pk.trace.tolist() == [0, 0, 1, 1, 1, 2, 2]
    assert pk.step.tolist() == [0, 1, 0, 1, 2, 0, 1]
    assert pk.states.tolist() == [0, 1, 0, 1, 2, 0, 4]
    assert pk.actions_h.tolist() == [1, 1, 1, 1, 1, 3, 1]
    assert pk.game.tolist() == [0, 1, 1]
    names, idx = ts.persons()
    assert names == ["p", "q"] and idx.tolist() == [0, 1, 0]


def test_models_by_callable_and_its_errors(tmp_path):
    f1, f2 = _files(tmp_path)
    calls = []

    def resolve(name):
        calls.append(name)
        if name == "b":
            raise GameValidationError("broken game")
        return GAMES[name]

    with pytest.raises(TraceFileError) as info:
        read_traces([f1, f2], models=resolve)
    msg = str(info.value)
    assert "2 problems in 2 trace files" in msg
    assert f"{f1}:1: model: cannot load model 'b': broken game" not in msg  # line of b1
    assert "one.jsonl:4: model: cannot load model 'b': broken game" in msg
    assert "two.csv:2: model: cannot load model 'b'" in msg
    assert calls.count("b") == 1  # resolved once


def test_unknown_model_and_missing_model(tmp_path):
    f = write_traces(tmp_path / "t.jsonl", [_trace("x", "zzz", [0], [1]),
                                            _trace("y", None, [0], [1])])
    with pytest.raises(TraceFileError) as info:
        read_traces(f, models=GAMES)
    msg = str(info.value)
    assert "t.jsonl:1: model: cannot load model 'zzz'" in msg
    assert "t.jsonl:3: model: trace 'y' names no model" in msg


def test_duplicate_trace_across_files_names_both(tmp_path):
    f1 = write_traces(tmp_path / "one.jsonl", [_trace("t", "a", [0], [1])])
    f2 = write_traces(tmp_path / "two.jsonl", [_trace("t", "a", [0], [1])])
    with pytest.raises(TraceFileError, match=r"two.jsonl:1: trace: trace 't' is also in .*one"):
        read_traces([f1, f2], models=GAMES)


def test_bad_row_in_second_file_names_that_file_and_loads_nothing(tmp_path):
    f1, f2 = _files(tmp_path)
    text = f2.read_text().splitlines()
    text[2] = text[2].replace("b2,1,4,", "b2,1,3,")  # state 3 cannot follow 0 with 'down'
    f2.write_text("\n".join(text) + "\n")
    with pytest.raises(TraceFileError) as info:
        read_traces([f1, f2], models=GAMES)
    msg = str(info.value)
    assert msg.startswith("1 problem in trace file") and str(f2) in msg
    assert "two.csv:3: state: state = 3 cannot follow state 0 with action_h = 3" in msg
    assert "possible next states: [4]" in msg


def test_slip_maze_transition_check_uses_the_sparse_successors(tmp_path):
    g = make_maze(["#####", "#S.G#", "#####"], slip=0.25, wall_moves="stay")
    ok = write_traces(tmp_path / "ok.jsonl", [_trace("x", "g", [0, 0, 1], [1, 2, 1])])
    assert read_traces(ok, g).lengths.tolist() == [3]  # 'up' slips right or stays
    g0 = make_maze(["#####", "#S.G#", "#####"], wall_moves="stay")
    with pytest.raises(TraceFileError, match="possible next states: \\[0\\]"):
        read_traces(ok, g0)


def test_validation_builds_no_dense_transition(tmp_path, monkeypatch):
    """A 2 000-state corridor: the dense T would be 2 000² × 2 cells; validation must not
    touch CIRLGame.transition."""
    n = 2000
    g = make_maze(["#" * (n + 2), "#S" + "." * (n - 2) + "G#", "#" * (n + 2)])
    monkeypatch.setattr(CIRLGame, "transition", property(lambda self: pytest.fail("dense T")))
    tr = _trace("x", None, list(range(50)), [1] * 50)
    path = write_traces(tmp_path / "c.jsonl", [tr])
    assert read_traces(path, g).num_moves == 50


def test_traceset_constructor_checks():
    tr = _trace("x", "a", [0], [1])
    with pytest.raises(ValueError, match="exactly one of game= and games="):
        TraceSet([tr])
    with pytest.raises(ValueError, match=r"name games \['c'\]"):
        TraceSet([tr], games=GAMES, game_keys=["c"])
    assert TraceSet([tr], A).game is A


def test_jsonl_trace_record_rows_can_name_games(tmp_path):
    p = tmp_path / "m.jsonl"
    recs = [{"record": "trace", "trace": "u", "model": "b"},
            {"record": "step", "trace": "u", "step": 0, "state": 0, "action_r": 0,
             "action_h": 3}]
    p.write_text("\n".join(json.dumps(r) for r in recs) + "\n")
    assert read_traces(p, models=GAMES).game_keys == ["b"]


def _simulated_traces():
    """ChefWorld episodes: rewards, robot beliefs, θ̂ and settings on every trace."""
    from pfhdp_torch import build_agents, load_model, run_interaction
    from pfhdp_torch.inference import traces_from_result

    cfg = load_model("chefworld-4x3")
    ag = build_agents(cfg)
    res = run_interaction(human=ag.human, robot=ag.robot, tracker=ag.tracker, steps=12,
                          seeds=[0, 1, 2])
    return ag.game, traces_from_result(res, game=ag.game, model=cfg.name, robot=ag.robot,
                                       tracker=ag.tracker, person="p")


def _same_traces(x: TraceSet, y: TraceSet):
    assert x.ids == y.ids and x.game_keys == y.game_keys
    for a, b in zip(x, y):
        for f in ("states", "actions_r", "actions_h", "rewards", "belief_r"):
            va, vb = getattr(a, f), getattr(b, f)
            assert (va is None) == (vb is None), f
            if va is not None:
                assert va.dtype == vb.dtype and torch.equal(va, vb), f
        for f in ("theta", "person", "model", "robot", "tracker", "meta"):
            assert getattr(a, f) == getattr(b, f), f


def test_fast_step_lines_read_as_the_json_parser_reads_them(tmp_path):
    """Step lines in write_traces' own layout are read without json.loads; the same file
    re-serialised compactly (every line through the JSON parser) gives identical traces,
    and a mix of both layouts too."""
    game, trs = _simulated_traces()
    canon = write_traces(tmp_path / "canon.jsonl", trs)
    lines = canon.read_text().splitlines()
    compact = [json.dumps(json.loads(ln), separators=(",", ":")) for ln in lines]
    assert not any(ln.startswith('{"record": "step"') for ln in compact)
    (tmp_path / "compact.jsonl").write_text("\n".join(compact) + "\n")
    (tmp_path / "mixed.jsonl").write_text(
        "\n".join(c if i % 3 else ln for i, (ln, c) in enumerate(zip(lines, compact))) + "\n")
    ref = read_traces(tmp_path / "compact.jsonl", game)
    assert ref[0].rewards is not None and ref[0].belief_r is not None
    _same_traces(read_traces(canon, game), ref)
    _same_traces(read_traces(tmp_path / "mixed.jsonl", game), ref)
    # without beliefs every step line takes the fast path: still the same
    plain = [json.loads(ln) for ln in lines]
    for r in plain:
        r.pop("belief_r", None)
    (tmp_path / "nob.jsonl").write_text("".join(json.dumps(r) + "\n" for r in plain))
    (tmp_path / "nobc.jsonl").write_text(
        "".join(json.dumps(r, separators=(",", ":")) + "\n" for r in plain))
    _same_traces(read_traces(tmp_path / "nob.jsonl", game),
                 read_traces(tmp_path / "nobc.jsonl", game))


@pytest.mark.parametrize("line, field, message", [
    ('{"record": "step", "trace": "a1", "step": 1, "state": 9, "action_r": 0, "action_h": 1}',
     "state", "not a state"),
    ('{"record": "step", "trace": "a1", "step": 2, "state": 1, "action_r": 0, "action_h": 1}',
     "step", "step = 2, expected 1"),
    ('{"record": "step", "trace": "a1", "step": 1, "state": 1, "action_r": 0, "action_h": 1, '
     '"reward": 1e999}', "reward", "must be finite"),
    ('{"record": "step", "trace": "a1", "step": 01, "state": 1, "action_r": 0, "action_h": 1}',
     "-", "not valid JSON"),
    ('{"record": "step", "trace": "a1", "step": 1, "state": 1, "action_r": 0, "action_h": 1}'
     '{"record": "step"}', "-", "not valid JSON"),
])
def test_bad_fast_step_lines_are_reported_at_their_line(tmp_path, line, field, message):
    head = ('{"record": "trace", "trace": "a1", "model": "a"}\n'
            '{"record": "step", "trace": "a1", "step": 0, "state": 0, "action_r": 0, '
            '"action_h": 1}\n')
    f = tmp_path / "bad.jsonl"
    f.write_text(head + line + "\n")
    with pytest.raises(TraceFileError) as err:
        read_traces(f, models=GAMES)
    assert f"bad.jsonl:3: {field}: " in str(err.value) and message in str(err.value)


# ====================================================== tracker fits over several games
@pytest.fixture(scope="module")
def two_chefworlds(tmp_path_factory):
    """Simulated traces of two ChefWorld games (|Θ| > 1, a robot with several actions,
    depth 1: the likelihood needs the tracker), each in its own file."""
    from pfhdp_torch.cli import main

    d = tmp_path_factory.mktemp("two-chef")
    files = []
    for name, seeds, start in (("chefworld-4x3", "3", "0"), ("chefworld-6x4", "2", "100")):
        f = d / f"{name}.jsonl"  # trace names seed-N: distinct seeds across the files
        assert main(["simulate", name, "--steps", "25", "--seeds", seeds, "--seed-start",
                     start, "--out", str(d / f"sim-{name}"), "--traces", str(f),
                     "--no-progress"]) == 0
        files.append(f)
    (d / "models").mkdir()
    return d, files


def test_tracker_likelihood_over_games_is_the_sum_of_single_game_likelihoods(two_chefworlds):
    from pfhdp_torch import trace_log_likelihood
    from pfhdp_torch.inference import build_beta_model, load_dataset
    from pfhdp_torch.inference.exact import exact_path_applies
    from pfhdp_torch.inference.model import MultiGameBetaModel

    d, files = two_chefworlds
    data = load_dataset(files, models_dir=d / "models")
    ts, cfgs = data.traces, data.configs
    assert list(ts.games) == ["chefworld-4x3", "chefworld-6x4"]
    assert not exact_path_applies(ts.games, 1)
    model = build_beta_model(ts, cfgs)
    assert isinstance(model, MultiGameBetaModel)
    groups = ts.by_game()
    for beta in (0.7, 2.0):
        total = trace_log_likelihood(ts, cfgs, beta)
        parts = [trace_log_likelihood(groups[k], cfgs[k], beta) for k in groups]
        torch.testing.assert_close(total, sum(parts))
        # per trace: each game's own table, in the set's order
        tab = model.log_lik_table(beta)
        for k, sub in groups.items():
            idx = model.index[k]
            own = build_beta_model(sub, cfgs[k]).log_lik_table(beta)
            torch.testing.assert_close(tab[idx, : own.shape[1]], own)
    # a β per trace reaches each game's part at its traces
    bt = torch.linspace(0.5, 3.0, len(ts), dtype=ts.games["chefworld-4x3"].dtype)
    per = model.log_marginal(model.log_lik_table(bt))
    for k, sub in groups.items():
        own = build_beta_model(sub, cfgs[k])
        idx = model.index[k]
        torch.testing.assert_close(per[idx], own.log_marginal(own.log_lik_table(bt[idx])))


def test_cli_fit_beta_over_two_tracker_games(two_chefworlds, capsys):
    from pfhdp_torch.cli import main

    d, files = two_chefworlds
    out = d / "fit"
    rc = main(["fit-beta", *map(str, files), "--models", str(d / "models"), "--method", "grid",
               "--grid-size", "21", "--out", str(out), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    fit = json.loads((out / "fit.json").read_text())
    assert fit["beta_lo"] < fit["beta"] < fit["beta_hi"]
    assert fit["beta_lo"] < 1.0 < fit["beta_hi"]  # simulated with the model files' β = 1
    assert set(fit["theta_posterior"]) == {"seed-0", "seed-1", "seed-2", "seed-100",
                                           "seed-101"}
    assert (out / "fitted-model-chefworld-4x3.toml").is_file()
    assert (out / "fitted-model-chefworld-6x4.toml").is_file()
    assert "2 games" in capsys.readouterr().out


def test_map_fits_over_two_tracker_games_run(two_chefworlds):
    """MAP over the summed model (Adam on the factor, then Newton and Laplace), one β and
    one per person (people spanning games)."""
    from pfhdp_torch.inference import fit_beta, load_dataset

    d, files = two_chefworlds
    data = load_dataset(files, models_dir=d / "models")
    one = fit_beta(data.traces, data.configs, method="map", num_steps=30)
    assert one.beta_lo < one.beta < one.beta_hi and one.theta_posterior.shape == (5, 6)
    assert (one.theta_posterior[:3, 4:] == 0).all()  # chefworld-4x3 has 4 preferences
    torch.testing.assert_close(one.theta_posterior.sum(-1), torch.ones(5))
    pp = fit_beta(data.traces, data.configs, method="map", per_person=True, num_steps=30)
    assert set(pp.person_beta) == {f"trace:seed-{s}" for s in (0, 1, 2, 100, 101)}
    assert all(math.isfinite(v["beta"]) for v in pp.person_beta.values())


@pytest.mark.parametrize("per_person", [False, True])
def test_fit_over_two_tracker_games_on_the_fake_device_matches_the_cpu(two_chefworlds,
                                                                       per_person):
    """The summed model of several tracker games with its games on another device (the
    fake one of tests/device_audit.py, which refuses CPU operands as CUDA would): the same
    estimate and θ̂ posterior as on the CPU, returned on the CPU."""
    from device_audit import FAKE, FakeDevice

    from pfhdp_torch.inference import fit_beta, load_dataset

    d, files = two_chefworlds
    data = load_dataset(files, models_dir=d / "models")
    kw = dict(method="map", num_steps=5, per_person=per_person)
    ref = fit_beta(data.traces, data.configs, **kw)
    with FakeDevice():
        got = fit_beta(data.traces.to(FAKE), data.configs, **kw)
    assert (got.beta, got.beta_lo, got.beta_hi) == (ref.beta, ref.beta_lo, ref.beta_hi)
    assert got.theta_posterior.device.type == "cpu"
    assert torch.equal(got.theta_posterior, ref.theta_posterior)


def test_tracker_table_over_interleaved_games_follows_the_trace_order(two_chefworlds):
    # traces of two games interleaved (A B A B A): each trace's row of the summed model's
    # table is its own, wherever its game's traces sit in the set
    from pfhdp_torch.inference import TraceSet, build_beta_model, load_dataset

    d, files = two_chefworlds
    data = load_dataset(files, models_dir=d / "models")
    ts = data.traces
    order = [0, 3, 1, 4, 2]
    mixed = TraceSet([ts.traces[i] for i in order], games=ts.games,
                     game_keys=[ts.game_keys[i] for i in order], source=ts.source)
    base = build_beta_model(ts, data.configs).log_lik_table(1.3)
    got = build_beta_model(mixed, data.configs).log_lik_table(1.3)
    torch.testing.assert_close(got, base[order])
