"""Bonded grain model: each grain a cluster of sub-particles (the deformable-particle DEM proper).

Sub-particles: the centres of a cubic lattice filling the box (spacing s_x, s_y, s_z close to
(V_grain,mean / n_sub)^(1/3), a whole number of cells per edge), each given to the grain of the
nearest nucleus, so the clusters tile the box exactly as the Voronoi cells do (to lattice
resolution). A sub-particle u has volume s_x s_y s_z, translations only (its rotation is carried by
its neighbours' relative translations).
- bonds (inside a grain): between axial lattice neighbours, k_n = E A_perp / s_axis and
  k_s = G A_perp / s_axis with G = E / (2 (1 + nu)); a simple cubic lattice of axial springs has
  Young's modulus exactly E along each axis (tested) and G in shear; the bonds relax by Ludwik's law
  (n = 0) at the end of each increment, so the grain is elasto-viscoplastic as in the paper;
- channel members (between sub-particles of two grains): lattice neighbours (axial, face and body
  diagonals) of different grains whose centre line lies within 60 degrees of the facet normal; each
  carries A_f / n_f of its facet f: the same normal member (no tension, gap 2 h_f, k_n = E A / d),
  shear member (E_c A / (2 h)) and pressure force -(p - p_a) A n as a lumped channel. A facet no
  lattice pair crosses gets one member between the sub-particles of its two grains nearest to its
  centroid, so every channel of the tessellation is resolved;
- channel width: the mean over its members of 2 h_f + (u_b - u_a) . n_f;
- supports act on the outer lattice layers, whose centres lie s/2 inside the faces: the pulled layer
  moves at strain_rate (L - s), so that the strain is that of the lattice between the supports.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .base import MechScene, MechState, supports, von_mises
from .yade import YadeMechanics

AXIAL = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
OFFSETS = AXIAL + [(1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
                   (1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1)]


def bond_stiffness(s: np.ndarray, axis: int, E: float, nu: float) -> tuple[float, float, float]:
    """(k_n, k_s, A_perp) of an axial bond of a lattice with spacings s [m]: E A_perp / s_axis,
    G A_perp / s_axis and its cross-section (for the Ludwik relaxation of the bond)."""
    perp = float(np.prod(np.delete(s, axis)))
    return E * perp / s[axis], E / (2 * (1 + nu)) * perp / s[axis], perp


def build_units(mechanics, material, box, ms, n_sub: int):
    """The bonded scene of ``ms`` in ``box`` [m], its sub-particles' grains, the channel of each member,
    the bonds and their (k_n, k_s, A_perp)."""
    t = ms.tess
    box = np.asarray(box, float)
    s0 = (t.grain_volume.mean() / n_sub) ** (1 / 3)
    n = np.maximum(1, np.round(box / s0).astype(int))
    s = box / n
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n], indexing="ij"), axis=-1).reshape(-1, 3)
    pos = (idx + 0.5) * s
    grain = cKDTree(t.nuclei).query(pos)[1]
    lin = -np.ones(tuple(n), dtype=np.int64)
    lin[tuple(idx.T)] = np.arange(len(idx))
    # facets by grain pair
    inner = ms.channels.facet
    key = {}
    for c, f in enumerate(inner):
        a, b = t.facet_grains[f]
        key[(min(a, b), max(a, b))] = c
    bonds, bond_k, pairs, pair_ch = [], [], [], []
    E, nu = material.E, material.nu
    for off in OFFSETS:
        o = np.array(off)
        lo = np.maximum(0, -o)
        hi = n - np.maximum(0, o)
        sl_a = tuple(slice(lo[k], hi[k]) for k in range(3))
        sl_b = tuple(slice(lo[k] + o[k], hi[k] + o[k]) for k in range(3))
        ua, ub = lin[sl_a].ravel(), lin[sl_b].ravel()
        same = grain[ua] == grain[ub]
        if off in AXIAL:
            k = bond_stiffness(s, AXIAL.index(off), E, nu)
            for u, v in zip(ua[same], ub[same]):
                bonds.append((u, v))
                bond_k.append(k)
        for u, v in zip(ua[~same], ub[~same]):
            c = key.get((min(grain[u], grain[v]), max(grain[u], grain[v])))
            if c is None:
                continue            # lattice neighbours of grains that share no facet
            pairs.append((u, v))
            pair_ch.append(c)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    pair_ch = np.asarray(pair_ch, dtype=np.int64)
    # orient each member from the facet's grain 0 to grain 1 and keep those near the facet normal
    nf = t.facet_normal[inner[pair_ch]]
    g0 = t.facet_grains[inner[pair_ch], 0]
    swap = grain[pairs[:, 0]] != g0
    pairs[swap] = pairs[swap][:, ::-1]
    line = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    cosang = np.einsum("ij,ij->i", line, nf) / np.linalg.norm(line, axis=1)
    keep = cosang >= 0.5
    pairs, pair_ch = pairs[keep], pair_ch[keep]
    # channels no lattice pair crosses: the nearest sub-particles of the two grains
    missing = np.setdiff1d(np.arange(len(inner)), pair_ch)
    extra = []
    for c in missing:
        f = inner[c]
        a, b = t.facet_grains[f]
        ca = np.nonzero(grain == a)[0]
        cb = np.nonzero(grain == b)[0]
        if len(ca) == 0 or len(cb) == 0:
            raise ValueError(f"mechanics.sub_particles = {n_sub}: grain {a if len(ca) == 0 else b} has no "
                             f"sub-particle; use more sub-particles per grain")
        x = t.facet_centroid[f]
        extra.append((ca[np.argmin(np.linalg.norm(pos[ca] - x, axis=1))],
                      cb[np.argmin(np.linalg.norm(pos[cb] - x, axis=1))]))
        pair_ch = np.append(pair_ch, c)
    if extra:
        pairs = np.vstack([pairs, np.asarray(extra, dtype=np.int64)])
    count = np.bincount(pair_ch, minlength=len(inner))
    A = t.facet_area[inner[pair_ch]] / count[pair_ch]
    # supports: the outer lattice layer on each face
    on_face = np.zeros((len(pos), 6), dtype=bool)
    for ax in range(3):
        on_face[:, 2 * ax] = idx[:, ax] == 0
        on_face[:, 2 * ax + 1] = idx[:, ax] == n[ax] - 1
    # the outer layers are held at their centres: the deforming length is L - s (so that the RVE strain is
    # the strain of the lattice between the supports); a sub-particle has no rotations
    blocked, _, vimp, pulled = supports(on_face, mechanics, box - s)
    scene = MechScene(pos=pos, vol=np.full(len(pos), np.prod(s)), pairs=pairs, area=A,
                      normal=t.facet_normal[inner[pair_ch]], centroid=0.5 * (pos[pairs[:, 0]] + pos[pairs[:, 1]]),
                      h0=ms.channels.half_width[pair_ch], blocked=blocked, blocked_rot=np.ones((len(pos), 3), bool),
                      vimp=vimp, on_face=on_face, box=box, pulled_face=pulled)
    return scene, grain, pair_ch, np.asarray(bonds, dtype=np.int64).reshape(-1, 2), np.asarray(bond_k).reshape(-1, 3)


class BondedYadeMechanics(YadeMechanics):
    name = "yade-bonded"

    def __init__(self, mechanics, material, box, ms, h_min, viscoplastic=True, *, dt_step, damping, mass_factor,
                 dt_inc=None):
        scene, self.unit_grain, self.pair_channel, self.bonds, bond_k = build_units(mechanics, material, box, ms,
                                                                                   mechanics.sub_particles)
        self.channels_count = len(ms.channels.half_width)
        self.n_grains_ = ms.tess.n_grains
        self.nuclei = ms.tess.nuclei
        super().__init__(scene, material, h_min, viscoplastic, dt_step=dt_step, damping=damping,
                         mass_factor=mass_factor, extra=(self.bonds, bond_k), dt_inc=dt_inc)

    def _per_channel(self, v, how="mean"):
        C = self.channels_count
        if how == "max":
            out = np.zeros(C)
            np.maximum.at(out, self.pair_channel, v)
            return out
        s = np.bincount(self.pair_channel, weights=v, minlength=C)
        return s / np.bincount(self.pair_channel, minlength=C) if how == "mean" else s

    def advance(self, p_rel, torn, dt, relax=True) -> MechState:
        pc = self.pair_channel
        st = super().advance(np.asarray(p_rel)[pc], np.asarray(torn)[pc], dt, relax)
        self.last_units = st
        return MechState(self._per_channel(st.width), self._per_channel(st.normal_force, "sum"),
                         self._per_channel(st.shear_force, "sum"), self._per_channel(st.overlap, "max"),
                         st.grain_force, st.positions, st.kinetic_max, st.elastic, st.time, st.contact_force_b,
                         kinetic_end=st.kinetic_end)

    def grain_von_mises(self, st: MechState, p_rel) -> np.ndarray:
        """Volume-averaged Love-Weber stress of the sub-particles of each grain, then von Mises."""
        sc = self.scene
        S = st.grain_stress(sc, np.asarray(p_rel)[self.pair_channel])       # channel members
        Fb = self.last_bond_forces
        if len(self.bonds):
            a, b = self.bonds[:, 0], self.bonds[:, 1]
            x = st.positions
            mid = 0.5 * (x[a] + x[b])
            Sb = np.zeros_like(S)
            np.add.at(Sb, a, np.einsum("ci,cj->cij", -Fb, mid - x[a]))
            np.add.at(Sb, b, np.einsum("ci,cj->cij", Fb, mid - x[b]))
            S = S + 0.5 * (Sb + Sb.transpose(0, 2, 1)) / sc.vol[:, None, None]
        Sg = np.zeros((self.n_grains_, 3, 3))
        vol = np.bincount(self.unit_grain, weights=sc.vol, minlength=self.n_grains_)
        np.add.at(Sg, self.unit_grain, S * sc.vol[:, None, None])
        return von_mises(Sg / np.maximum(vol, 1e-300)[:, None, None])

    def _fit(self, st: MechState):
        """Centroids of each grain's sub-particles at the start and now, and the best-fit rotation about
        them (Kabsch: the rotation part of the polar decomposition of sum (x - xbar)(X - Xbar)^T)."""
        g, X, x = self.unit_grain, self.scene.pos, st.positions
        n = np.maximum(np.bincount(g, minlength=self.n_grains_), 1)[:, None]
        Xc = np.stack([np.bincount(g, weights=X[:, k], minlength=self.n_grains_) for k in range(3)], 1) / n
        xc = np.stack([np.bincount(g, weights=x[:, k], minlength=self.n_grains_) for k in range(3)], 1) / n
        H = np.zeros((self.n_grains_, 3, 3))
        np.add.at(H, g, np.einsum("ni,nj->nij", x - xc[g], X - Xc[g]))
        U, _, Vt = np.linalg.svd(H)
        U[:, :, 2] *= np.where(np.linalg.det(U @ Vt) < 0, -1.0, 1.0)[:, None]     # a rotation, not a reflection
        return Xc, xc, U @ Vt

    def grain_rotation(self, st: MechState) -> np.ndarray:
        return self._fit(st)[2]

    def grain_displacement(self, st: MechState) -> np.ndarray:
        """Displacement of the nucleus under the best-fit rigid motion of the grain's sub-particles [m]."""
        Xc, xc, R = self._fit(st)
        return xc + np.einsum("nij,nj->ni", R, self.nuclei - Xc) - self.nuclei
