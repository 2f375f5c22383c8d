"""Stability suite: hard scenes stay finite, verified, admissible and quasi-static, or end with one clear
error; where the monolithic scheme applies the partitioned answer agrees with it.

Tiny scenes (40 grains, a few increments). Most run the partitioned loop with the in-process reference
mechanics and the scipy flow (the coupling is what is under test, and they are fast); the YADE + FreeFEM
cases at the end check the same with the real solvers. "Verified" is the coupling loop's own test of
every accepted increment (docs/coupling.md): the mechanics carried exactly the accepted cluster pressures,
the update is below the coupling tolerance, the volume the two partners disagree on is below
coupling.volume_tol of the volume the walls swept, and the kinetic/elastic energy is below its limit.
"""
import json

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from adapters.coupling.loop import CouplingDiverged
from workflow.config import CaseError, load_case
from workflow.run import check_scene_effects, run_case

TINY = ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4", "output.png=false",
        "output.fields_at_strains=[]"]
FAST = ["mechanics.solver=reference", "flow.solver=scipy"]


def run(tmp_path, extra, case="gs094"):
    c = load_case(case, TINY + [f"output.directory={tmp_path}"] + extra)
    check_scene_effects(c)
    s = run_case(c)
    with h5py.File(tmp_path / c.name / "history.h5") as f:
        h = {k: f[k][()] for k in ("stress", "p_mean", "p_min", "verified", "volume_residual", "kinetic", "elastic",
                                   "pinned")}
    return c, s, h


def assert_trustworthy(c, s, h):
    assert s["status"] == "ok"
    assert s["unconverged_increments"] == 0 and np.all(h["verified"] == 1)
    for k in ("stress", "p_mean"):
        assert np.all(np.isfinite(h[k])), k
    # balanced, or pinned by a bracket narrower than volume_tol x abs_tol (a jump of the response)
    assert np.all((h["volume_residual"] <= c["coupling"]["volume_tol"]) | (h["pinned"] == 1))
    assert s["kinetic_to_elastic_max"] <= c["mechanics"]["ke_ratio_max"]
    # admissible: no cluster pressure beyond the liquid's bulk modulus, no stress beyond the solid's
    assert np.nanmax(np.abs(h["p_mean"])) < c["material"]["K_l"]
    assert np.abs(h["stress"]).max() < c["material"]["E"] * c["mechanics"]["max_strain"]
    json.dumps(s, allow_nan=False, default=float)


@pytest.mark.parametrize("gs", [0.97, 0.98, 0.99])
def test_high_solid_fractions(tmp_path, gs):
    c, s, h = run(tmp_path, FAST + [f"solidification.target_gs={gs}", "mechanics.max_strain=2e-3"])
    assert_trustworthy(c, s, h)


@pytest.mark.parametrize("extra", [
    ["mechanics.strain_increment=2e-3", "mechanics.max_strain=4e-3"],          # four times the default
    ["material.K_l=4.5e12", "mechanics.max_strain=1.5e-3"],                     # K_l x 100
    ["mechanics.strain_rate=1e-1", "mechanics.max_strain=1.5e-3"],
    ["mechanics.strain_rate=1e-5", "mechanics.max_strain=1.5e-3"],
], ids=["increment_x4", "K_l_x100", "rate_1e-1", "rate_1e-5"])
def test_stiff_and_extreme_settings_agree_with_the_monolithic_scheme(tmp_path, extra):
    c, s, h = run(tmp_path / "p", FAST + extra + ["effects.failure=false", "coupling.abs_tol=1"])
    assert_trustworthy(c, s, h)
    cm, sm, hm = run(tmp_path / "m", extra + ["effects.failure=false", "coupling.scheme=monolithic"])
    # the coupling tolerance (abs_tol = 1 Pa on ~1e4-1e6 Pa) and the flow solvers' CG stop leave ~1e-4 in
    # the stress. (The plain mean of the channel pressures is not compared: it weighs the local pressures
    # of the thinnest wet channels, k ~ h^3, and differs by 0.5% (increments x4) to 6% (K_l x100) between
    # the schemes while the stress agrees to 1e-3: an open point of docs/coupling.md.)
    assert h["stress"] == pytest.approx(hm["stress"], rel=1e-3)


def test_channels_closing_to_zero(tmp_path):
    # at g_s = 0.99 the back-diffusion model fully solidifies many pyramids (h = 0) and compression closes
    # more: the pulled face pushed in (strain rate of the other sign through a pulled x_min face)
    c, s, h = run(tmp_path, FAST + ["solidification.target_gs=0.99", "mechanics.bc_x_min=pulled",
                                    "mechanics.bc_x_max=roller", "mechanics.max_strain=2e-3"])
    assert s["min_h_m"] == 0.0
    assert_trustworthy(c, s, h)


