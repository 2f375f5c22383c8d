"""The mass scaling of the explicit DEM (adapters/mechanics/masses.py) against the exact stiffness of the
bonded model (the static reference's Hessian, adapters/mechanics/reference.py): central differences are
stable while lambda_max(B^-1 K) < 4 mass_factor, B the per-body stiffness sums the masses are scaled to."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from adapters.mechanics import make_mechanics_solver
from adapters.mechanics.bonded import build_units
from adapters.mechanics.masses import dilatation_stiffness, stiffness_sums
from workflow.config import load_case
from workflow.solidification import solidify

SCENE = ["geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]", "mechanics.grain_model=bonded",
         "mechanics.solver=reference"]


def largest(K, b):
    """lambda_max(B^-1 K) for a symmetric K >= 0 (translations only, 3 per body) and the sums b (per body);
    a body with b = 0 must have no stiffness and is left out."""
    on = np.repeat(b > 0, 3)
    assert abs(K[~on]).sum() == 0.0
    w = sp.diags(1.0 / np.sqrt(np.repeat(b, 3)[on]))
    return float(sla.eigsh((w @ K[on][:, on] @ w).tocsc(), k=1, which="LA", return_eigenvectors=False)[0])


@pytest.mark.parametrize("nu", [0.3, 0.45])
def test_the_set_up_masses_keep_the_bonded_dem_step_stable(nu):
    # measured on this 30-grain gs094 scene (810 sub-particles): the dilatation term against its own share of
    # the sums 1.92 at both nu (a pair spring: 2), the bonds, dilatation and intact shear members against the
    # whole sums 1.20 (nu = 0.3) and 1.72 (nu = 0.45, lambda' 14x larger). Asserted: both <= 2, the pair
    # spring's value the set-up's stability statement rests on, so every allowed mass_factor (> 0.5, i.e.
    # 4 mass_factor > 2) is stable with the channels open
    case = load_case("gs094", SCENE + [f"material.nu={nu}"])
    ms = solidify(case)
    s = case.settings
    ref = make_mechanics_solver(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity)
    scene, _, _, bonds, bond_k, dil, lam = build_units(s.mechanics, s.material, s.geometry.box, ms, s.mechanics.sub_particles)
    n = len(scene.pos)
    t = (6 * np.arange(n)[:, None] + np.arange(3)).ravel()        # the translations: sub-particles do not rotate
    lam = float(np.ravel(lam)[0])
    assert lam > 0 and np.allclose(ref.bond_l, np.linalg.norm(scene.pos[bonds[:, 1]] - scene.pos[bonds[:, 0]], axis=1))
    k_dil = (ref.Th.T @ sp.diags(ref.dil_w) @ ref.Th).tocsr()[t][:, t]
    b_dil = dilatation_stiffness(n, bonds, dil, lam, scene.vol, ref.bond_l)
    assert largest(k_dil, b_dil) <= 2.0
    closed = np.zeros(len(scene.pairs), bool)
    K = ref.stiffness(closed, closed)[t][:, t] - sp.diags(ref.eps * ref.Kdiag[t])
    b = stiffness_sums(n, scene.pairs, ref.kn, ref.ks, bonds, bond_k, dil, lam, scene.vol, ref.bond_l)
    assert largest(K, b) <= 2.0


def test_without_bonds_the_sums_are_the_stiffest_contact_and_the_shear_members():
    pairs = np.array([[0, 1], [1, 2], [0, 2]])
    kn, ks = np.array([3.0, 5.0, 4.0]), np.array([0.5, 0.25, 1.0])
    assert stiffness_sums(3, pairs, kn, ks).tolist() == [4.0 + 1.5, 5.0 + 0.75, 5.0 + 1.25]
