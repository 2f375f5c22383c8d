"""Deformation module (SDM) adapters: :func:`make_mechanics_solver` picks the solver of the case.

Every solver takes the scene, the [material] settings, h_min and the viscoplasticity effect first.
Time step and mass scaling: an increment of ``mechanics.strain_increment`` lasts
dt_inc = strain_increment / strain_rate and is made of ``mechanics.steps_per_increment`` DEM steps
(``mechanics.stepping = "fixed"``), or of a predictor step and as many held-support steps as static
equilibrium needs (``"equilibrium"``: unbalanced force ratio <= ``mechanics.equilibrium_tol``, checked every
``mechanics.equilibrium_check_steps``, at most ``mechanics.settle_steps``; yade_scripts/grains_server.py).
"""
from __future__ import annotations

from .base import MechanicsSolver, MechScene, MechState, build_scene  # noqa: F401 (the package's public names)


def increment_time(mechanics) -> float:
    """dt_inc = strain_increment / strain_rate [s] of the [mechanics] settings."""
    return mechanics.strain_increment / mechanics.strain_rate


def shear_h_min(mechanics, ms) -> float:
    """Lower bound of h in the channel shear stiffness E_c A / (2h) [m]."""
    return mechanics.h_min_fraction * float(ms.channels.half_width.mean())


def make_mechanics_solver(mechanics, material, box, ms, viscoplastic: bool) -> MechanicsSolver:
    """The solver ``mechanics.solver`` for the [mechanics] and [material] settings, the RVE ``box`` [m] and
    the microstructure ``ms``; ``viscoplastic``: effects.viscoplasticity."""
    m = mechanics
    scene = build_scene(m, box, ms)
    if m.solver == "yade":
        dt_step = increment_time(m) / m.steps_per_increment
        h_min = shear_h_min(m, ms)
        if m.grain_model == "bonded":
            from .bonded import BondedYadeMechanics
            return BondedYadeMechanics(m, material, box, ms, h_min, viscoplastic, dt_step=dt_step, damping=m.damping,
                                       mass_factor=m.mass_factor, dt_inc=increment_time(m))
        from .yade import YadeMechanics
        return YadeMechanics(scene, material, h_min, viscoplastic, dt_step=dt_step, damping=m.damping,
                             mass_factor=m.mass_factor, dt_inc=increment_time(m),
                             settle=(m.settle_steps, 0.5 * m.ke_ratio_max),
                             equilibrium=(m.equilibrium_tol, m.equilibrium_check_steps)
                             if m.stepping == "equilibrium" else None)
    if m.solver == "reference":
        return make_reference(m, material, box, ms, viscoplastic, scene)
    raise KeyError(m.solver)


def make_reference(mechanics, material, box, ms, viscoplastic: bool, scene=None):
    """The in-process quasi-static model of ``mechanics.grain_model`` (the lumped one is also the mechanics
    half of the monolithic scheme; ``scene`` is the lumped scene, if already built)."""
    if mechanics.grain_model == "bonded":
        from .bonded import BondedReferenceMechanics
        return BondedReferenceMechanics(mechanics, material, box, ms, shear_h_min(mechanics, ms), viscoplastic,
                                        regularisation=mechanics.regularisation)
    from .reference import ReferenceMechanics
    return ReferenceMechanics(scene or build_scene(mechanics, box, ms), material, shear_h_min(mechanics, ms),
                              viscoplastic, regularisation=mechanics.regularisation)
