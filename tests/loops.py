"""Coupling loops built from a case for tests that bring their own mechanics or flow solver (the run
assembles the same pieces in workflow/modules.py, from the case's solvers)."""
from __future__ import annotations

from adapters.coupling.loop import IncrementLoop
from adapters.coupling.monolithic import MonolithicLoop
from adapters.failure import failure_rule
from adapters.flow.participant import FlowParticipant
from adapters.mechanics import make_mechanics_solver, make_reference


def participant(case, ms, solver=None) -> FlowParticipant:
    s = case.settings
    h = ms.channels.half_width
    return FlowParticipant(ms.network, len(h), s.flow, s.material, float(h.mean()), s.geometry.box,
                           compressible=s.effects.compressibility, solver=solver)


def rule(case, ms):
    """The case's failure rule, None with effects.failure off."""
    s = case.settings
    return failure_rule(ms.network, len(ms.channels.half_width), s.failure, s.material) if s.effects.failure else None


def partitioned(case, ms, mech, solver=None, imposed_pressure=None) -> IncrementLoop:
    """The partitioned loop of ``case`` with ``mech`` and the flow ``solver`` (None: no flow)."""
    s = case.settings
    flow = participant(case, ms, solver) if solver is not None else None
    return IncrementLoop(s.coupling, s.material, ms, mech, flow, rule(case, ms), s.mechanics.ke_ratio_max,
                         imposed_pressure=imposed_pressure)


def monolithic(case, ms, mech) -> MonolithicLoop:
    s = case.settings
    return MonolithicLoop(s.coupling, s.material, ms, mech, participant(case, ms), rule(case, ms))


def reference(case, ms):
    """The case's reference mechanics."""
    s = case.settings
    return make_reference(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity)


def mechanics(case, ms):
    """The case's mechanics solver (mechanics.solver)."""
    s = case.settings
    return make_mechanics_solver(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity)
