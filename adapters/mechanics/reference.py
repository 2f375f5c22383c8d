"""Reference mechanics: the lumped (and the bonded) grain model of docs/deformation.md solved quasi-statically
in process.

No YADE and no dynamics: every increment is the exact static equilibrium of the same discrete model
the YADE server integrates with damped, mass-scaled explicit dynamics (linearised kinematics: the
strains are ~1e-2 and the rotations smaller). Degrees of freedom per grain: translation u and small
rotation theta, q = (u_0, theta_0, u_1, ...) [m, rad].

Channel c between grains a and b, centre line e = (x_b - x_a) / d, facet normal n, area A [m2],
half-width h0 [m], relaxation shift s_c [m] (Ludwik creep of the contact, accumulated):
  normal member   g_c = (u_b - u_a) . e,  F_n = k_n max(0, -(g_c + 2 h0 + s_c)),  k_n = E A / d
  shear member    s_c = (I - e e)(u_b - u_a) + e x (l_a theta_a + l_b theta_b)   (relative tangential
                  displacement at YADE's contact point x_a + l_a e of the member spheres, radius
                  R_i = 1.5 x the longest centre line of grain i: l_a = (R_a - R_b + d)/2, l_b = d - l_a),
                  force on b: -k_s s_c, k_s = E_c A / (2 max(h0, h_min)); k_s = 0 once torn
  pressure        force -(p_c - p_a) A n on a and +(p_c - p_a) A n on b at the facet centroid x_f,
                  moments about the nuclei at the start of the increment (as the YADE server)
  width           w_c = max(0, 2 h0 + (u_b - u_a) . n)
Energy  Pi(q) = sum_c k_n/2 min(0, g_c + 2 h0 + s_c)^2 + k_s/2 |s_c|^2 - f_p . q + eps/2 sum_i K_ii (q_i - q_i,start)^2
(convex, piecewise quadratic). The last term is the stated regularisation (``mechanics.regularisation``
= eps): a drag proportional to the increment's displacement with the grain's own diagonal stiffness
K_ii (all channels intact), so grains left without any support after tearing (a mechanism) stay
determined; it vanishes as eps -> 0 and its largest force over the contact forces is reported.
Equilibrium = min Pi over the free degrees of freedom (supports: blocked translations follow the
imposed velocity, blocked rotations stay zero): Newton on the active contact set with an Armijo line
search on Pi, sparse direct solves (SuperLU factors kept, low-rank updates of them for the steps that
change a few contacts or channels: :meth:`ReferenceMechanics.solve`). After the increment, compressed
contacts creep by Ludwik's law exactly as in the YADE server: d(delta_e)/dt = -d (k_n delta_e / (A k_lud))^(1/m).

Bonded grain model (``bonds`` given; adapters/mechanics/bonded.py builds them): the bodies are the
sub-particles (translations only, every rotation blocked), the channel terms above act between
sub-particles of two grains, and Pi gains the grains' own elasticity, both terms linear:
  pair bond b = (i, j), direction e_b, length l_b, stiffness k_b, Ludwik shift t_b [m]:
                  g_b = (u_j - u_i) . e_b (its elongation),  tension T_b = k_b (g_b - t_b),
                  energy k_b/2 (g_b - t_b)^2
  dilatation      theta_i = sum_{axial bonds b of i} c_ib g_b / l_b,  energy lambda'/2 sum_i V_i theta_i^2
(linearised: the YADE server evaluates the same terms at the current geometry, which differs by the
square of the strain, ~1e-4 relative). After the increment the bonds creep as in the YADE server: the
elastic elongation g_b - t_b relaxes by Ludwik's law as a bar of cross-section A_b (bond_k[:, 2]).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import MechanicsSolver, MechScene, MechState, NoEquilibrium
from .ludwik import relaxed_overlap


FACTORS_KEPT = 4    # LU factors the reference mechanics keeps (their non-zeros at 100 bonded grains: make bench)
# SuperLU's settings for the Hessian's free block: minimum degree ordering of K + K^T in symmetric mode
# (against the default column ordering: `python -m benchmarks mechanics`, factor_s / lu_nnz)
SPLU_OPTIONS = {"permc_spec": "MMD_AT_PLUS_A", "options": {"SymmetricMode": True}}


LOW_RANK_MAX = 200  # largest rank of a change from the factorised Hessian solved by the low-rank update
LOW_RANK_RTOL = 1e-9    # largest residual of a low-rank update's solution, relative to the right-hand side


def cross_matrix(v: np.ndarray) -> np.ndarray:
    """(C, 3, 3) matrices S with S @ x = v x x."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2] = -v[:, 2], v[:, 1]
    S[:, 1, 0], S[:, 1, 2] = v[:, 2], -v[:, 0]
    S[:, 2, 0], S[:, 2, 1] = -v[:, 1], v[:, 0]
    return S


