"""The increment loop against a mocked mechanics partner (the real scipy flow on a real network):
convergence, increment halving with its message, and no non-finite value reaching a solver."""
import numpy as np
import pytest

from adapters.coupling.loop import CouplingDiverged
from adapters.flow import FlowProblem, make_flow_solver
from adapters.mechanics.base import MechState
from workflow.config import load_case
from workflow.solidification import solidify

from ..loops import partitioned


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
        loop = partitioned(case, ms, mech, flow)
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


class DynamicMockMechanics(MockMechanics):
    """Ends every increment longer than ``dynamic_above`` still moving: kinetic energy at the end of the
    increment 5% of the elastic energy (above the 1% limit), yet far from losing equilibrium."""

    def __init__(self, w0, dynamic_above, **kw):
        super().__init__(w0, **kw)
        self.dynamic_above = dynamic_above

    def advance(self, p_rel, torn, dt, relax=True):
        st = super().advance(p_rel, torn, dt, relax)
        st.kinetic_end = 0.05 * st.elastic if dt > self.dynamic_above else 0.0
        return st


def test_an_increment_that_is_not_quasi_static_is_shortened(tiny):
    case, ms = tiny
    res = run(case, ms, DynamicMockMechanics(2 * ms.channels.half_width, dynamic_above=0.3), n=1)
    assert res[0].halvings == 1 and res[0].dt == pytest.approx(0.25)
    strict = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]",
                                 "effects.failure=false", "coupling.max_halvings=0"])
    with pytest.raises(CouplingDiverged, match="not quasi-static: kinetic/elastic energy 5.000e-02"):
        run(strict, ms, DynamicMockMechanics(2 * ms.channels.half_width, dynamic_above=0.3), n=1)


class DriftingMockMechanics(MockMechanics):
    """A DEM mechanics whose end state leaves one grain driven by an unbalanced force of 20 x the mean
    channel force in every increment longer than ``drift_above`` (0.4 x otherwise), while its kinetic
    energy says quasi-static: the drift of a piece cut loose that the settle's kinetic test misses."""

    def __init__(self, w0, drift_above, **kw):
        super().__init__(w0, **kw)
        self.drift_above = drift_above
        self.last_unbalanced_at = 7

    def advance(self, p_rel, torn, dt, relax=True):
        self.last_unbalanced_grain = 20.0 if dt > self.drift_above else 0.4
        return super().advance(p_rel, torn, dt, relax)


def test_an_increment_that_leaves_a_grain_unbalanced_once_torn_is_shortened(tiny):
    case, ms = tiny
    w0 = 2 * ms.channels.half_width
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as flow:
        loop = partitioned(case, ms, DriftingMockMechanics(w0, drift_above=0.3), flow)
        assert loop.step(0.5).halvings == 0          # nothing torn yet: the grains form a structure
        loop.torn[0] = True                          # once a channel has torn, the force balance is checked
        res = loop.step(0.5)
        assert res.halvings == 1 and res.dt == pytest.approx(0.25)
        # the result says why: the failed attempt's reason and message
        (why, msg), = res.halved_because
        assert why == "dynamic" and "grain 7 is left with an unbalanced force of 20 x" in msg
    strict = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]",
                                 "effects.failure=false", "coupling.max_halvings=0"])
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as flow:
        loop = partitioned(strict, ms, DriftingMockMechanics(w0, drift_above=0.3), flow)
        loop.torn[0] = True
        with pytest.raises(CouplingDiverged, match="grain 7 is left with an unbalanced force of 20 x") as exc:
            loop.step(0.5)
    assert exc.value.reason == "dynamic"         # judged as a dynamic state: halved, then by the static check


def test_accepted_increments_close_the_volume_balance_and_never_on_a_first_step(tiny):
    # the accepted iterate was evaluated (the mechanics carried exactly those pressures) with a volume
    # residual within coupling.volume_tol, and never on the first (relaxation) step of a round
    case, ms = tiny
    for tol in (1e-2, 1e-5):
        c = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "effects.failure=false",
                                f"coupling.volume_tol={tol}"])
        mech = MockMechanics(2 * ms.channels.half_width)
        res = run(c, ms, mech)
        for r in res:
            # (or pinned: the bracket closed below volume_tol x abs_tol, here at the flow solve's round-off)
            assert r.verified and (r.volume_residual <= tol or r.pinned) and r.iterations >= 2
            # the widths returned are those the mechanics gave for the accepted pressures
            w_check = np.maximum(mech.saved[0] + (mech.u + mech.c * r.p_mech) * r.dt, 0.0)
            assert np.allclose(r.state.width, w_check, rtol=0, atol=1e-18)


