"""Flow assembly and post-processing (adapters/flow/base.py) against independent formulas: face areas,
tangential gradients, dry triangles, the width-weighted inflow, the face outflows with sources and
compressibility, floating wet clusters, the network's boundary edges; and the problem's input checks.
Every expected value is exact, so tolerances are round-off (1e-12 relative, abs=0 on SI quantities)."""
import numpy as np
import pytest

from adapters.flow import FlowProblem, face_flows, isolated_nodes, make_flow_solver
from adapters.flow.base import channel_fluxes, face_areas, gradients, inflow_vector, operator_parts
from workflow.config import build_case
from workflow.solidification import solidify

from ..networks import merge, network, plate, strip

MU, KL = 1.3e-3, 4.5e10


def problem(net, h, bc_type=("closed",) * 6, bc_value=(0.0,) * 6, source=0.0, inv_dt=0.0, p_old=None, **kw):
    n_tri = len(net.triangles)
    return FlowProblem(h=np.broadcast_to(h, (n_tri,)).astype(float), source=np.broadcast_to(source, (n_tri,)).astype(float),
                       p_old=np.zeros(net.n_nodes) if p_old is None else p_old, mu=MU, K_l=KL, inv_dt=inv_dt,
                       bc_type=bc_type, bc_value=bc_value, **kw)


def test_face_areas():
    assert face_areas([2.0, 3.0, 5.0]).tolist() == [15.0, 15.0, 10.0, 10.0, 6.0, 6.0]


def test_gradient_is_the_tangential_part_of_a_linear_field():
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(30, 3))
    tri = np.arange(30).reshape(10, 3)
    net = network(pts, tri, np.zeros(10, dtype=np.int64), [1.0, 1.0, 1.0])
    g = np.array([2.0, -1.0, 0.5])
    grad, area = gradients(net, pts @ g)
    x = pts[tri]
    n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    assert area == pytest.approx(0.5 * np.linalg.norm(n, axis=1), rel=1e-12)
    n /= np.linalg.norm(n, axis=1)[:, None]
    assert grad == pytest.approx(g - (n @ g)[:, None] * n, rel=1e-10, abs=1e-12)


def three_plates(floating=False):
    """Plates 0 and 1 side by side from x = 0 (y in [0, W] and [W, 2W]), plate 2 above them: from x = 0
    too, or (``floating``) in the middle of the box, touching no face."""
    L, W = 1e-4, 5e-5
    x2, l2 = (0.25 * L, 0.5 * L) if floating else (0.0, L)
    plates = [plate(np.array([0, 0, 2e-5]), np.array([L, 0, 0]), np.array([0, W, 0]), 4, 2),
              plate(np.array([0, W, 2e-5]), np.array([L, 0, 0]), np.array([0, W, 0]), 4, 2),
              plate(np.array([x2, 0.5 * W, 6e-5]), np.array([l2, 0, 0]), np.array([0, W, 0]), 4, 4)]
    pts, tris, owner = merge(plates)
    return network(pts, tris, owner, [L, 2 * W, 8e-5]), (L, W)


def test_inflow_is_shared_in_proportion_to_width_and_skips_dry_channels():
    net, (L, W) = three_plates()
    h = np.array([1e-6, 3e-6, 0.0])[net.tri_channel]           # plate 2 is dry (h <= h_closed)
    u = 1e-4
    bct = ("flux", "pressure", "closed", "closed", "closed", "closed")
    prob = problem(net, h, bct, (u, 0, 0, 0, 0, 0), h_closed=1e-9)
    load = inflow_vector(net, prob, [L, 2 * W, 8e-5])[0]
    Q = u * 2 * W * 8e-5                                       # superficial velocity over the x = 0 face
    per_plate = [load[np.unique(net.triangles[net.tri_channel == c])].sum() for c in range(3)]
    # plates 0 and 1 share the node at y = W, which receives from both: compare the plate-only nodes
    assert sum(load) == pytest.approx(Q, rel=1e-12, abs=0)
    assert per_plate[2] == 0.0
    shared = np.unique(net.triangles[net.tri_channel == 0]).tolist()
    only0 = [i for i in shared if i not in set(np.unique(net.triangles[net.tri_channel == 1]).tolist())]
    # nodal loads on plate 0 alone: Q * (2 h0 W) / (2 h0 W + 2 h1 W) spread by the edge lengths
    assert load[only0].sum() == pytest.approx(Q * 1 / 4 * (1 - 0.5 / 2), rel=1e-12, abs=0)
    for j in range(1, 6):
        assert not inflow_vector(net, prob, [L, 2 * W, 8e-5])[j].any()
    # a flux face with no wet edge takes nothing (and stays finite)
    dry = problem(net, 0.0, bct, (u, 0, 0, 0, 0, 0), h_closed=1e-9)
    assert not inflow_vector(net, dry, [L, 2 * W, 8e-5])[0].any()


