"""Feeding scene (`make case CASE=feeding`): the RVE cools with its grains fixed and its shrinkage is fed
from one face.

From the microstructure at solidification.target_gs the temperature falls at solidification.cooling_rate
(workflow/solidification/cooling.py) until g_s = feeding.end_gs, in feeding.increments equal time
increments dt. Each increment: the channel widths at its end, v* per channel over it, and one flow solve of
eq. 2 with the shrinkage source and the compressibility term (no opening: the grains are fixed),

    div( (2 h^3 / 3 mu) grad p ) = 2 beta v* + (2 h / K_l) dp/dt,

p = p0 on the fed face (the one face with flow.bc_* = "pressure"), every other face closed. Measured: the
pressure drop of the liquid fed from that face, at the opposite (closed) face (dp_far: p0 minus the
width-weighted mean there) and its largest (dp_max), and the liquid in pockets cut off from the fed face.

Darcy estimate: the same network's permeability K along the feeding axis is measured each increment by
the permeability scene's problem (steady, p0 on the fed face, a flux through the opposite face,
:func:`~workflow.scenes.permeability.darcy_permeability`); a uniform sink q_v = sum 2 beta v* A / V [1/s]
fed through a column of length L from x = 0 with no flow at x = L gives

    p0 - p(x) = (mu q_v / K) (L x - x^2 / 2),    dp_far,Darcy = mu q_v L^2 / (2 K).

Writes history.h5 (per increment), feeding.png (the drops against g_s), pressure.xdmf (the last field).
"""
from __future__ import annotations

import numpy as np

from adapters.flow.base import connected_to_face, face_areas, face_flows, wet_mask
from adapters.network import FACES

from ..guards import RunFailed
from ..output import write_network_xdmf
from ..solidification.cooling import Cooling
from ..solidification.microsegregation import state_at_solid_fraction
from .permeability import darcy_permeability, face_mean_pressure
from .recorder import History

UNITS = ("gs [-], time_s [s], temperature_K [K], pressures and drops [Pa], permeability_m2 [m2], q_v_per_s [1/s], "
         "fractions [-], mean_h_m [m]")


