"""Mesh convergence of the flow: the same problem on the centroid fan and on gmsh refinements.

For a quantity f computed at relative mesh sizes s, s/2, s/4 (``flow.mesh_size``; coarse to fine
f_1, f_2, f_3) the observed order and the Richardson estimate of the converged value are

    p = log2( (f_1 - f_2) / (f_2 - f_3) ),      f_inf = f_3 + (f_3 - f_2) / (2^p - 1)

(undefined, NaN, when the differences change sign: not in the asymptotic range). The fan mesh's error
is then (f_fan - f_inf) / f_inf.

Two studies (``python -m benchmarks mesh``, benchmarks/mesh.py; small versions in tests/):
- ``permeability_study``: the steady Darcy permeability of an RVE (permeability scene) at several g_s on
  each mesh, with each flow solver: K, nodes, build time, solve time;
- ``increment_study``: one coupled increment of a tensile case (the mechanics sees one channel per
  facet, unchanged): mean and minimum pressure [Pa] of the channels in a liquid cluster (intact and wet
  at the increment start: the channels the mechanics and the failure rule read; a channel closed at
  the start keeps the raw flow value in ``IncrementResult.p_channel``, not the converged shift).
"""
from __future__ import annotations

import time

import numpy as np


def richardson(f, ratio: float = 2.0) -> tuple[float, float]:
    """(observed order, extrapolated value) from three values on meshes refined by ``ratio``."""
    f1, f2, f3 = (float(x) for x in f)
    d12, d23 = f1 - f2, f2 - f3
    if d23 == 0.0:
        return float("inf"), f3
    q = d12 / d23
    if not q > 0:
        return float("nan"), float("nan")
    p = float(np.log(q) / np.log(ratio))
    return p, f3 + (f3 - f2) / (ratio ** p - 1.0)


def _network(tess, facets, size):
    from .solidification import channel_network
    t = time.perf_counter()
    net = channel_network(tess, facets, size)
    return net, time.perf_counter() - t


