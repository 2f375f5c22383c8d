"""Flow module verification: exact lubrication solutions, both solvers (FreeFEM for real)."""
import numpy as np
import pytest

from adapters.flow import FlowProblem, face_flows, isolated_nodes, make_flow_solver
from adapters.flow.base import stiffness
from workflow.config import build_case
from workflow.solidification import solidify

from ..networks import merge, network, plate, strip

MU, KL = 1.3e-3, 4.5e10
SOLVERS = [pytest.param("scipy", id="scipy"), pytest.param("freefem", id="freefem", marks=pytest.mark.freefem)]
CLOSED = ("closed",) * 6


def problem(net, h, bc_type=CLOSED, bc_value=(0.0,) * 6, source=0.0, inv_dt=0.0, p_old=None, **kw):
    n_tri = len(net.triangles)
    return FlowProblem(h=np.broadcast_to(h, (n_tri,)).astype(float), source=np.broadcast_to(source, (n_tri,)).astype(float),
                       p_old=np.zeros(net.n_nodes) if p_old is None else p_old, mu=MU, K_l=KL, inv_dt=inv_dt,
                       bc_type=bc_type, bc_value=bc_value, **kw)


@pytest.fixture(params=SOLVERS)
def solver_name(request):
    return request.param


def solve(name, net, prob, box, linear="direct"):
    return solve_with_flows(name, net, prob, box, linear)[0]


def solve_with_flows(name, net, prob, box, linear="direct"):
    """Pressure and the face outflows the solver computes itself (FreeFEM: inside the .edp)."""
    with make_flow_solver(name, net, box, linear, 1e-13) as s:
        p = s.solve(prob)
        return p, s.last_face_flows


@pytest.mark.parametrize("linear", ["direct", "cg"])
def test_poiseuille_single_channel(solver_name, linear):
    # Q = (2 h^3 / 3 mu) W dp / L, exact for P1 (the pressure is linear): tolerance 1e-9 (CG 1e-13)
    L, W, H, h = 1e-4, 5e-5, 4e-5, 2e-6
    net = strip(L, W, H=H)
    bct = ("pressure", "pressure", "closed", "closed", "closed", "closed")
    prob = problem(net, h, bct, (1000.0, 0.0, 0, 0, 0, 0))
    p, own = solve_with_flows(solver_name, net, prob, [L, W, H], linear)
    Q = 2 * h ** 3 / (3 * MU) * W * 1000.0 / L
    # the solver's own flux (FreeFEM's conductance, not Python's) and Python's post-processing
    for flows in (own, face_flows(net, prob, p, [L, W, H])):
        assert flows[1] == pytest.approx(Q, rel=1e-9, abs=0)
        assert flows[0] == pytest.approx(-Q, rel=1e-9, abs=0)
        assert flows[2:] == pytest.approx(np.zeros(4), abs=1e-12 * Q)
    assert p == pytest.approx(1000.0 * (1 - net.points[:, 0] / L), abs=1e-9 * 1000)


def test_imposed_flux_gives_the_poiseuille_pressure_drop(solver_name):
    # superficial velocity u over the face W x H enters the channel: Q = u W H, dp = Q L / (k W)
    L, W, H, h, u = 1e-4, 5e-5, 4e-5, 2e-6, 1e-4
    net = strip(L, W, H=H)
    bct = ("flux", "pressure", "closed", "closed", "closed", "closed")
    prob = problem(net, h, bct, (u, 0.0, 0, 0, 0, 0))
    p, own = solve_with_flows(solver_name, net, prob, [L, W, H])
    k = 2 * h ** 3 / (3 * MU)
    dp = u * W * H * L / (k * W)
    assert p.max() == pytest.approx(dp, rel=1e-9)
    assert face_flows(net, prob, p, [L, W, H]).sum() == pytest.approx(0.0, abs=1e-9 * u * W * H)
    # the solver's own face flows: u W H in through x = 0, out through x = L
    assert own[0] == pytest.approx(-u * W * H, rel=1e-12, abs=0)
    assert own[1] == pytest.approx(u * W * H, rel=1e-9, abs=0)


