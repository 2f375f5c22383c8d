"""The flow-solver interface and the discrete problem every flow solver must solve.

Per triangle t of the channel network (P0 data): half-width h [m] (wet if h > h_closed), torn flag, opening
rate ``source`` = wdot [m/s] (the full width's rate, v_sn+ - v_sn-) and, only with the shrinkage component
(effects.shrinkage), the solidification speed ``v_star`` = v* [m/s] of each of the channel's two
solid-liquid interfaces with the shrinkage factor ``beta`` = rho_s/rho_l - 1 [-]. Per node (P1): old
pressure p_old [Pa] and a held mask/value (dry or isolated nodes). Per box face: closed | pressure
(value [Pa]) | flux (inflow superficial velocity u [m/s] over the face area).

    int k grad p . grad v + sum_i m_i p_i v_i = - int (wdot + 2 beta v*) v + sum_i m_i p_old,i v_i + int_face q_in v
    k = 2 h^3 / (3 mu),   m_i = sum_{t ni i} (2 h_t / (K_l dt)) A_t / 3   (lumped compressibility)
    q_in = u A_face 2h / int_face 2h ds   (inflow per unit edge length, shared in proportion to width)

The shrinkage load -int 2 beta v* v is assembled only when ``v_star`` is given (None: the problem, its
assembly and its FreeFEM request are those of a code without the term, bit for bit).

Held nodes (pressure faces, marked nodes) are imposed exactly. Every implementation returns the nodal
pressure; :func:`channel_fluxes` and :func:`face_flows` post-process it the same way for all of them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..process import Closable

BC_CODE = {"closed": 0, "pressure": 1, "flux": 2}


@dataclass
class FlowProblem:
    h: np.ndarray                   # (n_tri,) [m]
    source: np.ndarray              # (n_tri,) [m/s]
    p_old: np.ndarray               # (n_nodes,) [Pa]
    mu: float                       # [Pa s]
    K_l: float                      # [Pa]
    inv_dt: float                   # [1/s]; 0 = steady (no compressibility term)
    bc_type: tuple                  # 6 words, faces x_min..z_max
    bc_value: tuple                 # 6 floats
    torn: np.ndarray | None = None  # (n_tri,) bool
    held: np.ndarray | None = None  # (n_nodes,) bool, extra held nodes
    held_value: np.ndarray | None = None
    h_closed: float = 0.0           # [m] a triangle with h <= h_closed carries no liquid
    v_star: np.ndarray | None = None  # (n_tri,) [m/s] solidification speed of each interface; None: no shrinkage term
    beta: float = 0.0               # [-] shrinkage factor rho_s/rho_l - 1 (read only with v_star)

    def __post_init__(self):
        n_tri = len(self.h)
        if self.torn is None:
            self.torn = np.zeros(n_tri, dtype=bool)
        if self.held is None:
            self.held = np.zeros(len(self.p_old), dtype=bool)
        if self.held_value is None:
            self.held_value = np.zeros(len(self.p_old))
        for name in ("h", "source", "p_old", "held_value"):
            arr = np.asarray(getattr(self, name), float)
            if not np.all(np.isfinite(arr)):
                raise FloatingPointError(f"flow problem: non-finite values in {name}")
            setattr(self, name, arr)
        if np.any(self.h < 0):
            raise ValueError("flow problem: negative channel half-width")
        if self.v_star is not None:
            self.v_star = np.asarray(self.v_star, float)
            if self.v_star.shape != self.h.shape or not np.all(np.isfinite(self.v_star)):
                raise FloatingPointError("flow problem: v_star must be finite, one value per triangle")


def factorises(linear_solver: str, bc_type) -> bool:
    """Whether a flow solver factorises a problem with the face conditions ``bc_type``: "direct" always;
    "auto" when no box face imposes a pressure, so that only the compressibility (or held nodes) fixes the
    uniform part of the pressure, which a CG's backward-error stop cannot see (adapters/flow/__init__.py);
    "cg" never."""
    if linear_solver == "auto":
        return "pressure" not in tuple(bc_type)
    return linear_solver == "direct"


class FlowSolver(Closable):
    """Interface: ``solve(problem) -> nodal pressure``; ``close()`` ends any process it started.

    After a solve, ``last_face_flows`` is the net outflow [m3/s] of each of the six faces computed by the
    solver from its own assembly (FreeFEM inside the .edp), defined as in :func:`face_flows`.
    """

    name = "abstract"

    def __init__(self, network, linear_solver: str = "cg", rtol: float = 1e-12):
        self.network = network
        self.linear_solver = linear_solver
        self.rtol = rtol

    def solve(self, problem: FlowProblem) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


def face_areas(box) -> np.ndarray:
    Lx, Ly, Lz = box
    return np.array([Ly * Lz, Ly * Lz, Lx * Lz, Lx * Lz, Lx * Ly, Lx * Ly])


def is_wet(h: np.ndarray, h_closed: float, torn: np.ndarray) -> np.ndarray:
    """The wet rule: a channel (or triangle) of half-width h [m] carries liquid if h > h_closed and it is
    not torn."""
    return (h > h_closed) & ~torn


def wet_mask(problem: FlowProblem) -> np.ndarray:
    """The wet triangles of a problem."""
    return is_wet(problem.h, problem.h_closed, problem.torn)


def wet_components(network, problem: FlowProblem):
    """Per node: whether a wet triangle touches it, and the label of its wet cluster (nodes linked by wet
    triangles; untouched nodes are clusters of their own)."""
    from scipy.sparse.csgraph import connected_components
    n = network.n_nodes
    tri = network.triangles[wet_mask(problem)]
    touched = np.zeros(n, dtype=bool)
    touched[tri.ravel()] = True
    rows = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]])
    cols = np.concatenate([tri[:, 1], tri[:, 2], tri[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return touched, connected_components(g, directed=False)[1]


def isolated_nodes(network, problem: FlowProblem) -> np.ndarray:
    """Nodes no wet triangle touches, and nodes of wet clusters with nothing to fix their pressure.

    A cluster fixes its pressure if it has a pressure face node, a held node or (inv_dt > 0) a
    compressibility term. Nodes returned here are held at p_a by the caller: they carry no flux.
    """
    if problem.inv_dt > 0:
        touched = np.zeros(network.n_nodes, dtype=bool)
        touched[network.triangles[wet_mask(problem)].ravel()] = True
        return ~touched
    touched, lab = wet_components(network, problem)
    fixed = problem.held.copy()
    for j, t in enumerate(problem.bc_type):
        if t == "pressure":
            fixed |= network.node_face[:, j]
    return ~touched | (touched & ~np.isin(lab, lab[fixed & touched]))


def connected_to_face(network, problem: FlowProblem, face: int) -> np.ndarray:
    """Nodes of the wet clusters that touch box face ``face`` (index into FACES): the liquid fed from it."""
    touched, lab = wet_components(network, problem)
    return touched & np.isin(lab, lab[network.node_face[:, face] & touched])


def gradients(network, p: np.ndarray):
    """Tangential gradient of the P1 pressure per triangle [Pa/m] and triangle areas [m2]."""
    x = network.points[network.triangles]          # (T, 3, 3)
    e1, e2 = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]
    nrm = np.cross(e1, e2)
    a2 = np.einsum("ij,ij->i", nrm, nrm)
    pv = p[network.triangles]
    d1, d2 = pv[:, 1] - pv[:, 0], pv[:, 2] - pv[:, 0]
    # grad = (d1 * (e2 x n) ... ) / |n|^2, the gradient lying in the triangle plane
    g = (d1[:, None] * np.cross(e2, nrm) - d2[:, None] * np.cross(e1, nrm)) / a2[:, None]
    return g, 0.5 * np.sqrt(a2)


def channel_fluxes(network, problem: FlowProblem, p: np.ndarray, n_channels: int):
    """Per-channel flow rate [m3/s]: int |q| dA / sqrt(A_channel), q = -(2h^3/3mu) grad p.

    This is the magnitude plotted as 'plates' in Fig. 3; it is normalised by the caller.
    """
    g, area = gradients(network, p)
    k = np.where(wet_mask(problem), 2 * problem.h ** 3 / (3 * problem.mu), 0.0)
    qmag = k * np.linalg.norm(g, axis=1)
    num = np.bincount(network.tri_channel, weights=qmag * area, minlength=n_channels)
    a_ch = np.bincount(network.tri_channel, weights=area, minlength=n_channels)
    return num / np.sqrt(np.maximum(a_ch, 1e-300))


class StiffnessPattern:
    """Geometry of the P1 stiffness, computed once per network: per triangle G_t,ij = d_i . d_j / (4 A_t)
    (d_i the edge opposite vertex i) and the CSR pattern, so that K(k) costs one bincount."""

    def __init__(self, network):
        x = network.points[network.triangles]
        d = np.stack([x[:, 2] - x[:, 1], x[:, 0] - x[:, 2], x[:, 1] - x[:, 0]], axis=1)  # (T,3,3)
        area = 0.5 * np.linalg.norm(np.cross(d[:, 0], d[:, 1]), axis=1)
        self.G = np.einsum("tid,tjd->tij", d, d) / (4 * area)[:, None, None]
        tri = network.triangles
        n = network.n_nodes
        rows = np.repeat(tri, 3, axis=1).ravel()
        cols = np.tile(tri, (1, 3)).ravel()
        uniq, self.inv = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True)
        self.inv = self.inv.reshape(-1)
        r, c = uniq // n, uniq % n
        self.indices = c.astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=n))]).astype(np.int32)
        self.n = n
        self.nnz = len(uniq)

    def matrix(self, k_tri: np.ndarray) -> sp.csr_matrix:
        data = np.bincount(self.inv, weights=(self.G * k_tri[:, None, None]).ravel(), minlength=self.nnz)
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


def stiffness_pattern(network) -> StiffnessPattern:
    """The network's P1 stiffness geometry, built on the first call and kept with the network."""
    return network.derived("stiffness_pattern", StiffnessPattern)


