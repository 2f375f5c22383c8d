"""Sweep tables and retries: paired.csv (workflow.sweep.paired_steps) and which failed runs are retried (retryable)."""
import math

from workflow.sweep import Run, paired_steps


def _run(gs, seed, y, status="ok"):
    return Run(f"{gs}-{seed}", {"solidification.target_gs": gs, "geometry.seed": seed}, [], None, "",
               status=status, summary={} if y is None else {"sigma_max_Pa": y})


SPEC = {"solidification.target_gs": [0.94, 0.96, 0.90], "geometry.seed": [1, 2, 3]}


def test_steps_are_per_seed_differences_in_order_of_the_swept_value():
    # seed s has an offset 10 s (the RVE's spread); each step adds 1 + 0.1 s: resolved on every seed
    runs = [_run(gs, s, 10.0 * s + {0.90: 0.0, 0.94: 1.0 + 0.1 * s, 0.96: 3.0 + 0.3 * s}[gs])
            for gs in SPEC["solidification.target_gs"] for s in SPEC["geometry.seed"]]
    rows = paired_steps(runs, SPEC, ["sigma_max_Pa"])
    assert [(r["from"], r["to"]) for r in rows] == [(0.90, 0.94), (0.94, 0.96)]
    first, second = rows
    assert first["n_seeds"] == 3 and first["n_up"] == 3 and first["n_down"] == 0
    assert math.isclose(first["step_mean"], 1.2) and math.isclose(first["step_std"], 0.1)
    assert math.isclose(first["ratio"], 12.0)
    assert math.isclose(second["step_mean"], 2.4) and math.isclose(second["step_std"], 0.2)


def test_a_seed_missing_at_either_value_is_left_out_of_that_step_only():
    runs = [_run(0.90, 1, 1.0), _run(0.90, 2, 2.0), _run(0.90, 3, 3.0, status="failed"),
            _run(0.94, 1, 2.0), _run(0.94, 2, 1.0), _run(0.94, 3, 9.0),
            _run(0.96, 1, 3.0), _run(0.96, 2, None), _run(0.96, 3, 10.0)]
    first, second = paired_steps(runs, SPEC, ["sigma_max_Pa"])
    assert first["n_seeds"] == 2 and first["n_up"] == 1 and first["n_down"] == 1
    assert math.isclose(first["step_mean"], 0.0)
    assert second["n_seeds"] == 2 and second["n_up"] == 2        # seed 2 reports no sigma_max at 0.96
    assert math.isclose(second["step_mean"], 1.0) and second["step_std"] == 0.0 and math.isnan(second["ratio"])


def test_no_table_without_two_seeds():
    assert paired_steps([_run(0.90, 1, 1.0), _run(0.94, 1, 2.0)],
                        {"solidification.target_gs": [0.90, 0.94], "geometry.seed": [1]}, ["sigma_max_Pa"]) == []
    assert paired_steps([], {"geometry.seed": [1, 2]}, ["sigma_max_Pa"]) == []


def test_a_runs_own_verdict_is_not_retried_and_a_crash_or_a_kill_is():
    from workflow.sweep import retryable
    run = Run("r", {}, [], None, "abc")

    def result(summary):
        return {"returncode": 1, "summary": summary, "tail": ""}
    verdict = {"case_hash": "abc", "status": "failed", "error": "RunFailed: channel 1659 width 0.00139 m ..."}
    assert not retryable(run, result(verdict))
    assert not retryable(run, result({**verdict, "error": "CouplingDiverged: increment at strain 0.01 ..."}))
    assert retryable(run, result(None))                                          # no summary: a crash
    assert retryable(run, result({**verdict, "error": "Interrupted: stopped by SIGTERM"}))
    assert retryable(run, result({**verdict, "error": "SolverTimeout: yade: the 'advance' call ..."}))
    assert retryable(run, result({**verdict, "case_hash": "other"}))            # another case: not its verdict
