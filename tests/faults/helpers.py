"""Fault injection from outside: a tiny coupled tensile run as a real coordinator process, watched
through the summary.json it rewrites after every increment, and signals sent to it or to its solvers."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
# 40 grains, 6 increments of 1e-3 before any tear, 300 DEM steps each: ~3 s with YADE and FreeFEM.
# ke_ratio_max = 0.05: this scene reaches 0.020 at 300 steps (the quasi-static check has its own test).
TINY = ["geometry.n_grains=40", "geometry.box=[3.42e-4,3.42e-4,3.42e-4]", "geometry.seed=4",
        "mechanics.strain_increment=1e-3", "mechanics.max_strain=0.006", "mechanics.steps_per_increment=300",
        "mechanics.ke_ratio_max=0.05", "output.png=false", "output.fields_at_strains=[0.003]",
        "output.checkpoint_every=2"]
CASE = "gs094"


def env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def command(extra=(), resume=False) -> list[str]:
    return [sys.executable, "-m", "workflow", "run", CASE, "--set", *TINY, *extra] + (["--resume"] if resume else [])


def start(cwd: Path, extra=(), resume=False) -> subprocess.Popen:
    return subprocess.Popen(command(extra, resume), cwd=cwd, env=env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def run(cwd: Path, extra=(), resume=False, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run(command(extra, resume), cwd=cwd, env=env(), capture_output=True, text=True, timeout=timeout)


def partial(cwd: Path) -> Path:
    return cwd / "results" / f"{CASE}.partial"


def final(cwd: Path) -> Path:
    return cwd / "results" / CASE


def summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text(), parse_constant=_no_constant)


def _no_constant(token):
    raise ValueError(f"non-strict JSON token {token}")


def wait_increments(cwd: Path, proc: subprocess.Popen, n: int, timeout: float = 90.0) -> dict:
    """Wait until the running coordinator has accepted at least n increments."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise AssertionError(f"the run ended early ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        try:
            s = summary(partial(cwd))
            if s.get("increments", 0) >= n:
                return s
        except (OSError, ValueError):
            pass
        time.sleep(0.01)
    raise AssertionError(f"no increment {n} within {timeout} s")


def children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def solver_pid(pid: int, name: str) -> int:
    """The child of the coordinator running YADE's server or FreeFEM."""
    key = {"yade": "grains_server.py", "freefem": "FreeFem"}[name]
    for c in children(pid):
        try:
            if key in Path(f"/proc/{c}/cmdline").read_text():
                return c
        except OSError:
            continue
    raise AssertionError(f"no {name} child of {pid}: {children(pid)}")


def history(folder: Path) -> dict:
    with h5py.File(folder / "history.h5") as f:
        return {k: f[k][:] for k in f}


# what two runs of the same case may differ in: the time an increment took
COSTS = ("wall_s",)


def same_history(a: dict, b: dict) -> list[str]:
    """Names of the datasets that differ (bit for bit, NaN equal to NaN), costs (COSTS) aside."""
    diff = [k for k in sorted((set(a) | set(b)) - set(COSTS)) if k not in a or k not in b
            or a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=True)]
    return diff


def owned_temp_dirs(pid: int) -> list[Path]:
    """Solver folders in the temporary directory that name ``pid`` as their owner."""
    import tempfile
    out = []
    for d in Path(tempfile.gettempdir()).glob("hottear-*"):
        try:
            if int((d / "owner").read_text().split()[0]) == pid:
                out.append(d)
        except (OSError, ValueError, IndexError):
            continue
    return out


def listening_sockets(pids) -> list:
    """TCP/UDP sockets in LISTEN state (or bound UDP) owned by any of ``pids``, from /proc."""
    inodes = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{table}") as fh:
            for line in fh.readlines()[1:]:
                cols = line.split()
                if cols[9] in inodes and (cols[3] == "0A" or table.startswith("udp")):
                    found.append((table, cols[1]))
    return found
