"""Monolithic reference scheme: grain equilibrium and network mass balance as one Newton system per increment.

One process, neither YADE nor FreeFEM: the reference mechanics (adapters/mechanics/reference.py, the
lumped grain model solved statically) and the network flow assembled as in adapters/flow/base.py
(the scipy assembly), solved together. Unknowns: q (grain translations and rotations, free degrees of
freedom) and p (nodal liquid pressure, free nodes). Residuals:
  mechanics  R_m(q, p) = dPi/dq = -(f_int(q) + L p_rel(p) + f_reg(q))                    [N, N m]
             p_rel = E MP p - p_a on every channel of a liquid cluster (E MP: the cluster mean of the channel
             means, the same interface assumption as the partitioned scheme), 0 on torn/closed ones
  flow       R_f(q, p) = K(h) p + m(h) (p - p_old) + s(w) - q_in                          [m3/s]
             k_t = 2 h_t^3 / (3 mu), m_i = sum_t (2 h_t / (K_l dt)) A_t / 3,
             s_i = sum_t (w_c - w_c,start) / dt A_t / 3,  h_t = w_c / 2,  w = max(0, 2 h0 + B_w q)
Newton matrix (exact but for the jumps of the active sets), with the cluster pressures x = MP p as
extra unknowns so that it stays sparse (E: the cluster of each channel):
  [ K_m(active)         0            -L E ] [dq]     [R_m]
  [ (dR_f/dw) B_w       K + diag(m)   0   ] [dp] = - [R_f]
  [ 0                   -MP           I   ] [dx]     [ 0 ]
  dR_f/dw_c over the wet triangles t of c: (h_t^2 / mu) (G_t p_t)_i + (1/(K_l dt)) (A_t/3)(p_i - p_old,i) + A_t / (3 dt)
Sets: compressed contacts (gap < 0) are re-evaluated at every Newton iterate; the wet triangles
(the flow participant's rule of flow.closed_channels: the intact ones with the film, those with
h > h_closed when dry) are held fixed within a Newton solve and updated from its answer until they
settle (switching them inside Newton made the residual jump); nodes are held at p_a where no wet
triangle touches them or their cluster has nothing fixing its pressure; crack-front nodes (shared by a
torn and an intact triangle) found above p_a are held at p_a and released again when, at convergence,
their reaction says the crack would have to supply liquid (complementarity: held <=> liquid expelled,
free <=> p <= p_a). Rows and columns are equilibrated before the sparse LU solve (forces ~1e-2 N,
flow rates ~1e-15 m3/s); Armijo backtracking on the scaled residuals. Converged: the contact set is
that of the previous iterate and both backward errors are below coupling.newton_tol,
  |R_m| <= tol max(|f_int|, |L p_rel|),  |R_f| <= tol (|b| + 1e-6 |2 diag(A) p|), b = m p_old - s
(max norms over the free unknowns; the second flow term only lifts the measure above round-off; the
update itself cannot serve: the liquid's stiffness amplifies round-off in q into p). A round where
Newton fails is solved again by continuation in the regularisation eps (1e-2, 1e-3, ... down to
mechanics.regularisation). Then the failure rule; new tears start a new round from the current
iterate; an increment that does not converge in coupling.newton_max_iterations is halved (as partitioned).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..flow.base import is_wet, stiffness_pattern
from .loop import (CouplingDiverged, IncrementResult, initial_interface, interface_state, limit_step, torn_inflow,
                   liquid_clusters, restore_interface, step_with_halvings)


def cluster_parts(P: sp.csr_matrix, lab: np.ndarray, m: int, area: np.ndarray):
    """MP (m x n_nodes): MP p = area-weighted mean over each cluster of the channel means P p, and
    E (C x m): the cluster of each channel (rows of channels outside every cluster, lab = -1, empty)."""
    C = len(lab)
    sel = np.nonzero(lab >= 0)[0]
    den = np.bincount(lab[sel], weights=area[sel], minlength=m)
    M = sp.csr_matrix((area[sel] / den[lab[sel]], (lab[sel], sel)), shape=(m, C))   # cluster means
    E = sp.csr_matrix((np.ones(len(sel)), (sel, lab[sel])), shape=(C, m))           # back to channels
    return (M @ P).tocsr(), E


def cluster_load(P, lab, m, area, p, p_a):
    """Relative cluster pressure on every channel, E MP p - p_a, zero outside every cluster [Pa]."""
    if m == 0:
        return np.zeros(len(lab))
    MP, E = cluster_parts(P, lab, m, area)
    return np.where(lab >= 0, E @ (MP @ p) - p_a, 0.0)


class MonolithicLoop:
    """Same interface and halving as :class:`~adapters.coupling.loop.IncrementLoop`, composed of the
    reference mechanics ``mech`` (its operators: :meth:`ReferenceMechanics.gap`, ``width``, ``raw_width``,
    ``internal_force``, ``regularisation_force``, ``stiffness``, ``pressure_load``, ``prescribed``,
    ``accept``, the opening operator ``Bw`` and the ``fixed`` degrees of freedom), the flow participant
    ``flow`` (its problems, crack front, channel means and assembly), the failure rule ``failure`` (None:
    no tears) and the liquid clusters. ``coupling`` and ``material`` are the case's settings.
    ``IncrementResult.residuals`` holds the backward error reached in each tear round."""

    def __init__(self, coupling, material, ms, mech, flow, failure=None):
        self.ms, self.mech, self.flow, self.failure, self.cp = ms, mech, flow, failure, coupling
        self.p_a = material.p_a
        self.K_l = material.K_l
        self.p_limit = material.K_l      # the bound on a pressure of the Newton iterates [Pa]
        self.mu = material.mu_l
        initial_interface(self, ms, self.p_a)
        self.p_nodal = np.full(ms.network.n_nodes, self.p_a)
        self.cl = liquid_clusters(ms, flow, failure, self.p_a)
        self.h_closed = flow.h_closed
        self.tol = coupling.newton_tol
        self.max_it = coupling.newton_max_iterations
        net = ms.network
        self.tri_third = net.tri_area() / 3.0
        self._wet = None
        self.d_mean = mech.mean_distance
        self.G = stiffness_pattern(net).G          # the P1 pattern: G_t per triangle

    def step(self, dt: float) -> IncrementResult:
        return step_with_halvings(self._try, self.mech.restore, dt, self.cp.max_halvings)

    def checkpoint_state(self) -> dict:
        """The scheme's state between increments (plain arrays)."""
        return interface_state(self)

    def restore_state(self, d: dict) -> None:
        restore_interface(self, d)

    def _flow_jacobian(self, prob, p, w, dt) -> sp.csr_matrix:
        """dR_f/dw (n_nodes x C) at the current iterate (no h-derivative where the imposed wet set holds h)."""
        net = self.ms.network
        G = self.G
        tri = net.triangles
        wet = is_wet(prob.h, prob.h_closed, prob.torn)
        t = np.nonzero(wet)[0]
        h = prob.h[t]
        live = (0.5 * w[net.tri_channel[t]] > prob.h_closed).astype(float)[:, None]     # h is not held
        kp = live * np.einsum("tij,tj->ti", G[t], p[tri[t]]) * (h * h / self.mu)[:, None]
        comp = live * (prob.inv_dt / self.K_l) * self.tri_third[t][:, None] * (p[tri[t]] - prob.p_old[tri[t]])
        src = np.repeat((self.tri_third[t] / dt)[:, None], 3, axis=1)
        vals = (kp + comp + src).ravel()
        rows = tri[t].ravel()
        cols = np.repeat(net.tri_channel[t], 3)
        return sp.csr_matrix((vals, (rows, cols)), shape=(net.n_nodes, self.C))

    def _evaluate(self, q, p, w_start, dt, torn, front_held, MP, E, in_cluster, L, q_start, wdof):
        """Residuals of both balances at (q, p); held nodes take their held value."""
        mech = self.mech
        fq = ~mech.fixed
        w_raw = mech.raw_width(q)
        w = np.maximum(w_raw, 0.0)
        inflow = self._inflow[0]
        src = (w - w_start) / dt if inflow is None else (w - w_start) / dt - inflow
        prob = self.flow.increment_problem(w, src, torn, dt, self.p_nodal, wet=self._wet)
        prob.held = prob.held | front_held
        A, b, held, value = self.flow.assemble(prob)
        p = p.copy()
        p[held] = value[held]
        fp = ~held
        p_rel = np.where(in_cluster, E @ (MP @ p) - self.p_a, 0.0)
        f_int = mech.internal_force(q, torn)
        f_p = L @ p_rel
        R_m = -(f_int + f_p + mech.regularisation_force(q, q_start))[fq] * wdof
        R_f = (A @ p - b)[fp]
        m_scale = max(float(np.abs(f_int[fq] * wdof).max()), float(np.abs(f_p[fq] * wdof).max()), 1e-300)
        # |b| = |m p_old - s| is the compressibility scale that fixes the uniform part of p (a measure on
        # |A||p| alone would leave that part uncertain by tol x stiffness / compressibility ~ 1e5-1e8 tol);
        # 1e-6 |2 diag(A) p| keeps the measure above the round-off of A p (~1e-16 |A||p|)
        f_scale = max(float(np.abs(b[fp]).max()) + 1e-6 * float(np.abs(2 * A.diagonal()[fp] * p[fp]).max()),
                      1e-300) if fp.any() else 1.0
        # reaction at the held front nodes: the volume rate the crack would have to supply [m3/s]
        supply = (A @ p - b)[front_held]
        return dict(q=q, p=p, prob=prob, A=A, held=held, w=w, w_raw=w_raw, R_m=R_m, R_f=R_f, m_scale=m_scale,
                    f_scale=f_scale, front=self.flow.crack_front(prob), supply=supply)

    def _solve_round(self, dt, torn, lab, m, w_start, q, p, q_start, t_end, L):
        """One torn set: Newton from the current iterate; if that fails, continuation in the
        regularisation, eps = 1e-2, 1e-3, ... down to mechanics.regularisation, each stage starting from
        the last (the mechanisms left by tears make the first Newton steps huge and the line search
        crawl; with a stiffer drag they are well posed, and the answer moves smoothly with eps)."""
        try:
            return self._passes(dt, torn, lab, m, w_start, q, p, q_start, t_end, L)
        except CouplingDiverged as exc:
            if exc.reason != "iterations":
                raise
        mech = self.mech
        target = mech.eps
        stages = [e for e in 10.0 ** np.arange(-2, -13, -1) if e > target * 1.0001] + [target]
        total = 0
        try:
            for eps in stages:
                mech.eps = eps
                q, p, its, be = self._passes(dt, torn, lab, m, w_start, q, p, q_start, t_end, L)
                total += its
        finally:
            mech.eps = target
        return q, p, total, be

    def _passes(self, dt, torn, lab, m, w_start, q, p, q_start, t_end, L, passes: int = 8):
        """The wet set (the flow participant's rule; with ``flow.closed_channels = "dry"`` h > h_closed) is held
        fixed during a Newton solve and updated from its answer until it no longer changes: switching it
        inside Newton makes the residual jump (nodes become held). With the film rule it is the intact set
        and one pass suffices."""
        net = self.ms.network
        self._wet = self.flow.wet(self.mech.width(q), torn)[net.tri_channel]
        total = 0
        for _ in range(passes):
            q, p, its, be = self._newton(dt, torn, lab, m, w_start, q, p, q_start, t_end, L)
            total += its
            wet = self.flow.wet(self.mech.width(q), torn)[net.tri_channel]
            switching = int((wet != self._wet).sum())
            if switching == 0:
                return q, p, total, be
            self._wet = wet
        raise CouplingDiverged(f"the wet channel set did not settle in {passes} monolithic Newton solves "
                               f"({switching} triangles switched in the last)", 0, "iterations")

    def _newton(self, dt, torn, lab, m, w_start, q, p, q_start, t_end, L):
        """Newton on (q, p) for a fixed torn set with Armijo backtracking on the scaled residuals.
        Returns q, p, iterations and the backward error reached."""
        mech = self.mech
        MP, E = cluster_parts(self.flow.P, lab, m, self.cl.area)
        LE = -(L @ E).tocsr()
        in_cluster = lab >= 0
        fq = ~mech.fixed
        q = q.copy()
        q[mech.fixed] = mech.prescribed(t_end)[mech.fixed]
        # torques are measured as forces at the mean nuclei distance
        wdof = np.tile(np.r_[np.ones(3), np.full(3, 1.0 / self.d_mean)], mech.N)[fq]
        front_held = np.zeros(self.ms.network.n_nodes, dtype=bool)
        releases = 0
        args = (w_start, dt, torn, front_held, MP, E, in_cluster, L, q_start, wdof)
        ev = self._evaluate(q, p, *args)
        prev = None
        be = np.inf
        for it in range(1, self.max_it + 2):
            q, p = ev["q"], ev["p"]
            active = mech.gap(q) < 0
            be_m = float(np.abs(ev["R_m"]).max()) / ev["m_scale"] if len(ev["R_m"]) else 0.0
            be_f = float(np.abs(ev["R_f"]).max()) / ev["f_scale"] if len(ev["R_f"]) else 0.0
            be = max(be_m, be_f)
            if not np.all(np.isfinite(p)) or np.abs(p).max() > 10 * self.p_limit:
                raise CouplingDiverged(f"unphysical pressure {np.abs(p).max():.3e} Pa in the monolithic Newton "
                                       f"iterations", 0, "pressure")
            # the crack front holds no over-pressure: nodes pushed above p_a join the held set
            over = ev["front"] & ~front_held & ~ev["held"] & (p > self.p_a)
            if over.any():
                front_held |= over
                ev = self._evaluate(q, p, *args)
                prev = None
                continue
            if be <= self.tol and prev is not None and np.array_equal(prev, active):
                # complementarity on the front: a held node must expel liquid into the crack; one that would
                # need liquid from it (the air cannot supply any) is released to suction
                need = ev["supply"] > self.tol * ev["f_scale"]
                if need.any() and releases < 5:
                    releases += 1
                    front_held[np.nonzero(front_held)[0][need]] = False
                    ev = self._evaluate(q, p, *args)
                    prev = None
                    continue
                self._final = (ev["prob"], ev["p"], front_held.copy())   # the liquid balance's solve
                return q, p, it - 1, be
            if it > self.max_it:
                break
            prev = active
            # the block Newton system (exact Jacobian for these sets), equilibrated and factorised
            prob, A, held = ev["prob"], ev["A"], ev["held"]
            fp = ~held
            Km = mech.stiffness(torn, active)
            Jfq = self._flow_jacobian(prob, p, ev["w"], dt) @ sp.diags((ev["w_raw"] > 0).astype(float)) @ mech.Bw
            # cluster pressures x = MP p as extra unknowns keep the matrix sparse (L E MP would couple every
            # grain to every node of its cluster); their rows x - MP p = 0 hold exactly at every iterate
            J = sp.bmat([[Km[fq][:, fq], None, LE[fq]],
                         [Jfq[fp][:, fq], A[fp][:, fp], None],
                         [None, -MP[:, fp], sp.identity(m, format="csr")]], format="csr")
            r = np.concatenate([ev["R_m"] / wdof, ev["R_f"], np.zeros(m)])
            rs = 1.0 / np.maximum(abs(J).max(axis=1).toarray().ravel(), 1e-300)
            Jr = sp.diags(rs) @ J
            cs = 1.0 / np.maximum(abs(Jr).max(axis=0).toarray().ravel(), 1e-300)
            try:
                dz = cs * spla.spsolve((Jr @ sp.diags(cs)).tocsc(), -rs * r)
            except RuntimeError as exc:        # singular factor
                raise CouplingDiverged(f"monolithic Newton matrix is singular ({exc})", 0, "iterations") from None
            if not np.all(np.isfinite(dz)):
                raise CouplingDiverged("monolithic Newton step is not finite", 0, "pressure")
            dq = np.zeros_like(q)
            dq[fq] = dz[:int(fq.sum())]
            dp = np.zeros_like(p)
            dp[fp] = dz[int(fq.sum()):int(fq.sum()) + int(fp.sum())]
            # Armijo backtracking on phi = |R_m / m_scale|^2 + |R_f / f_scale|^2 (scales of this iterate)
            ms_, fs_ = ev["m_scale"], ev["f_scale"]

            def phi(e):
                return float((e["R_m"] / ms_) @ (e["R_m"] / ms_)) + float((e["R_f"] / fs_) @ (e["R_f"] / fs_))
            phi0 = phi(ev)
            alpha = 1.0
            while True:
                trial = self._evaluate(q + alpha * dq, p + alpha * dp, *args)
                if phi(trial) <= (1 - 1e-4 * alpha) * phi0 or alpha < 1e-3:
                    break
                alpha *= 0.5
            ev = trial
        raise CouplingDiverged(f"monolithic Newton did not converge in {self.max_it} iterations (backward error "
                               f"{be:.3e} > coupling.newton_tol = {self.tol:g})", 0, "iterations")

    def _try(self, dt: float) -> IncrementResult:
        mech = self.mech
        mech.save()
        w_start = self.width.copy()
        torn = self.torn.copy()
        q_start = mech.q.copy()
        t_end = mech.time + dt
        L = mech.pressure_load(q_start)
        lab, m = self.cl.clusters(w_start, torn)
        q, p = q_start.copy(), self.p_nodal.copy()
        n_new, n_limit, total, errors = 0, 0, 0, []
        torn_from = self.torn & ~self.deferred     # (tears the last increment deferred deliver in this one)
        wet_start = self.flow.wet(w_start, torn_from)
        deferred = np.zeros(self.C, dtype=bool)
        while True:
            self._inflow = torn_inflow(self.failure, torn_from, torn, wet_start, w_start, dt)
            try:
                q, p, its, be = self._solve_round(dt, torn, lab, m, w_start, q, p, q_start, t_end, L)
            except CouplingDiverged as exc:
                raise CouplingDiverged(str(exc), n_new, exc.reason) from None
            total += its
            errors.append(be)
            w = mech.width(q)
            pc = self.flow.channel_means(p, torn)
            if self.failure is not None:
                # the capillary limit, as the partitioned loop applies it: a cluster whose equilibrium lies
                # below x_lim - step tears the generation that fails there (on x_lim - step plus the
                # deviations of the last accepted field), not everything the deep root would tear
                x = self.cl.cluster_mean(pc, lab, m)
                dev = self.failure.limit_deviation(self.p_dev)
                x_lim = self.failure.first_tear_pressure(0.5 * w, torn, lab, m, dev)
                at = x_lim - limit_step(x_lim, self.p_a, self.cp)
                limited = np.isfinite(x_lim) & (x < at)
                if limited.any():
                    new = self.failure.limit_generation(at, lab, limited, dev, 0.5 * w, torn)
                    n_limit += int((new & ~torn).sum())
                else:
                    dev = self.cl.deviations(pc, w, torn) if self.failure.cluster_pressure else 0.0
                    new = self.failure.apply(self.failure.tested(pc, dev), 0.5 * w, torn)
                    if (new & ~torn).any() and self.failure.deferred:
                        # failure.cascade = "next_increment": torn from the next increment on
                        n_new += int((new & ~torn).sum())
                        deferred = new & ~torn
                        break
                if (new & ~torn).any():
                    n_new += int((new & ~torn).sum())
                    torn = new
                    lab, m = self.cl.clusters(w, torn)
                    continue
            break
        p_mech = cluster_load(self.flow.P, lab, m, self.cl.area, p, self.p_a)
        st = mech.accept(q, q_start, t_end, torn, p_mech, dt)
        liquid = self.flow.liquid_balance(dt, w, torn, w_start, torn_from, wet_start, *self._inflow[1:],
                                          last=self._final)
        if deferred.any():
            torn = torn | deferred
            pc = np.where(deferred, self.p_a, pc)
        self.deferred = deferred
        self.torn = torn
        self.width = st.width
        self.p_channel = pc
        self.p_nodal = p
        self.p_dev = self.cl.deviations(pc, st.width, torn)
        # verified by construction: Newton stopped on the backward errors of both balances (the last one is
        # reported where the partitioned loop reports its volume residual)
        return IncrementResult(dt, st, pc.copy(), p.copy(), torn.copy(), n_new, total, errors, p_mech=p_mech,
                               volume_residual=float(errors[-1]) if errors else 0.0, limit_tears=n_limit,
                               liquid=liquid)
