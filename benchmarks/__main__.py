"""make bench [BENCH="flow mechanics coupling"]: timings into results/bench/ (JSON + a Markdown table).

flow:      per solve at N = 1000 and 8000 grains (the paper's 100 um grains), wall time of assembly + solve
           + exchange: FreeFEM and scipy, CG and direct; FreeFEM's exchange overhead alone is the wall time
           of an echo request (the same arrays both ways, no assembly, no solve).
mechanics: ms per DEM step and s per 1e-4 strain at N = 100, 500, 1000 (lumped model), cost exponent.
coupling:  wall time and iterations of the gs094 scene to a strain of 0.005 with each accelerator.
scaling:   the coupled tensile test (gs094, YADE + FreeFEM) at N = 100, 400, 1000 grains to a strain of 0.005:
           wall per increment, coupling iterations, DEM steps per advance, the shares of the wall time spent
           waiting on YADE, on FreeFEM and in the coordinator, and the cost exponent in N.
fracture:  the same test at 1000 grains to bulk fracture (not in the default list: 95 min measured in session 10
           beside 1-2 other simulations; the row splits the time at the first tear).
smoothness: how smooth the coupled map H(x) = flow(mechanics(x)) is where the coupling looks for its root
           (gs094, 100 grains, after 10 increments, one liquid cluster): H at the root found by secant steps
           and at x* (1 +- d) for d = 1e-6 ... 1e-2; the slope dH/dx over each d, the width change, and how
           many grains moved by more than 1e-11 m, and H at x* evaluated twice (repeat_dH_Pa: 0 when the
           restore is exact). A smooth map has one slope at every d.
accuracy:  what accuracy costs: the same run with finer DEM steps, tighter coupling tolerances, finer flow meshes.
mesh:      the flow mesh (benchmarks/mesh.py): nodes, build and solve time per refinement, convergence of
           the permeability and of one coupled increment, Richardson estimates and the fan mesh's error.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

OUT = Path("results") / "bench"


def _case(n, extra=()):
    from workflow.config import build_case
    L = 1e-4 * n ** (1 / 3)
    return build_case({"geometry": {"n_grains": n, "box": [L, L, L], "seed": 1},
                       "solidification": {"target_gs": 0.9}}, list(extra))


def bench_flow(sizes=(1000, 8000), repeats=3):
    from adapters.flow import make_flow_solver
    from adapters.flow.participant import FlowParticipant
    from workflow.solidification import solidify
    rows = []
    for n in sizes:
        case = _case(n, ["scene.kind=\"permeability\"", "effects.flow=true", "flow.bc_z_min=\"flux\"",
                         "flow.value_z_min=1e-4", "flow.bc_z_max=\"pressure\""])
        ms = solidify(case)
        cfg = case.settings
        h = ms.channels.half_width
        prob = FlowParticipant(ms.network, len(h), cfg.flow, cfg.material, float(h.mean()),
                               cfg.geometry.box).steady_problem(h)
        ref = None
        for solver in ("freefem", "scipy"):
            for linear in ("cg", "direct"):
                if n >= 8000 and solver == "scipy" and linear == "direct":
                    continue            # SuperLU fill-in: minutes and GBs, not a contender
                s = make_flow_solver(solver, ms.network, case["geometry"]["box"], linear, 1e-10)
                walls, echo = [], []
                p = None
                for _ in range(repeats):
                    t = time.perf_counter()
                    p = s.solve(prob)
                    walls.append(time.perf_counter() - t)
                    if solver == "freefem":
                        t = time.perf_counter()
                        s.echo(prob)
                        echo.append(time.perf_counter() - t)
                s.close()
                if ref is None:
                    ref = p
                row = {"n_grains": n, "n_nodes": int(ms.network.n_nodes), "solver": solver, "linear": linear,
                       "wall_s": float(np.median(walls)),
                       "rel_diff_vs_first": float(np.abs(p - ref).max() / np.abs(ref).max())}
                if solver == "freefem":
                    row["exchange_overhead_ms"] = 1e3 * float(np.median(echo))
                rows.append(row)
                print(json.dumps(row), flush=True)
    return rows


def bench_mechanics(sizes=(100, 500, 1000), steps=1000):
    """YADE's DEM step, lumped and bonded. The bonded model also at nu = 1/4, where its dilatation term
    (the many-body part of lambda, evaluated in Python at every step) vanishes: the difference is that
    term's cost, ``dilatation_ms_per_step``."""
    rows = _bench_model("lumped", sizes, steps)
    bonded = _bench_model("bonded", sizes, steps // 5)
    central = _bench_model("bonded", sizes, steps // 5, ["material.nu=0.25"])
    for r, c in zip(bonded, central):
        r["dilatation_ms_per_step"] = r["ms_per_step"] - c["ms_per_step"]
    return rows + bonded + _bench_static_bonded(tuple(n for n in sizes if n <= 500))   # 1000: 81k unknowns, 3D fill


def _bench_static_bonded(sizes, strain_increment=5e-4):
    """The bonded model's static reference (what ``mechanics.solver = auto`` runs it on): wall of one dry
    increment of the production size 5e-4, the first (factorisations) and the next (the kept factors if it
    starts from the same contact set, else a factorisation: at 500 grains the first closes contacts)."""
    from adapters.mechanics import make_mechanics_solver
    from workflow.solidification import solidify
    rows = []
    for n in sizes:
        case = _case(n, ["solidification.target_gs=0.94", "effects.deformation=true", "mechanics.grain_model=\"bonded\"",
                         "mechanics.solver=reference", f"mechanics.strain_increment={strain_increment}"])
        ms = solidify(case)
        s = case.settings
        mech = make_mechanics_solver(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity)
        C = len(ms.channels.half_width)
        dt = strain_increment / case["mechanics"]["strain_rate"]
        walls = []
        for _ in range(2):
            t = time.perf_counter()
            mech.advance(np.zeros(C), np.zeros(C, bool), dt)
            walls.append(time.perf_counter() - t)
        rows.append({"grain_model": "bonded", "solver": "reference", "n_grains": n, "bodies": int(len(mech.scene.pos)),
                     "s_first_increment": walls[0], "s_per_increment": walls[1],
                     "s_per_1e-4_strain": walls[1] * 1e-4 / strain_increment})
        if n == min(sizes):
            rows[-1].update(_factorisation(mech))
        mech.close()
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _factorisation(mech) -> dict:
    """The static reference's linear algebra on its current Hessian (free block): the factorisation with
    its settings (adapters.mechanics.reference.SPLU_OPTIONS) against SuperLU's default column ordering
    (wall, non-zeros of L + U), and one solve with the factors."""
    import scipy.sparse.linalg as spla
    from adapters.mechanics.reference import SPLU_OPTIONS
    K = mech.free_block(mech.torn, mech.gap(mech.q) < 0).tocsc()
    out = {"free_dofs": int(K.shape[0])}
    for label, opts in (("", SPLU_OPTIONS), ("_default_ordering", {})):
        t = time.perf_counter()
        lu = spla.splu(K, **opts)
        out[f"factor_s{label}"] = time.perf_counter() - t
        out[f"lu_nnz{label}"] = int(lu.L.nnz + lu.U.nnz)
        if not label:
            rhs = np.ones(K.shape[0])
            t = time.perf_counter()
            lu.solve(rhs)
            out["solve_ms"] = 1e3 * (time.perf_counter() - t)
    return out


def _bench_model(model, sizes, steps, extra=()):
    from adapters.mechanics import make_mechanics_solver
    from workflow.solidification import solidify
    rows = []
    for n in sizes:
        case = _case(n, ["solidification.target_gs=0.94", "effects.deformation=true", f"mechanics.grain_model=\"{model}\"",
                         "mechanics.solver=yade", f"mechanics.steps_per_increment={steps}",
                         "mechanics.strain_increment=1e-5", *extra])
        ms = solidify(case)
        s = case.settings
        mech = make_mechanics_solver(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity)
        C = len(ms.channels.half_width)
        dt = case["mechanics"]["strain_increment"] / case["mechanics"]["strain_rate"]
        mech.advance(np.zeros(C), np.zeros(C, bool), dt)
        t = time.perf_counter()
        mech.advance(np.zeros(C), np.zeros(C, bool), dt)
        wall = time.perf_counter() - t
        ms_step = 1e3 * wall / steps
        mech.close()
        # production setting: steps_per_increment = 1000 DEM steps per 5e-4 strain
        rows.append({"grain_model": model, "n_grains": n, "bodies": int(len(mech.scene.pos)), "ms_per_step": ms_step,
                     "s_per_1e-4_strain": ms_step * 1e-3 * 1000 * (1e-4 / 5e-4)})
        print(json.dumps(rows[-1]), flush=True)
    if len(rows) > 1:
        x = np.log([r["n_grains"] for r in rows])
        y = np.log([r["ms_per_step"] for r in rows])
        expo = float(np.polyfit(x, y, 1)[0])
        for r in rows:
            r["cost_exponent"] = expo
    return rows


def bench_coupling(strain=0.005):
    from workflow.config import load_case
    from workflow.run import run_case
    rows = []
    for acc in ("aitken", "iqn-ils"):
        case = load_case("gs094", [f"coupling.acceleration=\"{acc}\"", f"mechanics.max_strain={strain}",
                                   "output.png=false", "output.fields_at_strains=[]",
                                   f"output.directory=\"{OUT / 'runs' / acc}\""])
        s = run_case(case)
        rows.append({"acceleration": acc, "wall_s": s["wall_s"], "iterations_mean": s["coupling_iterations_mean"],
                     "iterations_max": s["coupling_iterations_max"], "stress_at_end_Pa": s["stress_xx_Pa"]})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def _sized(n, strain=None, extra=()):
    """The gs094 case at ``n`` grains in the box of the paper's grain size (1e-4 n^(1/3) m), seed 1."""
    from workflow.config import load_case
    L = 1e-4 * n ** (1 / 3)
    more = [f"mechanics.max_strain={strain}"] if strain is not None else []
    return load_case("gs094", [f"geometry.n_grains={n}", f"geometry.box=[{L:.6g},{L:.6g},{L:.6g}]", "geometry.seed=1",
                               "output.png=false", "output.fields_at_strains=[]",
                               f"output.directory=\"{OUT / 'runs' / f'n{n}'}\""] + more + list(extra))


def _cost_row(n, s):
    """The figures of a coupled run ``s`` (its summary) that say where its time went."""
    waits = s.get("solver_wait_s", {})
    wall, inc = s["wall_s"], max(1, s["increments"])
    yade, ff = waits.get("YADE", 0.0), waits.get("FreeFEM", 0.0)
    return {"n_grains": n, "status": s["status"], "increments": s["increments"], "wall_s": wall,
            "wall_per_increment_s": wall / inc, "iterations_mean": s["coupling_iterations_mean"],
            "dem_steps_per_advance": s.get("dem_steps_per_advance_mean", float("nan")),
            "wall_per_iteration_s": wall / (inc * s["coupling_iterations_mean"]),
            "share_yade": yade / wall, "share_freefem": ff / wall, "share_coordinator": 1 - (yade + ff) / wall,
            # the increments' time before the first tear and from it on (the tearing phase)
            **{k: s[k] for k in ("increments_wall_before_first_tear_s", "increments_wall_from_first_tear_s") if k in s}}


def bench_scaling(sizes=(100, 400, 1000), strain=0.005):
    """The coupled test's cost against the grain count, before the first tear (strain 0.005: 10 increments)."""
    from workflow.run import run_case
    rows = []
    for n in sizes:
        s = run_case(_sized(n, strain))
        rows.append(_cost_row(n, s))
        print(json.dumps(rows[-1]), flush=True)
    if len(rows) > 1:
        x = np.log([r["n_grains"] for r in rows])
        for key in ("wall_per_increment_s", "wall_per_iteration_s"):
            expo = float(np.polyfit(x, np.log([r[key] for r in rows]), 1)[0])
            for r in rows:
                r[f"exponent_{key}"] = expo
    return rows


def bench_fracture(n=1000):
    """The coupled test at ``n`` grains to bulk fracture (or to whatever ends it): cost and outcome."""
    from workflow.run import run_case
    try:
        s = run_case(_sized(n))
    except Exception as exc:                    # a failed run is a result too; its summary is on disk
        s = json.loads((OUT / "runs" / f"n{n}" / "gs094" / "summary.json").read_text())
        s.setdefault("error", f"{type(exc).__name__}: {exc}")
    row = _cost_row(n, s)
    row.update({k: s.get(k) for k in ("end", "sigma_max_Pa", "crack_initiation_strain", "strain_at_sigma_max",
                                      "final_strain", "halvings", "kinetic_to_elastic_max", "error") if k in s})
    print(json.dumps(row), flush=True)
    return [row]


def bench_smoothness(increments=10, rel=(1e-6, 1e-5, 1e-4, 1e-3, 1e-2)):
    """The coupled map's noise floor (module docstring, "smoothness"): one row per relative offset d."""
    from adapters.coupling.loop import torn_inflow
    from adapters.mechanics import increment_time
    from workflow.config import load_case
    from workflow.modules import Modules
    from workflow.solidification import solidify
    case = load_case("gs094", ["output.png=false", "output.fields_at_strains=[]"])
    ms = solidify(case)
    mods = Modules(case, ms)
    rows = []
    try:
        loop, mech, dt = mods.loop(), mods.mechanics(), increment_time(case.settings.mechanics)
        for _ in range(increments):
            loop.step(dt)
        w0, torn = loop.width.copy(), loop.torn.copy()
        lab, m = loop.cl.clusters(w0, torn)
        wet0 = loop.flow.wet(w0, torn)
        mech.save()

        def H(x):
            mech.restore()
            st = mech.advance(loop.mech_input(loop.cl.expand(x, lab), torn), torn, dt)
            inflow, *_ = torn_inflow(loop.failure, torn, torn, wet0, w0, dt)
            pc, _ = loop.flow.solve(st.width, (st.width - w0) / dt, torn, dt, loop.p_nodal, inflow)
            return loop.cl.cluster_mean(pc, lab, m), st

        # the root by secant steps from the last increment's pressure
        x_a = loop.cl.cluster_mean(loop.p_channel, lab, m) * 1.05
        x_b = x_a * 1.05
        h_a, h_b = H(x_a)[0], H(x_b)[0]
        for _ in range(8):
            x_c = x_b - (h_b - x_b) * (x_b - x_a) / ((h_b - x_b) - (h_a - x_a))
            x_a, h_a, x_b = x_b, h_b, x_c
            h_b = H(x_b)[0]
        h0, st0 = H(x_b)
        repeat = float(H(x_b)[0][0] - h0[0])      # the same point again: the restore's reproducibility
        for d in rel:
            for sign in (1.0, -1.0):
                x = x_b * (1 + sign * d)
                h, st = H(x)
                dw = st.width - st0.width
                moved = np.abs(st.positions - st0.positions).max(axis=1)
                rows.append({"rel_offset": sign * d, "x_root_Pa": float(x_b[0]), "dx_Pa": float(x[0] - x_b[0]),
                             "dH_Pa": float(h[0] - h0[0]), "slope_dH_dx": float((h[0] - h0[0]) / (x[0] - x_b[0])),
                             "max_dw_m": float(np.abs(dw).max()), "grains_moved": int(np.sum(moved > 1e-11)),
                             "clusters": int(m), "repeat_dH_Pa": repeat})
                print(json.dumps(rows[-1]), flush=True)
    finally:
        mods.close()
    return rows


ACCURACY_KNOBS = (("mechanics.steps_per_increment", (250, 500, 1000, 2000, 4000)),
                  ("coupling.abs_tol", (1e4, 1e3, 1e2, 1e1, 1.0)),
                  ("flow.mesh_size", (0.0, 0.5, 0.25, 0.125)))     # 0 = the centroid fan, coarsest


def bench_accuracy(strain=0.005, knobs=ACCURACY_KNOBS):
    """What accuracy costs in time: gs094 to a strain of 0.005 with finer DEM steps and tighter coupling
    tolerances (the absolute measure, RMS change of the cluster pressures, is the active one); the error
    is the stress difference from the finest setting of each sweep that ran, and from the monolithic
    reference (which has no DEM dynamics, no coupling error and no geometric nonlinearity)."""
    from workflow.config import load_case
    from workflow.run import run_case
    base = [f"mechanics.max_strain={strain}", "output.png=false", "output.fields_at_strains=[]"]
    # the monolithic reference (static lumped model + network flow, one Newton system): its time, and
    # every partitioned setting's stress difference from it
    mono = run_case(load_case("gs094", base + ["coupling.scheme=monolithic", f"output.directory=\"{OUT / 'runs' / 'mono'}\""]))
    rows = [{"setting": "coupling.scheme", "value": "monolithic", "wall_s": mono["wall_s"],
             "stress_at_end_Pa": mono["stress_xx_Pa"], "iterations_mean": mono["coupling_iterations_mean"]}]
    print(json.dumps(rows[-1]), flush=True)
    for key, values in knobs:
        runs = []
        for v in values:
            case = load_case("gs094", base + [f"{key}={v}", f"output.directory=\"{OUT / 'runs' / 'acc'}\""])
            t0 = time.perf_counter()
            try:
                runs.append((v, run_case(case)))
            except Exception as exc:      # a setting that fails is a result too
                runs.append((v, {"failed": f"{type(exc).__name__}: {str(exc)[:120]}", "wall_s": time.perf_counter() - t0}))
        ok = [r for _, r in runs if "failed" not in r]
        ref = ok[-1]["stress_xx_Pa"] if ok else float("nan")
        for v, s in runs:
            row = {"setting": key, "value": v, "wall_s": s["wall_s"]}
            if "failed" in s:
                row["result"] = s["failed"]
            else:
                row.update({"stress_at_end_Pa": s["stress_xx_Pa"], "rel_error_vs_finest": abs(s["stress_xx_Pa"] - ref) / abs(ref),
                            "rel_error_vs_monolithic": abs(s["stress_xx_Pa"] - mono["stress_xx_Pa"]) / abs(mono["stress_xx_Pa"]),
                            "iterations_mean": s["coupling_iterations_mean"]})
            rows.append(row)
            print(json.dumps(rows[-1]), flush=True)
    return rows


def table(rows):
    if not rows:
        return ""
    keys = list(rows[0])
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r.get(k, "")) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def main(argv):
    from .mesh import bench_mesh
    which = argv or ["flow", "mechanics", "coupling", "scaling", "accuracy", "mesh"]
    OUT.mkdir(parents=True, exist_ok=True)
    report = [f"# Benchmarks ({time.strftime('%Y-%m-%d %H:%M')}, {__import__('os').cpu_count()} cores)"]
    for name in which:
        rows = {"flow": bench_flow, "mechanics": bench_mechanics, "coupling": bench_coupling,
                "scaling": bench_scaling, "fracture": bench_fracture, "accuracy": bench_accuracy,
                "smoothness": bench_smoothness,
                "mesh": bench_mesh}[name]()
        (OUT / f"{name}.json").write_text(json.dumps(rows, indent=2))
        if isinstance(rows, dict):     # a benchmark with several tables
            report += [f"\n## {name}\n"] + [f"\n### {sub}\n\n{table(r)}" for sub, r in rows.items()]
        else:
            report += [f"\n## {name}\n", table(rows)]
    (OUT / "README.md").write_text("\n".join(report) + "\n")
    print("\n".join(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
