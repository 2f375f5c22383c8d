"""Run directories, the per-case lock, signals and strict JSON: nothing lost, nothing stale.

Layout (under the results root, ``output.directory``):
- ``<case>.partial/``  the run in progress writes here, and only here;
- ``<case>/``          the last run that ended (ok, failed or interrupted): the partial folder is renamed
  onto it when the run ends, so ``<case>/`` never mixes files of two runs;
- ``.<case>.lock``     held (``fcntl.flock``) by the running coordinator, holding its pid. The kernel
  drops the lock when the process dies, even on SIGKILL, so a stale lock cannot block a new run.

A second run of a case that is running is refused with :class:`RunBusy` (one line with the other run's
pid). A run killed with SIGKILL leaves ``<case>.partial/`` with ``summary.json`` saying ``running`` and
the pid of the dead coordinator; the next run of the case resumes from it (``--resume``) or removes
it and starts afresh.

Signals: SIGTERM and SIGINT raise :class:`Interrupted` in the main thread (once; a second signal during
the clean-up is ignored), so the run ends through the ordinary failure path with
``status = "interrupted"``.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import math
import os
import re
import shutil
import signal
from pathlib import Path

import numpy as np

PARTIAL = ".partial"
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


class RunBusy(RuntimeError):
    """Another live process is running this case; the message is one line naming its pid."""


class Interrupted(BaseException):
    """SIGTERM or SIGINT reached the coordinator (a BaseException: no ``except Exception`` swallows it)."""

    def __init__(self, signum: int):
        self.signum = signum
        self.signame = signal.Signals(signum).name
        super().__init__(f"stopped by {self.signame}")


def check_name(name: str) -> str | None:
    """None when ``name`` may name a result folder, else why not (no separators, not only dots)."""
    if "/" in name or "\\" in name or os.sep in name:
        return "a case name may not hold a path separator"
    if not name or set(name) == {"."}:
        return "a case name may not be empty or only dots"
    if not _NAME.match(name):
        return "a case name is letters, digits and '_', '-', '+', '.', starting with a letter, digit or '_'"
    return None


class RunDir:
    """The folders and the lock of one run of one case (see the module docstring)."""

    def __init__(self, root: Path, name: str):
        why = check_name(name)
        if why is not None:
            raise ValueError(f"case name {name!r}: {why}")
        self.root = Path(root) if Path(root).is_absolute() else Path.cwd() / root
        self.name = name
        self.final = self.root / name
        self.work = self.root / (name + PARTIAL)
        self.lock_path = self.root / f".{name}.lock"
        self._fd: int | None = None

    def acquire(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunBusy(f"case {self.name} is already running (pid {other}, writing {self.work}); "
                          f"wait for it or stop it (kill -TERM {other})") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)          # drops the flock; the file stays (unlinking it would race)
            self._fd = None

    def leftover(self) -> dict | None:
        """The summary of an unfinished run left in ``<case>.partial/`` (coordinator killed), if any."""
        if not self.work.is_dir():
            return None
        try:
            return json.loads((self.work / "summary.json").read_text())
        except (OSError, ValueError):
            return {}

    def fresh(self) -> None:
        """Start an empty work folder (removing what an unfinished earlier run left)."""
        if self.work.exists():
            shutil.rmtree(self.work)
        self.work.mkdir(parents=True)

    def finish(self) -> Path:
        """Replace ``<case>/`` by the work folder; returns the final folder."""
        old = self.root / f".{self.name}.old-{os.getpid()}"
        if self.final.exists():
            os.replace(self.final, old)
        os.replace(self.work, self.final)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        return self.final


@contextlib.contextmanager
def interrupts_raise():
    """SIGTERM/SIGINT -> :class:`Interrupted` raised once in the main thread, for the ``with`` body."""
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired = []

    def handler(signum, frame):
        if fired:
            return                          # already ending: let the clean-up finish
        fired.append(signum)
        raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGTERM/SIGINT while the body runs (a checkpoint or the final rename is not cut in half)."""
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = {signal.SIGTERM, signal.SIGINT}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# --- strict JSON ------------------------------------------------------------------------------------
def strict(data, path: str = "", nulls: dict | None = None):
    """A copy of ``data`` with every NaN/Infinity replaced by None; ``nulls[path] = "nan" | "inf" | "-inf"``
    records which entries were replaced (the reason a reader sees next to the null)."""
    if nulls is None:
        nulls = {}
    if isinstance(data, dict):
        return {k: strict(v, f"{path}.{k}" if path else str(k), nulls) for k, v in data.items()}
    if isinstance(data, (list, tuple)):
        return [strict(v, f"{path}[{i}]", nulls) for i, v in enumerate(data)]
    if isinstance(data, np.ndarray):
        return strict(data.tolist(), path, nulls)
    if isinstance(data, np.generic):
        data = data.item()
    if isinstance(data, float) and not math.isfinite(data):
        nulls[path] = "nan" if math.isnan(data) else ("inf" if data > 0 else "-inf")
        return None
    return data


def dumps_strict(data: dict) -> str:
    """JSON text with no NaN or Infinity tokens; replaced values listed under ``non_finite``."""
    nulls: dict = {}
    clean = strict(data, nulls=nulls)
    if nulls:
        clean["non_finite"] = {k: f"{v}: not a finite number" for k, v in nulls.items()}
    return json.dumps(clean, indent=2, sort_keys=True, allow_nan=False) + "\n"


def write_atomic(path: Path, text: str | bytes) -> None:
    """Write to a temporary sibling then rename: a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(text.encode() if isinstance(text, str) else text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