def test_squeeze_film(solver_name):
    # plates closing at wdot < 0, p = 0 at x = 0, L, closed sides: k p'' = wdot, p = -wdot x (L - x) / (2k).
    # Nodal values of P1 on this structured strip are exact (1e-9); the force int p dA is the trapezoid
    # rule of a parabola, relative error 1/nx^2.
    L, W, H, h, wdot, nx = 1e-4, 5e-5, 4e-5, 2e-6, -1e-6, 40
    net = strip(L, W, nx=nx, ny=3, H=H)
    bct = ("pressure", "pressure", "closed", "closed", "closed", "closed")
    prob = problem(net, h, bct, source=wdot)
    p, own = solve_with_flows(solver_name, net, prob, [L, W, H])
    k = 2 * h ** 3 / (3 * MU)
    x = net.points[:, 0]
    exact = -wdot * x * (L - x) / (2 * k)
    # the squeezed volume leaves through the two open ends, half each: -wdot L W / 2 per end (1e-9)
    assert own[:2] == pytest.approx([-wdot * L * W / 2] * 2, rel=1e-9, abs=0)
    assert p == pytest.approx(exact, abs=1e-9 * exact.max())
    area = net.tri_area()
    force = (p[net.triangles].mean(axis=1) * area).sum()
    assert force == pytest.approx(-wdot * L ** 3 * W / (12 * k), rel=1.0 / nx ** 2 + 1e-9)


def test_patch_test_planar_and_cross(solver_name):
    # a linear pressure held on the boundary is reproduced exactly inside (1e-10 relative) on a plane,
    # and on four plates meeting on a line (4-fold non-manifold edge) with the gradient along the line.
    L = 1e-4
    rng = np.random.default_rng(1)
    g = np.array([3e6, -2e6, 0.0])
    pl = plate(np.array([0, 0, 0.5 * L]), np.array([L, 0, 0]), np.array([0, L, 0]), 8, 8)
    net = network(*merge([pl]), [L, L, L])
    # perturb interior nodes to make the triangulation irregular
    inner = ~net.node_face.any(axis=1)
    net.points[inner, :2] += rng.uniform(-0.3, 0.3, (inner.sum(), 2)) * L / 8
    exact = net.points @ g
    prob = problem(net, 1e-6, held=~inner, held_value=exact)
    p = solve(solver_name, net, prob, [L, L, L])
    assert p == pytest.approx(exact, abs=1e-10 * np.abs(exact).max())

    c = 0.5 * L
    o = np.array([0, c, c])
    ex = np.array([L, 0, 0])
    arms = [plate(o, ex, d * c, 6, 5) for d in (np.array([0, 1, 0]), np.array([0, -1, 0]),
                                                  np.array([0, 0, 1]), np.array([0, 0, -1]))]
    net = network(*merge(arms), [L, L, L])
    gl = np.array([5e6, 0, 0])
    exact = net.points @ gl
    held = net.node_face[:, :2].any(axis=1) | net.node_face[:, 2:].any(axis=1)
    h = np.array([1e-6, 2e-6, 0.5e-6, 3e-6])[net.tri_channel]
    prob = problem(net, h, held=held, held_value=exact)
    p = solve(solver_name, net, prob, [L, L, L])
    assert p == pytest.approx(exact, abs=1e-10 * np.abs(exact).max())


def test_triple_line_conserves_mass(solver_name):
    # three plates at 120 degrees meeting on a line; far ends held at p_i. The junction pressure is
    # p_j = sum(k_i p_i / L_i) / sum(k_i / L_i); flux Q_i = k_i W (p_i - p_j) / L_i; sum Q_i = 0 (1e-9).
    W, Ls, hs, ps = 5e-5, [4e-5, 6e-5, 5e-5], [1e-6, 2e-6, 1.5e-6], [1000.0, 0.0, 300.0]
    c = np.array([0, 1e-4, 1e-4])
    plates = []
    for i, (Li, a) in enumerate(zip(Ls, (0.0, 2 * np.pi / 3, 4 * np.pi / 3))):
        d = np.array([0, np.cos(a), np.sin(a)])
        plates.append(plate(c, np.array([W, 0, 0]), d * Li, 3, 12))
    pts, tris, owner = merge(plates)
    net = network(pts, tris, owner, [1.0, 1.0, 1.0])
    ends = []
    for i, (Li, a) in enumerate(zip(Ls, (0.0, 2 * np.pi / 3, 4 * np.pi / 3))):
        d = np.array([0, np.cos(a), np.sin(a)])
        ends.append(np.abs((pts - c) @ d - Li) < 1e-12)
    held = np.any(ends, axis=0)
    value = np.zeros(len(pts))
    for e, pi in zip(ends, ps):
        value[e] = pi
    h = np.asarray(hs)[owner]
    prob = problem(net, h, held=held, held_value=value)
    p = solve(solver_name, net, prob, [1, 1, 1])
    k = 2 * np.asarray(hs) ** 3 / (3 * MU)
    pj = (k * np.asarray(ps) / Ls).sum() / (k / Ls).sum()
    on_line = np.abs(pts[:, 1:] - c[1:]).sum(axis=1) < 1e-12
    assert p[on_line] == pytest.approx(pj, rel=1e-9)
    K = stiffness(net, 2 * h ** 3 / (3 * MU))
    r = K @ p                                   # reaction = inflow into the network at held nodes
    Q = np.array([r[e].sum() for e in ends])
    exact = k * W * (np.asarray(ps) - pj) / Ls
    assert Q == pytest.approx(exact, rel=1e-9, abs=0)
    assert abs(Q.sum()) < 1e-9 * np.abs(Q).max()