def permeability_study(case, sizes, gs_list, solvers=("scipy",), log=print) -> dict:
    """K of the case's RVE at every g_s in gs_list on each mesh size (0 = the fan) with each solver.

    Returns {"rows": [...], "fits": [...]}: one row per (size, solver, gs) with n_nodes, n_triangles,
    build_s, solve_s, K; one fit per (solver, gs) over the last three sizes (refined by 2) with the
    observed order, K_inf and the fan's relative error (if size 0 is in ``sizes``)."""
    from adapters.flow import make_flow_solver
    from adapters.flow.participant import FlowParticipant
    from adapters.network import FACES
    from .scenes.permeability import face_mean_pressure
    from .solidification import alloy_of
    from .solidification.channels import channel_widths
    from .solidification.microsegregation import build_table, state_at_solid_fraction
    from .solidification.tessellation import pyramids, random_nuclei, tessellate

    geo, mat, sol, f = case["geometry"], case["material"], case["solidification"], case["flow"]
    box = np.asarray(geo["box"], float)
    tess = tessellate(random_nuclei(geo["n_grains"], box, geo["seed"]), box)
    pyr = pyramids(tess)
    table = build_table(alloy_of(mat), pyr.height, sol["model"], mat["D_s"], sol["cooling_rate"], sol["n_steps"],
                        sol["n_heights"])
    states = [state_at_solid_fraction(table, pyr.height, pyr.volume, float(np.prod(box)), gs, mat["T_eut"])
              for gs in gs_list]
    chans = [channel_widths(tess, pyr, st.pyramid_fs) for st in states]
    jq = FACES.index(f["flux_face"])
    q = f[f"value_{f['flux_face']}"]
    L = box[jq // 2]
    rows = []
    for size in sizes:
        net, build_s = _network(tess, chans[0].facet, size)
        for name in solvers:
            t = time.perf_counter()
            solver = make_flow_solver(name, net, box, f["linear_solver"], f["rtol"])
            start_s = time.perf_counter() - t
            try:
                for gs, st, ch in zip(gs_list, states, chans):
                    flow = FlowParticipant(net, len(ch.half_width), case.settings.flow, case.settings.material,
                                           float(ch.half_width.mean()), box, solver=solver)
                    prob = flow.steady_problem(ch.half_width)
                    t = time.perf_counter()
                    p = solver.solve(prob)
                    solve_s = time.perf_counter() - t
                    p1 = face_mean_pressure(net, prob, p, f["flux_face"])
                    p0 = next(prob.bc_value[j] for j, tp in enumerate(prob.bc_type) if tp == "pressure")
                    K = q * mat["mu_l"] * L / (p1 - p0)
                    row = {"mesh_size": size, "solver": name, "gs": float(st.gs), "n_nodes": int(net.n_nodes),
                           "n_triangles": int(len(net.triangles)), "build_s": build_s, "start_s": start_s,
                           "solve_s": solve_s, "permeability_m2": float(K),
                           "KSs2_over_CK": float(K * ch.Ss ** 2 / ((1 - st.gs) ** 3 / 5))}
                    rows.append(row)
                    log(row)
            finally:
                solver.close()
    return {"rows": rows, "fits": _fits(rows, sizes, ("solver", "gs"), ("permeability_m2",))}


def _fits(rows, sizes, group_keys, quantities):
    refined = [s for s in sizes if s > 0][-3:]
    fits = []
    groups = sorted({tuple(r[k] for k in group_keys) for r in rows}, key=str)
    for g in groups:
        sel = [r for r in rows if tuple(r[k] for k in group_keys) == g]
        by = {r["mesh_size"]: r for r in sel}
        if len(refined) < 3 or not all(s in by for s in refined):
            continue
        for qn in quantities:
            order, f_inf = richardson([by[s][qn] for s in refined], refined[0] / refined[1])
            fit = dict(zip(group_keys, g))
            fit.update({"quantity": qn, "sizes": refined, "values": [by[s][qn] for s in refined],
                        "observed_order": order, "richardson": f_inf,
                        "finest_rel_error": (by[refined[-1]][qn] - f_inf) / f_inf})
            if 0 in by:
                fit["fan"] = by[0][qn]
                fit["fan_rel_error"] = (by[0][qn] - f_inf) / f_inf
            fits.append(fit)
    return fits


def increment_study(case, sizes, log=print) -> dict:
    """One coupled increment of a tensile case on each mesh: mean and minimum cluster-channel pressure.

    The microstructure and the mechanics are the same for every mesh (the mechanics sees one channel
    per facet); only ``ms.network`` changes. The case's flow solver does the flow."""
    from adapters.mechanics import increment_time
    from .modules import Modules
    from .solidification import solidify

    ms = solidify(case)
    rows = []
    for size in sizes:
        net, build_s = _network(ms.tess, ms.channels.facet, size)
        ms.network = net
        modules = Modules(case, ms)
        try:
            loop = modules.loop()
            w_start = loop.width.copy()
            t = time.perf_counter()
            res = loop.step(increment_time(case.settings.mechanics))
            step_s = time.perf_counter() - t
        finally:
            modules.close()
        lab, _ = loop.cl.clusters(w_start, res.torn)
        intact = lab >= 0
        row = {"mesh_size": size, "n_nodes": int(net.n_nodes), "n_triangles": int(len(net.triangles)),
               "build_s": build_s, "increment_s": step_s, "iterations": int(res.iterations),
               "n_torn": int(res.torn.sum()), "p_mean_Pa": float(res.p_channel[intact].mean()),
               "p_min_Pa": float(res.p_channel[intact].min()),
               "p_nodal_min_Pa": float(res.p_nodal.min())}
        rows.append(row)
        log(row)
    return {"rows": rows, "fits": _fits([dict(r, group=0) for r in rows], sizes, ("group",),
                                        ("p_mean_Pa", "p_min_Pa"))}
