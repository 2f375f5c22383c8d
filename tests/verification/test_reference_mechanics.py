"""Reference mechanics (quasi-static lumped model, no YADE): against exact answers and an independent
minimisation of the model's energy written out channel by channel."""
import numpy as np
import pytest

from adapters.mechanics import build_scene
from adapters.mechanics.reference import ReferenceMechanics
from workflow.config import load_case
from workflow.run import run_case
from workflow.solidification import solidify

from ..loops import reference
from ..scenes import E, MAT, assert_creeps_at_ludwik_rate, two_grains

TINY = ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "geometry.seed=3"]


@pytest.fixture(scope="module")
def tiny():
    case = load_case("gs094", TINY)
    ms = solidify(case)
    return case, ms, build_scene(case.settings.mechanics, case.settings.geometry.box, ms)


def independent_energy(scene, mat, h_min, q, q_start, p_rel, shift, eps, kdiag):
    """The lumped model's potential energy, written per channel with explicit vectors (no matrices)."""
    Q = q.reshape(-1, 6)
    x_start = scene.pos + q_start.reshape(-1, 6)[:, :3]
    total = 0.0
    dist = np.linalg.norm(scene.pos[scene.pairs[:, 1]] - scene.pos[scene.pairs[:, 0]], axis=1)
    radius = np.array([1.5 * dist[(scene.pairs == i).any(axis=1)].max() for i in range(len(scene.pos))])
    for c, (a, b) in enumerate(scene.pairs):
        d_vec = scene.pos[b] - scene.pos[a]
        d = np.linalg.norm(d_vec)
        e = d_vec / d
        du = Q[b, :3] - Q[a, :3]
        kn = mat["E"] * scene.area[c] / d
        ks = mat["E_c"] * scene.area[c] / (2 * max(scene.h0[c], h_min))
        gap = du @ e + 2 * scene.h0[c] + shift[c]
        total += 0.5 * kn * min(gap, 0.0) ** 2
        # relative displacement at YADE's contact point m of the two member spheres (radii 1.5 x the longest
        # centre line of each grain): u_b + th_b x (m - x_b) - u_a - th_a x (m - x_a)
        m = scene.pos[a] + 0.5 * (radius[a] - radius[b] + d) * e
        rel = du + np.cross(Q[b, 3:], m - scene.pos[b]) - np.cross(Q[a, 3:], m - scene.pos[a])
        s = rel - (rel @ e) * e
        total += 0.5 * ks * s @ s
        # work of the pressure force at the facet centroid (moment about the start positions)
        f_a = -p_rel[c] * scene.area[c] * scene.normal[c]
        arm_a = scene.centroid[c] - x_start[a]
        arm_b = scene.centroid[c] - x_start[b]
        total -= f_a @ Q[a, :3] + np.cross(arm_a, f_a) @ Q[a, 3:] - f_a @ Q[b, :3] - np.cross(arm_b, f_a) @ Q[b, 3:]
    return total + 0.5 * eps * float((kdiag * (q - q_start) ** 2).sum())


def test_equilibrium_is_the_minimum_of_the_independently_written_energy(tiny):
    # random suction/over-pressure closes some channels (contacts) and opens others; the sparse
    # active-set Newton must land on the minimiser of the energy written out channel by channel
    case, ms, scene = tiny
    h_min = case["mechanics"]["h_min_fraction"] * ms.channels.half_width.mean()
    mech = ReferenceMechanics(scene, case.settings.material, h_min, viscoplastic=False, regularisation=1e-6)
    rng = np.random.default_rng(0)
    p_rel = rng.uniform(-2e6, 0.5e6, len(scene.pairs))
    st = mech.advance(p_rel, np.zeros(len(p_rel), bool), 0.5)
    assert (st.overlap > 0).sum() >= 3                    # contacts are part of the answer
    q_ref = mech.q.copy()
    free = mech.free
    q_fix = mech.prescribed(0.5)
    zero = np.zeros_like(q_ref)

    def fun(z):
        q = q_fix.copy()
        q[free] = z
        return independent_energy(scene, case["material"], h_min, q, zero, p_rel, np.zeros(len(p_rel)), 1e-6, mech.Kdiag)

    # stationary: the central-difference gradient of the independent energy vanishes at q_ref (the energy
    # is C1 and piecewise quadratic: exact up to k_n x step at a contact; limit 1e-6 of the largest force)
    z0 = q_ref[free]
    rot = (np.nonzero(free)[0] % 6) >= 3
    step = np.where(rot, 1e-7 * np.abs(z0[rot]).max(), 1e-7 * np.abs(z0[~rot]).max())     # [rad], [m]
    grad = np.array([(fun(z0 + hi * ei) - fun(z0 - hi * ei)) / (2 * hi) for hi, ei in zip(step, np.eye(len(z0)))])
    grad[rot] /= np.mean(mech.d)                    # torques as forces at the mean nuclei distance
    scale = np.abs(z0).max()
    forces = np.abs(st.grain_force).max() + np.abs(st.normal_force).max()
    assert np.abs(grad).max() <= 1e-6 * forces
    # and a minimum (the energy is convex): every random perturbation raises it
    e0 = fun(z0)
    for _ in range(20):
        assert fun(z0 + 1e-3 * scale * rng.standard_normal(len(z0))) > e0