def test_dry_triangles_take_no_part_in_the_operator_or_the_channel_flow():
    net, (L, W) = three_plates()
    h = np.array([1e-6, 3e-6, 0.0])[net.tri_channel]
    prob = problem(net, h, source=2e-7, inv_dt=10.0, h_closed=1e-9)
    K, m, src = operator_parts(net, prob)
    dry_nodes = np.unique(net.triangles[net.tri_channel == 2])
    assert not K[dry_nodes].toarray().any() and not m[dry_nodes].any() and not src[dry_nodes].any()
    area = net.tri_area()
    wet = net.tri_channel < 2
    # lumped compressibility and source: a third of each wet triangle to each of its nodes
    assert m.sum() == pytest.approx((2 * h * area)[wet].sum() * 10.0 / KL, rel=1e-12, abs=0)
    assert src.sum() == pytest.approx(2e-7 * area[wet].sum(), rel=1e-12, abs=0)
    p = net.points[:, 0] * 1e7
    q = channel_fluxes(net, prob, p, 3)
    assert q[2] == 0.0 and q[0] > 0


def test_face_outflow_is_the_squeezed_minus_the_compressed_volume():
    # one open face: by the discrete balance, outflow = -(int s + sum_i m_i (p_i - p_old,i)), with the
    # lumped weights m_i = sum_t 2 h_t A_t / (3 K_l dt) built here independently
    L, W, H = 1e-4, 5e-5, 4e-5
    net = strip(L, W, nx=10, ny=3, H=H)
    rng = np.random.default_rng(2)
    h = rng.uniform(1e-6, 2e-6, len(net.triangles))
    wdot, inv_dt = -3e-7, 50.0
    p_old = rng.normal(0, 1e3, net.n_nodes)
    bct = ("pressure", "closed", "closed", "closed", "closed", "closed")
    prob = problem(net, h, bct, (200.0, 0, 0, 0, 0, 0), source=wdot, inv_dt=inv_dt, p_old=p_old)
    with make_flow_solver("scipy", net, [L, W, H], "direct") as s:
        p = s.solve(prob)
        own = s.last_face_flows
    area = net.tri_area()
    mi = np.zeros(net.n_nodes)
    for t, a, ht in zip(net.triangles, area, h):
        mi[t] += 2 * ht * a / (3 * KL) * inv_dt
    expected = -(wdot * area.sum() + (mi * (p - p_old)).sum())
    out = face_flows(net, prob, p, [L, W, H])
    assert out.shape == (6,) and out[1:].tolist() == [0.0] * 5
    assert out[0] == pytest.approx(expected, rel=1e-9, abs=0)
    assert own == pytest.approx(out, rel=1e-12, abs=0)


def test_floating_wet_clusters_and_untouched_nodes_are_held():
    # plate 0 touches the pressure face x = 0 and shares its edge y = W with plate 1; plate 2 floats
    # (no pressure face, no held node); a dry plate's own nodes are touched by no wet triangle
    net, (L, W) = three_plates(floating=True)
    h = np.array([1e-6, 3e-6, 2e-6])[net.tri_channel]
    bct = ("pressure", "closed", "closed", "closed", "closed", "closed")
    nodes = [set(np.unique(net.triangles[net.tri_channel == c]).tolist()) for c in range(3)]
    floating = np.zeros(net.n_nodes, dtype=bool)
    floating[list(nodes[2])] = True
    assert np.array_equal(isolated_nodes(net, problem(net, h, bct)), floating)
    # a held node anchors the floating plate; a compressible liquid anchors every cluster
    held = np.zeros(net.n_nodes, dtype=bool)
    held[min(nodes[2])] = True
    assert not isolated_nodes(net, problem(net, h, bct, held=held)).any()
    assert not isolated_nodes(net, problem(net, h, bct, inv_dt=1e-3)).any()
    # no pressure face at all: every wet cluster floats (steady)
    assert isolated_nodes(net, problem(net, h)).all()
    # plate 1 dry: only its own nodes (not those shared with plate 0) are untouched, even with inv_dt > 0
    h1 = np.array([1e-6, 0.0, 2e-6])[net.tri_channel]
    own1 = np.zeros(net.n_nodes, dtype=bool)
    own1[list(nodes[1] - nodes[0])] = True
    assert np.array_equal(isolated_nodes(net, problem(net, h1, bct, inv_dt=1e-3, h_closed=1e-9)), own1)
    # h = 0 is dry even with h_closed = 0 (the default): wet means h > h_closed
    assert np.array_equal(isolated_nodes(net, problem(net, h1, bct, inv_dt=1e-3)), own1)


