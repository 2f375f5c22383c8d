"""Checks that keep a run honest: refused up front when it cannot mean anything, failed when it stops
meaning anything.

At validation (:class:`workflow.config.CaseError`, one line naming the key):
- a tensile or suction test needs exactly one ``pulled`` face (its reaction is the stress) and, on each
  axis, one face that is ``roller`` or ``pulled``: then the three rigid translations are blocked, and a
  rigid rotation about any axis moves the grains of a supported face normal to another axis along that
  normal, so the rotations are blocked too;
- ``mechanics.strain_increment <= mechanics.max_strain``;
- ``output.directory`` from a case file is relative and has no ``..``: results stay under the results
  root; only the command line (``--set`` / ``SET=``) may name an absolute folder.
At run time (:class:`RunFailed`, the run ends with ``status = "failed"`` and the reason):
- the mean channel half-width of the microstructure below ``solidification.h_mean_min`` (the
  lubrication equation is a continuum model);
- an accepted increment with a non-finite stress or pressure, a width outside [0, the RVE diagonal],
  or a non-affine kinetic / elastic energy ratio above ``mechanics.ke_ratio_max`` (not quasi-static).
"""
from __future__ import annotations

import math
from pathlib import PurePath

import numpy as np

from adapters.network import FACES


class RunFailed(RuntimeError):
    """The run produced something physically meaningless; the message says what and where."""


def _error(text):
    from .config import CaseError
    return CaseError(text)


def check_output_directory(from_file, value: str) -> None:
    if not str(value).strip():
        raise _error("output.directory = '': expected a folder name (default 'results')")
    if ".." in PurePath(value).parts:
        raise _error(f"output.directory = {value!r}: '..' is not allowed, results stay under the results root")
    if from_file is not None and PurePath(from_file).is_absolute():
        raise _error(f"output.directory = {from_file!r}: a case file names a folder relative to the working "
                     f"directory; an absolute folder is given on the command line only (SET=\"output.directory=...\")")


def check_semantics(case) -> None:
    kind = case["scene"]["kind"]
    mech = case["mechanics"]
    if kind in ("tensile", "suction"):
        bc = {f: mech[f"bc_{f}"] for f in FACES}
        pulled = [f for f in FACES if bc[f] == "pulled"]
        if len(pulled) != 1:
            what = "none" if not pulled else ", ".join(f"mechanics.bc_{f}" for f in pulled)
            raise _error(f"scene.kind = {kind!r}: needs exactly one face with mechanics.bc_* = 'pulled' "
                         f"(its reaction is the stress), got {what}")
        for ax, name in enumerate("xyz"):
            lo, hi = FACES[2 * ax], FACES[2 * ax + 1]
            if bc[lo] == "free" and bc[hi] == "free":
                raise _error(f"mechanics.bc_{lo} = mechanics.bc_{hi} = 'free': scene.kind = {kind!r} needs a "
                             f"'roller' or 'pulled' face normal to {name} to remove the rigid motions")
        if mech["strain_increment"] > mech["max_strain"]:
            raise _error(f"mechanics.strain_increment = {mech['strain_increment']!r}: must not exceed "
                         f"mechanics.max_strain = {mech['max_strain']!r}")


def check_microstructure(case, ms) -> None:
    h = ms.channels.half_width
    h_mean = float(np.mean(h)) if len(h) else 0.0
    lim = case["solidification"]["h_mean_min"]
    if not h_mean >= lim:
        raise RunFailed(f"mean channel half-width {h_mean:.3g} m at gs = {ms.solid.gs:.6g} is below "
                        f"solidification.h_mean_min = {lim:g} m: the lubrication flow is not a continuum there")


def check_increment(case, strain: float, stress: float, res, ke_ratio: float, box_diagonal: float) -> None:
    """Raise :class:`RunFailed` when an accepted increment is physically meaningless."""
    where = f"at strain {strain:.5g}"
    if not math.isfinite(stress):
        raise RunFailed(f"non-finite stress ({stress}) {where}")
    p = np.asarray(res.p_channel, float)
    if not np.all(np.isfinite(p)):
        raise RunFailed(f"non-finite channel pressure in {int((~np.isfinite(p)).sum())} channels {where}")
    if res.p_nodal is not None and not np.all(np.isfinite(res.p_nodal)):
        raise RunFailed(f"non-finite nodal pressure {where}")
    w = np.asarray(res.state.width, float)
    bad = ~np.isfinite(w) | (w < 0) | (w > box_diagonal)
    if bad.any():
        c = int(np.argmax(bad))
        raise RunFailed(f"channel {c} width {w[c]:.3g} m {where} outside its physical range [0, {box_diagonal:.3g} m] "
                        f"(the RVE diagonal)")
    lim = case["mechanics"]["ke_ratio_max"]
    if not ke_ratio <= lim:
        raise RunFailed(f"kinetic/elastic energy ratio {ke_ratio:.3g} of an accepted increment {where} exceeds "
                        f"mechanics.ke_ratio_max = {lim:g}: the run is not quasi-static")
