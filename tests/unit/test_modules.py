"""What a scene assembles from [effects] (workflow/modules.py): each component only when its effect is on."""
import numpy as np
import pytest

from adapters.coupling.loop import IncrementLoop
from adapters.coupling.monolithic import MonolithicLoop
from workflow.config import load_case
from workflow.modules import ModuleNotEnabled, Modules
from workflow.solidification import solidify

SMALL = ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "mechanics.solver=reference", "flow.solver=scipy"]


def assembled(name, overrides=(), imposed=None):
    case = load_case(name, [*SMALL, *overrides])
    modules = Modules(case, solidify(case))
    try:
        loop = modules.loop(imposed)
    finally:
        modules.close()
    return loop, modules


def test_a_coupled_tensile_test_assembles_every_component():
    loop, m = assembled("gs094")
    assert isinstance(loop, IncrementLoop) and loop.flow.solver is not None and loop.failure is not None
    assert m.assembled == ["mechanics:reference", "viscoplasticity", "flow:scipy", "flow participant", "failure rule",
                           "compressibility", "partitioned loop"]
    assert m.started == ["mechanics:reference", "flow:scipy"]


def test_effects_switched_off_are_not_assembled():
    loop, m = assembled("gs094", ["effects.failure=false", "effects.compressibility=false",
                                  "effects.viscoplasticity=false"])
    assert loop.failure is None and not loop.flow.compressible and not loop.mech.viscoplastic
    assert m.assembled == ["mechanics:reference", "flow:scipy", "flow participant", "partitioned loop"]


def test_the_monolithic_scheme_assembles_the_participant_without_a_flow_solver():
    loop, m = assembled("gs094", ["coupling.scheme=monolithic"])
    assert isinstance(loop, MonolithicLoop) and loop.flow.solver is None
    assert m.assembled == ["mechanics:reference", "viscoplasticity", "flow participant", "failure rule",
                           "compressibility", "monolithic loop"]
    assert m.started == ["mechanics:reference"]


def test_a_suction_scene_has_no_flow_and_no_failure():
    loop, m = assembled("suction", imposed=-1e6)
    assert loop.flow is None and loop.failure is None and loop.p_channel.max() == -1e6
    assert m.assembled == ["mechanics:reference", "viscoplasticity", "partitioned loop"]
    with pytest.raises(ModuleNotEnabled, match="effects.flow = false"):
        m.flow()


def test_the_feeding_scene_assembles_the_shrinkage_term_and_other_scenes_do_not():
    case = load_case("feeding", ["geometry.n_grains=20", "geometry.box=[2.7e-4,2.7e-4,2.7e-4]", "flow.solver=scipy"])
    m = Modules(case, solidify(case))
    try:
        flow = m.flow_increments()
        assert m.assembled == ["flow:scipy", "flow participant", "shrinkage", "compressibility"]
        assert m.started == ["flow:scipy"]
        C = flow.C
        v = np.linspace(0, 1e-8, C)
        flow.shrinkage.set_rate(v)
        prob = flow.increment_problem(np.full(C, 2e-6), np.zeros(C), np.zeros(C, bool), 1.0, np.zeros(flow.network.n_nodes))
        assert prob.beta == case["material"]["beta"] and np.array_equal(prob.v_star, v[flow.network.tri_channel])
        assert flow.steady_problem(np.full(C, 1e-6)).v_star is None      # the permeability problem has none
    finally:
        m.close()
    # a coupled tensile test and a permeability scene: no shrinkage component, no v* in their problems
    loop, m = assembled("gs094")
    assert "shrinkage" not in m.assembled and loop.flow.shrinkage is None
    C = loop.flow.C
    assert loop.flow.increment_problem(np.full(C, 2e-6), np.zeros(C), np.zeros(C, bool), 1.0,
                                       np.zeros(loop.flow.network.n_nodes)).v_star is None
    case = load_case("smoke", ["flow.solver=scipy"])
    m = Modules(case, solidify(case))
    try:
        assert m.flow().shrinkage is None and "shrinkage" not in m.assembled
    finally:
        m.close()


def test_a_tensile_test_while_cooling_assembles_the_solidification_and_the_shrinkage():
    from adapters.coupling.solidifying import SolidifyingChannels
    loop, m = assembled("gs094_cooling")
    assert isinstance(loop.solid, SolidifyingChannels) and loop.solid.shrinkage is loop.flow.shrinkage
    assert m.assembled == ["mechanics:reference", "viscoplasticity", "flow:scipy", "flow participant", "shrinkage",
                           "failure rule", "solidification", "compressibility", "partitioned loop"]
    loop, m = assembled("gs094_cooling", ["effects.shrinkage=false"])
    assert loop.solid.shrinkage is None and loop.solid.beta == 0.0 and "shrinkage" not in m.assembled
    loop, m = assembled("gs094")
    assert loop.solid is None and "solidification" not in m.assembled
