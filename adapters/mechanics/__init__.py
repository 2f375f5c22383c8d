"""Deformation module (SDM) adapters: ``make_mechanics_solver(case, ms)`` picks the solver of the case.

Time step and mass scaling: an increment of ``mechanics.strain_increment`` lasts
dt_inc = strain_increment / strain_rate and is made of ``mechanics.steps_per_increment`` DEM steps.
"""
from __future__ import annotations

from .base import MechanicsSolver, MechScene, MechState, build_scene  # noqa: F401 (the package's public names)


def increment_time(case) -> float:
    m = case["mechanics"]
    return m["strain_increment"] / m["strain_rate"]


def shear_h_min(case, ms) -> float:
    """Lower bound of h in the channel shear stiffness E_c A / (2h) [m]."""
    return case["mechanics"]["h_min_fraction"] * float(ms.channels.half_width.mean())


def make_mechanics_solver(case, ms) -> MechanicsSolver:
    m = case["mechanics"]
    scene = build_scene(case, ms)
    if m["solver"] == "yade":
        dt_step = increment_time(case) / m["steps_per_increment"]
        h_min = shear_h_min(case, ms)
        if m["grain_model"] == "bonded":
            from .bonded import BondedYadeMechanics
            return BondedYadeMechanics(case, ms, dt_step, m["damping"], m["mass_factor"], h_min, m["sub_particles"],
                                       dt_inc=increment_time(case))
        from .yade import YadeMechanics
        return YadeMechanics(scene, case["material"], {"viscoplasticity": case["effects"]["viscoplasticity"]},
                             dt_step, m["damping"], m["mass_factor"], h_min, dt_inc=increment_time(case),
                             settle=(m["settle_steps"], 0.5 * m["ke_ratio_max"]))
    if m["solver"] == "reference":
        return make_reference(case, ms, scene)
    raise KeyError(m["solver"])


def make_reference(case, ms, scene=None):
    """The in-process quasi-static lumped model (also the mechanics half of the monolithic scheme)."""
    from .reference import ReferenceMechanics
    m = case["mechanics"]
    return ReferenceMechanics(scene or build_scene(case, ms), case["material"], shear_h_min(case, ms), m["regularisation"],
                              case["effects"]["viscoplasticity"])
