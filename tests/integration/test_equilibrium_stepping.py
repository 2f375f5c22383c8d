"""Equilibrium stepping of the YADE lumped model (``mechanics.stepping = "equilibrium"``, real YADE) on the
40-grain TINY scene, dry: every increment stops on the criterion it states (the unbalanced force ratio,
recomputed here from the returned forces, at most mechanics.equilibrium_tol), the number of DEM steps
follows the state rather than a fixed count, and the stress is the static reference mechanics' within the
tolerance stated below, where fixed stepping's first increment is not."""
import numpy as np
import pytest

from adapters.mechanics import increment_time
from workflow.config import load_case
from workflow.solidification import solidify

from ..loops import TINY, mechanics, reference

pytestmark = pytest.mark.yade

DRY = TINY + ["effects.flow=false", "effects.failure=false"]


def unbalanced_forces(scene, st) -> float:
    """Mean |resultant force on the free translations| over the grains with a free degree of freedom,
    over the mean |F_n| + |F_s| of the channels carrying one: the force part of the server's measure
    (which adds the moments), from what the advance returned."""
    free = ~scene.blocked
    has_free = free.any(axis=1) | ~scene.blocked_rot.all(axis=1)
    res = np.linalg.norm(np.where(free, st.grain_force, 0.0), axis=1)
    fc = st.normal_force + st.shear_force
    return float(res[has_free].mean() / fc[fc > 0].mean())


def run(stepping, pressures):
    case = load_case("gs094", DRY + [f"mechanics.stepping={stepping}"])
    ms = solidify(case)
    dt = increment_time(case.settings.mechanics)
    C = len(ms.channels.half_width)
    ref = reference(case, ms)
    out = []
    with mechanics(case, ms) as mech:
        for p in pressures:
            p_rel = np.full(C, p)
            st = mech.advance(p_rel, np.zeros(C, bool), dt)
            sr = ref.advance(p_rel, np.zeros(C, bool), dt)
            out.append((st.stress(mech.scene, 1), sr.stress(ref.scene, 1), unbalanced_forces(mech.scene, st),
                        mech.last_unbalanced, mech.last_dem_steps, st.kinetic_state / st.elastic))
    return case, out


def test_equilibrium_stepping_stops_static_and_gives_the_static_stress():
    # three dry increments, then one with a suction of 0.1 MPa on every channel (a load step)
    case, out = run("equilibrium", [0.0, 0.0, 0.0, -1e5])
    m = case.settings.mechanics
    steps = [o[4] for o in out]
    for sigma, sigma_ref, uf_here, uf_server, n, ke in out:
        assert uf_here <= uf_server <= m.equilibrium_tol          # the state it stopped in is balanced
        assert ke <= 0.5 * m.ke_ratio_max
        assert 1 < n < 1 + m.settle_steps                          # stopped by the criterion, not the cap
        # static reference within 1%: YADE's contact kinematics (rotating normals and shear frames) is
        # geometrically nonlinear, the reference linear (docs/deformation.md: -0.3 to -0.8% on gs094);
        # measured -0.19, -0.30, -0.42, -0.18%
        assert sigma == pytest.approx(sigma_ref, rel=0.01)
    assert len(set(steps)) > 1                   # the count follows the state, not a fixed number


def test_fixed_stepping_of_the_same_increments_is_neither_balanced_nor_static():
    # what the criterion buys: the default 1000 fixed steps end the first increment far from balance
    # (measured r = 0.073) and its stress outside the tolerance the equilibrium stepping meets (+3.5%)
    case, out = run("fixed", [0.0])
    sigma, sigma_ref, uf_here, uf_server, n, _ = out[0]
    assert n == case.settings.mechanics.steps_per_increment
    assert uf_server > case.settings.mechanics.equilibrium_tol
    assert abs(sigma / sigma_ref - 1) > 0.01


def test_a_checkpoint_keeps_the_prediction_so_a_resumed_increment_is_bit_identical(tmp_path):
    # the predictor extrapolates from the last two increment starts: the checkpoint carries them
    case = load_case("gs094", DRY + ["mechanics.stepping=equilibrium"])
    ms = solidify(case)
    dt = increment_time(case.settings.mechanics)
    C = len(ms.channels.half_width)
    p, torn = np.full(C, -1e4), np.zeros(C, bool)
    with mechanics(case, ms) as mech:
        for _ in range(2):
            mech.advance(p, torn, dt)
        d = mech.dump(tmp_path / "yade.bin")
        on = mech.advance(p, torn, dt)
        steps_on = mech.last_dem_steps
    assert len(d["starts_t"]) == 2
    with mechanics(case, ms) as mech:
        mech.load(tmp_path / "yade.bin", d)
        again = mech.advance(p, torn, dt)
        assert mech.last_dem_steps == steps_on
    assert np.array_equal(again.width, on.width) and np.array_equal(again.grain_force, on.grain_force)
