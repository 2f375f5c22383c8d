"""Solver subprocesses: started and stopped by the adapters, never outliving the run.

- each child gets PR_SET_PDEATHSIG = SIGKILL, so it dies with the coordinator even on SIGKILL;
- every live child is registered and killed at interpreter exit;
- data go through named pipes in a private temporary directory (mode 0700): no port is opened.
"""
from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import signal
import subprocess
import tempfile
import weakref
from pathlib import Path

_LIVE: "weakref.WeakSet[SolverProcess]" = weakref.WeakSet()


class Closable:
    """A solver handle usable as a context manager: ``close()`` ends whatever it started."""

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SolverDied(RuntimeError):
    """The solver process ended or reported an error; the message says which and why."""


def _die_with_parent():
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class SolverProcess:
    """A child process with two FIFOs (to and from the child) in a private directory."""

    def __init__(self, name: str, argv_fn, cwd: Path | None = None, env: dict | None = None):
        self.name = name
        self.dir = Path(tempfile.mkdtemp(prefix=f"hottear-{name}-"))
        self.to_child = self.dir / "in.fifo"
        self.from_child = self.dir / "out.fifo"
        os.mkfifo(self.to_child, 0o600)
        os.mkfifo(self.from_child, 0o600)
        self.log_path = self.dir / "solver.log"
        self._log = open(self.log_path, "w+b")
        argv = argv_fn(self)
        self.proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
        _LIVE.add(self)
        self.wfd = None
        self.rfd = None

    def open_pipes(self, child_reads_first: bool = True) -> None:
        """Open both FIFOs in the order the child opens them; fail if the child dies meanwhile."""
        order = ("w", "r") if child_reads_first else ("r", "w")
        for which in order:
            path = self.to_child if which == "w" else self.from_child
            flags = os.O_WRONLY if which == "w" else os.O_RDONLY
            fd = self._open_watching(path, flags)
            if which == "w":
                self.wfd = fd
            else:
                self.rfd = fd

    def _open_watching(self, path: Path, flags: int) -> int:
        import time
        deadline = time.monotonic() + 120.0
        while True:
            try:
                return os.open(path, flags | os.O_NONBLOCK) if flags == os.O_WRONLY else \
                    self._open_read(path)
            except OSError as exc:
                if exc.errno != 6:  # ENXIO: no reader yet
                    raise
            if self.proc.poll() is not None:
                raise SolverDied(self.failure_text())
            if time.monotonic() > deadline:
                raise SolverDied(f"{self.name}: did not open its pipes within 120 s\n{self.tail()}")
            time.sleep(0.005)

    def _open_read(self, path: Path) -> int:
        # non-blocking: a read sees EOF until the child opens its end; read() waits for that
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK)

    def write(self, data: bytes) -> None:
        if self.wfd is not None:
            os.set_blocking(self.wfd, True)
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.wfd, view)
            except BrokenPipeError:
                raise SolverDied(self.failure_text()) from None
            view = view[n:]

    def read(self, nbytes: int, timeout: float | None = None) -> bytes:
        """Read exactly nbytes; raise SolverDied if the child exits first (or after ``timeout`` s)."""
        import select
        import time
        chunks = []
        left = nbytes
        deadline = None if timeout is None else time.monotonic() + timeout
        while left:
            ready, _, _ = select.select([self.rfd], [], [], 0.5)
            chunk = b""
            if ready:
                try:
                    chunk = os.read(self.rfd, min(left, 1 << 22))
                except BlockingIOError:
                    chunk = b""
            if chunk:
                chunks.append(chunk)
                left -= len(chunk)
                continue
            if self.proc.poll() is not None:
                raise SolverDied(self.failure_text())
            if deadline is not None and time.monotonic() > deadline:
                raise SolverDied(f"{self.name}: no answer within {timeout} s\n{self.tail()}")
            if ready:            # EOF while the writer is not (yet) connected: wait a little
                time.sleep(0.0005)
        return b"".join(chunks)

    def tail(self, n: int = 20) -> str:
        try:
            self._log.flush()
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def failure_text(self) -> str:
        rc = self.proc.poll()
        return f"{self.name} stopped (exit code {rc}); its last output:\n{self.tail()}"

    def close(self, timeout: float = 10.0) -> None:
        for fd in (self.wfd, self.rfd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.wfd = self.rfd = None
        if self.proc.poll() is None:
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        _LIVE.discard(self)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.close(timeout=1.0)


@atexit.register
def _kill_all() -> None:
    for p in list(_LIVE):
        p.kill()
