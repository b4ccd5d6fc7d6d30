"""Trace files (docs/traces.md): round trips, and one test per kind of bad row — the
reader names file, line and field, and loads nothing."""

from __future__ import annotations

import json
import math

import pytest
import torch

from pfhdp_torch import TraceFileError
from pfhdp_torch.cli import main
from pfhdp_torch.game import CIRLGame
from pfhdp_torch.inference import Trace, read_traces, write_traces

# 3 states, |A_H| = 3, |A_R| = 2, |Θ| = 2; deterministic: s' = (s + a_H) mod 3; start in 0
S, AH, AR, TH = 3, 3, 2, 2


def _game():
    ns = torch.tensor([[[(s + ah) % S] * AR for ah in range(AH)] for s in range(S)])
    reward = torch.zeros(S, AH, AR, TH)
    reward[:, 1, :, 0] = 1.0
    reward[:, 2, :, 1] = 1.0
    return CIRLGame.from_tensors(reward=reward, next_state=ns, name="tiny")


GAME = _game()


def _steps(trace="a", n=4, start=0):
    s, rows = start, []
    for t in range(n):
        ah, ar = (t % AH), (t % AR)
        rows.append({"record": "step", "trace": trace, "step": t, "state": s, "action_r": ar,
                     "action_h": ah, "reward": float(GAME.reward[s, ah, ar, 0]),
                     "belief_r": [0.5, 0.5]})
        s = (s + ah) % S
    return rows


def _meta(trace="a", **kw):
    rec = {"record": "trace", "trace": trace, "model": "tiny", "theta": 0,
           "robot": {"beta_r": 2.0, "depth": 1}}
    rec.update(kw)
    return rec


def _write_jsonl(path, records):
    path.write_text("\n".join(r if isinstance(r, str) else json.dumps(r) for r in records) + "\n")
    return path


def _bad(tmp_path, records, match, *, line=None, field=None, model_name=None):
    p = _write_jsonl(tmp_path / "bad.jsonl", records)
    with pytest.raises(TraceFileError, match=match) as info:
        read_traces(p, GAME, model_name=model_name)
    msg = str(info.value)
    assert "nothing loaded" in msg and str(p) in msg
    if line is not None:
        assert f"{p}:{line}: {field}:" in msg, msg
    return msg


# ================================================================ valid files
def test_jsonl_and_csv_round_trip(tmp_path):
    p = _write_jsonl(tmp_path / "ok.jsonl", [_meta("a"), *_steps("a"), _meta("b", theta=None,
                                             person="p1"), *_steps("b", n=3)])
    ts = read_traces(p, GAME, model_name="tiny")
    assert ts.ids == ["a", "b"] and ts.lengths.tolist() == [4, 3]
    assert ts[0].theta == 0 and ts[1].theta is None and ts[1].person == "p1"
    assert ts[0].robot == {"beta_r": 2.0, "depth": 1}
    states, ar, ah, mask = ts.padded()
    assert states.shape == (2, 4) and mask.tolist() == [[True] * 4, [True] * 3 + [False]]
    for fmt in ("jsonl", "csv"):
        out = write_traces(tmp_path / f"again.{fmt}", ts)
        again = read_traces(out, GAME)
        for x, y in zip(ts, again):
            assert x.trace_id == y.trace_id and x.theta == y.theta and x.robot == y.robot
            assert x.person == y.person
            for k in ("states", "actions_r", "actions_h", "rewards", "belief_r"):
                torch.testing.assert_close(getattr(x, k), getattr(y, k))
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporary files


