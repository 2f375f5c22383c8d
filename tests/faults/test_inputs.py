"""Every hostile input of issue 12 refused (validation, exit 2) or failed (run time, exit 1), each with the
one line it prints; strict JSON; stale solver folders. In-process except where a solver is needed."""
import json
import math
import os
import tempfile
from pathlib import Path

import pytest

from workflow.cli import main

E = "error: "


def line(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err[-1] if err else ""


REFUSED = [
    (["check", "gs094", "--set", "mechanics.bc_x_max=free"],
     "scene.kind = 'tensile': needs exactly one face with mechanics.bc_* = 'pulled' (its reaction is the stress), got none"),
    (["check", "gs094", "--set", "mechanics.bc_x_max=roller", "mechanics.bc_x_min=free", "mechanics.bc_y_min=free",
      "mechanics.bc_z_min=free"],
     "scene.kind = 'tensile': needs exactly one face with mechanics.bc_* = 'pulled' (its reaction is the stress), got none"),
    (["check", "gs094", "--set", "mechanics.bc_y_min=free"],
     "mechanics.bc_y_min = mechanics.bc_y_max = 'free': scene.kind = 'tensile' needs a 'roller' or 'pulled' face "
     "normal to y to remove the rigid motions"),
    (["check", "gs094", "--set", "mechanics.bc_x_min=pulled"],
     "scene.kind = 'tensile': needs exactly one face with mechanics.bc_* = 'pulled' (its reaction is the stress), got "
     "mechanics.bc_x_min, mechanics.bc_x_max"),
    (["check", "suction", "--set", "mechanics.bc_z_min=free", "mechanics.bc_z_max=free"],
     "mechanics.bc_z_min = mechanics.bc_z_max = 'free': scene.kind = 'suction' needs a 'roller' or 'pulled' face "
     "normal to z to remove the rigid motions"),
    (["check", "gs094", "--set", "mechanics.strain_increment=0.09"],
     "mechanics.strain_increment = 0.09: must not exceed mechanics.max_strain = 0.08"),
    (["check", "gs094", "--set", "mechanics.steps_per_increment=1000000000"],
     "mechanics.steps_per_increment = 1000000000: out of range, allowed integer >= 1 and <= 100000"),
    (["check", "suction", "--set", "mechanics.imposed_pressure=1e30"],
     "mechanics.imposed_pressure = 1e+30: out of range, allowed number >= -1e+09 and <= 1e+09"),
    (["check", "smoke", "--set", "geometry.n_grains=1.5"], "geometry.n_grains = 1.5: expected an integer >= 2 and <= 200000"),
    (["check", "smoke", "--set", "geometry.box=3"], "geometry.box = 3: expected a list of numbers > 0 and <= 0.01"),
    (["check", "smoke", "--set", "geometry.box=[3e-4,", "3e-4"],
     "geometry.box = [3e-4, 3e-4: not a valid TOML value (Unclosed array (at end of document))"),
    (["check", "smoke", "--set", "output.directory=../x"],
     "output.directory = '../x': '..' is not allowed, results stay under the results root"),
    (["check", "../smoke"], "case '../smoke': a case name may not hold a path separator (or give the path of a .toml file)"),
    (["check", ".."], "case '..': a case name may not be empty or only dots (or give the path of a .toml file)"),
]


@pytest.mark.parametrize("argv, message", REFUSED, ids=[" ".join(a[1:]) for a, _ in REFUSED])
def test_refused_with_one_line(capsys, argv, message):
    assert line(capsys, argv) == (2, E + message)


def test_a_list_with_spaces_and_a_quoted_string_pass_through_set(capsys):
    # what `make check CASE=smoke SET="geometry.box=[3e-4, 3e-4, 3e-4] scene.description='two words'"` passes
    from workflow.config import load_case, split_overrides
    words = ["geometry.box=[3e-4,", "3e-4,", "3e-4]", "scene.description='two", "words'", "geometry.n_grains=30"]
    case = load_case("smoke", split_overrides(words))
    assert case["geometry"]["box"] == [3e-4] * 3 and case["scene"]["description"] == "two words"
    assert case["geometry"]["n_grains"] == 30
    assert line(capsys, ["check", "smoke", "--set", *words]) == (0, "")


def test_case_files_that_cannot_be_read_or_would_escape(tmp_path, capsys):
    latin1 = tmp_path / "latin1.toml"
    latin1.write_bytes(b'[scene]\nkind = "geometry"\ndescription = "caf\xe9"\n')
    assert line(capsys, ["check", str(latin1)]) == (
        2, E + "latin1.toml: not UTF-8 text (byte 0xe9 at offset 44); case files are UTF-8 TOML")
    dots = tmp_path / "...toml"
    dots.write_text('[scene]\nkind = "geometry"\n')
    assert line(capsys, ["check", str(dots)]) == (
        2, E + f"case file '{dots}': its name '..' names the result folder, a case name may not be empty or only dots")
    absolute = tmp_path / "absolute.toml"
    absolute.write_text('[output]\ndirectory = "/tmp/elsewhere"\n')
    assert line(capsys, ["check", str(absolute)]) == (
        2, E + "output.directory = '/tmp/elsewhere': a case file names a folder relative to the working directory; "
               "an absolute folder is given on the command line only (SET=\"output.directory=...\")")
    up = tmp_path / "up.toml"
    up.write_text('[output]\ndirectory = "results/../.."\n')
    assert line(capsys, ["check", str(up)])[0] == 2
    # the command line may name an absolute folder
    assert line(capsys, ["check", "smoke", "--set", f"output.directory={tmp_path / 'abs'}"]) == (0, "")


def test_a_microstructure_below_the_continuum_limit_fails_the_run(tmp_results, capsys):
    # smoke at gs = 0.999999: mean h ~ 2e-11 m (the issue measured 1.3e18 Pa of pressure drop from it)
    rc, last = line(capsys, ["run", "smoke", "--set", "solidification.target_gs=0.999999", "output.png=false"])
    assert rc == 1
    assert last.startswith("error: case smoke failed: RunFailed: mean channel half-width ")
    assert last.endswith(" m at gs = 0.999999 is below solidification.h_mean_min = 1e-09 m: the lubrication flow "
                         "is not a continuum there")
    s = json.loads((tmp_results / "results" / "smoke" / "summary.json").read_text())
    assert s["status"] == "failed" and s["solvers_started"] == []      # refused before FreeFEM started


def test_summary_json_is_strict_with_a_reason_for_every_null():
    from workflow.rundir import dumps_strict
    text = dumps_strict({"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": -math.inf}, "e": 2.0})
    data = json.loads(text, parse_constant=lambda t: pytest.fail(f"token {t}"))
    assert data["a"] is None and data["b"] == [1.0, None] and data["c"] == {"d": None} and data["e"] == 2.0
    assert data["non_finite"] == {"a": "nan: not a finite number", "b[1]": "inf: not a finite number",
                                  "c.d": "-inf: not a finite number"}


