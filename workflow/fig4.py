"""Fig. 4: K S_s^2 against g_s from the flow module with the Carman-Kozeny line (1 - g_s)^3 / 5.

``python -m workflow fig4 [--set key=value ...]`` (``make fig4``) runs cases/fig4.toml: one
tessellation, the SM at each g_s of ``scene.gs_sweep``, one steady permeability solve each, with the
case's flow solver. Writes results/fig4/fig4.png, fig4.csv and summary.json.
"""
from __future__ import annotations

import time

import numpy as np

from .config import load_case
from .output import result_dir, write_json


def main(overrides) -> int:
    from adapters.flow import make_flow_solver
    from .scenes.permeability import carman_kozeny, face_mean_pressure, problem_of
    from .solidification import Microstructure, alloy_of
    from .solidification.channels import channel_widths
    from .solidification.microsegregation import build_table, state_at_solid_fraction
    from .solidification.tessellation import pyramids, random_nuclei, tessellate
    from .solidification import channel_network
    from .config import FACES

    overrides = [o for item in overrides for o in item.split()]
    case = load_case("fig4", overrides)
    out = result_dir(case)
    t0 = time.perf_counter()
    geo, mat, sol = case["geometry"], case["material"], case["solidification"]
    box = np.asarray(geo["box"], float)
    tess = tessellate(random_nuclei(geo["n_grains"], box, geo["seed"]), box)
    pyr = pyramids(tess)
    table = build_table(alloy_of(mat), pyr.height, sol["model"], mat["D_s"], sol["cooling_rate"], sol["n_steps"],
                        sol["n_heights"])
    f = case["flow"]
    jq = FACES.index(f["flux_face"])
    q = f[f"value_{f['flux_face']}"]
    L = box[jq // 2]
    rows = []
    solver = None
    net = None
    try:
        for gs in case["scene"]["gs_sweep"]:
            st = state_at_solid_fraction(table, pyr.height, pyr.volume, float(np.prod(box)), gs, mat["T_eut"])
            ch = channel_widths(tess, pyr, st.pyramid_fs)
            if net is None:
                net = channel_network(tess, ch.facet, f["mesh_size"])
                solver = make_flow_solver(f["solver"], net, box, f["linear_solver"], f["rtol"])
            ms = Microstructure(tess, pyr, st, ch, net, 0.0)
            prob = problem_of(case, ms)
            p = solver.solve(prob)
            p1 = face_mean_pressure(net, prob, p, jq)
            p0 = next(prob.bc_value[j] for j, t in enumerate(prob.bc_type) if t == "pressure")
            K = q * mat["mu_l"] * L / (p1 - p0)
            row = {"gs": float(st.gs), "KSs2": float(K * ch.Ss ** 2), "carman_kozeny": float(carman_kozeny(st.gs)),
                   "permeability_m2": float(K), "max_pressure_drop_Pa": float(p.max() - p0)}
            row["ratio"] = row["KSs2"] / row["carman_kozeny"]
            rows.append(row)
            print(f"gs {row['gs']:.3f}  K Ss^2 {row['KSs2']:.4e}  CK {row['carman_kozeny']:.4e}  ratio {row['ratio']:.3f}",
                  flush=True)
    finally:
        if solver is not None:
            solver.close()
    with open(out / "fig4.csv", "w") as fh:
        fh.write("gs,KSs2,carman_kozeny,ratio,permeability_m2,max_pressure_drop_Pa\n")
        for r in rows:
            fh.write(f"{r['gs']:.4f},{r['KSs2']:.6e},{r['carman_kozeny']:.6e},{r['ratio']:.4f},"
                     f"{r['permeability_m2']:.6e},{r['max_pressure_drop_Pa']:.6e}\n")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    g = np.linspace(0.3, 0.99, 200)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.semilogy(g, carman_kozeny(g), "k-", label="Carman-Kozeny $(1-g_s)^3/5$")
    ax.semilogy([r["gs"] for r in rows], [r["KSs2"] for r in rows], "o", label=f"FFM ({f['solver']}), {geo['n_grains']} grains")
    ax.set_xlabel("solid fraction $g_s$")
    ax.set_ylabel(r"$\mathcal{K} S_s^2$")
    ax.set_title("Normalised permeability (Fig. 4)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=120)
    plt.close(fig)
    write_json(out / "summary.json", {"rows": rows, "flow_solver": f["solver"], "n_grains": geo["n_grains"],
                                      "wall_s": time.perf_counter() - t0})
    print(f"wrote {out / 'fig4.png'} and {out / 'fig4.csv'}")
    return 0
