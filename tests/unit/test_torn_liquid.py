"""The torn channel's liquid (failure.torn_liquid, issue 14): where it goes, and the network's liquid
balance across a tear with both flow solvers.

The balance, for an increment dt from widths w0 (wet set W0) to w1 with the channels T torn in it
(film rule: every intact channel wet; faces closed), is
    sum_{W0} A w0 = sum_{intact} A w1 + compression + faces + crack + lost
with compression = sum_i m_i (p_i - p_old,i) dt, crack = the liquid given to the crack directly (a torn
group without intact neighbours) plus what the crack front expelled, lost = the torn liquid neither took
("lost" rule). The flow equations hold it exactly, so the tolerance is the solvers' at the case's settings
(flow.linear_solver = "auto": FreeFEM factorised, scipy AMG-CG at flow.rtol = 1e-10; measured 1e-13 and
1e-12): 1e-9 of the volume, as the issue asks.
"""
import numpy as np
import pytest
import scipy.sparse as sp

from adapters.failure import ChannelGraph, TornLiquid, failure_rule
from adapters.flow import make_flow_solver
from workflow.config import load_case
from workflow.solidification import solidify

from ..loops import participant

SOLVERS = [pytest.param("scipy", id="scipy"), pytest.param("freefem", id="freefem", marks=pytest.mark.freefem)]


def chain(n: int) -> ChannelGraph:
    """Channels 0-1-...-(n-1), each sharing a triple line with the next; none on a free face."""
    i = np.arange(n - 1)
    adj = sp.csr_matrix((np.ones(2 * (n - 1)), (np.r_[i, i + 1], np.r_[i + 1, i])), shape=(n, n))
    return ChannelGraph(adj, np.zeros(n, dtype=bool))


def test_a_torn_channel_gives_its_liquid_to_its_intact_neighbours_by_area():
    area = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    w0 = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    tl = TornLiquid(chain(5), area)
    none = np.zeros(5, dtype=bool)
    torn = none.copy()
    torn[2] = True
    q, delivered, crack = tl.inflow(none, torn, ~none, w0, dt=2.0)
    assert delivered == pytest.approx(3.0 * 0.3) and crack == 0.0
    # channels 1 and 3, the same inflow per unit area, integrating to the volume over dt
    assert np.nonzero(q)[0].tolist() == [1, 3] and q[1] == pytest.approx(q[3])
    assert (q * area).sum() * 2.0 == pytest.approx(delivered, rel=1e-15)


def test_a_torn_group_delivers_to_the_group_s_neighbours_and_old_tears_deliver_nothing():
    area = np.ones(5)
    w0 = np.full(5, 0.2)
    tl = TornLiquid(chain(5), area)
    none = np.zeros(5, dtype=bool)
    torn = np.array([False, True, True, False, False])
    q, delivered, _ = tl.inflow(none, torn, ~none, w0, dt=1.0)
    assert np.nonzero(q)[0].tolist() == [0, 3] and delivered == pytest.approx(0.4)
    # channel 1 tore in an earlier increment: only 2 delivers now, to 3 (1 is torn, so it takes nothing)
    q, delivered, _ = tl.inflow(torn & (np.arange(5) == 1), torn, ~none, w0, dt=1.0)
    assert np.nonzero(q)[0].tolist() == [3] and delivered == pytest.approx(0.2)
    # nothing new torn: nothing delivered
    q, delivered, crack = tl.inflow(torn, torn, ~none, w0, dt=1.0)
    assert not q.any() and delivered == 0.0 and crack == 0.0


def test_a_torn_group_without_intact_neighbours_gives_its_liquid_to_the_crack():
    tl = TornLiquid(chain(3), np.ones(3))
    old = np.array([True, False, True])
    torn = np.ones(3, dtype=bool)
    q, delivered, crack = tl.inflow(old, torn, np.array([False, True, False]), np.full(3, 0.5), dt=1.0)
    assert not q.any() and delivered == 0.0 and crack == pytest.approx(0.5)


SCENE = ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]"]


@pytest.fixture(scope="module")
def scene():
    return solidify(load_case("gs094", SCENE))


def tear_increment(ms, solver_name, rule, opened):
    """One flow solve of an increment in which one interior channel tears while the intact channels open,
    by a random field (uniform in [0, 2] x their widths, scaled), by ``opened`` x the torn channel's liquid
    volume in all. Returns the liquid balance and the torn channel's volume."""
    case = load_case("gs094", SCENE + [f"failure.torn_liquid={rule}"])
    s = case.settings
    C = len(ms.channels.half_width)
    fail = failure_rule(ms.network, C, s.failure, s.material)
    deg = np.asarray(fail.graph.adjacency.sum(axis=1)).ravel()
    c = int(np.argmax(np.where(fail.graph.on_free_face, -1, deg)))       # an interior channel, many neighbours
    w0 = 2 * ms.channels.half_width
    dt = case["mechanics"]["strain_increment"] / case["mechanics"]["strain_rate"]
    torn0 = np.zeros(C, dtype=bool)
    torn = torn0.copy()
    torn[c] = True
    with make_flow_solver(solver_name, ms.network, s.geometry.box, s.flow.linear_solver, s.flow.rtol) as sv:
        flow = participant(case, ms, sv)
        v_torn = float(flow.area[c] * w0[c])
        field = w0 * np.random.default_rng(7).uniform(0.0, 2.0, C) * ~torn
        w1 = w0 + field * opened * v_torn / float((flow.area * field).sum())
        wet0 = flow.wet(w0, torn0)
        inflow, delivered, crack = (None, 0.0, 0.0) if fail.torn_liquid is None else \
            fail.torn_liquid.inflow(torn0, torn, wet0, w0, dt)
        flow.solve(w1, (w1 - w0) / dt, torn, dt, np.full(ms.network.n_nodes, s.material.p_a), inflow)
        bal = flow.liquid_balance(dt, w1, torn, w0, torn0, wet0, delivered, crack)
    return bal, v_torn


