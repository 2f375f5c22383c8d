"""make compare's metrics (workflow/compare.py) from two hand-made histories."""
import numpy as np
import pytest

from workflow.compare import metrics


def test_compare_metrics_from_two_histories():
    strain = np.array([1e-3, 2e-3, 3e-3])
    t_a = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [1, 1, 0, 0]], bool)
    t_b = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 1, 1, 0]], bool)
    ha = {"strain": strain, "stress": np.array([1.0, 2.0, 2.5]), "p_mean": np.array([-1.0, -2.0, -2.2]),
          "n_torn": t_a.sum(1), "torn_channels": t_a}
    hb = {"strain": strain, "stress": np.array([1.1, 2.1, 2.6]), "p_mean": np.array([-1.1, -2.0, -2.0]),
          "n_torn": t_b.sum(1), "torn_channels": t_b}
    sa, sb = {"end": "max_strain"}, {"error": "CouplingDiverged: ..."}
    m = metrics(ha, hb, sa, sb)
    assert m["rel_diff_sigma_max"] == pytest.approx(0.1 / 2.6)
    assert m["rel_diff_crack_initiation_strain"] == pytest.approx(1 / 3)
    assert m["torn_set_jaccard"] == pytest.approx(1 / 3)
    # past the first tear, at each strain: a = {1} against b = {} (0), then {0, 1} against {1, 2} (1/3)
    assert m["torn_set_jaccard_by_strain"] == [[2e-3, 0.0], [3e-3, pytest.approx(1 / 3)]]
    assert m["max_rel_diff_pressure"] == pytest.approx(0.1 / 1.1)      # before the first tear (strain 2e-3)
    assert m["end_monolithic"].startswith("CouplingDiverged") and m["final_strain_partitioned"] == 3e-3
    assert m["goal_met"] is False


def _run_folder(d, stress, torn, status="ok"):
    import json

    import h5py
    d.mkdir(parents=True)
    with h5py.File(d / "history.h5", "w") as f:
        f["strain"] = np.array([1e-3, 2e-3, 3e-3])
        f["stress"] = np.asarray(stress, float)
        f["p_mean"] = -np.asarray(stress, float) / 2
        f["torn_channels"] = np.asarray(torn, bool)
        f["n_torn"] = np.asarray(torn, bool).sum(1)
    (d / "summary.json").write_text(json.dumps({"status": status, "case": "gs094", "wall_s": 1.0}))


def test_compare_runs_judges_two_finished_folders(tmp_path):
    # the lumped-against-bonded study compares finished sweep runs: the second folder is the reference
    from workflow.compare import compare_runs
    t = [[0, 0, 0], [0, 1, 0], [1, 1, 0]]
    _run_folder(tmp_path / "p1" / "gs094", [1.0, 2.0, 2.4], t)
    _run_folder(tmp_path / "p2" / "gs094", [1.0, 2.0, 3.0], [[0, 0, 0], [0, 0, 0], [0, 1, 1]])
    res = compare_runs(tmp_path / "p1" / "gs094", tmp_path / "p2" / "gs094")
    assert res["status"] == "ok" and res["sigma_max_a_Pa"] == 2.4 and res["sigma_max_b_Pa"] == 3.0
    assert res["rel_diff_sigma_max"] == pytest.approx(0.2)
    assert res["rel_diff_crack_initiation_strain"] == pytest.approx(1 / 3)
    assert res["torn_set_jaccard"] == pytest.approx(1 / 3)
    assert res["first_torn_a"] == [1] and res["first_torn_b"] == [1, 2]     # where each run tore first
    out = tmp_path / "compare-p1-p2"
    assert (out / "compare.json").is_file() and (out / "compare_stress_strain.png").is_file()


def test_compare_against_a_bad_override_fails_in_one_line_before_any_run(capsys):
    from workflow.cli import main
    assert main(["compare", "gs094", "--against", "mechanics.grain_model=blob"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: mechanics.grain_model") and "lumped" in err and len(err.splitlines()) == 1
