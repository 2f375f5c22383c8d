"""make accuracy (workflow/accuracy.py): the Pareto front, the errors of two histories, the plan's
references, the presets, and the driver on the 40-grain scene through the sweep engine."""
import csv
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tests.loops import TINY
from workflow import config
from workflow.accuracy import errors, pareto_front, plan_study
from workflow.config import CASES_DIR, CaseError, case_hash, load_case
from workflow.sweep import toml_value

ROOT = Path(__file__).resolve().parents[2]


def test_pareto_front_of_known_points():
    # the front: (1, 5), (2, 3), (4, 1), (8, 0.5); dominated: (3, 4), (5, 2), (9, 0.5), (2, 3.5); a tie kept once
    cost = [3, 1, 5, 2, 4, 8, 9, 2, 2]
    err = [4, 5, 2, 3, 1, 0.5, 0.5, 3.5, 3]
    front = pareto_front(cost, err)
    assert [(cost[i], err[i]) for i in front] == [(1, 5), (2, 3), (4, 1), (8, 0.5)]
    assert pareto_front([], []) == []
    assert pareto_front([1.0], [0.0]) == [0]


def _hist(strain, stress, p, torn):
    torn = np.array(torn, bool)
    return {"strain": np.array(strain), "stress": np.array(stress), "p_mean": np.array(p),
            "n_torn": torn.sum(1), "torn_channels": torn}


def test_errors_of_a_history_against_its_reference():
    ref = _hist([1e-3, 2e-3, 3e-3, 4e-3], [1.0, 2.0, 3.0, 2.0], [-1.0, -2.0, -3.0, -1.0],
                [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 1, 0]])
    run = _hist([1e-3, 2e-3, 3e-3], [1.0, 2.2, 2.0], [-1.0, -2.0, -2.0], [[0, 0, 0], [0, 1, 0], [0, 1, 1]])
    e = errors([run], [ref], increment=1e-3)
    assert e["sigma_max_rel_error"] == pytest.approx(0.8 / 3.0)
    assert e["strain_at_sigma_max_rel_error"] == pytest.approx(1 / 3)
    assert e["crack_initiation_error_increments"] == pytest.approx(1.0)
    # on the reference strains up to 3e-3 (the run's end): differences 0, 0, 1 against 1, 2, 3
    assert e["p_mean_rms_error_Pa"] == pytest.approx(math.sqrt(1 / 3))
    assert e["p_mean_rms_rel_error"] == pytest.approx(math.sqrt(1 / 3) / math.sqrt(14 / 3))
    assert e["torn_overlap"] == pytest.approx(0.0) and e["overlap_strain"] == pytest.approx(3e-3)
    same = errors([ref], [ref], increment=1e-3)
    assert same["sigma_max_rel_error"] == 0 and same["torn_overlap"] == 1.0 and same["p_mean_rms_error_Pa"] == 0
    # every channel torn at the end: no mean pressure there; the other strains still count
    gone = _hist([1e-3, 2e-3, 3e-3], [1.0, 2.2, 2.0], [-1.0, -2.0, np.nan], [[0, 0, 0], [0, 1, 0], [1, 1, 1]])
    e = errors([gone], [ref], increment=1e-3)
    assert e["p_mean_rms_error_Pa"] == 0 and "1 of 3 strains" in e["note"]
    untorn = _hist([1e-3, 2e-3], [1.0, 2.0], [-1.0, -2.0], [[0, 0, 0], [0, 0, 0]])
    e = errors([untorn], [ref], increment=1e-3)
    assert e["crack_initiation_error_increments"] is None and "no tear in the run" in e["note"]


