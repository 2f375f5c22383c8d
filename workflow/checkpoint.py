"""Checkpoint and resume of a tensile (or suction) run: ``output.checkpoint_every``, ``--resume``.

A checkpoint is taken after an accepted increment, every ``output.checkpoint_every`` increments, into
``<run>/checkpoint/`` (written as ``checkpoint.tmp/`` then renamed, with SIGTERM/SIGINT held, so a kill
leaves either the old or the new checkpoint whole):
- ``state.npz``: the increment loop (torn set, widths, channel and nodal pressures) with its
  accelerator (``IncrementLoop.checkpoint_state``), the mechanics' own numbers (YADE: its torn set and
  clock; reference: q, Ludwik shifts of the contacts and bonds, torn, clock), the scene's running figures and the history rows,
  the last increment result, and the validated case;
- ``yade.bin``: YADE's scene (``Omega.save``: bodies, interactions with their laws' state, engines).
Numbers go through ``np.savez`` as float64/int64/bool arrays: bit-exact, nothing is pickled.

Resume (:func:`prepare_resume`): the unfinished run in ``<case>.partial/`` (coordinator killed), or the
last ended run in ``<case>/`` if it was interrupted or failed, is continued from its checkpoint with a
fresh YADE/FreeFEM: the same case is required (every key compared), the microstructure is rebuilt (it
is deterministic), the solvers are started and set back to the checkpoint, and the run goes on; its
history is then bit-identical to that of an uninterrupted run (tests/faults/).
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from .config import CaseError
from .rundir import signals_deferred

DIR = "checkpoint"
_NONE = "__none__"


# --- nested dicts of arrays and numbers <-> flat npz ------------------------------------------------
def _flatten(obj, key: str, out: dict) -> None:
    if isinstance(obj, dict):
        out[f"{key}/__dict__"] = np.array([str(k) for k in obj], dtype=np.str_) if obj else np.array(0)
        for k, v in obj.items():
            if "/" in str(k):
                raise ValueError(f"checkpoint key {k!r} has a '/'")
            _flatten(v, f"{key}/{k}", out)
    elif isinstance(obj, (list, tuple)):
        out[f"{key}/__list__"] = np.array(len(obj))
        for i, v in enumerate(obj):
            _flatten(v, f"{key}/{i}", out)
    elif obj is None:
        out[f"{key}/{_NONE}"] = np.array(0)
    elif isinstance(obj, str):
        out[f"{key}/__str__"] = np.array(obj)
    else:
        out[key] = np.asarray(obj)


def _unflatten(flat: dict, key: str):
    if f"{key}/__dict__" in flat:
        names = flat[f"{key}/__dict__"]
        return {} if names.ndim == 0 else {str(n): _unflatten(flat, f"{key}/{n}") for n in names}
    if f"{key}/__list__" in flat:
        return [_unflatten(flat, f"{key}/{i}") for i in range(int(flat[f"{key}/__list__"]))]
    if f"{key}/{_NONE}" in flat:
        return None
    if f"{key}/__str__" in flat:
        return str(flat[f"{key}/__str__"])
    a = flat[key]
    return a.item() if a.ndim == 0 else a


def save_tree(path: Path, tree: dict) -> None:
    flat: dict = {}
    _flatten(tree, "root", flat)
    with open(path, "wb") as fh:
        np.savez(fh, **flat)


def load_tree(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        flat = {k: z[k] for k in z.files}
    return _unflatten(flat, "root")


# --- the mechanics' own state ---------------------------------------------------------------------
def mechanics_state(mech, folder: Path) -> dict:
    """The mechanics' own checkpoint: the plain arrays its ``dump`` returns, and the file yade.bin of
    ``folder`` for a solver with its own format (YADE's Omega.save; the static reference writes none)."""
    if not hasattr(mech, "dump"):
        raise CaseError(f"output.checkpoint_every: the {mech.name} mechanics has no checkpoint, set it to 0")
    return mech.dump(folder / "yade.bin")


def restore_mechanics(mech, folder: Path, d: dict) -> None:
    mech.load(folder / "yade.bin", d)


def result_to_dict(res) -> dict:
    d = {f.name: getattr(res, f.name) for f in fields(res) if f.name != "state"}
    d["state"] = {f.name: getattr(res.state, f.name) for f in fields(res.state)}
    return d


def result_from_dict(d: dict):
    from adapters.coupling.loop import IncrementResult
    from adapters.mechanics.base import MechState
    d = dict(d)
    st = MechState(**d.pop("state"))
    d["residuals"] = list(d["residuals"]) if d["residuals"] is not None else []
    d["torn"] = np.asarray(d["torn"], dtype=bool)
    return IncrementResult(state=st, **d)


def case_json(case) -> str:
    return json.dumps({s: case[s] for s in case}, sort_keys=True)


# --- write and read ---------------------------------------------------------------------------------
def write(out: Path, increment: int, case, loop, mech, scene_state: dict, log=None) -> None:
    """Checkpoint after ``increment`` accepted increments into ``out/checkpoint/``."""
    import time
    t0 = time.perf_counter()
    with signals_deferred():
        tmp = out / (DIR + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        tree = {"increment": increment, "case": case_json(case), "loop": loop.checkpoint_state(),
                "mechanics": mechanics_state(mech, tmp), "scene": scene_state}
        save_tree(tmp / "state.npz", tree)
        final = out / DIR
        old = out / (DIR + ".old")
        if final.exists():
            os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    if log is not None:
        log.say(f"checkpoint after increment {increment} -> {final} ({time.perf_counter() - t0:.3f} s)")


@dataclass
class Restart:
    increment: int
    source: Path           # the folder the checkpoint came from
    tree: dict             # what write() stored
    folder: Path           # the checkpoint folder inside the run's work folder

    def apply(self, loop, mech) -> dict:
        """Set the loop, its accelerator and the mechanics back to the checkpoint; returns the scene state."""
        loop.restore_state(self.tree["loop"])
        restore_mechanics(mech, self.folder, self.tree["mechanics"])
        return self.tree["scene"]


def prepare_resume(case, rd) -> Restart:
    """Find the checkpoint to continue (the unfinished run first, then an interrupted or failed one)
    and make the run's work folder from it; CaseError with one line when there is none."""
    from .rundir import NESTED, PARTIAL
    candidates = []
    if (rd.work / DIR / "state.npz").is_file():
        candidates.append(rd.work)
    if (rd.final / DIR / "state.npz").is_file():
        try:
            status = json.loads((rd.final / "summary.json").read_text()).get("status")
        except (OSError, ValueError):
            status = None
        if status in ("interrupted", "failed", "running"):
            candidates.append(rd.final)
    if not candidates:
        raise CaseError(f"--resume: case {case.name} has no checkpoint to continue (looked in {rd.work} and in "
                        f"{rd.final}, which must hold an interrupted or failed run; output.checkpoint_every > 0 "
                        f"writes them)")
    src = candidates[0]
    tree = load_tree(src / DIR / "state.npz")
    saved = json.loads(tree["case"])
    now = json.loads(case_json(case))
    for section in now:
        for key in now[section]:
            if saved.get(section, {}).get(key) != now[section][key]:
                raise CaseError(f"--resume: {section}.{key} = {now[section][key]!r} but the checkpoint in {src} was "
                                f"made with {saved.get(section, {}).get(key)!r}: resume with the same case and SET values")
    if src != rd.work:
        if rd.work.exists():
            shutil.rmtree(rd.work)
        shutil.copytree(src, rd.work, ignore=lambda d, names: [n for n in NESTED if n in names] if Path(d) == src else [])
    for stale in ("traceback.txt",):
        (rd.work / stale).unlink(missing_ok=True)
    assert rd.work.name.endswith(PARTIAL)
    return Restart(int(tree["increment"]), src, tree, rd.work / DIR)
