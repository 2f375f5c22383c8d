"""Static reference of the bonded grain model (adapters/mechanics/reference.py with bonds; no YADE): the
lattice's elastic tensor exactly, E and nu of a free block, Ludwik flow, creep of the bonds as the YADE
server does it, save/restore and checkpoint of the bond shifts, and a coupled tensile run."""
import numpy as np
import pytest

from adapters.mechanics.bonded import lame
from workflow.config import build_case, load_case
from workflow.run import run_case

from ..scenes import E, KS, M, MAT, assert_lattice_tensor, static_block


@pytest.mark.parametrize("ax", [0, 1, 2], ids="xyz")
def test_static_bonded_lattice_has_the_exact_elastic_tensor(ax):
    # every sub-particle moved with a homogeneous strain: the static bond and dilatation forces give C : eps
    # with C_11 = lambda + 2 mu, C_12 = lambda, C_44 = mu of the lattice (adapters/mechanics/bonded.py).
    # The model is linear, so the only error is the Love-Weber sum's deformed bond vectors: C_11 is off by
    # the strain, 2e-4 (tolerance 3e-4); C_12 and C_44 by 5.7e-13 (tolerance 1e-9)
    assert_lattice_tensor(static_block, ax, 3e-4, 1e-9, 1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0], ids=["tension", "compression"])
def test_static_bonded_block_in_uniaxial_stress_has_E_and_nu(sign):
    # the free 6^3 block of tests/integration/test_mechanics.py at static equilibrium: inside, E within 5%
    # and nu within 0.03 (the bar; measured 1.0175 E / 1.0171 E and 0.2845, the same along x, y
    # and z); the block as a whole 0.9396 E (the bonds its surface lacks). The YADE block is held to
    # this static answer in tests/integration/test_mechanics.py
    eps, S, st, scene, _ = static_block(("tension", 0, sign))
    assert S[0, 0] / eps[0, 0] == pytest.approx(E, rel=0.05)
    for k in (1, 2):
        assert -eps[k, k] / eps[0, 0] == pytest.approx(MAT.nu, abs=0.03)
    assert st.stress(scene, 1) / (sign * 1e-3 * st.time) == pytest.approx(0.9396 * E, rel=1e-3)


def test_static_bonded_block_in_pure_shear_has_G():
    # measured 1.0028 G in xy, yz and zx alike
    eps, S, *_ = static_block(("pure", 0, 1))
    assert (S[0, 0] - S[1, 1]) / (2 * (eps[0, 0] - eps[1, 1])) == pytest.approx(lame(E, MAT.nu)[0], rel=0.01)


def test_static_bonded_block_flows_at_ludwiks_stress():
    # as the YADE block: k_s epsdot^m within 7% after 80 increments of 0.05 s (measured 0.938 of it; YADE
    # 0.941). The bonds creep by the same exact Ludwik step as in the YADE server, so the end-of-increment
    # relaxation's lag shows here too: 0.925 and 0.919 at 0.025 s and 0.0125 s
    rate = 1e-3
    *_, st, scene, mech = static_block(("tension", 0, 1.0), rate, viscoplastic=True, increments=80)
    assert st.stress(scene, 1) == pytest.approx(KS * rate ** M, rel=0.07)
    assert np.abs(mech.bond_shift).max() > 0


def test_bond_shifts_are_saved_restored_and_checkpointed():
    *_, st, scene, mech = static_block(("tension", 0, 1.0), viscoplastic=True, increments=3)
    mech.save()
    kept = mech.bond_shift.copy()
    after = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    assert not np.array_equal(mech.bond_shift, kept)
    mech.restore()
    assert np.array_equal(mech.bond_shift, kept)
    again = mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    assert again.stress(scene, 1) == after.stress(scene, 1)          # the same increment, bit for bit
    d = {k: np.array(v) for k, v in mech.dump(None).items()}
    mech.advance(np.zeros(0), np.zeros(0, bool), 0.05)
    mech.load(None, d)
    assert np.array_equal(mech.bond_shift, d["bond_shift"]) and mech.time == float(d["time"])