def test_plan_judges_partitioned_knobs_against_the_monolithic_run_and_others_against_their_finest(tmp_path):
    out = f"output.directory=\"{tmp_path}\""
    s = plan_study("gs094", [out, "accuracy.only=\"coupling.volume_tol geometry.n_grains\"", "accuracy.seeds=[1,2]"])
    refs = {(p.knob, p.value): p for p in s.points}
    vt = refs[("coupling.volume_tol", 0.1)]
    assert vt.reference == "coupling.scheme=monolithic" and [r.name for r in vt.ref_runs] == ["monolithic"]
    assert refs[("coupling.volume_tol", 0.01)].runs[0].name == "base"       # the case's own value, run once
    ng = refs[("geometry.n_grains", 200)]
    assert ng.reference.endswith("(finest)") and len(ng.runs) == 2 and refs[("geometry.n_grains", 400)].is_reference
    big = load_case("gs094", ng.runs[0].overrides)
    assert big["geometry"]["box"][0] == pytest.approx(4.64e-4 * 2 ** (1 / 3))   # the same mean grain volume
    assert len({r.case_hash for r in s.plan.runs}) == len(s.plan.runs)
    # a monolithic case has no monolithic judge: its knobs are judged against their finest value
    m = plan_study("gs094", [out, "coupling.scheme=monolithic", "accuracy.only=\"coupling.volume_tol\""])
    assert all(p.reference == "coupling.volume_tol=0.001 (finest)" for p in m.points)


@pytest.mark.parametrize("overrides, words", [
    (["accuracy.only=\"mechanics.dampng\""], ["accuracy.only", "'mechanics.dampng' is not a knob"]),
    (["accuracy.knobs=[\"mechanics.damping=0.5\"]"], ["mechanics.damping", "two values"]),
    (["accuracy.knobs=[\"mechanics.dampng=0.5,0.7\"]"], ["unknown key mechanics.dampng"]),
    (["accuracy.only=\"coupling.volume_tol\"", "coupling.volume_tol=0.05"], ["coupling.volume_tol", "both a knob"]),
    (["accuracy.knobs=[\"coupling.volume_tol=0.1,abc\"]"], ["coupling.volume_tol = 'abc'"]),
])
def test_bad_studies_are_one_line_naming_the_key(overrides, words, tmp_path):
    with pytest.raises(CaseError) as exc:
        plan_study("gs094", overrides + [f"output.directory=\"{tmp_path}\""])
    assert "\n" not in str(exc.value) and all(w in str(exc.value) for w in words), str(exc.value)


@pytest.mark.parametrize("name", ["quick", "paper", "reference"])
def test_every_preset_lays_its_values_over_the_case_and_under_set(name):
    values = tomllib.loads((CASES_DIR / "presets" / f"{name}.toml").read_text())
    case = load_case("gs094", [f"scene.preset={name}"])
    for section, fields in values.items():
        for key, v in fields.items():
            assert case[section][key] == v, f"{section}.{key}"
    key = "mechanics.strain_increment"
    assert load_case("gs094", [f"scene.preset={name}", f"{key}=2e-3"]).get_key(key) == 2e-3
    # the resolved values, not the name, make the case
    plain = load_case("gs094", [f"{s}.{k}={toml_value(v)}" for s, f in values.items() for k, v in f.items()])
    assert case_hash(case) == case_hash(plain)


def test_bad_presets_are_one_line(tmp_path, monkeypatch):
    with pytest.raises(CaseError, match=r"^scene.preset = 'fast': allowed values are 'paper', 'quick', 'reference'"):
        load_case("gs094", ["scene.preset=fast"])
    (tmp_path / "odd.toml").write_text("[geometry]\nn_grains = 10\n")
    monkeypatch.setattr(config, "PRESETS_DIR", tmp_path)
    with pytest.raises(CaseError, match=r"odd.toml: sets \[geometry\]; a preset holds numerical settings only"):
        load_case("gs094", ["scene.preset=odd"])


