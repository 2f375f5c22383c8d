"""The feeding scene (`make case CASE=feeding`) on a small RVE: files, the volume balance, Darcy."""
import h5py
import numpy as np
import pytest

from workflow.config import load_case
from workflow.run import run_case

SMALL = ["geometry.n_grains=60", "geometry.box=[4e-4,4e-4,4e-4]", "feeding.increments=3"]


@pytest.mark.parametrize("solver", ["scipy", pytest.param("freefem", marks=pytest.mark.freefem)])
def test_the_feeding_scene_writes_the_pressure_drop_against_gs(tmp_results, solver):
    s = run_case(load_case("feeding", [*SMALL, f"flow.solver={solver}"]))
    out = tmp_results / "results" / "feeding"
    assert s["status"] == "ok" and s["solvers_started"] == [f"flow:{solver}"]
    assert (out / "feeding.png").is_file() and (out / "pressure.xdmf").is_file()
    with h5py.File(out / "history.h5") as f:
        gs, far, darcy = f["gs"][:], f["dp_far_Pa"][:], f["dp_darcy_two_pressure_Pa"][:]
        inflow = f["inflow_over_demand"][:]
    assert len(gs) == 3 and np.all(np.diff(gs) > 0) and gs[-1] == pytest.approx(0.95, abs=1e-9)
    assert np.all(far > 0) and s["dp_far_end_Pa"] == far[-1]
    # the fed face delivers the shrinkage demand; the rest fills the compressibility term, (2h/K_l) dp/dt
    # ~ 1e-11 of it here
    assert inflow == pytest.approx(np.ones(3), abs=1e-6)
    # Darcy with the permeability measured with pressure on both faces: 1.056-1.058 on this RVE of ~4 grains
    # across (1.000-1.003 at 1000 grains, 10 across: docs/flow.md); 10% bounds a small RVE's departure
    # from a continuum, not a discretisation error
    assert far / darcy == pytest.approx(np.ones(3), abs=0.1)