def test_the_bracket_keeps_proposals_between_the_known_signs():
    from adapters.coupling.loop import Bracket
    b = Bracket(2)
    b.update(np.array([0.0, 0.0]), np.array([3.0, -1.0]))       # root of 1 below 0, root of 2 above 0
    # one-sided: a proposal on the wrong side is reflected, one on the right side passes
    assert b.safeguard(np.array([5.0, 2.0])).tolist()[0] < 0 and b.safeguard(np.array([5.0, 2.0]))[1] == 2.0
    b.update(np.array([-4.0, 1.0]), np.array([-5.0, 2.0]))      # now closed: [-4, 0] and [0, 1]
    out = b.safeguard(np.array([-100.0, 7.0]))
    assert -4.0 < out[0] < 0.0 and 0.0 < out[1] < 1.0
    # regula falsi inside the bracket: f(-4) = -5, f(0) = 3 -> -4 + 4 * 5/8
    assert out[0] == pytest.approx(-1.5)
    inside = np.array([-2.0, 0.5])
    assert np.array_equal(b.safeguard(inside), inside)
    # hard bounds (no sign known there): a proposal beyond one goes halfway from the current iterate
    hb = Bracket(1, -10.0, 10.0)
    assert hb.safeguard(np.array([1e9]), np.array([2.0]))[0] == pytest.approx(6.0)
    assert hb.safeguard(np.array([-1e9]), np.array([2.0]))[0] == pytest.approx(-4.0)


def test_a_tear_makes_the_accelerator_forget_the_old_operator(tiny):
    # columns learnt before a tear describe another operator (other channels carry liquid): after the tear
    # the round starts afresh, even when the number of clusters is unchanged
    from adapters.coupling.acceleration import IQNILS
    acc = IQNILS(1e-3)
    acc.start_increment()
    acc.next(np.array([0.0]), np.array([-1.0]))
    acc.next(np.array([-1e-3]), np.array([-0.5]))
    acc.start_increment()
    assert acc.old_V
    acc.forget()
    assert not acc.old_V and not acc.V
    # and the loop calls it when a tear changes the torn set
    case, ms = tiny
    c = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "effects.failure=true"])
    mech = MockMechanics(2 * ms.channels.half_width, u=1e-6)     # suction ~ -u/c = -10 MPa: tears
    with make_flow_solver("scipy", ms.network, c["geometry"]["box"], "direct") as flow:
        loop = partitioned(c, ms, mech, flow)
        calls = []
        forget = loop.acc.forget
        loop.acc.forget = lambda: (calls.append(1), forget())
        res = [loop.step(0.5) for _ in range(6)]
    n_rounds_with_tears = sum(1 for r in res if r.new_tears)
    assert n_rounds_with_tears > 0 and len(calls) >= n_rounds_with_tears


def test_transfer_maps_old_cluster_values_onto_the_new_clusters():
    # channels 0-3 in old cluster 0, 4-5 in old cluster 1, channel 6 in none; a tear (channel 2) splits old
    # cluster 0 into new clusters 0 (channels 0, 1) and 1 (channel 3); old cluster 1 and channel 6, which
    # opened, make new cluster 2: each new cluster gets the area-weighted mean of the old values of its
    # channels (channel 6 has none and does not count)
    from adapters.coupling.clusters import Clusters
    area = np.array([1.0, 1.0, 1.0, 2.0, 1.0, 3.0, 5.0])
    cl = Clusters(None, area, None, None, 0.0)
    old = np.array([0, 0, 0, 0, 1, 1, -1])
    new = np.array([0, 0, -1, 1, 2, 2, 2])
    P = cl.transfer(old, 2, new, 3)
    x_old = np.array([-2.0e5, -1.0e5])
    np.testing.assert_allclose(P @ x_old, [-2.0e5, -2.0e5, -1.0e5])
    # a new cluster none of whose channels was in an old one gets a row of zeros
    P = cl.transfer(old, 2, np.array([0, 0, -1, -1, -1, -1, 1]), 2)
    np.testing.assert_allclose(P @ x_old, [-2.0e5, 0.0])
    # mixed: the area-weighted mean
    P = cl.transfer(old, 2, np.array([0, 0, 0, 0, 0, 0, -1]), 1)
    assert (P @ x_old)[0] == pytest.approx((5 * -2.0e5 + 4 * -1.0e5) / 9)      # areas 1+1+1+2 and 1+3


