"""Verification of the shrinkage source 2 beta v* (paper eq. 2), both flow solvers (FreeFEM for real).

(a) Feeding of a uniform sink. Plane channels along x in [0, L] (two square tubes touching along a
4-fold line, :func:`tubes`), uniform h and v*; p = p0 on x = 0, every other face closed. Every channel
carries the same 1D problem, so the junctions exchange nothing and

    k p'' = 2 beta v*,  p(0) = p0,  p'(L) = 0   ->   p(x) = p0 + (beta v* / k) (x^2 - 2 L x),  k = 2 h^3 / (3 mu),

which is also Darcy's law with a uniform sink: K = k mu a (a the channel area per volume), sink
2 beta v* a per volume. P1 on a structured mesh is nodally exact for a 1D constant-coefficient
problem (the load int 2 beta v* v is integrated exactly), so the tolerance 1e-6 of the drop
beta v* L^2 / k (the issue's) is met with ~1e-12 to spare: it bounds round-off, not discretisation.

(b) Volume balance of a closed network with shrinkage only (no opening, no feeding): every implicit-Euler
step satisfies sum_i m_i (p_i - p_old,i) = -sum_t 2 beta v*_t A_t, m_i = lumped 2h/(K_l dt). With v*
uniform the mean pressure (m-weighted) falls at
    dp/dt = -K_l beta v* S / g_l,    S = 2 sum A / V,  g_l = sum 2 h A / V  (the network's liquid),
and, the network conducting in ~3 mu l^2 / (K_l h^2) ~ 1e-7 s << dt, every node within 1e-6 of it.
To first order: the widths are those of the end of the step (v* changes them by v* dt / h per step).
"""
import numpy as np
import pytest

from adapters.flow import FlowProblem, face_flows, isolated_nodes, make_flow_solver
from adapters.flow.base import operator_parts
from workflow.config import build_case
from workflow.solidification import solidify

from ..networks import merge, network, plate

MU, KL, BETA = 1.3e-3, 4.5e10, 0.07
SOLVERS = [pytest.param("scipy", id="scipy"), pytest.param("freefem", id="freefem", marks=pytest.mark.freefem)]
CLOSED = ("closed",) * 6


@pytest.fixture(params=SOLVERS)
def solver_name(request):
    return request.param


def tubes(L=2e-4, a=4e-5, nx=24, n=4):
    """Two square tubes along x whose cross-sections touch at one corner (a 4-fold line there, 2-fold at
    the other corners), in a box L x 3a x 3a. Each side is a structured strip of right triangles running
    from one corner to the next around its square, so every line is one plate's first row and another's
    last: the consistent load of the nodes at x = L is then the same per unit transverse length as
    inside, and a function of x alone solves the discrete problem (free side edges would break this at
    their corners)."""
    ex, plates = np.array([L, 0, 0]), []
    for y0, z0 in ((a / 2, a / 2), (1.5 * a, 1.5 * a)):
        corners = [np.array([0, y0, z0]), np.array([0, y0 + a, z0]), np.array([0, y0 + a, z0 + a]),
                   np.array([0, y0, z0 + a])]
        for k in range(4):
            plates.append(plate(corners[k], ex, corners[(k + 1) % 4] - corners[k], nx, n))
    pts, tri, owner = merge(plates)
    return network(pts, tri, owner, [L, 3 * a, 3 * a]), (L, 3 * a, 3 * a)


def shrink_problem(net, h, v_star, bc_type=CLOSED, bc_value=(0.0,) * 6, inv_dt=0.0, p_old=None):
    n_tri = len(net.triangles)
    return FlowProblem(h=np.broadcast_to(h, (n_tri,)).astype(float), source=np.zeros(n_tri),
                       p_old=np.zeros(net.n_nodes) if p_old is None else p_old, mu=MU, K_l=KL, inv_dt=inv_dt,
                       bc_type=bc_type, bc_value=bc_value, v_star=np.broadcast_to(v_star, (n_tri,)).astype(float),
                       beta=BETA)


def exact_feeding(x, L, h, v_star, p0):
    k = 2 * h ** 3 / (3 * MU)
    return p0 + BETA * v_star / k * (x ** 2 - 2 * L * x), BETA * v_star * L ** 2 / k


