"""The tensile test while cooling (effects.solidification with a tensile scene, cases/gs094_cooling.toml):
the clock, g_s and the widths follow the SM's path in time, the liquid balance closes with the solidified
liquid, and the scene assembles the components only it asks for."""
import numpy as np
import pytest

from ..scenes import run_in

TINY = ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4",
        "mechanics.strain_increment=1e-3", "mechanics.max_strain=0.006", "output.png=false",
        "output.fields_at_strains=[]"]
IN_PROCESS = ["mechanics.solver=reference", "flow.solver=scipy"]


@pytest.fixture(scope="module")
def cooling(tmp_path_factory):
    return run_in(tmp_path_factory.mktemp("cooling"), "gs094_cooling", TINY + IN_PROCESS)


def test_the_clock_and_g_s_follow_the_solidification_path(cooling):
    from workflow.solidification import solidify
    from workflow.solidification.cooling import Cooling
    case, s, out, hist = cooling
    assert s["status"] == "ok" and s["unconverged_increments"] == 0
    rate, eps_dot = case["solidification"]["cooling_rate"], case["mechanics"]["strain_rate"]
    path = Cooling(solidify(case), rate)
    t = hist["strain"] / eps_dot
    T0 = path.state.temperature_K
    # T = T_0 - |Tdot| t at the end of every increment, and g_s the SM's at that temperature (same table)
    np.testing.assert_allclose(hist["temperature_K"], T0 - rate * t, rtol=1e-12)
    np.testing.assert_allclose(hist["gs"], [path.at_time(x).gs for x in t], rtol=1e-12)
    assert np.all(np.diff(hist["gs"]) > 0) and s["gs_end"] > case["solidification"]["target_gs"]
    # the channel shear stiffness E_c A / (2 max(h, h_min)) grows as the channels thin: the history's growth
    # is the path's half-widths at each increment's end against the start (same table, round-off)
    from adapters.mechanics import shear_h_min
    from workflow.config import load_case
    ms = path.ms
    area, h_min = ms.tess.facet_area[ms.channels.facet], shear_h_min(load_case("gs094_cooling", TINY).settings.mechanics, ms)
    k0 = area / np.maximum(path.at_time(0.0).half_width, h_min)
    k = [area / np.maximum(path.at_time(x).half_width, h_min) for x in t]
    np.testing.assert_allclose(hist["shear_stiffness_growth"], [x.sum() / k0.sum() for x in k], rtol=1e-12)
    np.testing.assert_allclose(hist["shear_stiffness_growth_max"], [np.max(x / k0) for x in k], rtol=1e-12)
    assert np.all(np.diff(hist["shear_stiffness_growth"]) > 0)
    assert 1 < s["shear_stiffness_growth_end"] <= s["shear_stiffness_growth_max_end"]


def test_the_liquid_balance_closes_with_the_solidified_liquid(cooling):
    # start = volume + compression + faces + crack + lost + solidified per increment, to the factorised
    # solve's round-off (measured 7e-10; 1e-8 stated as for the isothermal test). The solidified liquid is
    # ~1% of the network per increment here, so leaving it out would fail this by 1e6 x the tolerance
    case, s, out, hist = cooling
    assert s["liquid_balance_error_max"] <= 1e-8
    assert np.all(hist["liquid_solidified"] > 1e-3 * hist["liquid_start"])
    beta = case["material"]["beta"]
    np.testing.assert_allclose(hist["volume_shrinkage"], beta / (1 + beta) * hist["volume_solidified"], rtol=1e-12)
    # in the closed box the liquid the shrinkage draws comes from the walls closing in (and compression)
    assert s["deformation_volume_to_first_tear_m3"] < 0 < s["shrinkage_volume_to_first_tear_m3"]


def test_the_shrinkage_deepens_the_suction_against_the_isothermal_test(cooling, tmp_path):
    # (which components each scene assembles: tests/unit/test_modules.py)
    case, s, out, hist = cooling
    _, iso, _, iso_hist = run_in(tmp_path, "gs094", TINY + IN_PROCESS + ["mechanics.max_strain=0.002"])
    assert "gs" not in iso_hist and "gs_end" not in iso
    # the shrinkage draws liquid from the closed box: more suction than the isothermal test at equal strain
    n = len(iso_hist["strain"])
    assert np.all(hist["p_mean"][:n] < iso_hist["p_mean"])


@pytest.mark.yade
@pytest.mark.freefem
def test_with_yade_and_freefem_the_balance_closes_and_the_gaps_follow_the_cooling(tmp_path):
    case, s, out, hist = run_in(tmp_path, "gs094_cooling", TINY + ["mechanics.max_strain=0.003"])
    assert s["status"] == "ok" and s["solvers_started"] == ["mechanics:yade", "flow:freefem"]
    assert s["liquid_balance_error_max"] <= 1e-8
    assert s["unconverged_increments"] == 0


def test_the_cooling_command_splits_the_pressure_drop_against_the_isothermal_twin(tmp_path):
    import json
    import os

    from workflow.cooling import main
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        rc = main("gs094_cooling", TINY + IN_PROCESS + ["mechanics.max_strain=0.003"])
    finally:
        os.chdir(cwd)
    root = tmp_path / "results" / "gs094_cooling" / "cooling"
    res = json.loads((root / "cooling.json").read_text())
    assert rc == 0 and res["status"] == "ok"
    for f in ("cooling_split.png", "compare_stress_strain.png", "compare_pressure_strain.png"):
        assert (root / f).is_file()
    iso = json.loads((root / "isothermal" / "summary.json").read_text())
    cool = json.loads((root / "cooling" / "summary.json").read_text())
    assert "gs_end" in cool and "gs_end" not in iso
    assert res["sigma_max_isothermal_Pa"] == pytest.approx(iso["sigma_max_Pa"], rel=1e-12)


def test_a_test_that_would_cool_past_the_eutectic_is_refused_before_any_solver(tmp_path):
    import json

    from workflow.guards import RunFailed
    with pytest.raises(RunFailed, match=r"reaches T_eut after .* allowed max_strain <= 0.0495"):
        run_in(tmp_path, "gs094_cooling", TINY + ["mechanics.max_strain=0.1"])
    s = json.loads((tmp_path / "results" / "gs094_cooling" / "summary.json").read_text())
    assert s["status"] == "failed" and s["solvers_started"] == []
