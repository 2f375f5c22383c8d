"""Failure module on a real Voronoi network against an independent construction, and the edge cases of
the criterion: bridged channels (h = 0) never tear, the inequality is strict, nothing left to tear."""
import numpy as np
import pytest

from adapters.failure import apply_failure, cavitation_pressure_max, channel_graph

from workflow.config import build_case
from workflow.solidification import solidify

BOX = [3e-4, 3.5e-4, 4e-4]


@pytest.fixture(scope="module")
def ms():
    return solidify(build_case({"geometry": {"n_grains": 30, "box": BOX, "seed": 3}}))


def test_adjacency_and_free_faces_match_the_voronoi_polygons(ms):
    # independent: two channels share a triple line iff their facet polygons share a Voronoi edge
    # (two consecutive polygon vertices); a channel is on a free face iff one polygon edge lies in it
    t, facets = ms.tess, ms.channels.facet
    edge_sets = []
    for f in facets:
        poly = list(t.facet_polygons[f])
        edge_sets.append({tuple(sorted((poly[i], poly[(i + 1) % len(poly)]))) for i in range(len(poly))})
    n = len(facets)
    expected = np.zeros((n, n), dtype=bool)
    for a in range(n):
        for b in range(a + 1, n):
            if edge_sets[a] & edge_sets[b]:
                expected[a, b] = expected[b, a] = True
    g = channel_graph(ms.network, n, ["x_min", "y_max"])
    adj = g.adjacency.toarray()
    assert set(np.unique(adj)) <= {0.0, 1.0}
    assert np.array_equal(adj > 0, expected)
    assert expected.sum() > 2 * n                       # a real network: several neighbours each
    tol = 1e-9 * max(BOX)
    free = np.zeros(n, dtype=bool)
    for c, es in enumerate(edge_sets):
        for a, b in es:
            pa, pb = t.vertices[a], t.vertices[b]
            if (abs(pa[0]) < tol and abs(pb[0]) < tol) or (abs(pa[1] - BOX[1]) < tol and abs(pb[1] - BOX[1]) < tol):
                free[c] = True
    assert np.array_equal(g.on_free_face, free) and 0 < free.sum() < n


def test_bridged_channels_never_tear_and_the_criterion_is_strict(ms):
    n = len(ms.channels.facet)
    g = channel_graph(ms.network, n, ["x_min"])
    h = np.full(n, 1e-6)
    h[g.on_free_face] = 0.0                             # every channel open to the air is bridged
    torn = apply_failure(g, np.full(n, -1e12), h, np.zeros(n, bool), 3.2, 0.0)
    assert not torn.any()
    assert cavitation_pressure_max(g, h, np.zeros(n, bool), 3.2, 0.0)[1] == -1
    # exactly at the threshold p = p_a - gamma cos / h nothing tears; just below, the cascade runs
    h = np.full(n, 1e-6)
    thr = 1e5 - 3.2 / 1e-6
    assert not apply_failure(g, np.full(n, thr), h, np.zeros(n, bool), 3.2, 1e5).any()
    assert apply_failure(g, np.full(n, thr - 1.0), h, np.zeros(n, bool), 3.2, 1e5).all()


def test_nothing_left_to_tear_gives_no_cavitation_channel(ms):
    n = len(ms.channels.facet)
    g = channel_graph(ms.network, n, ["x_min"])
    pc, c = cavitation_pressure_max(g, np.full(n, 1e-6), np.ones(n, bool), 3.2, 0.0)
    assert np.isnan(pc) and c == -1


def test_three_channels_on_the_lowest_numbered_edge_are_all_neighbours():
    # a Y junction whose triple line is the network's lowest node pair (0, 1): every channel pair on it is
    # adjacent (the grouping of edges by key must start at the first key: a mutant starting at 1 drops it)
    import scipy.sparse as sp
    from adapters.failure import channel_graph
    from tests.networks import network
    pts = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0.5], [-0.5, 0.8, 0.5], [-0.5, -0.8, 0.5]], float) * 1e-5 + 2e-5
    tris = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])
    net = network(pts, tris, np.arange(3), [1e-4, 1e-4, 1e-4])
    g = channel_graph(net, 3, [])
    A = g.adjacency.toarray()
    assert np.array_equal(A, np.ones((3, 3)) - np.eye(3))
