"""Small mechanics scenes with exact answers and the default material, shared by the mechanics tests."""
import numpy as np
import pytest

from adapters.mechanics.base import MechScene
from workflow.config import build_case

MAT = build_case({}).settings.material
E, KS, M = MAT.E, MAT.k_s, MAT.m


def two_grains(h0=1e-6, d=1e-4, A=1e-8):
    blocked = np.array([[True, True, True], [False, True, True]])
    return MechScene(pos=np.array([[0.0, 0, 0], [d, 0, 0]]), vol=np.array([d ** 3, d ** 3]), pairs=np.array([[0, 1]]),
                     area=np.array([A]), normal=np.array([[1.0, 0, 0]]), centroid=np.array([[d / 2, 0, 0]]),
                     h0=np.array([h0]), blocked=blocked, blocked_rot=np.ones((2, 3), bool), vimp=np.zeros((2, 3)),
                     on_face=np.array([[True, False, False, False, False, False], [False] * 6]),
                     box=np.array([2 * d, d, d]), pulled_face=-1)


def assert_creeps_at_ludwik_rate(mech, p=-5e6, dt=0.5):
    """A contact held by a constant force F = -p A (grains of ``two_grains(h0=0)``, d = 1e-4 m) creeps at
    v = d (sigma / k_s)^(1/m), sigma = F / A (n = 0). Each increment relaxes 2% of the elastic overlap,
    so the measured mean rate matches within 5%."""
    xs = [mech.advance(np.array([p]), np.array([False]), dt).positions[1, 0] for _ in range(5)]
    v = -np.diff(xs).mean() / dt
    assert v == pytest.approx(1e-4 * (-p / KS) ** (1 / M), rel=0.05)


def run_in(directory, name: str, overrides: list):
    """Run case ``name`` with ``overrides`` from ``directory`` (its results/ go there); returns the case,
    its summary, the run's output folder and its history.h5 as a dict of arrays."""
    import os

    import h5py

    from workflow.config import load_case
    from workflow.run import run_case
    cwd = os.getcwd()
    os.chdir(directory)
    try:
        case = load_case(name, overrides)
        summary = run_case(case)
    finally:
        os.chdir(cwd)
    out = directory / "results" / name
    with h5py.File(out / "history.h5") as f:
        hist = {k: f[k][:] for k in f}
    return case, summary, out, hist
