"""Which modules a scene runs: solvers and effects are assembled only as the case's effects ask.

A scene asks ``modules.flow()`` (the flow participant), ``modules.mechanics()``, ``modules.failure()``
or ``modules.loop()``; a solver process starts on the first call that needs it and only if its effect
(``effects.flow`` / ``effects.deformation``) is on, otherwise the call raises. So a permeability scene
(flow only) never starts YADE and a dry test never starts FreeFEM. ``started`` lists the solvers
actually started (every summary records it), ``assembled`` every component in the order it was made:
``mechanics:<solver>``, ``viscoplasticity`` (the Ludwik relaxation of the mechanics), ``flow:<solver>``,
``flow participant``, ``shrinkage`` (the 2 beta v* source of the participant's increment problems, only
with effects.shrinkage), ``failure rule``, ``compressibility`` (the (2h/K_l) dp/dt term of the participant's
increment problems; a permeability scene solves the steady problem), ``solidification`` (a tensile test
with effects.solidification: the widths and v* advance with the cooling, adapters/coupling/solidifying.py)
and the loop (``partitioned loop`` / ``monolithic loop``).
With ``coupling.scheme = "monolithic"`` the mechanics is the in-process reference model whatever
``mechanics.solver`` says, and a coupled scene solves the flow inside its Newton system: no flow
solver is started for it (its participant only assembles).
"""
from __future__ import annotations


class ModuleNotEnabled(RuntimeError):
    pass


