"""The flow participant: the flow side of the coupling, built once from the network and the settings.

It turns the channel full widths w_c [m], their rates wdot_c [m/s], the torn set and the increment dt
[s] into the discrete problem of :mod:`adapters.flow.base` and its solution:
    h_t = w_c / 2 on each triangle t of channel c, h_closed = flow.h_closed_fraction x the initial
    mean half-width, and the wet rule of ``flow.closed_channels``:
      film (default): every intact channel is wet; one thinner than h_closed (squeezed by the grains,
        down to contact at w = 0) keeps a liquid film: its conductance is that of h_closed,
        k = 2 h_closed^3 / (3 mu), its volume change A_c wdot_c (the true width's) stays in the balance,
        so the liquid of a closed box is conserved and the wet set changes only by tears;
      dry: wet only if h_t > h_closed and intact; a thinner channel leaves the network and its liquid
        the balance (the rule of the feeding scene, where channels close by solidifying); under load the
        closed set chatters (a closing channel loses its suction and springs open, drawing liquid the
        closing did not give back), a loss per increment that makes the answer depend on the increment;
    s_t = wdot_c,  inv_dt = 1/dt (0 without effects.compressibility: the steady problem),
    v*_t = v*_c and beta (only with the shrinkage component, effects.shrinkage: adapters/flow/shrinkage.py),
    box faces: flow.bc_<face> with flow.value_<face>; nodes no wet triangle anchors held at p_a;
the crack-front condition p <= p_a on the nodes shared by a torn and an intact wet triangle (the
meniscus holds suction, up to the failure criterion, but no over-pressure: liquid pushed above p_a is
expelled into the crack; an active set, held at p_a where violated and solved again, monotone), and
the channel means p_c = (1/A_c) int_c p dA [Pa] (p_a on torn channels) that the failure rule tests.
The partitioned loop solves with its flow solver, the monolithic scheme assembles the same problems
(:meth:`FlowParticipant.assemble`, the scipy assembly), the permeability scene solves the steady one.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..network import FACES
from .base import FlowProblem, is_wet, isolated_nodes, wet_mask


def channel_mean_operator(network, n_channels: int) -> sp.csr_matrix:
    """P (C x n_nodes): P @ p is the area-weighted mean of the P1 pressure over each channel."""
    area = network.tri_area()
    tri = network.triangles
    rows = np.repeat(network.tri_channel, 3)
    cols = tri.ravel()
    vals = np.repeat(area / 3.0, 3)
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n_channels, network.n_nodes))
    a_ch = np.bincount(network.tri_channel, weights=area, minlength=n_channels)
    return sp.diags(1.0 / np.maximum(a_ch, 1e-300)) @ P


class FlowParticipant:
    """``flow`` and ``material`` are the case's [flow] and [material] settings; ``h_mean`` the initial mean
    channel half-width [m]; ``solver`` the flow solver (None: the problems are only assembled);
    ``shrinkage`` the shrinkage component (None: the increment problems have no 2 beta v* term)."""

    def __init__(self, network, n_channels: int, flow, material, h_mean: float, box, compressible: bool = True,
                 solver=None, shrinkage=None):
        self.network = network
        self.C = n_channels
        self.solver = solver
        self.box = np.asarray(box, float)
        self.mu, self.K_l, self.p_a = material.mu_l, material.K_l, material.p_a
        self.h_closed = flow.h_closed_fraction * h_mean
        self.film = flow.closed_channels == "film"
        self.h_wet = self.h_closed * (1 + 1e-9) + 1e-300   # just above h_closed: the least h a wet triangle has
        self.bc_type = tuple(getattr(flow, f"bc_{f}") for f in FACES)
        self.bc_value = tuple(getattr(flow, f"value_{f}") for f in FACES)
        self.compressible = compressible
        self.shrinkage = shrinkage
        self.P = channel_mean_operator(network, n_channels)
        self.area = np.bincount(network.tri_channel, weights=network.tri_area(), minlength=n_channels)  # [m2]
        self._assembly = None

    def wet(self, width: np.ndarray, torn: np.ndarray) -> np.ndarray:
        """Per channel: carries liquid (film: intact; dry: h = w/2 above h_closed and intact)."""
        if self.film:
            return ~np.asarray(torn, bool)
        return is_wet(0.5 * width, self.h_closed, torn)

    def film_floor(self, h: np.ndarray, torn_tri: np.ndarray) -> np.ndarray:
        """Per-triangle h of the flow problem: with the film rule an intact triangle thinner than h_closed is
        raised just above it (the film's conductance and compressibility; its source keeps the true rate)."""
        if not self.film:
            return h
        return np.where(torn_tri, h, np.maximum(h, self.h_wet))

    def problem(self, h, source, p_old, inv_dt: float, torn=None, v_star=None, bc=None) -> FlowProblem:
        """The discrete problem for per-triangle h [m], source [m/s] and (shrinkage) v* [m/s], nodes no wet
        triangle anchors held at p_a; ``bc`` = (types, values) replaces the case's face conditions."""
        net = self.network
        bc_type, bc_value = bc if bc is not None else (self.bc_type, self.bc_value)
        shrink = {} if v_star is None else {"v_star": v_star, "beta": self.shrinkage.beta}
        prob = FlowProblem(h=h, source=source, p_old=p_old, mu=self.mu, K_l=self.K_l, inv_dt=inv_dt,
                           bc_type=bc_type, bc_value=bc_value, torn=torn, h_closed=self.h_closed, **shrink)
        prob.held = isolated_nodes(net, prob)
        prob.held_value = np.full(net.n_nodes, self.p_a)
        return prob

    def increment_problem(self, width, wdot, torn, dt, p_old, wet=None) -> FlowProblem:
        """The flow problem of an iterate: widths, their rates, the torn channels. ``wet`` (per triangle)
        imposes the wet set: h is raised just above h_closed where wet, set to 0 where not."""
        net = self.network
        h = self.film_floor(0.5 * width[net.tri_channel], torn[net.tri_channel])
        if wet is not None:
            h = np.where(wet, np.maximum(h, self.h_wet), 0.0)
        v_star = None if self.shrinkage is None else self.shrinkage.v_star[net.tri_channel]
        return self.problem(h, wdot[net.tri_channel], p_old, (1.0 / dt) if self.compressible else 0.0,
                            torn[net.tri_channel], v_star)

    def steady_problem(self, half_width, bc=None) -> FlowProblem:
        """Steady flow through the channels as they are (no sources, no compressibility, none torn);
        ``bc`` as in :meth:`problem`."""
        h = half_width[self.network.tri_channel]
        return self.problem(h, np.zeros(len(h)), np.zeros(self.network.n_nodes), 0.0, bc=bc)

    def crack_front(self, prob: FlowProblem) -> np.ndarray:
        """Nodes shared by a torn triangle and an intact wet one (the liquid meets the crack's air there)."""
        net = self.network
        front = np.zeros(net.n_nodes, dtype=bool)
        if prob.torn.any():
            in_torn = np.zeros(net.n_nodes, dtype=bool)
            in_torn[net.triangles[prob.torn].ravel()] = True
            in_wet = np.zeros(net.n_nodes, dtype=bool)
            in_wet[net.triangles[wet_mask(prob)].ravel()] = True
            front = in_torn & in_wet
        return front

    def solve_with_crack_front(self, prob: FlowProblem, passes: int = 20) -> np.ndarray:
        """Nodal pressure with p <= p_a on the crack front (active set: front nodes found above p_a are held
        at p_a and the problem solved again)."""
        front = self.crack_front(prob)
        base = prob.held.copy()
        extra = np.zeros(self.network.n_nodes, dtype=bool)
        for _ in range(passes):
            prob.held = base | extra
            p = self.solver.solve(prob)
            over = front & ~extra & (p > self.p_a)
            if not over.any():
                break
            extra |= over
        self._last = (prob, p, extra)
        return p

    def liquid_volume(self, width: np.ndarray, torn: np.ndarray) -> float:
        """The liquid volume of the network, sum A_c w_c over the wet channels [m3] (network areas)."""
        return float((self.area * width)[self.wet(width, torn)].sum())

    def liquid_balance(self, dt: float, width, torn, w_start, torn_start, wet_start, delivered: float = 0.0,
                       to_crack: float = 0.0, last=None, solidified: float = 0.0) -> dict:
        """The liquid volumes [m3] of an increment dt [s] from ``w_start``, ``torn_start`` (``wet_start`` the
        wet channels then) to ``width``, ``torn``: the network's volume at the start and at the end, the
        last solve's (:meth:`balance`; ``last`` as there) compression, face outflow and expelled volume,
        the torn channels' liquid ``delivered`` to the network, given ``to_crack`` directly, and ``lost``
        (what neither took: failure.torn_liquid = "lost") and ``solidified``, the liquid solidification
        turned into solid in the increment (adapters/coupling/solidifying.py; 0 without). With the film rule
            start = volume + compression + faces + crack + lost + solidified,   crack = to_crack + expelled
        to the flow solver's tolerance; with the dry rule the channels that closed take their liquid too."""
        b = self.balance(dt, last)
        new = np.asarray(torn, bool) & ~np.asarray(torn_start, bool) & np.asarray(wet_start, bool)
        torn_volume = float((self.area * np.maximum(w_start, 0.0))[new].sum())
        return {"start": float((self.area * w_start)[np.asarray(wet_start, bool)].sum()),
                "volume": self.liquid_volume(width, torn), "compression": b["compression"], "faces": b["faces"],
                "delivered": float(delivered), "crack": float(to_crack) + b["expelled"],
                "lost": torn_volume - float(delivered) - float(to_crack), "solidified": float(solidified)}

    def balance(self, dt: float, last=None) -> dict:
        """The liquid volumes [m3] of the last increment solve over dt [s] (or of ``last`` = (problem, nodal
        pressure, crack-front nodes held), the monolithic scheme's), from the residual of its
        assembled system r_i = (K p + m (p - p_old) + s)_i (zero at free nodes):
            compression = dt sum_i m_i (p_i - p_old,i)   the liquid the pressure change compressed (+) or let
                                                         expand (-),
            expelled    = -dt sum_{front nodes held} r_i  pushed into the crack at the crack front,
            faces       = -dt sum_{other held nodes} r_i  + the imposed outflow of flux faces (out of the box),
            source      = dt sum_t A_t s_t over the wet triangles (the opening rates less the delivered inflow).
        source + compression + expelled + faces = dt x the residual left at the free nodes (the solver's
        tolerance): the network's liquid balance (tests/unit/test_torn_liquid.py)."""
        from .base import inflow_vector, operator_parts
        prob, p, extra = self._last if last is None else last
        K, m, src = operator_parts(self.network, prob)
        r = K @ p + m * (p - prob.p_old) + src
        qin = sum(load.sum() for load in inflow_vector(self.network, prob, self.box))
        held = prob.held.copy()
        for j, t in enumerate(prob.bc_type):
            if t == "pressure":
                held |= self.network.node_face[:, j]
        return {"compression": dt * float((m * (p - prob.p_old)).sum()),
                "expelled": -dt * float(r[extra].sum()),
                "faces": -dt * float(r[held & ~extra].sum() + qin),
                "source": dt * float(src.sum())}

    def channel_means(self, p: np.ndarray, torn: np.ndarray) -> np.ndarray:
        """Area-weighted mean of the nodal pressure over each channel, p_a on torn channels [Pa]."""
        pc = self.P @ p
        pc[torn] = self.p_a
        return pc

    def solve(self, width, wdot, torn, dt, p_old, inflow=None):
        """Channel-mean and nodal pressures [Pa] of the increment problem with the crack-front condition;
        ``inflow`` per channel [m/s] (the torn channels' delivered liquid, adapters/failure.py TornLiquid)
        is taken off the opening rates."""
        src = wdot if inflow is None else wdot - inflow
        p = self.solve_with_crack_front(self.increment_problem(width, src, torn, dt, p_old))
        return self.channel_means(p, torn), p

    def assemble(self, prob: FlowProblem):
        """The assembled system of ``prob`` (A, b, held, value: the scipy assembly, no solve)."""
        if self._assembly is None:
            from .scipy_solver import ScipyFlow
            self._assembly = ScipyFlow(self.network, self.box)
        return self._assembly.assemble(prob)
