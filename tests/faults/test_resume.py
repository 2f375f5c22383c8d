"""kill -9 of YADE, FreeFEM or the coordinator at a chosen increment, then --resume: the history is
bit-identical to that of an uninterrupted run (the run is deterministic; checkpoints every 2 increments)."""
import os
import re
import signal
import time

import pytest

from .helpers import (final, history, owned_temp_dirs, partial, run, same_history, solver_pid, start, summary,
                      wait_increments, children)

pytestmark = [pytest.mark.yade, pytest.mark.freefem]
TIMING = {"wall_s", "sm_wall_s", "solver_wait_s", "increments_wall_before_first_tear_s", "increments_wall_from_first_tear_s", "pid", "started", "finished", "final_dir", "resumed_from_increment", "solvers_started"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("uninterrupted")
    r = run(d)
    assert r.returncode == 0, r.stderr
    return history(final(d)), summary(final(d))


def _gone(pid, timeout=5.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if open(f"/proc/{pid}/stat").read().split()[2] == "Z":
                return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("victim", ["coordinator", "yade", "freefem"])
def test_kill9_at_increment_3_then_resume_gives_a_bit_identical_history(tmp_path, reference, victim):
    p = start(tmp_path)
    try:
        wait_increments(tmp_path, p, 3)
        kids = children(p.pid)
        os.kill(p.pid if victim == "coordinator" else solver_pid(p.pid, victim), signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    if victim == "coordinator":
        assert p.returncode == -signal.SIGKILL
        assert all(_gone(k) for k in kids)                  # PR_SET_PDEATHSIG took the solvers with it
        left = summary(partial(tmp_path))
        assert left["status"] == "running" and left["pid"] == p.pid   # honest: unfinished, and whose
        assert owned_temp_dirs(p.pid) != []                 # a SIGKILLed coordinator cannot clean up ...
        other = run(tmp_path, ["mechanics.max_strain=0.007"], resume=True)
        assert other.returncode == 2
        assert other.stderr.strip() == (
            f"error: --resume: mechanics.max_strain = 0.007 but the checkpoint in {partial(tmp_path)} was made "
            f"with 0.006: resume with the same case and SET values")
    else:
        assert p.returncode == 1
        name = {"yade": "YADE", "freefem": "FreeFEM"}[victim]
        last = err.strip().splitlines()[-1]
        assert re.fullmatch(rf"error: case gs094 failed: SolverDied: {name} stopped \(exit code -9\)(, with no output|"
                            rf"; its last output: \(more in results/gs094/run.log\))", last), last
        assert summary(final(tmp_path))["status"] == "failed"
    r = run(tmp_path, resume=True)
    assert r.returncode == 0, r.stderr
    assert "resuming from the checkpoint at increment" in r.stderr
    if victim == "coordinator":
        assert owned_temp_dirs(p.pid) == []                 # ... the next start removes its pipe folders
    s = summary(final(tmp_path))
    assert s["status"] == "ok" and s["resumed_from_increment"] in (2, 4)
    hist_ref, sum_ref = reference
    assert same_history(history(final(tmp_path)), hist_ref) == []
    assert {k: v for k, v in s.items() if k not in TIMING} == {k: v for k, v in sum_ref.items() if k not in TIMING}
    assert not (final(tmp_path) / "checkpoint").exists()    # an ok run has nothing left to resume


@pytest.mark.parametrize("solver, victim", [("yade", "yade"), ("reference", "freefem")])
def test_a_bonded_run_killed_at_increment_3_resumes_to_a_bit_identical_history(tmp_path, solver, victim):
    # the bonded grain model checkpoints through the same YADE server (Omega.save of its sub-particles,
    # bonds and members; the dilatation term is rebuilt by the fresh process's set-up); its static
    # reference keeps q and the Ludwik shifts of contacts and bonds, and its Newton steps do not depend
    # on the factors it kept before (adapters/mechanics/reference.py, solve)
    bonded = ["mechanics.grain_model=\"bonded\"", "mechanics.sub_particles=8", f"mechanics.solver={solver}"]
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    r = run(tmp_path / "a", bonded)
    assert r.returncode == 0, r.stderr
    p = start(tmp_path / "b", bonded)
    try:
        wait_increments(tmp_path / "b", p, 3)
        os.kill(solver_pid(p.pid, victim), signal.SIGKILL)
        p.communicate(timeout=60)
    finally:
        p.kill()
    r = run(tmp_path / "b", bonded, resume=True)
    assert r.returncode == 0, r.stderr
    s, ref = summary(final(tmp_path / "b")), summary(final(tmp_path / "a"))
    assert s["status"] == "ok" and s["grain_model"] == "bonded" and s["resumed_from_increment"] in (2, 4)
    assert same_history(history(final(tmp_path / "b")), history(final(tmp_path / "a"))) == []
    assert {k: v for k, v in s.items() if k not in TIMING} == {k: v for k, v in ref.items() if k not in TIMING}


def test_resume_without_a_checkpoint_is_refused_in_one_line(tmp_path):
    r = run(tmp_path, resume=True)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"error: --resume: case gs094 has no checkpoint to continue (looked in {partial(tmp_path)} "
                                f"and in {final(tmp_path)}, which must hold an interrupted or failed run; "
                                f"output.checkpoint_every > 0 writes them)")


def test_resuming_an_interrupted_run_keeps_it_in_previous_and_the_sweep_folder_in_place(tmp_path):
    # 20 increments, so that the SIGTERM after the third always lands before the run ends (with the
    # module's 6 the run could finish first on a loaded machine); its own uninterrupted reference
    longer = ["mechanics.max_strain=0.02"]
    (tmp_path / "ref").mkdir()
    ref = run(tmp_path / "ref", longer)
    assert ref.returncode == 0, ref.stderr[-2000:]
    reference = (history(final(tmp_path / "ref")),)
    p = start(tmp_path, longer)
    try:
        wait_increments(tmp_path, p, 3)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    stopped = summary(final(tmp_path))
    assert stopped["status"] == "interrupted", err[-3000:]
    (final(tmp_path) / "sweep").mkdir()                 # another command's folder under results/gs094/
    (final(tmp_path) / "sweep" / "sweep.csv").write_text("rows")
    r = run(tmp_path, longer, resume=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert summary(final(tmp_path))["status"] == "ok"
    assert same_history(history(final(tmp_path)), reference[0]) == []
    assert (final(tmp_path) / "sweep" / "sweep.csv").read_text() == "rows"      # moved along, not copied
    (kept,) = (tmp_path / "results" / "gs094.previous").iterdir()
    stamp = re.sub(r"[-:]", "", stopped["finished"])[:15]
    assert kept.name == f"{stamp}_{stopped['case_hash'][:8]}"
    assert summary(kept) == stopped and not (kept / "sweep").exists()
    assert len(history(kept)["strain"]) == stopped["increments"]