def rotation_matrix(theta: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by the angle |theta| about theta / |theta| (Rodrigues) [-]; the model is
    linear in theta, this is the finite rotation that the pictures use (= I + [theta]x to first order)."""
    ang = np.linalg.norm(theta, axis=1)
    K = cross_matrix(np.where(ang[:, None] > 0, theta / np.where(ang > 0, ang, 1.0)[:, None], 0.0))
    return (np.eye(3)[None] + np.sin(ang)[:, None, None] * K
            + (1 - np.cos(ang))[:, None, None] * np.einsum("nij,njk->nik", K, K))


class ReferenceMechanics(MechanicsSolver):
    name = "reference"

    def __init__(self, scene: MechScene, material, h_min: float, viscoplastic: bool = True, *,
                 regularisation: float = 1e-6, max_newton: int = 200, bonds=None, member_axis=None):
        """``material``: the case's [material] settings; ``h_min`` the lower bound of h in the shear stiffness
        [m]; ``regularisation`` eps of the drag term; ``bonds`` None (lumped grains) or the bonded model's
        (bonds (B, 2), bond_k (B, 3): k_n [N/m], k_s (0), Ludwik cross-section [m2]; dilatation (D, 3): bond
        index, c of its first and second body; lambda' [Pa]) of adapters/mechanics/bonded.py;
        ``member_axis`` None (each member's laws along and across its centre line e, as YADE's) or (C, 3)
        unit vectors that take the place of e (the bonded model's ``mechanics.member_axis = "facet"``)."""
        s = scene
        self.scene = s
        N, C = len(s.pos), len(s.pairs)
        self.N, self.C = N, C
        a, b = s.pairs[:, 0], s.pairs[:, 1]
        dx = s.pos[b] - s.pos[a]
        self.d = np.linalg.norm(dx, axis=1)
        self.e = dx / self.d[:, None] if member_axis is None else np.asarray(member_axis, float)
        self.kn = material.E * s.area / self.d
        self.E_c, self.h_min = material.E_c, h_min
        self.h0 = s.h0.copy()              # solidified half-width [m] (set_half_width while solidifying)
        self.ks = material.E_c * s.area / (2 * np.maximum(s.h0, h_min))
        self.k_lud, self.m_lud = material.k_s, material.m
        self.viscoplastic = viscoplastic
        self.eps = regularisation
        self.max_newton = max_newton
        self._factors = {}                 # sparse LU factors by (torn, active) set (:meth:`factor`)
        self._low_rank = None              # (base sets, columns of K_0^-1 U by term, K_0) of :meth:`solve`
        n6 = 6 * N
        # normal member: g = Bn q
        rows = np.repeat(np.arange(C), 6)
        cols = np.column_stack([6 * b[:, None] + np.arange(3), 6 * a[:, None] + np.arange(3)]).ravel()
        vals = np.column_stack([self.e, -self.e]).ravel()
        self.Bn = sp.csr_matrix((vals, (rows, cols)), shape=(C, n6))
        # opening along the facet normal (the width): (u_b - u_a) . n
        self.Bw = sp.csr_matrix((np.column_stack([s.normal, -s.normal]).ravel(), (rows, cols)), shape=(C, n6))
        # shear member at YADE's contact point c = x_a + l_a e = x_b - l_b e of the member spheres (radius
        # R_i = 1.5 x the longest centre line of grain i): l_a = (R_a - R_b + d)/2, l_b = d - l_a;
        # s = T (u_b - u_a) + S(e) (l_a theta_a + l_b theta_b), T = I - e e
        reach = np.zeros(N)
        np.maximum.at(reach, a, self.d)
        np.maximum.at(reach, b, self.d)
        radius = 1.5 * np.maximum(reach, 1e-12)
        self.arm_a = 0.5 * (radius[a] - radius[b] + self.d)
        self.arm_b = self.d - self.arm_a
        T = np.eye(3)[None] - np.einsum("ci,cj->cij", self.e, self.e)
        S = cross_matrix(self.e)
        r3 = np.arange(3 * C).reshape(C, 3)
        blocks = [(T, 6 * b), (-T, 6 * a), (self.arm_a[:, None, None] * S, 6 * a + 3),
                  (self.arm_b[:, None, None] * S, 6 * b + 3)]
        rr, cc, vv = [], [], []
        for M, off in blocks:
            rr.append(np.repeat(r3, 3, axis=1).ravel())
            cc.append((off[:, None, None] + np.arange(3)[None, None, :]).repeat(3, axis=1).reshape(C, 9).ravel())
            vv.append(M.reshape(C, 9).ravel())
        self.Bs = sp.csr_matrix((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(3 * C, n6))
        fixed = np.zeros((N, 6), dtype=bool)
        fixed[:, :3] = s.blocked
        fixed[:, 3:] = s.blocked_rot
        self.fixed = fixed.ravel()
        self.free = ~self.fixed
        v = np.zeros((N, 6))
        v[:, :3] = np.where(s.blocked, s.vimp, 0.0)
        self.v_fixed = v.ravel()
        self._bonded(bonds, s.pos, s.vol, n6)
        # regularisation weights: the diagonal of the stiffness with every channel intact and in contact
        full = (self.Bn.T @ sp.diags(self.kn) @ self.Bn + self.Bs.T @ sp.diags(np.repeat(self.ks, 3)) @ self.Bs
                + self.Kb)
        self.Kdiag = np.asarray(full.diagonal()).ravel()
        if len(self.bonds):
            # a sub-particle whose bonds lie in a plane or on a line has no stiffness across it from them:
            # the drag weighs its three translations alike (their mean), so that it stays determined
            K6 = self.Kdiag.reshape(-1, 6)
            K6[:, :3] = K6[:, :3].mean(axis=1)[:, None]
        self.q = np.zeros(n6)
        self.shift = np.zeros(C)           # Ludwik relaxation shift s_c [m]
        self.torn = np.zeros(C, dtype=bool)
        self.time = 0.0
        self.saved = None
        self.last_regularisation = 0.0

    def _bonded(self, bonds, pos, vol, n6):
        """The bonded model's operators: Bb (B x 6N, the bond elongations), G (N x B, d theta / d g), Th = G Bb
        (N x 6N, theta), their stiffness Kb = Bb^T diag(k_b) Bb + Th^T diag(lambda' V) Th and the bond
        shifts t_b (zero); for the lumped model (``bonds`` None) Kb = 0 and no bonds."""
        if bonds is None:
            self.bonds = np.zeros((0, 2), dtype=np.int64)
            self.Kb = sp.csr_matrix((n6, n6))
            self.bond_shift = np.zeros(0)
            return
        pairs, bond_k, dil, lam_d = bonds
        self.bonds = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        bond_k = np.asarray(bond_k, float).reshape(-1, 3)
        i, j = self.bonds[:, 0], self.bonds[:, 1]
        dx = pos[j] - pos[i]
        self.bond_l = np.linalg.norm(dx, axis=1)
        self.bond_e = dx / self.bond_l[:, None]
        self.bond_kn, self.bond_area = bond_k[:, 0].copy(), bond_k[:, 2].copy()
        B = len(self.bonds)
        rows = np.repeat(np.arange(B), 6)
        cols = np.column_stack([6 * j[:, None] + np.arange(3), 6 * i[:, None] + np.arange(3)]).ravel()
        self.Bb = sp.csr_matrix((np.column_stack([self.bond_e, -self.bond_e]).ravel(), (rows, cols)), shape=(B, n6))
        dil = np.asarray(dil, float).reshape(-1, 3)
        self.dil_lam = float(np.ravel(lam_d)[0])
        db = dil[:, 0].astype(np.int64)
        # theta = Th q: sum over the axial bonds of each body of c g_b / l_b (bonds sum at both ends)
        rows = np.concatenate([i[db], j[db]])
        vals = np.concatenate([dil[:, 1], dil[:, 2]]) / np.tile(self.bond_l[db], 2)
        self.G = sp.csr_matrix((vals, (rows, np.tile(db, 2))), shape=(len(pos), B))      # d theta / d g
        self.Th = (self.G @ self.Bb).tocsr()
        self.dil_w = self.dil_lam * np.asarray(vol, float)
        self.Kb = (self.Bb.T @ sp.diags(self.bond_kn) @ self.Bb + self.Th.T @ sp.diags(self.dil_w) @ self.Th).tocsr()
        self.bond_shift = np.zeros(B)

    def bond_tension(self, q: np.ndarray) -> np.ndarray:
        """Tension of each pair bond and the dilatation term's along it, T_b [N] (force on the bond's
        second body -T_b e_b): k_b (g_b - t_b) + lambda' (V_i theta_i c_ib + V_j theta_j c_jb) / l_b."""
        if not len(self.bonds):
            return np.zeros(0)
        return self.bond_kn * (self.Bb @ q - self.bond_shift) + self.G.T @ (self.dil_w * (self.Th @ q))

    def _bond_force(self, q: np.ndarray) -> np.ndarray:
        """-dPi_bonds/dq [N]."""
        if not len(self.bonds):
            return np.zeros_like(q)
        return -(self.Bb.T @ (self.bond_kn * (self.Bb @ q - self.bond_shift)) + self.Th.T @ (self.dil_w * (self.Th @ q)))

    def _bond_energy(self, q: np.ndarray) -> float:
        if not len(self.bonds):
            return 0.0
        g = self.Bb @ q - self.bond_shift
        th = self.Th @ q
        return 0.5 * float((self.bond_kn * g * g).sum()) + 0.5 * float((self.dil_w * th * th).sum())

    # ---- the operators the monolithic scheme is composed of (adapters/coupling/monolithic.py) ---------
    # gap, raw_width, width, pressure_load, stiffness, internal_force, regularisation_force, prescribed,
    # accept; the matrices Bn, Bw, Bs; fixed (the supported degrees of freedom); eps; mean_distance
    def prescribed(self, t: float) -> np.ndarray:
        """Values of every degree of freedom that the supports impose at time t (v_fixed t) [m, rad]."""
        return self.v_fixed * t

    @property
    def mean_distance(self) -> float:
        """Mean nuclei distance across the channels [m] (the lever arm that makes a torque a force)."""
        return float(self.d.mean())

    def gap(self, q: np.ndarray) -> np.ndarray:
        """g_c + 2 h0 + s_c: negative = the channel has closed and the contact is compressed [m]."""
        return self.Bn @ q + 2 * self.h0 + self.shift

    def raw_width(self, q: np.ndarray) -> np.ndarray:
        """2 h0 + B_w q: the opening before contact (negative where the walls would interpenetrate) [m]."""
        return 2 * self.h0 + self.Bw @ q

    def width(self, q: np.ndarray) -> np.ndarray:
        """Full channel width w = max(0, 2 h0 + B_w q) [m]."""
        return np.maximum(self.raw_width(q), 0.0)

    def pressure_load(self, q_start: np.ndarray) -> sp.csr_matrix:
        """L (6N x C): generalised force of a unit relative pressure on each channel (moments about the
        nuclei at the start of the increment) [N/Pa, N m/Pa]."""
        s = self.scene
        C = self.C
        a, b = s.pairs[:, 0], s.pairs[:, 1]
        x = s.pos + q_start.reshape(-1, 6)[:, :3]
        fa = -s.area[:, None] * s.normal
        ta = np.cross(s.centroid - x[a], fa)
        tb = np.cross(s.centroid - x[b], -fa)
        cols = np.repeat(np.arange(C), 12)
        rows = np.column_stack([6 * a[:, None] + np.arange(6), 6 * b[:, None] + np.arange(6)]).ravel()
        vals = np.column_stack([fa, ta, -fa, tb]).ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(6 * self.N, C))

    def stiffness(self, torn: np.ndarray, active: np.ndarray) -> sp.csr_matrix:
        """Hessian of Pi for a given torn and active-contact set (with the regularisation)."""
        ks = np.where(torn, 0.0, self.ks)
        K = (self.Bn.T @ sp.diags(np.where(active, self.kn, 0.0)) @ self.Bn
             + self.Bs.T @ sp.diags(np.repeat(ks, 3)) @ self.Bs + sp.diags(self.eps * self.Kdiag) + self.Kb)
        return K.tocsr()

    def internal_force(self, q: np.ndarray, torn: np.ndarray) -> np.ndarray:
        """-dPi_elastic/dq: contact and shear forces on every degree of freedom [N, N m]."""
        fn = self.kn * np.maximum(0.0, -self.gap(q))
        ks = np.where(torn, 0.0, self.ks)
        return self.Bn.T @ fn - self.Bs.T @ (np.repeat(ks, 3) * (self.Bs @ q)) + self._bond_force(q)

    def regularisation_force(self, q, q_start):
        return -self.eps * self.Kdiag * (q - q_start)

    def energy(self, q, q_start, f_ext, torn):
        g = np.minimum(0.0, self.gap(q))
        ks = np.where(torn, 0.0, self.ks)
        sv = (self.Bs @ q).reshape(-1, 3)
        return (0.5 * float((self.kn * g * g).sum()) + 0.5 * float((ks * (sv * sv).sum(axis=1)).sum())
                + 0.5 * self.eps * float((self.Kdiag * (q - q_start) ** 2).sum()) - float(f_ext @ q)
                + self._bond_energy(q))

    # ---- the mechanics interface -------------------------------------------------------------------
    def member_values(self, v: np.ndarray) -> np.ndarray:
        """Per-channel values (pressures, torn flags) on the scene's members: the channels themselves
        (the bonded model maps them onto the members that resolve each channel)."""
        return v

    def advance(self, p_rel, torn, dt, relax=True) -> MechState:
        torn = self.torn | np.asarray(torn, bool)
        q_start = self.q.copy()
        t_end = self.time + dt
        f_ext = self.pressure_load(q_start) @ np.asarray(p_rel, float)
        q = self.equilibrium(f_ext, q_start, t_end, torn, base_torn=self.torn)
        return self.accept(q, q_start, t_end, torn, np.asarray(p_rel, float), dt if relax else 0.0)

    def equilibrium(self, f_ext, q_start, t_end, torn, base_torn=None) -> np.ndarray:
        """Minimise Pi over the free degrees of freedom: Newton on the active set + Armijo line search.
        ``base_torn``: the torn set of the start state (default ``torn``), whose Hessian with the start
        state's active set the Newton steps update (:meth:`solve`)."""
        q = q_start.copy()
        q[self.fixed] = self.prescribed(t_end)[self.fixed]
        free = self.free
        if not free.any():
            return q                                  # every degree of freedom imposed
        base = (torn if base_torn is None else base_torn, self.gap(q_start) < 0)   # the start state's sets
        for _ in range(self.max_newton):
            active = self.gap(q) < 0
            grad = -(self.internal_force(q, torn) + f_ext + self.regularisation_force(q, q_start))
            step = np.zeros_like(q)
            step[free] = self.solve(torn, active, base, -grad[free])
            pi0 = self.energy(q, q_start, f_ext, torn)
            slope = float(grad[free] @ step[free])
            alpha = 1.0
            while alpha > 1e-8:
                trial = q + alpha * step
                if self.energy(trial, q_start, f_ext, torn) <= pi0 + 1e-4 * alpha * slope:
                    break
                alpha *= 0.5
            q = q + alpha * step
            if alpha == 1.0 and np.array_equal(self.gap(q) < 0, active):
                # a full step that keeps its active set: Pi is quadratic there, the step was exact
                return q
        raise NoEquilibrium(f"reference mechanics: no equilibrium in {self.max_newton} Newton steps")

    def solve(self, torn, active, base, rhs) -> np.ndarray:
        """The Newton step: K x = rhs on the free block of the Hessian K for the torn and active-contact
        sets. Factorising K (:meth:`factor`) costs far more than a solve with the factors (at 100 bonded
        grains: `python -m benchmarks mechanics`, factor_s against solve_ms). The sets differ from the ``base`` ones (the start state's
        of the increment, the same for all its coupling iterations and halvings) by a few contacts that
        closed or opened and channels torn since: K = K_0 + U D U^T, U the columns B_n,c^T of those
        contacts (D = +-k_n) and the three rows of B_s,c^T of those channels (D = -k_s), so the step is
        solved with the factors of K_0 (Sherman-Morrison-Woodbury):
            x = y - Z (D^-1 + U^T Z)^-1 U^T y,   y = K_0^-1 rhs,   Z = K_0^-1 U
        (the columns of Z kept per contact and channel while the base stays), for rank(U) <=
        ``LOW_RANK_MAX`` and a residual |K x - rhs| <= ``LOW_RANK_RTOL`` |rhs|; else K is factorised. What a
        step gives depends on (torn, active, base) only, never on what was factorised or kept before, so a
        resumed run repeats an uninterrupted one bit for bit."""
        contacts = np.flatnonzero(active != base[1])
        tears = np.flatnonzero(torn & ~base[0])
        if np.any(base[0] & ~torn):
            raise ValueError("reference mechanics: the torn set of an increment includes its start's")
        rank = len(contacts) + 3 * len(tears)
        if rank == 0 or rank > LOW_RANK_MAX:
            return self.factor(torn, active).solve(rhs)
        bkey = (base[0].tobytes(), base[1].tobytes())
        if self._low_rank is None or self._low_rank[0] != bkey:
            # the columns of Z of this base, and its free block (the residual's K_0 x)
            self._low_rank = (bkey, {}, self.free_block(*base))
        _, cols, K0 = self._low_rank
        lu = self.factor(*base)
        free = self.free
        terms = [("n", c) for c in contacts] + [("s", c, k) for c in tears for k in range(3)]
        for t in terms:
            if t not in cols:          # one column per solve: the same digits whatever was kept before
                cols[t] = lu.solve(self._term_row(t)[free])
        U = sp.vstack([self.Bn[contacts], self.Bs[np.repeat(3 * tears, 3) + np.tile(np.arange(3), len(tears))]])
        U = U.tocsc()[:, free].T.tocsr()                     # (free, rank), sparse
        Z = np.column_stack([cols[t] for t in terms])
        d = np.concatenate([np.where(active[contacts], self.kn[contacts], -self.kn[contacts]),
                            -np.repeat(self.ks[tears], 3)])
        y = lu.solve(rhs)
        x = y - Z @ np.linalg.solve(np.diag(1.0 / d) + (U.T @ Z), U.T @ y)
        # the update loses digits where K_0 is much softer than K (a grain that only the drag holds
        # without the contacts that closed): checked by its residual, K x = K_0 x + U D U^T x, else K is
        # factorised
        if np.linalg.norm(K0 @ x + U @ (d * (U.T @ x)) - rhs) <= LOW_RANK_RTOL * np.linalg.norm(rhs):
            return x
        return self.factor(torn, active).solve(rhs)

    def _term_row(self, term) -> np.ndarray:
        """The dense row of B_n (("n", c)) or B_s (("s", c, k)) of a Hessian term."""
        if term[0] == "n":
            return self.Bn.getrow(term[1]).toarray().ravel()
        return self.Bs.getrow(3 * term[1] + term[2]).toarray().ravel()

    def free_block(self, torn, active) -> sp.csr_matrix:
        """The free block of the Hessian for the torn and active sets."""
        free = self.free
        return self.stiffness(torn, active)[free][:, free].tocsr()

    def factor(self, torn, active):
        """Sparse LU factors of the free block of the Hessian for the torn and active-contact sets (SuperLU,
        :data:`SPLU_OPTIONS`). The last ``FACTORS_KEPT`` are
        kept, keyed by the two sets (dropped when the half-widths change the shear stiffnesses): the
        coupling iterations and halvings of an increment start from the same state."""
        key = (torn.tobytes(), active.tobytes())
        lu = self._factors.pop(key, None)
        if lu is None:
            K = self.free_block(torn, active).tocsc()
            lu = spla.splu(K, **SPLU_OPTIONS)
        self._factors[key] = lu                       # most recently used last
        while len(self._factors) > FACTORS_KEPT:
            self._factors.pop(next(iter(self._factors)))
        return lu

    def accept(self, q, q_start, t_end, torn, p_rel, relax_dt) -> MechState:
        """Take q as the state at t_end, creep the contacts over relax_dt and describe the state."""
        st = self.observe(q, q_start, torn, p_rel)
        self.q, self.torn, self.time = q.copy(), torn.copy(), t_end
        st.time = t_end
        if relax_dt > 0 and self.viscoplastic:
            self.relax(st.normal_force, relax_dt)
            self.relax_bonds(q, relax_dt)
        return st

    def observe(self, q, q_start, torn, p_rel) -> MechState:
        s = self.scene
        fn = self.kn * np.maximum(0.0, -self.gap(q))
        ks = np.where(torn, 0.0, self.ks)
        sv = (self.Bs @ q).reshape(-1, 3)
        shear_b = -ks[:, None] * sv
        f_int = self.internal_force(q, torn)
        f_reg = self.regularisation_force(q, q_start)
        total = f_int + self.pressure_load(q_start) @ p_rel
        scale = max(float(np.abs(f_int).max()), float(np.abs(total).max()), 1e-300)
        self.last_regularisation = float(np.abs(f_reg).max()) / scale
        elastic = (0.5 * float((fn * fn / self.kn).sum()) + 0.5 * float((ks * (sv * sv).sum(axis=1)).sum())
                   + self._bond_energy(q))
        # the bonds' forces on their second body (the sub-particle stresses of the bonded model)
        self.last_bond_forces = -self.bond_tension(q)[:, None] * self.bond_e if len(self.bonds) else np.zeros((0, 3))
        u = q.reshape(-1, 6)[:, :3]
        rot = rotation_matrix(q.reshape(-1, 6)[:, 3:])
        return MechState(rotation=rot, width=self.width(q), normal_force=fn, shear_force=np.linalg.norm(shear_b, axis=1),
                         overlap=np.maximum(0.0, -self.gap(q)), grain_force=total.reshape(-1, 6)[:, :3].copy(),
                         positions=s.pos + u, kinetic_max=0.0, elastic=elastic, time=self.time,
                         contact_force_b=fn[:, None] * self.e + shear_b)

    def relax(self, fn, dt):
        """Ludwik (n = 0) creep of the compressed contacts, exact for a fixed closure (as the YADE server)."""
        on = fn > 0
        de = fn[on] / self.kn[on]
        self.shift[on] += de - relaxed_overlap(de, self.d[on], self.kn[on], self.scene.area[on], self.k_lud,
                                               self.m_lud, dt)

    def relax_bonds(self, q, dt):
        """Ludwik (n = 0) creep of the pair bonds, in tension or compression, exact for a fixed elongation
        (as the YADE server): the elastic elongation g_b - t_b relaxes, t_b takes up the rest."""
        if not len(self.bonds):
            return
        g = self.Bb @ q
        de = g - self.bond_shift
        on = de != 0
        a_new = relaxed_overlap(np.abs(de[on]), self.bond_l[on], self.bond_kn[on], self.bond_area[on], self.k_lud,
                                self.m_lud, dt)
        self.bond_shift[on] = g[on] - np.sign(de[on]) * a_new

    def set_half_width(self, h0):
        h0 = np.asarray(h0, float)
        if h0.shape != self.h0.shape or not np.all(np.isfinite(h0)) or np.any(h0 < 0):
            raise ValueError(f"reference mechanics: {self.C} finite half-widths >= 0 expected")
        self.h0 = h0.copy()
        ks = self.E_c * self.scene.area / (2 * np.maximum(h0, self.h_min))
        if not np.array_equal(ks, getattr(self, "ks", None)):
            self._factors, self._low_rank = {}, None      # the Hessian changes with the shear stiffnesses
        self.ks = ks

    def save(self):
        self.saved = (self.q.copy(), self.shift.copy(), self.torn.copy(), self.time, self.h0.copy(),
                      self.bond_shift.copy())

    def restore(self):
        q, shift, torn, t, h0, bond_shift = self.saved
        self.q, self.shift, self.torn, self.time = q.copy(), shift.copy(), torn.copy(), t
        self.bond_shift = bond_shift.copy()
        self.set_half_width(h0)

    def dump(self, path) -> dict:
        """Checkpoint: the state as plain arrays (``path``, the file a solver with its own format would
        write, is not used)."""
        return {"q": self.q, "shift": self.shift, "torn": self.torn, "time": self.time, "h0": self.h0,
                "bond_shift": self.bond_shift}

    def load(self, path, d: dict) -> None:
        """Back to a checkpoint made by :meth:`dump`."""
        self.q, self.shift = np.array(d["q"], float), np.array(d["shift"], float)
        self.torn, self.time = np.array(d["torn"], dtype=bool), float(d["time"])
        self.bond_shift = np.array(d.get("bond_shift", np.zeros(0)), float)
        self.set_half_width(np.array(d["h0"], dtype=float))

    def close(self):
        pass


def mechanism_ratio(ref: ReferenceMechanics, torn: np.ndarray, p_rel: np.ndarray, t_end: float) -> float:
    """Whether the grains hold a static equilibrium with the channels ``torn`` carrying the relative
    pressures ``p_rel`` [Pa] at time t_end [s] (supports at v t_end): the elastic equilibrium from the
    unloaded configuration (no creep), measured by the largest force of the mechanism regularisation over
    the largest contact or load force [-]; inf where Newton finds none.

    The regularisation eps Kdiag (q - q_start) only takes up what nothing else holds: of order eps where
    the grains form a structure, of order 1 where some are a mechanism (free to move under the load), so
    that without it there is no static equilibrium. ``ref`` is a fresh reference mechanics (its state is
    left at that equilibrium)."""
    q0 = np.zeros_like(ref.q)
    f_ext = ref.pressure_load(q0) @ ref.member_values(np.asarray(p_rel, float))
    torn = ref.member_values(np.asarray(torn, bool))
    try:
        q = ref.equilibrium(f_ext, q0, t_end, torn)
    except NoEquilibrium:
        return float("inf")
    ref.observe(q, q0, torn, ref.member_values(np.asarray(p_rel, float)))
    return float(ref.last_regularisation)

