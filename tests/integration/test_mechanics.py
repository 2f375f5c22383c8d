"""Deformation module with the real YADE: suction, contact, Ludwik creep, time-step independence,
no open port, a clear error when YADE dies."""
import os
import signal

import numpy as np
import pytest

from adapters.mechanics.base import MechScene
from adapters.process import SolverDied
from workflow.config import load_case
from workflow.run import run_case

from ..faults.helpers import listening_sockets
from ..loops import mechanics
from ..scenes import E, KS, MAT, M, assert_creeps_at_ludwik_rate, two_grains

pytestmark = pytest.mark.yade

def yade(scene, viscoplastic=False, dt_step=1e-4, damping=0.7):
    from adapters.mechanics.yade import YadeMechanics
    return YadeMechanics(scene, MAT, 1e-7, viscoplastic, dt_step=dt_step, damping=damping, mass_factor=4.0)


def test_suction_gives_stress_minus_p(tmp_results):
    # tolerance 2%: E_c shear of the channels adds E_c * strain-like terms, ~0.4% at this strain
    s = run_case(load_case("suction", ["output.png=false"]))
    assert s["status"] == "ok"
    assert s["stress_xx_Pa"] == pytest.approx(-s["imposed_pressure_Pa"], rel=0.02)
    assert s["kinetic_to_elastic_max"] < s["kinetic_to_elastic_limit"]
    assert s["solvers_started"] == ["mechanics:yade"]           # no flow solver: FreeFEM never started


def test_pressed_grains_do_not_interpenetrate_and_yade_opens_no_port():
    # suction p pulls grain 1 onto grain 0 through a 2 um gap; at equilibrium the overlap is
    # p A / k_n = p d / E = 1e-8 m, i.e. 0.5% of the channel width (limit stated: 5%), within 2%.
    sc = two_grains()
    p = -1e6
    with yade(sc) as mech:
        assert listening_sockets([mech.proc.proc.pid]) == []
        for _ in range(3):
            st = mech.advance(np.array([p]), np.array([False]), 0.05)
        overlap = st.overlap[0]
        assert overlap == pytest.approx(-p * 1e-8 / (E * 1e-8 / 1e-4), rel=0.02)
        assert overlap <= 0.05 * 2e-6
        assert st.width[0] == 0.0
        assert st.normal_force[0] == pytest.approx(-p * 1e-8, rel=0.02)


def test_a_solidifying_gap_closes_the_contact_earlier_and_is_part_of_the_saved_state():
    # as for the reference mechanics (tests/verification/test_reference_mechanics.py): h0 from 1 um to
    # 0.4 um, the unloaded channel 0.8 um wide (1e-9 relative: the grains at rest), suction closes it at a
    # closure of 0.8 um with the overlap p A / k_n (2%, as above); a restore brings the saved gap back
    sc = two_grains()
    with yade(sc) as mech:
        mech.set_half_width(np.array([0.4e-6]))
        st = mech.advance(np.array([0.0]), np.array([False]), 0.05)
        assert st.width[0] == pytest.approx(0.8e-6, rel=1e-9)
        mech.save()
        mech.set_half_width(np.array([0.1e-6]))
        mech.restore()
        p = -1e6
        for _ in range(3):
            st = mech.advance(np.array([p]), np.array([False]), 0.05)
        overlap = -p * 1e-8 / (E * 1e-8 / 1e-4)
        assert st.width[0] == 0.0 and st.overlap[0] == pytest.approx(overlap, rel=0.02)
        assert st.positions[1, 0] - 1e-4 + 0.8e-6 == pytest.approx(-overlap, rel=0.02)


def test_contact_creeps_at_ludwik_rate():
    with yade(two_grains(h0=0.0), viscoplastic=True) as mech:
        assert_creeps_at_ludwik_rate(mech)


def dry_curves(tmp_results, model, steps):
    base = ["geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]", "effects.flow=false", "effects.failure=false",
            "mechanics.max_strain=1.5e-3", "output.png=false", f"mechanics.grain_model={model}"]
    curves = []
    for n in steps:
        s = run_case(load_case("gs094", base + [f"mechanics.steps_per_increment={n}", f"output.directory=\"r{n}\""]))
        import h5py
        with h5py.File(tmp_results / f"r{n}" / "gs094" / "history.h5") as f:
            curves.append(f["stress"][:])
        assert s["solvers_started"] == ["mechanics:yade"]     # a dry test never starts FreeFEM
    return curves


