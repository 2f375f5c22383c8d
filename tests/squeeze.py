"""Squeeze films on single polygonal facets with exact solutions, for the mesh-convergence tests.

Lubrication on one planar facet, k grad^2 p = s (s = wdot), p = 0 on the polygon's boundary:
- regular hexagon, manufactured solution p = P0 prod_i l_i / a (l_i = a - n_i.(x - c) the distance to
  edge i, a the apothem, n_i the outward normals), which vanishes on every edge; its source
  s = k lap p = k P0 / a^6 sum_{i != j} (n_i . n_j) prod_{m != i, j} l_m (a polynomial of degree 4);
- equilateral triangle, uniform wdot: p = -(wdot / (3 a k)) l_1 l_2 l_3, exact, because
  lap(l_1 l_2 l_3) = sum_{i != j} n_i . n_j l_m = 2 cos(120 deg) sum l_m = -3 a (sum l_m = 3a).
Errors are integrated exactly (collapsed Gauss rule of degree 13 per triangle).
"""
from __future__ import annotations

import numpy as np

from workflow.solidification.gmsh_mesh import mesh_polygons


class Polygon:
    def __init__(self, n_sides: int, R: float, box):
        self.box = np.asarray(box, float)
        self.c = 0.5 * self.box
        self.n = n_sides
        ang = 2 * np.pi * np.arange(n_sides) / n_sides
        self.vertices = self.c + R * np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n_sides)])
        mid = ang + np.pi / n_sides
        self.normals = np.column_stack([np.cos(mid), np.sin(mid), np.zeros(n_sides)])
        self.a = R * np.cos(np.pi / n_sides)                       # apothem
        self.area = 0.5 * n_sides * R ** 2 * np.sin(2 * np.pi / n_sides)

    def ell(self, x):
        """(n_points, n_sides) distances to the edge lines (positive inside)."""
        return self.a - (x - self.c) @ self.normals.T

    def mesh(self, rel_size: float):
        return mesh_polygons(self.vertices, [list(range(self.n))], self.box, rel_size * np.sqrt(self.area))


def hexagon_manufactured(poly: Polygon, P0: float, k: float):
    a = poly.a
    nn = poly.normals @ poly.normals.T

    def p(x):
        return P0 * np.prod(poly.ell(x) / a, axis=1)

    def s(x):
        ell = poly.ell(x)
        out = np.zeros(len(x))
        n = poly.n
        for i in range(n):
            for j in range(n):
                if i != j:
                    rest = np.prod(np.delete(ell, [i, j], axis=1), axis=1)
                    out += nn[i, j] * rest
        return k * P0 / a ** n * out
    return p, s


def triangle_uniform(poly: Polygon, wdot: float, k: float):
    assert poly.n == 3

    def p(x):
        return -(wdot / (3 * poly.a * k)) * np.prod(poly.ell(x), axis=1)

    def s(x):
        return np.full(len(x), wdot)
    return p, s


def triangle_rule(n: int = 7):
    """Barycentric points (m, 3) and weights (m,) on a triangle, weights summing to 1; exact to degree 2n-1."""
    g, w = np.polynomial.legendre.leggauss(n)
    g, w = 0.5 * (g + 1), 0.5 * w
    u, v = np.meshgrid(g, g, indexing="ij")
    wu, wv = np.meshgrid(w, w, indexing="ij")
    xi, eta = u.ravel(), (v * (1 - u)).ravel()
    weight = 2 * (wu * wv * (1 - u)).ravel()
    return np.column_stack([1 - xi - eta, xi, eta]), weight


def quadrature(net):
    """Quadrature points (T, m, 3) of every triangle, their weights times area (T, m), barycentrics (m, 3)."""
    lam, w = triangle_rule()
    x = net.points[net.triangles]                       # (T, 3, 3)
    pts = np.einsum("mk,tkd->tmd", lam, x)
    return pts, w[None, :] * net.tri_area()[:, None], lam


def source_per_triangle(net, s):
    pts, wa, _ = quadrature(net)
    T, m, _ = pts.shape
    return (s(pts.reshape(-1, 3)).reshape(T, m) * wa).sum(axis=1) / net.tri_area()


def boundary_nodes(net) -> np.ndarray:
    """Nodes on mesh edges that belong to one triangle only (the polygon's boundary)."""
    tri = net.triangles
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    out = np.zeros(net.n_nodes, dtype=bool)
    out[uniq[count == 1].ravel()] = True
    return out


def errors(net, p_h, p_exact):
    """(L2 error of the pressure [Pa m], its L2 norm, force error int (p_h - p) dA [N/m^0], exact force)."""
    pts, wa, lam = quadrature(net)
    T, m, _ = pts.shape
    pe = p_exact(pts.reshape(-1, 3)).reshape(T, m)
    ph = p_h[net.triangles] @ lam.T                     # (T, m)
    l2 = np.sqrt(((ph - pe) ** 2 * wa).sum())
    norm = np.sqrt((pe ** 2 * wa).sum())
    F = (pe * wa).sum()
    F_h = (p_h[net.triangles].mean(axis=1) * net.tri_area()).sum()
    return l2, norm, F_h - F, F


def observed_orders(h, err):
    h, err = np.asarray(h, float), np.abs(np.asarray(err, float))
    return np.log(err[:-1] / err[1:]) / np.log(h[:-1] / h[1:])
