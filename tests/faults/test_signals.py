"""Signals and hangs on a real coordinator with real YADE and FreeFEM (tiny scene, ~3 s a run)."""
import os
import re
import signal
import time

import pytest

from .helpers import (final, listening_sockets, owned_temp_dirs, partial, solver_pid, start, summary,
                      wait_increments, history, children)

pytestmark = [pytest.mark.yade, pytest.mark.freefem]


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_ends_the_run_as_interrupted_with_the_history_so_far(tmp_path, sig, code):
    p = start(tmp_path)
    try:
        wait_increments(tmp_path, p, 3)
        kids = children(p.pid)
        assert len(kids) == 2                                  # YADE and FreeFEM
        assert listening_sockets([p.pid, *kids]) == []         # pipes only, no port
        assert summary(partial(tmp_path))["status"] == "running"
        t0 = time.monotonic()
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        p.kill()
    assert p.returncode == code
    assert took < 10                     # "within seconds"
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"interrupted: case gs094 stopped by {sig.name}; the history so far and the last "
                        rf"checkpoint are in results/gs094/ \(continue: make case CASE=gs094 RESUME=1\)", last), last
    assert "Traceback" not in err
    s = summary(final(tmp_path))
    assert s["status"] == "interrupted" and s["error"] == f"Interrupted: stopped by {sig.name}"
    assert not partial(tmp_path).exists()
    assert len(history(final(tmp_path))["strain"]) >= 3
    assert "INTERRUPTED" in (final(tmp_path) / "run.log").read_text()
    for k in kids:                                             # the solvers are stopped ...
        assert not os.path.exists(f"/proc/{k}") or "Z" in open(f"/proc/{k}/stat").read().split()[2]
    assert owned_temp_dirs(p.pid) == []                        # ... and their pipe folders removed


@pytest.mark.parametrize("solver, calls", [("yade", "advance|save|restore"), ("freefem", "solve")])
def test_a_stopped_solver_ends_the_run_with_solver_timeout(tmp_path, solver, calls):
    # deadline = max(min_s = 2 s, 5 x the longest measured call (~0.2 s)) = 2 s; no checkpoints, whose first
    # call (before its cost is measured) would have the start-up deadline
    p = start(tmp_path, ["watchdog.min_s=2", "watchdog.cost_factor=5", "output.checkpoint_every=0"])
    try:
        wait_increments(tmp_path, p, 2)
        pid = solver_pid(p.pid, solver)
        t0 = time.monotonic()
        os.kill(pid, signal.SIGSTOP)
        _, err = p.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        p.kill()
    assert p.returncode == 1
    name = {"yade": "YADE", "freefem": "FreeFEM"}[solver]
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(rf"error: case gs094 failed: SolverTimeout: {name}: the '({calls})' call got no answer within "
                        rf"its deadline of 2 s \(.*\); the solver was killed", last), last
    assert took < 2 + 5                  # the deadline plus the 0.5 s polling and the clean-up
    s = summary(final(tmp_path))
    assert s["status"] == "failed" and s["error"].startswith(f"SolverTimeout: {name}")
    assert not os.path.exists(f"/proc/{pid}") or "Z" in open(f"/proc/{pid}/stat").read().split()[2]
    assert owned_temp_dirs(p.pid) == []


def test_a_second_run_of_a_running_case_is_refused_with_the_first_ones_pid(tmp_path):
    from .helpers import run
    # 30 increments (~15 s): the first run must still be running when the second one starts, also on a
    # loaded machine (the 6 of the tiny scene could end before the second coordinator had imported)
    longer = ["mechanics.max_strain=0.03"]
    p = start(tmp_path, longer)
    try:
        wait_increments(tmp_path, p, 1)
        second = run(tmp_path, longer)
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=30)
    finally:
        p.kill()
    assert second.returncode == 2
    assert second.stderr.strip() == (f"error: case gs094 is already running (pid {p.pid}, writing "
                                     f"{partial(tmp_path)}); wait for it or stop it (kill -TERM {p.pid})")
    assert summary(final(tmp_path))["pid"] == p.pid          # the first run's files, not mixed
