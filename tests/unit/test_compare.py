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