def near_coincident_nuclei(tmp_path, monkeypatch):
    # two nuclei 1e-3 of the mean nucleus spacing apart: their shared facet has a nuclei distance d that
    # small (k_n = E A / d ~1e3 x the others) and the facets around them are slivers
    import workflow.solidification as sm
    real = sm.random_nuclei

    def close_pair(n, box, seed):
        x = real(n, box, seed).copy()
        spacing = (np.prod(box) / n) ** (1 / 3)
        x[1] = x[0] + 1e-3 * spacing * np.array([0.6, 0.64, 0.48])
        return x

    monkeypatch.setattr(sm, "random_nuclei", close_pair)
    extra = ["mechanics.max_strain=2e-3", "effects.failure=false"]
    c, s, h = run(tmp_path / "p", FAST + extra + ["coupling.abs_tol=1"])
    ms = sm.solidify(c)
    pairs = ms.tess.facet_grains[ms.channels.facet]
    d = np.linalg.norm(ms.tess.nuclei[pairs[:, 1]] - ms.tess.nuclei[pairs[:, 0]], axis=1)
    k = int(np.argmin(d))
    assert d[k] < 2e-3 * np.median(d)                              # the scene is what it says
    print(f"closest pair: d = {d[k]:.3g} m, 2 h0 = {2 * ms.channels.half_width[k]:.3g} m")
    assert_trustworthy(c, s, h)
    cm, sm_, hm = run(tmp_path / "m", extra + ["coupling.scheme=monolithic"])
    assert h["stress"] == pytest.approx(hm["stress"], rel=1e-3)     # as the other hard cases
    return h


def test_near_coincident_nuclei(tmp_path, monkeypatch):
    h = near_coincident_nuclei(tmp_path, monkeypatch)      # (asserts trustworthy and the judge's stress)
    assert np.all(h["verified"] == 1) and np.all(np.diff(h["stress"]) > 0)    # loaded, intact: rising


@pytest.mark.yade
@pytest.mark.freefem
def test_near_coincident_nuclei_with_yade_and_freefem(tmp_path, monkeypatch):
    # the pair is in contact from the start (its pyramids are fully solid, 2 h0 = 0) with k_n ~1e3 x the
    # others, and the mass scaling m ~ (max k_n + sum k_s) dt^2 makes both grains ~1e3 x heavier: at the
    # default 1000 DEM steps they lag, +5.7% in stress against the reference, which the quasi-static test
    # does not see (kinetic/elastic 0.003); 4000 steps give -1.0%, equilibrium stepping +0.8% (measured,
    # docs/deformation.md). Held here at 4000 steps: verified, quasi-static and within 2% (as the other hard
    # cases with YADE)
    h_ref = near_coincident_nuclei(tmp_path / "ref", monkeypatch)
    import workflow.solidification as sm
    c, s, h = run(tmp_path / "yade", ["mechanics.max_strain=2e-3", "effects.failure=false",
                                      "mechanics.steps_per_increment=4000"])
    assert s["solvers_started"] == ["mechanics:yade", "flow:freefem"]
    assert_trustworthy(c, s, h)
    assert h["stress"][-1] == pytest.approx(h_ref["stress"][-1], rel=2e-2)
    assert sm.random_nuclei.__name__ == "close_pair"


def test_complete_fracture_ends_the_test_with_every_increment_verified(tmp_path):
    # a weak liquid film (gamma cos theta / 100) tears early: the test must reach bulk fracture
    c, s, h = run(tmp_path, FAST + ["material.gamma_cos_theta=0.032", "mechanics.max_strain=0.02"])
    assert_trustworthy(c, s, h)
    assert s["n_torn_channels"] > 0 and s["crack_initiation_strain"] is not None
    assert s["end"].startswith("fractured")


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(gs=st.floats(0.85, 0.99), inc=st.sampled_from([2.5e-4, 5e-4, 1e-3, 2e-3]),
       rate=st.sampled_from([1e-5, 1e-3, 1e-1]), seed=st.integers(1, 50), e_c=st.floats(1e5, 1e7))
def test_valid_case_values_end_in_a_verified_run_or_one_clear_error(tmp_path_factory, gs, inc, rate, seed, e_c):
    tmp = tmp_path_factory.mktemp("prop")
    extra = FAST + [f"solidification.target_gs={gs}", f"mechanics.strain_increment={inc}",
                    f"mechanics.strain_rate={rate}", f"geometry.seed={seed}", f"material.E_c={e_c}",
                    f"mechanics.max_strain={3 * inc}"]
    try:
        c, s, h = run(tmp, extra)
    except CaseError as exc:
        assert "\n" not in str(exc)
        return
    except CouplingDiverged as exc:
        # the one line the user gets names what did not converge
        assert "\n" not in str(exc) and ("coupling" in str(exc) or "quasi-static" in str(exc)
                                         or "equilibrium" in str(exc) or "Newton" in str(exc)
                                         or "flow solve failed" in str(exc))
        return
    assert_trustworthy(c, s, h)


@pytest.mark.yade
@pytest.mark.freefem
@pytest.mark.parametrize("extra", [
    ["solidification.target_gs=0.98", "mechanics.max_strain=1.5e-3"],
    ["mechanics.strain_increment=2e-3", "mechanics.max_strain=4e-3", "mechanics.steps_per_increment=2000"],
], ids=["gs098", "increment_x4"])
def test_hard_cases_with_yade_and_freefem(tmp_path, extra):
    c, s, h = run(tmp_path, extra + ["effects.failure=false"])
    assert_trustworthy(c, s, h)
    cm, sm, hm = run(tmp_path / "m", extra + ["effects.failure=false", "coupling.scheme=monolithic"])
    # YADE's finite kinematics and the DEM's dynamic error: ~1% against the linearised reference
    assert h["stress"][-1] == pytest.approx(hm["stress"][-1], rel=2e-2)
