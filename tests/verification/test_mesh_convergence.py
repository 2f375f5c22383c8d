"""The gmsh channel-network mesh (flow.mesh_size): structure, and convergence of the flow on it.

Exact answers: squeeze films on single facets (tests/squeeze.py: a manufactured solution on a regular
hexagon, the exact uniform-wdot solution on an equilateral triangle), both flow solvers. Networks
(small only; the 1000-grain RVE is in `python -m benchmarks mesh`): the permeability and one coupled
increment on three refinements, with the observed order and a Richardson estimate.
"""
import numpy as np
import pytest

from adapters.failure import channel_graph
from adapters.flow import FlowProblem, isolated_nodes, make_flow_solver
from workflow.config import CaseError, build_case, load_case
from workflow.convergence import increment_study, permeability_study, richardson
from workflow.solidification import solidify
from workflow.solidification.channels import build_network
from workflow.solidification.gmsh_mesh import build_refined_network

from ..squeeze import (Polygon, boundary_nodes, errors, hexagon_manufactured, observed_orders, source_per_triangle,
                      triangle_uniform)

MU, KL = 1.3e-3, 4.5e10
SOLVERS = [pytest.param("scipy", id="scipy"), pytest.param("freefem", id="freefem", marks=pytest.mark.freefem)]
QUIET = lambda row: None  # noqa: E731


@pytest.fixture(scope="module")
def voronoi():
    case = build_case({"geometry": {"n_grains": 30, "box": [3e-4] * 3, "seed": 2}})
    ms = solidify(case)
    return ms, build_refined_network(ms.tess, ms.channels.facet, 0.4)


def _edge_use(net):
    tri = net.triangles
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    ch = np.tile(net.tri_channel, 3)
    return e, ch


def test_refined_network_keeps_the_facets_channels_and_labels(voronoi):
    ms, net = voronoi
    fan = ms.network
    C = len(ms.channels.half_width)
    assert net.n_nodes > 3 * fan.n_nodes
    # each channel's triangles tile its facet: areas to 1e-9 (facets are planar to the vertex merge)
    area = np.bincount(net.tri_channel, weights=net.tri_area(), minlength=C)
    assert area == pytest.approx(ms.tess.facet_area[ms.channels.facet], rel=1e-9)
    assert net.tri_area().min() > 0
    e, ch = _edge_use(net)
    uniq, inv, count = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    # each channel is one disk (V - E + F = 1): no holes, no split pieces
    for c in range(C):
        sel = net.tri_channel == c
        ec = np.unique(inv[np.tile(sel, 3)])
        vc = np.unique(net.triangles[sel])
        assert len(vc) - len(ec) + sel.sum() == 1
    # conforming: an edge used once lies on a box face (and is a labelled edge), an edge used twice is
    # inside one facet, an edge used 3+ times is on a triple line and its triangles are all different
    # channels; a non-conforming triple line would leave edges used once inside the box
    once = uniq[count == 1]
    labelled = np.sort(net.edges, axis=1)
    assert len(once) == len(labelled)
    assert set(map(tuple, once.tolist())) == set(map(tuple, labelled.tolist()))
    for k in np.nonzero(count >= 3)[0][:2000]:
        assert len(np.unique(ch[inv == k])) == count[k]
    for k in np.nonzero(count == 2)[0][:2000]:
        assert len(np.unique(ch[inv == k])) == 1
    # labels: same total edge length on every face as the fan network; node_face consistent with them
    for j in range(6):
        for n_ in (net, fan):
            sel = n_.edge_label == j + 1
            assert n_.node_face[n_.edges[sel].ravel(), j].all()
        lf = lambda n_: np.linalg.norm(np.diff(n_.points[n_.edges[n_.edge_label == j + 1]], axis=1), axis=2).sum()  # noqa: E731
        assert lf(net) == pytest.approx(lf(fan), rel=1e-12)
    # the failure graph sees the same channels: same adjacency, same channels on free faces
    faces = ["x_min", "y_max", "z_max"]
    g1, g0 = channel_graph(net, C, faces), channel_graph(fan, C, faces)
    assert (g1.adjacency != g0.adjacency).nnz == 0
    assert (g1.on_free_face == g0.on_free_face).all()


def test_channel_means_are_area_averages_over_the_refined_triangles(voronoi):
    # adapters/flow/participant.py: P @ p is exact for a P1 field; a linear field's mean over a planar
    # facet is its value at the facet's area centroid (1e-9: facets planar to the vertex merge)
    from adapters.flow.participant import channel_mean_operator
    ms, net = voronoi
    g = np.array([2e6, -1e6, 3e6])
    P = channel_mean_operator(net, len(ms.channels.half_width))
    assert P @ (net.points @ g) == pytest.approx(ms.tess.facet_centroid[ms.channels.facet] @ g,
                                                 abs=1e-9 * np.abs(net.points @ g).max())


