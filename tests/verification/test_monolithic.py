"""Monolithic reference scheme (adapters/coupling/monolithic.py): it solves both balances exactly, and the
partitioned scheme with the same mechanics and flow approaches it as the coupling tolerance shrinks."""
import numpy as np
import pytest

from adapters.coupling.monolithic import cluster_load
from adapters.flow import make_flow_solver
from adapters.mechanics.reference import ReferenceMechanics
from workflow.config import load_case

from ..loops import TINY, monolithic_run, partitioned, reference, tiny_scene


@pytest.fixture(scope="module")
def scene():
    return tiny_scene()


def test_monolithic_increment_satisfies_both_balances_independently(scene):
    # feed the monolithic pressures to a fresh reference mechanics (force balance alone) and its widths to
    # the scipy flow solver (mass balance alone): both must give back the monolithic answer
    case, ms = scene
    res, mech = monolithic_run(case, ms)
    assert all(r.iterations < case["coupling"]["max_iterations"] for r in res)
    other = reference(case, ms)
    st1 = other.advance(res[0].p_mech, res[0].torn, 0.5)
    st2 = other.advance(res[1].p_mech, res[1].torn, 0.5)
    w_scale = np.abs(st2.width).max()
    assert np.abs(st1.width - res[0].state.width).max() <= 1e-9 * w_scale
    assert np.abs(st2.width - res[1].state.width).max() <= 1e-9 * w_scale
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as solver:
        loop = partitioned(case, ms, other, solver)
        pc, p = loop.flow.solve(res[1].state.width, (res[1].state.width - res[0].state.width) / 0.5,
                                res[1].torn, 0.5, res[0].p_nodal)
    scale = np.abs(res[1].p_nodal - case["material"]["p_a"]).max()
    # 2e-5: the uniform part of the pressure of a nearly incompressible closed network is fixed only by the
    # compressibility term, 1e-8 of |A||p|: both solves leave residuals ~1e-8 |b| (round-off of A p), which
    # allows ~1e-5 of p there (measured 7e-6); the deviations from the uniform part agree to 1e-7
    assert np.abs(p - res[1].p_nodal).max() <= 2e-5 * scale
    diff = (p - res[1].p_nodal)[res[1].p_nodal != case["material"]["p_a"]]       # held nodes are exact
    assert np.abs(diff - np.median(diff)).max() <= 1e-7 * scale
    lab, m = loop.cl.clusters(res[0].state.width, res[1].torn)
    assert np.abs(cluster_load(loop.flow.P, lab, m, loop.cl.area, p, case["material"]["p_a"]) - res[1].p_mech).max() <= 2e-5 * scale
    assert res[1].p_mech.min() < -1e4                # a real suction, not a trivial zero


def test_partitioned_approaches_monolithic_as_the_coupling_tolerance_shrinks(scene):
    # same mechanics (reference) and flow discretisation: only the coupling iterations differ
    case, ms = scene
    ref, ref_mech = monolithic_run(case, ms)
    p_ref = ref[-1].p_mech
    s_ref = ref[-1].state.stress(ref_mech.scene, ref_mech.scene.pulled_face)
    errors = []
    for tol in (1e3, 100.0, 0.1):
        # volume_tol = 1: the volume-balance gate open, so that abs_tol alone decides when to stop
        c = load_case("gs094", TINY + ["effects.failure=false", "coupling.rel_tol=1e-12", f"coupling.abs_tol={tol}",
                                       "coupling.volume_tol=1"])
        mech = reference(c, ms)
        with make_flow_solver("scipy", ms.network, c["geometry"]["box"], "direct") as flow:
            loop = partitioned(c, ms, mech, flow)
            res = [loop.step(0.5) for _ in range(2)]
        s = res[-1].state.stress(mech.scene, mech.scene.pulled_face)
        errors.append((np.abs(res[-1].p_mech - p_ref).max() / np.abs(p_ref).max(), abs(s - s_ref) / abs(s_ref)))
    errors = np.array(errors)
    assert np.all(np.diff(errors[:, 0]) < 0) and np.all(np.diff(errors[:, 1]) < 0)
    # measured 1.3e-2, 1.5e-3, 5.8e-7 (pressure); at 0.1 Pa RMS on suctions of ~10 kPa: within 1e-6 both
    assert errors[-1, 0] < 1e-6 and errors[-1, 1] < 1e-6


def test_monolithic_reference_mechanics_is_the_case_mechanics(scene):
    case, ms = scene
    assert isinstance(reference(case, ms), ReferenceMechanics)


def test_partitioned_finds_the_physical_root_with_large_increments(scene):
    # at dt = 2 s the first iterates overshoot (H = -3.9 MPa at x = 0, +27 MPa at x = -3.9 MPa) and the
    # secant once led IQN-ILS to a far root (~ -4 GPa, every channel squeezed shut); the per-cluster bracket
    # of x - H(x) keeps it on the physical one: the monolithic answer to 1e-3 (the coupling tolerance,
    # abs_tol = 1 Pa on ~80 kPa, is 1e-5; 1e-3 leaves room for the flow solvers' stop)
    case, ms = scene
    c = load_case("gs094", TINY + ["mechanics.strain_increment=2e-3", "effects.failure=false", "coupling.abs_tol=1",
                                   "coupling.rel_tol=1e-12"])
    ref, _ = monolithic_run(c, ms, n=1, dt=2.0)
    mech = reference(c, ms)
    with make_flow_solver("scipy", ms.network, c["geometry"]["box"], "direct") as flow:
        res = partitioned(c, ms, mech, flow).step(2.0)
    assert np.abs(res.p_mech - ref[0].p_mech).max() <= 1e-3 * np.abs(ref[0].p_mech).max()
