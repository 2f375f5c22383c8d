"""YADE mechanics solver: one persistent YADE process running yade_scripts/grains_server.py.

YADE is imported by Debian's /usr/bin/python3 directly from its library tree, not through the
``yade`` launcher, so the launcher's TCP Python prompt (port 9000) and XMLRPC server (21000) are never
started; the only channel is a pair of named pipes in a private directory.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from .. import wire
from ..process import SolverDied, SolverProcess
from .base import MechanicsSolver, MechScene, MechState

SERVER = Path(__file__).resolve().parents[2] / "yade_scripts" / "grains_server.py"
YADE_PY = "/usr/bin/python3"
YADE_LIB = Path("/usr/lib/x86_64-linux-gnu/yade-double/py")


def _text(s: str) -> np.ndarray:
    return np.frombuffer(s.encode(), dtype=np.uint8).astype(np.int64)


class YadeMechanics(MechanicsSolver):
    name = "yade"

    def __init__(self, scene: MechScene, material, h_min: float, viscoplastic: bool = True, *, dt_step: float,
                 damping: float, mass_factor: float, threads: int = 1, extra=(), dt_inc: float | None = None,
                 settle: tuple | None = None, equilibrium: tuple | None = None):
        """``material``: the case's [material] settings; ``h_min`` the lower bound of h in the shear stiffness
        [m]; ``dt_step`` the DEM step [s]; ``dt_inc`` the full increment (None: every advance steps at
        dt_step); ``settle`` (settle_steps, kinetic/elastic target) or None; ``equilibrium`` None (fixed
        stepping) or (unbalanced force tolerance, steps between checks): after the loading ramp the grains
        step on with the supports held until the unbalanced force ratio and kinetic/elastic (the settle
        target) are below their limits, at most settle_steps steps; ``extra`` the bonds of the bonded
        model."""
        if not YADE_LIB.is_dir() or shutil.which(YADE_PY) is None:
            raise SolverDied("YADE is not installed (Debian package yade): run `make setup`")
        self.scene = scene
        self.dt_step = dt_step
        self.dt_inc = dt_inc        # None: every advance steps at dt_step (as many steps as its dt needs)
        # settling: at most settle_steps extra steps with the supports held, until kinetic/elastic < settle_ke
        self.settle_steps = float(settle[0]) if settle else 0.0
        self.settle_ke = float(settle[1]) if settle else 0.0
        self.last_settle_steps = 0
        self.eq_tol = float(equilibrium[0]) if equilibrium else 0.0
        self.eq_every = float(equilibrium[1]) if equilibrium else 0.0
        if equilibrium and not (self.eq_tol > 0 and self.eq_every >= 1):
            raise ValueError(f"equilibrium stepping needs a tolerance > 0 and >= 1 step between checks, got "
                             f"{equilibrium!r}")
        self.last_unbalanced = self.last_unbalanced_grain = float("nan")
        self.last_unbalanced_at = -1
        self.dem_steps_taken, self.dem_advances = 0, 0
        self.viscoplastic = bool(viscoplastic)
        # one OpenMP thread: YADE's parallel loops busy-wait, and at these sizes threads only contend
        # with the flow solver and with other runs (measured: 1000 steps from 1.1 s to 23 s)
        env = dict(os.environ, OMP_NUM_THREADS=str(threads))
        self.proc = SolverProcess("YADE", lambda p: [YADE_PY, str(SERVER), "--in", str(p.to_child),
                                                     "--out", str(p.from_child)], cwd=SERVER.parent, env=env)
        self.proc.open_pipes(child_reads_first=True)
        params = np.array([material.E, material.nu, material.E_c, material.k_s, material.n,
                           material.m, h_min, dt_step, damping, mass_factor, material.rho_s])
        s = scene
        out = self._call("setup", [s.pos, s.vol, s.pairs.astype(np.int64), s.area, s.normal, s.centroid, s.h0,
                                   s.blocked, s.blocked_rot, s.vimp, params, *extra])
        self.n_grains, self.n_channels, _, self.mean_mass = out[0]

    def _call(self, word, arrays=()):
        for a in arrays:
            if np.asarray(a).dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise FloatingPointError(f"YADE request {word!r}: non-finite input")
        with self.proc.call(word):                  # under the watchdog (adapters/process.py)
            self.proc.write(wire.pack(word, arrays))
            reply, arrs = wire.read_message(self.proc.read)
        if reply == "error":
            text = bytes(arrs[0].astype(np.uint8)).decode(errors="replace")
            raise SolverDied(f"YADE reported an error in {word!r}: {text}")
        return arrs

    def advance(self, p_rel, torn, dt, relax=True) -> MechState:
        # a full increment is steps_per_increment DEM steps; a shortened one (halving) keeps that count
        # with a shorter step, so that it is closer to static equilibrium, not further from it
        n_steps = max(1, int(round((self.dt_inc or dt) / self.dt_step)))
        step = dt / n_steps if self.dt_inc else self.dt_step
        relax_dt = dt if (relax and self.viscoplastic) else 0.0
        # the kinetic energy is sampled every ~100 DEM steps (each sample is a Python pass over the grains)
        out = self._call("advance", [np.asarray(p_rel, float), np.asarray(torn, bool),
                                     np.array([n_steps, relax_dt, float(max(2, n_steps // 100)), step,
                                               self.settle_steps, self.settle_ke, self.eq_tol, self.eq_every])])
        width, fn, fs, overlap, F, x, misc, fc, self.last_bond_forces, rot = out
        st = MechState(width, fn, fs, overlap, F, x, float(misc[0]), float(misc[1]), float(misc[2]), fc,
                       kinetic_end=float(misc[3]), rotation=rot.reshape(-1, 3, 3))
        self.last_settle_steps = int(misc[4])
        self.last_unbalanced = float(misc[5])
        self.last_dem_steps = int(misc[6])
        self.last_unbalanced_grain, self.last_unbalanced_at = float(misc[7]), int(misc[8])
        self.dem_steps_taken += self.last_dem_steps
        self.dem_advances += 1
        for name in ("width", "grain_force"):
            if not np.all(np.isfinite(getattr(st, name))):
                raise FloatingPointError(f"YADE returned non-finite {name}: the DEM step is unstable")
        return st

    def set_half_width(self, h0):
        self._call("half_width", [np.asarray(h0, float)])

    def save(self):
        self._call("save")

    def dump(self, path: Path) -> dict:
        """Checkpoint: YADE's scene into ``path`` (Omega.save) and the server's own numbers (returned)."""
        torn, clock, st_t, st_x, st_R, h0 = self._call("dump", [_text(str(path))])
        # the increment starts the equilibrium stepping's predictor extrapolates from, and the step counts
        # of the run so far (the summary's dem_steps_per_advance_mean)
        return {"torn": torn.astype(bool), "time": clock, "starts_t": st_t, "starts_x": st_x, "starts_R": st_R, "h0": h0,
                "dem_steps_taken": np.array(self.dem_steps_taken), "dem_advances": np.array(self.dem_advances)}

    def load(self, path: Path, d: dict) -> None:
        """Back to a checkpoint made by :meth:`dump` (after the usual set-up of a fresh process)."""
        self._call("load", [_text(str(path)), np.asarray(d["torn"], bool), np.asarray(d["time"], float),
                            *(np.asarray(d[k], float) for k in ("starts_t", "starts_x", "starts_R", "h0"))])
        self.dem_steps_taken, self.dem_advances = int(d["dem_steps_taken"]), int(d["dem_advances"])

    def restore(self):
        self._call("restore")

    def close(self):
        proc = getattr(self, "proc", None)
        if proc is None:
            return
        try:
            if proc.proc.poll() is None and proc.wfd is not None:
                self._call("quit")
        except (SolverDied, OSError, EOFError):
            pass
        proc.close()
        self.proc = None
