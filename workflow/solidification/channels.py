"""Liquid channels from the solidified pyramids, and the triangulated channel network.

Channel width (per interior facet f between grains A and B, facet area A_f):
    2 h_f = (V_l,A + V_l,B) / A_f,      V_l = V_pyramid (1 - f_s,pyramid)       [m]
which conserves the liquid volume exactly. A boundary facet carries a wall film of full width
V_l / A_f (not part of the flow network). Solid-liquid interface area per volume:
    S_s = 2 sum_interior A_f / V_box                                              [1/m]

The network: each interior facet is fan-triangulated from its centroid; Voronoi vertices are shared,
so the facets meeting at a triple line share its nodes (mass is conserved along it by the P1
assembly). Network edges lying on a box face are labelled with the face (1..6 = x_min..z_max). The
network type itself (and its medit writer) is adapters/network.py, read by every solver.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from adapters.network import Network

from .tessellation import Pyramids, Tessellation


@dataclass
class Channels:
    half_width: np.ndarray     # (F_int,) h [m]
    facet: np.ndarray          # (F_int,) index into the tessellation's facets
    wall_film: np.ndarray      # (F_bnd,) full width of boundary films [m]
    wall_facet: np.ndarray     # (F_bnd,)
    liquid_volume: float       # [m3], sum of pyramid liquid volumes
    Ss: float                  # [1/m]


def channel_widths(t: Tessellation, p: Pyramids, pyramid_fs: np.ndarray) -> Channels:
    vl = p.volume * (1.0 - pyramid_fs)
    per_facet = np.bincount(p.facet, weights=vl, minlength=len(t.facet_area))
    inner = np.nonzero(t.interior)[0]
    outer = np.nonzero(~t.interior)[0]
    h = 0.5 * per_facet[inner] / t.facet_area[inner]
    film = per_facet[outer] / t.facet_area[outer]
    Ss = 2.0 * t.facet_area[inner].sum() / float(np.prod(t.box))
    return Channels(h, inner, film, outer, float(vl.sum()), Ss)


def build_network(t: Tessellation, channel_facets: np.ndarray) -> Network:
    nv = len(t.vertices)
    tol = 1e-9 * float(t.box.max())
    tris, owner = [], []
    for ci, f in enumerate(channel_facets):
        poly = t.facet_polygons[f]
        c = nv + ci
        m = len(poly)
        for i in range(m):
            tris.append((c, poly[i], poly[(i + 1) % m]))
            owner.append(ci)
    points = np.vstack([t.vertices, t.facet_centroid[channel_facets]])
    # keep only vertices used by interior facets, renumbered
    tris = np.asarray(tris, dtype=np.int64)
    used = np.unique(tris)
    remap = -np.ones(len(points), dtype=np.int64)
    remap[used] = np.arange(len(used))
    points = points[used]
    tris = remap[tris]
    node_face = np.zeros((len(points), 6), dtype=bool)
    for axis in range(3):
        node_face[:, 2 * axis] = np.abs(points[:, axis]) < tol
        node_face[:, 2 * axis + 1] = np.abs(points[:, axis] - t.box[axis]) < tol
    # boundary edges: polygon edges (triangle edge 1-2) whose two end nodes share a box face
    e = tris[:, 1:3]
    both = node_face[e[:, 0]] & node_face[e[:, 1]]
    on = both.any(axis=1)
    edges = e[on]
    label = np.argmax(both[on], axis=1) + 1
    return Network(points, tris, np.asarray(owner, dtype=np.int64), edges, label.astype(np.int64), node_face)
