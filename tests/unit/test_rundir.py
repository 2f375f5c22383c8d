"""Run folders (workflow/rundir.py): a run that replaces <case>/ keeps the finished run it held."""
import json
import os

import pytest

from workflow.config import CaseError, case_hash, load_case
from workflow.rundir import RunDir, check_name

HASH_A, HASH_B = "a1b2c3d4e5f60718", "0f1e2d3c4b5a6978"


def end_run(rd: RunDir, keep: int, status="ok", finished="2024-03-01T10:00:00+0000", case_hash=HASH_A,
            files=None, summary=True):
    """A run's work folder as run.py leaves it, then finish(keep)."""
    rd.fresh()
    if summary:
        s = {"status": status, "case_hash": case_hash}
        if finished is not None:
            s["finished"] = finished
        (rd.work / "summary.json").write_text(json.dumps(s))
    for name, text in (files or {}).items():
        (rd.work / name).parent.mkdir(parents=True, exist_ok=True)
        (rd.work / name).write_text(text)
    return rd.finish(keep)


def contents(folder):
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_second_finish_keeps_the_first_run_under_previous(tmp_path):
    rd = RunDir(tmp_path, "gs094")
    end_run(rd, 5, finished="2024-03-01T10:00:00+0000", case_hash=HASH_A,
            files={"history.h5": "first", "series/step_0.h5": "s0"})
    first = contents(rd.final)
    end_run(rd, 5, finished="2024-03-01T11:00:00+0000", case_hash=HASH_B, files={"history.h5": "second"})
    assert json.loads((rd.final / "summary.json").read_text())["case_hash"] == HASH_B
    assert (rd.final / "history.h5").read_text() == "second" and not (rd.final / "series").exists()
    kept = tmp_path / "gs094.previous" / "20240301T100000_a1b2c3d4"
    assert sorted(p.name for p in (tmp_path / "gs094.previous").iterdir()) == [kept.name]
    assert contents(kept) == first                                    # every file, as it was
    assert not rd.work.exists() and not list(tmp_path.glob(".gs094.old-*"))


def test_archived_names_never_collide(tmp_path):
    rd = RunDir(tmp_path, "c")
    for text in ("1", "2", "3", "4"):                                   # same finish time and hash
        end_run(rd, 5, files={"n": text})
    prev = tmp_path / "c.previous"
    assert sorted(p.name for p in prev.iterdir()) == [
        "20240301T100000_a1b2c3d4", "20240301T100000_a1b2c3d4-2", "20240301T100000_a1b2c3d4-3"]
    assert [(prev / n / "n").read_text() for n in sorted(p.name for p in prev.iterdir())] == ["1", "2", "3"]


def test_keep_previous_limits_the_count_oldest_removed_first(tmp_path):
    rd = RunDir(tmp_path, "c")
    for i in range(5):
        end_run(rd, 2, finished=f"2024-03-01T10:00:0{i}+0000", files={"n": str(i)})
    prev = tmp_path / "c.previous"
    assert sorted(p.name for p in prev.iterdir()) == ["20240301T100002_a1b2c3d4", "20240301T100003_a1b2c3d4"]
    assert (rd.final / "n").read_text() == "4"
    end_run(rd, 1, finished="2024-03-01T10:00:05+0000")                # a lower limit applies at once
    assert sorted(p.name for p in prev.iterdir()) == ["20240301T100004_a1b2c3d4"]


def test_keep_previous_zero_deletes_the_replaced_run(tmp_path):
    rd = RunDir(tmp_path, "c")
    end_run(rd, 0, files={"n": "1"})
    end_run(rd, 0, files={"n": "2"})
    assert (rd.final / "n").read_text() == "2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]        # no c.previous/, no .old folder
    end_run(rd, 3, files={"n": "3"})
    end_run(rd, 0, files={"n": "4"})                                   # earlier archives go too
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c"]


@pytest.mark.parametrize("left", [dict(summary=False), dict(status="running")])
def test_an_unfinished_folder_is_not_archived_as_finished(tmp_path, left):
    rd = RunDir(tmp_path, "c")
    rd.final.mkdir()
    if left.get("summary", True):
        (rd.final / "summary.json").write_text(json.dumps({"status": left["status"], "case_hash": HASH_A}))
    (rd.final / "stray.txt").write_text("x")
    end_run(rd, 5, files={"n": "new"})
    assert not (tmp_path / "c.previous").exists()
    assert contents(rd.final) == {"n": "new", "summary.json": (rd.final / "summary.json").read_text()}


def test_failed_and_interrupted_runs_are_finished_runs_too(tmp_path):
    rd = RunDir(tmp_path, "c")
    end_run(rd, 5, status="failed", finished="2024-03-01T10:00:00+0000")
    end_run(rd, 5, status="interrupted", finished="2024-03-01T10:00:01+0000")
    end_run(rd, 5)
    assert sorted(p.name for p in (tmp_path / "c.previous").iterdir()) == [
        "20240301T100000_a1b2c3d4", "20240301T100001_a1b2c3d4"]