def _tiny_case(path: Path) -> Path:
    """The 40-grain gs094 scene of tests/loops.py as a case file, monolithic with in-process solvers,
    increments of 2e-3 to strain 0.022 (first tear at 0.018)."""
    values = tomllib.loads((CASES_DIR / "gs094.toml").read_text())
    for text in TINY + ["coupling.scheme=\"monolithic\"", "flow.solver=\"scipy\"", "mechanics.solver=\"reference\"",
                        "mechanics.strain_increment=2e-3", "mechanics.max_strain=0.022", "output.checkpoint_every=0",
                        "sweep.workers=1", "sweep.retries=0"]:
        key, value = config.parse_override(text)
        section, name = key.split(".")
        values.setdefault(section, {})[name] = value
    path.write_text("\n".join(f"[{s}]\n" + "\n".join(f"{k} = {toml_value(v)}" for k, v in f.items())
                              for s, f in values.items()) + "\n")
    return path


def test_accuracy_driver_on_the_tiny_scene(tmp_path):
    case = _tiny_case(tmp_path / "tiny.toml")
    cmd = [sys.executable, "-m", "workflow", "accuracy", str(case), "--set", f"output.directory=\"{tmp_path}\"",
           "accuracy.knobs=[\"mechanics.strain_increment=2e-3,1e-3\",\"coupling.newton_tol=1e-6,1e-8\"]",
           "--knobs", "mechanics.strain_increment", "coupling.newton_tol"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    out = tmp_path / "tiny" / "accuracy"
    rows = list(csv.DictReader(open(out / "accuracy.csv")))
    assert [(r["knob"], r["value"]) for r in rows] == [("mechanics.strain_increment", "0.002"),
                                                       ("mechanics.strain_increment", "0.001"),
                                                       ("coupling.newton_tol", "1e-06"), ("coupling.newton_tol", "1e-08")]
    assert [r["reference"] for r in rows] == ["mechanics.strain_increment=0.001 (finest)"] * 2 + \
        ["coupling.newton_tol=1e-08 (finest)"] * 2
    assert [r["status"] for r in rows] == ["ok", "reference", "ok", "reference"]
    # three distinct runs (the case's own values are one run), each in its own directory
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["base", "newton_tol-1e-06", "strain_increment-0.001"]
    assert rows[0]["runs"] == "base" and rows[3]["runs"] == "base"
    for r in rows:
        for k in ("wall_s", "sigma_max_rel_error", "strain_at_sigma_max_rel_error", "crack_initiation_error_increments",
                  "p_mean_rms_error_Pa", "p_mean_rms_rel_error", "torn_overlap"):
            v = float(r[k])
            assert math.isfinite(v) and v >= 0, (r["knob"], r["value"], k, v)
        assert float(r["increments"]) == pytest.approx(0.022 / (1e-3 if r["value"] == "0.001" else 2e-3), abs=0.5)
        if r["status"] == "reference":
            assert float(r["sigma_max_rel_error"]) == 0 and float(r["torn_overlap"]) == 1
    assert float(rows[0]["sigma_max_rel_error"]) > 0          # half the increment moves the peak
    assert (out / "pareto.png").stat().st_size > 0 and (out / "pareto_crack.png").stat().st_size > 0
    # a second call finds every run finished (case_hash) and runs nothing
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0 and "3 runs finished earlier" in res.stderr, res.stderr[-2000:]


def test_a_point_without_errors_still_gives_its_own_figures_over_the_runs_that_finished():
    from workflow.accuracy import own_figures
    a = _hist([1e-3, 2e-3, 3e-3], [1.0, 3.0, 2.0], [-1.0, -2.0, -2.0], [[0, 0, 0], [0, 1, 0], [0, 1, 1]])
    b = _hist([1e-3, 2e-3], [2.0, 1.0], [-1.0, -1.0], [[1, 0, 0], [1, 0, 0]])
    f = own_figures([a, b])
    assert f["sigma_max_Pa"] == pytest.approx(2.5) and f["sigma_max_std_Pa"] == pytest.approx(math.sqrt(0.5))
    assert f["strain_at_sigma_max"] == pytest.approx(1.5e-3) and f["crack_initiation_strain"] == pytest.approx(1.5e-3)
    assert f["final_strain"] == pytest.approx(2.5e-3)
    one = own_figures([a])
    assert one["sigma_max_std_Pa"] is None and one["crack_initiation_strain"] == pytest.approx(2e-3)
