"""The settle of fixed stepping (real YADE, the 40-grain TINY scene, dry): after an increment that ends
moving, the supports are held and Cundall-damped steps go on until kinetic/elastic is below half of
mechanics.ke_ratio_max. No physical time passes there, so a halved increment (the same DEM step count
with a shorter step) must settle as well as a full one: the settle steps at the set-up step dt0. The
server's largest-grain unbalanced force ratio is checked against the forces the advance returns."""
import numpy as np
import pytest

from adapters.mechanics import increment_time
from workflow.config import load_case
from workflow.solidification import solidify

from ..loops import TINY, mechanics

pytestmark = pytest.mark.yade

# a tight quasi-static target, so that every increment below needs the settle, and a budget it must not use up
SETTLE = TINY + ["effects.flow=false", "effects.failure=false", "mechanics.ke_ratio_max=2e-4",
                 "mechanics.settle_steps=4000"]


def settle_of(fraction):
    """One increment of ``fraction`` x the full increment time from the start, under a 0.1 MPa suction:
    (settle steps, kinetic/elastic at the end, largest grain's unbalanced force ratio, the mean ratio,
    the largest one recomputed from the returned forces)."""
    case = load_case("gs094", SETTLE)
    ms = solidify(case)
    C = len(ms.channels.half_width)
    with mechanics(case, ms) as mech:
        st = mech.advance(np.full(C, -1e5), np.zeros(C, bool), fraction * increment_time(case.settings.mechanics))
        sc = mech.scene
        free = ~sc.blocked
        has_free = free.any(axis=1) | ~sc.blocked_rot.all(axis=1)
        res = np.linalg.norm(np.where(free, st.grain_force, 0.0), axis=1)
        fc = st.normal_force + st.shear_force
        here = float(res[has_free].max() / fc[fc > 0].mean())
        return (mech.last_settle_steps, st.kinetic_state / st.elastic, mech.last_unbalanced_grain,
                mech.last_unbalanced, here, case.settings.mechanics)


def test_a_halved_increment_settles_as_a_full_one_does():
    full = settle_of(1.0)
    short = settle_of(1 / 16)            # four halvings: 1000 steps of dt0 / 16 while the supports move
    m = full[-1]
    for steps, ke, *_ in (full, short):
        assert steps < m.settle_steps                        # stopped by its target, not the cap
        assert ke <= 0.5 * m.ke_ratio_max
    # the short increment ends far from rest (the suction is a step load that 1000 steps of dt0 / 16 hardly
    # begin to carry), so it needs the settle: measured 2100 steps of dt0 against 75 for the full one. At
    # the increment's own step the settle used up its budget (3000 steps: kinetic/elastic 1.2e-3, 12x the
    # target, unbalanced force ratio 3.6 against 0.09)
    assert short[0] > full[0]


def test_the_largest_grain_ratio_bounds_the_mean_and_comes_from_the_forces():
    _, _, worst, mean, here, _ = settle_of(1.0)
    assert worst >= mean > 0
    # the server adds the moments about the nuclei (|T_i| / l_i) to the forces recomputed here: at least
    # these, and of their order (measured 1.5x: 0.209 against 0.146)
    assert here * (1 - 1e-9) <= worst <= 2 * here