def test_halving_the_time_step_changes_the_curve_by_less_than_one_percent(tmp_results):
    curves = dry_curves(tmp_results, "lumped", (2000, 4000))
    assert np.abs(curves[0] - curves[1]).max() <= 0.01 * np.abs(curves[1]).max()


def test_bonded_curve_converges_as_the_time_step_is_halved(tmp_results):
    # the bonded lattice converges more slowly: measured at strain 1.5e-3, 161.5 / 151.0 / 147.3 kPa
    # with 2000 / 4000 / 8000 steps per increment (1000 steps: 173.9 kPa, 18% stiff). Asserted: the
    # change shrinks with each halving and the last halving changes the curve by < 4% of its maximum
    # (measured 3.3%, at the second increment)
    curves = dry_curves(tmp_results, "bonded", (2000, 4000, 8000))
    d1 = np.abs(curves[0] - curves[1]).max()
    d2 = np.abs(curves[1] - curves[2]).max()
    assert d2 < 0.6 * d1
    assert d2 <= 0.04 * np.abs(curves[2]).max()


def test_a_dead_yade_stops_the_run_with_a_clear_message():
    with yade(two_grains()) as mech:
        os.kill(mech.proc.proc.pid, signal.SIGKILL)
        with pytest.raises(SolverDied, match="YADE stopped"):
            mech.advance(np.array([0.0]), np.array([False]), 0.01)


def test_bonded_suction_gives_stress_minus_p(tmp_results):
    s = run_case(load_case("suction", ["output.png=false", "mechanics.grain_model=\"bonded\""]))
    assert s["status"] == "ok" and s["grain_model"] == "bonded"
    assert s["stress_xx_Pa"] == pytest.approx(-s["imposed_pressure_Pa"], rel=0.02)


def bonded_block(sign, rate=1e-3, viscoplastic=False):
    """A 4 x 4 x 4 block of sub-particles bonded as inside a grain, rollers on x = 0, y = 0, z = 0,
    x = L pulled (sign +1) or pushed (-1) at rate, supports at the outer unit centres."""
    from adapters.mechanics.bonded import bond_stiffness
    n, s = 4, 2.5e-5
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = (idx + 0.5) * s
    lin = {tuple(i): k for k, i in enumerate(idx.tolist())}
    bonds, bk = [], []
    for (i, j, k), u in lin.items():
        for ax, off in enumerate(((1, 0, 0), (0, 1, 0), (0, 0, 1))):
            v = lin.get((i + off[0], j + off[1], k + off[2]))
            if v is not None:
                bonds.append((u, v))
                bk.append(bond_stiffness(np.full(3, s), ax, E, MAT.nu))
    L = n * s
    blocked = np.zeros((len(pos), 3), bool)
    vimp = np.zeros((len(pos), 3))
    for ax in range(3):
        blocked[idx[:, ax] == 0, ax] = True
    blocked[idx[:, 0] == n - 1, 0] = True
    vimp[idx[:, 0] == n - 1, 0] = sign * rate * (L - s)     # supports at the outer unit centres
    on_face = np.zeros((len(pos), 6), bool)
    on_face[idx[:, 0] == n - 1, 1] = True
    scene = MechScene(pos=pos, vol=np.full(len(pos), s ** 3), pairs=np.zeros((0, 2), int), area=np.zeros(0),
                      normal=np.zeros((0, 3)), centroid=np.zeros((0, 3)), h0=np.zeros(0), blocked=blocked,
                      blocked_rot=np.ones((len(pos), 3), bool), vimp=vimp, on_face=on_face,
                      box=np.array([L, L, L]), pulled_face=1)
    from adapters.mechanics.yade import YadeMechanics
    return YadeMechanics(scene, MAT, 1e-7, viscoplastic, dt_step=1e-4, damping=0.7, mass_factor=4.0,
                         extra=(np.asarray(bonds), np.asarray(bk))), scene


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tension", "compression"])
def test_bonded_solid_has_youngs_modulus_E(sign):
    # the apparent modulus is E within 5% (the simple cubic lattice of axial springs is exact along its
    # axes; the tolerance covers the quasi-static dynamics; measured 0.03%)
    rate = 1e-3
    mech, scene = bonded_block(sign, rate)
    with mech:
        for _ in range(4):
            st = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    strain = sign * rate * st.time
    assert st.stress(scene, 1) / strain == pytest.approx(E, rel=0.05)


