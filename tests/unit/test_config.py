"""Case files: defaults + overlay + overrides, validated before anything starts."""
import subprocess
import sys

import pytest

from workflow.config import CASES_DIR, CaseError, build_case, load_case, load_schema
from workflow.run import check_scene_effects


def test_defaults_hold_every_key_with_doc():
    schema = load_schema()
    for section, fields in schema.items():
        for name, f in fields.items():
            assert f.doc, f"{section}.{name} has no description"
            assert f.check(f.default) == f.default


@pytest.mark.parametrize("path", sorted(p for p in CASES_DIR.glob("*.toml") if p.stem != "defaults"))
def test_every_case_file_validates(path):
    case = load_case(path)
    check_scene_effects(case)
    assert case.name == path.stem


@pytest.mark.parametrize("values, words", [
    ({"geometry": {"n_grain": 10}}, ["unknown key geometry.n_grain", "n_grains"]),
    ({"geometri": {"n_grains": 10}}, ["unknown section [geometri]"]),
    ({"geometry": {"n_grains": "ten"}}, ["geometry.n_grains = 'ten'", "integer"]),
    ({"geometry": {"n_grains": 1}}, ["geometry.n_grains = 1", ">= 2"]),
    ({"solidification": {"target_gs": 1.0}}, ["solidification.target_gs = 1.0", "< 1"]),
    ({"solidification": {"target_gs": 0.0}}, ["solidification.target_gs = 0.0", "> 0"]),
    ({"material": {"mu_l": 0.0}}, ["material.mu_l = 0.0", "> 0"]),
    ({"material": {"mu_l": -1e-3}}, ["material.mu_l = -0.001", "> 0"]),
    ({"flow": {"solver": "fluent"}}, ["flow.solver = 'fluent'", "'freefem', 'scipy'"]),
    ({"geometry": {"box": [1e-3, 1e-3]}}, ["geometry.box", "3 entries"]),
    ({"geometry": {"box": [1e-3, -1e-3, 1e-3]}}, ["geometry.box", "> 0"]),
    ({"effects": {"flow": 1}}, ["effects.flow = 1", "true or false"]),
])
def test_bad_values_name_key_value_and_range(values, words):
    with pytest.raises(CaseError) as err:
        build_case(values)
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_overrides_are_validated_the_same_way():
    case = build_case({}, ["geometry.n_grains=12", "flow.solver=scipy", "geometry.box=[1e-4,2e-4,3e-4]"])
    assert case["geometry"]["n_grains"] == 12 and case["flow"]["solver"] == "scipy"
    assert case["geometry"]["box"] == [1e-4, 2e-4, 3e-4]
    with pytest.raises(CaseError, match="solidification.target_gs = 1.5"):
        build_case({}, ["solidification.target_gs=1.5"])
    with pytest.raises(CaseError, match="expected section.key=value"):
        build_case({}, ["n_grains"])


def test_integers_widen_to_floats_but_nothing_is_clamped():
    case = build_case({"material": {"E": 10000000000}})
    assert isinstance(case["material"]["E"], float)
    with pytest.raises(CaseError):
        build_case({"material": {"nu": 0.5}})


def test_scene_needs_its_effects():
    case = load_case("smoke", ["effects.flow=false"])
    with pytest.raises(CaseError, match="effects.flow = false: scene.kind = 'permeability' needs"):
        check_scene_effects(case)


@pytest.mark.parametrize("overrides, words", [
    (["effects.shrinkage=true"], ["effects.shrinkage = true", "effects.solidification = true"]),
    (["effects.shrinkage=true", "effects.solidification=true"], ["effects.shrinkage = true", "effects.flow = true"]),
])
def test_shrinkage_needs_solidification_and_flow(overrides, words):
    with pytest.raises(CaseError) as err:
        build_case({}, overrides)
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize("overrides, words", [
    (["flow.bc_z_max=pressure"], ["scene.kind = 'feeding'", "one face with flow.bc_* = 'pressure'"]),
    (["flow.bc_z_max=flux"], ["scene.kind = 'feeding'", "every other face 'closed'"]),
    (["feeding.end_gs=0.85"], ["feeding.end_gs = 0.85", "must exceed solidification.target_gs = 0.85"]),
    (["effects.shrinkage=false"], ["effects.shrinkage = false", "'feeding' needs effects.shrinkage = true"]),
])
def test_the_feeding_scene_needs_one_fed_face_a_later_end_and_shrinkage(overrides, words):
    with pytest.raises(CaseError) as err:
        check_scene_effects(load_case("feeding", overrides))
    for w in words:
        assert w in str(err.value)


