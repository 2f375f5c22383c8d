"""Voronoi grains of random nuclei in a box, their facets (channels), pyramids and tetrahedra.

Construction: scipy's Voronoi (Qhull) of the N nuclei together with their mirror images across the six
box faces. For a point x in the box, a mirrored nucleus is never nearer than its original, and any point
outside the box is nearer to the mirror across the face it lies beyond, so the cells of the real nuclei
are exactly the box-clipped Voronoi cells. Ridges between two real nuclei are interior facets (liquid
channels); ridges between a nucleus and its own mirror are boundary facets, labelled by box face.

Units: metres. Vertices are merged within 1e-9 of the box size so that triple lines share nodes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Voronoi


@dataclass
class Tessellation:
    box: np.ndarray            # (3,) [m]
    nuclei: np.ndarray         # (N, 3) [m]
    vertices: np.ndarray       # (V, 3) [m], merged
    facet_polygons: list       # per facet: vertex indices in cyclic order
    facet_grains: np.ndarray   # (F, 2) grain ids; second = -1 - face index for boundary facets
    facet_area: np.ndarray     # (F,) [m2]
    facet_normal: np.ndarray   # (F, 3) unit, from grain 0 towards grain 1 (outward for boundary)
    facet_centroid: np.ndarray # (F, 3) [m]
    grain_volume: np.ndarray = field(default=None)   # (N,) [m3]

    @property
    def n_grains(self) -> int:
        return len(self.nuclei)

    @property
    def interior(self) -> np.ndarray:
        return self.facet_grains[:, 1] >= 0

    def boundary_face(self) -> np.ndarray:
        """Box-face index (0..5) of each boundary facet, -1 for interior facets."""
        g1 = self.facet_grains[:, 1]
        return np.where(g1 < 0, -1 - g1, -1)


def random_nuclei(n: int, box, seed: int) -> np.ndarray:
    rng = np.random.Generator(np.random.PCG64(seed))
    return rng.random((n, 3)) * np.asarray(box, float)


def tessellate(nuclei: np.ndarray, box) -> Tessellation:
    box = np.asarray(box, float)
    n = len(nuclei)
    mirrors = []
    for axis in range(3):
        for side in range(2):
            m = nuclei.copy()
            m[:, axis] = -m[:, axis] if side == 0 else 2 * box[axis] - m[:, axis]
            mirrors.append(m)
    pts = np.vstack([nuclei] + mirrors)
    vor = Voronoi(pts, qhull_options="Qbb Qc Qz")
    scale = float(box.max())
    tol = 1e-9 * scale

    # Merge Voronoi vertices that coincide (degenerate cocircular configurations from the mirrors).
    raw = vor.vertices
    key = np.round(raw / (1e3 * tol)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    verts = raw[first]

    polys, grains, areas, normals, cents = [], [], [], [], []
    for (a, b), rv in zip(vor.ridge_points, vor.ridge_vertices):
        if a >= n and b >= n:
            continue
        if a >= n:
            a, b = b, a
        if b >= n:
            face = (b - n) // n
            if b - n - face * n != a:
                continue        # nucleus and another nucleus' mirror: zero-area degenerate ridge
            g1 = -1 - face
        else:
            g1 = b
        if -1 in rv:
            raise RuntimeError("unbounded Voronoi ridge between box nuclei: tessellation failed")
        idx = list(dict.fromkeys(inverse[np.asarray(rv)].tolist()))
        if len(idx) < 3:
            continue
        p = verts[idx]
        nrm = pts[b] - pts[a]
        nrm /= np.linalg.norm(nrm)
        c0 = p.mean(axis=0)
        # order the polygon cyclically around its mean in the facet plane
        u = p[0] - c0
        u -= nrm * (u @ nrm)
        u /= np.linalg.norm(u)
        w = np.cross(nrm, u)
        ang = np.arctan2((p - c0) @ w, (p - c0) @ u)
        order = np.argsort(ang)
        idx = [idx[i] for i in order]
        p = p[order]
        # area and area centroid by fan triangles from c0
        tri_a = 0.5 * np.cross(p - c0, np.roll(p, -1, axis=0) - c0) @ nrm
        area = tri_a.sum()
        if area <= (tol * 1e3) ** 2:
            continue
        tri_c = (c0 + p + np.roll(p, -1, axis=0)) / 3.0
        cent = (tri_a[:, None] * tri_c).sum(axis=0) / area
        polys.append(idx)
        grains.append((a, g1))
        areas.append(area)
        normals.append(nrm)
        cents.append(cent)

    tess = Tessellation(box=box, nuclei=np.asarray(nuclei, float), vertices=verts, facet_polygons=polys,
                        facet_grains=np.asarray(grains, dtype=np.int64), facet_area=np.asarray(areas),
                        facet_normal=np.asarray(normals), facet_centroid=np.asarray(cents))
    _compact_vertices(tess)
    tess.grain_volume = grain_volumes(tess)
    return tess


def _compact_vertices(t: Tessellation) -> None:
    used = np.unique(np.concatenate([np.asarray(p) for p in t.facet_polygons]))
    remap = -np.ones(len(t.vertices), dtype=np.int64)
    remap[used] = np.arange(len(used))
    t.vertices = t.vertices[used]
    t.facet_polygons = [remap[np.asarray(p)].tolist() for p in t.facet_polygons]


@dataclass
class Pyramids:
    """One pyramid per (grain, facet) pair: apex at the nucleus, base on the facet [m, m2, m3]."""
    grain: np.ndarray    # (P,)
    facet: np.ndarray    # (P,)
    height: np.ndarray   # (P,) distance from nucleus to facet plane [m]
    volume: np.ndarray   # (P,) A H / 3 [m3]


def pyramids(t: Tessellation) -> Pyramids:
    g0 = t.facet_grains[:, 0]
    g1 = t.facet_grains[:, 1]
    inner = np.nonzero(g1 >= 0)[0]
    grain = np.concatenate([g0, g1[inner]])
    facet = np.concatenate([np.arange(len(g0)), inner])
    d = t.facet_centroid[facet] - t.nuclei[grain]
    height = np.abs(np.einsum("ij,ij->i", d, t.facet_normal[facet]))
    volume = t.facet_area[facet] * height / 3.0
    return Pyramids(grain, facet, height, volume)


def grain_volumes(t: Tessellation) -> np.ndarray:
    p = pyramids(t)
    return np.bincount(p.grain, weights=p.volume, minlength=t.n_grains)


def tetrahedra(t: Tessellation):
    """Fig. 1(b): each pyramid's base fan-triangulated from the facet centroid.

    Returns points (nuclei, vertices, facet centroids stacked) and tetrahedra (T, 4) with the grain id
    of each; every tetrahedron is (apex, centroid, v_i, v_i+1).
    """
    n, nv = t.n_grains, len(t.vertices)
    points = np.vstack([t.nuclei, t.vertices, t.facet_centroid])
    p = pyramids(t)
    tets, gid = [], []
    for g, f in zip(p.grain, p.facet):
        poly = t.facet_polygons[f]
        c = n + nv + f
        for i in range(len(poly)):
            tets.append((g, c, n + poly[i], n + poly[(i + 1) % len(poly)]))
            gid.append(g)
    tets = np.asarray(tets, dtype=np.int64)
    # orient positively
    a, b, c_, d = (points[tets[:, k]] for k in range(4))
    neg = np.einsum("ij,ij->i", np.cross(b - a, c_ - a), d - a) < 0
    tets[neg, 2], tets[neg, 3] = tets[neg, 3].copy(), tets[neg, 2].copy()
    return points, tets, np.asarray(gid, dtype=np.int64)
