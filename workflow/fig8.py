"""Fig. 8: tensile strength sigma_max against g_s from the coupled model.

``python -m workflow fig8 [--set key=value ...]`` (``make fig8``) runs cases/fig8.toml (the gs094 test)
once per g_s of ``scene.gs_sweep`` and writes results/fig8/fig8.png, fig8.csv and summary.json: per g_s
sigma_max, the strain at it, the crack-initiation strain and how the test ended. The experimental
curve of Ludwig et al. (2005) is not drawn: its numbers were not found in any public copy.
"""
from __future__ import annotations

import time

from .config import load_case
from .output import finish_plot, result_dir, write_json


def main(overrides) -> int:
    from .run import run_case
    overrides = [o for item in overrides for o in item.split()]
    case = load_case("fig8", overrides)
    out = result_dir(case)
    t0 = time.perf_counter()
    rows = []
    for gs in case["scene"]["gs_sweep"]:
        sub = load_case("fig8", overrides + [f"solidification.target_gs={gs}", "output.png=false",
                                             "output.fields_at_strains=[]",
                                             f"output.directory=\"{out / 'runs' / f'gs{gs:.3f}'}\""])
        try:
            s = run_case(sub)
            rows.append({"gs": gs, "sigma_max_Pa": s["sigma_max_Pa"], "strain_at_sigma_max": s["strain_at_sigma_max"],
                         "crack_initiation_strain": s.get("crack_initiation_strain"), "end": s["end"],
                         "wall_s": s["wall_s"]})
        except Exception as exc:   # a failed point is reported, not hidden
            rows.append({"gs": gs, "sigma_max_Pa": float("nan"), "end": f"failed: {type(exc).__name__}: {exc}"[:200]})
        print(rows[-1], flush=True)
    import csv
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = ["gs", "sigma_max_Pa", "strain_at_sigma_max", "crack_initiation_strain", "end"]
    with open(out / "fig8.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot([r["gs"] for r in rows], [r["sigma_max_Pa"] / 1e6 for r in rows], "o-",
            label=f"coupled model, {case['geometry']['n_grains']} grains")
    finish_plot(fig, ax, out / "fig8.png", "solid fraction $g_s$", r"$\sigma_{max}$ [MPa]",
                f"Tensile strength, strain rate {case['mechanics']['strain_rate']:g} /s (Fig. 8)")
    write_json(out / "summary.json", {"rows": rows, "wall_s": time.perf_counter() - t0})
    print(f"wrote {out / 'fig8.png'} and {out / 'fig8.csv'}")
    return 0
