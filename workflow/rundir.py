"""Run directories, the per-case lock, signals and strict JSON: nothing lost, nothing stale.

Layout (under the results root, ``output.directory``):
- ``<case>.partial/``  the run in progress writes here, and only here;
- ``<case>/``          the last run that ended (ok, failed or interrupted): the partial folder is renamed
  onto it when the run ends, so ``<case>/`` never mixes files of two runs. The folders other commands
  keep under it (NESTED: ``sweep/``, ``compare/``, ``accuracy/``; no run writes those names) belong to
  the case, not to one run: they are moved into the new ``<case>/`` first and stay where they were;
- ``<case>.previous/<stamp>_<hash>/``  the earlier finished runs that a later run of the case replaced
  (``output.keep_previous`` of them, the oldest beyond that removed): ``<stamp>`` is the run's
  ``finished`` time (else the mtime of its summary.json) as YYYYmmddTHHMMSS, ``<hash>`` the first 8
  digits of its ``case_hash`` (else ``nohash``), ``-2``, ``-3``, ... added should two names meet.
  Moved there with ``os.replace`` (the same file system: nothing is copied). A finished run is one
  whose summary.json has a status other than ``running``; a folder with no summary.json, or one that
  says ``running``, holds no finished run and is removed as before. Nothing reads ``.previous/``: every
  reader opens ``<root>/<case>/`` by name, and a case may not be named ``*.partial`` or ``*.previous``;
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
import time
from datetime import datetime
from pathlib import Path

import numpy as np

PARTIAL = ".partial"
PREVIOUS = ".previous"
# the folders of other commands under <case>/ (workflow/sweep.py, compare.py, accuracy.py): the case's, not a run's
NESTED = ("sweep", "compare", "accuracy")
_ARCHIVE = re.compile(r"^(\d{8}T\d{6})_([0-9a-f]{8}|nohash)(?:-(\d+))?$")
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
    for suffix in (PARTIAL, PREVIOUS):
        if name.endswith(suffix):
            return f"a case name may not end in {suffix!r} (the folders of a run in progress and of earlier runs)"
    return None


def finished_summary(folder: Path) -> dict | None:
    """The summary of the finished run in ``folder`` ({} when summary.json is there but unreadable:
    kept, being unsure), or None when it holds none (no summary.json, or ``status = "running"``)."""
    try:
        s = json.loads((folder / "summary.json").read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        return {}
    if not isinstance(s, dict):
        return {}
    return None if s.get("status") == "running" else s


def archive_name(folder: Path, summary: dict) -> str:
    """``<stamp>_<hash>`` of a finished run (module docstring), without the collision suffix."""
    stamp = None
    with contextlib.suppress(TypeError, ValueError):
        stamp = datetime.strptime(summary.get("finished"), "%Y-%m-%dT%H:%M:%S%z").strftime("%Y%m%dT%H%M%S")
    if stamp is None:
        summary_file = folder / "summary.json"
        mtime = (summary_file if summary_file.exists() else folder).stat().st_mtime
        stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(mtime))
    h = summary.get("case_hash")
    tag = h[:8].lower() if isinstance(h, str) and re.fullmatch(r"[0-9a-fA-F]{8,}", h) else "nohash"
    return f"{stamp}_{tag}"


def archived(folder: Path) -> list[Path]:
    """The archived runs in a ``<case>.previous/`` folder, oldest first (other entries are not ours)."""
    if not folder.is_dir():
        return []
    found = [(m.group(1), int(m.group(3) or 1), p) for p in folder.iterdir()
             if p.is_dir() and (m := _ARCHIVE.match(p.name))]
    return [p for *_, p in sorted(found)]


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
        self.previous = self.root / (name + PREVIOUS)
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

    def finish(self, keep_previous: int) -> Path:
        """Replace ``<case>/`` by the work folder, carrying NESTED over and archiving the finished run it
        held under ``<case>.previous/`` (``keep_previous`` of them kept, 0: none); returns the final folder."""
        old = self.root / f".{self.name}.old-{os.getpid()}"
        if self.final.is_dir():
            for sub in NESTED:
                if (self.final / sub).exists() and not (self.work / sub).exists():
                    os.replace(self.final / sub, self.work / sub)
            done = finished_summary(self.final)
            if done is not None and keep_previous > 0:
                self.previous.mkdir(exist_ok=True)
                base = self.previous / archive_name(self.final, done)
                dest, n = base, 1
                while dest.exists():
                    n += 1
                    dest = base.with_name(f"{base.name}-{n}")
                os.replace(self.final, dest)
            else:
                os.replace(self.final, old)
        os.replace(self.work, self.final)
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        self.prune(keep_previous)
        return self.final

    def prune(self, keep_previous: int) -> None:
        """Remove the oldest archived runs beyond ``keep_previous`` (and ``<case>.previous/`` left empty)."""
        runs = archived(self.previous)
        for p in runs[:max(len(runs) - keep_previous, 0)]:
            shutil.rmtree(p, ignore_errors=True)
        with contextlib.suppress(OSError):
            self.previous.rmdir()           # only when empty


# The coordinator's signal state (main thread only): whether interrupts_raise is on, the signal that
# fired, how deep the signals_deferred blocks are nested, and a signal held back by them.
_SIG = {"active": False, "fired": None, "defer": 0, "pending": None}


def _on_signal(signum, frame):
    if _SIG["fired"] is not None:
        return                              # already ending: let the clean-up finish
    if _SIG["defer"]:
        _SIG["pending"] = signum            # raised when the outermost deferred block ends
        return
    _SIG["fired"] = signum
    raise Interrupted(signum)


def raise_if_interrupted() -> None:
    """Raise :class:`Interrupted` again if a signal fired but the run goes on: its exception was raised
    where Python ignores exceptions (a ``__del__``, a weakref or GC callback: "Exception ignored in ..."),
    and the handler ignores later signals once one has fired. Called between increments."""
    if _SIG["active"] and _SIG["fired"] is not None and not _SIG["defer"]:
        raise Interrupted(_SIG["fired"])


@contextlib.contextmanager
def interrupts_raise():
    """SIGTERM/SIGINT -> :class:`Interrupted` raised once in the main thread, for the ``with`` body."""
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _SIG.update(active=True, fired=None, defer=0, pending=None)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        _SIG.update(active=False, fired=None, defer=0, pending=None)


class signals_deferred:
    """Hold SIGTERM/SIGINT while the body runs (a checkpoint or the final rename is not cut in half).

    Blocking the signals in the main thread (pthread_sigmask) is not enough: the kernel hands a
    process-directed signal to any thread that does not block it (the watchdog's timers, for one), and
    Python then runs the handler in the main thread, inside the body. So the handler itself holds the
    signal back while a deferred block is open, and the outermost block raises :class:`Interrupted` when
    it ends normally (when it ends by an exception, that exception is already ending the run)."""

    def __enter__(self):
        import threading
        self.main = threading.current_thread() is threading.main_thread()
        if self.main:
            self.old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
            _SIG["defer"] += 1
        return self

    def __exit__(self, exc_type, exc, tb):
        if not self.main:
            return False
        _SIG["defer"] -= 1
        signal.pthread_sigmask(signal.SIG_SETMASK, self.old)     # a signal blocked so far arrives here
        pending = _SIG["pending"]
        if _SIG["defer"] == 0 and pending is not None:
            _SIG["pending"] = None
            if exc_type is None and _SIG["active"] and _SIG["fired"] is None:
                _SIG["fired"] = pending
                raise Interrupted(pending)
        return False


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