def test_with_reuse_across_tears_a_tear_carries_the_columns_and_a_checkpoint_keeps_their_clusters(tiny):
    case, ms = tiny
    c = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "effects.failure=true",
                            "coupling.reuse_across_tears=true"])
    mech = MockMechanics(2 * ms.channels.half_width, u=1e-6)     # tears, as in the test above
    with make_flow_solver("scipy", ms.network, c["geometry"]["box"], "direct") as flow:
        loop = partitioned(c, ms, mech, flow)
        calls = {"forget": 0, "remap": 0}
        forget, remap = loop.acc.forget, loop.acc.remap
        loop.acc.forget = lambda: (calls.__setitem__("forget", calls["forget"] + 1), forget())
        loop.acc.remap = lambda P: (calls.__setitem__("remap", calls["remap"] + 1), remap(P))
        res = [loop.step(0.5) for _ in range(6)]
        assert sum(1 for r in res if r.new_tears) > 0
        # every tear relabels the channels (the torn one leaves its cluster): carried over, never forgotten
        assert calls["forget"] == 0 and calls["remap"] >= sum(1 for r in res if r.new_tears)
        # the accelerator's columns are on the clusters of the last accepted round
        lab, m = loop.cl.clusters(loop.width, loop.torn)
        assert loop.acc_clusters[1] == m and np.array_equal(loop.acc_clusters[0], lab)
        d = loop.checkpoint_state()
        fresh = partitioned(c, ms, MockMechanics(2 * ms.channels.half_width, u=1e-6), flow)
        fresh.restore_state(d)
        assert fresh.acc_clusters[1] == m and np.array_equal(fresh.acc_clusters[0], lab)


def _fixed_point_iterations(acc, H, x, tol=1e-10, kmax=60):
    acc.start_increment()
    for k in range(1, kmax + 1):
        hx = H(x)
        if np.linalg.norm(hx - x) < tol * max(np.linalg.norm(hx), 1.0):
            return k, x
        x = acc.next(x, hx)
    return kmax, x


def test_remapped_columns_solve_the_split_operator_in_fewer_iterations_than_forgetting():
    # a stiff linear interface problem H(x) = x - G (x - x*) on 3 clusters, learnt to convergence; then
    # cluster 2 splits into two that respond as it did (the operator barely changed): carried onto the
    # new clusters, the columns solve the 4-cluster problem in fewer iterations than from scratch
    from adapters.coupling.acceleration import IQNILS
    G = np.array([[2.0, 0.3, 0.0], [0.3, 1.5, 0.2], [0.0, 0.2, 1.2]]) * 5e2
    xs = np.array([-1e5, -2e5, -3e5])
    H3 = lambda x: x - np.linalg.solve(np.eye(3) * 1e3, G @ (x - xs))          # noqa: E731
    P = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, 1.0]])            # 2 -> 2 and 3
    Q = P @ np.linalg.pinv(P)
    G4 = P @ G @ np.linalg.pinv(P) + 8e2 * (np.eye(4) - Q)       # the same response, and the split's own mode
    xs4 = P @ xs
    H4 = lambda x: x - G4 @ (x - xs4) / 1e3                                        # noqa: E731
    counts = {}
    for how in ("forget", "remap"):
        acc = IQNILS(1e-3)
        k, x = _fixed_point_iterations(acc, H3, np.zeros(3))
        assert np.allclose(x, xs, rtol=1e-8)
        acc.forget() if how == "forget" else acc.remap(P)
        counts[how], x4 = _fixed_point_iterations(acc, H4, P @ x + np.array([3e3, -1e3, 2e3, -4e3]))
        np.testing.assert_allclose(x4, xs4, rtol=1e-8)
    assert counts["remap"] < counts["forget"], counts


