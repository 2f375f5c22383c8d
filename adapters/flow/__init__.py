"""Flow module (FFM) adapters: ``make_flow_solver(name, network, box, linear_solver, rtol)`` starts the solver
``flow.solver`` names (FreeFEM, or scipy in process) on the channel network in the box [m];
adapters/flow/participant.py is the flow side of the coupling built on it."""
from __future__ import annotations

from .base import FlowProblem, FlowSolver, channel_fluxes, face_flows, isolated_nodes  # noqa: F401 (the package's public names)


def _freefem(network, box, **kw):
    from .freefem import FreeFemFlow
    return FreeFemFlow(network, box, **kw)


def _scipy(network, box, **kw):
    from .scipy_solver import ScipyFlow
    return ScipyFlow(network, box, **kw)


SOLVERS = {"freefem": _freefem, "scipy": _scipy}
# flow.linear_solver = "auto": FreeFEM factorises (UMFPACK) a problem with no pressure face
# (base.factorises) and iterates otherwise. Its Jacobi-preconditioned CG stops on a backward error
# that cannot see the uniform part of a closed network's pressure, which only the compressibility term
# fixes: the network's liquid balance was off by up to 4.5e-4 of its volume per increment at rtol 1e-10,
# against 1e-9 factorised. The factorisation costs the same up to 1000 grains (15 / 17 ms at 100, 0.26 /
# 0.23 s at 1000) but 4x the CG at 8000 (26.6 / 6.2 s, a steady permeability problem, machine loaded;
# `make bench BENCH=flow`), where a pressure face fixes the mode and CG is as good. scipy's AMG-CG has the
# same blind spot: gs094 with the reference mechanics (`make case CASE=gs094 SET="mechanics.solver=reference
# flow.solver=scipy mechanics.max_strain=0.003"`) left the balance 1.2e-5 off per increment, 7e-10
# factorised, so scipy's "auto" factorises the closed problems too (base.factorises).
AUTO_LINEAR = {"freefem": "auto", "scipy": "auto"}


def make_flow_solver(name: str, network, box, linear_solver: str = "auto", rtol: float = 1e-12) -> FlowSolver:
    """The flow solver ``name`` with ``linear_solver`` "cg", "direct" or "auto" (AUTO_LINEAR)."""
    linear = AUTO_LINEAR[name] if linear_solver == "auto" else linear_solver
    return SOLVERS[name](network, box, linear_solver=linear, rtol=rtol)
