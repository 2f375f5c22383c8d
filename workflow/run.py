"""Run one case through its stages: SM -> (scene: flow / mechanics / coupling) -> outputs.

A run writes into results/<case>.partial/ (summary.json with ``status = "running"`` from the start)
and that folder replaces results/<case>/ when the run ends: ``ok``, ``failed`` (the error in the
summary, everything written so far kept, exit 1) or ``interrupted`` (SIGTERM/SIGINT: the history so
far, exit 128 + signal); the finished run it replaces moves to results/<case>.previous/
(``output.keep_previous``). workflow/rundir.py has the folders, the lock and the signals.
"""
from __future__ import annotations

import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .config import Case, CaseError, case_hash
from .modules import Modules
from .guards import check_microstructure
from .output import (RunLog, plot_network, write_geometry_h5, write_grains_vtu, write_json,
                     write_network_xdmf)
from .rundir import Interrupted, RunDir, interrupts_raise, signals_deferred
from .scenes import REQUIRED_EFFECTS, scene_runner


@dataclass
class Context:
    case: Case
    ms: object
    modules: Modules
    out: Path
    log: RunLog
    progress: Callable = lambda **figures: None    # progress(increments=..., ...) rewrites summary.json
    restart: object = None                         # workflow.checkpoint.Restart of a resumed run


def check_scene_effects(case: Case) -> None:
    kind = case["scene"]["kind"]
    for effect, needed in REQUIRED_EFFECTS.get(kind, {}).items():
        if case["effects"][effect] != needed:
            raise CaseError(f"effects.{effect} = {str(case['effects'][effect]).lower()}: scene.kind = {kind!r} "
                            f"needs effects.{effect} = {str(needed).lower()}")
    scene_runner(kind)   # fails early for a kind with no implementation


def run_case(case: Case, resume: bool = False) -> dict:
    """Run ``case`` in a fresh folder (``<root>/<case>.partial/``) renamed onto ``<root>/<case>/`` when it
    ends, under the case's lock (workflow/rundir.py); ``resume`` continues from the checkpoint of an
    unfinished or interrupted run instead (workflow/checkpoint.py)."""
    check_scene_effects(case)
    rd = RunDir(case["output"]["directory"], case.name)
    rd.acquire()                                  # RunBusy: another live run of this case
    try:
        with interrupts_raise():
            return _run(case, rd, resume)
    finally:
        rd.release()


def _run(case: Case, rd: RunDir, resume: bool) -> dict:
    from adapters.process import clean_stale_dirs, configure_watchdog, kill_all, reset_waits, waits
    from .checkpoint import prepare_resume
    from .solidification import solidify
    t0 = time.perf_counter()
    reset_waits()
    removed = clean_stale_dirs()
    left = rd.leftover()
    restart = prepare_resume(case, rd) if resume else None      # CaseError when there is nothing to resume
    if restart is None:
        rd.fresh()
    out = rd.work
    log = RunLog(case, out)
    log.say(f"writing into {out}; renamed onto {rd.final} when the run ends")
    for d in removed:
        log.say(f"removed the temporary folder {d} of a coordinator that is gone")
    if left is not None and restart is None:
        log.say(f"removed the unfinished run of pid {left.get('pid', '?')} that was left in {out}")
    summary: dict = {"case": case.name, "scene": case["scene"]["kind"], "description": case["scene"]["description"], "status": "running", "pid": os.getpid(),
                     "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "final_dir": str(rd.final),
                     "case_hash": case_hash(case)}   # a sweep's resume test (workflow/sweep.py)
    if restart is not None:
        summary["resumed_from_increment"] = restart.increment
        log.say(f"resuming from the checkpoint at increment {restart.increment} ({restart.source})")
    write_json(out / "summary.json", summary)

    def progress(**figures) -> None:
        summary.update(figures)
        write_json(out / "summary.json", summary)

    configure_watchdog(case["watchdog"])
    modules = None
    try:
        ms = solidify(case)
        summary.update(ms.summary())
        log.say(f"SM: {ms.tess.n_grains} grains, {len(ms.channels.half_width)} channels, gs = {ms.solid.gs:.4f} "
                f"at T = {ms.solid.temperature_K:.2f} K, mean h = {ms.channels.half_width.mean() * 1e6:.3f} um "
                f"({ms.wall_s:.2f} s)")
        check_microstructure(case, ms)
        write_geometry_h5(out / "geometry.h5", ms)
        h_tri = ms.channels.half_width[ms.network.tri_channel]
        write_network_xdmf(out / "network.xdmf", ms.network, {"half_width_m": h_tri,
                                                               "channel_id": ms.network.tri_channel})
        if ms.tess.n_grains <= 2000:
            write_grains_vtu(out / "grains.vtu", ms)
        if case["output"]["png"]:
            plot_network(out / "channels.png", ms.network, case["geometry"]["box"], h_tri * 1e6, "h [um]",
                         f"Channel half-width, gs = {ms.solid.gs:.3f}")
        modules = Modules(case, ms)
        ctx = Context(case, ms, modules, out, log, progress=progress, restart=restart)
        summary.update(scene_runner(case["scene"]["kind"])(ctx))
        summary["status"] = "ok"
        shutil.rmtree(out / "checkpoint", ignore_errors=True)     # nothing left to resume
    except Interrupted as exc:
        kill_all()                    # the solvers' state is in the last checkpoint: no graceful quit
        summary["status"] = "interrupted"
        summary["error"] = f"Interrupted: {exc}"
        log.say(f"INTERRUPTED: {exc} after {summary.get('increments', 0)} increments")
        raise
    except BaseException as exc:
        summary["status"] = "failed"
        summary["error"] = f"{type(exc).__name__}: {exc}"
        log.say("FAILED: " + summary["error"])
        (out / "traceback.txt").write_text(traceback.format_exc())
        raise
    finally:
        with signals_deferred():
            summary["solvers_started"] = list(modules.started) if modules is not None else []
            if modules is not None:
                modules.close()
            summary["wall_s"] = time.perf_counter() - t0
            # where the wall time went: waiting on each solver process (start-up included), the rest is the
            # coordinator's own work (solidification, the loop, the failure rule, output) and in-process solvers
            summary["solver_wait_s"] = waits()
            summary["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")    # names it in <case>.previous/ later
            mono = case["coupling"]["scheme"] == "monolithic" and case["effects"]["deformation"]
            summary["solvers"] = {
                "flow": ("monolithic" if mono else case["flow"]["solver"]) if case["effects"]["flow"] else None,
                "mechanics": ("reference" if mono else case["mechanics"]["solver"]) if case["effects"]["deformation"] else None}
            write_json(out / "summary.json", summary)
            log.say(f"end case {case.name}: {summary['status']} in {summary['wall_s']:.2f} s -> {rd.final}")
            rd.finish(case["output"]["keep_previous"])
    return summary
