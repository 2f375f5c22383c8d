"""Deformation module with the real YADE: suction, contact, Ludwik creep, time-step independence,
no open port, a clear error when YADE dies."""
import os
import signal

import numpy as np
import pytest

from adapters.process import SolverDied
from workflow.config import load_case
from workflow.run import run_case

from ..faults.helpers import listening_sockets
from ..loops import mechanics
from ..scenes import (E, KS, MAT, M, assert_creeps_at_ludwik_rate, bonded_block_scene, bulk_strain_stress,
                      static_block, two_grains, assert_lattice_tensor)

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


def dry_curves(tmp_results, model, steps, extra=()):
    base = [*extra, "geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]", "effects.flow=false", "effects.failure=false",
            "mechanics.max_strain=1.5e-3", "output.png=false", f"mechanics.grain_model={model}",
            "mechanics.solver=yade"]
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


def test_bonded_curve_converges_to_the_static_answer_as_the_time_step_is_halved(tmp_results):
    # the bonded lattice converges more slowly than the lumped model: with mass_factor 1, measured at
    # strain 5e-4 / 1.5e-3, 22.03 / 59.65, 20.59 / 58.79, 19.94 / 58.63 kPa with 1000 / 2000 / 4000 steps
    # per increment (8000 steps: 19.56 / 58.10), towards the static equilibrium of the same model
    # (mechanics.solver = reference: 19.50 / 58.03 kPa). Asserted: the change shrinks with each halving
    # (measured 1.44 then 0.65 kPa), the last halving changes the curve by < 2% of its maximum (1.1%), the
    # error against the static answer shrinks at every strain, and at 4000 steps it is < 3% at every
    # strain (measured +2.3 / +1.2 / +1.0%: the first increment starts from rest)
    curves = dry_curves(tmp_results, "bonded", (1000, 2000, 4000), ["mechanics.mass_factor=1.0"])
    d1 = np.abs(curves[0] - curves[1]).max()
    d2 = np.abs(curves[1] - curves[2]).max()
    assert d2 < 0.6 * d1
    assert d2 <= 0.02 * np.abs(curves[2]).max()
    static = run_case(load_case("gs094", ["geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]", "effects.flow=false",
                                          "effects.failure=false", "mechanics.max_strain=1.5e-3", "output.png=false",
                                          "mechanics.grain_model=bonded", "mechanics.solver=reference",
                                          "output.directory=\"static\""]))
    assert static["solvers_started"] == ["mechanics:reference"]
    import h5py
    with h5py.File(tmp_results / "static" / "gs094" / "history.h5") as f:
        exact = f["stress"][:]
    err = [np.abs(c / exact - 1) for c in curves]
    assert np.all(err[1] < err[0]) and np.all(err[2] < err[1])
    assert err[2].max() < 0.03


def test_yade_runs_on_one_thread_however_the_run_was_started(monkeypatch):
    # OpenMP sums YADE's forces in an order that depends on the thread count, and the coupling amplifies the
    # rounding (adapters.process.ONE_THREAD): the server gets one thread even if the caller asked for more
    from adapters.process import ONE_THREAD
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    with yade(two_grains()) as mech:
        env = dict(e.split("=", 1) for e in
                   open(f"/proc/{mech.proc.proc.pid}/environ").read().split("\0") if "=" in e)
    assert {k: env.get(k) for k in ONE_THREAD} == ONE_THREAD


def test_a_dead_yade_stops_the_run_with_a_clear_message():
    with yade(two_grains()) as mech:
        os.kill(mech.proc.proc.pid, signal.SIGKILL)
        with pytest.raises(SolverDied, match="YADE stopped"):
            mech.advance(np.array([0.0]), np.array([False]), 0.01)


def test_bonded_suction_gives_stress_minus_p(tmp_results):
    s = run_case(load_case("suction", ["output.png=false", "mechanics.grain_model=\"bonded\"", "mechanics.solver=yade"]))
    assert s["status"] == "ok" and s["grain_model"] == "bonded"
    assert s["stress_xx_Pa"] == pytest.approx(-s["imposed_pressure_Pa"], rel=0.02)


def bonded_block(load, rate=1e-3, viscoplastic=False, n=6, s=2.5e-5):
    """YADE on :func:`tests.scenes.bonded_block_scene`: the solver, its scene, the lattice indices, the bonds."""
    from adapters.mechanics.yade import YadeMechanics
    scene, idx, extra = bonded_block_scene(load, rate, n, s)
    mech = YadeMechanics(scene, MAT, 1e-7, viscoplastic, dt_step=1e-4, damping=0.7, mass_factor=4.0, extra=extra)
    return mech, scene, idx, extra[0]


def run_block(load, n=6, increments=4, **kw):
    mech, scene, idx, bonds = bonded_block(load, n=n, **kw)
    with mech:
        for _ in range(increments):
            st = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
        return (*bulk_strain_stress(mech, st, idx, bonds, n), st, scene)


@pytest.mark.parametrize("ax", [0, 1, 2], ids="xyz")
def test_bonded_lattice_has_the_isotropic_elastic_tensor_of_E_and_nu(ax):
    # a homogeneous strain imposed on every sub-particle: the stress of the bond and dilatation forces
    # YADE applies is C : eps, with C exact for the lattice: pair bonds lambda = mu (k_1 : k_2 : k_3 =
    # 2 : 1 : 3/8), the dilatation term lambda - mu. Uniaxial strain along ax gives C_11 and C_12, simple
    # shear in the plane (ax, ax + 1) C_44 (isotropy: C_44 = (C_11 - C_12) / 2). Tolerance 0.5%: at the
    # strain of 2e-4 the bonds' stretch is linear in the strain to 1e-4 of it
    assert_lattice_tensor(run_block, ax, 5e-3, 5e-3, 5e-3)


