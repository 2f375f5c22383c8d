"""The coupled answer converges as the increment shrinks (issue 11): the closed-channel rule.

gs096 (100 grains) pulled to strain 0.002 with the monolithic scheme (seconds), no failure, at strain
increments of 5e-4 and 1.25e-4. The box is closed for the flow, so the liquid volume sum_c A_c w_c
over the intact channels may change only by the liquid's compression, |dV| <= V max|p - p_a| / K_l
(~1e-5 V here).
- ``flow.closed_channels = "film"``: no channel ever leaves the network, the volume holds to that bound
  and the stress at 0.002 is the same at both increments within 1e-3 (measured 0.2751 / 0.2750 MPa:
  4e-4, the O(dt) error of the backward-Euler creep and of the load on the start geometry).
- ``"dry"`` (the earlier rule) is the negative control: channels closing below h_closed take their liquid
  out of the balance at every increment (measured 0.2% of the volume at 5e-4, 1.0% at 1.25e-4) and the
  stress moves by 5% (0.2755 / 0.2897 MPa); the test asserts that the same checks catch it.
"""
import numpy as np
import pytest

from workflow.config import load_case
from workflow.modules import Modules
from workflow.solidification import solidify

STRAIN = 0.002


def pull(rule: str, increment: float):
    """Stress [Pa] at STRAIN, liquid volume at the start and end [m3], largest |p - p_a| [Pa], K_l [Pa]."""
    case = load_case("gs096", ["coupling.scheme=monolithic", "effects.failure=false", "output.png=false",
                               f"mechanics.strain_increment={increment}", f"flow.closed_channels={rule}"])
    ms = solidify(case)
    loop = Modules(case, ms).loop()
    mat, rate = case.settings.material, case.settings.mechanics.strain_rate

    def volume():
        return float((loop.cl.area * loop.width * ~loop.torn).sum())

    v0, dp = volume(), 0.0
    res = None
    for _ in range(int(round(STRAIN / increment))):
        res = loop.step(increment / rate)
        dp = max(dp, float(np.abs(res.p_channel - mat.p_a).max()))
    assert res.state.time * rate == pytest.approx(STRAIN, rel=1e-9)
    return res.state.stress(loop.mech.scene, loop.mech.scene.pulled_face), v0, volume(), dp, mat.K_l


@pytest.fixture(scope="module")
def runs():
    return {(rule, inc): pull(rule, inc) for rule in ("film", "dry") for inc in (5e-4, 1.25e-4)}


def test_film_conserves_the_liquid_and_converges_with_the_increment(runs):
    for inc in (5e-4, 1.25e-4):
        _, v0, v1, dp, K_l = runs[("film", inc)]
        assert abs(v1 - v0) <= v0 * dp / K_l
    coarse, fine = runs[("film", 5e-4)][0], runs[("film", 1.25e-4)][0]
    assert fine == pytest.approx(coarse, rel=1e-3)


def test_the_dry_rule_fails_the_same_checks(runs):
    _, v0, v1, dp, K_l = runs[("dry", 1.25e-4)]
    assert v0 - v1 > 100 * v0 * dp / K_l
    coarse, fine = runs[("dry", 5e-4)][0], runs[("dry", 1.25e-4)][0]
    assert abs(fine / coarse - 1) > 2e-2
