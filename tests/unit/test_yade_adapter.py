"""The YADE adapter (adapters/mechanics/yade.py) against a mocked partner process (tests/mock_yade_server.py,
the server's protocol without YADE): what it sends, how it reads the answers, and its errors."""
import sys
from pathlib import Path

import numpy as np
import pytest

import adapters.mechanics.yade as yade_adapter
from adapters.process import SolverDied

from ..scenes import MAT, two_grains

MOCK = Path(__file__).resolve().parents[1] / "mock_yade_server.py"


def mock_server(tmp_path, monkeypatch) -> Path:
    """The adapter pointed at the mock server; returns the file the mock logs its advance requests to."""
    monkeypatch.setattr(yade_adapter, "SERVER", MOCK)
    monkeypatch.setattr(yade_adapter, "YADE_PY", sys.executable)
    monkeypatch.setattr(yade_adapter, "YADE_LIB", tmp_path)
    log = tmp_path / "requests.txt"
    monkeypatch.setenv("MOCK_YADE_LOG", str(log))
    return log


@pytest.fixture
def mocked(tmp_path, monkeypatch):
    log = mock_server(tmp_path, monkeypatch)
    mech = yade_adapter.YadeMechanics(two_grains(), MAT, 1e-7, False, dt_step=1e-3, damping=0.7, mass_factor=4.0,
                                      dt_inc=0.5, settle=(200, 5e-3))
    yield mech, log
    mech.close()


def test_setup_and_an_increment_read_back_into_a_mech_state(mocked):
    mech, log = mocked
    assert (mech.n_grains, mech.n_channels) == (2, 1)
    st = mech.advance(np.array([-1e5]), np.array([False]), 0.5)
    assert st.width[0] == 2e-6 + 1e-12 * -1e5
    assert st.time == pytest.approx(0.5) and st.kinetic_end == 2e-10 and st.kinetic_state == 2e-10
    assert st.rotation.shape == (2, 3, 3) and np.array_equal(st.rotation[1], np.eye(3))
    n_steps, relax_dt, n_samples, step, settle_steps, settle_ke, eq_tol, eq_every = map(float, log.read_text().split())
    # a full increment: steps_per_increment = dt_inc / dt_step steps of dt_step; no relaxation (not viscoplastic)
    assert (n_steps, relax_dt, n_samples, step) == (500.0, 0.0, 5.0, 0.5 / 500)
    assert (settle_steps, settle_ke) == (200.0, 5e-3)
    assert (eq_tol, eq_every) == (0.0, 0.0)                   # fixed stepping
    assert mech.last_dem_steps == 500 and mech.last_unbalanced == 1e-4
    assert (mech.dem_steps_taken, mech.dem_advances) == (500, 1)


def test_equilibrium_stepping_sends_its_tolerance_and_check_interval(tmp_path, monkeypatch):
    log = mock_server(tmp_path, monkeypatch)
    with pytest.raises(ValueError, match="equilibrium stepping needs a tolerance > 0"):
        yade_adapter.YadeMechanics(two_grains(), MAT, 1e-7, False, dt_step=1e-3, damping=0.7, mass_factor=4.0,
                                   dt_inc=0.5, settle=(200, 5e-3), equilibrium=(0.0, 50))
    with yade_adapter.YadeMechanics(two_grains(), MAT, 1e-7, False, dt_step=1e-3, damping=0.7, mass_factor=4.0,
                                    dt_inc=0.5, settle=(200, 5e-3), equilibrium=(3e-3, 50)) as mech:
        mech.advance(np.zeros(1), np.zeros(1, bool), 0.5)
    assert list(map(float, log.read_text().split()))[-2:] == [3e-3, 50.0]


def test_a_halved_increment_keeps_the_step_count_and_restore_rewinds_the_clock(mocked):
    mech, log = mocked
    mech.save()
    st = mech.advance(np.zeros(1), np.zeros(1, bool), 0.25)
    assert st.time == pytest.approx(0.25)
    n_steps, _, _, step = map(float, log.read_text().split()[:4])
    assert n_steps == 500 and step == 0.25 / 500
    mech.restore()
    assert mech.advance(np.zeros(1), np.zeros(1, bool), 0.5).time == pytest.approx(0.5)


def test_errors_of_the_partner_and_of_its_answers(mocked):
    mech, log = mocked
    with pytest.raises(FloatingPointError, match="non-finite input"):
        mech.advance(np.array([np.nan]), np.zeros(1, bool), 0.5)           # refused before anything is sent
    assert not log.exists()
    with pytest.raises(FloatingPointError, match="non-finite width"):
        mech.advance(np.array([-1.0]), np.zeros(1, bool), 0.5)
    with pytest.raises(SolverDied, match="mock: pressure above 1 GPa"):
        mech.advance(np.array([2e9]), np.zeros(1, bool), 0.5)


def test_close_asks_the_partner_to_quit(mocked):
    mech, _ = mocked
    proc = mech.proc.proc
    mech.close()
    assert proc.wait(timeout=10) == 0 and mech.proc is None