def test_command_line_reports_one_line_and_exit_code_2(tmp_results):
    bad = tmp_results / "bad.toml"
    bad.write_text("[solidification]\ntarget_gs = 1.2\n")
    r = subprocess.run([sys.executable, "-m", "workflow", "run", str(bad)], capture_output=True, text=True,
                       cwd=CASES_DIR.parent)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert "solidification.target_gs = 1.2: out of range, allowed number > 0 and < 1" in r.stderr
    assert not (tmp_results / "results").exists()
    r = subprocess.run([sys.executable, "-m", "workflow", "check", "smoke", "--set", "geometry.seed=-1"],
                       capture_output=True, text=True, cwd=CASES_DIR.parent)
    assert r.returncode == 2 and "geometry.seed = -1" in r.stderr


@pytest.mark.parametrize("overrides, words", [
    (["mechanics.stepping=equilibrium", "mechanics.grain_model=bonded"],
     ["mechanics.stepping = 'equilibrium'", "lumped grain model only", "allowed value is 'fixed'"]),
    (["mechanics.stepping=equilibrium", "mechanics.settle_steps=20"],
     ["mechanics.settle_steps = 20", "allowed >= mechanics.equilibrium_check_steps = 50"]),
    (["mechanics.stepping=static"], ["mechanics.stepping = 'static'", "'fixed', 'equilibrium'"]),
    (["mechanics.equilibrium_tol=0"], ["mechanics.equilibrium_tol = 0", "> 0 and < 1"]),
    (["mechanics.equilibrium_check_steps=0"], ["mechanics.equilibrium_check_steps = 0", ">= 1"]),
])
def test_equilibrium_stepping_keys_are_validated(overrides, words):
    with pytest.raises(CaseError) as err:
        build_case({}, overrides)
    for w in words:
        assert w in str(err.value)


@pytest.mark.parametrize("overrides, solver", [
    ([], "yade"),
    (["mechanics.grain_model=bonded"], "reference"),
    (["mechanics.grain_model=bonded", "mechanics.solver=yade"], "yade"),
    (["mechanics.solver=reference"], "reference"),
])
def test_the_auto_mechanics_solver_is_resolved_at_load_by_the_grain_model(overrides, solver):
    # YADE carries the lumped model; the bonded model runs on its static reference unless the case asks for
    # YADE (~7 h against ~3-6 min at 100 grains, docs/deformation.md). Every later check and the run's
    # record see the solver that runs, never "auto"
    case = build_case({}, overrides)
    assert case["mechanics"]["solver"] == solver == case.settings.mechanics.solver
    assert load_schema()["mechanics"]["solver"].default == "auto"


@pytest.mark.parametrize("overrides, got", [
    (["coupling.reuse_across_tears=true", "coupling.acceleration=aitken"], "('partitioned', 'aitken')"),
    (["coupling.reuse_across_tears=true", "coupling.scheme=monolithic"], "('monolithic', 'iqn-ils')"),
])
def test_reuse_across_tears_is_refused_where_there_are_no_secant_columns(overrides, got):
    with pytest.raises(CaseError) as err:
        build_case({}, overrides)
    msg = str(err.value)
    assert "coupling.reuse_across_tears = true" in msg and "allowed with coupling.scheme = 'partitioned'" in msg
    assert got.replace("(", "(got ") in msg
    assert build_case({}, ["coupling.reuse_across_tears=true"])["coupling"]["reuse_across_tears"] is True