def test_the_tubes_are_one_network_with_a_four_fold_line():
    net, _ = tubes()
    edges = np.sort(np.vstack([net.triangles[:, [0, 1]], net.triangles[:, [1, 2]], net.triangles[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert count.max() == 4 and (count == 4).sum() == 24          # the shared corner line, 24 edges


@pytest.mark.parametrize("linear", ["direct", "cg"])
@pytest.mark.parametrize("compressible", [False, True], ids=["steady", "compressible"])
def test_uniform_sink_fed_from_one_face_has_the_exact_quadratic_profile(solver_name, linear, compressible):
    net, box = tubes()
    L = box[0]
    h, v_star, p0 = 1e-6, 2e-8, 1.0e4
    x = net.points[:, 0]
    exact, drop = exact_feeding(x, L, h, v_star, p0)
    bct = ("pressure",) + ("closed",) * 5
    # compressible: an implicit-Euler step from the steady profile stays on it (c (p - p_old) = 0 there)
    prob = shrink_problem(net, h, v_star, bct, (p0, 0, 0, 0, 0, 0), inv_dt=10.0 if compressible else 0.0,
                          p_old=exact.copy() if compressible else None)
    with make_flow_solver(solver_name, net, box, linear, 1e-13) as s:
        p = s.solve(prob)
        own = s.last_face_flows
    # measured 3e-10 .. 1.5e-8 (round-off of the 1e4 Pa offset against a 0.11 Pa drop)
    err = np.abs(p - exact).max() / drop
    assert err <= 1e-6, err
    # what enters through x = 0 is what solidification draws: 2 beta v* times the channel area
    # (measured 4e-11 .. 3e-9, the same round-off; tolerance 1e-6)
    demand = 2 * BETA * v_star * net.tri_area().sum()
    for flows in (own, face_flows(net, prob, p, box)):
        assert -flows[0] == pytest.approx(demand, rel=1e-6, abs=0)
        assert flows[1:] == pytest.approx(np.zeros(5), abs=1e-12 * demand)


def test_the_shrinkage_source_is_the_opening_source_of_the_same_rate():
    # 2 beta v* enters the balance exactly as an opening rate wdot = 2 beta v* does (eq. 2)
    net, box = tubes(nx=6, n=2)
    rng = np.random.default_rng(2)
    n_tri = len(net.triangles)
    h, v = rng.uniform(0.5e-6, 2e-6, n_tri), rng.uniform(0, 1e-7, n_tri)
    a = operator_parts(net, shrink_problem(net, h, v))[2]
    b = operator_parts(net, FlowProblem(h=h, source=2 * BETA * v, p_old=np.zeros(net.n_nodes), mu=MU, K_l=KL,
                                        inv_dt=0.0, bc_type=CLOSED, bc_value=(0.0,) * 6))[2]
    assert a == pytest.approx(b, rel=1e-14)


@pytest.fixture(scope="module")
def voronoi():
    return solidify(build_case({"geometry": {"n_grains": 60, "box": [4e-4] * 3, "seed": 5}}))


def test_closed_network_with_shrinkage_only_loses_pressure_at_the_volume_balance_rate(voronoi, solver_name):
    net, ch = voronoi.network, voronoi.channels
    box = [4e-4] * 3
    V = float(np.prod(box))
    h = ch.half_width[net.tri_channel]               # the SM widths: far from uniform
    area = np.where(h > 0, net.tri_area(), 0.0)       # bridged channels (h = 0) hold no liquid
    v_star, dt = 1e-8, 0.03
    S = 2 * area.sum() / V
    g_l = (2 * h * area).sum() / V
    rate = -KL * BETA * v_star * S / g_l             # [Pa/s]
    p_old = np.full(net.n_nodes, -2.0e4)
    prob = shrink_problem(net, h, v_star, inv_dt=1 / dt, p_old=p_old)
    prob.held = isolated_nodes(net, prob)
    with make_flow_solver(solver_name, net, box, "direct") as s:
        p = s.solve(prob)
    m = np.bincount(net.triangles.ravel(), weights=np.repeat(2 * h * area / 3, 3), minlength=net.n_nodes)
    dp = np.where(prob.held, 0.0, p - p_old)
    # the liquid volume balance: the liquid's volume change -V_l dp / K_l is the shrinkage demand of the step,
    # i.e. the mean pressure falls at K_l beta v* S / g_l. Exact for the discrete problem up to round-off:
    # the mass term is ~1e-10 of the stiffness, whose row sums are zero only to round-off, so the error
    # grows ~ dt (measured 5e-9 at dt = 1e-3, 1.5e-7 here, 5e-7 at 0.1 s). Tolerance 1e-6 (the issue's).
    assert -(m * dp).sum() / KL == pytest.approx(dt * 2 * BETA * v_star * area.sum(), rel=1e-6, abs=0)
    assert (m * dp).sum() / m.sum() == pytest.approx(rate * dt, rel=1e-6, abs=0)
    # and every node falls at that rate: the pressure equalises in tau = 3 mu l^2 / (K_l h^2) ~ 1e-8 s,
    # leaving node deviations ~ tau / dt (measured 1.1e-5 at dt = 1e-3, ~4e-7 here); tolerance 1e-6
    wet = m > 0
    assert np.abs(dp[wet] - rate * dt).max() <= 1e-6 * abs(rate * dt)


# sha256 (16 hex digits) of the assembled system (A data, indices, indptr, b, held, values) and of FreeFEM's
# pressure and face flows, each float array quantised to 1e-10 of its largest magnitude, computed with the
# code of merge10 (5249fd4), before the shrinkage term existed. (The raw bytes were hashed until session 9:
# a fresh venv on another machine rounds the geometry's last bits differently, and those digests, recorded
# in an older environment, no longer matched merge10's own code; quantised, merge10 and this code agree
# in today's environment, and last-bit rounding no longer decides.)
DIGESTS_BEFORE = {"increment": ("89405919c25aeb56", "242806894054d521"), "steady": ("83f35628586fba4e", "ba54a9cb0f96922a")}


def _quantised(a):
    a = np.asarray(a)
    if a.dtype.kind != "f":
        return np.ascontiguousarray(a)
    s = float(np.max(np.abs(a))) if a.size else 0.0
    return np.round(a * (1e10 / s)).astype(np.int64) if s > 0 else np.zeros(a.shape, np.int64)


def _digest(*arrays):
    import hashlib
    h = hashlib.sha256()
    for a in arrays:
        h.update(_quantised(a).tobytes())
    return h.hexdigest()[:16]


def _participant_problems(overrides=()):
    from workflow.config import load_case
    from workflow.modules import Modules
    case = load_case("smoke", ["flow.solver=scipy", "geometry.n_grains=30", "geometry.box=[3e-4,3e-4,3e-4]",
                               "flow.bc_z_min=flux", "flow.value_z_min=1e-4", "flow.bc_z_max=pressure", *overrides])
    ms = solidify(case)
    modules = Modules(case, ms)
    flow = modules.flow()
    rng = np.random.default_rng(7)
    C = len(ms.channels.half_width)
    w = 2 * ms.channels.half_width * rng.uniform(0.5, 1.5, C)
    wdot = rng.normal(0, 1e-7, C)
    torn = rng.random(C) < 0.1
    p_old = rng.normal(0, 1e4, ms.network.n_nodes)
    probs = {"increment": flow.increment_problem(w, wdot, torn, 0.5, p_old),
             "steady": flow.steady_problem(ms.channels.half_width)}
    return ms, modules, flow, probs


@pytest.mark.freefem
def test_without_shrinkage_the_assembly_and_freefem_are_bit_identical_to_the_code_before_it():
    ms, modules, flow, probs = _participant_problems()
    assert "shrinkage" not in modules.assembled and flow.shrinkage is None
    for name, prob in probs.items():
        assert prob.v_star is None
        A, b, held, value = flow.assemble(prob)
        with make_flow_solver("freefem", ms.network, ms.tess.box, "cg", 1e-12) as s:
            p = s.solve(prob)
            got = (_digest(A.data, A.indices, A.indptr, b, held, value), _digest(p, s.last_face_flows))
        assert got == DIGESTS_BEFORE[name], name
    modules.close()