@pytest.mark.parametrize("n, box, seed", [(30, [3e-4, 3.5e-4, 4e-4], 3), (20, [3e-4] * 3, 28)])
def test_network_boundary_edges_and_face_nodes_match_the_voronoi_polygons(n, box, seed):
    # seed 28 has a Voronoi vertex 28 nm from a face (not on it): the face tolerance must be far below that
    ms = solidify(build_case({"geometry": {"n_grains": n, "box": box, "seed": seed}}))
    net, t = ms.network, ms.tess
    tol = 1e-12 * max(box)
    exact = np.zeros_like(net.node_face)
    for ax in range(3):
        exact[:, 2 * ax] = np.abs(net.points[:, ax]) < tol
        exact[:, 2 * ax + 1] = np.abs(net.points[:, ax] - box[ax]) < tol
    assert net.node_face.shape == (net.n_nodes, 6) and np.array_equal(net.node_face, exact)
    # every boundary edge lies on its labelled face, and their count is that of the polygon edges in a face
    for (a, b), lab in zip(net.edges, net.edge_label):
        assert exact[a, lab - 1] and exact[b, lab - 1]
    n_face_edges = 0
    for f in ms.channels.facet:
        poly = list(t.facet_polygons[f])
        for i in range(len(poly)):
            pa, pb = t.vertices[poly[i]], t.vertices[poly[(i + 1) % len(poly)]]
            for ax in range(3):
                for v in (0.0, box[ax]):
                    if abs(pa[ax] - v) < tol and abs(pb[ax] - v) < tol:
                        n_face_edges += 1
    assert len(net.edges) == n_face_edges > 0
    assert set(np.unique(net.edge_label).tolist()) == set(range(1, 7))


def test_problem_input_checks():
    net = strip()
    with pytest.raises(FloatingPointError, match="non-finite values in h"):
        problem(net, np.nan)
    with pytest.raises(ValueError, match="negative channel half-width"):
        problem(net, -1e-6)
    assert problem(net, 0.0).h.dtype == float                 # h = 0 (bridged) is allowed


def test_linear_solver_option_is_used():
    net = strip()
    prob = problem(net, 1e-6, ("pressure", "pressure", "closed", "closed", "closed", "closed"), (1e3, 0, 0, 0, 0, 0))
    with make_flow_solver("scipy", net, [1e-4, 5e-5, 4e-5], "direct") as s:
        pd = s.solve(prob)
        assert s.linear_solver == "direct" and s.last_iterations == 0
    with make_flow_solver("scipy", net, [1e-4, 5e-5, 4e-5], "cg", 1e-12) as s:
        pc = s.solve(prob)
        assert s.rtol == 1e-12 and s.last_iterations > 0
    assert pc == pytest.approx(pd, rel=1e-9, abs=1e-9)
    # "auto" iterates where a face fixes the pressure and factorises a closed network (whose uniform
    # pressure only the compressibility fixes: a CG's backward-error stop cannot see it)
    closed = problem(net, 1e-6, source=1e-9, inv_dt=1.0, p_old=np.full(net.n_nodes, -1e5))
    with make_flow_solver("scipy", net, [1e-4, 5e-5, 4e-5], "auto", 1e-12) as s:
        assert s.solve(prob) == pytest.approx(pd, rel=1e-9, abs=1e-9) and s.last_iterations > 0
        s.last_iterations = -1
        pa = s.solve(closed)
        assert s.last_iterations == -1                      # no CG ran
    with make_flow_solver("scipy", net, [1e-4, 5e-5, 4e-5], "direct") as s:
        assert pa == pytest.approx(s.solve(closed), rel=1e-12)
