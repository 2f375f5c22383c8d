"""The workflow end to end on the smoke scene: outputs, effects deciding which solvers start."""
import json
import os
import signal

import pytest

from workflow.config import load_case
from workflow.modules import ModuleNotEnabled, Modules
from workflow.run import run_case


@pytest.mark.freefem
def test_smoke_writes_the_outputs_and_starts_only_freefem(tmp_results):
    s = run_case(load_case("smoke"))
    out = tmp_results / "results" / "smoke"
    for name in ("summary.json", "geometry.h5", "network.xdmf", "grains.vtu", "channels.png", "pressure.xdmf",
                 "pressure.png", "flow_plates.png", "run.log"):
        assert (out / name).is_file(), name
    saved = json.loads((out / "summary.json").read_text())
    assert saved["description"] == "40 grains, permeability at gs = 0.90 (SM + FFM)"     # cases/smoke.toml
    for key in ("n_grains", "n_channels", "gs", "temperature_K", "mean_h_m", "Ss_per_m", "wall_s",
                "permeability_m2", "KSs2", "carman_kozeny", "max_pressure_drop_Pa", "flow_solver"):
        assert key in saved, key
    assert saved["status"] == "ok" and s["solvers_started"] == ["flow:freefem"]   # never YADE
    # the wall time spent on FreeFEM (start-up and solves) is part of the run's, and nothing on YADE
    assert set(saved["solver_wait_s"]) == {"FreeFEM"}
    assert 0 < saved["solver_wait_s"]["FreeFEM"] < saved["wall_s"]
    assert saved["mass_balance_rel"] < 1e-7       # CG stops at backward error 1e-10 (|A||x| scale)
    assert saved["gs"] == pytest.approx(0.9, abs=1e-9)


def test_the_scipy_swap_gives_the_same_permeability(tmp_results):
    a = run_case(load_case("smoke", ["flow.solver=scipy", "output.png=false"]))
    assert a["solvers_started"] == ["flow:scipy"]
    b = run_case(load_case("smoke", ["flow.solver=scipy", "flow.linear_solver=direct", "output.png=false"]))
    assert a["permeability_m2"] == pytest.approx(b["permeability_m2"], rel=1e-8)


def test_modules_refuse_what_the_effects_do_not_call_for():
    case = load_case("smoke", ["effects.flow=false", "scene.kind=\"geometry\""])
    mods = Modules(case, microstructure=None)
    with pytest.raises(ModuleNotEnabled):
        mods.flow()
    with pytest.raises(ModuleNotEnabled):
        mods.mechanics()
    assert mods.started == []


def test_geometry_scene_starts_no_solver(tmp_results):
    s = run_case(load_case("smoke", ["effects.flow=false", "scene.kind=\"geometry\"", "output.png=false"]))
    assert s["status"] == "ok" and s["solvers_started"] == []


@pytest.mark.freefem
def test_a_dead_freefem_stops_the_run_with_a_clear_message_and_keeps_outputs(tmp_results, monkeypatch):
    from adapters.flow.freefem import FreeFemFlow
    from adapters.process import SolverDied
    real_solve = FreeFemFlow.solve

    def dying(self, problem):
        os.kill(self.proc.proc.pid, signal.SIGKILL)
        return real_solve(self, problem)

    monkeypatch.setattr(FreeFemFlow, "solve", dying)
    with pytest.raises(SolverDied, match="FreeFEM stopped"):
        run_case(load_case("smoke", ["output.png=false"]))
    out = tmp_results / "results" / "smoke"
    saved = json.loads((out / "summary.json").read_text())
    assert saved["status"] == "failed" and "FreeFEM stopped" in saved["error"]
    assert (out / "geometry.h5").is_file()