@pytest.mark.parametrize("ax", [0, 1, 2], ids="xyz")
@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tension", "compression"])
def test_bonded_block_in_uniaxial_stress_has_E_and_nu(ax, sign):
    # a free 6^3 block pulled (pushed) along ax, rollers on the low faces: in its inside Young's modulus
    # within 5% and Poisson's ratio within 0.03 of the material's (the bar). The inside is not
    # quite uniaxial (the supports' layers, one cell away: lateral stress 1.8% of the axial); measured
    # E 1.004 E, nu 0.284. The block as a whole (reaction over the face area n^2 s^2, the strain of the
    # supports) is 5.9% softer: the bonds its surface sub-particles lack (docs/deformation.md)
    # Against the static equilibrium of the same block (tests/verification/test_bonded_reference.py: inside
    # 1.017 E, nu 0.2845, whole 0.9396 E): the whole block within 1% (measured 0.15%), the inside's E within
    # 2% (1.3%: the inside is a least-squares fit over 64 sub-particles of a state still ringing slightly)
    eps, S, st, scene = run_block(("tension", ax, sign))
    lat = [k for k in range(3) if k != ax]
    assert S[ax, ax] / eps[ax, ax] == pytest.approx(E, rel=0.05)
    for k in lat:
        assert -eps[k, k] / eps[ax, ax] == pytest.approx(MAT.nu, abs=0.03)
    strain = sign * 1e-3 * st.time
    eps_s, S_s, st_s, scene_s, _ = static_block(("tension", ax, sign))
    assert st.stress(scene, 2 * ax + 1) == pytest.approx(st_s.stress(scene_s, 2 * ax + 1), rel=0.01)
    assert st.stress(scene, 2 * ax + 1) / strain == pytest.approx(0.9396 * E, rel=0.01)
    assert S[ax, ax] / eps[ax, ax] == pytest.approx(S_s[ax, ax] / eps_s[ax, ax], rel=0.02)


@pytest.mark.parametrize("plane", [(0, 1), (1, 2), (2, 0)], ids=["xy", "yz", "zx"])
def test_bonded_block_in_pure_shear_has_G(plane):
    # pulled along one axis and pushed along another at the same rate: pure shear in that plane, the
    # inside's shear modulus (s_aa - s_bb) / (2 (e_aa - e_bb)) = E / (2 (1 + nu)) within 5% (measured 0.16%)
    from adapters.mechanics.bonded import lame
    a, b = plane
    eps, S, *_ = run_block(("pure", a, b))
    assert (S[a, a] - S[b, b]) / (2 * (eps[a, a] - eps[b, b])) == pytest.approx(lame(E, MAT.nu)[0], rel=0.05)


def test_bonded_grain_flows_at_ludwiks_stress():
    # pulled at a constant rate the elasto-viscoplastic block tends to the flow stress k_s epsdot^m
    # (n = 0): 10.6 MPa at 1e-3 /s, the bonds' Ludwik cross-section calibrated for steady isochoric flow
    # (adapters.mechanics.bonded.ludwik_section_factor). The dilatation term stays elastic, so the flow
    # becomes isochoric only slowly (lateral contraction ratio 0.30 -> 0.36 -> 0.42 at strain 2e-3, 4e-3,
    # 8e-3) and the stress approaches the flow stress from below: measured 0.899 / 0.941 / 0.949 of it at
    # those strains. Tolerance 7% at strain 4e-3 (80 increments of 0.05 s; the relaxation at the end of
    # each increment adds about E epsdot dt / 2 = 2.4%). The static equilibrium of the same block and
    # creep steps gives 0.938 of it: YADE within 1.5% of that (measured 0.3%)
    rate = 1e-3
    mech, scene, *_ = bonded_block(("tension", 0, 1.0), rate, viscoplastic=True)
    with mech:
        for _ in range(80):
            st = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    assert st.stress(scene, 1) == pytest.approx(KS * rate ** M, rel=0.07)
    *_, st_s, scene_s, _ = static_block(("tension", 0, 1.0), rate, viscoplastic=True, increments=80)
    assert st.stress(scene, 1) == pytest.approx(st_s.stress(scene_s, 1), rel=0.015)


def test_bonded_model_resolves_every_channel():
    from adapters.mechanics.bonded import build_units
    from workflow.solidification import solidify
    case = load_case("suction", ["mechanics.grain_model=\"bonded\""])
    ms = solidify(case)
    s = case.settings
    scene, grain, pair_ch, bonds, bond_k, dil, lam_d = build_units(s.mechanics, s.material, s.geometry.box, ms,
                                                                   s.mechanics.sub_particles)
    assert np.all(np.bincount(pair_ch, minlength=len(ms.channels.half_width)) >= 1)
    assert np.all(grain[scene.pairs[:, 0]] != grain[scene.pairs[:, 1]])          # members cross grains
    assert np.all(grain[bonds[:, 0]] == grain[bonds[:, 1]])                      # bonds stay inside
    assert set(np.unique(grain)) == set(range(ms.tess.n_grains))                 # every grain has particles
    # the members of a channel share one lattice direction, the one best aligned with the facet normal
    # (an oblique member's shear spring would resist the channel's opening)
    line = scene.pos[scene.pairs[:, 1]] - scene.pos[scene.pairs[:, 0]]
    line /= np.linalg.norm(line, axis=1)[:, None]
    for c in np.unique(pair_ch):
        d = line[pair_ch == c]
        assert np.allclose(d, d[0], atol=1e-9)
    assert np.median(np.einsum("ij,ij->i", line, scene.normal)) > np.cos(np.radians(20))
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
                                      f"mechanics.grain_model={model}", "mechanics.solver=yade"])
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
