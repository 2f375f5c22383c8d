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


def make_flow_solver(name: str, network, box, linear_solver: str = "cg", rtol: float = 1e-12) -> FlowSolver:
    return SOLVERS[name](network, box, linear_solver=linear_solver, rtol=rtol)