def stiffness(network, k_tri: np.ndarray) -> sp.csr_matrix:
    """P1 stiffness of the surface network: K_ij = sum_t k_t/(4 A_t) d_i . d_j, d_i the edge opposite i."""
    return stiffness_pattern(network).matrix(k_tri)


def operator_parts(network, problem: FlowProblem):
    """The three pieces of the discrete operator: stiffness K, lumped compressibility m_i [per node]
    and the source load s_i = int (wdot + 2 beta v*) v [per node], wet triangles only (the shrinkage
    part only when ``problem.v_star`` is given)."""
    wet = wet_mask(problem)
    K = stiffness(network, np.where(wet, 2 * problem.h ** 3 / (3 * problem.mu), 0.0))
    m = _nodal_integral(network, np.where(wet, 2 * problem.h, 0)) * (problem.inv_dt / problem.K_l)
    src = _nodal_integral(network, np.where(wet, problem.source, 0))
    if problem.v_star is not None:
        src = src + shrinkage_load(network, problem)
    return K, m, src


def _nodal_integral(network, per_tri: np.ndarray) -> np.ndarray:
    """int f v_i dA per node for a P0 field f: f_t A_t / 3 to each vertex of t."""
    third = network.tri_area() / 3
    return np.bincount(network.triangles.ravel(), weights=np.repeat(per_tri * third, 3), minlength=network.n_nodes)