def test_a_jump_in_the_response_is_pinned_by_the_bracket_not_repeated():
    # f = x - H(x) jumping across zero at x = -1000 Pa (no root): once the bracket around the jump is
    # narrower than volume_tol x abs_tol (1 Pa) the pressure is pinned; a small update with an unbalanced volume never makes
    # the loop evaluate the same point again
    from adapters.coupling.loop import Bracket
    b = Bracket(1, -1e7, 1e7)
    f = lambda x: np.where(x < -1000.0, -5e4, 5e4)
    x = np.array([0.0])
    seen = []
    for _ in range(60):
        b.update(x, f(x))
        seen.append(float(x[0]))
        if b.width()[0] <= 1.0:
            break
        x = b.step(x, x - f(x), 1e-3, np.array([True]))
    assert b.width()[0] <= 1.0 and b.lo[0] <= -1000.0 <= b.hi[0]
    assert len(set(seen)) == len(seen)


def test_channels_that_open_during_an_increment_join_their_cluster():
    # with flow.closed_channels = "dry" (with the film no intact channel is ever outside its cluster): a
    # channel closed at the start of the increment and wet at its end is connected to a cluster: it takes
    # that cluster's label (and so its pressure correction); a pocket with no labelled channel stays -1
    case = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "effects.failure=false",
                               "flow.closed_channels=dry"])
    ms = solidify(case)
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as flow:
        loop = partitioned(case, ms, MockMechanics(2 * ms.channels.half_width), flow)
    w = 2 * ms.channels.half_width.copy()
    torn = np.zeros(len(w), bool)
    lab, m = loop.cl.clusters(w, torn)
    c = int(np.argmax(lab >= 0))
    w_start = w.copy()
    w_start[c] = 0.0                       # closed at the start
    lab0, m0 = loop.cl.clusters(w_start, torn)
    assert lab0[c] == -1
    ext = loop.cl.extend_labels(lab0, w, torn)
    assert ext[c] >= 0 and np.array_equal(ext[lab0 >= 0], lab0[lab0 >= 0])
    assert loop.cl.extend_labels(-np.ones_like(lab0), w, torn).max() == -1


def test_no_equilibrium_above_the_capillary_limit_tears_instead_of_stalling():
    # the pull needs a suction of -u/c = -1 GPa to be fed by compression alone, beyond the hard bound
    # gamma cos(Theta) / h_closed (~0.1 GPa here): no admissible root exists with the channels intact. The
    # iterates stop just past the first channel's capillary threshold, the flow still asks for more
    # suction there, so that channel tears (a limit tear) and the round starts again; it never stalls
    # (before the capillary limit this increment needed halvings)
    from adapters.failure import apply_failure
    case = load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]"])
    ms = solidify(case)
    mech = MockMechanics(2 * ms.channels.half_width, u=1e-8, c=1e-17)
    with make_flow_solver("scipy", ms.network, case["geometry"]["box"], "direct") as flow:
        loop = partitioned(case, ms, mech, flow)
        res = loop.step(0.5)
    assert res.verified and res.halvings == 0
    assert res.limit_tears > 0 and res.new_tears == int(res.torn.sum()) >= res.limit_tears
    # the accepted field passes the failure rule: no intact channel open to the air is below its threshold
    again = apply_failure(loop.failure.graph, res.p_channel, 0.5 * res.state.width, res.torn,
                          case["material"]["gamma_cos_theta"], case["material"]["p_a"], cascade=False)
    assert np.array_equal(again, res.torn)
    assert np.all(np.isfinite(res.p_channel))


def test_an_accepted_state_of_a_regularised_mechanism_is_lost_equilibrium():
    # a static mechanics that holds a grain only by its drag (regularisation above failure.mechanism_ratio of
    # its largest force) has no equilibrium: the increment is not accepted (reason "equilibrium": halved,
    # then judged by the tensile scene's static check)
    from types import SimpleNamespace
    from adapters.coupling.loop import CouplingDiverged, IncrementLoop
    loop = IncrementLoop.__new__(IncrementLoop)
    loop.ke_ratio_max, loop.mechanism_ratio = 1e-2, 1e-2
    st = SimpleNamespace(elastic=1.0, kinetic_state=0.0)
    torn = np.array([True, False])
    loop.mech = SimpleNamespace(last_regularisation=2e-3)
    loop._check_quasi_static(st, 0, torn)
    loop.mech.last_regularisation = 0.5
    with pytest.raises(CouplingDiverged, match="a mechanism") as exc:
        loop._check_quasi_static(st, 3, torn)
    assert exc.value.reason == "equilibrium" and exc.value.tears == 3
    loop._check_quasi_static(st, 0, np.array([False, False]))   # before any tear the grains form a structure
    loop.mechanism_ratio = None                       # not checked (no failure settings given)
    loop._check_quasi_static(st, 0, torn)
