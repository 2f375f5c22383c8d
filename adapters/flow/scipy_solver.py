"""In-process flow solver: the discrete problem of :mod:`adapters.flow.base`, assembled with numpy.

Held nodes are eliminated exactly (the reduced system on free nodes is SPD); the linear solve is a
direct sparse factorisation or conjugate gradients preconditioned by smoothed-aggregation AMG (pyamg),
warm-started from the old pressure.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .base import FlowProblem, FlowSolver, face_areas, inflow_vector, stiffness, wet_mask


class ScipyFlow(FlowSolver):
    name = "scipy"

    def __init__(self, network, box, linear_solver: str = "cg", rtol: float = 1e-12):
        super().__init__(network, linear_solver, rtol)
        self.box = np.asarray(box, float)
        self.last_iterations = 0

    def assemble(self, problem: FlowProblem):
        net = self.network
        wet = wet_mask(problem)
        k = np.where(wet, 2 * problem.h ** 3 / (3 * problem.mu), 0.0)
        K = stiffness(net, k)
        area = net.tri_area()
        tri = net.triangles
        n = net.n_nodes
        lump = np.bincount(tri.ravel(), weights=np.repeat(np.where(wet, 2 * problem.h, 0) * area / 3, 3),
                           minlength=n) * (problem.inv_dt / problem.K_l)
        b = -np.bincount(tri.ravel(), weights=np.repeat(np.where(wet, problem.source, 0) * area / 3, 3),
                         minlength=n)
        b += lump * problem.p_old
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
            return p
        if self.linear_solver == "direct":
            p[free] = spla.spsolve(Aff.tocsc(), rhs)
        else:
            import pyamg
            ml = pyamg.smoothed_aggregation_solver(Aff, symmetry="hermitian", max_coarse=200)
            x0 = problem.p_old[free]
            res = []
            x = ml.solve(rhs, x0=x0, tol=self.rtol, accel="cg", maxiter=500, residuals=res)
            self.last_iterations = len(res) - 1
            r = np.linalg.norm(rhs - Aff @ x)
            if not np.isfinite(r) or r > max(self.rtol * 1e3, 1e-6) * max(np.linalg.norm(rhs), 1e-300):
                raise FloatingPointError(f"scipy flow: CG did not converge (residual {r:.3e})")
            p[free] = x
        if not np.all(np.isfinite(p)):
            raise FloatingPointError("scipy flow: non-finite pressure")
        return p
