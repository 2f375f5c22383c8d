"""Scene kinds: what a run does with the microstructure. Each module has ``run(ctx) -> summary``.

``REQUIRED_EFFECTS`` states which effects a scene kind needs on (True) or off (False); the case
validator checks it before anything starts.
"""
from __future__ import annotations

REQUIRED_EFFECTS = {
    "geometry": {"flow": False, "deformation": False},
    "permeability": {"flow": True, "deformation": False},
    "suction": {"flow": False, "deformation": True, "failure": False, "solidification": False},
    "tensile": {"deformation": True},
    "feeding": {"flow": True, "deformation": False, "solidification": True, "shrinkage": True, "failure": False},
}


def scene_runner(kind: str):
    if kind == "geometry":
        from .geometry import run
    elif kind == "permeability":
        from .permeability import run
    elif kind in ("suction", "tensile"):
        from .tensile import run
    elif kind == "feeding":
        from .feeding import run
    else:
        raise NotImplementedError(f"scene.kind = {kind!r} is not implemented yet")
    return run