class Modules:
    def __init__(self, case, microstructure):
        self.case = case
        self.settings = case.settings
        self.ms = microstructure
        self.started: list[str] = []
        self.assembled: list[str] = []
        self._solver = None
        self._flow = None
        self._mech = None
        self._failure = None

    def flow_solver(self):
        """The flow solver process of ``flow.solver`` (started on the first call)."""
        if self._solver is None:
            self._require("flow")
            from adapters.flow import make_flow_solver
            f = self.settings.flow
            self._solver = make_flow_solver(f.solver, self.ms.network, self.settings.geometry.box, f.linear_solver,
                                            f.rtol)
            self.started.append(f"flow:{f.solver}")
            self.assembled.append(f"flow:{f.solver}")
        return self._solver

    def flow(self):
        """The flow participant on the microstructure's network (with the flow solver, but for the
        monolithic scheme of a coupled scene, whose participant only assembles)."""
        if self._flow is None:
            self._require("flow")
            from adapters.flow.participant import FlowParticipant
            s, ms = self.settings, self.ms
            solver = None if self.monolithic and s.effects.deformation else self.flow_solver()
            shrinkage = None
            if s.effects.shrinkage:
                from adapters.flow.shrinkage import Shrinkage
                shrinkage = Shrinkage(s.material.beta, len(ms.channels.half_width))
            self._flow = FlowParticipant(ms.network, len(ms.channels.half_width), s.flow, s.material,
                                         float(ms.channels.half_width.mean()), s.geometry.box,
                                         compressible=s.effects.compressibility, solver=solver, shrinkage=shrinkage)
            self.assembled.append("flow participant")
            if shrinkage is not None:
                self.assembled.append("shrinkage")
        return self._flow

    def flow_increments(self):
        """The flow participant of a scene that solves its increment problems itself, without a loop (the
        feeding scene), with ``compressibility`` listed when those problems have it."""
        flow = self.flow()
        if self.settings.effects.compressibility and "compressibility" not in self.assembled:
            self.assembled.append("compressibility")
        return flow

    def mechanics(self):
        if self._mech is None:
            self._require("deformation")
            from adapters.mechanics import make_mechanics_solver, make_reference
            s = self.settings
            args = (s.mechanics, s.material, s.geometry.box, self.ms, s.effects.viscoplasticity)
            if self.monolithic:
                self._mech = make_reference(*args)
                self.started.append("mechanics:reference")
            else:
                self._mech = make_mechanics_solver(*args)
                self.started.append(f"mechanics:{s.mechanics.solver}")
            self.assembled.append(self.started[-1])
            if s.effects.viscoplasticity:
                self.assembled.append("viscoplasticity")
        return self._mech

    def failure(self):
        """The failure rule, or None with effects.failure off."""
        if self._failure is None and self.settings.effects.failure:
            from adapters.failure import failure_rule
            s, ms = self.settings, self.ms
            self._failure = failure_rule(ms.network, len(ms.channels.half_width), s.failure, s.material)
            self.assembled.append("failure rule")
        return self._failure

    def loop(self, imposed_pressure=None):
        """The increment loop of a tensile or suction scene: the monolithic scheme for a coupled scene with
        ``coupling.scheme = "monolithic"``, else the partitioned loop (without flow: the channels carry
        ``imposed_pressure`` or p_a)."""
        s = self.settings
        path = self.cooling() if s.effects.solidification else None      # (refused past T_eut before any solver)
        mech = self.mechanics()
        flow = self.flow() if s.effects.flow else None
        failure = self.failure()
        solid = None
        if path is not None:
            from adapters.coupling.solidifying import SolidifyingChannels
            from adapters.mechanics import shear_h_min
            solid = SolidifyingChannels(path, mech, flow, s.material.beta, h_min=shear_h_min(s.mechanics, self.ms),
                                        area=self.ms.tess.facet_area[self.ms.channels.facet])
            self.assembled.append("solidification")
        if flow is not None and s.effects.compressibility:
            self.assembled.append("compressibility")         # the participant's increment problems have it
        if self.monolithic and flow is not None:
            from adapters.coupling.monolithic import MonolithicLoop
            self.assembled.append("monolithic loop")
            return MonolithicLoop(s.coupling, s.material, self.ms, mech, flow, failure)
        from adapters.coupling import IncrementLoop
        self.assembled.append("partitioned loop")
        return IncrementLoop(s.coupling, s.material, self.ms, mech, flow, failure, s.mechanics.ke_ratio_max,
                             imposed_pressure=imposed_pressure, solid=solid,
                             mechanism_ratio=s.failure.mechanism_ratio,
                             unbalanced_grain_max=s.mechanics.unbalanced_grain_max)

    def cooling(self):
        """The microstructure's solidification path in time (workflow/solidification/cooling.py) for a test
        of mechanics.max_strain at mechanics.strain_rate; RunFailed (one line, before any solver starts) when
        the test would cool past T_eut or starts on the eutectic plateau."""
        from .guards import RunFailed
        from .solidification.cooling import Cooling
        s = self.settings
        try:
            path = Cooling(self.ms, s.solidification.cooling_rate)
        except ValueError as exc:
            raise RunFailed(f"effects.solidification: solidification.target_gs = {s.solidification.target_gs:g}: "
                            f"{exc}") from None
        t_end, t_eut = s.mechanics.max_strain / s.mechanics.strain_rate, path.time_to_eutectic()
        if t_end > t_eut:
            raise RunFailed(f"mechanics.max_strain = {s.mechanics.max_strain:g}: the test lasts {t_end:.4g} s, but the "
                            f"cooling at solidification.cooling_rate = {s.solidification.cooling_rate:g} K/s reaches "
                            f"T_eut after {t_eut:.4g} s (the path's end); allowed max_strain <= "
                            f"{t_eut * s.mechanics.strain_rate:.4g}")
        return path

    def _require(self, effect: str) -> None:
        if not getattr(self.settings.effects, effect):
            what = {"flow": "flow", "deformation": "mechanics"}[effect]
            raise ModuleNotEnabled(f"this scene has effects.{effect} = false: no {what} solver is started")

    @property
    def monolithic(self) -> bool:
        return self.settings.coupling.scheme == "monolithic"

    def close(self) -> None:
        for s in (self._solver, self._mech):
            if s is not None:
                s.close()
        self._solver = self._mech = self._flow = None
