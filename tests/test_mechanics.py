"""Deformation module with the real YADE: suction, contact, Ludwik creep, time-step independence,
no open port, a clear error when YADE dies."""
import os
import signal

import numpy as np
import pytest

from adapters.mechanics.base import MechScene
from adapters.process import SolverDied
from workflow.config import build_case, load_case
from workflow.run import run_case

pytestmark = pytest.mark.yade

MAT = build_case({})["material"]
E, KS, M = MAT["E"], MAT["k_s"], MAT["m"]


def two_grains(h0=1e-6, d=1e-4, A=1e-8):
    blocked = np.array([[True, True, True], [False, True, True]])
    return MechScene(pos=np.array([[0.0, 0, 0], [d, 0, 0]]), vol=np.array([d ** 3, d ** 3]), pairs=np.array([[0, 1]]),
                     area=np.array([A]), normal=np.array([[1.0, 0, 0]]), centroid=np.array([[d / 2, 0, 0]]),
                     h0=np.array([h0]), blocked=blocked, blocked_rot=np.ones((2, 3), bool), vimp=np.zeros((2, 3)),
                     on_face=np.array([[True, False, False, False, False, False], [False] * 6]),
                     box=np.array([2 * d, d, d]), pulled_face=-1)


def yade(scene, viscoplastic=False, dt_step=1e-4, damping=0.7):
    from adapters.mechanics.yade import YadeMechanics
    return YadeMechanics(scene, MAT, {"viscoplasticity": viscoplastic}, dt_step, damping, 4.0, 1e-7)


def listening_sockets(pid):
    """TCP/UDP sockets in LISTEN state (or bound UDP) owned by process pid, from /proc."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{table}") as fh:
            for line in fh.readlines()[1:]:
                cols = line.split()
                state, inode = cols[3], cols[9]
                if inode in inodes and (state == "0A" or table.startswith("udp")):
                    found.append((table, cols[1]))
    return found


def test_suction_gives_stress_minus_p(tmp_results):
    # tolerance 2%: E_c shear of the channels adds E_c * strain-like terms, ~0.4% at this strain
    s = run_case(load_case("suction", ["output.png=false"]))
    assert s["status"] == "ok"
    assert s["stress_xx_Pa"] == pytest.approx(-s["imposed_pressure_Pa"], rel=0.02)
    assert s["kinetic_to_elastic_max"] < s["kinetic_to_elastic_limit"]
    assert s["solvers_started"] == ["mechanics:yade"]           # no flow solver: FreeFEM never started


def test_pressed_grains_do_not_interpenetrate_and_yade_opens_no_port():
    # suction p pulls grain 1 onto grain 0 through a 2 um gap; at equilibrium the overlap is
    # p A / k_n = p d / E = 1e-8 m, i.e. 0.5% of the channel width (limit stated: 5%), within 2%.
    sc = two_grains()
    p = -1e6
    with yade(sc) as mech:
        assert listening_sockets(mech.proc.proc.pid) == []
        for _ in range(3):
            st = mech.advance(np.array([p]), np.array([False]), 0.05)
        overlap = st.overlap[0]
        assert overlap == pytest.approx(-p * 1e-8 / (E * 1e-8 / 1e-4), rel=0.02)
        assert overlap <= 0.05 * 2e-6
        assert st.width[0] == 0.0
        assert st.normal_force[0] == pytest.approx(-p * 1e-8, rel=0.02)


def test_contact_creeps_at_ludwik_rate():
    # a contact held by a constant force F = -p A creeps at v = d (sigma / k_s)^(1/m), sigma = F / A
    # (n = 0). Each increment relaxes 2% of the elastic overlap, so the measured mean rate matches within 5%.
    sc = two_grains(h0=0.0)
    p = -5e6
    with yade(sc, viscoplastic=True) as mech:
        dt = 0.5
        xs = []
        for _ in range(5):
            st = mech.advance(np.array([p]), np.array([False]), dt)
            xs.append(st.positions[1, 0])
    v = -np.diff(xs).mean() / dt
    assert v == pytest.approx(1e-4 * (-p / KS) ** (1 / M), rel=0.05)


def test_halving_the_time_step_changes_the_curve_by_less_than_one_percent(tmp_results):
    base = ["geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]", "effects.flow=false", "effects.failure=false",
            "mechanics.max_strain=1.5e-3", "output.png=false"]
    curves = []
    for steps in (2000, 4000):
        s = run_case(load_case("gs094", base + [f"mechanics.steps_per_increment={steps}", f"output.directory=\"r{steps}\""]))
        import h5py
        with h5py.File(tmp_results / f"r{steps}" / "gs094" / "history.h5") as f:
            curves.append(f["stress"][:])
        assert s["solvers_started"] == ["mechanics:yade"]     # a dry test never starts FreeFEM
    assert np.abs(curves[0] - curves[1]).max() <= 0.01 * np.abs(curves[1]).max()


def test_a_dead_yade_stops_the_run_with_a_clear_message():
    with yade(two_grains()) as mech:
        os.kill(mech.proc.proc.pid, signal.SIGKILL)
        with pytest.raises(SolverDied, match="YADE stopped"):
            mech.advance(np.array([0.0]), np.array([False]), 0.01)
