"""Solver subprocesses: started and stopped by the adapters, never outliving the run.

- each child gets PR_SET_PDEATHSIG = SIGKILL, so it dies with the coordinator even on SIGKILL, and its
  own session, so a Ctrl-C on the terminal reaches the coordinator only (which then stops it);
- every live child is registered and killed at interpreter exit;
- data go through named pipes in a private temporary directory (mode 0700): no port is opened. The
  directory holds an ``owner`` file (pid and start time of the coordinator): :func:`clean_stale_dirs`
  removes the directories whose owner is gone (a coordinator killed with SIGKILL cannot remove its own).

Watchdog: every exchange with a solver runs inside ``proc.call(name)`` with a deadline [s]
  deadline = watchdog.timeout_s                                   if that key is > 0, else
           = max(watchdog.min_s, watchdog.cost_factor * t_max(name))  once the call has been measured,
           = watchdog.startup_s                                   for the first call and the start-up,
t_max(name) being the longest measured duration of that call of that solver. Reads and writes wait
with select() against it; a miss kills the solver and raises :class:`SolverTimeout` naming the solver
and the call (a stopped or wedged solver cannot block the run).
"""
from __future__ import annotations

import atexit
import contextlib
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


class SolverTimeout(SolverDied):
    """A solver call missed its watchdog deadline; the solver has been killed."""


_WATCH: dict = {}

# wall time the coordinator spent in exchanges with each solver (by name: "YADE", "FreeFEM") since the last
# reset_waits(): the request, the solver's work and the reply [s]
_WAITS: dict = {}


def reset_waits() -> None:
    """Start the per-solver wait clocks of a run from zero."""
    _WAITS.clear()


def waits() -> dict:
    """{solver name: wall time spent in its exchanges since reset_waits() [s]}."""
    return dict(_WAITS)


def _waited(name: str, seconds: float) -> None:
    _WAITS[name] = _WAITS.get(name, 0.0) + seconds


def configure_watchdog(settings: dict) -> None:
    """Set the watchdog keys (the case's ``[watchdog]`` table: timeout_s, cost_factor, min_s, startup_s)."""
    _WATCH.clear()
    _WATCH.update({k: float(settings[k]) for k in ("timeout_s", "cost_factor", "min_s", "startup_s")})


def _watch() -> dict:
    if not _WATCH:                       # adapters used on their own: the defaults of cases/defaults.toml
        import tomllib
        spec = tomllib.loads((Path(__file__).resolve().parents[1] / "cases" / "defaults.toml").read_text())
        configure_watchdog({k: v["default"] for k, v in spec["watchdog"].items()})
    return _WATCH


OWNER = "owner"


