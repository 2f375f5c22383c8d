"""A refinable channel-network mesh: the interior Voronoi facets meshed by gmsh (Python API, headless).

The network of :mod:`.channels` fans each facet from its centroid: one triangle per facet edge, the
coarsest mesh P1 can have. Here every channel facet becomes a plane surface of gmsh's built-in kernel
bounded by its polygon; every Voronoi edge is ONE gmsh curve shared by all the facets meeting on it (a
triple line: three channels; a box-face edge: one), so its mesh nodes are shared and the surface mesh
is conforming across triple lines, exactly as the fan mesh is. Element size, uniform:

    h_mesh = flow.mesh_size * mean_f sqrt(A_f)      [m], over the channel facets f

(gmsh grades down to the length of edges shorter than h_mesh). P1 convergence on this family is
O(h^2) in L2 for the pressure and for the force int p dA (tests/test_mesh_convergence.py).

Carried over: per triangle the channel index (its facet's position in ``Channels.facet``), so widths
stay per facet (h_t = h of its channel) and channel means are area averages over its triangles; box-face
labels 1..6 (x_min..z_max) on the mesh edges of Voronoi edges whose two ends lie on one box face;
``node_face`` from the node coordinates, with the tolerance of :func:`.channels.build_network`.
Geometry is meshed in coordinates scaled by the largest box edge (O(1) numbers for gmsh's
tolerances) and scaled back; Voronoi vertices keep their exact coordinates.
"""
from __future__ import annotations

import numpy as np

from adapters.network import Network


def mean_facet_size(t, channel_facets) -> float:
    """mean_f sqrt(A_f) over the channel facets [m]: the length flow.mesh_size is relative to."""
    return float(np.sqrt(t.facet_area[channel_facets]).mean())


def build_refined_network(t, channel_facets, mesh_size: float) -> Network:
    """The channel facets of tessellation ``t`` meshed by gmsh at h = mesh_size * mean sqrt(A_f)."""
    polys = [t.facet_polygons[f] for f in channel_facets]
    return mesh_polygons(t.vertices, polys, t.box, mesh_size * mean_facet_size(t, channel_facets))


def mesh_polygons(vertices, polygons, box, h: float, threads: int = 1) -> Network:
    """Conforming triangulation of planar polygons (vertex indices in cyclic order) sharing vertices and
    edges; triangle k belongs to polygon ``tri_channel[k]``. h [m] is the target element size."""
    import gmsh

    vertices = np.asarray(vertices, float)
    box = np.asarray(box, float)
    scale = float(box.max())
    tol = 1e-9 * scale
    used = np.unique(np.concatenate([np.asarray(p, dtype=np.int64) for p in polygons]))
    # unique undirected edges; curve tag e + 1 runs from edge_ab[e, 0] to edge_ab[e, 1]
    pairs = np.concatenate([np.column_stack([p, np.roll(p, -1)]) for p in (np.asarray(q, dtype=np.int64) for q in polygons)])
    key = np.sort(pairs, axis=1)
    edge_ab, edge_of = np.unique(key, axis=0, return_inverse=True)
    edge_of = edge_of.reshape(-1)
    sign = np.where(pairs[:, 0] == edge_ab[edge_of, 0], 1, -1)

    if gmsh.isInitialized():
        gmsh.finalize()
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.option.setNumber("General.NumThreads", threads)
        gmsh.option.setNumber("Geometry.AutoCoherence", 0)     # never merge our (already merged) points
        gmsh.option.setNumber("Mesh.MeshSizeMax", h / scale)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.option.setNumber("Mesh.Algorithm", 6)             # Frontal-Delaunay
        gmsh.option.setNumber("Mesh.ElementOrder", 1)
        gmsh.model.add("channels")
        geo = gmsh.model.geo
        xs = vertices / scale
        for v in used.tolist():
            geo.addPoint(*xs[v], h / scale, tag=v + 1)
        for e, (a, b) in enumerate(edge_ab.tolist()):
            geo.addLine(a + 1, b + 1, tag=e + 1)
        start = 0
        for ci, p in enumerate(polygons):
            m = len(p)
            loop = (sign[start:start + m] * (edge_of[start:start + m] + 1)).tolist()
            start += m
            geo.addCurveLoop(loop, tag=ci + 1)
            geo.addPlaneSurface([ci + 1], tag=ci + 1)
        geo.synchronize()
        gmsh.model.mesh.generate(2)
        node_tags, coords, _ = gmsh.model.mesh.getNodes()
        node_tags = np.asarray(node_tags, dtype=np.int64)
        coords = np.asarray(coords).reshape(-1, 3) * scale
        index = -np.ones(int(node_tags.max()) + 1, dtype=np.int64)
        index[node_tags] = np.arange(len(node_tags))
        # the nodes on Voronoi vertices get the exact vertex coordinates back
        for v in used.tolist():
            nt, _, _ = gmsh.model.mesh.getNodes(0, v + 1)
            coords[index[int(nt[0])]] = vertices[v]
        tris, owner = [], []
        for ci in range(len(polygons)):
            _, enodes = gmsh.model.mesh.getElementsByType(2, ci + 1)
            tri = index[np.asarray(enodes, dtype=np.int64).reshape(-1, 3)]
            if len(tri) == 0:
                raise RuntimeError(f"gmsh produced no triangle for channel polygon {ci}")
            tris.append(tri)
            owner.append(np.full(len(tri), ci, dtype=np.int64))
        # box-face labels: Voronoi edges whose two ends share a box face lie on it (a convex facet meets
        # a box-face plane in one segment at most)
        vface = np.zeros((len(vertices), 6), dtype=bool)
        for axis in range(3):
            vface[:, 2 * axis] = np.abs(vertices[:, axis]) < tol
            vface[:, 2 * axis + 1] = np.abs(vertices[:, axis] - box[axis]) < tol
        both = vface[edge_ab[:, 0]] & vface[edge_ab[:, 1]]
        edges, labels = [], []
        for e in np.nonzero(both.any(axis=1))[0].tolist():
            _, enodes = gmsh.model.mesh.getElementsByType(1, e + 1)
            seg = index[np.asarray(enodes, dtype=np.int64).reshape(-1, 2)]
            edges.append(seg)
            labels.append(np.full(len(seg), int(np.argmax(both[e])) + 1, dtype=np.int64))
    finally:
        gmsh.finalize()
    tris = np.concatenate(tris)
    # drop nodes no triangle uses (none expected) and renumber
    keep = np.unique(tris)
    remap = -np.ones(len(coords), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    points = coords[keep]
    tris = remap[tris]
    edges = remap[np.concatenate(edges)] if edges else np.zeros((0, 2), dtype=np.int64)
    labels = np.concatenate(labels) if labels else np.zeros(0, dtype=np.int64)
    node_face = np.zeros((len(points), 6), dtype=bool)
    for axis in range(3):
        node_face[:, 2 * axis] = np.abs(points[:, axis]) < tol
        node_face[:, 2 * axis + 1] = np.abs(points[:, axis] - box[axis]) < tol
    return Network(points, tris, np.concatenate(owner), edges, labels, node_face)
