"""YADE scene server of the semi-solid deformation module (lumped grain model).

Run by the mechanics adapter with Debian's python3 (YADE's own interpreter); it never opens a port:
requests come over a named pipe (``--in``) and answers go back over another (``--out``), framed by
adapters/wire.py (binary arrays, no pickling).

Discrete model (docs/deformation.md gives the equations in full):
- grain i: one rigid body (a clump of two coincident spheres, centre at its nucleus), mass scaled.
- channel c between grains a, b (facet area A, half-width h0, nuclei distance d):
  * normal member (JCFpm, non-cohesive): F_n = k_n max(0, delta - 2 h0 - delta_vp), k_n = E A / d,
    delta = closure of the nuclei distance; no tension, hard contact once the gap 2 h0 has closed;
  * shear member (CohFrict with k_n = 0): F_s = k_s u_s, k_s = E_c A / (2 max(h0, h_min)), zero once torn;
    u_s is the relative tangential displacement at YADE's contact point x_a + (R_a - R_b + d)/2 e of the
    member spheres, radius R = 1.5 x the grain's longest centre line;
  * liquid pressure: F = -(p - p_a) A n on a and +(p - p_a) A n on b (n from a to b), with its moment
    about each nucleus from the facet centroid;
  * Ludwik relaxation of a compressed contact over an increment dt (n = 0):
    d(delta_e)/dt = -d (k_n delta_e / (A k_s))^(1/m), integrated exactly, delta_vp += the relaxed part.
- supports: blocked degrees of freedom per grain (rollers), imposed velocities on the pulled grains.
- stepping of an increment dt (mechanics.stepping): fixed = n DEM steps of dt/n with the supports moving
  (then, if it ends moving, a settle with the supports held); equilibrium = one predictor step moving
  every degree of freedom by its increment (supports v_imp dt, free grains the last increment's mean
  velocity x dt), then Cundall-damped steps with the supports held until the unbalanced force ratio
    r = mean_{i free} (|F_i,free| + |T_i,free| / l_i) / mean_{c loaded} (|F_n,c| + |F_s,c|)   [-]
  (F_i, T_i the total force [N] and moment about the nucleus [N m] on grain i without the components a
  support carries, l_i its longest centre line [m]) is <= equilibrium_tol and the non-affine kinetic
  energy <= half of ke_ratio_max of the elastic energy; no physical time passes in the hold.
Commands: setup, advance, save/restore (in memory, within an increment: the dynamic state written back
into the same objects), dump/load (a checkpoint file: Omega.save/load of the scene plus the server's
torn set and clock), quit.
"""
import argparse
import os
import sys

sys.path.insert(0, "/usr/lib/x86_64-linux-gnu/yade-double/py")
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402

from adapters import wire  # noqa: E402
from adapters.mechanics.ludwik import relaxed_overlap  # noqa: E402
from adapters.mechanics.masses import stiffness_sums  # noqa: E402


def read_exact(fd, n):
    chunks, left = [], n
    while left:
        c = os.read(fd, left)
        if not c:
            raise EOFError
        chunks.append(c)
        left -= len(c)
    return b"".join(chunks)


