"""The end of a tensile test: unstable crack growth only where the static reference mechanics has no
equilibrium either (workflow/scenes/fracture.py, adapters/mechanics/reference.py:mechanism_ratio)."""
import numpy as np

from adapters.coupling import CouplingDiverged
from adapters.mechanics.reference import mechanism_ratio
from workflow.scenes.fracture import FractureCriterion

from ..loops import reference, tiny_scene


def lost_after_tearing(static_ratio):
    fc = FractureCriterion("tensile", 0.5, monolithic=False, mechanism_ratio=1e-2)
    fc.observe(0.01, 2e6)
    exc = CouplingDiverged("not quasi-static", 3, "dynamic")
    return fc, fc.unstable_growth(exc, True, 1.2e6, static=lambda: static_ratio)


def test_a_dynamic_failure_is_unstable_growth_only_if_the_static_grains_are_a_mechanism():
    fc, unstable = lost_after_tearing(0.5)
    assert unstable and fc.status == "fractured (unstable crack growth)" and fc.unstable == 3
    fc, unstable = lost_after_tearing(1e-6)
    assert not unstable and fc.status == "max_strain" and fc.static_ratio == 1e-6
    fc, unstable = lost_after_tearing(np.inf)           # Newton found no equilibrium at all
    assert unstable


def test_no_check_before_tearing_or_above_eighty_percent_of_sigma_max():
    fc = FractureCriterion("tensile", 0.5, monolithic=False)
    fc.observe(0.01, 2e6)
    called = []
    exc = CouplingDiverged("lost", 0, "equilibrium")
    assert not fc.unstable_growth(exc, False, 1.0e6, static=lambda: called.append(1) or 1.0)
    assert not fc.unstable_growth(exc, True, 1.9e6, static=lambda: called.append(1) or 1.0)
    assert called == [] and fc.static_ratio is None
    # the fraction is failure.unstable_stress_fraction: at 0.99 the same failure past the peak is judged
    fc = FractureCriterion("tensile", 0.5, monolithic=False, unstable_stress_fraction=0.99)
    fc.observe(0.01, 2e6)
    assert fc.unstable_growth(exc, True, 1.9e6, static=lambda: called.append(1) or 1.0)
    assert called == [1]


def test_the_intact_grains_hold_statically():
    # pulled to a strain of 1e-3 with every channel intact and a suction of 0.1 MPa: the regularisation
    # carries a fraction of order eps (1e-6) of the contact forces, far below failure.mechanism_ratio
    case, ms = tiny_scene()
    ref = reference(case, ms)
    C = len(ms.channels.half_width)
    t = 1e-3 / case["mechanics"]["strain_rate"]
    ratio = mechanism_ratio(ref, np.zeros(C, bool), np.full(C, -1e5), t)
    assert 0.0 <= ratio < 1e-3 < case["failure"]["mechanism_ratio"]
