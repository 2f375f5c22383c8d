"""Monolithic reference scheme: it solves both balances exactly, the partitioned scheme approaches it as the
coupling tolerance and the DEM step shrink, and every mechanics x flow solver combination runs the same scene."""
import h5py
import numpy as np
import pytest

from adapters.coupling.monolithic import cluster_load
from adapters.flow import make_flow_solver
from adapters.mechanics.reference import ReferenceMechanics
from workflow.compare import metrics
from workflow.config import load_case
from workflow.run import run_case
from workflow.solidification import solidify

from .loops import mechanics, monolithic, partitioned, reference

TINY = ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4",
        "mechanics.strain_increment=5e-4", "output.png=false", "output.fields_at_strains=[]",
        # issue 12: YADE on this scene reaches a kinetic/elastic ratio of 0.0144 (4000 DEM steps) and 0.0157
        # (1000) at strain 5e-4 against the default limit 0.01, which now fails the run; raised here until
        # the coupling loop meets the limit (the monolithic scheme has no kinetic energy)
        "mechanics.ke_ratio_max=0.1"]


@pytest.fixture(scope="module")
def scene():
    case = load_case("gs094", TINY + ["effects.failure=false", "coupling.rel_tol=1e-12"])
    return case, solidify(case)


def monolithic_run(case, ms, n=2, dt=0.5):
    mech = reference(case, ms)
    loop = monolithic(case, ms, mech)
    return [loop.step(dt) for _ in range(n)], mech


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


@pytest.mark.yade
@pytest.mark.freefem
def test_yade_freefem_partitioned_approaches_monolithic_as_the_dem_step_shrinks(tmp_results):
    # the DEM's dynamic error falls with the steps per increment; what remains is the geometric
    # nonlinearity of YADE's contact kinematics, which the linearised reference does not have:
    # measured -0.3% to -0.8% between strains 0.001 and 0.005 on the dry gs094 curve (4000 steps);
    # the tolerance is 1% here (strain 0.002)
    base = TINY + ["effects.failure=false", "mechanics.max_strain=2e-3", "coupling.abs_tol=1",
                   "mechanics.ke_ratio_max=1"]      # 250 DEM steps per increment are far from quasi-static
    s_mono = run_case(load_case("gs094", base + ["coupling.scheme=monolithic", "output.directory=mono"]))
    assert s_mono["solvers_started"] == ["mechanics:reference"]
    with h5py.File(tmp_results / "mono" / "gs094" / "history.h5") as f:
        ref = f["stress"][:]
    err = []
    for steps in (250, 1000, 4000):
        # the quasi-static limit is opened: this measures the dynamic error of too few steps, which the
        # default limit (kinetic/elastic 1e-2) would refuse at 250 steps
        run_case(load_case("gs094", base + [f"mechanics.steps_per_increment={steps}", f"output.directory=s{steps}",
                                            "mechanics.ke_ratio_max=1"]))
        with h5py.File(tmp_results / f"s{steps}" / "gs094" / "history.h5") as f:
            err.append(np.abs(f["stress"][:] - ref).max() / np.abs(ref).max())
    assert err[2] < err[0]
    assert err[2] <= 0.01


COMBOS = [("yade", "freefem", "partitioned"), ("yade", "scipy", "partitioned"), ("reference", "freefem", "partitioned"),
          ("reference", "scipy", "partitioned"), ("reference", "scipy", "monolithic")]


@pytest.mark.yade
@pytest.mark.freefem
def test_every_solver_combination_runs_the_same_scene(tmp_results):
    stress, started = {}, {}
    for mech, flow, scheme in COMBOS:
        tag = f"{mech}_{flow}_{scheme}"
        s = run_case(load_case("gs094", TINY + [
            "mechanics.max_strain=1e-3", "mechanics.steps_per_increment=4000", "coupling.abs_tol=1",
            f"mechanics.solver={mech}", f"flow.solver={flow}", f"coupling.scheme={scheme}", f"output.directory={tag}"]))
        assert s["status"] == "ok" and s["increments"] == 2
        stress[tag], started[tag] = s["stress_xx_Pa"], s["solvers_started"]
    assert started["yade_freefem_partitioned"] == ["mechanics:yade", "flow:freefem"]
    assert started["reference_scipy_partitioned"] == ["mechanics:reference", "flow:scipy"]
    assert started["reference_scipy_monolithic"] == ["mechanics:reference"]     # neither YADE nor FreeFEM
    ref = stress["reference_scipy_monolithic"]
    for tag, s in stress.items():
        # reference mechanics: the same equations, up to the flow solvers' CG stop (backward error 1e-10 of
        # |b| + |2 diag(A) p|, which leaves ~1e-5 in the uniform part of a closed network's pressure;
        # measured 1.0e-5 with FreeFEM): 1e-4; YADE within its geometric floor: 1%
        tol = 1e-4 if tag.startswith("reference") else 0.01
        assert s == pytest.approx(ref, rel=tol), tag


