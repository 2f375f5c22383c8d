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


def bonded_block_scene(load, rate=1e-3, n=6, s=2.5e-5):
    """A block of n^3 sub-particles bonded as inside one grain (adapters.mechanics.bonded.grain_lattice),
    supports at the outer sub-particle centres. ``load``:
    - ("tension", ax, sign): rollers on the three low faces, the high face ax pulled (+1) or pushed (-1);
    - ("pure", ax, other): as tension, and the high face ``other`` pushed at the same rate (pure shear);
    - ("affine", H): every sub-particle moves with the velocity rate (H X) (a homogeneous strain rate
      rate sym(H), imposed).
    Returns the scene, the lattice indices and the bonded terms (bonds, bond_k, dilatation, lambda')."""
    from adapters.mechanics.bonded import grain_lattice
    idx = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    pos = (idx + 0.5) * s
    bonds, bond_k, dil, lam = grain_lattice(idx, np.zeros(len(idx), int), s, E, MAT.nu, MAT.m)
    L = n * s
    blocked = np.zeros((len(pos), 3), bool)
    vimp = np.zeros((len(pos), 3))
    on_face = np.zeros((len(pos), 6), bool)
    if load[0] == "affine":
        blocked[:] = True
        vimp[:] = rate * (pos - pos[0]) @ np.asarray(load[1], float).T
    else:
        for k in range(3):
            blocked[idx[:, k] == 0, k] = True
        pulled = [(load[1], load[2])] if load[0] == "tension" else [(load[1], 1.0), (load[2], -1.0)]
        for ax, sign in pulled:
            top = idx[:, ax] == n - 1
            blocked[top, ax] = True
            vimp[top, ax] = sign * rate * (L - s)      # supports at the outer sub-particle centres
            on_face[top, 2 * ax + 1] = True
    scene = MechScene(pos=pos, vol=np.full(len(pos), s ** 3), pairs=np.zeros((0, 2), int), area=np.zeros(0),
                      normal=np.zeros((0, 3)), centroid=np.zeros((0, 3)), h0=np.zeros(0), blocked=blocked,
                      blocked_rot=np.ones((len(pos), 3), bool), vimp=vimp, on_face=on_face,
                      box=np.array([L, L, L]), pulled_face=2 * load[1] + 1 if load[0] != "affine" else 1)
    return scene, idx, (bonds, bond_k, dil, np.array([lam]))


def bulk_strain_stress(mech, st, idx, bonds, n, s=2.5e-5):
    """(strain, stress [Pa]) inside the block: the least-squares displacement gradient over the
    sub-particles at least one layer inside, and the Love-Weber stress (1 / (M s^3)) sum_i sum_{b at i}
    -F_b (x) l_b / 2 of the M at least two layers inside (F_b the bond's force on its second body,
    dilatation term included; l_b = x_2 - x_1): their bonds reach no surface sub-particle, whose
    dilatation acts through its one axial bond per axis)."""
    x, X = st.positions, mech.scene.pos
    fit = np.all((idx >= 1) & (idx <= n - 2), axis=1)
    inner = np.all((idx >= 2) & (idx <= n - 3), axis=1)
    A = np.column_stack([np.ones(fit.sum()), X[fit]])
    H = np.linalg.lstsq(A, (x - X)[fit], rcond=None)[0][1:].T
    lb = x[bonds[:, 1]] - x[bonds[:, 0]]
    S = np.zeros((3, 3))
    for end in (0, 1):
        sel = inner[bonds[:, end]]
        S += 0.5 * np.einsum("bi,bj->ij", -mech.last_bond_forces[sel], lb[sel])
    return 0.5 * (H + H.T), S / (inner.sum() * s ** 3)


def static_block(load, rate=1e-3, viscoplastic=False, n=6, s=2.5e-5, increments=4, dt=0.05):
    """The static reference mechanics (adapters/mechanics/reference.py, bonded) on
    :func:`bonded_block_scene` after ``increments`` increments of ``dt`` [s]: (strain, stress inside the
    block (:func:`bulk_strain_stress`), the last state, the scene, the solver)."""
    from adapters.mechanics.reference import ReferenceMechanics
    scene, idx, extra = bonded_block_scene(load, rate, n, s)
    mech = ReferenceMechanics(scene, MAT, 1e-7, viscoplastic, bonds=extra)
    for _ in range(increments):
        st = mech.advance(np.zeros(0), np.zeros(0, bool), dt)
    return (*bulk_strain_stress(mech, st, idx, extra[0], n, s), st, scene, mech)


def assert_lattice_tensor(block, ax: int, rel_11: float, rel_12: float, rel_44: float) -> None:
    """The bonded lattice's elastic tensor from ``block(load)`` -> (strain, stress, ...) under a homogeneous
    strain on every sub-particle: uniaxial strain along ``ax`` gives C_11 = lambda + 2 mu and C_12 =
    lambda, simple shear in the plane (ax, ax + 1) C_44 = mu (isotropy: (C_11 - C_12) / 2), each within
    its relative tolerance."""
    from adapters.mechanics.bonded import lame
    mu, lam_d = lame(E, MAT.nu)
    lam = mu + lam_d
    unit = np.eye(3)
    eps, S, *_ = block(("affine", np.outer(unit[ax], unit[ax])))
    e = eps[ax, ax]
    assert S[ax, ax] / e == pytest.approx(lam + 2 * mu, rel=rel_11)                  # C_11
    for k in {0, 1, 2} - {ax}:
        assert S[k, k] / e == pytest.approx(lam, rel=rel_12)                          # C_12
    b = (ax + 1) % 3
    eps, S, *_ = block(("affine", np.outer(unit[ax], unit[b])))
    assert S[ax, b] / (2 * eps[ax, b]) == pytest.approx(mu, rel=rel_44)              # C_44