def test_csv_minimal_columns_and_metadata_on_any_row(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("trace,step,state,action_r,action_h,theta\n"
                 "x,0,0,0,1,\nx,1,1,1,0,1\nx,2,1,0,2,1\n")
    ts = read_traces(p, GAME)
    assert ts[0].theta == 1 and ts[0].states.tolist() == [0, 1, 1]
    assert ts[0].rewards is None and ts[0].belief_r is None


def test_steps_of_traces_may_interleave(tmp_path):
    a, b = _steps("a"), _steps("b")
    rows = [r for pair in zip(a, b) for r in pair]
    assert read_traces(_write_jsonl(tmp_path / "i.jsonl", rows), GAME).ids == ["a", "b"]


# ============================================================ one test per bad row
def test_bad_json(tmp_path):
    rows = [json.dumps(r) for r in _steps()]
    rows[2] = rows[2][:-1]
    _bad(tmp_path, rows, "not valid JSON", line=3, field="-")


def test_bad_record_kind(tmp_path):
    rows = _steps()
    rows[1]["record"] = "stp"
    _bad(tmp_path, rows, 'must be "step" or "trace"', line=2, field="record")


def test_missing_field(tmp_path):
    rows = _steps()
    del rows[2]["action_h"]
    _bad(tmp_path, rows, "missing", line=3, field="action_h")


def test_unknown_field(tmp_path):
    rows = _steps()
    rows[0]["acton_h"] = 1
    _bad(tmp_path, rows, "unknown field of a step record", line=1, field="acton_h")


def test_non_integer_field(tmp_path):
    rows = _steps()
    rows[1]["state"] = 1.5
    _bad(tmp_path, rows, "must be an integer, got 1.5", line=2, field="state")


def test_action_h_out_of_range(tmp_path):
    rows = _steps()
    rows[3]["action_h"] = 3
    _bad(tmp_path, rows, r"action_h = 3 is not an action of the human \(0..2\)", line=4,
         field="action_h")


def test_action_r_out_of_range(tmp_path):
    rows = _steps()
    rows[0]["action_r"] = -1
    _bad(tmp_path, rows, r"action_r = -1 is not an action of the robot \(0..1\)", line=1,
         field="action_r")


def test_unknown_state(tmp_path):
    rows = _steps()
    rows[2]["state"] = 7
    _bad(tmp_path, rows, r"state = 7 is not a state of the game \(0..2\)", line=3, field="state")


def test_impossible_transition(tmp_path):
    rows = _steps()  # s: 0 →(a_H=0) 0 →(1) 1 →(2) 0
    rows[2]["state"] = 2
    msg = _bad(tmp_path, rows, "cannot follow state 0 with action_h = 1, action_r = 1",
               line=3, field="state")
    assert "possible next states: [1]" in msg


def test_initial_state_impossible_under_p0(tmp_path):
    rows = _steps(start=1)
    _bad(tmp_path, rows, "cannot start a trace", line=1, field="state")


def test_step_gap(tmp_path):
    rows = _steps()
    del rows[2]
    for r in rows[2:]:
        r["step"] += 0
    _bad(tmp_path, rows, r"step = 3, expected 2.*without gaps", line=3, field="step")


def test_first_step_not_zero(tmp_path):
    rows = _steps()[1:]
    _bad(tmp_path, rows, "the first step of a trace must be 0", line=1, field="step")


def test_nan_reward(tmp_path):
    rows = [json.dumps(r) for r in _steps()]
    rows[1] = rows[1].replace('"reward": 1.0', '"reward": NaN').replace(
        '"reward": 0.0', '"reward": NaN')
    _bad(tmp_path, rows, "must be finite, got nan", line=2, field="reward")


def test_nan_belief(tmp_path):
    rows = [json.dumps(r) for r in _steps()]
    rows[0] = rows[0].replace("[0.5, 0.5]", "[NaN, 0.5]")
    _bad(tmp_path, rows, "must be finite", line=1, field="belief_r")


def test_belief_wrong_length_and_not_a_distribution(tmp_path):
    rows = _steps()
    rows[0]["belief_r"] = [0.2, 0.3, 0.5]
    rows[1]["belief_r"] = [0.7, 0.7]
    msg = _bad(tmp_path, rows, "has 3 entries, the game has 2 preferences", line=1,
               field="belief_r")
    assert "must be a distribution" in msg and ":2: belief_r:" in msg


@pytest.mark.parametrize("theta", [5, TH, -1])
def test_theta_out_of_range(tmp_path, theta):
    _bad(tmp_path, [_meta(theta=theta), *_steps()],
         rf"theta = {theta} is not a preference of the game \(0..{TH - 1}\)", line=1,
         field="theta")


@pytest.mark.parametrize("belief", [[0.55, 0.55], [0.45, 0.45], [0.5, 0.501]])
def test_belief_that_does_not_sum_to_one(tmp_path, belief):
    # within 1e-4 of 1 is a distribution written with rounding; 0.1 or 0.001 off is not
    rows = _steps()
    rows[2]["belief_r"] = belief
    _bad(tmp_path, rows, "must be a distribution", line=3, field="belief_r")
    rows[2]["belief_r"] = [0.5, 0.5 + 5e-5]
    p = _write_jsonl(tmp_path / "ok.jsonl", rows)
    assert read_traces(p, GAME)[0].belief_r[2].tolist() == pytest.approx([0.5, 0.5 + 5e-5])


def test_reward_contradicts_known_theta(tmp_path):
    rows = _steps()
    rows[1]["reward"] = 0.0  # step 1: a_H = 1 under θ = 0 gives 1
    _bad(tmp_path, [_meta(), *rows], r"reward = 0 but the game gives r\(s=0, a_H=1", line=3,
         field="reward")


def test_bad_robot_setting(tmp_path):
    _bad(tmp_path, [_meta(robot={"beta_r": "high"}), *_steps()], "must be a finite number",
         line=1, field="robot.beta_r")
    _bad(tmp_path, [_meta(robot={"temperature": 1}), *_steps()], "unknown setting", line=1,
         field="robot.temperature")


def test_model_mismatch(tmp_path):
    _bad(tmp_path, [_meta(model="other"), *_steps()], "recorded on model 'other'", line=1,
         field="model", model_name="tiny")


def test_metadata_without_steps_and_empty_file(tmp_path):
    _bad(tmp_path, [_meta("ghost"), *_steps("a")], "has metadata but no steps", line=1,
         field="trace")
    _bad(tmp_path, [""], "holds no steps")


def test_csv_contradicting_metadata(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("trace,step,state,action_r,action_h,theta\nx,0,0,0,1,0\nx,1,1,1,0,1\n")
    with pytest.raises(TraceFileError, match=r"c.csv:3: theta: 1 contradicts 0 given for "
                                             r"trace 'x' on line 2"):
        read_traces(p, GAME)


def test_csv_unknown_column_and_missing_column(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("trace,step,state,action_r,acton_h\nx,0,0,0,1\n")
    with pytest.raises(TraceFileError) as info:
        read_traces(p, GAME)
    assert "c.csv:1: acton_h: unknown column" in str(info.value)
    assert "c.csv:1: action_h: required column missing" in str(info.value)


def test_csv_bad_number_reports_line(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("trace,step,state,action_r,action_h,reward\nx,0,0,0,1,1\nx,1,1,1,0,nan\n")
    with pytest.raises(TraceFileError, match=r"c.csv:3: reward: must be finite"):
        read_traces(p, GAME)


def test_first_problems_are_all_reported(tmp_path):
    rows = _steps(n=4)
    rows[0]["action_h"] = 9
    rows[3]["action_r"] = 9
    msg = _bad(tmp_path, rows, "2 problems")
    assert ":1: action_h:" in msg and ":4: action_r:" in msg


# ================================================================ the CLI writer
def test_simulate_writes_traces_that_read_back(tmp_path):
    out = tmp_path / "run"
    rc = main(["simulate", "chefworld-4x3", "--seeds", "2", "--steps", "12", "--beta", "3",
               "--out", str(out), "--traces", str(tmp_path / "tr.jsonl"), "--no-progress"])
    assert rc == 0
    from pfhdp_torch import load_model

    game = load_model("chefworld-4x3").build_game()
    ts = read_traces(tmp_path / "tr.jsonl", game, model_name="chefworld-4x3")
    assert len(ts) == 2 and ts.lengths.tolist() == [12, 12]
    assert ts[0].robot["beta_r"] == 3.0 and ts[0].tracker["num_particles"] == 100
    assert ts[0].theta is not None and ts[0].meta["seed"] == 0
    assert not list(tmp_path.glob(".tr.jsonl.*"))


def test_write_traces_rejects_duplicates(tmp_path):
    tr = Trace("a", torch.tensor([0]), torch.tensor([0]), torch.tensor([0]))
    with pytest.raises(ValueError, match="unique"):
        write_traces(tmp_path / "d.jsonl", [tr, tr])
    assert not (tmp_path / "d.jsonl").exists()
    assert math.isfinite(1.0)


@pytest.mark.parametrize("algo", ["ecirl-r", "oracle"])
def test_simulate_traces_for_humans_without_a_particle_tracker(tmp_path, algo):
    from pfhdp_torch import load_model

    out, path = tmp_path / "run", tmp_path / "t.jsonl"
    assert main(["simulate", "chefworld-4x3", "--algo", algo, "--steps", "4", "--seeds", "2",
                 "--out", str(out), "--traces", str(path), "--no-progress"]) == 0
    ts = read_traces(path, load_model("chefworld-4x3").build_game())
    assert len(ts) == 2
