"""Solidification table and target solid fraction (microsegregation.py) on hand-made tables with known
answers: linear interpolation in T between grid temperatures, in ln H between tabulated heights, the
eutectic plateau's uniform scaling of the liquid, and the table built from the 1D solver."""
import numpy as np
import pytest

from workflow.config import build_case
from workflow.solidification import alloy_of
from workflow.solidification.microsegregation import (SolidificationTable, build_table, lever, scheil,
                                                      solidify_pyramid, state_at_solid_fraction)

T_EUT = 821.2


@pytest.fixture
def table():
    # one height: the RVE fraction is the pyramid fraction; grid 900, 890, 880, 870 K
    return SolidificationTable(T=np.array([900.0, 890.0, 880.0, 870.0]), heights=np.array([1e-5]),
                               fs=np.array([[0.0, 0.0, 0.5, 0.9]]))


def state(table, target, n=4):
    H = np.full(n, 1e-5)
    V = np.full(n, 0.25)                       # pyramid volumes sum to the box volume 1
    return state_at_solid_fraction(table, H, V, 1.0, target, T_EUT)


def test_target_between_grid_points_is_interpolated_linearly_in_temperature(table):
    s = state(table, 0.7)                      # halfway between 0.5 (880 K) and 0.9 (870 K)
    assert s.temperature_K == pytest.approx(875.0, rel=1e-14)
    assert s.gs == pytest.approx(0.7, rel=1e-14) and not s.eutectic
    assert s.pyramid_fs == pytest.approx(np.full(4, 0.7), rel=1e-14)
    s = state(table, 0.1)                      # a fifth of the way from 890 K (0) to 880 K (0.5)
    assert s.temperature_K == pytest.approx(888.0, rel=1e-14)


def test_target_on_a_grid_point_and_at_the_first_solid(table):
    assert state(table, 0.9).temperature_K == pytest.approx(870.0, rel=1e-14)
    assert not state(table, 0.9).eutectic      # the primary fraction at T_eut itself is not the plateau
    s = state(table, 0.0)                      # no solid: the first grid temperature (flat start)
    assert s.temperature_K == pytest.approx(900.0, rel=1e-14) and s.gs == 0.0


def test_eutectic_plateau_scales_every_liquid_fraction_alike():
    tab = SolidificationTable(T=np.array([900.0, 880.0]), heights=np.array([1e-5, 4e-5]),
                              fs=np.array([[0.0, 0.96], [0.0, 0.9]]))
    H = np.array([1e-5, 4e-5])
    V = np.array([0.5, 0.5])
    s = state_at_solid_fraction(tab, H, V, 1.0, 0.965, T_EUT)     # primary fraction at T_eut: 0.93
    assert s.eutectic and s.temperature_K == T_EUT
    scale = (1 - 0.965) / (1 - 0.93)
    assert s.pyramid_fs == pytest.approx([1 - 0.04 * scale, 1 - 0.1 * scale], rel=1e-14)
    assert s.gs == pytest.approx(0.965, rel=1e-14)


def test_fraction_interpolates_in_log_height():
    tab = SolidificationTable(T=np.array([900.0]), heights=np.array([1e-5, 4e-5]), fs=np.array([[0.9], [0.5]]))
    # 2e-5 is halfway in ln H between 1e-5 and 4e-5; outside the table the end values hold
    assert tab.fraction(np.array([1e-5, 2e-5, 4e-5, 8e-5]), 0) == pytest.approx([0.9, 0.7, 0.5, 0.5], rel=1e-14)
    one = SolidificationTable(T=np.array([900.0]), heights=np.array([1e-5]), fs=np.array([[0.3]]))
    assert one.fraction(np.array([1e-5, 3e-5, 9e-5]), 0) == pytest.approx([0.3] * 3, rel=1e-15)


@pytest.fixture(scope="module")
def alloy():
    return alloy_of(build_case({})["material"])


def test_build_table_rows_are_the_1d_solutions_at_geometric_heights(alloy):
    heights = np.array([4e-5, 1e-5, 2.5e-5])
    tab = build_table(alloy, heights, "back_diffusion", 1e-13, 2.0, 60, 3)
    assert tab.heights == pytest.approx([1e-5, 2e-5, 4e-5], rel=1e-12)
    for row, H in zip(tab.fs, tab.heights):
        T, fs = solidify_pyramid(alloy, H, 1e-13, 2.0, 60)
        assert row == pytest.approx(fs, abs=1e-15)
    assert tab.T == pytest.approx(T, rel=1e-15)
    # equal heights: a single row
    tab = build_table(alloy, np.full(5, 3e-5), "back_diffusion", 1e-13, 2.0, 60, 3)
    assert tab.heights.tolist() == [3e-5] and tab.fs.shape == (1, 61)


@pytest.mark.parametrize("model, limit", [("scheil", scheil), ("lever", lever)])
def test_build_table_limits_ignore_the_diffusivity(alloy, model, limit):
    tab = build_table(alloy, np.array([1e-5, 4e-5]), model, 1e-13, 1.0, 400, 4)
    assert tab.fs.shape == (4, 401)
    for row in tab.fs:
        assert np.abs(row - limit(alloy, tab.T)).max() < 2e-6


def test_limits_outside_the_solidification_range(alloy):
    # above the liquidus no solid; below the liquidus end (C_l = C_eut) the Scheil fraction stays at its
    # eutectic value (T_m + m_l C_eut = 820.95 K, 0.25 K below the T_eut key)
    T = np.array([alloy.T_liq + 5.0, alloy.T_eut - 10.0, alloy.T_eut - 20.0])
    assert scheil(alloy, T)[0] == 0.0 and lever(alloy, T)[0] == 0.0
    assert scheil(alloy, T)[2] == scheil(alloy, T)[1] == pytest.approx(
        1 - (alloy.C_eut / alloy.C0) ** (1 / (alloy.k - 1)), rel=1e-12)


def test_build_table_keeps_heights_that_differ_by_less_than_a_factor_two(alloy):
    tab = build_table(alloy, np.array([2e-5, 3e-5]), "back_diffusion", 1e-13, 1.0, 60, 2)
    assert tab.heights == pytest.approx([2e-5, 3e-5], rel=1e-12)
    assert tab.fs[0, -1] > tab.fs[1, -1] + 1e-3            # the smaller pyramid back-diffuses more