def test_bonded_model_may_use_the_reference_but_not_the_monolithic_scheme_nor_a_non_cubic_lattice():
    from workflow.config import CaseError
    build_case({"mechanics": {"solver": "reference", "grain_model": "bonded"}})
    with pytest.raises(CaseError, match="grain_model = 'bonded'.*monolithic.*lumped"):
        build_case({"coupling": {"scheme": "monolithic"}, "mechanics": {"grain_model": "bonded"}})
    # a box whose lattice cells are not cubes is refused when the case is loaded, before any solver
    with pytest.raises(CaseError, match=r"geometry.box = \[0.00045, 0.00045, 0.0005\]: the bonded model needs a cubic "
                                        r"lattice.*\[11, 11, 12\] cells"):
        build_case({"mechanics": {"grain_model": "bonded"}, "geometry": {"box": [4.5e-4, 4.5e-4, 5e-4]}})
    build_case({"geometry": {"box": [4.5e-4, 4.5e-4, 5e-4]}})            # the lumped model has no lattice
    # facet-aligned members exist in the static reference of the bonded model only (which auto gives it)
    build_case({"mechanics": {"member_axis": "facet", "grain_model": "bonded"}})
    for other in ({"grain_model": "bonded", "solver": "yade"}, {"solver": "reference"}):
        with pytest.raises(CaseError, match="member_axis = 'facet': the bonded model's static reference only"):
            build_case({"mechanics": {"member_axis": "facet", **other}})


def test_static_bonded_tensile_test_tears_with_every_increment_verified(tmp_results):
    # a 20-grain coupled tensile test with the static bonded mechanics and FreeFEM, to fracture: every
    # increment verified, the static check of its mechanism ratio applied to sub-particle scene
    s = run_case(load_case("gs094", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]",
                                     "geometry.seed=3", "mechanics.grain_model=bonded", "mechanics.solver=reference",
                                     "output.png=false"]))
    assert s["status"] == "ok" and s["grain_model"] == "bonded"
    assert s["solvers_started"] == ["mechanics:reference", "flow:freefem"]
    assert s["unconverged_increments"] == 0 and s["n_torn_channels"] > 0
    assert s["end"].startswith("fractured")
    assert "dem_steps_per_increment" not in s                  # a static solver takes no DEM steps
    assert s["regularisation_force_ratio_max"] < 1e-2


def test_facet_aligned_members_bring_the_bonded_model_to_the_lumped_one_before_the_first_tear(tmp_results):
    # the 20-grain scene to strain 0.005 (no tear yet), all three static: the grains barely deform
    # (E / E_c ~ 4000), so before the first tear the bonded model should carry what the lumped one does.
    # With members along their lattice line (YADE's) it carries 696.1 kPa against 733.7 kPa (-5.1%):
    # their shear springs act across a line up to ~25 degrees off the facet normal. With the laws on the
    # facet normal (mechanics.member_axis = "facet") 723.8 kPa (-1.3%). Asserted: facet within 2.5%,
    # and closer than lattice
    base = ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "geometry.seed=3", "mechanics.solver=reference",
            "mechanics.max_strain=0.005", "output.png=false", "output.checkpoint_every=0"]
    stress = {}
    for label, extra in (("lumped", []), ("lattice", ["mechanics.grain_model=bonded"]),
                         ("facet", ["mechanics.grain_model=bonded", "mechanics.member_axis=facet"])):
        s = run_case(load_case("gs094", base + extra + [f"output.directory=\"{label}\""]))
        assert s["status"] == "ok" and s["n_torn_channels"] == 0
        stress[label] = s["stress_xx_Pa"]
    assert stress["facet"] == pytest.approx(stress["lumped"], rel=0.025)
    assert abs(stress["facet"] / stress["lumped"] - 1) < abs(stress["lattice"] / stress["lumped"] - 1)