def test_default_is_the_fan_and_bad_sizes_are_refused():
    case = build_case({"geometry": {"n_grains": 12, "box": [2e-4] * 3}})
    assert case["flow"]["mesh_size"] == 0.0
    ms = solidify(case)
    fan = build_network(ms.tess, ms.channels.facet)
    assert ms.network.n_nodes == fan.n_nodes and np.array_equal(ms.network.triangles, fan.triangles)
    ms2 = solidify(build_case({"geometry": {"n_grains": 12, "box": [2e-4] * 3}}, ["flow.mesh_size=0.5"]))
    assert ms2.network.n_nodes > fan.n_nodes
    with pytest.raises(CaseError, match=r"^flow\.mesh_size = 0\.01: allowed 0"):
        build_case({}, ["flow.mesh_size=0.01"])
    with pytest.raises(CaseError, match=r"flow\.mesh_size = -1"):
        build_case({}, ["flow.mesh_size=-1"])


@pytest.mark.freefem
def test_freefem_agrees_with_scipy_on_a_refined_network(voronoi):
    # the medit writer and the FreeFEM script take the refined mesh unchanged: random per-channel h,
    # sources, compressibility, torn channels, flux and pressure faces; 1e-8 as on the fan network
    ms, net = voronoi
    rng = np.random.default_rng(4)
    C = len(ms.channels.half_width)
    h = (rng.uniform(0.2e-6, 3e-6, C) * (rng.random(C) > 0.05))[net.tri_channel]
    prob = FlowProblem(h=h, source=rng.normal(0, 1e-6, C)[net.tri_channel], p_old=np.zeros(net.n_nodes), mu=MU,
                       K_l=KL, inv_dt=50.0, bc_type=("closed", "flux", "closed", "pressure", "closed", "closed"),
                       bc_value=(0, 1e-4, 0, -2e3, 0, 0), torn=(rng.random(C) < 0.05)[net.tri_channel])
    prob.held = isolated_nodes(net, prob)
    box = [3e-4] * 3
    with make_flow_solver("scipy", net, box, "direct") as s:
        ref = s.solve(prob)
    with make_flow_solver("freefem", net, box, "cg", 1e-13) as s:
        p = s.solve(prob)
    assert np.abs(p - ref).max() <= 1e-8 * np.abs(ref).max()


def _squeeze_errors(solver, poly, p_exact, source, h, rel_sizes):
    k = 2 * h ** 3 / (3 * MU)
    out = []
    for rel in rel_sizes:
        net = poly.mesh(rel)
        prob = FlowProblem(h=np.full(len(net.triangles), h), source=source_per_triangle(net, source),
                           p_old=np.zeros(net.n_nodes), mu=MU, K_l=KL, inv_dt=0.0, bc_type=("closed",) * 6,
                           bc_value=(0.0,) * 6, held=boundary_nodes(net), held_value=np.zeros(net.n_nodes))
        with make_flow_solver(solver, net, poly.box, "direct") as s:
            p = s.solve(prob)
        l2, norm, dF, F = errors(net, p, p_exact)
        out.append((np.sqrt(net.tri_area().mean()), l2 / norm, dF / F))
    assert k > 0
    return np.array(out)


RELS = (0.4, 0.2, 0.1, 0.05)


@pytest.mark.parametrize("solver", SOLVERS)
def test_squeeze_film_on_a_hexagonal_facet_converges_at_second_order(solver):
    # manufactured solution (tests/squeeze.py), p = 0 on the six edges; P1 on a convex polygon: the L2
    # error of p and the force error are O(h^2). Measured orders 1.89, 1.97, 1.99 (L2) and 1.88, 1.96,
    # 1.99 (force) on these non-nested gmsh meshes: the last two must lie within 0.15 of 2, and the
    # errors at the finest mesh (h = sqrt(A)/20) below 1% (measured 0.60% and 0.51%).
    h = 1e-6
    poly = Polygon(6, 5e-5, [3e-4] * 3)
    p, s = hexagon_manufactured(poly, 1e4, 2 * h ** 3 / (3 * MU))
    r = _squeeze_errors(solver, poly, p, s, h, RELS)
    o_l2, o_f = observed_orders(r[:, 0], r[:, 1]), observed_orders(r[:, 0], r[:, 2])
    assert np.all(np.abs(o_l2[1:] - 2) < 0.15), o_l2
    assert np.all(np.abs(o_f[1:] - 2) < 0.15), o_f
    assert r[-1, 1] < 1e-2 and abs(r[-1, 2]) < 1e-2