def test_stale_solver_folders_of_a_gone_owner_are_removed_and_live_ones_kept():
    import subprocess
    import sys
    from adapters.process import _start_time, clean_stale_dirs
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = Path(tempfile.mkdtemp(prefix="hottear-test-"))
    (dead / "owner").write_text(f"{gone.pid} {_start_time(os.getpid())}\n")
    reused = Path(tempfile.mkdtemp(prefix="hottear-test-"))          # a live pid with another start time
    (reused / "owner").write_text(f"{os.getpid()} 1\n")
    live = Path(tempfile.mkdtemp(prefix="hottear-test-"))
    (live / "owner").write_text(f"{os.getpid()} {_start_time(os.getpid())}\n")
    foreign = Path(tempfile.mkdtemp(prefix="hottear-test-"))         # no owner file: not ours to judge
    try:
        removed = clean_stale_dirs()
        assert dead in removed and reused in removed and not dead.exists() and not reused.exists()
        assert live.exists() and foreign.exists() and live not in removed
    finally:
        for d in (dead, reused, live, foreign):
            if d.exists():
                import shutil
                shutil.rmtree(d)


def test_the_watchdog_ends_a_call_to_a_stopped_child_within_its_deadline():
    # a child that opens its pipes and then never answers (as a SIGSTOPped solver): the first call has
    # watchdog.startup_s, later calls max(min_s, cost_factor x measured)
    import signal
    import sys
    import time
    from adapters.process import SolverProcess, SolverTimeout, configure_watchdog
    script = ("import os,sys; i=os.open(sys.argv[1], os.O_RDONLY); o=os.open(sys.argv[2], os.O_WRONLY)\n"
              "while True:\n    b=os.read(i, 1)\n    if not b: break\n    os.write(o, b)\n")
    configure_watchdog({"timeout_s": 0.0, "cost_factor": 10.0, "min_s": 0.5, "startup_s": 5.0})
    try:
        p = SolverProcess("echo", lambda s: [sys.executable, "-c", script, str(s.to_child), str(s.from_child)])
        p.open_pipes()
        with p.call("ping"):
            p.write(b"x")
            assert p.read(1) == b"x"
        assert p.deadline_for("ping")[0] == 0.5                    # measured ~1e-4 s: min_s wins
        os.kill(p.proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        with pytest.raises(SolverTimeout, match=r"^echo: the 'ping' call got no answer within its deadline of 0.5 s"):
            with p.call("ping"):
                p.write(b"y")
                p.read(1)
        assert time.monotonic() - t0 < 0.5 + 1.0                   # + the 0.5 s select poll + the kill
        assert p.proc.poll() is not None and not p.dir.exists()
    finally:
        from workflow.config import load_schema
        configure_watchdog({k: f.default for k, f in load_schema()["watchdog"].items()})


def test_every_numeric_key_has_an_upper_bound():
    from workflow.config import load_schema
    for section, fields in load_schema().items():
        for name, f in fields.items():
            d = f.default
            numeric = (isinstance(d, (int, float)) and not isinstance(d, bool)) or \
                (isinstance(d, list) and f.choices is None and all(isinstance(v, (int, float)) for v in d)
                 and f.length != 0 and (d or f.gt is not None or f.min is not None))
            if numeric:
                assert f.max is not None or f.lt is not None, f"{section}.{name} has no upper bound"


@pytest.mark.yade
@pytest.mark.freefem
def test_an_accepted_increment_above_ke_ratio_max_fails_the_run(tmp_path):
    # the tiny scene reaches a non-affine kinetic/elastic ratio of ~0.02 at 300 DEM steps per increment; the
    # coupling loop refuses such an increment (no settling steps, no halving allowed here), so the run fails
    from .helpers import final, run, summary
    r = run(tmp_path, ["mechanics.ke_ratio_max=0.001", "mechanics.settle_steps=0", "coupling.max_halvings=0"])
    assert r.returncode == 1
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: case gs094 failed: CouplingDiverged: not quasi-static: kinetic/elastic energy ")
    assert "> mechanics.ke_ratio_max = 0.001" in last
    s = summary(final(tmp_path))
    assert s["status"] == "failed"          # the refused increment is not in the history (it was not accepted)
