"""Run one case through its stages: SM -> (scene: flow / mechanics / coupling) -> outputs.

Outputs go to results/<case>/ as each stage finishes; a failure writes summary.json with
``status = "failed"`` and the error, keeps everything written so far, and exits non-zero.
"""
from __future__ import annotations

import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .config import Case, CaseError, case_hash
from .modules import Modules
from .output import (RunLog, plot_network, result_dir, write_geometry_h5, write_grains_vtu, write_json,
                     write_network_xdmf)
from .scenes import REQUIRED_EFFECTS, scene_runner


@dataclass
class Context:
    case: Case
    ms: object
    modules: Modules
    out: Path
    log: RunLog


def check_scene_effects(case: Case) -> None:
    kind = case["scene"]["kind"]
    for effect, needed in REQUIRED_EFFECTS.get(kind, {}).items():
        if case["effects"][effect] != needed:
            raise CaseError(f"effects.{effect} = {str(case['effects'][effect]).lower()}: scene.kind = {kind!r} "
                            f"needs effects.{effect} = {str(needed).lower()}")
    scene_runner(kind)   # fails early for a kind with no implementation


def run_case(case: Case) -> dict:
    check_scene_effects(case)
    from .solidification import solidify
    t0 = time.perf_counter()
    out = result_dir(case)
    (out / "traceback.txt").unlink(missing_ok=True)      # from an earlier failed run of this case
    log = RunLog(case, out)
    summary: dict = {"case": case.name, "scene": case["scene"]["kind"], "status": "running",
                     "case_hash": case_hash(case)}   # a sweep's resume test (workflow/sweep.py)
    modules = None
    try:
        ms = solidify(case)
        summary.update(ms.summary())
        log.say(f"SM: {ms.tess.n_grains} grains, {len(ms.channels.half_width)} channels, gs = {ms.solid.gs:.4f} "
                f"at T = {ms.solid.temperature_K:.2f} K, mean h = {ms.channels.half_width.mean() * 1e6:.3f} um "
                f"({ms.wall_s:.2f} s)")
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
        ctx = Context(case, ms, modules, out, log)
        summary.update(scene_runner(case["scene"]["kind"])(ctx))
        summary["status"] = "ok"
    except BaseException as exc:
        summary["status"] = "failed"
        summary["error"] = f"{type(exc).__name__}: {exc}"
        log.say("FAILED: " + summary["error"])
        (out / "traceback.txt").write_text(traceback.format_exc())
        raise
    finally:
        if modules is not None:
            summary["solvers_started"] = list(modules.started)
            modules.close()
        summary["wall_s"] = time.perf_counter() - t0
        mono = case["coupling"]["scheme"] == "monolithic" and case["effects"]["deformation"]
        summary["solvers"] = {
            "flow": ("monolithic" if mono else case["flow"]["solver"]) if case["effects"]["flow"] else None,
            "mechanics": ("reference" if mono else case["mechanics"]["solver"]) if case["effects"]["deformation"] else None}
        write_json(out / "summary.json", summary)
        log.say(f"end case {case.name}: {summary['status']} in {summary['wall_s']:.2f} s")
    return summary


def main(argv: list[str] | None = None) -> int:
    import argparse
    from .config import load_case
    ap = argparse.ArgumentParser(prog="python -m workflow", description="Run a hot-tearing case.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run cases/<CASE>.toml")
    r.add_argument("case")
    r.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override case values, e.g. geometry.n_grains=100")
    c = sub.add_parser("check", help="validate a case file without running it")
    c.add_argument("case")
    c.add_argument("--set", dest="overrides", nargs="*", default=[])
    sub.add_parser("fig4", help="draw Fig. 4 (cases/fig4.toml): K Ss^2 against gs with Carman-Kozeny").add_argument(
        "--set", dest="overrides", nargs="*", default=[])
    sub.add_parser("fig8", help="draw Fig. 8 (cases/fig8.toml): sigma_max against gs").add_argument(
        "--set", dest="overrides", nargs="*", default=[])
    sw = sub.add_parser("sweep", help="run cases/<CASE>.toml over a product of values on Dask -> results/<CASE>/sweep/")
    sw.add_argument("case")
    sw.add_argument("--over", nargs="*", default=[], metavar="KEY=V1,V2", help="swept keys (with the case's [sweep] over)")
    sw.add_argument("--set", dest="overrides", nargs="*", default=[])
    cmp_ = sub.add_parser("compare", help="run a coupled case partitioned and monolithic -> results/<CASE>/compare/")
    cmp_.add_argument("case")
    cmp_.add_argument("--set", dest="overrides", nargs="*", default=[])
    args = ap.parse_args(argv)
    if args.cmd == "sweep":
        from .sweep import main as sweep
        return sweep(args.case, " ".join(args.over), args.overrides)
    if args.cmd == "compare":
        from .compare import main as compare
        return compare(args.case, [o for item in args.overrides for o in item.split()])
    try:
        if args.cmd == "fig4":
            from .fig4 import main as fig4
            return fig4(args.overrides)
        if args.cmd == "fig8":
            from .fig8 import main as fig8
            return fig8(args.overrides)
        overrides = [o for item in args.overrides for o in item.split()]
        case = load_case(args.case, overrides)
        check_scene_effects(case)
        if args.cmd == "check":
            print(f"{case.name}: ok")
            return 0
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        summary = run_case(case)
    except Exception as exc:  # the log and summary.json already say what happened
        print(f"error: case {case.name} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    keys = [k for k in summary if isinstance(summary[k], (int, float, str)) and not isinstance(summary[k], bool)]
    for k in keys:
        v = summary[k]
        print(f"  {k:28s} {v:.6g}" if isinstance(v, float) else f"  {k:28s} {v}")
    return 0
