"""The ``[tracker]`` keys of model files (rejuvenation, move schedule, ESS threshold, the
human's initial guess) and ``pfhdp simulate --human-guess``."""

import csv

import pytest
import torch

from pfhdp_torch import ModelFileError, build_agents, load_model, simulate
from pfhdp_torch.cli import main
from pfhdp_torch.config import RANDOM_GUESS_CONCENTRATION, parse_model
from pfhdp_torch.experiments import random_initial_guess
from pfhdp_torch.tracker import ResampleMove

BASE = {"game": {"env": "chefworld-v0", "num_recipes": 2, "num_ingredients": 2}}


def _cfg(**tracker):
    return parse_model({**BASE, "tracker": tracker}, name="t")


def test_default_is_the_exact_resample_move_on_a_geometric_schedule():
    cfg = _cfg()
    tr = build_agents(cfg).tracker
    assert tr.model.kappa is None and isinstance(tr.move, ResampleMove)
    assert (tr.move.every, tr.move.growth, tr.move.steps) == (10, 3.0, 1)
    assert tr.ess_threshold == 1.0 and tr.human_guess == "given"


def test_jitter_none_and_exact_move_from_the_file():
    tr = build_agents(_cfg(rejuvenation="jitter", kappa=50.0)).tracker
    assert tr.model.kappa == 50.0 and tr.move is None
    tr = build_agents(_cfg(rejuvenation="jitter", kappa=0.0)).tracker
    assert tr.model.kappa is None and tr.move is None
    tr = build_agents(_cfg(rejuvenation="none")).tracker
    assert tr.model.kappa is None and tr.move is None
    tr = build_agents(_cfg(move_every=4, move_growth=1.5, move_steps=2, move_scale=0.5,
                           ess_threshold=0.5)).tracker
    assert (tr.move.every, tr.move.growth, tr.move.steps, tr.move.scale) == (4, 1.5, 2, 0.5)
    assert tr.ess_threshold == 0.5
    # move_window = 0 (the whole history) is what every move replays: still accepted
    tr = build_agents(_cfg(move_every=4, move_window=0)).tracker
    assert (tr.move.every, tr.move.growth) == (4, 3.0)


@pytest.mark.parametrize("tracker, match", [
    ({"rejuvenation": "mcmc"}, r"\[tracker\]: rejuvenation must be one of"),
    ({"human_guess": "maybe"}, r"\[tracker\]: human_guess must be one of"),
    ({"move_every": 0}, r"move_every must be an integer ≥ 1"),
    ({"move_window": 10}, r"\[tracker\] move_window = 10 is no longer supported"),
    ({"move_growth": 0.5}, r"move_growth must be a number ≥ 1"),
    ({"move_steps": 0}, r"move_steps must be an integer ≥ 1"),
    ({"move_scale": 0.0}, r"move_scale must be a number > 0"),
    ({"ess_threshold": 1.5}, r"ess_threshold must lie in \(0, 1\]"),
    ({"ess_threshold": 0.0}, r"ess_threshold must be a number > 0"),
])
def test_bad_tracker_keys_name_the_key(tracker, match):
    with pytest.raises(ModelFileError, match=match):
        _cfg(**tracker)


def test_round_trip_keeps_the_tracker_keys(tmp_path):
    cfg = _cfg(rejuvenation="jitter", move_growth=1.5, human_guess="random", ess_threshold=0.7)
    p = tmp_path / "m.toml"
    p.write_text(cfg.to_toml())
    assert load_model(p).tracker == cfg.tracker


def test_random_guess_in_the_loop_is_the_reproduction_setting():
    # b_H⁽⁰⁾ per seed from its own generator (as `pfhdp reproduce`), b_R⁽⁰⁾ uniform, the
    # particle prior around the guess with c = 200
    cfg = _cfg(human_guess="random")
    ag = build_agents(cfg)
    assert ag.tracker.prior_concentration == RANDOM_GUESS_CONCENTRATION
    res = simulate(ag, steps=3, seeds=[4, 5])
    TH = ag.game.num_thetas
    want = torch.stack([random_initial_guess(s, TH, ag.game.dtype) for s in (4, 5)])
    torch.testing.assert_close(ag.tracker.initial_guess, want)
    torch.testing.assert_close(res.belief_r[:, 0], torch.full((2, TH), 1 / TH))
    # the human starts near her guess, far from the robot's uniform belief
    assert (res.discrepancy[:, 0] > 0.05).all()
    again = simulate(build_agents(cfg), steps=3, seeds=[5])
    torch.testing.assert_close(again.belief_h[0], res.belief_h[1], rtol=0, atol=1e-5)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_cli_human_guess_random(tmp_path):
    out = tmp_path / "run"
    rc = main(["simulate", "chefworld-4x3", "--steps", "4", "--seeds", "2", "--human-guess",
               "random", "--out", str(out), "--no-progress"])
    assert rc == 0
    rows = _rows(out / "metrics.csv")
    assert len(rows) == 8 and "discrepancy" in rows[0]
    assert float(rows[0]["discrepancy"]) > 0.05  # the guess differs from the uniform b_R
    out2 = tmp_path / "run2"
    main(["simulate", "chefworld-4x3", "--steps", "4", "--seeds", "2", "--out", str(out2),
          "--no-progress"])
    rows2 = _rows(out2 / "metrics.csv")
    assert float(rows2[0]["discrepancy"]) < float(rows[0]["discrepancy"])


def test_cli_rejects_a_bad_human_guess(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "chefworld-4x3", "--human-guess", "wild", "--out", "x"])
    assert exc.value.code == 2
    assert "--human-guess" in capsys.readouterr().err