def test_two_grains_pulled_together_overlap_p_A_over_kn_exactly():
    # the regularisation drag eps k (2 h0) is the only error: eps = 1e-12 makes it 2e-10 of p A
    sc = two_grains()
    mech = ReferenceMechanics(sc, MAT, 1e-7, viscoplastic=False, regularisation=1e-12)
    p = -1e6
    st = mech.advance(np.array([p]), np.array([False]), 0.05)
    assert st.overlap[0] == pytest.approx(-p * 1e-8 / (E * 1e-8 / 1e-4), rel=1e-9, abs=0)
    assert st.width[0] == 0.0 and st.normal_force[0] == pytest.approx(-p * 1e-8, rel=1e-9, abs=0)


def test_contact_creeps_at_ludwik_rate():
    # as for YADE (tests/test_mechanics.py), here without dynamics
    assert_creeps_at_ludwik_rate(ReferenceMechanics(two_grains(h0=0.0), MAT, 1e-7, viscoplastic=True))


def test_a_grain_left_without_support_is_determined_and_the_drag_vanishes_with_eps(tiny):
    # tear every channel of one grain: it keeps only its contacts (no shear, no tension); under the
    # unchanged suction elsewhere the solution exists, the drag is a fraction ~eps and q converges as eps -> 0
    case, ms, scene = tiny
    h_min = case["mechanics"]["h_min_fraction"] * ms.channels.half_width.mean()
    g = int(np.argmax(np.bincount(scene.pairs.ravel())))
    torn = (scene.pairs == g).any(axis=1)
    p_rel = np.where(torn, 0.0, -3e5)
    ratios, qs = [], []
    for eps in (1e-4, 1e-6, 1e-8):
        mech = ReferenceMechanics(scene, case.settings.material, h_min, viscoplastic=False, regularisation=eps)
        mech.advance(p_rel, torn, 0.5)
        ratios.append(mech.last_regularisation)
        qs.append(mech.q.copy())
        assert np.all(np.isfinite(mech.q))
    # the drag is proportional to eps (measured: 4.4e-2, 5.2e-4, 5.3e-6 of the largest force)
    assert ratios[1] == pytest.approx(1e-2 * ratios[0], rel=0.25) and ratios[2] == pytest.approx(1e-2 * ratios[1], rel=0.1)
    assert ratios[2] < 1e-5
    # the loose grain is moved only by the contacts its neighbours make with it: finite, below the mean
    # channel width, and converged as eps -> 0 (measured 1.62e-7 and 1.64e-7 m at eps = 1e-6, 1e-8)
    g_dofs = slice(6 * g, 6 * g + 3)
    ug = [np.abs(q[g_dofs]).max() for q in qs]
    assert ug[2] < 2 * ms.channels.half_width.mean()
    assert abs(ug[2] - ug[1]) <= 0.05 * ug[2] + 1e-15
    # the supported part converges as eps -> 0
    assert np.abs(qs[1] - qs[2]).max() < 0.1 * np.abs(qs[0] - qs[1]).max() + 1e-15


def test_suction_scene_gives_minus_p_and_starts_no_solver_process(tmp_results):
    s = run_case(load_case("suction", ["output.png=false", "mechanics.solver=reference"]))
    assert s["status"] == "ok" and s["solvers_started"] == ["mechanics:reference"]
    assert s["stress_xx_Pa"] == pytest.approx(-s["imposed_pressure_Pa"], rel=0.02)


def test_make_reference_reads_the_case(tiny):
    case, ms, _ = tiny
    mech = reference(case, ms)
    assert mech.eps == case["mechanics"]["regularisation"] and mech.name == "reference"


def test_a_solidifying_gap_closes_the_contact_earlier_and_is_part_of_the_saved_state():
    # solidification during the test (adapters/coupling/solidifying.py): with h0 set from 1 um to 0.4 um the
    # unloaded channel is 0.8 um wide, and suction closes it at a closure of 0.8 um: grain 1 sits at
    # d - 2 h0 - p A / k_n (exact up to the drag eps k (2 h0), eps = 1e-12); the shear stiffness follows h0
    sc = two_grains()
    mech = ReferenceMechanics(sc, MAT, 1e-7, viscoplastic=False, regularisation=1e-12)
    mech.set_half_width(np.array([0.4e-6]))
    st = mech.advance(np.array([0.0]), np.array([False]), 0.05)
    assert st.width[0] == pytest.approx(0.8e-6, rel=1e-12)
    assert mech.ks[0] == pytest.approx(MAT.E_c * 1e-8 / 0.8e-6, rel=1e-12)
    mech.save()
    mech.set_half_width(np.array([0.1e-6]))
    mech.restore()
    p = -1e6
    st = mech.advance(np.array([p]), np.array([False]), 0.05)
    overlap = -p * 1e-8 / (E * 1e-8 / 1e-4)
    assert st.width[0] == 0.0 and st.overlap[0] == pytest.approx(overlap, rel=1e-9)
    assert st.positions[1, 0] == pytest.approx(1e-4 - 0.8e-6 - overlap, rel=1e-12)
    with pytest.raises(ValueError, match="half-widths"):
        mech.set_half_width(np.array([-1e-9]))
