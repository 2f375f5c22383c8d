"""Which modules a scene runs: solvers are created only for the effects the case switches on.

A scene asks ``modules.flow()`` or ``modules.mechanics()``; the solver process starts on the first
call and only if its effect (``effects.flow`` / ``effects.deformation``) is on, otherwise the call
raises. So a permeability scene (flow only) never starts YADE and a dry test never starts FreeFEM.
``started`` lists what was actually started; every summary records it.
With ``coupling.scheme = "monolithic"`` the mechanics is the in-process reference model whatever
``mechanics.solver`` says, and a coupled scene solves the flow inside its Newton system: no flow
solver is started for it (``Modules.flow`` is then not called by the tensile scene).
"""
from __future__ import annotations


class ModuleNotEnabled(RuntimeError):
    pass


class Modules:
    def __init__(self, case, microstructure):
        self.case = case
        self.ms = microstructure
        self.started: list[str] = []
        self._flow = None
        self._mech = None

    def flow(self):
        if self._flow is None:
            if not self.case["effects"]["flow"]:
                raise ModuleNotEnabled("this scene has effects.flow = false: no flow solver is started")
            from adapters.flow import make_flow_solver
            f = self.case["flow"]
            self._flow = make_flow_solver(f["solver"], self.ms.network, self.case["geometry"]["box"],
                                          f["linear_solver"], f["rtol"])
            self.started.append(f"flow:{f['solver']}")
        return self._flow

    def mechanics(self):
        if self._mech is None:
            if not self.case["effects"]["deformation"]:
                raise ModuleNotEnabled("this scene has effects.deformation = false: no mechanics solver is "
                                       "started")
            from adapters.mechanics import make_mechanics_solver, make_reference
            if self.monolithic:
                self._mech = make_reference(self.case, self.ms)
                self.started.append("mechanics:reference")
            else:
                self._mech = make_mechanics_solver(self.case, self.ms)
                self.started.append(f"mechanics:{self.case['mechanics']['solver']}")
        return self._mech

    @property
    def monolithic(self) -> bool:
        return self.case["coupling"]["scheme"] == "monolithic"

    def close(self) -> None:
        for s in (self._flow, self._mech):
            if s is not None:
                s.close()
        self._flow = self._mech = None