class Scene:
    def __init__(self):
        import yade
        from yade import utils
        from yade import wrapper as W
        self.yade, self.utils, self.W = yade, utils, W
        self.O = yade.Omega()

    # ---- set-up ---------------------------------------------------------------------------------
    def setup(self, pos, vol, pairs, area, normal, centroid, h0, blocked, blocked_rot, vimp, params, bonds=None,
              bond_k=None, dil=None, dil_lam=None):
        """Bodies at ``pos`` (grains, or the sub-particles of the bonded model); ``pairs`` are channel
        members between bodies; optional ``bonds`` (B, 2) with stiffnesses ``bond_k`` (B, 3: k_n, k_s,
        Ludwik cross-section) are cohesive elastic links between sub-particles of one grain (CohFrict,
        never breaking); optional ``dil`` (D, 3: bond index, c of its first and second body) and
        ``dil_lam`` (lambda' [Pa]) the dilatation term of the bonded model (:meth:`dilatation`)."""
        W, O, utils = self.W, self.O, self.utils
        from yade.minieigenHP import Vector3
        self.V3 = Vector3
        E, nu, Ec, ks_lud, n_lud, m_lud, hmin, dt, damping, mass_factor, rho = params[:11]
        self.E, self.Ec, self.k_lud, self.m_lud, self.hmin = E, Ec, ks_lud, m_lud, hmin
        O.reset()
        jm = O.materials.append(W.JCFpmMat(young=E, poisson=nu, frictionAngle=0.0, density=rho))
        cm = O.materials.append(W.CohFrictMat(young=E, poisson=nu, frictionAngle=0.0, density=rho,
                                              isCohesive=True, normalCohesion=1e30, shearCohesion=1e30,
                                              momentRotationLaw=False, fragile=False))
        N = len(pos)
        self.N = N
        self.pairs = pairs.astype(int)
        C = len(pairs)
        d = np.linalg.norm(pos[self.pairs[:, 1]] - pos[self.pairs[:, 0]], axis=1)
        self.bonds = np.zeros((0, 2), dtype=int) if bonds is None else bonds.astype(int)
        bond_k = np.zeros((0, 3)) if bond_k is None else bond_k          # k_n, k_s, cross-section [m2]
        db = np.linalg.norm(pos[self.bonds[:, 1]] - pos[self.bonds[:, 0]], axis=1)
        reach = np.zeros(N)
        np.maximum.at(reach, self.pairs[:, 0], d)
        np.maximum.at(reach, self.pairs[:, 1], d)
        np.maximum.at(reach, self.bonds[:, 0], db)
        np.maximum.at(reach, self.bonds[:, 1], db)
        # members overlap generously (the geometry always exists); YADE's contact point, where the shear
        # force acts, is then at (R_a - R_b + d) / 2 from a along the centre line (the reference
        # mechanics uses the same point)
        R = 1.5 * np.maximum(reach, 1e-12)
        self.clump, self.mem_n, self.mem_s = [], [], []
        for i in range(N):
            a = utils.sphere(tuple(pos[i]), float(R[i]), material=jm)
            b = utils.sphere(tuple(pos[i]), float(R[i]), material=cm)
            cid = O.bodies.appendClumped([a, b])[0]
            self.clump.append(cid)
            self.mem_n.append(a.id)
            self.mem_s.append(b.id)
        # one step: reset forces, the contact laws of the members, damped integration (the labels name the
        # engines in YADE's namespace, as its example scripts do)
        O.engines = [
            W.ForceResetter(label="forceResetter"),
            W.InteractionLoop(
                [W.Ig2_Sphere_Sphere_ScGeom6D(avoidGranularRatcheting=False)],
                [W.Ip2_JCFpmMat_JCFpmMat_JCFpmPhys(), W.Ip2_CohFrictMat_CohFrictMat_CohFrictPhys()],
                [W.Law2_ScGeom_JCFpmPhys_JointedCohesiveFrictionalPM(neverErase=True),
                 W.Law2_ScGeom6D_CohFrictPhys_CohesionMoment(neverErase=True)], label="interactionLoop"),
            W.NewtonIntegrator(damping=float(damping), gravity=(0, 0, 0), label="newton"),
        ]
        self.In, self.Is = [], []
        for c in range(C):
            a, b = self.pairs[c]
            self.In.append(utils.createInteraction(self.mem_n[a], self.mem_n[b]))
            self.Is.append(utils.createInteraction(self.mem_s[a], self.mem_s[b]))
        self.Ib = [utils.createInteraction(self.mem_s[a], self.mem_s[b]) for a, b in self.bonds]
        self.area, self.normal0, self.centroid, self.h0, self.d0 = area, normal, centroid, h0, d
        self.kn = E * area / d
        self.ks = Ec * area / (2 * np.maximum(h0, hmin))
        self.bond_kn, self.bond_area, self.bond_d = bond_k[:, 0].copy(), bond_k[:, 2].copy(), db
        # dilatation term: W = sum_i lambda' V_i theta_i^2 / 2 over the sub-particles, theta_i = sum_b c_ib e_b
        # over its axial bonds b (e_b the bond strain); forces along those bonds from the positions at the
        # start of each step
        self.dil_lam = 0.0 if dil_lam is None or dil is None or len(dil) == 0 else float(np.ravel(dil_lam)[0])
        if self.dil_lam != 0.0:
            self.dil_b = dil[:, 0].astype(int)
            self.dil_ca, self.dil_cb = dil[:, 1].astype(float), dil[:, 2].astype(float)
            self.dil_a, self.dil_bb = self.bonds[self.dil_b, 0], self.bonds[self.dil_b, 1]
            self.dil_l0 = db[self.dil_b]
            self.vol = np.asarray(vol, float)
            self.dil_nodes = np.unique(np.concatenate([self.dil_a, self.dil_bb]))
            self.dil_ids = [self.clump[i] for i in self.dil_nodes]     # the bodies whose permanent force step() sets
        # static mass scaling (adapters/mechanics/masses.py): m_i = mass_factor * b_i * dt^2 with b_i the
        # stiffest channel contact + every shear member, bond and the dilatation term's bound at i. Open
        # channels act through k_s only, so the masses stay light enough for the grains to equilibrate
        # within an increment; n simultaneous contacts give omega dt <= sqrt(n / mass_factor), stable (< 2)
        # for n < 4 mass_factor
        stiff = stiffness_sums(N, self.pairs, self.kn, self.ks, self.bonds, bond_k,
                               dil if self.dil_lam != 0.0 else None, self.dil_lam, vol, db)
        self.mass = mass_factor * stiff * dt ** 2
        r_eq = (3 * vol / (4 * np.pi)) ** (1 / 3)
        self.inertia = 0.4 * self.mass * r_eq ** 2 * 4.0   # rotational stiffness ~ k r^2 (x4 margin)
        self.blocked = blocked.astype(bool)
        self.rot_free = ~blocked_rot.astype(bool)
        self.lever = np.maximum(reach, 1e-12)
        self.vimp = vimp
        for i, cid in enumerate(self.clump):
            st = O.bodies[cid].state
            st.mass = float(self.mass[i])
            st.inertia = Vector3(*([float(self.inertia[i])] * 3))
            st.blockedDOFs = "".join(ch for ch, bl in zip("xyz", self.blocked[i]) if bl) + \
                "".join(ch for ch, bl in zip("XYZ", blocked_rot[i]) if bl)
            st.vel = Vector3(*[float(v) if bl else 0.0 for v, bl in zip(vimp[i], self.blocked[i])])
        O.dt = self.dt0 = float(dt)
        # start every free degree of freedom on the affine velocity field of the loading, so that the
        # quasi-static run has no start-up transient (the supports impose the same field)
        aff = self.affine_velocity(pos)
        for i, cid in enumerate(self.clump):
            st = O.bodies[cid].state
            st.vel = Vector3(*[float(vimp[i][k]) if self.blocked[i][k] else float(aff[i][k]) for k in range(3)])
        for c in range(C):
            self.Is[c].phys.kn = 0.0
        for ib in self.Ib:          # no bond force during the set-up step (the members overlap by design)
            ib.phys.kn = 0.0
            ib.phys.ks = 0.0
        O.step()        # the normal law sets its reference distance on the first step; then ours
        self.x0 = self.positions()
        self.R0 = self.orientations()
        for c in range(C):
            ip = self.In[c].phys
            ip.kn = float(self.kn[c])
            ip.ks = 0.0
            ip.isCohesive = False
            ip.tanFrictionAngle = 0.0
            ip.initD = float(self.In[c].geom.penetrationDepth + 2 * h0[c])
            sp = self.Is[c].phys
            sp.kn = 0.0
            sp.ks = float(self.ks[c])
            sp.tangensOfFrictionAngle = 0.0
            sp.unpMax = -1.0
            sp.normalAdhesion = 1e30
            sp.shearAdhesion = 1e30
        for j, ib in enumerate(self.Ib):
            bp = ib.phys
            bp.kn = float(bond_k[j, 0])
            bp.ks = float(bond_k[j, 1])
            bp.tangensOfFrictionAngle = 0.0
            bp.unpMax = -1.0
            bp.normalAdhesion = 1e30
            bp.shearAdhesion = 1e30
            bp.fragile = False
            bp.unp = float(ib.geom.penetrationDepth)     # the members overlap by design: zero force now
        self.torn = np.zeros(C, dtype=bool)
        self.time = 0.0
        return [np.array([N, C, dt, self.mass.mean()])]

    def positions(self):
        """(N, 3) positions of the bodies [m] (one C++ pass per axis over the scene's bodies: ~0.15 us per
        body against ~3.5 us for a Python loop over their states)."""
        from yade import _utils
        ids = np.asarray(self.clump)
        return np.column_stack([np.asarray(_utils.coordsAndDisplacements(k)[0])[ids] for k in range(3)])

    def dilatation(self, x=None):
        """The dilatation term of the bonded model at positions ``x``: (force on each body (N, 3) [N], bond
        tension T_b along the axial bonds [N], theta per body [-], energy [J])."""
        x = self.positions() if x is None else x
        a, b = self.dil_a, self.dil_bb
        d = x[b] - x[a]
        L = np.linalg.norm(d, axis=1)
        e = L / self.dil_l0 - 1.0
        theta = np.bincount(a, weights=self.dil_ca * e, minlength=self.N) + \
            np.bincount(b, weights=self.dil_cb * e, minlength=self.N)
        T = self.dil_lam * (self.vol[a] * theta[a] * self.dil_ca + self.vol[b] * theta[b] * self.dil_cb) / self.dil_l0
        f = (T / L)[:, None] * d                       # on a, towards b for T > 0; minus on b
        F = np.zeros((self.N, 3))
        for k in range(3):
            F[:, k] = np.bincount(a, weights=f[:, k], minlength=self.N) - np.bincount(b, weights=f[:, k], minlength=self.N)
        return F, T, theta, 0.5 * self.dil_lam * float((self.vol * theta ** 2).sum())

    def step(self):
        """One DEM step; with the dilatation term, its forces from the positions the step starts from are
        set as permanent forces beside the pressure forces first."""
        if self.dil_lam != 0.0:
            F = self.permF_p + self.dilatation()[0]
            setF, V3 = self.O.forces.setPermF, self.V3
            for cid, f in zip(self.dil_ids, F[self.dil_nodes].tolist()):     # plain floats: ~3x faster
                setF(cid, V3(*f))
            self.permF = F
        self.O.step()

    def orientations(self):
        """(N, 3, 3) rotation matrices of the grains (clump orientations)."""
        O = self.O
        out = np.empty((self.N, 3, 3))
        for i, c in enumerate(self.clump):
            m = O.bodies[c].state.ori.toRotationMatrix()
            out[i] = [[m[r, k] for k in range(3)] for r in range(3)]
        return out

    def refresh(self):
        """Re-fetch interaction handles (after a state restore)."""
        O = self.O
        self.In = [O.interactions[self.mem_n[a], self.mem_n[b]] for a, b in self.pairs]
        self.Is = [O.interactions[self.mem_s[a], self.mem_s[b]] for a, b in self.pairs]
        self.Ib = [O.interactions[self.mem_s[a], self.mem_s[b]] for a, b in self.bonds]

    # ---- one increment --------------------------------------------------------------------------
    def apply_pressure(self, p_rel, torn):
        O, V3 = self.O, self.V3
        newly = torn & ~self.torn
        for c in np.nonzero(newly)[0]:
            sp = self.Is[c].phys
            sp.ks = 0.0
            sp.shearForce = V3(0, 0, 0)
        self.torn = self.torn | torn
        x = self.positions()
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        f = -(p_rel * self.area)[:, None] * self.normal0           # force on a
        F = np.zeros((self.N, 3))
        T = np.zeros((self.N, 3))
        np.add.at(F, a, f)
        np.add.at(F, b, -f)
        np.add.at(T, a, np.cross(self.centroid - x[a], f))
        np.add.at(T, b, np.cross(self.centroid - x[b], -f))
        for i, cid in enumerate(self.clump):
            O.forces.setPermF(cid, V3(*F[i]))
            O.forces.setPermT(cid, V3(*T[i]))
        self.permF_p, self.permF, self.permT = F, F.copy(), T

    def kinetic(self):
        """Non-affine kinetic energy: velocities minus the least-squares affine field v0 + G x [J].

        The quasi-static motion itself (pull, lateral contraction) is affine on average and, with scaled
        masses, would otherwise dominate; what must stay small is the fluctuation about it.
        """
        O = self.O
        sts = [O.bodies[c].state for c in self.clump]
        v = np.array([tuple(st.vel) for st in sts])
        w = np.array([tuple(st.angVel) for st in sts])
        x = np.array([tuple(st.pos) for st in sts])
        X = np.column_stack([np.ones(len(x)), x])
        coef, *_ = np.linalg.lstsq(X, v, rcond=None)
        dv = v - X @ coef
        return 0.5 * float((self.mass[:, None] * dv ** 2).sum() + (self.inertia[:, None] * w ** 2).sum())

    def affine_velocity(self, x):
        """Velocity field growing linearly from the fixed support (0) to the pulled grains (vimp)."""
        out = np.zeros_like(x)
        for ax in range(3):
            pulled = self.blocked[:, ax] & (self.vimp[:, ax] != 0)
            if pulled.any():
                L = x[pulled, ax].mean()
                out[:, ax] = self.vimp[pulled, ax].mean() * x[:, ax] / L
        return out

    def elastic(self):
        e = 0.0
        for c in range(len(self.In)):
            fn = self.In[c].phys.normalForce.norm()
            if fn > 0:
                e += 0.5 * fn * fn / self.kn[c]
            if self.ks[c] > 0 and not self.torn[c]:
                fs = self.Is[c].phys.shearForce.norm()
                e += 0.5 * fs * fs / self.ks[c]
        if self.dil_lam != 0.0:
            e += self.dilatation()[3]
        return e

    def advance(self, p_rel, torn, n_steps, relax_dt, n_samples, dt_step=0.0, settle_max=0, ke_tol=0.0,
                eq_tol=0.0, eq_every=0):
        """One increment of ``n_steps`` x ``dt_step`` of time under the pressures ``p_rel``, then Ludwik
        relaxation over ``relax_dt``:
        - fixed stepping (``eq_tol`` = 0): ``n_steps`` DEM steps with the supports moving at their imposed
          velocities; if the state ends with kinetic/elastic above ``ke_tol``, at most ``settle_max`` steps
          with the supports held (:meth:`settle`);
        - equilibrium stepping (``eq_tol`` > 0): one predictor step moves every degree of freedom by its
          predicted increment (:meth:`predict`), then the supports are held and Cundall-damped steps go on
          until the unbalanced force ratio (:meth:`unbalanced`) is at most ``eq_tol`` and kinetic/elastic
          at most ``ke_tol``, checked every ``eq_every`` steps, at most ``settle_max`` steps (:meth:`hold`).
        Returns what :meth:`observe` returns, misc extended by (settle or hold steps, unbalanced force
        ratio of the end state, DEM steps taken, the largest grain's unbalanced force ratio and that
        grain's index: :meth:`unbalanced`)."""
        O = self.O
        if dt_step > 0:
            O.dt = float(dt_step)      # a shortened increment keeps its step count (masses stay as set up)
        self.apply_pressure(p_rel, torn.astype(bool))
        n_steps = int(n_steps)
        dt_inc = n_steps * O.dt
        ke_max = 0.0
        if eq_tol > 0:
            self.predict(dt_inc)
            self.time += dt_inc
            ke_end, settled, ke_max = self.hold(int(settle_max), float(eq_tol), ke_tol, max(1, int(eq_every)))
            taken = 1 + settled
        else:
            every = max(1, n_steps // max(1, int(n_samples)))
            for s in range(n_steps):
                self.step()
                if (s + 1) % every == 0:
                    ke_max = max(ke_max, self.kinetic())
            self.time += dt_inc
            ke_end = self.kinetic()
            settled = 0
            if settle_max > 0 and ke_end > ke_tol * self.elastic():
                ke_end, settled = self.settle(int(settle_max), ke_tol)
            taken = n_steps + settled
        unbalanced, worst, grain = self.unbalanced(largest=True)
        if relax_dt > 0:
            self.relax(relax_dt)
        out = self.observe(ke_max, ke_end)
        out[6] = np.append(out[6], [settled, unbalanced, taken, worst, grain])
        return out

    def free_mask(self):
        """(N, 3) bool: the translational degrees of freedom no support holds."""
        return ~self.blocked

    def unbalanced(self, largest=False):
        """Unbalanced force ratio of the state, YADE's measure (utils.unbalancedForce) restricted to what
        the supports leave free: the mean over grains with a free degree of freedom of
        |F_i,free| + |T_i,free| / l_i (total force and moment about the nucleus of contact, shear and
        pressure forces, with the components a support carries removed; l_i the grain's longest centre
        line) over the mean |F_n + F_s| of the channels carrying a contact or shear force [-]. 0 is
        static equilibrium. YADE's own function counts the support reactions of blocked components as
        unbalanced, hence this one (one pass over the bodies and interactions, ~1 ms at 100 grains).
        ``largest``: (mean ratio, the largest grain's |F_i,free| + |T_i,free| / l_i over the same mean
        channel force, that grain's index; -1 when no grain is free)."""
        O = self.O
        f = O.forces
        F = np.array([tuple(f.f(a) + f.f(b)) for a, b in zip(self.mem_n, self.mem_s)]) + self.permF
        T = np.array([tuple(f.t(a) + f.t(b)) for a, b in zip(self.mem_n, self.mem_s)]) + self.permT
        free = self.free_mask()
        rot_free = self.rot_free
        res = np.linalg.norm(np.where(free, F, 0.0), axis=1) + \
            np.linalg.norm(np.where(rot_free, T, 0.0), axis=1) / self.lever
        has_free = free.any(axis=1) | rot_free.any(axis=1)
        fc = np.array([i.phys.normalForce.norm() for i in self.In]) + \
            np.array([i.phys.shearForce.norm() for i in self.Is])
        fc = fc[fc > 0]
        if not has_free.any():
            return (0.0, 0.0, -1) if largest else 0.0
        if len(fc) == 0:
            mean = worst = 0.0 if not res[has_free].any() else float("inf")
        else:
            mean = float(res[has_free].mean() / fc.mean())
            worst = float(res[has_free].max() / fc.mean())
        if not largest:
            return mean
        return mean, worst, int(np.flatnonzero(has_free)[np.argmax(res[has_free])])

    def predicted_velocity(self):
        """The predicted velocity field of the increment about to start, (N, 3) translations [m/s] and
        (N, 3) rotations [rad/s]: the mean rates of the last increment, (x_k - x_k-1) / (t_k - t_k-1) and
        the rotation vector of R_k R_k-1^T (the axial vector of its skew part, small rotations) over
        t_k - t_k-1, from the states at the last two distinct increment starts (a coupling iteration after
        a restore, or a halving, starts again at the same clock and keeps the same prediction, so the
        mechanics answer depends on the pressures and the start state only); before two starts, the
        affine field of the loading, no rotation. (Predicting a repeat from the last iterate's own end
        state instead, measured on gs094 to strain 0.005: 4.6 coupling iterations per increment instead
        of 3.0 and no fewer DEM steps per advance, the answer then depending on the iteration history.)"""
        x, R = self.positions(), self.orientations()
        starts = getattr(self, "starts", [])
        if not starts or self.time > starts[-1][0]:
            self.starts = starts = (starts + [(self.time, x, R)])[-2:]
        if len(starts) == 2 and self.time == starts[1][0]:
            (t0, x0, R0), (t1, x1, R1) = starts
            return (x1 - x0) / (t1 - t0), rotation_vector(np.einsum("nij,nkj->nik", R1, R0)) / (t1 - t0)
        return self.affine_velocity(x), np.zeros((self.N, 3))

    def predict(self, dt_inc):
        """Predictor of equilibrium stepping: one DEM step of the set-up step dt0 in which every degree of
        freedom moves by its increment over ``dt_inc``: the supports exactly (v_imp dt_inc), the free ones
        by the predicted field (:meth:`predicted_velocity`) x dt_inc; the contact laws see the motion
        through the body velocities as in any step (incremental shear included). Then every free
        velocity is set to zero and the supports are held (the hold follows)."""
        O, V3 = self.O, self.V3
        v, w = self.predicted_velocity()
        scale = dt_inc / self.dt0
        O.dt = self.dt0
        for i, cid in enumerate(self.clump):
            st = O.bodies[cid].state
            st.vel = V3(*[scale * float(self.vimp[i][k] if self.blocked[i][k] else v[i][k]) for k in range(3)])
            st.angVel = V3(*[scale * float(w[i][k]) if self.rot_free[i][k] else 0.0 for k in range(3)])
        self.step()
        for cid in self.clump:
            st = O.bodies[cid].state
            st.vel = V3(0, 0, 0)
            st.angVel = V3(0, 0, 0)

    def hold(self, max_steps, tol, ke_tol, every):
        """Equilibrium stepping after the predictor: the supports held still (no physical time passes),
        Cundall-damped steps of dt0 until unbalanced() <= tol and kinetic <= ke_tol elastic, checked every
        ``every`` steps, at most ``max_steps``. A state whose forces balance (unbalanced <= tol) while
        grains still move is a force-free drift (a piece the tears cut loose: Cundall damping acts on
        forces only): its free velocities are set to zero. The pulled supports get their imposed
        velocities back at the end (the next increment's fixed stepping, or its prediction, needs them).
        Returns (kinetic energy at the end, steps taken, largest kinetic energy checked)."""
        O, V3 = self.O, self.V3
        O.dt = self.dt0
        # the forces of a step are those of the positions it starts from: one step first, so that the
        # check sees the forces of the state it judges
        self.step()
        done = 1
        ke_max = 0.0

        def check():
            # the energies only once the forces balance (a check is then ~2 passes over the channels)
            uf = self.unbalanced()
            ke = self.kinetic() if uf <= tol or done >= max_steps else float("nan")
            return uf, ke, uf <= tol and ke <= ke_tol * self.elastic()

        uf, ke, ok = check()
        while done < max_steps and not ok:
            if uf <= tol:
                ke_max = max(ke_max, ke)
                for i, cid in enumerate(self.clump):
                    st = O.bodies[cid].state
                    st.vel = V3(*[float(st.vel[k]) if self.blocked[i][k] else 0.0 for k in range(3)])
                    st.angVel = V3(0, 0, 0)
            n = min(every, max_steps - done)
            for _ in range(n):
                self.step()
            done += n
            uf, ke, ok = check()
        ke_max = max(ke_max, ke)
        for i, cid in enumerate(self.clump):
            st = O.bodies[cid].state
            st.vel = V3(*[float(self.vimp[i][k]) if self.blocked[i][k] else float(st.vel[k]) for k in range(3)])
        return ke, done, ke_max

    def settle(self, settle_max, ke_tol):
        """Hold the supports still and step on (no physical time passes) until the non-affine kinetic
        energy is below ke_tol of the elastic energy, at most settle_max steps: the quasi-static state of
        the increment's end position, reached by damping (Cundall's, and kinetic damping per block of
        steps) rather than by a longer increment. The steps are of the set-up step dt0 whatever the
        increment's: no physical time passes with the supports held, and with the masses scaled to dt0
        a settle at a halved increment's shorter step would need as many times more steps to come to
        rest (at 1/16 of dt0 after four halvings, 2000 steps damp what 125 steps of dt0 do)."""
        O, V3 = self.O, self.V3
        dt_increment, O.dt = O.dt, self.dt0
        moving = [i for i in range(self.N) if self.blocked[i].any() and np.any(self.vimp[i][self.blocked[i]] != 0)]
        for i in moving:
            O.bodies[self.clump[i]].state.vel = V3(*[0.0 if self.blocked[i][k] else float(O.bodies[self.clump[i]].state.vel[k])
                                                     for k in range(3)])
        done, check = 0, max(10, settle_max // 40)
        ke = self.kinetic()
        while done < settle_max and ke > ke_tol * self.elastic():
            # kinetic damping: start each block from rest, so a piece the tears have cut loose (a
            # mechanism: no force, and Cundall damping acts on forces only) stops instead of drifting on;
            # what the block then gains measures the unbalanced force that is left
            for i, cid in enumerate(self.clump):
                st = O.bodies[cid].state
                st.vel = V3(*[float(st.vel[k]) if self.blocked[i][k] else 0.0 for k in range(3)])
                st.angVel = V3(0, 0, 0)
            for _ in range(check):
                self.step()
            done += check
            ke = self.kinetic()
        for i in moving:
            st = O.bodies[self.clump[i]].state
            st.vel = V3(*[float(self.vimp[i][k]) if self.blocked[i][k] else float(st.vel[k]) for k in range(3)])
        O.dt = dt_increment
        return ke, done

    def relax(self, dt):
        """Ludwik (n = 0) relaxation, exact for a fixed total displacement, of compressed contacts and
        of the bonds inside grains (in tension or compression): adapters/mechanics/ludwik.py."""
        for j, ib in enumerate(self.Ib):
            bp = ib.phys
            de = float(ib.geom.penetrationDepth - bp.unp)                 # signed elastic closure
            if de == 0.0:
                continue
            a_new = float(relaxed_overlap(abs(de), self.bond_d[j], self.bond_kn[j], self.bond_area[j],
                                          self.k_lud, self.m_lud, dt))
            bp.unp = float(ib.geom.penetrationDepth - np.sign(de) * a_new)
        for c in range(len(self.In)):
            ip = self.In[c].phys
            fn = ip.normalForce.norm()
            if fn <= 0:
                continue
            de = fn / self.kn[c]                                      # elastic overlap
            de_new = float(relaxed_overlap(de, self.d0[c], self.kn[c], self.area[c], self.k_lud, self.m_lud, dt))
            ip.initD = float(ip.initD + (de - de_new))

    def observe(self, ke_max, ke_end):
        O = self.O
        x = self.positions()
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        du = (x[b] - self.x0[b]) - (x[a] - self.x0[a])
        opening = np.einsum("ij,ij->i", du, self.normal0)
        width = np.maximum(2 * self.h0 + opening, 0.0)
        # contact forces on grain b of each channel (YADE applies +F on id2, -F on id1)
        sgn_n = np.array([1.0 if i.id2 == self.mem_n[b] else -1.0 for i, b in zip(self.In, self.pairs[:, 1])])
        sgn_s = np.array([1.0 if i.id2 == self.mem_s[b] else -1.0 for i, b in zip(self.Is, self.pairs[:, 1])])
        Fn = np.array([tuple(i.phys.normalForce) for i in self.In]).reshape(-1, 3) * sgn_n[:, None]
        Fs = np.array([tuple(i.phys.shearForce) for i in self.Is]).reshape(-1, 3) * sgn_s[:, None]
        fn = np.linalg.norm(Fn, axis=1)
        fs = np.linalg.norm(Fs, axis=1)
        overlap = np.array([max(0.0, i.geom.penetrationDepth - i.phys.initD) for i in self.In])
        # total force on each grain (both members + pressure), summed over the blocked grains per face
        F = np.zeros((self.N, 3))
        for i in range(self.N):
            F[i] = np.array(tuple(O.forces.f(self.mem_n[i]))) + np.array(tuple(O.forces.f(self.mem_s[i])))
        F += self.permF
        el = self.elastic()
        # bond forces on their second body (for the sub-particle stresses of the bonded model)
        sgn_b = np.array([1.0 if i.id2 == self.mem_s[b] else -1.0 for i, b in zip(self.Ib, self.bonds[:, 1])])
        Fb = (np.array([tuple(i.phys.normalForce) for i in self.Ib]).reshape(-1, 3)
              + np.array([tuple(i.phys.shearForce) for i in self.Ib]).reshape(-1, 3)) * sgn_b.reshape(-1, 1)
        if self.dil_lam != 0.0:            # the dilatation term's force along the axial bonds, on their second body
            n_b = x[self.dil_bb] - x[self.dil_a]
            T = self.dilatation(x)[1]
            Fb[self.dil_b] -= (T / np.linalg.norm(n_b, axis=1))[:, None] * n_b
        for i in self.Ib:
            e_n, e_s = i.phys.normalForce.norm(), i.phys.shearForce.norm()
            if i.phys.kn > 0:
                el += 0.5 * e_n * e_n / i.phys.kn
            if i.phys.ks > 0:
                el += 0.5 * e_s * e_s / i.phys.ks
        # rotation of each grain since the set-up: R(t) R0^T (the clump's frame is its principal axes)
        rot = np.einsum("nij,nkj->nik", self.orientations(), self.R0).reshape(self.N, 9)
        return [width, fn, fs, overlap, F, x, np.array([ke_max, el, self.time, ke_end]), Fn + Fs, Fb, rot]

    def set_half_width(self, h0):
        """Solidification during the test: the gap 2 h0 of every channel from now on (the normal member's
        reference distance initD moves by the change of 2 h0, so the contact closes at the new gap) and the
        shear stiffness E_c A / (2 max(h0, h_min)) of the intact channels (the shear force stays: the
        member is incremental)."""
        h0 = np.asarray(h0, float)
        ks = self.Ec * self.area / (2 * np.maximum(h0, self.hmin))
        for c in range(len(h0)):
            ip = self.In[c].phys
            ip.initD = float(ip.initD - 2 * (self.h0[c] - h0[c]))
            if not self.torn[c]:
                self.Is[c].phys.ks = float(ks[c])
        self.h0, self.ks = h0.copy(), ks

    def save(self):
        """Keep the state an increment starts from, in place (:func:`snapshot`), and our own numbers."""
        self.kept = snapshot(self.O)
        self.saved = (self.torn.copy(), self.time, self.h0.copy(), self.ks.copy())

    def dump(self, path):
        """Checkpoint: the whole YADE scene to ``path`` (binary boost archive), our numbers returned: the
        torn set, the clock and the predictor's increment starts (clocks, positions, orientations)."""
        self.O.save(path)
        starts = getattr(self, "starts", [])
        return [self.torn.copy(), np.array(self.time), np.array([t for t, _, _ in starts], dtype=float),
                np.array([x for _, x, _ in starts], dtype=float).reshape(-1, self.N, 3),
                np.array([R for _, _, R in starts], dtype=float).reshape(-1, self.N, 3, 3), self.h0.copy()]

    def load(self, path, torn, clock, starts_t=None, starts_x=None, starts_R=None, h0=None):
        self.O.load(path)      # (the scene's initD and k_s already hold h0's gaps and stiffnesses)
        self.kept = None       # a state kept before belongs to the objects the load replaced
        self.torn, self.time = torn.astype(bool).copy(), float(clock)
        if h0 is not None:
            self.h0 = np.asarray(h0, float).copy()
            self.ks = self.Ec * self.area / (2 * np.maximum(self.h0, self.hmin))
        self.starts = [] if starts_t is None else [(float(t), x.copy(), R.copy())
                                                   for t, x, R in zip(starts_t, starts_x, starts_R)]
        self.refresh()

    def restore(self):
        """Back to the state :meth:`save` kept, written into the same bodies and interactions (no new
        objects: O.loadTmp rebuilt the scene and the rebuilt one stepped 2-3x slower at 1000 grains)."""
        if getattr(self, "kept", None) is None:
            raise RuntimeError("restore without a saved state (save after set-up or load)")
        rollback(self.O, self.kept)
        self.torn, self.time = self.saved[0].copy(), self.saved[1]
        self.h0, self.ks = self.saved[2].copy(), self.saved[3].copy()


# What a DEM step changes or this server sets, per object: everything else of the scene stays as set up
# (the interactions are explicit and never erased, the masses and shapes fixed). Geometry: the normal and
# contact point of the last step (the next step rotates the shear force from that normal), the rest is
# recomputed each step but kept too. The ClumpedMember spheres follow their clump, and are kept as well.
STATE_KEYS = ("se3", "vel", "angVel", "angMom")
GEOM_KEYS = ("normal", "contactPoint", "penetrationDepth", "shearInc", "twist", "bending", "twistCreep")
PHYS_KEYS = {
    "JCFpmPhys": ("normalForce", "shearForce", "initD", "crackJointAperture", "kn", "ks", "isBroken"),
    "CohFrictPhys": ("normalForce", "shearForce", "unp", "unpMax", "kn", "ks", "moment_twist", "moment_bending",
                     "cohesionBroken", "initCohesion"),
}


def _copy(v):
    """A value detached from the scene (YADE hands out its vectors and quaternions by reference)."""
    if isinstance(v, (float, int, bool)):
        return v
    if isinstance(v, tuple):
        return tuple(_copy(x) for x in v)
    return type(v)(v)


def snapshot(O):
    """The dynamic state of the scene ``O``: per body its STATE_KEYS, per interaction its GEOM_KEYS and
    its phys type's PHYS_KEYS (every attribute of a phys type not listed), and NewtonIntegrator's velocity
    gradient and velocity bound; with the objects they belong to."""
    bodies = [(b.state, {k: _copy(getattr(b.state, k)) for k in STATE_KEYS}) for b in O.bodies]
    intrs = []
    for i in O.interactions:
        g, p = i.geom, i.phys
        keys = PHYS_KEYS.get(type(p).__name__)
        pv = {k: _copy(getattr(p, k)) for k in keys} if keys else {k: _copy(v) for k, v in p.dict().items()}
        intrs.append((g, {k: _copy(getattr(g, k)) for k in GEOM_KEYS}, p, pv))
    newton = [e for e in O.engines if type(e).__name__ == "NewtonIntegrator"]
    eng = [(e, {"prevVelGrad": _copy(e.prevVelGrad), "maxVelocitySq": e.maxVelocitySq}) for e in newton]
    return bodies, intrs, eng, len(O.interactions)


def rollback(O, kept):
    """Write a :func:`snapshot` back into its objects (updateAttrs also sets what Python may only read)."""
    bodies, intrs, eng, n = kept
    if len(O.interactions) != n:
        raise RuntimeError(f"the scene has {len(O.interactions)} interactions, the kept state {n}: cannot restore")
    for st, v in bodies:
        st.updateAttrs(v)
    for g, gv, p, pv in intrs:
        g.updateAttrs(gv)
        p.updateAttrs(pv)
    for e, v in eng:
        e.updateAttrs(v)


def rotation_vector(R):
    """(N, 3) rotation vectors of the small rotations R (N, 3, 3): the axial vector of (R - R^T) / 2."""
    return 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)


def _text(a):
    return bytes(a.astype(np.uint8)).decode()


def encoded(text: str):
    """A text as the int64 array an error answer carries."""
    return np.frombuffer(text.encode(), dtype=np.uint8).astype(np.int64)


def open_pipes():
    """The request and answer pipes named by ``--in`` and ``--out`` (the adapter opens its ends first)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--in", dest="inp", required=True)
    ap.add_argument("--out", dest="out", required=True)
    args = ap.parse_args()
    return os.open(args.inp, os.O_RDONLY), os.open(args.out, os.O_WRONLY)


def sender(fout):
    """send(word, arrays): one framed answer written whole to ``fout``."""
    def send(word, arrays=()):
        view = memoryview(wire.pack(word, arrays))
        while view:
            view = view[os.write(fout, view):]
    return send


def requests(fin):
    """The framed requests read from ``fin`` until the adapter closes its end."""
    while True:
        try:
            yield wire.read_message(lambda n: read_exact(fin, n))
        except EOFError:
            return


def main():
    fin, fout = open_pipes()
    scene = Scene()
    send = sender(fout)
    for word, arrs in requests(fin):
        try:
            if word == "quit":
                send("ok")
                break
            elif word == "setup":
                send("ok", scene.setup(*arrs))
            elif word == "advance":
                p, torn, ctrl = arrs
                send("ok", scene.advance(p, torn, *ctrl))
            elif word == "half_width":
                scene.set_half_width(arrs[0])
                send("ok")
            elif word == "save":
                scene.save()
                send("ok")
            elif word == "dump":
                send("ok", scene.dump(_text(arrs[0])))
            elif word == "load":
                scene.load(_text(arrs[0]), arrs[1], float(arrs[2]), *arrs[3:])
                send("ok")
            elif word == "restore":
                scene.restore()
                send("ok")
            else:
                send("error", [encoded(f"unknown command {word}")])
        except Exception as exc:  # report, then stop: the adapter raises with this text
            import traceback
            send("error", [encoded(f"{type(exc).__name__}: {exc}\n" + traceback.format_exc())])
            break
    os.close(fout)
    os.close(fin)


if __name__ == "__main__":
    main()
