"""Sweeps on Dask (workflow/sweep.py): 2 x 2 smoke scenes (40 grains, FreeFEM) on a 2-worker LocalCluster.

What is checked: the tables have one row per point (sweep.csv, seeds aggregated) and per run
(points.csv), the aggregate is the mean and sample std of the runs' own summaries (to 1e-12 relative:
the same floats, summed in another order), a rerun runs nothing, a rerun of another resolved case keeps
each earlier run in <run>/smoke.previous/ and its own rerun skips them all, a point made to fail (zero inflow
flux: the permeability q mu L / dp is 0/0) is retried once and recorded with its reason while the
others finish, and no socket of the sweep's processes listens on anything but 127.0.0.1.
"""
import csv
import json
import math

import psutil
import pytest

from workflow.config import CaseError, case_hash, load_case
from workflow.sweep import parse_over, plan, run_sweep, split_values
from workflow.config import load_schema

OVER = "solidification.target_gs=0.88,0.90 geometry.seed=1,2"
SET = ["output.png=false", "sweep.workers=2", "sweep.outputs=[\"KSs2\",\"permeability_m2\"]"]


def _read(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _sockets_of_this_process_tree():
    procs = [psutil.Process()] + psutil.Process().children(recursive=True)
    found = []
    for p in procs:
        try:
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN or c.type == 2:      # TCP listening, or any UDP socket
                    found.append((p.pid, c.laddr.ip, c.laddr.port))
        except psutil.NoSuchProcess:
            pass
    return found


def test_over_parsing_and_validation():
    schema = load_schema()
    assert split_values('1,[2,3],"a,b"') == ["1", "[2,3]", '"a,b"']
    assert parse_over("geometry.seed=1,2 flow.solver=freefem,scipy", schema) == {
        "geometry.seed": [1, 2], "flow.solver": ["freefem", "scipy"]}
    with pytest.raises(CaseError, match="unknown key geometry.sed"):
        parse_over("geometry.sed=1,2", schema)
    with pytest.raises(CaseError, match="sweep.workers cannot be swept"):
        parse_over("sweep.workers=1,2", schema)
    with pytest.raises(CaseError, match=r"solidification.target_gs = 1.2: out of range"):
        plan("smoke", "solidification.target_gs=0.9,1.2")          # every run validated before any starts
    with pytest.raises(CaseError, match="both swept"):
        plan("smoke", "geometry.seed=1,2", ["geometry.seed=3"])
    with pytest.raises(CaseError, match="nothing to sweep"):
        plan("smoke")


def test_case_hash_ignores_where_and_how_but_not_what():
    a = load_case("smoke")
    assert case_hash(a) == case_hash(load_case("smoke", ["output.directory=\"elsewhere\"", "sweep.workers=7"]))
    assert case_hash(a) != case_hash(load_case("smoke", ["geometry.seed=4"]))


@pytest.mark.freefem
def test_a_2x2_sweep_tables_resume_and_loopback_only(tmp_results):
    seen = []
    out = run_sweep("smoke", OVER, SET, on_event=lambda client: seen.extend(_sockets_of_this_process_tree()))
    assert out["ran"] == 4 and out["failed"] == 0 and out["workers"] == 2
    root = tmp_results / "results" / "smoke" / "sweep"
    assert seen, "the sockets were not looked at while the cluster was up"
    assert {ip for _, ip, _ in seen} == {"127.0.0.1"}, seen
    points = _read(root / "points.csv")
    assert len(points) == 4 and {p["status"] for p in points} == {"ok"}
    assert {(p["solidification.target_gs"], p["geometry.seed"]) for p in points} == {
        ("0.88", "1"), ("0.88", "2"), ("0.9", "1"), ("0.9", "2")}
    rows = _read(root / "sweep.csv")
    assert [r["solidification.target_gs"] for r in rows] == ["0.88", "0.9"]
    assert "geometry.seed" not in rows[0]
    for r in rows:
        gs = float(r["solidification.target_gs"])
        k = [json.loads((root / f"target_gs-{gs!r}__seed-{s}" / "smoke" / "summary.json").read_text())["KSs2"]
             for s in (1, 2)]
        assert int(r["n"]) == 2 and int(r["n_failed"]) == 0
        assert float(r["KSs2_mean"]) == pytest.approx((k[0] + k[1]) / 2, rel=1e-12)
        assert float(r["KSs2_std"]) == pytest.approx(abs(k[0] - k[1]) / math.sqrt(2), rel=1e-12)
    assert float(rows[0]["KSs2_mean"]) > float(rows[1]["KSs2_mean"])     # less liquid, lower permeability
    import h5py
    with h5py.File(root / "sweep.h5") as f:
        assert len(f["runs"]) == 4
    mtimes = {p: p.stat().st_mtime_ns for p in root.glob("*/smoke/summary.json")}
    again = run_sweep("smoke", OVER, SET)
    assert again["ran"] == 0 and again["skipped"] == 4 and again["workers"] == 0     # no cluster even started
    assert {p: p.stat().st_mtime_ns for p in root.glob("*/smoke/summary.json")} == mtimes
    assert "4 runs finished earlier" in (root / "sweep.log").read_text()
    assert _read(root / "sweep.csv") == rows
    changed = run_sweep("smoke", OVER, SET + ["solidification.n_steps=150"])   # another resolved case: all rerun
    assert changed["ran"] == 4
    for d in root.glob("target_gs-*"):                  # each earlier finished run kept beside its successor
        (kept,) = (d / "smoke.previous").iterdir()
        old, new = (json.loads((f / "summary.json").read_text()) for f in (kept, d / "smoke"))
        assert old["status"] == "ok" and kept.name.endswith("_" + old["case_hash"][:8])
        assert old["case_hash"] != new["case_hash"] and (kept / "geometry.h5").is_file()
    assert run_sweep("smoke", OVER, SET + ["solidification.n_steps=150"])["ran"] == 0   # resume reads smoke/ only


@pytest.mark.freefem
def test_a_failing_point_is_retried_once_recorded_and_the_others_finish(tmp_results):
    out = run_sweep("smoke", "flow.value_z_min=1.0e-4,0.0 geometry.seed=1,2", SET)
    assert out["ran"] == 4 and out["failed"] == 2
    root = tmp_results / "results" / "smoke" / "sweep"
    points = {(p["flow.value_z_min"], p["geometry.seed"]): p for p in _read(root / "points.csv")}
    for seed in ("1", "2"):
        assert points[("0.0001", seed)]["status"] == "ok" and points[("0.0001", seed)]["attempts"] == "1"
        bad = points[("0.0", seed)]
        assert bad["status"] == "failed" and bad["attempts"] == "2"
        assert "ZeroDivisionError" in bad["reason"]
    rows = {r["flow.value_z_min"]: r for r in _read(root / "sweep.csv")}
    assert (rows["0.0001"]["n"], rows["0.0001"]["n_failed"]) == ("2", "0")
    assert (rows["0.0"]["n"], rows["0.0"]["n_failed"]) == ("0", "2")
    assert rows["0.0"]["KSs2_mean"] == "nan"
    log = (root / "sweep.log").read_text()
    assert log.count("submitting again") == 2
    again = run_sweep("smoke", "flow.value_z_min=1.0e-4,0.0 geometry.seed=1,2", SET)   # failures are kept
    assert again["ran"] == 0 and again["failed"] == 2
    kept = {(p["flow.value_z_min"], p["geometry.seed"]): p for p in _read(root / "points.csv")}
    assert [(k["status"], k["reason"]) for k in kept.values()] == [(p["status"], p["reason"]) for p in points.values()]
    assert kept[("0.0", "1")]["attempts"] == "2" and kept[("0.0001", "1")]["attempts"] == "0"  # 0: done earlier
    retry = run_sweep("smoke", "flow.value_z_min=1.0e-4,0.0 geometry.seed=1,2", SET + ["sweep.rerun_failed=true"])
    assert retry["ran"] == 2 and retry["failed"] == 2


def test_cluster_keys_are_checked_before_anything_starts():
    with pytest.raises(CaseError, match="sweep.scheduler = 'localhost'"):
        plan("smoke", OVER, ["sweep.scheduler=localhost"])
    with pytest.raises(CaseError, match="sweep.dashboard = '0.0.0.0:8787'"):
        plan("smoke", OVER, ["sweep.dashboard=\"0.0.0.0:8787\""])
    with pytest.raises(CaseError, match="sweep.figure = 'fig8': needs 'sigma_max_Pa'"):
        plan("smoke", OVER, ["sweep.figure=fig8", "sweep.outputs=[\"KSs2\"]"])
    assert len(plan("smoke", OVER, ["sweep.scheduler=\"tcp://10.0.0.5:8786\""]).runs) == 4


def test_the_command_line_reports_a_bad_swept_key_in_one_line(tmp_results, capsys):
    from workflow.cli import main
    assert main(["sweep", "smoke", "--over", "geometry.seed=1,2", "geometry.n_grains=40,-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: geometry.n_grains = -1: out of range, allowed integer >= 2 and <= 200000"]
    assert not (tmp_results / "results" / "smoke" / "sweep").exists() or not any(
        (tmp_results / "results" / "smoke" / "sweep").iterdir())


def test_a_variants_sweep_draws_every_run_s_curves(tmp_results):
    # the post-initiation variants study of issue 14 in miniature: two torn-liquid rules on the 40-grain
    # scene, monolithic (seconds), drawn by sweep.figure = curves
    from ..loops import TINY
    sets = [s for s in TINY if not s.startswith("output.")] + [
        "output.png=false", "coupling.scheme=monolithic", "mechanics.strain_increment=2e-3",
        "mechanics.max_strain=0.03", "sweep.workers=1", "sweep.figure=curves"]
    out = run_sweep("gs094", "failure.torn_liquid=delivered,lost", sets)
    assert out["ran"] == 2 and out["failed"] == 0
    root = tmp_results / "results" / "gs094" / "sweep"
    assert (root / "curves.png").stat().st_size > 10_000
    points = _read(root / "points.csv")
    assert {p["failure.torn_liquid"] for p in points} == {"delivered", "lost"}
