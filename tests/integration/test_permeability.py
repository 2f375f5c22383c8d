"""Permeability scene: the reported Carman-Kozeny figures against the formula written out here."""
import numpy as np
import pytest

from workflow.config import load_case
from workflow.run import run_case
from workflow.scenes.permeability import carman_kozeny


def test_carman_kozeny_is_one_fifth_of_the_cubed_liquid_fraction():
    # paper eq. 7, K S_s^2 = (1 - g_s)^3 / 5: exact numbers, not the function against itself
    assert carman_kozeny(0.5) == pytest.approx(0.025, rel=1e-15)
    assert carman_kozeny(0.9) == pytest.approx(2e-4, rel=1e-12)
    g = np.array([0.4, 0.94, 0.98])
    assert carman_kozeny(g) == pytest.approx((1 - g) ** 3 / 5, rel=1e-15)


def test_the_scene_reports_carman_kozeny_and_the_ratio_to_it(tmp_results):
    s = run_case(load_case("smoke", ["flow.solver=scipy", "output.png=false"]))
    gs = s["gs"]
    assert s["carman_kozeny"] == pytest.approx((1 - gs) ** 3 / 5, rel=1e-12)
    assert s["KSs2"] == pytest.approx(s["permeability_m2"] * s["Ss_per_m"] ** 2, rel=1e-12)
    assert s["KSs2_over_carman_kozeny"] == pytest.approx(s["KSs2"] / ((1 - gs) ** 3 / 5), rel=1e-12)