def test_bonded_grain_flows_at_ludwiks_stress():
    # pulled at a constant rate the elasto-viscoplastic block tends to the flow stress k_s epsdot^m
    # (n = 0): 10.6 MPa at 1e-3 /s. Tolerance 5%: the relaxation is applied at the end of each increment
    # dt, so the stress runs above the flow stress by about E epsdot dt / 2 (0.25 MPa = 2.4% at dt = 0.05 s;
    # measured +4.9% at dt = 0.1 s)
    rate = 1e-3
    mech, scene = bonded_block(1.0, rate, viscoplastic=True)
    with mech:
        for _ in range(80):
            st = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    assert st.stress(scene, 1) == pytest.approx(KS * rate ** M, rel=0.05)


def test_bonded_model_resolves_every_channel():
    from adapters.mechanics.bonded import build_units
    from workflow.solidification import solidify
    case = load_case("suction", ["mechanics.grain_model=\"bonded\""])
    ms = solidify(case)
    s = case.settings
    scene, grain, pair_ch, bonds, bond_k = build_units(s.mechanics, s.material, s.geometry.box, ms,
                                                       s.mechanics.sub_particles)
    assert np.all(np.bincount(pair_ch, minlength=len(ms.channels.half_width)) >= 1)
    assert np.all(grain[scene.pairs[:, 0]] != grain[scene.pairs[:, 1]])          # members cross grains
    assert np.all(grain[bonds[:, 0]] == grain[bonds[:, 1]])                      # bonds stay inside
    assert set(np.unique(grain)) == set(range(ms.tess.n_grains))                 # every grain has particles
    # member areas add up to the facet areas
    per = np.bincount(pair_ch, weights=scene.area, minlength=len(ms.channels.half_width))
    assert per == pytest.approx(ms.tess.facet_area[ms.channels.facet], rel=1e-12)


def test_grain_stress_under_uniform_suction_is_minus_p_isotropic():
    # Love-Weber of a grain whose facets all carry p: (1/V) sum (-p A n) (x) (x_c - x_g) = -p I exactly
    # (divergence theorem); shear springs of the small pull add < 2% of |p| of deviatoric stress.
    from adapters.mechanics import increment_time
    from adapters.mechanics.base import von_mises
    from workflow.solidification import solidify
    case = load_case("suction")
    ms = solidify(case)
    p = case["mechanics"]["imposed_pressure"]
    with mechanics(case, ms) as mech:
        C = len(ms.channels.half_width)
        st = mech.advance(np.full(C, p), np.zeros(C, bool), increment_time(case.settings.mechanics))
        S = st.grain_stress(mech.scene, np.full(C, p))
    interior = ~mech.scene.on_face.any(axis=1)
    assert interior.sum() > 0
    mean = np.trace(S[interior], axis1=1, axis2=2) / 3
    assert mean == pytest.approx(np.full(interior.sum(), -p), rel=0.02)
    assert np.all(von_mises(S[interior]) < 0.02 * abs(p))


@pytest.mark.parametrize("model", ["lumped", "bonded"])
def test_a_restore_puts_back_the_very_state_so_a_repeated_advance_is_bit_identical(model):
    # the restore writes the kept dynamic state back into the same bodies and interactions: an advance from
    # it must repeat the first one exactly, after an attempt in between that tore channels (shear stiffness
    # and force set to zero), carried another pressure and relaxed the contacts (Ludwik)
    from ..loops import TINY
    from adapters.mechanics import increment_time
    from workflow.solidification import solidify
    case = load_case("gs094", TINY + ["effects.flow=false", "effects.failure=false",
                                      f"mechanics.grain_model={model}"])
    ms = solidify(case)
    C = len(ms.channels.half_width)
    dt = increment_time(case.settings.mechanics)
    torn = np.zeros(C, bool)
    other = torn.copy()
    other[:5] = True
    with mechanics(case, ms) as mech:
        mech.advance(np.full(C, -2e5), torn, dt)          # a loaded state to start from
        mech.save()
        first = mech.advance(np.full(C, -3e5), torn, dt)
        mech.restore()
        between = mech.advance(np.full(C, -1e6), other, dt)
        mech.restore()
        again = mech.advance(np.full(C, -3e5), torn, dt)
    assert not np.array_equal(between.width, first.width)
    for name in ("width", "normal_force", "shear_force", "grain_force", "positions"):
        assert np.array_equal(getattr(again, name), getattr(first, name)), name
    assert again.elastic == first.elastic and again.kinetic_end == first.kinetic_end
