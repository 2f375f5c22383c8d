"""Failure module: connectivity to the air, cascades, re-check after a tear, p_c,max."""
from dataclasses import replace

import numpy as np
import pytest

from adapters.failure import apply_failure, cavitation_pressure_max, channel_graph, connected_to_air

from ..networks import merge, network, plate

L = 1e-4


@pytest.fixture
def row():
    """Four plates in a row along x (channels 0..3); channel 0 has an edge on x = 0."""
    plates = [plate(np.array([i * L, 0, 0.5 * L]), np.array([L, 0, 0]), np.array([0, L, 0]), 2, 2) for i in range(4)]
    pts, tris, owner = merge(plates)
    return network(pts, tris, owner, [4 * L, L, L])


def test_graph_and_connectivity(row):
    g = channel_graph(row, 4, ["x_min"])
    assert g.on_free_face.tolist() == [True, False, False, False]
    adj = g.adjacency.toarray()
    assert adj[0, 1] == adj[1, 2] == adj[2, 3] == 1 and adj[0, 2] == 0
    torn = np.array([True, False, False, False])
    assert connected_to_air(g, torn).tolist() == [True, True, False, False]


def test_criterion_and_cascade(row):
    g = channel_graph(row, 4, ["x_min"])
    h = np.full(4, 1e-6)
    thr = -3.2 / 1e-6
    # all four below the capillary pressure: the tear starts at the free face and cascades through
    torn = apply_failure(g, np.full(4, 1.01 * thr), h, np.zeros(4, bool), 3.2, 0.0)
    assert torn.all()
    # just above it nothing tears
    torn = apply_failure(g, np.full(4, 0.99 * thr), h, np.zeros(4, bool), 3.2, 0.0)
    assert not torn.any()


def test_channels_not_connected_do_not_tear_until_a_neighbour_has(row):
    g = channel_graph(row, 4, ["x_min"])
    h = np.full(4, 1e-6)
    p = np.array([0.0, -5e6, -5e6, 0.0])          # channel 0 holds: 1 and 2 are not connected
    torn = apply_failure(g, p, h, np.zeros(4, bool), 3.2, 0.0)
    assert not torn.any()
    # re-check after channel 0 tore (e.g. on a later increment): 1, then 2, follow; 3 holds
    p[0] = -5e6
    torn = apply_failure(g, p, h, np.zeros(4, bool), 3.2, 0.0)
    assert torn.tolist() == [True, True, True, False]


def test_wider_channels_tear_first_and_pcmax(row):
    g = channel_graph(row, 4, ["x_min"])
    h = np.array([2e-6, 1e-6, 1e-6, 1e-6])
    p = np.full(4, -2e6)                          # threshold -1.6 MPa for h = 2 um, -3.2 MPa for 1 um
    torn = apply_failure(g, p, h, np.zeros(4, bool), 3.2, 0.0)
    assert torn.tolist() == [True, False, False, False]
    pc, c = cavitation_pressure_max(g, h, np.zeros(4, bool), 3.2, 0.0)
    assert c == 0 and pc == pytest.approx(-3.2 / 2e-6)
    pc, c = cavitation_pressure_max(g, h, torn, 3.2, 0.0)   # next widest connected intact channel
    assert c == 1 and pc == pytest.approx(-3.2 / 1e-6)


@pytest.mark.parametrize("wdot, held_at_front", [(-1e-7, True), (1e-7, False)], ids=["squeeze", "suction"])
def test_crack_front_holds_suction_but_expels_over_pressure(row, wdot, held_at_front):
    # channel 0 torn (air); channels 1-3 closed everywhere else, compressible liquid. Closing them
    # (wdot < 0) pushes liquid into the crack: the front stays at p_a and the pressure inside is
    # positive; opening them (wdot > 0) is held by the meniscus: suction reaches the front too.
    from adapters.flow import make_flow_solver
    from adapters.flow.participant import FlowParticipant
    from workflow.config import build_case
    s = build_case({}).settings                                 # mu_l = 1.3e-3 Pa s, K_l = 45 GPa, p_a = 0
    torn = np.arange(4) == 0
    with make_flow_solver("scipy", row, [4 * L, L, L], "direct") as solver:
        # h_closed = 0 (flow.h_closed_fraction = 0 of any mean width): every intact channel is wet
        flow = FlowParticipant(row, 4, replace(s.flow, h_closed_fraction=0.0), s.material, 1e-6, [4 * L, L, L],
                               solver=solver)
        prob = flow.increment_problem(np.full(4, 2e-6), np.full(4, wdot), torn, 0.5, np.zeros(row.n_nodes))
        front = flow.crack_front(prob)
        assert front.sum() == 3                                # the edge shared by channels 0 and 1
        p = flow.solve_with_crack_front(prob)
    torn = row.tri_channel == 0
    wet_nodes = np.unique(row.triangles[~torn].ravel())
    if held_at_front:
        assert np.all(p[front] == 0.0)
        assert p[wet_nodes].max() > 0 and np.all(p[wet_nodes] >= -1e-9 * p.max())
    else:
        assert np.all(p[wet_nodes] < 0) and np.all(p[front] < 0)


def test_one_generation_of_tears_without_the_held_pressure_cascade():
    # a chain of four channels, the first on a free face, all below their threshold: the held-pressure
    # cascade tears the chain at once, one generation tears only the channel the air reaches now
    import scipy.sparse as sp
    from adapters.failure import ChannelGraph
    adj = sp.csr_matrix(np.array([[0, 1, 0, 0], [1, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0]], float))
    g = ChannelGraph(adj, np.array([True, False, False, False]))
    h = np.full(4, 1e-6)
    p = np.full(4, -4e6)                      # threshold -3.2 / 1e-6 = -3.2 MPa
    assert apply_failure(g, p, h, np.zeros(4, bool), 3.2, 0.0).tolist() == [True] * 4
    one = apply_failure(g, p, h, np.zeros(4, bool), 3.2, 0.0, cascade=False)
    assert one.tolist() == [True, False, False, False]
    assert apply_failure(g, p, h, one, 3.2, 0.0, cascade=False).tolist() == [True, True, False, False]


def test_first_tear_pressure_and_the_limit_generation(row):
    # one cluster of four channels, channel 0 open to the air (x = 0 face): its threshold p_a - gamma/h,
    # shifted by its deviation d from the cluster mean, is where the cluster pressure tears it first
    from adapters.failure import FailureRule
    rule = FailureRule(channel_graph(row, 4, ["x_min"]), 3.2, 0.0)
    h = np.array([2e-6, 1e-6, 1e-6, 1e-6])
    lab = np.zeros(4, dtype=np.int64)
    d = np.array([-1e5, 0.0, 0.0, 0.0])
    x_lim = rule.first_tear_pressure(h, np.zeros(4, bool), lab, 1, d)
    assert x_lim == pytest.approx([-3.2 / 2e-6 + 1e5], rel=1e-12)
    # just past it channel 0 tears, and only it (one generation; its neighbour is far from its threshold)
    torn = rule.limit_generation(x_lim - 1.0, lab, np.array([True]), d, h, np.zeros(4, bool))
    assert torn.tolist() == [True, False, False, False]
    assert not rule.limit_generation(x_lim + 1.0, lab, np.array([True]), d, h, np.zeros(4, bool)).any()
    assert not rule.limit_generation(x_lim - 1.0, lab, np.array([False]), d, h, np.zeros(4, bool)).any()
    # no channel open to the air: no limit
    assert rule.first_tear_pressure(h, np.zeros(4, bool), np.array([-1, 0, 0, 0]), 1, d)[0] == -np.inf
