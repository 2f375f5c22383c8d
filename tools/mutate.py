"""`make mutate`: mutation testing of the physics modules with the fast unit and verification tests.

Runs mutmut (configured in pyproject.toml, [tool.mutmut]: which files are mutated, which tests run)
from a fresh copy in results/mutate/mutants/, then writes
    results/mutate/summary.json   counts per status and the score killed / (killed + survived + no tests)
    results/mutate/survivors.md   every surviving or untested mutant with its diff, and the reason
                                  recorded in tools/mutate_equivalent.toml when it is known equivalent.
Mutant names (function + number) are stable while the function's code does not change.
Not in CI (about 20 min on 2 cores); docs/mutation.md says when to run it.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "mutate"
REASONS = ROOT / "tools" / "mutate_equivalent.toml"


def run_mutmut(max_children: int) -> float:
    shutil.rmtree(OUT / "mutants", ignore_errors=True)     # mutmut skips files it finds copied already
    OUT.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with open(OUT / "mutmut.log", "w") as log:
        rc = subprocess.call([sys.executable, "-m", "mutmut", "run", "--max-children", str(max_children)],
                             cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    if rc != 0:
        raise SystemExit(f"mutmut run failed (exit {rc}); see {OUT / 'mutmut.log'}")
    return time.perf_counter() - t0


def collect():
    os.chdir(ROOT)
    from mutmut.configuration import config
    from mutmut.mutation.diff_apply import get_diff_for_mutant
    from mutmut.mutation.data import SourceFileMutationData
    from mutmut.stats import status_by_exit_code
    from mutmut.utils.file_utils import walk_mutatable_files
    config()
    rows = []
    for path in walk_mutatable_files():
        m = SourceFileMutationData(path=path)
        m.load()
        for name, code in sorted(m.exit_code_by_key.items()):
            status = status_by_exit_code[code]
            diff = get_diff_for_mutant(name, path=m.path) if status != "killed" else ""
            rows.append({"name": name, "path": str(path), "status": status, "diff": diff})
    return rows


def main(argv) -> int:
    wall = None
    if "--report-only" not in argv:
        wall = run_mutmut(int(os.environ.get("MUTATE_CHILDREN", "2")))
    rows = collect()
    reasons = tomllib.loads(REASONS.read_text()) if REASONS.exists() else {}
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    killed = counts.get("killed", 0) + counts.get("timeout", 0)
    scored = killed + counts.get("survived", 0) + counts.get("no tests", 0)
    left = [r for r in rows if r["status"] in ("survived", "no tests", "suspicious")]
    explained = [r for r in left if r["name"] in reasons]
    summary = {"mutants": len(rows), "counts": counts, "score": killed / scored if scored else None,
               "survivors": len(left), "survivors_explained": len(explained), "wall_s": wall}
    (OUT / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(OUT / "survivors.md", "w") as fh:
        fh.write(f"# Surviving mutants ({len(left)}; {len(explained)} with a recorded reason)\n\n")
        fh.write(f"score {summary['score']:.3f} = killed {killed} / (killed + survived + no tests) {scored}\n\n")
        for r in left:
            why = reasons.get(r["name"], "NO REASON RECORDED: kill it with a test or record why it is equivalent")
            fh.write(f"## {r['name']} ({r['status']})\n{why}\n\n```diff\n{r['diff'].strip()}\n```\n\n")
    print(f"mutants {len(rows)}: {counts}; score {summary['score']:.3f}; survivors {len(left)} "
          f"({len(left) - len(explained)} without a reason) -> {OUT / 'survivors.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