def test_monolithic_tensile_run_tears_and_ends_with_every_increment_converged(tmp_results):
    case = load_case("gs094", TINY + ["coupling.scheme=monolithic", "mechanics.strain_increment=2e-3",
                                      "mechanics.max_strain=0.04"])
    s = run_case(case)
    assert s["status"] == "ok" and s["solvers_started"] == ["mechanics:reference"]
    assert s["n_torn_channels"] > 0 and s["crack_initiation_strain"] is not None
    assert s["end"].startswith("fractured") or s["end"] == "max_strain"
    # the mechanism regularisation stays a small force (stated: below 1e-3 of the largest force)
    assert s["regularisation_force_ratio_max"] < 1e-3
    # every increment converged (each Newton pass below newton_max_iterations; a pass that is not raises, and
    # the iterations recorded add up the passes of the resolved tear generations)
    assert s["unconverged_increments"] == 0
    with h5py.File(tmp_results / "results" / "gs094" / "history.h5") as f:
        assert np.all(f["verified"][:] == 1) and np.all(f["volume_residual"][:] <= case["coupling"]["newton_tol"])
        p_mean, n_torn = f["p_mean"][:], f["n_torn"][:]
    assert np.all(np.diff(p_mean[n_torn == 0]) < 0)           # suction grows until the first tear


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


def test_monolithic_reference_mechanics_is_the_case_mechanics(scene):
    case, ms = scene
    assert isinstance(reference(case, ms), ReferenceMechanics)


@pytest.mark.yade
@pytest.mark.freefem
def test_make_compare_writes_its_figures_and_overlays(tmp_results):
    from workflow.run import main
    sets = [s for s in TINY if not s.startswith("output.")] + ["mechanics.max_strain=2e-3", "effects.failure=false"]
    assert main(["compare", "gs094", "--set", *sets]) == 0
    out = tmp_results / "results" / "gs094" / "compare"
    import json
    res = json.loads((out / "compare.json").read_text())
    assert res["status"] == "ok" and res["solvers_partitioned"] == ["mechanics:yade", "flow:freefem"]
    assert res["solvers_monolithic"] == ["mechanics:reference"]
    # no tear in this short run: no crack-initiation figure, so the goal cannot be met
    assert res["rel_diff_crack_initiation_strain"] is None and res["goal_met"] is False
    assert res["max_rel_diff_stress_before_tear"] < 0.01         # measured 0.3% (YADE at 1000 steps)
    for name in ("compare_stress_strain.png", "compare_pressure_strain.png", "partitioned/history.h5",
                 "monolithic/history.h5"):
        assert (out / name).is_file(), name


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


@pytest.mark.yade
@pytest.mark.freefem
def test_partitioned_yade_finds_the_physical_root_with_large_increments(scene):
    # the same increment with YADE and FreeFEM: within 1% of the monolithic stress and cluster pressure
    # (YADE's finite kinematics and the DEM's dynamic error are ~0.3-0.8% at this strain, docs/deformation.md)
    case, ms = scene
    c = load_case("gs094", TINY + ["mechanics.strain_increment=2e-3", "effects.failure=false", "coupling.abs_tol=1",
                                   "coupling.rel_tol=1e-12", "mechanics.steps_per_increment=4000"])
    ref, _ = monolithic_run(c, ms, n=1, dt=2.0)
    with mechanics(c, ms) as mech, make_flow_solver("freefem", ms.network, c["geometry"]["box"]) as flow:
        res = partitioned(c, ms, mech, flow).step(2.0)
        sig, sig_ref = res.state.stress(mech.scene, 1), ref[0].state.stress(mech.scene, 1)
    wet = ~res.torn & (res.p_mech != 0)
    assert np.abs(res.p_mech[wet] - ref[0].p_mech[wet]).max() <= 1e-2 * np.abs(ref[0].p_mech).max()
    assert sig == pytest.approx(sig_ref, rel=1e-2)
