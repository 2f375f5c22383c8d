"""FreeFEM flow solver: one persistent ``FreeFem++-nw`` process running freefem_scripts/lubrication.edp.

The network is written once as a medit mesh; each solve sends one request of native-endian doubles
over a named pipe (bfstream: a long count then the data for each array; the per-triangle v* of the
shrinkage term only when the problem has one) and reads back the nodal
pressure, a status word and the net outflow of each face [m3/s] that FreeFEM computes from its own
assembly (``last_face_flows``; the same definition as :func:`adapters.flow.base.face_flows`, which
uses Python's assembly). The process is started by the constructor and stopped by ``close()``.
"""
from __future__ import annotations

import os
import shutil
import struct
from pathlib import Path

import numpy as np

from ..network import write_medit
from ..process import SolverDied, SolverProcess
from .base import BC_CODE, FlowProblem, FlowSolver, face_areas, factorises

PLUGIN_DIR = "/usr/lib/freefem++"   # Debian's libfreefem++ plugins; its .pref points elsewhere
SCRIPT = Path(__file__).resolve().parents[2] / "freefem_scripts" / "lubrication.edp"


def freefem_binary() -> str:
    for name in ("FreeFem++-nw", "FreeFem++"):
        path = shutil.which(name)
        if path:
            return path
    raise SolverDied("FreeFEM is not installed (FreeFem++-nw not on PATH): run `make setup`")


def _arr(a) -> bytes:
    a = np.ascontiguousarray(a, dtype=np.float64)
    return struct.pack("=q", a.size) + a.tobytes()


class FreeFemFlow(FlowSolver):
    name = "freefem"

    def __init__(self, network, box, linear_solver: str = "cg", rtol: float = 1e-12):
        super().__init__(network, linear_solver, rtol)
        self.box = np.asarray(box, float)
        exe = freefem_binary()

        def argv(proc: SolverProcess):
            mesh = proc.dir / "network.mesh"
            write_medit(network, mesh)
            return [exe, "-nw", "-v", "0", str(SCRIPT), "-mesh", str(mesh), "-in", str(proc.to_child),
                    "-out", str(proc.from_child)]

        env = dict(os.environ, FF_LOADPATH=PLUGIN_DIR)
        self.proc = SolverProcess("FreeFEM", argv, cwd=SCRIPT.parent, env=env)
        self.proc.open_pipes(child_reads_first=True)
        self.n_nodes = network.n_nodes

    def solve(self, problem: FlowProblem) -> np.ndarray:
        return self._request(problem, 1.0)

    def echo(self, problem: FlowProblem) -> np.ndarray:
        """The full exchange of one solve with no assembly or solve (returns p_old): its cost."""
        return self._request(problem, 2.0)

    def _request(self, problem: FlowProblem, command: float) -> np.ndarray:
        direct = 1.0 if factorises(self.linear_solver, problem.bc_type) else 0.0
        shrink = problem.v_star is not None      # the shrinkage array is sent, and assembled, only then
        msg = b"".join([
            struct.pack("=d", command),
            _arr([problem.mu, problem.K_l, problem.inv_dt, self.rtol, direct, problem.h_closed, float(shrink),
                  problem.beta]),
            _arr(problem.h), _arr(problem.torn.astype(float)), _arr(problem.source),
            _arr(problem.p_old), _arr(problem.held.astype(float)), _arr(problem.held_value),
            _arr([BC_CODE[t] for t in problem.bc_type]), _arr(problem.bc_value), _arr(face_areas(self.box)),
            _arr(problem.v_star) if shrink else b"",
        ])
        n = self.n_nodes
        with self.proc.call("solve" if command == 1.0 else "echo"):   # under the watchdog (adapters/process.py)
            self.proc.write(msg)
            raw = self.proc.read(8 + 8 * n + 8 + 32 + 8 + 48)
        cnt = struct.unpack_from("=q", raw, 0)[0]
        if cnt != n:
            raise SolverDied(f"FreeFEM returned {cnt} pressures for {n} nodes")
        p = np.frombuffer(raw, dtype=np.float64, count=n, offset=8).copy()
        status = np.frombuffer(raw, dtype=np.float64, count=4, offset=8 + 8 * n + 8)
        off = 8 + 8 * n + 8 + 32
        if struct.unpack_from("=q", raw, off)[0] != 6:
            raise SolverDied("FreeFEM returned a malformed face-flow record")
        self.last_face_flows = np.frombuffer(raw, dtype=np.float64, count=6, offset=off + 8).copy()   # [m3/s]
        self.last_iterations = int(status[1])
        self.last_times = (float(status[2]), float(status[3]))   # FreeFEM-side assembly, solve [s]
        if status[0] != 0:
            raise SolverDied("FreeFEM: the conjugate-gradient solve did not converge")
        if not np.all(np.isfinite(p)):
            raise FloatingPointError("FreeFEM returned a non-finite pressure")
        return p

    def close(self) -> None:
        proc = getattr(self, "proc", None)
        if proc is None:
            return
        try:
            if proc.proc.poll() is None and proc.wfd is not None:
                proc.write(struct.pack("=d", 0.0))
        except SolverDied:
            pass
        proc.close()
        self.proc = None
