"""The increment loop against a mocked mechanics partner (the real scipy flow on a real network):
convergence, increment halving with its message, and no non-finite value reaching a solver."""
import numpy as np
import pytest

from adapters.coupling.loop import CouplingDiverged, IncrementLoop
from adapters.flow import FlowProblem, make_flow_solver
from adapters.mechanics.base import MechState
from workflow.config import load_case
from workflow.solidification import solidify


class MockMechanics:
    """Channels open at a rate u (the pull) and close under suction (p < 0): w = w_start + (u + c p) dt.
    ``unstable_above``: increments longer than this lose equilibrium (kinetic > elastic energy)."""

    def __init__(self, w0, u=1e-8, c=1e-13, unstable_above=np.inf):
        self.w = w0.copy()
        self.u, self.c = u, c
        self.unstable_above = unstable_above
        self.t = 0.0
        self.calls = 0

    def save(self):
        self.saved = (self.w.copy(), self.t)

    def restore(self):
        self.w, self.t = self.saved[0].copy(), self.saved[1]

    def advance(self, p_rel, torn, dt, relax=True):
        self.calls += 1
        w = np.maximum(self.w + (self.u + self.c * p_rel) * dt, 0.0)
        ke = 1.0 if dt > self.unstable_above else 0.0
        C = len(w)
        return MechState(w, np.zeros(C), np.zeros(C), np.zeros(C), np.zeros((1, 3)), np.zeros((1, 3)), ke, 1e-3,
                         self.t + dt, np.zeros((C, 3)))


@pytest.fixture(scope="module")
def tiny():
    case = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "effects.failure=false"])
    return case, solidify(case)


def run(case, ms, mech, dt=0.5, n=3):
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as flow:
        loop = IncrementLoop(case, ms, mech, flow)
        return [loop.step(dt) for _ in range(n)]


def test_converges_to_the_volume_balance(tiny):
    # a closed network of nearly incompressible liquid: at convergence the channels hardly change volume,
    # so the suction is what cancels the pull: p ~ -u / c (within the liquid's compressibility)
    case, ms = tiny
    mech = MockMechanics(2 * ms.channels.half_width)
    res = run(case, ms, mech)
    assert all(r.iterations < case["coupling"]["max_iterations"] for r in res)
    p = res[-1].p_channel.mean()
    assert p == pytest.approx(-mech.u / mech.c, rel=0.02)


def test_an_unstable_increment_is_halved_then_the_run_stops_with_a_message(tiny):
    case, ms = tiny
    mech = MockMechanics(2 * ms.channels.half_width, unstable_above=0.2)
    res = run(case, ms, mech, n=1)
    assert res[0].halvings == 2 and res[0].dt == pytest.approx(0.125)
    strict = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]",
                                 "effects.failure=false", "coupling.max_halvings=1"])
    with pytest.raises(CouplingDiverged, match="gave up after 1 halvings of the increment"):
        run(strict, ms, MockMechanics(2 * ms.channels.half_width, unstable_above=0.2), n=1)


def test_non_finite_values_never_reach_a_solver():
    with pytest.raises(FloatingPointError, match="non-finite values in h"):
        FlowProblem(h=np.array([1e-6, np.nan]), source=np.zeros(2), p_old=np.zeros(3), mu=1e-3, K_l=1e10,
                    inv_dt=1.0, bc_type=("closed",) * 6, bc_value=(0.0,) * 6)
    from adapters.mechanics.yade import YadeMechanics
    mech = YadeMechanics.__new__(YadeMechanics)          # the check runs before anything is sent
    with pytest.raises(FloatingPointError, match="non-finite input"):
        mech._call("advance", [np.array([0.0, np.inf])])
