"""Liquid clusters: the interface unknowns of both coupling schemes.

A cluster is a connected set of wet channels (the flow participant's wet rule: every intact channel
with ``flow.closed_channels = "film"``, so that clusters change only by tears; h = w/2 > h_closed and
intact when "dry") linked by triple lines (channels sharing a network edge). The mechanics is given
one pressure per cluster, the area-weighted mean x_j = sum_{c in j} A_c p_c / sum_{c in j} A_c [Pa]
(A_c the facet area); torn channels (and, dry, closed ones) belong to none (label -1) and carry p_a.
"""
from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import connected_components


class Clusters:
    """``adjacency`` (C x C) links channels sharing a triple line, ``area`` (C,) the facet areas [m2],
    ``wet(width, torn)`` the wet rule, ``network`` the channel network, ``p_a`` [Pa]."""

    def __init__(self, adjacency, area: np.ndarray, wet, network, p_a: float):
        self.adjacency = adjacency
        self.area = area
        self.wet = wet
        self.network = network
        self.p_a = p_a
        self.C = len(area)

    def clusters(self, width, torn):
        """Label of the liquid cluster of each channel (-1: torn or closed) and their count."""
        idx = np.nonzero(self.wet(width, torn))[0]
        lab = -np.ones(self.C, dtype=np.int64)
        if len(idx) == 0:
            return lab, 0
        m, sub = connected_components(self.adjacency[idx][:, idx], directed=False)
        lab[idx] = sub
        return lab, m

    def cluster_mean(self, pc, lab, m):
        """Area-weighted mean of the channel pressures ``pc`` over each cluster [Pa]."""
        sel = lab >= 0
        num = np.bincount(lab[sel], weights=(self.area * pc)[sel], minlength=m)
        den = np.bincount(lab[sel], weights=self.area[sel], minlength=m)
        return num / den

    def transfer(self, lab_old, m_old, lab_new, m_new):
        """(m_new, m_old) matrix P mapping a vector on the clusters ``lab_old`` onto the clusters ``lab_new``:
        P[j, i] = area of the channels of new cluster j that were in old cluster i over the area of those of
        its channels that were in any old cluster (a row of zeros for a cluster with none)."""
        sel = (lab_old >= 0) & (lab_new >= 0)
        P = np.zeros((m_new, m_old))
        np.add.at(P, (lab_new[sel], lab_old[sel]), self.area[sel])
        s = P.sum(axis=1, keepdims=True)
        return np.divide(P, s, out=np.zeros_like(P), where=s > 0)

    def extend_labels(self, lab, width, torn):
        """``lab`` (clusters at the start of the round) extended to the channels wet at ``width`` that are
        connected to a labelled channel: each cluster of the wet set at ``width`` takes the label its
        channels already carry (the most frequent, if it joins several); clusters with no labelled
        channel (pockets that opened on their own) stay -1, their pressure is the flow's own."""
        lab_end, m_end = self.clusters(width, torn)
        out = lab.copy()
        for e in range(m_end):
            members = lab_end == e
            known = lab[members & (lab >= 0)]
            if len(known):
                out[members & (lab < 0)] = np.bincount(known).argmax()
        return out

    def deviations(self, pc, width, torn):
        """Each channel's pressure minus its cluster's mean at ``width`` (0 outside every cluster) [Pa]. The
        loops keep those of the last accepted field for the capillary limit: the deviations of an
        unconverged iterate are no guide (the flow answered 5-14 MPa at some)."""
        lab, m = self.clusters(width, torn)
        return np.where(lab >= 0, pc - self.expand(self.cluster_mean(pc, lab, m), lab), 0.0)

    def expand(self, x, lab):
        """Cluster values ``x`` on their channels, p_a outside every cluster."""
        out = np.full(len(lab), self.p_a, dtype=float)
        sel = lab >= 0
        out[sel] = x[lab[sel]]
        return out

    def shift_nodal(self, p_nodal, lab, shift):
        """Add each cluster's pressure shift to the nodes of its triangles (held nodes unchanged)."""
        net = self.network
        tri_lab = lab[net.tri_channel]
        out = p_nodal.copy()
        sel = tri_lab >= 0
        node_shift = np.zeros(net.n_nodes)
        node_shift[net.triangles[sel].ravel()] = np.repeat(shift[tri_lab[sel]], 3)
        return out + node_shift
