"""Bonded grain model: each grain a cluster of sub-particles (the deformable-particle DEM proper).

Sub-particles: the centres of a cubic lattice filling the box (spacing s close to
(V_grain,mean / n_sub)^(1/3), a whole number of cells per edge), each given to the grain of the
nearest nucleus, so the clusters tile the box as the Voronoi cells do (to lattice resolution). A
sub-particle has volume s^3 and translations only.

Elasticity of a grain (isotropic, Young's modulus E [Pa], Poisson's ratio nu) = pair bonds + a
dilatation term:
- pair bonds (central: normal stiffness only, k_s = 0, so a rigid rotation of a grain loads nothing)
  between lattice neighbours of one grain, k_1 = 2 k along the axes (length s), k_2 = k along the face
  diagonals (s sqrt 2), k_3 = 3 k / 8 along the body diagonals (s sqrt 3). A bond of stiffness k_b,
  length l, direction n contributes k_b l^2 n_i n_j n_k n_l / s^3 to the elastic tensor, which gives
      C_11 = (k_1 + 2 k_2 + 4 k_3 / 3) / s = 4.5 k / s,   C_12 = C_44 = (k_2 + 4 k_3 / 3) / s = 1.5 k / s:
  isotropic (C_44 = (C_11 - C_12) / 2) with Lame constants lambda = mu = 1.5 k / s, i.e. Poisson's
  ratio 1/4, the bound of every central pair lattice (Cauchy's relation). k = mu s / 1.5 with
  mu = E / (2 (1 + nu));
- the dilatation term (many-body, as in state-based peridynamics) supplies the rest of lambda:
      W_dil = sum_i lambda' V_i theta_i^2 / 2,   theta_i = sum_{axial bonds b of i} c_ib e_b,
      lambda' = lambda - mu = mu (4 nu - 1) / (1 - 2 nu),   lambda = 2 mu nu / (1 - 2 nu),
  e_b = |x_j - x_i| / l_b - 1 the bond's strain and c_ib = 1 / (the number of i's axial bonds along that
  axis: 2 inside a grain, 1 on its surface), so that theta_i = tr(eps) for a homogeneous strain. Its
  force acts along the axial bonds, T_b = lambda' (V_i theta_i c_ib + V_j theta_j c_jb) / l_b [N]
  (tension for theta > 0 pulls the pair together); it depends on bond lengths only, so it is
  rotation invariant, and it is evaluated from the positions at the start of every DEM step
  (yade_scripts/grains_server.py). Grain creep: the pair bonds relax by Ludwik's law (n = 0) at the end
  of each increment as bars (cross-section c k_b l_b / E), in tension or compression; the dilatation
  term stays elastic (viscoplastic flow is isochoric); c (:func:`ludwik_section_factor`) makes the
  steady isochoric uniaxial flow stress Ludwik's k_s r^m;
- channel members (between sub-particles of two grains): lattice neighbours (axial, face and body
  diagonals) of different grains in the lattice direction best aligned with the facet normal (within
  60 degrees); each
  carries A_f / n_f of its facet f: the same normal member (no tension, gap 2 h_f, k_n = E A / d),
  shear member (E_c A / (2 h)) and pressure force -(p - p_a) A n as a lumped channel. A facet no
  lattice pair crosses gets one member between the sub-particles of its two grains nearest to its
  centroid, so every channel of the tessellation is resolved;
- channel width: the mean over its members of 2 h_f + (u_b - u_a) . n_f;
- supports act on the outer lattice layers, whose centres lie s/2 inside the faces: the pulled layer
  moves at strain_rate (L - s), so that the strain is that of the lattice between the supports.
Solvers: YADE (:class:`BondedYadeMechanics`, damped explicit dynamics) or the static equilibrium of each
increment (:class:`BondedReferenceMechanics`, adapters/mechanics/reference.py, ``mechanics.solver =
"reference"``), which can also put the members' laws on the facet normal (``mechanics.member_axis``).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .base import MechScene, MechState, supports, von_mises
from .reference import ReferenceMechanics
from .yade import YadeMechanics

AXIAL = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]
OFFSETS = AXIAL + [(1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
                   (1, 1, 1), (1, 1, -1), (1, -1, 1), (1, -1, -1)]


FAMILY = [0] * 3 + [1] * 6 + [2] * 4           # axial, face diagonal, body diagonal (OFFSETS order)
BOND_WEIGHT = (2.0, 1.0, 3.0 / 8.0)             # k_1 : k_2 : k_3, isotropic (module docstring)


def lame(E: float, nu: float) -> tuple[float, float]:
    """(mu, lambda') [Pa]: the shear modulus and the part of Lame's lambda the dilatation term carries."""
    mu = E / (2 * (1 + nu))
    return mu, mu * (4 * nu - 1) / (1 - 2 * nu)


def ludwik_section_factor(m: float, nu: float) -> float:
    """Factor c on the bonds' Ludwik cross-section k_b l_b / E such that the lattice, in steady uniaxial
    flow along x at rate r (isochoric: D = r diag(1, -1/2, -1/2)), carries Ludwik's flow stress k_s r^m.
    A bond of direction n then relaxes at its own strain rate e_b = n . D n and carries the force
    c (k_b l_b / E) k_s |e_b|^m sign(e_b); with the lateral stress zero (the dilatation term's pressure
    balances it), sigma_xx = (1 / s^3) sum_b f_b l_b (n_x^2 - n_y^2) per sub-particle, so
        c = E s^3 / sum_b k_b l_b^2 |e_b / r|^m sign(e_b) (n_x^2 - n_y^2)
          = 3 (1 + nu) / sum_b w_b (l_b / s)^2 |e_b / r|^m sign(e_b) (n_x^2 - n_y^2)
    (k_b = w_b mu s / 1.5, mu = E / (2 (1 + nu)); the sum over the 13 bonds of a sub-particle)."""
    total = 0.0
    for off, fam in zip(OFFSETS, FAMILY):
        n = np.asarray(off, float) / np.linalg.norm(off)
        rate = n[0] ** 2 - 0.5 * (n[1] ** 2 + n[2] ** 2)
        total += BOND_WEIGHT[fam] * (fam + 1.0) * abs(rate) ** m * np.sign(rate) * (n[0] ** 2 - n[1] ** 2)
    return 3 * (1 + nu) / total


def grain_lattice(idx: np.ndarray, grain: np.ndarray, s: float, E: float, nu: float, m: float = 1.0):
    """Bonds of sub-particles at lattice indices ``idx`` (M, 3), spacing ``s`` [m], owned by ``grain`` (M,):
    (bonds (B, 2), bond_k (B, 3): k_n [N/m], k_s = 0, Ludwik cross-section c k_n l / E [m2] with c of
    :func:`ludwik_section_factor` for Ludwik's rate exponent ``m``; dilatation
    (D, 3): bond index, c of its first and of its second sub-particle; lambda' [Pa])."""
    mu, lam_d = lame(E, nu)
    k = mu * s / 1.5
    c = ludwik_section_factor(m, nu)
    lin = {tuple(i): n for n, i in enumerate(np.asarray(idx).tolist())}
    bonds, bond_k, axis = [], [], []
    for off, fam in zip(OFFSETS, FAMILY):
        kb = BOND_WEIGHT[fam] * k
        length = s * np.sqrt(fam + 1.0)
        for (i, j, l), u in lin.items():
            v = lin.get((i + off[0], j + off[1], l + off[2]))
            if v is not None and grain[u] == grain[v]:
                bonds.append((u, v))
                bond_k.append((kb, 0.0, c * kb * length / E))
                axis.append(AXIAL.index(off) if fam == 0 else -1)
    bonds = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    bond_k = np.asarray(bond_k).reshape(-1, 3)
    axis = np.asarray(axis, dtype=np.int64)
    ax = np.flatnonzero(axis >= 0)
    count = np.zeros((len(idx), 3))             # axial bonds per sub-particle and axis
    np.add.at(count, (bonds[ax, 0], axis[ax]), 1.0)
    np.add.at(count, (bonds[ax, 1], axis[ax]), 1.0)
    dil = np.column_stack([ax, 1.0 / count[bonds[ax, 0], axis[ax]], 1.0 / count[bonds[ax, 1], axis[ax]]])
    return bonds, bond_k, dil, lam_d


def lattice_cells(box, grain_volume_mean: float, n_sub: int) -> tuple[np.ndarray, np.ndarray]:
    """Cells per box edge n and the spacings box / n [m] of the sub-particle lattice: n the whole number
    nearest box / s0, s0 = (V_grain,mean / n_sub)^(1/3)."""
    box = np.asarray(box, float)
    s0 = (grain_volume_mean / n_sub) ** (1 / 3)
    n = np.maximum(1, np.round(box / s0).astype(int))
    return n, box / n


def cubic_lattice_error(box, grain_volume_mean: float, n_sub: int) -> str | None:
    """Why the lattice of ``box`` is not cubic (unequal spacings), or None."""
    n, s = lattice_cells(box, grain_volume_mean, n_sub)
    if np.ptp(s) > 1e-9 * s.mean():
        return (f"the bonded model needs a cubic lattice, and the box {np.asarray(box).tolist()} gives "
                f"{n.tolist()} cells of {s.tolist()} m: make its edges whole multiples of one spacing")
    return None


def build_units(mechanics, material, box, ms, n_sub: int):
    """The bonded scene of ``ms`` in ``box`` [m], its sub-particles' grains, the channel of each member,
    the bonds and their (k_n, k_s, A_perp)."""
    t = ms.tess
    box = np.asarray(box, float)
    why = cubic_lattice_error(box, t.grain_volume.mean(), n_sub)    # before anything is built on the lattice
    if why:
        raise ValueError(f"geometry.box = {box.tolist()}: {why}")
    n, s = lattice_cells(box, t.grain_volume.mean(), n_sub)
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
    bonds, bond_k, dil, lam_d = grain_lattice(idx, grain, float(s.mean()), material.E, material.nu, material.m)
    pairs, pair_ch = [], []
    for off in OFFSETS:
        o = np.array(off)
        lo = np.maximum(0, -o)
        hi = n - np.maximum(0, o)
        sl_a = tuple(slice(lo[k], hi[k]) for k in range(3))
        sl_b = tuple(slice(lo[k] + o[k], hi[k] + o[k]) for k in range(3))
        ua, ub = lin[sl_a].ravel(), lin[sl_b].ravel()
        same = grain[ua] == grain[ub]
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
    # only the lattice direction best aligned with the facet normal (at most ~25 degrees off): YADE's
    # members act along and across their centre line, so an oblique member's shear spring would resist
    # the channel's opening (with all pairs within 60 degrees the 30-grain gs094 test was 1.8x stiffer
    # than the lumped model from the first increment)
    best = np.full(len(inner), -np.inf)
    np.maximum.at(best, pair_ch, cosang)
    keep = (cosang >= 0.5) & (cosang >= best[pair_ch] - 1e-9)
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
    return scene, grain, pair_ch, bonds, bond_k, dil, lam_d


class BondedGrains:
    """What the bonded model adds to a solver of its sub-particle scene (YADE's, or the static reference):
    the scene from :func:`build_units`, channel values from member values, and per-grain figures from the
    sub-particles. ``_build`` sets the scene up; the solver class it is mixed into solves it."""

    def _build(self, mechanics, material, box, ms):
        """The sub-particle scene and the bonded terms (bonds, bond_k, dilatation, lambda')."""
        scene, self.unit_grain, self.pair_channel, self.bonds, bond_k, dil, lam_d = build_units(
            mechanics, material, box, ms, mechanics.sub_particles)
        self.channels_count = len(ms.channels.half_width)
        self.n_grains_ = ms.tess.n_grains
        self.nuclei = ms.tess.nuclei
        return scene, (self.bonds, bond_k, dil, np.array([lam_d]))

    def _per_channel(self, v, how="mean"):
        C = self.channels_count
        if how == "max":
            out = np.zeros(C)
            np.maximum.at(out, self.pair_channel, v)
            return out
        s = np.bincount(self.pair_channel, weights=v, minlength=C)
        return s / np.bincount(self.pair_channel, minlength=C) if how == "mean" else s

    def member_values(self, v: np.ndarray) -> np.ndarray:
        """Per-channel values on the members: each member carries its channel's."""
        return np.asarray(v)[self.pair_channel]

    def advance(self, p_rel, torn, dt, relax=True) -> MechState:
        st = super().advance(self.member_values(p_rel), self.member_values(torn), dt, relax)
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


class BondedYadeMechanics(BondedGrains, YadeMechanics):
    """The bonded model in YADE (yade_scripts/grains_server.py): damped, mass-scaled explicit dynamics."""
    name = "yade-bonded"

    def __init__(self, mechanics, material, box, ms, h_min, viscoplastic=True, *, dt_step, damping, mass_factor,
                 dt_inc=None):
        scene, extra = self._build(mechanics, material, box, ms)
        YadeMechanics.__init__(self, scene, material, h_min, viscoplastic, dt_step=dt_step, damping=damping,
                               mass_factor=mass_factor, extra=extra, dt_inc=dt_inc)


class BondedReferenceMechanics(BondedGrains, ReferenceMechanics):
    """The bonded model's exact static equilibrium per increment (adapters/mechanics/reference.py): the
    same discrete model as the YADE bonded server, no dynamics."""
    name = "reference-bonded"

    def __init__(self, mechanics, material, box, ms, h_min, viscoplastic=True, *, regularisation):
        scene, extra = self._build(mechanics, material, box, ms)
        # mechanics.member_axis: "lattice" (the members' centre lines, as in YADE) or "facet" (the normal)
        axis = scene.normal if mechanics.member_axis == "facet" else None
        ReferenceMechanics.__init__(self, scene, material, h_min, viscoplastic, regularisation=regularisation,
                                    bonds=extra, member_axis=axis)
