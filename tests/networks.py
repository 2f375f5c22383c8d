"""Hand-made channel networks with exact answers (planar strips, crosses, Y junctions)."""
from __future__ import annotations

import numpy as np

from adapters.network import Network


def plate(origin, u, v, nu, nv):
    """Structured triangulation of the parallelogram origin + s u + t v, s, t in [0, 1]."""
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    pts = origin + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    tris = []
    for i in range(nu):
        for j in range(nv):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            tris += [(a, b, c), (a, c, d)]
    return pts, np.asarray(tris)


def merge(plates, tol=1e-12):
    """Join plates into one network, merging coincident nodes (shared lines share nodes)."""
    pts = np.vstack([p for p, _ in plates])
    tris, owner, off = [], [], 0
    for k, (p, t) in enumerate(plates):
        tris.append(t + off)
        owner.append(np.full(len(t), k))
        off += len(p)
    key = np.round(pts / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    return pts[first], inv[np.vstack(tris)], np.concatenate(owner)


def network(points, triangles, owner, box):
    box = np.asarray(box, float)
    tol = 1e-12
    node_face = np.zeros((len(points), 6), dtype=bool)
    for ax in range(3):
        node_face[:, 2 * ax] = np.abs(points[:, ax]) < tol
        node_face[:, 2 * ax + 1] = np.abs(points[:, ax] - box[ax]) < tol
    # boundary edges: triangle edges with both ends on one box face, each listed once
    seen, edges, labels = set(), [], []
    for t in triangles:
        for r in range(3):
            a, b = int(t[(r + 1) % 3]), int(t[(r + 2) % 3])
            both = node_face[a] & node_face[b]
            if both.any() and (min(a, b), max(a, b)) not in seen:
                seen.add((min(a, b), max(a, b)))
                edges.append((a, b))
                labels.append(int(np.argmax(both)) + 1)
    tri = triangles
    return Network(points, tri, owner, np.asarray(edges, dtype=np.int64).reshape(-1, 2),
                   np.asarray(labels, dtype=np.int64), node_face)


def strip(L=1e-4, W=5e-5, nx=20, ny=4, zc=2e-5, H=4e-5):
    """A planar channel z = zc spanning x in [0, L], y in [0, W], in a box L x W x H."""
    p, t = plate(np.array([0, 0, zc]), np.array([L, 0, 0]), np.array([0, W, 0]), nx, ny)
    return network(p, t, np.zeros(len(t), dtype=np.int64), [L, W, H])