def _start_time(pid: int) -> str | None:
    """Start time of a process (clock ticks since boot, /proc/<pid>/stat field 22), None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()[19]


def clean_stale_dirs() -> list[Path]:
    """Remove the solver directories (``hottear-*`` in the temporary folder) whose owner is gone."""
    removed = []
    for d in Path(tempfile.gettempdir()).glob("hottear-*"):
        try:
            pid, start = (d / OWNER).read_text().split()
        except (OSError, ValueError):
            continue                         # not ours to judge (no owner file)
        if _start_time(int(pid)) != start:
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


# One thread in every solver process and in the coordinator. OpenMP (YADE's interaction loop) and BLAS
# add up in an order that depends on how many threads they run, and the coupling turns a rounding into a
# different iterate and, through the tears, a different curve: a run under Dask (whose workers set these
# three) and the same run started directly used to differ from the first increment on (gs094 seed 1:
# sigma_max 1.680 against 1.705 MPa, fractured at 0.0515 against 0.043; docs/coupling.md). Pinned, a run
# gives the same digits however and on however many cores it is started.
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def one_thread_env(env: dict | None = None) -> dict:
    """``env`` (default: this process's environment) with :data:`ONE_THREAD` set."""
    return {**(os.environ if env is None else env), **ONE_THREAD}


def _die_with_parent():
    os.setsid()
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
        (self.dir / OWNER).write_text(f"{os.getpid()} {_start_time(os.getpid())}\n")
        self.costs: dict[str, float] = {}     # longest measured duration of each call [s]
        self._deadline: float | None = None
        self._call_name = "start"
        self._budget = 0.0
        self._how = ""
        self.to_child = self.dir / "in.fifo"
        self.from_child = self.dir / "out.fifo"
        os.mkfifo(self.to_child, 0o600)
        os.mkfifo(self.from_child, 0o600)
        self.log_path = self.dir / "solver.log"
        self._log = open(self.log_path, "w+b")
        argv = argv_fn(self)
        self.proc = subprocess.Popen(argv, cwd=cwd, env=one_thread_env(env), stdin=subprocess.DEVNULL, stdout=self._log,
                                     stderr=subprocess.STDOUT, preexec_fn=_die_with_parent)
        _LIVE.add(self)
        self.wfd = None
        self.rfd = None

    def open_pipes(self, child_reads_first: bool = True) -> None:
        """Open both FIFOs in the order the child opens them; fail if the child dies meanwhile. (The wait
        for the child's start-up counts as time spent on the solver.)"""
        import time
        t0 = time.monotonic()
        order = ("w", "r") if child_reads_first else ("r", "w")
        for which in order:
            path = self.to_child if which == "w" else self.from_child
            flags = os.O_WRONLY if which == "w" else os.O_RDONLY
            fd = self._open_watching(path, flags)
            if which == "w":
                self.wfd = fd
            else:
                self.rfd = fd
        _waited(self.name, time.monotonic() - t0)

    def deadline_for(self, call: str) -> tuple[float, str]:
        """Deadline of ``call`` [s] and how it was set."""
        w = _watch()
        if w["timeout_s"] > 0:
            return w["timeout_s"], "watchdog.timeout_s"
        if call in self.costs:
            t = max(w["min_s"], w["cost_factor"] * self.costs[call])
            return t, (f"max(watchdog.min_s, watchdog.cost_factor x the longest measured {call!r}, "
                       f"{self.costs[call]:.3g} s)")
        return w["startup_s"], "watchdog.startup_s (first call, not yet measured)"

    @contextlib.contextmanager
    def call(self, name: str):
        """One exchange with the solver under the watchdog; records its duration when it succeeds."""
        import time
        budget, self._how = self.deadline_for(name)
        t0 = time.monotonic()
        self._deadline, self._call_name, self._budget = t0 + budget, name, budget
        try:
            yield
        finally:
            self._deadline = None
            _waited(self.name, time.monotonic() - t0)
        self.costs[name] = max(self.costs.get(name, 0.0), time.monotonic() - t0)

    def _missed(self):
        import time
        if self._deadline is not None and time.monotonic() > self._deadline:
            name, budget, how = self._call_name, self._budget, self._how
            self.kill()
            raise SolverTimeout(f"{self.name}: the {name!r} call got no answer within its deadline of {budget:.3g} s "
                                f"({how}); the solver was killed")

    def _open_watching(self, path: Path, flags: int) -> int:
        import time
        budget, self._how = self.deadline_for("start")
        deadline = time.monotonic() + budget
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
                self.kill()
                raise SolverTimeout(f"{self.name}: the 'start' call did not open its pipes within {budget:.3g} s "
                                    f"({self._how}); the solver was killed")
            time.sleep(0.005)

    def _open_read(self, path: Path) -> int:
        # non-blocking: a read sees EOF until the child opens its end; read() waits for that
        return os.open(path, os.O_RDONLY | os.O_NONBLOCK)

    def write(self, data: bytes) -> None:
        """Write all of ``data``; waits for the pipe with select() so the watchdog can end a stuck call."""
        import select
        if self.wfd is None:
            raise SolverDied(self.failure_text())
        os.set_blocking(self.wfd, False)
        view = memoryview(data)
        while view:
            _, ready, _ = select.select([], [self.wfd], [], 0.5)
            if ready:
                try:
                    n = os.write(self.wfd, view)
                except BlockingIOError:
                    n = 0
                except BrokenPipeError:
                    raise SolverDied(self.failure_text()) from None
                view = view[n:]
                continue
            if self.proc.poll() is not None:
                raise SolverDied(self.failure_text())
            self._missed()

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
            self._missed()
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
        tail = self.tail()
        return f"{self.name} stopped (exit code {rc})" + (f"; its last output:\n{tail}" if tail else ", with no output")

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
        if not self._log.closed:
            self._log.close()
        shutil.rmtree(self.dir, ignore_errors=True)
        _LIVE.discard(self)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.close(timeout=1.0)


@atexit.register
def kill_all() -> None:
    """Kill every live solver process (and remove its directory)."""
    for p in list(_LIVE):
        p.kill()
