"""Permeability scene (paper section 3, eqs. 7-8; Figs. 3-4): steady Darcy flow through the RVE.

Pressure p0 on one face, an imposed superficial velocity q through the opposite one (flow.flux_face),
other faces closed; no compressibility, no solidification, no mechanics. Darcy:
    K = q mu L / (p1 - p0)            [m2],   p1 = width-weighted mean pressure on the flux face
compared with Carman-Kozeny  K S_s^2 = (1 - g_s)^3 / 5  (:func:`carman_kozeny`, also used by Fig. 4).
"""
from __future__ import annotations

import numpy as np

from adapters.flow import channel_fluxes, face_flows
from adapters.flow.base import wet_mask
from adapters.network import FACES

from ..output import box_axes, plot_network, write_network_xdmf


def carman_kozeny(gs):
    """Carman-Kozeny normalised permeability K S_s^2 = (1 - g_s)^3 / 5 [-] (paper eq. 7)."""
    return (1 - np.asarray(gs, float)) ** 3 / 5


def face_mean_pressure(net, prob, p, face: str, nodes=None) -> float:
    """Mean pressure on the box face ``face`` [Pa], weighted by the wet width times the length of its edges
    (``nodes``: only the edges whose two nodes it marks)."""
    sel = net.edges_on(face)
    if nodes is not None:
        sel &= nodes[net.edges[:, 0]] & nodes[net.edges[:, 1]]
    e = net.edges[sel]
    tri = net.edge_owner()[sel]
    w = np.where(wet_mask(prob)[tri], 2 * prob.h[tri], 0.0) * np.linalg.norm(
        net.points[e[:, 1]] - net.points[e[:, 0]], axis=1)
    pe = 0.5 * (p[e[:, 0]] + p[e[:, 1]])
    return float((w * pe).sum() / w.sum())


def darcy_permeability(net, prob, p, flux_face: str, q: float, p0: float, L: float, mu: float):
    """Permeability K = q mu L / (p1 - p0) [m2] of the steady solution ``p`` of ``prob`` (superficial
    velocity q [m/s] in through ``flux_face``, p0 [Pa] held on the opposite face at distance L [m]) and p1."""
    p1 = face_mean_pressure(net, prob, p, flux_face)
    return q * mu * L / (p1 - p0), p1


def run(ctx) -> dict:
    case, ms, out = ctx.case, ctx.ms, ctx.out
    net = ms.network
    flow = ctx.modules.flow()
    prob = flow.steady_problem(ms.channels.half_width)
    p = flow.solver.solve(prob)
    f = case["flow"]
    jq = FACES.index(f["flux_face"])
    jp = next(j for j, t in enumerate(prob.bc_type) if t == "pressure")
    q = f[f"value_{f['flux_face']}"]
    p0 = prob.bc_value[jp]
    K, p1 = darcy_permeability(net, prob, p, f["flux_face"], q, p0, case["geometry"]["box"][jq // 2],
                               case["material"]["mu_l"])
    gs = ms.solid.gs
    Ss = ms.channels.Ss
    flows = face_flows(net, prob, p, case["geometry"]["box"])
    n_ch = len(ms.channels.half_width)
    qch = channel_fluxes(net, prob, p, n_ch)
    total = abs(flows[jq])
    qnorm = qch / total
    np.save(out / "channel_flow_normalised.npy", qnorm)
    write_network_xdmf(out / "pressure.xdmf", net,
                       {"half_width_m": prob.h, "channel_flow_normalised": qnorm[net.tri_channel]},
                       {"pressure_Pa": p})
    if case["output"]["png"]:
        plot_network(out / "pressure.png", net, case["geometry"]["box"], p[net.triangles].mean(axis=1),
                     "pressure [Pa]", f"Liquid pressure, gs = {gs:.2f}, q = {q * 1e6:g} um/s", cmap="coolwarm")
        _plot_plates(out / "flow_plates.png", ms, qnorm, case["geometry"]["box"], gs)
    return {
        "permeability_m2": float(K),
        "KSs2": float(K * Ss ** 2),
        "carman_kozeny": float(carman_kozeny(gs)),
        "KSs2_over_carman_kozeny": float(K * Ss ** 2 / carman_kozeny(gs)),
        "p0_Pa": float(p0),
        "p1_Pa": float(p1),
        "max_pressure_drop_Pa": float(np.max(p) - p0),
        "inflow_m3_per_s": float(-flows[jq]),
        "outflow_m3_per_s": float(flows[jp]),
        "mass_balance_rel": float(abs(flows.sum()) / total),
        "held_nodes": int(prob.held.sum()),
        "flow_solver": case["flow"]["solver"],
    }


def _plot_plates(path, ms, qnorm, box, gs):
    """Fig. 3 style: each channel drawn as a line whose width follows its normalised flow."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    t = ms.tess
    c = t.facet_centroid[ms.channels.facet] * 1e6
    nrm = t.facet_normal[ms.channels.facet]
    # a short segment across each channel, along the in-plane direction most aligned with z
    ez = np.array([0.0, 0.0, 1.0])
    d = ez - nrm * (nrm @ ez)[:, None]
    bad = np.linalg.norm(d, axis=1) < 1e-6
    d[bad] = np.array([1.0, 0, 0])
    d /= np.linalg.norm(d, axis=1)[:, None]
    half = 0.25 * np.sqrt(t.facet_area[ms.channels.facet])[:, None] * 1e6
    seg = np.stack([c - d * half, c + d * half], axis=1)
    w = qnorm / max(qnorm.max(), 1e-300)
    keep = w > 0.02
    fig = plt.figure(figsize=(7, 6.5))
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Line3DCollection(seg[keep], linewidths=0.3 + 4.0 * w[keep],
                                         colors=plt.cm.plasma(w[keep])))
    box_axes(ax, box, f"Channel flow / max (width), gs = {gs:.2f}; {keep.sum()} of {len(w)} channels > 2%")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
