"""Solidification during a test (workflow/solidification/cooling.py): the microstructure's path continued
in time gives the channel widths, v* and g_s; checked against the pyramids' own solid and the Scheil law."""
import numpy as np
import pytest

from workflow.config import build_case
from workflow.solidification import alloy_of, solidify
from workflow.solidification.cooling import Cooling
from workflow.solidification.microsegregation import scheil

BOX = [3e-4] * 3


def microstructure(*overrides):
    return solidify(build_case({"geometry": {"n_grains": 40, "box": BOX, "seed": 2}}, list(overrides)))


@pytest.fixture(scope="module")
def ms():
    return microstructure("solidification.target_gs=0.85")


def test_the_cooling_starts_from_the_microstructure(ms):
    c = Cooling(ms, 1.0)
    assert c.state.temperature_K == ms.solid.temperature_K and c.state.time_s == 0.0
    assert c.state.gs == pytest.approx(ms.solid.gs, abs=1e-14)
    assert np.abs(c.state.half_width - ms.channels.half_width).max() <= 1e-12 * ms.channels.half_width.max()


def test_v_star_carries_exactly_the_solid_the_interior_pyramids_form(ms):
    # sum_f 2 v*_f A_f dt (the channels' liquid lost) = sum over the pyramids on interior facets of V_p df_s
    # (micro-segregation's solid formed): the same volume by two routes, to round-off (1e-12)
    from workflow.solidification.microsegregation import fractions_at_temperature
    rate, dt = 2.0, 1.5
    c = Cooling(ms, rate)
    T0 = c.state.temperature_K
    for k in range(3):
        st = c.advance(dt)
        assert st.temperature_K == pytest.approx(T0 - rate * dt * (k + 1), rel=1e-15)
        assert np.all(st.v_star >= 0)
    area = ms.tess.facet_area[ms.channels.facet]
    interior = np.isin(ms.pyr.facet, ms.channels.facet)
    fs = [fractions_at_temperature(ms.table, ms.pyr.height, T) for T in (T0 - 2 * rate * dt, T0 - 3 * rate * dt)]
    solid = (ms.pyr.volume * (fs[1] - fs[0]))[interior].sum()
    assert (2 * st.v_star * area).sum() * dt == pytest.approx(solid, rel=1e-12, abs=0)
    assert st.gs > ms.solid.gs


def test_g_s_follows_the_scheil_law_in_time():
    # Scheil (no back-diffusion): every pyramid has f_s = 1 - (C_l/C0)^(1/(k-1)), C_l = (T - T_m)/m_l, and
    # T(t) = T_0 - |Tdot| t; the table of 400 steps is Scheil to 2e-6 (docs/solidification.md): 1e-5
    ms = microstructure("solidification.model=scheil", "solidification.target_gs=0.80")
    rate = 3.0
    c = Cooling(ms, rate)
    alloy = alloy_of(build_case({})["material"])
    for _ in range(4):
        st = c.advance(2.0)
        assert st.gs == pytest.approx(float(scheil(alloy, ms.solid.temperature_K - rate * st.time_s)), abs=1e-5)


def test_the_eutectic_plateau_and_temperatures_past_it_are_refused():
    ms = microstructure("solidification.target_gs=0.99")
    assert ms.solid.eutectic
    with pytest.raises(ValueError, match="eutectic plateau"):
        Cooling(ms, 1.0)
    c = Cooling(microstructure("solidification.target_gs=0.9"), 1.0)
    with pytest.raises(ValueError, match="outside the solidification path"):
        c.advance(1e3)
