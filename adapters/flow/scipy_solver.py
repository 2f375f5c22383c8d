"""In-process flow solver: the discrete problem of :mod:`adapters.flow.base`, assembled with numpy.

Held nodes are eliminated exactly (the reduced system on free nodes is SPD); the linear solve is a
direct sparse factorisation or conjugate gradients preconditioned by algebraic multigrid (pyamg),
warm-started from the old pressure (classical Ruge-Stuben AMG, see ``_pcg``); "auto" factorises a problem
with no pressure face, as FreeFEM does (base.factorises).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import FlowProblem, FlowSolver, face_flows, factorises, inflow_vector, operator_parts


class ScipyFlow(FlowSolver):
    name = "scipy"

    def __init__(self, network, box, linear_solver: str = "cg", rtol: float = 1e-12):
        super().__init__(network, linear_solver, rtol)
        self.box = np.asarray(box, float)
        self.last_iterations = 0

    def assemble(self, problem: FlowProblem):
        net = self.network
        K, lump, src = operator_parts(net, problem)
        b = lump * problem.p_old - src
        for load in inflow_vector(net, problem, self.box):
            b += load
        A = (K + sp.diags(lump)).tocsr()
        held = problem.held.copy()
        value = np.where(problem.held, problem.held_value, 0.0)
        for j, t in enumerate(problem.bc_type):
            if t == "pressure":
                on = net.node_face[:, j]
                held |= on
                value[on] = problem.bc_value[j]
        return A, b, held, value

    def solve(self, problem: FlowProblem) -> np.ndarray:
        A, b, held, value = self.assemble(problem)
        free = ~held
        p = value.copy()
        Aff = A[free][:, free].tocsr()
        rhs = b[free] - A[free][:, held] @ value[held]
        if not free.any():
            self._last = (problem, p.copy())
            return p
        if factorises(self.linear_solver, problem.bc_type):
            p[free] = spla.spsolve(Aff.tocsc(), rhs)
        else:
            p[free] = self._pcg(Aff, rhs, problem.p_old[free])
        if not np.all(np.isfinite(p)):
            raise FloatingPointError("scipy flow: non-finite pressure")
        self._last = (problem, p.copy())
        return p

    @property
    def last_face_flows(self) -> np.ndarray:
        """Net outflow of each face [m3/s] of the last solve, from this solver's own assembly (base.py)."""
        problem, p = self._last
        return face_flows(self.network, problem, p, self.box)

    def _pcg(self, A, b, x0):
        """CG preconditioned by classical (Ruge-Stuben, theta = 0.5) AMG, stopped on a backward-error measure.

        Classical AMG beat smoothed aggregation on these networks (h^3 contrasts, slivers): 49 against
        80 iterations at 8000 grains, 1.9 s against 3.6 s (measured, rtol 1e-8).

        Stop when |r| <= rtol (|b| + |2 diag(A) x|): |A||x| is approximated by 2 diag(A)|x| (exact for
        a matrix with non-positive off-diagonals and zero row sums, as the stiffness part is). A test
        relative to |b| alone cannot be met when the pressure has a large uniform part (closed
        networks: |A||x| >> |b|) because of round-off in A x. FreeFEM's CG uses the same test.
        """
        import pyamg
        ml = pyamg.ruge_stuben_solver(A, max_coarse=500, coarse_solver="splu", strength=("classical", {"theta": 0.5}))
        M = ml.aspreconditioner(cycle="V")
        d2 = 2.0 * A.diagonal()
        x = x0.copy()
        r = b - A @ x
        try:
            z = M @ r        # the coarse LU is factorised on first use
        except RuntimeError:
            # a small liquid pocket left by tears whose compressibility term is below round-off of its
            # conductance makes the Galerkin coarse matrix exactly singular: a pseudo-inverse coarse solve
            # is as good a preconditioner there (the CG stop below is unchanged)
            ml = pyamg.ruge_stuben_solver(A, max_coarse=500, coarse_solver="pinv", strength=("classical", {"theta": 0.5}))
            M = ml.aspreconditioner(cycle="V")
            z = M @ r
        pp = z.copy()
        rz = r @ z
        nb = np.linalg.norm(b)
        self.last_iterations = 0
        for it in range(1, 1001):
            if np.linalg.norm(r) <= self.rtol * (nb + np.linalg.norm(d2 * x)):
                self.last_iterations = it - 1
                return x
            Ap = A @ pp
            alpha = rz / (pp @ Ap)
            x += alpha * pp
            r -= alpha * Ap
            z = M @ r
            rz_new = r @ z
            pp = z + (rz_new / rz) * pp
            rz = rz_new
        raise FloatingPointError(f"scipy flow: AMG-CG did not reach the backward error {self.rtol:g} in 1000 "
                                 f"iterations (|r| = {np.linalg.norm(r):.3e}, |b| = {nb:.3e})")