def closes(bal) -> float:
    """The balance's relative error: (start - volume - compression - faces - crack - lost) / start."""
    rest = bal["volume"] + bal["compression"] + bal["faces"] + bal["crack"] + bal["lost"]
    return abs(bal["start"] - rest) / bal["start"]


@pytest.mark.parametrize("solver", SOLVERS)
def test_the_network_s_liquid_balances_across_a_tear(scene, solver):
    ms = scene
    # the pull opens the intact channels by the torn liquid and 1e-4 of it more: the torn liquid fills them
    # (a suction of ~0.1 MPa is left, no crack-front node is held)
    bal, v_torn = tear_increment(ms, solver, "delivered", 1 + 1e-4)
    assert bal["delivered"] == pytest.approx(v_torn, rel=1e-12) and bal["lost"] == pytest.approx(0.0, abs=1e-12 * v_torn)
    assert bal["crack"] == 0.0 and bal["compression"] < 0
    assert closes(bal) <= 1e-9
    # no motion: the torn liquid has nowhere to go but the liquid's compression and the crack front
    bal, v_torn = tear_increment(ms, solver, "delivered", 0.0)
    assert bal["crack"] > 0.99 * v_torn and closes(bal) <= 1e-9
    # the "lost" rule: the torn liquid leaves the balance, and the balance says so
    bal, v_torn = tear_increment(ms, solver, "lost", 1e-4)
    assert bal["delivered"] == 0.0 and bal["lost"] == pytest.approx(v_torn, rel=1e-12)
    assert closes(bal) <= 1e-9


def pull_to_first_tears(cascade: str):
    """The 40-grain gs094 scene, monolithic (reference mechanics), increments of 2e-3 until the first
    increment after the one that tore first; returns the increment results."""
    from ..loops import TINY, monolithic, reference
    case = load_case("gs094", TINY + ["mechanics.strain_increment=2e-3", f"failure.cascade={cascade}"])
    ms = solidify(case)
    loop = monolithic(case, ms, reference(case, ms))
    dt = case["mechanics"]["strain_increment"] / case["mechanics"]["strain_rate"]
    out = []
    while len(out) < 30 and not (len(out) >= 2 and out[-2].torn.any()):
        out.append(loop.step(dt))
    return out


def balance_holds(res) -> bool:
    return closes(res.liquid) <= 1e-8


def test_tears_deferred_to_the_next_increment_carry_their_liquid_until_then():
    # resolved (default): the generation is torn inside the increment, so the increment's mechanics carried p_a
    # there; next_increment: the increment stands as solved, its mechanics carried the liquid's suction on the
    # channels it tears, and their liquid reaches the network in the next increment
    now = pull_to_first_tears("resolved")
    later = pull_to_first_tears("next_increment")
    first = next(i for i, r in enumerate(now) if r.torn.any())
    assert next(i for i, r in enumerate(later) if r.torn.any()) == first      # the same field tears first
    r = now[first]
    assert np.all(r.p_mech[r.torn] == 0.0) and r.liquid["delivered"] > 0
    r = later[first]
    assert np.all(r.p_mech[r.torn] < 0) and r.liquid["delivered"] == 0.0
    assert later[first + 1].liquid["delivered"] > 0
    assert all(balance_holds(r) for r in now + later)


def test_the_cluster_criterion_tests_the_cluster_mean():
    from adapters.failure import FailureRule
    g = chain(3)
    pc, dev = np.array([-10.0, -30.0, 1.0]), np.array([10.0, -10.0, 0.0])
    assert np.array_equal(FailureRule(g, 1.0, 0.0).tested(pc, dev), pc)
    on_cluster = FailureRule(g, 1.0, 0.0, cluster_pressure=True)
    assert np.array_equal(on_cluster.tested(pc, dev), [-20.0, -20.0, 1.0])
    assert not on_cluster.limit_deviation(dev).any()


def test_auto_factorises_only_where_no_face_fixes_the_pressure():
    from adapters.flow.base import factorises
    closed = ("closed",) * 6
    fed = ("flux", "pressure", "closed", "closed", "closed", "closed")
    assert factorises("auto", closed) and not factorises("auto", fed)
    assert factorises("direct", fed) and not factorises("cg", closed)
