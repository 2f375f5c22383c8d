"""The room rules of the README, checked on the imports (parsed with ast, nothing is imported here)."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def imports(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved against its package)."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[:len(package.split(".")) - node.level + 1] if node.level else []
            mod = ".".join([*base, node.module] if node.module else base)
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def modules(room: str):
    return sorted((ROOT / room).rglob("*.py"))


def test_no_adapter_or_yade_script_imports_workflow():
    for room in ("adapters", "yade_scripts"):
        for path in modules(room):
            bad = sorted(m for m in imports(path) if m == "workflow" or m.startswith("workflow."))
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_the_run_does_not_import_the_commands_that_run_it():
    # compare, sweep and the figures run cases (workflow.run); the command line (workflow.cli) starts them all
    for name in ("run", "modules", "config"):
        found = imports(ROOT / "workflow" / f"{name}.py")
        for cmd in ("workflow.compare", "workflow.sweep", "workflow.fig4", "workflow.fig8", "workflow.cli",
                    "workflow.accuracy"):
            assert cmd not in found, f"workflow/{name}.py imports {cmd}"


def test_failure_and_network_need_no_flow_code():
    for name in ("failure.py", "network.py"):
        found = imports(ROOT / "adapters" / name)
        assert not any(m.startswith("adapters.flow") for m in found), name


def test_the_box_faces_are_named_once():
    faces = ("x_min", "x_max", "y_min", "y_max", "z_min", "z_max")
    where = []
    for room in ("adapters", "workflow", "yade_scripts"):
        for path in modules(room):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Tuple) and tuple(getattr(e, "value", None) for e in node.elts) == faces:
                    where.append(str(path.relative_to(ROOT)))
    assert where == ["adapters/network.py"]


def test_the_accuracy_study_runs_cases_only_through_the_sweep_engine():
    # workflow/accuracy.py may touch workflow.sweep (its engine) and files in results/: no run in-process
    found = imports(ROOT / "workflow" / "accuracy.py")
    bad = sorted(m for m in found if m.startswith(("adapters", "workflow.run", "workflow.scenes", "workflow.modules",
                                                    "workflow.compare")))
    assert not bad and "workflow.sweep" in found, bad


def test_the_yade_server_takes_from_the_project_only_what_its_row_names():
    # YADE's own interpreter runs yade_scripts/: of the project it may import the wire framing and the two
    # numpy-only mechanics helpers (the Ludwik update, the mass scaling), nothing that needs the venv
    allowed = {"adapters.wire", "adapters.mechanics.ludwik", "adapters.mechanics.masses"}
    for path in modules("yade_scripts"):
        # ("adapters" itself is the base of ``from adapters import wire``, which also yields adapters.wire)
        found = {m for m in imports(path) if m.split(".")[0] in ("adapters", "workflow") and m != "adapters"}
        found = {m for m in found if not any(m.startswith(a + ".") for a in allowed)}
        assert found <= allowed, f"{path.relative_to(ROOT)} imports {sorted(found - allowed)}"
    for name in ("ludwik", "masses"):
        assert imports(ROOT / "adapters" / "mechanics" / f"{name}.py") <= {"__future__", "__future__.annotations",
                                                                            "numpy"}, name


def test_the_case_loader_takes_from_the_adapters_only_what_its_row_names():
    found = {m for m in imports(ROOT / "workflow" / "config.py") if m.startswith("adapters")}
    allowed = ("adapters.network", "adapters.mechanics.bonded")
    assert all(m.startswith(allowed) for m in found), sorted(found)
