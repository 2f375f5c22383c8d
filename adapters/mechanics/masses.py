"""Mass scaling of the explicit DEM (yade_scripts/grains_server.py; numpy only, YADE's interpreter runs it).

The static answer does not depend on the masses, so they are chosen for the time step: body i gets
    m_i = mass_factor * b_i * dt^2   [kg],
    b_i = max_c k_n,c + sum_c k_s,c + sum_b (k_n,b + k_s,b) + sum_{axial b} |lambda'| (V_a c_a + V_b c_b) / l_b^2   [N/m]
over the channel members c at i (normal k_n = E A / d: only the stiffest is counted, contacts close one at
a time; shear k_s = E_c A / (2 max(h, h_min))), the bonds b of the bonded model at i and, for its
dilatation term W = sum_j lambda' V_j theta_j^2 / 2 (theta_j = sum_b c_jb e_b), the axial bonds at i
(V the sub-particle volumes [m3], c the weights of theta, l_b the bond length [m]).
Central differences are stable while dt^2 lambda_max(M^-1 K) < 4, i.e. lambda_max(B^-1 K) < 4 mass_factor.
A pair spring alone gives lambda_max(B^-1 K) = 2 (its two ends moving apart); the dilatation term's
share keeps the same bound, lambda_max(B_dil^-1 K_dil) <= 2 (c <= 1; measured 1.92 on the 30-grain
gs094 scene, the bonds, dilatation and shear members together 1.20 at nu = 0.3 and 1.72 at nu = 0.45:
tests/unit/test_masses.py), so every allowed mass_factor (> 0.5) is stable before contacts close.
"""
from __future__ import annotations

import numpy as np


def dilatation_stiffness(n: int, bonds: np.ndarray, dil: np.ndarray, dil_lam: float, vol: np.ndarray,
                         bond_l: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(n,) sum over the axial bonds b at each body of |lambda'| (V_a c_a + V_b c_b) / l_b^2 [N/m], added into
    ``out`` if given; ``dil`` (D, 3): bond index, c of its first and of its second body; ``bond_l`` the bond
    lengths [m]."""
    out = np.zeros(n) if out is None else out
    if dil is None or len(dil) == 0 or dil_lam == 0.0:
        return out
    db = dil[:, 0].astype(int)
    a, b = bonds[db, 0], bonds[db, 1]
    kd = abs(dil_lam) * (vol[a] * dil[:, 1] + vol[b] * dil[:, 2]) / bond_l[db] ** 2
    np.add.at(out, a, kd)
    np.add.at(out, b, kd)
    return out


def stiffness_sums(n: int, pairs: np.ndarray, kn: np.ndarray, ks: np.ndarray, bonds: np.ndarray | None = None,
                   bond_k: np.ndarray | None = None, dil: np.ndarray | None = None, dil_lam: float = 0.0,
                   vol: np.ndarray | None = None, bond_l: np.ndarray | None = None) -> np.ndarray:
    """b_i of the module docstring [N/m] for ``n`` bodies: channel members ``pairs`` (C, 2) with normal and
    shear stiffnesses ``kn``, ``ks`` (C,); optional bonds (B, 2) with ``bond_k`` (B, >= 2: k_n, k_s) and the
    dilatation term (:func:`dilatation_stiffness`)."""
    kmax = np.zeros(n)
    ksum = np.zeros(n)
    np.maximum.at(kmax, pairs[:, 0], kn)
    np.maximum.at(kmax, pairs[:, 1], kn)
    np.add.at(ksum, pairs[:, 0], ks)
    np.add.at(ksum, pairs[:, 1], ks)
    if bonds is not None and len(bonds):
        kb = bond_k[:, 0] + bond_k[:, 1]            # bonds are always active
        np.add.at(ksum, bonds[:, 0], kb)
        np.add.at(ksum, bonds[:, 1], kb)
        dilatation_stiffness(n, bonds, dil, dil_lam, vol, bond_l, out=ksum)
    return kmax + ksum
