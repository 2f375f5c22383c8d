"""Failure module: connectivity to the air, cascades, re-check after a tear, p_c,max."""
import numpy as np
import pytest

from adapters.failure import apply_failure, cavitation_pressure_max, channel_graph, connected_to_air

from .networks import merge, network, plate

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
