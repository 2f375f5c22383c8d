"""make bench BENCH=mesh: is the flow mesh-converged? Cost and convergence of the channel-network mesh.

Meshes: the centroid fan (flow.mesh_size = 0) and gmsh at flow.mesh_size = 0.5, 0.25, 0.125 (element
size relative to the mean sqrt(facet area); workflow/solidification/gmsh_mesh.py).
- permeability: the 1000-grain RVE of cases/fig4.toml (1 mm, seed 1) at g_s 0.6, 0.9, 0.98, both flow
  solvers (CG): nodes, triangles, network build time, solver start, solve time, K; per solver and g_s
  the observed order over the three gmsh meshes, the Richardson estimate K_inf and the fan's error.
- increment: one coupled increment of cases/gs094.toml (100 grains) with mechanics.solver = reference,
  flow.solver = scipy and the coupling converged to rel_tol 1e-10 / abs_tol 1e-4 Pa (so that the
  coupling error is far below the mesh error): mean and minimum pressure of the cluster channels.
Writes results/bench/mesh.json and a section of results/bench/README.md.
"""
from __future__ import annotations

SIZES = (0.0, 0.5, 0.25, 0.125)
GS = (0.6, 0.9, 0.98)


def bench_mesh(sizes=SIZES, gs=GS, solvers=("scipy", "freefem")) -> dict:
    import json
    from workflow.config import load_case
    from workflow.convergence import increment_study, permeability_study

    def log(row):
        print(json.dumps(row), flush=True)

    perm = permeability_study(load_case("fig4"), sizes, gs, solvers, log=log)
    case = load_case("gs094", ["mechanics.solver=reference", "flow.solver=scipy", "coupling.rel_tol=1e-10",
                               "coupling.abs_tol=1e-4"])
    inc = increment_study(case, sizes, log=log)
    fits = []
    for f in perm["fits"] + inc["fits"]:
        row = {"study": "permeability" if "solver" in f else "increment", "solver": f.get("solver", "scipy"),
               "gs": f.get("gs", case["solidification"]["target_gs"]), "quantity": f["quantity"],
               "fan": f.get("fan"), "h=0.5": f["values"][0], "h=0.25": f["values"][1], "h=0.125": f["values"][2],
               "observed_order": f["observed_order"], "richardson": f["richardson"],
               "fan_rel_error": f.get("fan_rel_error"), "finest_rel_error": f["finest_rel_error"]}
        fits.append(row)
        log(row)
    return {"permeability (1000 grains, fig4 RVE)": perm["rows"],
            "coupled increment (gs094, 100 grains, reference + scipy)": inc["rows"],
            "convergence (observed order over h = 0.5, 0.25, 0.125; Richardson estimate; errors relative to it)": fits}
