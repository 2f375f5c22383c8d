"""Monolithic reference scheme with the real solvers: the partitioned YADE + FreeFEM scheme approaches it as
the DEM step shrinks, every mechanics x flow solver combination runs the same scene, a monolithic tensile
run to fracture, make compare."""
import h5py
import numpy as np
import pytest

from adapters.flow import make_flow_solver
from workflow.config import load_case
from workflow.run import run_case

from ..loops import TINY, mechanics, monolithic_run, partitioned, tiny_scene


@pytest.fixture(scope="module")
def scene():
    return tiny_scene()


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
    # the liquid balance across every increment and tear (Newton to newton_tol: measured 4.2e-10 of the volume)
    assert s["liquid_balance_error_max"] <= 1e-8 and s["torn_liquid_delivered_m3"] > 0


@pytest.mark.yade
@pytest.mark.freefem
def test_make_compare_writes_its_figures_and_overlays(tmp_results):
    from workflow.cli import main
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