@pytest.mark.parametrize("solver", SOLVERS)
def test_uniform_squeeze_film_on_a_triangular_facet_converges_to_the_exact_solution(solver):
    # uniform wdot, exact p = -(wdot / 3 a k) l1 l2 l3 on an equilateral facet; orders measured 1.97,
    # 1.99, 2.00 (L2) and 1.94, 1.99, 2.00 (force): within 0.1 of 2 on the last two; finest < 1%
    h = 1e-6
    poly = Polygon(3, 5e-5, [3e-4] * 3)
    p, s = triangle_uniform(poly, -1e-6, 2 * h ** 3 / (3 * MU))
    r = _squeeze_errors(solver, poly, p, s, h, RELS)
    o_l2, o_f = observed_orders(r[:, 0], r[:, 1]), observed_orders(r[:, 0], r[:, 2])
    assert np.all(np.abs(o_l2[1:] - 2) < 0.1), o_l2
    assert np.all(np.abs(o_f[1:] - 2) < 0.1), o_f
    assert r[-1, 1] < 1e-2 and abs(r[-1, 2]) < 1e-2


def test_richardson_recovers_a_known_limit():
    # f = 3 + 0.7 h^1.5 at h = 0.5, 0.25, 0.125: order 1.5 and the limit 3 to round-off
    f = [3 + 0.7 * h ** 1.5 for h in (0.5, 0.25, 0.125)]
    order, f_inf = richardson(f)
    assert order == pytest.approx(1.5, rel=1e-12) and f_inf == pytest.approx(3.0, rel=1e-12)
    assert np.isnan(richardson([1.0, 2.0, 1.5])[0])


def test_permeability_of_a_small_network_converges_from_above():
    # smoke network (40 grains), g_s 0.9. P1 is a conforming subspace and the flux face's load and p1 are
    # the same functional on every mesh, so the discrete energy bound gives p1_h <= p1 and K_h >= K on
    # every mesh (fan included): each value must lie above the Richardson estimate. Observed order
    # measured 1.2 (singular gradients where triple lines meet): required between 0.8 and 2.2.
    case = load_case("smoke", ["flow.solver=scipy", "flow.linear_solver=direct"])
    res = permeability_study(case, [0, 0.5, 0.25, 0.125], [0.9], ("scipy",), log=QUIET)
    fit, = res["fits"]
    assert 0.8 < fit["observed_order"] < 2.2, fit
    values = [r["permeability_m2"] for r in res["rows"]]
    assert all(v > fit["richardson"] for v in values)
    assert abs(fit["finest_rel_error"]) < 5e-3
    assert fit["fan_rel_error"] > 10 * fit["finest_rel_error"] > 0


@pytest.mark.parametrize("gs", [0.6, 0.98])
def test_permeability_bound_holds_at_other_solid_fractions(gs):
    # the same bound at the ends of the g_s range (measured fan errors on this network: 7% and 30%)
    case = load_case("smoke", ["flow.solver=scipy", "flow.linear_solver=direct"])
    res = permeability_study(case, [0, 0.5, 0.25, 0.125], [gs], ("scipy",), log=QUIET)
    fit, = res["fits"]
    assert 0.8 < fit["observed_order"] < 2.2, fit
    assert all(r["permeability_m2"] > fit["richardson"] for r in res["rows"])


def test_a_coupled_increment_runs_and_converges_on_refined_networks():
    # 40-grain tensile increment, reference mechanics + scipy flow, coupling converged far below the
    # mesh error. The minimum cluster-channel pressure converges (order measured ~1.5 on gs094); the
    # mean is set by the volume balance (compressibility and mechanics), mesh-independent to 1e-5.
    case = load_case("gs094", ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4",
                               "mechanics.solver=reference", "flow.solver=scipy", "coupling.rel_tol=1e-10",
                               "coupling.abs_tol=1e-4"])
    res = increment_study(case, [0, 0.5, 0.25, 0.125], log=QUIET)
    fits = {f["quantity"]: f for f in res["fits"]}
    rows = res["rows"]
    assert all(r["iterations"] < case["coupling"]["max_iterations"] for r in rows)
    assert rows[-1]["n_nodes"] > 10 * rows[0]["n_nodes"]
    pmin = fits["p_min_Pa"]
    assert 0.8 < pmin["observed_order"] < 3.0, pmin
    assert abs(pmin["finest_rel_error"]) < abs(pmin["fan_rel_error"])
    pm = [r["p_mean_Pa"] for r in rows]
    assert np.ptp(pm) < 1e-4 * abs(np.mean(pm))
