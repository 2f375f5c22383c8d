"""The command line: ``python -m workflow run|check|sweep|fig4|fig8|compare|cooling|accuracy`` (the Makefile's targets).

Exit codes: 0 done, 1 a run that failed (its summary.json and run.log say why), 2 a case that cannot
run (one line on stderr naming the key), 128 + the signal for an interrupted run.
"""
from __future__ import annotations

import sys
from pathlib import Path

from .config import CaseError, load_case, split_overrides
from .rundir import Interrupted, RunBusy
from .run import check_scene_effects, run_case


def main(argv: list[str] | None = None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m workflow", description="Run a hot-tearing case.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run cases/<CASE>.toml")
    r.add_argument("case")
    r.add_argument("--set", dest="overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="override case values, e.g. geometry.n_grains=100")
    r.add_argument("--resume", action="store_true",
                   help="continue the unfinished or interrupted run of the case from its last checkpoint")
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
    cmp_ = sub.add_parser("compare", help="run a coupled case partitioned and monolithic (or against itself with "
                                          "--against overrides) -> results/<CASE>/compare/; --runs A B: two finished runs")
    cmp_.add_argument("case", nargs="?", default="")
    cmp_.add_argument("--set", dest="overrides", nargs="*", default=[])
    cmp_.add_argument("--against", nargs="*", default=[], metavar="KEY=V", help="the reference: the case with these overrides")
    cmp_.add_argument("--runs", nargs=2, default=[], metavar="DIR", help="compare two finished run folders (the second the reference)")
    coo = sub.add_parser("cooling", help="run a tensile case while cooling and its isothermal twin -> "
                                         "results/<CASE>/cooling/ (the two terms of the pressure drop)")
    coo.add_argument("case")
    coo.add_argument("--set", dest="overrides", nargs="*", default=[])
    acc = sub.add_parser("accuracy", help="each knob of accuracy.knobs varied alone, errors against the reference and "
                                          "Pareto figures -> results/<CASE>/accuracy/ (docs/accuracy.md)")
    acc.add_argument("case")
    acc.add_argument("--set", dest="overrides", nargs="*", default=[])
    acc.add_argument("--knobs", nargs="*", default=[], metavar="KEY", help="the knobs to run (accuracy.only), by case key")
    args = ap.parse_args(argv)
    if args.cmd == "accuracy":
        from .accuracy import main as accuracy
        return accuracy(args.case, args.overrides, args.knobs)
    if args.cmd == "sweep":
        from .sweep import main as sweep
        return sweep(args.case, " ".join(args.over), args.overrides)
    if args.cmd == "compare":
        from .compare import main as compare
        if not args.case and not args.runs:
            ap.error("compare: give a case, or --runs A B")
        return compare(args.case, split_overrides(args.overrides), split_overrides(args.against), args.runs)
    if args.cmd == "cooling":
        from .cooling import main as cooling
        return cooling(args.case, split_overrides(args.overrides))
    try:
        if args.cmd == "fig4":
            from .fig4 import main as fig4
            return fig4(args.overrides)
        if args.cmd == "fig8":
            from .fig8 import main as fig8
            return fig8(args.overrides)
        overrides = split_overrides(args.overrides)
        case = load_case(args.case, overrides)
        check_scene_effects(case)
        if args.cmd == "check":
            print(f"{case.name}: ok")
            return 0
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        summary = run_case(case, resume=getattr(args, "resume", False))
    except (RunBusy, CaseError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"interrupted: case {case.name} {exc}; the history so far and the last checkpoint are in "
              f"{Path(case['output']['directory']) / case.name}/ (continue: make case CASE={case.name} RESUME=1)",
              file=sys.stderr)
        return 128 + exc.signum
    except Exception as exc:  # the log and summary.json already say what happened
        lines = str(exc).splitlines() or [""]
        more = f" (more in {Path(case['output']['directory']) / case.name}/run.log)" if len(lines) > 1 else ""
        print(f"error: case {case.name} failed: {type(exc).__name__}: {lines[0]}{more}", file=sys.stderr)
        return 1
    keys = [k for k in summary if isinstance(summary[k], (int, float, str)) and not isinstance(summary[k], bool)]
    for k in keys:
        v = summary[k]
        print(f"  {k:28s} {v:.6g}" if isinstance(v, float) else f"  {k:28s} {v}")
    return 0