def test_without_finished_or_hash_the_name_is_the_summary_mtime_and_nohash(tmp_path):
    rd = RunDir(tmp_path, "c")
    end_run(rd, 5, finished=None, case_hash=None)
    t = 1700000000                                                      # 2023-11-14 local time
    os.utime(rd.final / "summary.json", (t, t))
    end_run(rd, 5)
    import time
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(t))
    assert [p.name for p in (tmp_path / "c.previous").iterdir()] == [f"{stamp}_nohash"]


def test_other_commands_folders_stay_with_the_case_and_leave_the_archive(tmp_path):
    rd = RunDir(tmp_path, "gs094")
    (rd.final / "sweep" / "seed-1" / "gs094").mkdir(parents=True)       # a sweep before any run of the case
    (rd.final / "sweep" / "sweep.csv").write_text("rows")
    end_run(rd, 5, files={"n": "1"})
    assert (rd.final / "sweep" / "sweep.csv").read_text() == "rows" and (rd.final / "sweep" / "seed-1").is_dir()
    (rd.final / "compare" / "partitioned").mkdir(parents=True)
    end_run(rd, 5, finished="2024-03-01T11:00:00+0000", files={"n": "2"})
    assert (rd.final / "sweep" / "sweep.csv").read_text() == "rows" and (rd.final / "compare" / "partitioned").is_dir()
    (kept,) = (tmp_path / "gs094.previous").iterdir()
    assert sorted(p.name for p in kept.iterdir()) == ["n", "summary.json"]


def test_finish_inside_a_sweep_run_directory_archives_there(tmp_path):
    run_dir = tmp_path / "gs094" / "sweep" / "target_gs-0.94__seed-1"      # output.directory of a sweep's run
    rd = RunDir(run_dir, "gs094")
    end_run(rd, 5, case_hash=HASH_A, files={"n": "1"})
    end_run(rd, 5, finished="2024-03-01T11:00:00+0000", case_hash=HASH_B, files={"n": "2"})
    assert (run_dir / "gs094" / "n").read_text() == "2"
    assert (run_dir / "gs094.previous" / "20240301T100000_a1b2c3d4" / "n").read_text() == "1"


def test_sweep_resume_reads_the_current_run_never_an_archived_one(tmp_path):
    from workflow.sweep import Run, finished_earlier
    run_dir = tmp_path / "seed-1"
    rd = RunDir(run_dir, "gs094")
    end_run(rd, 5, case_hash=HASH_A)                                    # the point's case, finished
    end_run(rd, 5, status="failed", case_hash=HASH_B)                   # then a run of another case failed
    run = Run("seed-1", {}, [], run_dir, HASH_A, case_name="gs094")
    assert list((run_dir / "gs094.previous").iterdir())                 # the ok run of HASH_A is archived...
    assert finished_earlier(run) is None                                # ...and not taken for the current one
    end_run(rd, 5, case_hash=HASH_A)
    assert finished_earlier(run)["case_hash"] == HASH_A


@pytest.mark.parametrize("name", ["gs094.previous", "gs094.partial"])
def test_a_case_may_not_be_named_like_the_folders_of_another(name):
    assert check_name(name) is not None
    with pytest.raises(ValueError, match="may not end in"):
        RunDir("results", name)


def test_keep_previous_is_validated_and_not_part_of_the_case_hash():
    assert load_case("smoke")["output"]["keep_previous"] == 5
    assert load_case("smoke", ["output.keep_previous=0"])["output"]["keep_previous"] == 0
    for bad, words in (("-1", ">= 0"), ("1.5", "integer"), ("true", "integer")):
        with pytest.raises(CaseError, match=f"output.keep_previous = .*{words}"):
            load_case("smoke", [f"output.keep_previous={bad}"])
    assert case_hash(load_case("smoke", ["output.keep_previous=0"])) == case_hash(load_case("smoke"))


def test_a_signal_that_reaches_another_thread_waits_for_the_deferred_block_to_end():
    # the kernel hands a process-directed SIGTERM to any thread that does not block it (the watchdog's
    # timers); Python then runs the handler in the main thread, inside the block: the block must still
    # finish (the final rename) and the run end as interrupted after it
    import signal
    import threading
    import time

    from workflow.rundir import Interrupted, interrupts_raise, signals_deferred
    done = []
    with pytest.raises(Interrupted):
        with interrupts_raise():
            # started before the block, the thread does not inherit the block's signal mask
            t = threading.Thread(target=time.sleep, args=(0.3,))
            t.start()
            with signals_deferred():
                signal.pthread_kill(t.ident, signal.SIGTERM)
                time.sleep(0.1)                  # the handler runs in the main thread during this
                done.append("body finished")
            done.append("after the block")       # not reached: the held signal is raised at the block's end
    t.join()
    assert done == ["body finished"]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_a_signal_whose_exception_was_swallowed_is_raised_again_between_increments():
    import os
    import signal
    import time

    from workflow.rundir import Interrupted, interrupts_raise, raise_if_interrupted

    class Swallows:
        def __del__(self):                    # Python ignores an exception raised here
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)                  # the handler runs (and raises) inside this call

    with interrupts_raise():
        raise_if_interrupted()                # nothing fired: nothing raised
        Swallows()                            # freed at once: the SIGTERM's Interrupted is swallowed
        with pytest.raises(Interrupted, match="SIGTERM"):
            raise_if_interrupted()
    raise_if_interrupted()                    # outside a run: nothing
