"""The channel network: the triangulated mid-surfaces of the liquid channels, as every module reads it.

The solidification module (workflow/solidification/) builds it; the flow solvers, the failure rule and
the coupling read it. Data (SI units):
    points      (n_nodes, 3) [m]        node coordinates
    triangles   (n_tri, 3)              node ids; P0 data (h, torn, source) live on triangles
    tri_channel (n_tri,)                the channel (interior facet) each triangle belongs to
    edges       (n_bedge, 2)            boundary edges: network edges lying on a box face
    edge_label  (n_bedge,)              1..6 = the face of :data:`FACES` the edge lies on
    node_face   (n_nodes, 6) bool       node lies on box face j
A channel is a planar polygon cut into triangles; channels that meet along a triple line share its
nodes, so mass is conserved along it by a P1 assembly. The box faces are named once here (:data:`FACES`,
index j = 2 axis + (0 at the coordinate 0, 1 at L_axis)); medit files label edges with j + 1.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FACES = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
FACE_INDEX = {name: j for j, name in enumerate(FACES)}


@dataclass
class Network:
    """Triangulated mid-surfaces of the interior channels (a non-manifold surface mesh)."""
    points: np.ndarray         # (n_nodes, 3) [m]
    triangles: np.ndarray      # (n_tri, 3) node ids
    tri_channel: np.ndarray    # (n_tri,) channel index (position in Channels.facet)
    edges: np.ndarray          # (n_bedge, 2) boundary edges (on a box face)
    edge_label: np.ndarray     # (n_bedge,) 1..6 = x_min, x_max, y_min, y_max, z_min, z_max
    node_face: np.ndarray      # (n_nodes, 6) bool: node lies on box face j
    # what is derived from the geometry once (see :meth:`derived`); not part of the network's identity
    _derived: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def n_nodes(self) -> int:
        return len(self.points)

    def tri_area(self) -> np.ndarray:
        """Area of each triangle [m2]."""
        a, b, c = (self.points[self.triangles[:, k]] for k in range(3))
        return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)

    def derived(self, key: str, build):
        """``build(self)`` computed on the first call for ``key`` and kept: geometry that solvers need
        many times (the edge owners here, the P1 stiffness pattern of adapters/flow/base.py)."""
        if key not in self._derived:
            self._derived[key] = build(self)
        return self._derived[key]

    def edge_owner(self) -> np.ndarray:
        """Index of the (single) network triangle that has each boundary edge."""
        return self.derived("edge_owner", _edge_owner)

    def edges_on(self, face: str) -> np.ndarray:
        """Mask of the boundary edges lying on the box face ``face`` (a name of :data:`FACES`)."""
        return self.edge_label == FACE_INDEX[face] + 1


def _edge_owner(net: Network) -> np.ndarray:
    tri = net.triangles
    key = {}
    for r in range(3):
        a, b = tri[:, (r + 1) % 3], tri[:, (r + 2) % 3]
        for t, pair in enumerate(zip(np.minimum(a, b).tolist(), np.maximum(a, b).tolist())):
            key.setdefault(pair, t)
    e = np.sort(net.edges, axis=1)
    return np.array([key[(a, b)] for a, b in e.tolist()], dtype=np.int64)


def write_medit(net: Network, path) -> None:
    """medit .mesh (MeshVersionFormatted 2, Dimension 3) with Vertices, Triangles (label: channel + 1)
    and Edges (label: face + 1), as FreeFEM reads it."""
    with open(path, "w") as fh:
        fh.write("MeshVersionFormatted 2\nDimension 3\n")
        fh.write(f"Vertices\n{net.n_nodes}\n")
        np.savetxt(fh, np.column_stack([net.points, np.zeros(net.n_nodes)]), fmt="%.17g %.17g %.17g %d")
        fh.write(f"Triangles\n{len(net.triangles)}\n")
        np.savetxt(fh, np.column_stack([net.triangles + 1, net.tri_channel + 1]), fmt="%d")
        fh.write(f"Edges\n{len(net.edges)}\n")
        np.savetxt(fh, np.column_stack([net.edges + 1, net.edge_label]), fmt="%d")
        fh.write("End\n")
