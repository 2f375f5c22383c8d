"""``make cooling CASE=gs094_cooling``: a tensile test while cooling against its isothermal twin.

Runs the case (effects.solidification, with effects.shrinkage as the case says) and the same case with
both switched off into results/<case>/cooling/{cooling,isothermal}/, and writes cooling.json and
cooling_split.png (with the stress and pressure overlays of workflow/compare.py). The split of the
liquid-pressure drop, in the spirit of the two terms of RDG-type criteria (Rappaz, Drezet and Gremaud
1999: a deformation term and a shrinkage term), at every strain eps both runs reached:

    deformation term  dp_def(eps) = p_iso(eps) - p_a          [Pa]   (the pull alone, isothermal)
    cooling term      dp_sh(eps)  = p_cool(eps) - p_iso(eps)  [Pa]   (what the cooling adds)

with p the mean liquid pressure over the intact channels, the isothermal curve interpolated on the
cooling run's strains; cooling.json gives both and their ratio at the cooling run's first tear, where
the failure rule fires, with the first-tear strains and sigma_max of both runs. The cooling term holds
the shrinkage's 2 beta v* draw and the narrower channels' stiffer response together (the test is one
nonlinear problem, so no split is exact; this one is the measured difference).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .compare import _history, plots, report, run_labelled
from .config import CaseError, load_case
from .output import write_json

ISOTHERMAL = ["effects.solidification=false", "effects.shrinkage=false"]


def first_tear(h: dict):
    torn = h["n_torn"] > 0
    return float(h["strain"][np.argmax(torn)]) if torn.any() else None


def split(hc: dict, hi: dict, p_a: float) -> dict:
    """The pressure split of a cooling history ``hc`` against the isothermal ``hi`` (module docstring)."""
    common = hc["strain"] <= hi["strain"][-1] + 1e-12
    eps = hc["strain"][common]
    p_iso = np.interp(eps, hi["strain"], hi["p_mean"])
    d_def, d_sh = p_iso - p_a, hc["p_mean"][common] - p_iso
    out = {"strain": eps, "dp_deformation_Pa": d_def, "dp_cooling_Pa": d_sh}
    e1 = first_tear(hc)
    at = {}
    if e1 is not None and e1 <= eps[-1] + 1e-12:
        k = int(np.argmin(np.abs(eps - e1)))
        at = {"dp_deformation_at_first_tear_Pa": float(d_def[k]), "dp_cooling_at_first_tear_Pa": float(d_sh[k]),
              "cooling_to_deformation_at_first_tear": float(d_sh[k] / d_def[k]) if d_def[k] != 0 else None}
    return out, at


def figure(path: Path, sp: dict, e1, name: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(sp["strain"], sp["dp_deformation_Pa"] / 1e6, "-", label="deformation: p_iso - p_a")
    ax.plot(sp["strain"], sp["dp_cooling_Pa"] / 1e6, "-", label="cooling: p_cool - p_iso")
    ax.plot(sp["strain"], (sp["dp_deformation_Pa"] + sp["dp_cooling_Pa"]) / 1e6, "k--", lw=0.8,
            label="both: p_cool - p_a")
    if e1 is not None:
        ax.axvline(e1, color="r", ls=":", label=f"first tear (cooling), strain {e1:.4f}")
    ax.set_xlabel("strain [-]")
    ax.set_ylabel("pressure drop [MPa]")
    ax.set_title(f"The two terms of the liquid-pressure drop ({name})", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_pair(name: str, overrides: list[str]) -> dict:
    base = load_case(name, overrides)
    if base["scene"]["kind"] != "tensile" or not base["effects"]["solidification"] or not base["effects"]["flow"]:
        raise CaseError(f"{name}: make cooling needs a coupled tensile case with effects.solidification = true "
                        f"(cases/gs094_cooling.toml)")
    root = Path(base["output"]["directory"]) / name / "cooling"
    summaries = run_labelled(name, overrides, root, (("cooling", []), ("isothermal", ISOTHERMAL)))
    ok = all(s.get("status") == "ok" for s in summaries.values())
    res = {"case": name, "status": "ok" if ok else "failed",
           "errors": {k: s.get("error") for k, s in summaries.items() if s.get("error")}}
    if all((root / k / "history.h5").is_file() for k in summaries):
        hc, hi = _history(root / "cooling"), _history(root / "isothermal")
        sp, at = split(hc, hi, base["material"]["p_a"])
        sc, si = summaries["cooling"], summaries["isothermal"]
        res.update({"crack_initiation_strain_cooling": first_tear(hc), "crack_initiation_strain_isothermal": first_tear(hi),
                    "sigma_max_cooling_Pa": float(hc["stress"].max()), "sigma_max_isothermal_Pa": float(hi["stress"].max()),
                    "end_cooling": sc.get("end"), "end_isothermal": si.get("end"),
                    "gs_end_cooling": sc.get("gs_end"), "temperature_end_K_cooling": sc.get("temperature_end_K"),
                    "wall_s_cooling": sc.get("wall_s"), "wall_s_isothermal": si.get("wall_s"), **at})
        plots(root, hc, hi, name, labels=("cooling", "isothermal"))
        figure(root / "cooling_split.png", sp, first_tear(hc), name)
    write_json(root / "cooling.json", res)
    return res


def main(name: str, overrides: list[str]) -> int:
    return report(run_pair, name, overrides)
