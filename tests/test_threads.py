"""The library's thread default (``pfhdp_torch.threads``), in both directions: without a
setting of the caller's, the hot entry points run on one thread as the ``pfhdp`` commands
do; with one (made before or after the import, through torch, the environment or
:func:`pfhdp_torch.set_threads`), they run on it and leave it as it was. Each case runs in
a fresh interpreter, since the default is applied once per process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

#: runs the hot entry points on a tiny game and prints torch's thread count before, during
#: (from run_interaction's progress callback and the planner's evaluate) and after each
_ENTRY_POINTS = textwrap.dedent("""
    import json, sys
    seen = {}
    {setup}
    import torch
    import pfhdp_torch as pf
    from pfhdp_torch.inference.traces import traces_from_result

    cfg = pf.load_model("chefworld-4x3")
    cfg.tracker.num_particles = 8
    seen["after import"] = torch.get_num_threads()
    {after_import}
    agents = pf.build_agents(cfg)
    during = []
    res = pf.run_interaction(human=agents.human, robot=agents.robot, tracker=agents.tracker,
                             steps=3, seeds=[0, 1],
                             progress=lambda *_: during.append(torch.get_num_threads()))
    seen["run_interaction"] = sorted(set(during))
    planner = agents.human.planner
    planner.evaluate(torch.zeros(2, dtype=torch.long),
                     torch.full((2, agents.game.num_thetas), 1 / agents.game.num_thetas),
                     torch.tensor(1.0))
    seen["evaluate"] = torch.get_num_threads()
    ts = pf.TraceSet(traces_from_result(res.cpu(), game=agents.game, model=cfg.name,
                                        robot=agents.robot, tracker=agents.tracker),
                     agents.game)
    beta = torch.tensor(1.0, requires_grad=True)
    pf.trace_log_likelihood(ts, cfg, beta).backward()
    seen["trace_log_likelihood"] = torch.get_num_threads()
    pf.fit_beta(ts, cfg, method="grid", grid_size=9)
    seen["fit_beta"] = torch.get_num_threads()
    print(json.dumps(seen))
""")


def _run(setup: str = "", after_import: str = "", env: dict | None = None) -> dict:
    full_env = {k: v for k, v in os.environ.items()
                if k not in ("PFHDP_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    full_env.update(env or {})
    code = _ENTRY_POINTS.replace("{setup}", setup).replace("{after_import}", after_import)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=full_env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _other_count() -> int:
    """A count that is neither one nor torch's own default on this machine."""
    from pfhdp_torch.threads import _physical_cores

    return _physical_cores() + 1


def _assert_all(seen: dict, n: int) -> None:
    assert seen == {"after import": n, "run_interaction": [n], "evaluate": n,
                    "trace_log_likelihood": n, "fit_beta": n}, seen


def test_without_a_setting_the_library_runs_on_one_thread_like_the_cli():
    _assert_all(_run(), 1)


def test_torch_imported_first_without_a_setting_still_gets_one_thread():
    # the notebook order: torch first, at its own default count
    _assert_all(_run(setup="import torch"), 1)


def test_a_count_the_caller_set_before_the_import_is_kept():
    n = _other_count()
    _assert_all(_run(setup=f"import torch; torch.set_num_threads({n})"), n)


def test_a_count_the_caller_sets_after_the_import_is_kept():
    # the default was applied on import (one thread); the caller's later choice stands
    for after in ("torch.set_num_threads(2)", "pf.set_threads(2)"):
        seen = _run(after_import=after)
        assert seen.pop("after import") == 1
        assert seen == {"run_interaction": [2], "evaluate": 2, "trace_log_likelihood": 2,
                        "fit_beta": 2}, (after, seen)


@pytest.mark.parametrize("var", ["OMP_NUM_THREADS", "PFHDP_NUM_THREADS"])
def test_a_count_from_the_environment_is_kept(var):
    _assert_all(_run(env={var: "2"}), 2)


def test_set_threads_refuses_a_bad_count():
    import pfhdp_torch as pf
    from pfhdp_torch.threads import ThreadSettingError

    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ThreadSettingError, match=r"set_threads: n must be a positive "
                                                     r"integer, got"):
            pf.set_threads(bad)


def test_caller_has_set_threads_reads_the_environment_and_torch(monkeypatch):
    import torch

    from pfhdp_torch import threads

    before = torch.get_num_threads()
    try:
        for v in threads.CALLER_ENV_VARS:
            monkeypatch.delenv(v, raising=False)
        torch.set_num_threads(threads._physical_cores())
        assert not threads.caller_has_set_threads()
        torch.set_num_threads(threads._physical_cores() + 1)
        assert threads.caller_has_set_threads()
        assert not threads.caller_has_set_threads(torch_was_loaded=False)
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        assert threads.caller_has_set_threads(torch_was_loaded=False)
    finally:
        torch.set_num_threads(before)