def shrinkage_load(network, problem: FlowProblem) -> np.ndarray:
    """The shrinkage source of eq. 2 as a nodal load int 2 beta v* v [m3/s] (wet triangles only): the
    liquid volume per unit time that solidification at v* on both faces of a channel draws from the
    network (the solid formed, 2 v* per unit area, needs (1 + beta) times its volume of liquid)."""
    return _nodal_integral(network, np.where(wet_mask(problem), 2 * problem.beta * problem.v_star, 0))


def face_flows(network, problem: FlowProblem, p: np.ndarray, box) -> np.ndarray:
    """Net outflow [m3/s] through each of the six faces, from the residual of the assembled system.

    For held nodes on a face the reaction r = K p + M (p - p_old) + b_s is the outflow there; for flux
    faces it is the imposed inflow with a minus sign. Their sum is the total volume change rate.
    """
    K, m, src = operator_parts(network, problem)
    r = K @ p + m * (p - problem.p_old) + src
    out = np.zeros(6)
    qin = inflow_vector(network, problem, box)
    for j, t in enumerate(problem.bc_type):
        on = network.node_face[:, j]
        if t == "pressure":
            out[j] = -r[on].sum()
        elif t == "flux":
            out[j] = -qin[j].sum()
    return out


def inflow_vector(network, problem: FlowProblem, box) -> list:
    """Per flux face j, the nodal load int_face q_in v (zero arrays for other faces)."""
    n = network.n_nodes
    loads = []
    fa = face_areas(box)
    wet = wet_mask(problem)
    # the triangle owning each boundary edge: the one with nodes 1, 2 equal to the edge
    e = network.edges
    length = np.linalg.norm(network.points[e[:, 1]] - network.points[e[:, 0]], axis=1)
    tri_of_edge = network.edge_owner()
    w = np.where(wet[tri_of_edge], 2 * problem.h[tri_of_edge], 0.0)
    for j, t in enumerate(problem.bc_type):
        load = np.zeros(n)
        if t == "flux":
            sel = network.edge_label == j + 1
            wet_len = (w[sel] * length[sel]).sum()
            if wet_len > 0:
                q = problem.bc_value[j] * fa[j] / wet_len
                contrib = q * w[sel] * length[sel] / 2
                np.add.at(load, e[sel, 0], contrib)
                np.add.at(load, e[sel, 1], contrib)
        loads.append(load)
    return loads
