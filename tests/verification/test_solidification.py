"""Solidification module: tessellation against an independent construction, micro-segregation limits."""
import numpy as np
import pytest
from scipy.spatial import ConvexHull, HalfspaceIntersection

from workflow.config import build_case
from workflow.solidification import alloy_of, solidify
from workflow.solidification.channels import channel_widths
from workflow.solidification.microsegregation import lever, scheil, solidify_pyramid
from workflow.solidification.tessellation import pyramids, random_nuclei, tessellate

BOX = np.array([3e-4, 4e-4, 5e-4])


@pytest.fixture(scope="module")
def tess():
    return tessellate(random_nuclei(60, BOX, 7), BOX)


@pytest.fixture(scope="module")
def alloy():
    return alloy_of(build_case({})["material"])


def test_grain_volumes_sum_to_the_box(tess):
    # Pyramids tile each cell exactly: the sum is the box volume to round-off.
    assert tess.grain_volume.sum() == pytest.approx(np.prod(BOX), rel=1e-12, abs=0)
    assert np.all(tess.grain_volume > 0)


def test_cells_match_an_independent_halfspace_construction(tess):
    # Each cell rebuilt as the intersection of the bisector half-spaces of all other nuclei and the box
    # (Qhull's halfspace intersection, no mirrors): volumes agree to 1e-9 relative.
    x = tess.nuclei
    for i in range(len(x)):
        hs = []
        for j in range(len(x)):
            if j != i:
                n = x[j] - x[i]
                hs.append(np.r_[n, -n @ (x[i] + x[j]) / 2])
        for ax in range(3):
            e = np.zeros(3)
            e[ax] = 1
            hs.append(np.r_[-e, 0.0])
            hs.append(np.r_[e, -BOX[ax]])
        vol = ConvexHull(HalfspaceIntersection(np.asarray(hs), x[i]).intersections).volume
        assert tess.grain_volume[i] == pytest.approx(vol, rel=1e-9, abs=0)


def test_every_interior_facet_has_two_grains_and_neighbours_are_mutual(tess):
    g = tess.facet_grains[tess.interior]
    assert np.all(g[:, 0] != g[:, 1])
    pairs = {tuple(sorted(p)) for p in g.tolist()}
    assert len(pairs) == len(g)                  # no channel listed twice
    # each boundary facet lies on its box face
    face = tess.boundary_face()
    for f in np.nonzero(~tess.interior)[0]:
        ax, side = divmod(face[f], 2)
        pts = tess.vertices[tess.facet_polygons[f]]
        assert np.allclose(pts[:, ax], 0.0 if side == 0 else BOX[ax], atol=1e-15)
    # facet normals point from grain 0 to grain 1
    for f in np.nonzero(tess.interior)[0][:50]:
        a, b = tess.facet_grains[f]
        assert (tess.nuclei[b] - tess.nuclei[a]) @ tess.facet_normal[f] > 0
    # each grain's facet areas close: sum of A n over the cell surface is zero (outward normals)
    s = np.zeros((tess.n_grains, 3))
    for f, (a, b) in enumerate(tess.facet_grains):
        s[a] += tess.facet_area[f] * tess.facet_normal[f]
        if b >= 0:
            s[b] -= tess.facet_area[f] * tess.facet_normal[f]
    assert np.abs(s).max() < 1e-12 * BOX.max() ** 2


def test_triple_lines_share_nodes():
    case = build_case({"geometry": {"n_grains": 30, "box": BOX.tolist()}})
    net = solidify(case).network
    e = np.sort(np.vstack([net.triangles[:, [1, 2]]]), axis=1)
    _, count = np.unique(e, axis=0, return_counts=True)
    assert count.max() >= 3                      # Voronoi edges are shared by three channels
    assert set(np.unique(net.edge_label)) <= set(range(1, 7))


def test_scheil_limit(alloy):
    # D_s = 0: the shell scheme integrates Scheil's ODE with a second-order (midpoint) rule; 400 steps
    # give < 2e-6 absolute in f_s over the whole range.
    T, fs = solidify_pyramid(alloy, 5e-5, 0.0, 1.0, 400)
    assert np.abs(fs - scheil(alloy, T)).max() < 2e-6
    assert fs[-1] == pytest.approx(1 - (alloy.C_eut / alloy.C0) ** (1 / (alloy.k - 1)), abs=2e-6)


def test_lever_limit(alloy):
    T, fs = solidify_pyramid(alloy, 5e-5, np.inf, 1.0, 100)
    assert np.abs(fs - lever(alloy, T)).max() < 1e-12
    # large finite diffusivity approaches the lever rule (Fourier number ~ 1e3 here)
    T, fs = solidify_pyramid(alloy, 5e-5, 1e-7, 1.0, 400)
    assert np.abs(fs - lever(alloy, T)).max() < 2e-3


def test_back_diffusion_lies_between_the_limits_and_grows_with_fourier_number(alloy):
    T, f_small = solidify_pyramid(alloy, 2e-5, 1e-13, 1.0, 400)
    _, f_big = solidify_pyramid(alloy, 8e-5, 1e-13, 1.0, 400)
    assert np.all(f_small >= scheil(alloy, T) - 1e-6) and np.all(f_small <= lever(alloy, T) + 1e-9)
    assert np.all(f_small >= f_big - 1e-9)       # smaller pyramid = larger D t / H^2 = more back-diffusion
    assert f_small[-1] > f_big[-1] + 1e-3


def test_equal_heights_reach_equal_solid_fraction():
    case = build_case({"geometry": {"n_grains": 30, "box": BOX.tolist()}})
    ms = solidify(case)
    H = ms.pyr.height
    order = np.argsort(H)
    same = np.isclose(H[order][1:], H[order][:-1], rtol=1e-12, atol=0.0)
    # mirror symmetry of boundary cells gives some exactly equal heights; check those and monotonicity
    assert same.sum() > 0
    fs = ms.solid.pyramid_fs[order]
    assert np.all(np.diff(fs) <= 1e-12)          # taller pyramids never more solid
    assert np.all(np.abs(np.diff(fs)[same]) < 1e-12)


@pytest.mark.parametrize("gs", [0.6, 0.94, 0.985])
def test_target_solid_fraction_and_liquid_volume_conservation(gs):
    case = build_case({"geometry": {"n_grains": 40, "box": BOX.tolist()}, "solidification": {"target_gs": gs}})
    ms = solidify(case)
    assert ms.solid.gs == pytest.approx(gs, abs=1e-9)
    ch = ms.channels
    V = np.prod(BOX)
    t = ms.tess
    liquid = (2 * ch.half_width * t.facet_area[ch.facet]).sum() + (ch.wall_film * t.facet_area[ch.wall_facet]).sum()
    assert liquid == pytest.approx(ch.liquid_volume, rel=1e-12, abs=0)
    assert ch.liquid_volume == pytest.approx((1 - gs) * V, rel=1e-9, abs=0)
    assert ch.Ss == pytest.approx(2 * t.facet_area[t.interior].sum() / V)
    assert ms.solid.eutectic == (gs == 0.985)     # Al-2Cu: g_s at T_eut is ~0.98 with back-diffusion


def test_channel_width_formula():
    t = tessellate(random_nuclei(20, BOX, 2), BOX)
    p = pyramids(t)
    fs = np.random.default_rng(0).random(len(p.volume))
    ch = channel_widths(t, p, fs)
    f = ch.facet[0]
    both = p.facet == f
    assert both.sum() == 2
    assert 2 * ch.half_width[0] == pytest.approx((p.volume[both] * (1 - fs[both])).sum() / t.facet_area[f], rel=1e-12, abs=0)