def run(ctx) -> dict:
    case, ms, out, log = ctx.case, ctx.ms, ctx.out, ctx.log
    s = case.settings
    net, box = ms.network, np.asarray(s.geometry.box, float)
    flow = ctx.modules.flow_increments()
    try:
        cooling = Cooling(ms, s.solidification.cooling_rate)
    except ValueError as exc:
        raise RunFailed(f"solidification.target_gs = {s.solidification.target_gs:g}: {exc}") from None
    end = state_at_solid_fraction(ms.table, ms.pyr.height, ms.pyr.volume, float(np.prod(box)), s.feeding.end_gs,
                                  s.material.T_eut)
    if end.eutectic:
        raise RunFailed(f"feeding.end_gs = {s.feeding.end_gs:g}: above the primary solid fraction this microstructure "
                        f"reaches at T_eut; the eutectic plateau has no cooling rate to follow")
    n = s.feeding.increments
    dt = (cooling.state.temperature_K - end.temperature_K) / (s.solidification.cooling_rate * n)
    jf = flow.bc_type.index("pressure")
    jo = jf ^ 1                                    # the opposite face: x_min <-> x_max, ...
    p0, L, V = flow.bc_value[jf], float(box[jf // 2]), float(np.prod(box))
    perm_types = tuple("pressure" if j == jf else "flux" if j == jo else "closed" for j in range(6))
    C = len(ms.channels.half_width)
    area_c = np.bincount(net.tri_channel, weights=net.tri_area(), minlength=C)
    no_torn, no_opening = np.zeros(C, dtype=bool), np.zeros(C)
    p = np.full(net.n_nodes, p0)                   # the liquid at rest at the fed pressure
    hist = History()
    log.say(f"feeding: g_s {cooling.state.gs:.4f} -> {s.feeding.end_gs:.4f}, T {cooling.state.temperature_K:.2f} -> "
            f"{end.temperature_K:.2f} K in {n} increments of {dt:.4g} s, fed through {FACES[jf]}")
    for i in range(n):
        st = cooling.advance(dt)
        flow.shrinkage.set_rate(st.v_star)
        prob = flow.increment_problem(2 * st.half_width, no_opening, no_torn, dt, p)
        p = flow.solver.solve(prob)
        wet_c = flow.wet(2 * st.half_width, no_torn)
        demand = flow.shrinkage.demand(area_c, wet_c)                   # [m3/s]
        q_v = demand / V
        # the permeability along the feeding axis: the same network and solver, the steady problem
        # (any superficial velocity q gives the same K: the one that feeds the demand)
        q = demand / face_areas(box)[jf]
        sprob = flow.steady_problem(st.half_width, bc=(perm_types, tuple(p0 if j == jf else q if j == jo else 0.0
                                                                         for j in range(6))))
        K, _ = darcy_permeability(net, sprob, flow.solver.solve(sprob), FACES[jo], q, p0, L, s.material.mu_l)
        dp_darcy = s.material.mu_l * q_v * L ** 2 / (2 * K)
        K_pp = _two_pressure_permeability(flow, st.half_width, jf, jo, L, box, s.material.mu_l, dp_darcy)
        fed = connected_to_face(net, prob, jf)
        wet = wet_mask(prob)
        liquid = np.where(wet, 2 * prob.h * net.tri_area(), 0.0)          # per triangle [m3]
        fed_tri = wet & fed[net.triangles[:, 0]]
        pocket = np.zeros(net.n_nodes, dtype=bool)
        pocket[net.triangles[wet & ~fed_tri].ravel()] = True
        row = dict(gs=st.gs, time_s=st.time_s, temperature_K=st.temperature_K,
                   dp_far_Pa=p0 - face_mean_pressure(net, prob, p, FACES[jo], fed), dp_max_Pa=p0 - p[fed].min(),
                   dp_darcy_Pa=dp_darcy, permeability_m2=K,
                   dp_darcy_two_pressure_Pa=s.material.mu_l * q_v * L ** 2 / (2 * K_pp),
                   permeability_two_pressure_m2=K_pp, q_v_per_s=q_v,
                   inflow_over_demand=-face_flows(net, prob, p, box)[jf] / demand,
                   fed_liquid_fraction=liquid[fed_tri].sum() / liquid.sum(),
                   pocket_min_pressure_Pa=float(p[pocket].min()) if pocket.any() else p0,
                   wet_channel_fraction=wet_c.mean(), mean_h_m=float(st.half_width[wet_c].mean()))
        hist.add(**row)
        ctx.progress(increments=i + 1)
        log.say(f"  g_s {st.gs:.4f}: dp_far {row['dp_far_Pa']:.4g} Pa, Darcy {dp_darcy:.4g} Pa "
                f"(ratio {row['dp_far_Pa'] / dp_darcy:.3f}), K {K:.4g} m2, fed liquid {row['fed_liquid_fraction']:.4f}")
    hist.write(out / "history.h5", units=UNITS)
    write_network_xdmf(out / "pressure.xdmf", net, {"half_width_m": prob.h}, {"pressure_Pa": p})
    if s.output.png:
        _plot(out / "feeding.png", hist, case.name)
    return _summary(hist, dt, FACES[jf], ms.solid.gs)


def _two_pressure_permeability(flow, half_width, jf, jo, L, box, mu, dP) -> float:
    """K [m2] with the pressure held on both faces (p0 and p0 + dP; any dP > 0 gives the same K):
    K = Q mu L / (A dP), Q the outflow of the fed face. Unlike the imposed-flux face of eq. 8 it lets
    the inflow choose its channels."""
    p0 = flow.bc_value[jf]
    types = tuple("pressure" if j in (jf, jo) else "closed" for j in range(6))
    values = tuple(p0 if j == jf else p0 + dP if j == jo else 0.0 for j in range(6))
    prob = flow.steady_problem(half_width, bc=(types, values))
    Q = face_flows(flow.network, prob, flow.solver.solve(prob), box)[jf]
    return Q * mu * L / (face_areas(box)[jf] * dP)


def _column(hist, key):
    return np.array([r[key] for r in hist.rows])


def _summary(hist, dt, face, gs_start) -> dict:
    ratio = _column(hist, "dp_far_Pa") / _column(hist, "dp_darcy_Pa")
    ratio_pp = _column(hist, "dp_far_Pa") / _column(hist, "dp_darcy_two_pressure_Pa")
    last = hist.rows[-1]
    return {
        "fed_face": face, "increments": len(hist.rows), "dt_s": float(dt),
        "gs_start": float(gs_start), "gs_end": float(last["gs"]),
        "temperature_end_K": float(last["temperature_K"]),
        "dp_far_end_Pa": float(last["dp_far_Pa"]), "dp_max_end_Pa": float(last["dp_max_Pa"]),
        "dp_darcy_end_Pa": float(last["dp_darcy_Pa"]), "permeability_end_m2": float(last["permeability_m2"]),
        "dp_far_over_darcy_first": float(ratio[0]), "dp_far_over_darcy_end": float(ratio[-1]),
        "dp_far_over_darcy_min": float(ratio.min()), "dp_far_over_darcy_max": float(ratio.max()),
        "permeability_two_pressure_end_m2": float(last["permeability_two_pressure_m2"]),
        "dp_far_over_darcy_two_pressure_min": float(ratio_pp.min()),
        "dp_far_over_darcy_two_pressure_max": float(ratio_pp.max()),
        "inflow_over_demand_end": float(last["inflow_over_demand"]),
        "fed_liquid_fraction_min": float(_column(hist, "fed_liquid_fraction").min()),
    }


def _plot(path, hist, name) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    gs = _column(hist, "gs")
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.semilogy(gs, _column(hist, "dp_far_Pa"), "o-", label="network: at the closed far face (mean)")
    ax.semilogy(gs, _column(hist, "dp_max_Pa"), "s--", label="network: largest in the fed liquid")
    ax.semilogy(gs, _column(hist, "dp_darcy_Pa"), "k-", label=r"Darcy $\mu q_v L^2 / 2K$, K of eq. 8 (flux face)")
    ax.semilogy(gs, _column(hist, "dp_darcy_two_pressure_Pa"), "k:", label="Darcy, K with pressure on both faces")
    ax.set_ylabel("pressure drop [Pa]")
    ax.set_title(f"{name}: shrinkage feeding of the cooling RVE")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    bx.plot(gs, _column(hist, "dp_far_Pa") / _column(hist, "dp_darcy_Pa"), "o-", label="K of eq. 8")
    bx.plot(gs, _column(hist, "dp_far_Pa") / _column(hist, "dp_darcy_two_pressure_Pa"), "s:", label="K, two pressures")
    bx.legend(fontsize=8)
    bx.axhline(1.0, color="k", lw=0.8)
    bx.set_xlabel(r"$g_s$")
    bx.set_ylabel("network / Darcy")
    bx.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