@pytest.fixture(scope="module")
def voronoi():
    case = build_case({"geometry": {"n_grains": 60, "box": [4e-4] * 3, "seed": 5}})
    return solidify(case)


@pytest.mark.freefem
@pytest.mark.parametrize("linear", ["direct", "cg"])
def test_freefem_agrees_with_scipy_on_a_random_network(voronoi, linear):
    # random h (some channels closed), sources, compressibility, old pressure, torn channels,
    # pressure and flux faces: the two independent assemblies agree to 1e-8 relative.
    net = voronoi.network
    rng = np.random.default_rng(3)
    n_tri = len(net.triangles)
    ch = len(voronoi.channels.half_width)
    h = (rng.uniform(0.2e-6, 3e-6, ch) * (rng.random(ch) > 0.05))[net.tri_channel]
    torn = (rng.random(ch) < 0.05)[net.tri_channel]
    prob = FlowProblem(h=h, source=rng.normal(0, 1e-6, n_tri), p_old=rng.normal(0, 1e4, net.n_nodes), mu=MU, K_l=KL,
                       inv_dt=50.0, bc_type=("closed", "flux", "closed", "pressure", "closed", "closed"),
                       bc_value=(0, 1e-4, 0, -2e3, 0, 0), torn=torn)
    prob.held = isolated_nodes(net, prob)
    box = [4e-4] * 3
    ref = solve("scipy", net, prob, box, "direct")
    p, own = solve_with_flows("freefem", net, prob, box, linear)
    assert np.abs(p - ref).max() <= 1e-8 * np.abs(ref).max()
    # FreeFEM's own face flows against Python's assembly (sources, compressibility, both face types)
    flows = face_flows(net, prob, ref, box)
    assert np.abs(own - flows).max() <= 1e-7 * np.abs(flows).max()


def test_compressibility_closed_network_opened_uniformly(voronoi, solver_name):
    # closed network, uniform h, every channel opening at wdot: each implicit-Euler step gives
    # dp = -K_l wdot dt / (2h) at every node, i.e. dp/dt = -K_l (dV/dt) / V. Tolerance 1e-8: the
    # mass term is ~1e-9 of the stiffness here, so round-off in the solve is amplified ~1e7.
    net = voronoi.network
    h, wdot, dt = 1e-6, 1e-7, 1e-3
    p = np.zeros(net.n_nodes)
    box = [4e-4] * 3
    with make_flow_solver(solver_name, net, box, "direct") as s:
        for _ in range(3):
            p_new = s.solve(problem(net, h, source=wdot, inv_dt=1 / dt, p_old=p))
            dp = -KL * wdot * dt / (2 * h)
            assert p_new - p == pytest.approx(np.full(net.n_nodes, dp), rel=1e-8)
            p = p_new
    # non-uniform h: the global volume balance sum_i m_i dp_i = -dt K_l sum(wdot A) holds exactly
    rng = np.random.default_rng(0)
    hv = rng.uniform(0.5e-6, 2e-6, len(net.triangles))
    prob = problem(net, hv, source=wdot, inv_dt=1 / dt)
    p = solve(solver_name, net, prob, box)
    area = net.tri_area()
    m = np.bincount(net.triangles.ravel(), weights=np.repeat(2 * hv * area / 3, 3), minlength=net.n_nodes)
    assert (m * p).sum() == pytest.approx(-dt * KL * wdot * area.sum(), rel=1e-8, abs=0)   # measured 2.2e-9 (round-off, as above)


def test_channel_flow_of_a_single_strip_is_its_poiseuille_flux():
    # channel flow = int |q| dA / sqrt(A): for a uniform strip |q| = Q / W, so it is Q L / sqrt(L W)
    from adapters.flow import channel_fluxes
    L, W, H, h = 1e-4, 5e-5, 4e-5, 2e-6
    net = strip(L, W, H=H)
    prob = problem(net, h, ("pressure", "pressure", "closed", "closed", "closed", "closed"), (1000.0, 0.0, 0, 0, 0, 0))
    p = solve("scipy", net, prob, [L, W, H])
    Q = 2 * h ** 3 / (3 * MU) * W * 1000.0 / L
    assert channel_fluxes(net, prob, p, 1)[0] == pytest.approx(Q * L / np.sqrt(L * W), rel=1e-9, abs=0)
