"""Failure module (FM): the capillary criterion of paper eqs. (4)-(6) on channels open to the air.

A channel c that is connected to the atmosphere tears when
    p_c < p_a - (gamma cos Theta) / h_c                              [Pa], h_c = w_c / 2 [m]
Connected: it has an edge on a free box face (``failure.free_faces``), or it shares a triple line
with a torn channel that is connected. Tears cascade: each newly torn channel connects its
neighbours, which are tested with the same pressures until nothing changes. A torn channel stays
torn, carries p_a in the mechanics and drops out of the flow. The cavitation pressure of the widest
connected intact channel, p_c,max = p_a - gamma cos Theta / h_max, is what Fig. 6 plots.

The torn channel's liquid (``failure.torn_liquid``, :class:`TornLiquid`): "delivered" (the paper, section
2.5: "the liquid is sucked into the rest of the liquid network and the channel becomes dry") hands the
volume V_g = sum_{c in g} A_c w_c,start [m3] of each group g of channels torn in an increment (connected by
triple lines; w at the start of the increment, A_c the channel's network area) to the intact wet channels
R_g sharing a triple line with the group, over that increment, as a uniform inflow per unit area
    q_c = sum_{g: c in R_g} V_g / (dt A(R_g))                                          [m/s]
(the flow's source becomes wdot_c - q_c); a group with no intact wet neighbour gives its liquid to the
crack. "lost": the torn channel leaves the flow and its liquid leaves the balance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .network import FACE_INDEX



@dataclass
class ChannelGraph:
    adjacency: sp.csr_matrix     # (C, C) channels sharing a triple line (a network edge)
    on_free_face: np.ndarray     # (C,) bool


def channel_graph(network, n_channels: int, free_faces) -> ChannelGraph:
    tri = network.triangles
    owner = network.tri_channel
    edges = np.concatenate([np.sort(tri[:, [1, 2]], axis=1), np.sort(tri[:, [0, 1]], axis=1),
                            np.sort(tri[:, [0, 2]], axis=1)])
    ch = np.concatenate([owner, owner, owner])
    key = edges[:, 0].astype(np.int64) * network.n_nodes + edges[:, 1]
    order = np.argsort(key, kind="stable")
    key, ch = key[order], ch[order]
    rows, cols = [], []
    start = 0
    for end in np.concatenate([np.nonzero(np.diff(key))[0] + 1, [len(key)]]):
        group = np.unique(ch[start:end])
        if len(group) > 1:
            for a in group:
                for b in group:
                    if a != b:
                        rows.append(a)
                        cols.append(b)
        start = end
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n_channels, n_channels))
    adj.data[:] = 1.0
    free = np.zeros(n_channels, dtype=bool)
    labels = [FACE_INDEX[f] + 1 for f in free_faces]
    sel = np.isin(network.edge_label, labels)
    free[owner[network.edge_owner()[sel]]] = True
    return ChannelGraph(adj, free)


def connected_to_air(graph: ChannelGraph, torn: np.ndarray) -> np.ndarray:
    """Channels with a free-face edge, or sharing a triple line with a torn channel.

    Only connected channels can tear and a torn channel stays torn, so every torn channel is
    connected: its neighbours are too.
    """
    near = graph.adjacency @ torn.astype(float) > 0
    return graph.on_free_face | near


def apply_failure(graph: ChannelGraph, p: np.ndarray, half_width: np.ndarray, torn: np.ndarray,
                  gamma_cos: float, p_a: float, cascade: bool = True) -> np.ndarray:
    """New torn set after the criterion.

    cascade=True: the tears cascade with the pressures held fixed (each new tear connects its neighbours,
    tested with the same field, until nothing changes). cascade=False: one generation only, the channels
    connected to the air now that fail now; the caller solves the coupled problem again with them torn
    and calls again, so that every generation is tested on pressures that know the tears before it
    (``failure.cascade = "resolved"``).
    """
    torn = torn.copy()
    with np.errstate(divide="ignore"):
        threshold = np.where(half_width > 0, p_a - gamma_cos / half_width, -np.inf)
    while True:
        cand = connected_to_air(graph, torn) & ~torn & (p < threshold)
        if not cand.any():
            return torn
        torn |= cand
        if not cascade:
            return torn


def cavitation_pressure_max(graph: ChannelGraph, half_width: np.ndarray, torn: np.ndarray, gamma_cos: float,
                            p_a: float) -> tuple[float, int]:
    """p_c,max = p_a - gamma cos Theta / h_max over intact connected channels, and that channel."""
    cand = connected_to_air(graph, torn) & ~torn & (half_width > 0)
    if not cand.any():
        return float("nan"), -1
    c = int(np.argmax(np.where(cand, half_width, -1.0)))
    return float(p_a - gamma_cos / half_width[c]), c


class TornLiquid:
    """``failure.torn_liquid = "delivered"``: where the liquid of the channels torn in an increment goes
    (module docstring). ``area`` is each channel's network area [m2] (the flow's own integration area, so
    that the delivered inflow integrates to V_g exactly)."""

    def __init__(self, graph: ChannelGraph, area: np.ndarray):
        self.graph = graph
        self.area = np.asarray(area, float)

    def inflow(self, torn_start: np.ndarray, torn: np.ndarray, wet_start: np.ndarray, width_start: np.ndarray,
               dt: float) -> tuple[np.ndarray, float, float]:
        """Per channel the delivered inflow q_c [m/s] of the increment dt [s] in which the channels
        ``torn & ~torn_start`` tore, the volume delivered to the network and the volume given to the crack
        [m3]. Only channels wet at the start (``wet_start``) held liquid; the recipients are the channels
        wet at the start and intact now."""
        q = np.zeros(len(self.area))
        new = np.asarray(torn, bool) & ~np.asarray(torn_start, bool)
        held = new & np.asarray(wet_start, bool)
        if not held.any():
            return q, 0.0, 0.0
        from scipy.sparse.csgraph import connected_components
        idx = np.nonzero(new)[0]
        sub = self.graph.adjacency[idx][:, idx]
        n_g, lab = connected_components(sub, directed=False)
        volume = np.bincount(lab, weights=(self.area * np.maximum(width_start, 0.0) * held)[idx], minlength=n_g)
        recipient = np.asarray(wet_start, bool) & ~np.asarray(torn, bool)
        delivered = crack = 0.0
        for g in range(n_g):
            if volume[g] <= 0:
                continue
            near = np.asarray(self.graph.adjacency[idx[lab == g]].sum(axis=0)).ravel() > 0
            to = near & recipient
            a = float(self.area[to].sum())
            if a > 0:
                q[to] += volume[g] / (dt * a)
                delivered += float(volume[g])
            else:
                crack += float(volume[g])
        return q, delivered, crack


class FailureRule:
    """The failure effect as a component: the criterion on a channel graph with the case's gamma cos Theta
    and p_a; ``cascade_held`` chooses ``failure.cascade = "held_pressure"`` (else one generation per
    call, "resolved"); ``torn_liquid`` the :class:`TornLiquid` component (None: "lost")."""

    def __init__(self, graph: ChannelGraph, gamma_cos: float, p_a: float, cascade_held: bool = False,
                 torn_liquid: TornLiquid | None = None, deferred: bool = False, cluster_pressure: bool = False):
        self.graph = graph
        self.gamma_cos = gamma_cos
        self.p_a = p_a
        self.cascade_held = cascade_held
        self.torn_liquid = torn_liquid
        self.deferred = deferred                  # failure.cascade = "next_increment"
        self.cluster_pressure = cluster_pressure  # failure.criterion_pressure = "cluster"

    def tested(self, pc: np.ndarray, deviation: np.ndarray) -> np.ndarray:
        """The pressure the criterion tests [Pa]: the channel means ``pc``, or with criterion_pressure =
        "cluster" their cluster means (pc less each channel's ``deviation`` from its cluster's mean)."""
        return pc - deviation if self.cluster_pressure else pc

    def limit_deviation(self, deviation: np.ndarray) -> np.ndarray:
        """The deviations the capillary limit adds to the cluster pressures (none with "cluster")."""
        return np.zeros_like(deviation) if self.cluster_pressure else deviation

    def apply(self, p: np.ndarray, half_width: np.ndarray, torn: np.ndarray) -> np.ndarray:
        """The torn set after the criterion on the channel pressures p [Pa] and half-widths [m]."""
        return apply_failure(self.graph, p, half_width, torn, self.gamma_cos, self.p_a, cascade=self.cascade_held)

    def limit_generation(self, x_at: np.ndarray, lab: np.ndarray, limited: np.ndarray, deviation: np.ndarray,
                         half_width: np.ndarray, torn: np.ndarray) -> np.ndarray:
        """The torn set after one generation of limit tears (whatever the cascade setting): the criterion on
        the cluster pressures ``x_at`` [Pa] plus the channels' ``deviation`` from their cluster means, on the
        clusters flagged ``limited`` only (channel labels ``lab``, -1 outside every cluster: none tears)."""
        j = np.maximum(lab, 0)
        p = np.where((lab >= 0) & limited[j], x_at[j] + deviation, np.inf)
        return apply_failure(self.graph, p, half_width, torn, self.gamma_cos, self.p_a, cascade=False)

    def first_tear_pressure(self, half_width: np.ndarray, torn: np.ndarray, lab: np.ndarray, m: int,
                            deviation: np.ndarray) -> np.ndarray:
        """Per liquid cluster j (channel labels ``lab``, -1 outside every cluster): the cluster pressure at
        which the first of its channels open to the air reaches its threshold,
            x_lim,j = max_c (p_a - gamma cos Theta / h_c - d_c)                           [Pa]
        with d_c the channel's deviation from its cluster's mean pressure; -inf where none is open to the air."""
        cand = connected_to_air(self.graph, torn) & ~torn & (lab >= 0) & (half_width > 0)
        out = np.full(m, -np.inf)
        if cand.any():
            np.maximum.at(out, lab[cand], self.p_a - self.gamma_cos / half_width[cand] - deviation[cand])
        return out

    def cavitation_pressure_max(self, half_width: np.ndarray, torn: np.ndarray) -> float:
        """p_c,max [Pa] (:func:`cavitation_pressure_max`)."""
        return cavitation_pressure_max(self.graph, half_width, torn, self.gamma_cos, self.p_a)[0]


def failure_rule(network, n_channels: int, failure, material) -> FailureRule:
    """The rule of the case's [failure] and [material] settings on ``network``."""
    graph = channel_graph(network, n_channels, failure.free_faces)
    torn_liquid = None
    if failure.torn_liquid == "delivered":
        torn_liquid = TornLiquid(graph, np.bincount(network.tri_channel, weights=network.tri_area(),
                                                    minlength=n_channels))
    return FailureRule(graph, material.gamma_cos_theta, material.p_a, failure.cascade == "held_pressure",
                       torn_liquid, failure.cascade == "next_increment", failure.criterion_pressure == "cluster")
