"""``make compare CASE=gs094``: the case run partitioned (its own solvers) and monolithic, side by side;
``AGAINST="key=value ..."``: the case against itself with those overrides (e.g. the lumped grains against
the bonded ones); ``python -m workflow compare --runs A B``: two finished run folders.

Writes results/<case>/compare/: partitioned/ and monolithic/ (each a full result folder),
compare_stress_strain.png, compare_pressure_strain.png and compare.json with
- rel_diff_sigma_max = |sigma_max,part - sigma_max,mono| / sigma_max,mono (the same for the
  crack-initiation strain, the strain of the first increment with a torn channel), both taken from
  the histories, so that a run that stopped with an error counts for what it reached;
- first_torn_<label>: the channels of each run's first increment with a torn channel;
- torn_set_jaccard = |T_part & T_mono| / |T_part | T_mono| of the torn channels at the end of each run,
  at the last strain both runs reached (torn_set_jaccard_common_strain), and at every monolithic strain
  with a torn channel up to there (torn_set_jaccard_by_strain: [strain, overlap] pairs);
- max_rel_diff_pressure = max over the strains before the first tear of |p_mean,part - p_mean,mono| /
  max |p_mean,mono| (the partitioned curve interpolated on the monolithic strains), and the same for
  the stress (max_rel_diff_stress_before_tear);
- the wall time of each run; goal_met: both relative differences within 5%.
The monolithic run is the reference: same scene, coupling.scheme = "monolithic".
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .config import CaseError, load_case
from .output import finish_plot, write_json

GOAL = 0.05


def _history(folder: Path) -> dict:
    import h5py
    with h5py.File(folder / "history.h5") as f:
        return {k: f[k][:] for k in f}


def _rel(a, b):
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or b == 0:
        return None
    return float(abs(a - b) / abs(b))


def _jaccard(a: np.ndarray, b: np.ndarray) -> float | None:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else None


def metrics(hp: dict, hm: dict, sp: dict, sm: dict, labels=("partitioned", "monolithic")) -> dict:
    """The comparison figures from two histories (partitioned ``hp``, monolithic ``hm``: the reference) and
    summaries; ``labels`` name the two runs in the keys."""
    # from the histories, so that a run that stopped with an error still counts for what it reached
    sig = {k: float(h["stress"].max()) for k, h in (("p", hp), ("m", hm))}
    init = {k: (float(h["strain"][np.argmax(h["n_torn"] > 0)]) if (h["n_torn"] > 0).any() else None)
            for k, h in (("p", hp), ("m", hm))}
    a, b = labels
    out = {
        f"sigma_max_{a}_Pa": sig["p"], f"sigma_max_{b}_Pa": sig["m"],
        f"crack_initiation_strain_{a}": init["p"], f"crack_initiation_strain_{b}": init["m"],
        f"end_{a}": sp.get("end", sp.get("error")), f"end_{b}": sm.get("end", sm.get("error")),
        f"final_strain_{a}": float(hp["strain"][-1]), f"final_strain_{b}": float(hm["strain"][-1]),
        f"wall_s_{a}": sp.get("wall_s"), f"wall_s_{b}": sm.get("wall_s"),
        f"solvers_{a}": sp.get("solvers_started"), f"solvers_{b}": sm.get("solvers_started"),
        f"regularisation_force_ratio_max_{b}": sm.get("regularisation_force_ratio_max"),
    }
    out["rel_diff_sigma_max"] = _rel(sig["p"], sig["m"])
    out["rel_diff_crack_initiation_strain"] = _rel(init["p"], init["m"])
    tp, tm = hp.get("torn_channels"), hm.get("torn_channels")
    for lab, t in ((a, tp), (b, tm)):       # where each run tore first: the channels of its first torn increment
        first_inc = np.flatnonzero(np.asarray(t).any(axis=1)) if t is not None and len(t) else []
        out[f"first_torn_{lab}"] = np.flatnonzero(t[first_inc[0]]).tolist() if len(first_inc) else []
    if tp is not None and tm is not None and len(tp) and len(tm):
        out["torn_set_jaccard"] = _jaccard(tp[-1].astype(bool), tm[-1].astype(bool))
        common = min(hp["strain"][-1], hm["strain"][-1])
        ip = int(np.searchsorted(hp["strain"], common + 1e-12) - 1)
        im = int(np.searchsorted(hm["strain"], common + 1e-12) - 1)
        out["common_strain"] = float(common)
        out["torn_set_jaccard_common_strain"] = _jaccard(tp[ip].astype(bool), tm[im].astype(bool))
        # past the first tear: the overlap at every monolithic strain both runs reached (the partitioned
        # state is its last increment at or before that strain: halvings make the strain lists differ)
        by = []
        for jm, e in enumerate(hm["strain"]):
            if e > common + 1e-12:
                break
            jp = int(np.searchsorted(hp["strain"], e + 1e-12) - 1)
            if jp >= 0 and (tm[jm].any() or tp[jp].any()):
                by.append([float(e), _jaccard(tp[jp].astype(bool), tm[jm].astype(bool))])
        out["torn_set_jaccard_by_strain"] = by
    else:
        out["torn_set_jaccard"] = out["torn_set_jaccard_common_strain"] = None
    # curves before the first tear of either run, partitioned interpolated on the monolithic strains
    first = min([h["strain"][np.argmax(h["n_torn"] > 0)] if (h["n_torn"] > 0).any() else h["strain"][-1]
                 for h in (hp, hm)])
    sel = hm["strain"] < first - 1e-12
    if not sel.any():
        sel = hm["strain"] <= first + 1e-12
    eps = hm["strain"][sel]
    for key, name in (("p_mean", "max_rel_diff_pressure"), ("stress", "max_rel_diff_stress_before_tear")):
        if key not in hp or key not in hm or not np.all(np.isfinite(hm[key][sel])):
            out[name] = None
            continue
        ref = hm[key][sel]
        part = np.interp(eps, hp["strain"], hp[key])
        out[name] = float(np.abs(part - ref).max() / max(np.abs(ref).max(), 1e-300))
    out["compared_before_strain"] = float(first)
    ok = [out["rel_diff_sigma_max"], out["rel_diff_crack_initiation_strain"]]
    out["goal"] = f"rel_diff_sigma_max and rel_diff_crack_initiation_strain <= {GOAL:g}"
    out["goal_met"] = bool(all(v is not None and v <= GOAL for v in ok))
    return out


def plots(out: Path, hp: dict, hm: dict, name: str, labels=("partitioned", "monolithic")) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    for key, fname, ylabel, title in (("stress", "compare_stress_strain.png", "stress [MPa]", "Stress-strain"),
                                      ("p_mean", "compare_pressure_strain.png", "mean liquid pressure [MPa]",
                                       "Mean liquid pressure")):
        fig, ax = plt.subplots(figsize=(6, 4.2))
        for h, lab, style in ((hp, labels[0], "-o"), (hm, labels[1], "--s")):
            ax.plot(np.r_[0, h["strain"]], np.r_[0, h[key] / 1e6], style, ms=3, label=lab)
            torn = h["n_torn"] > 0
            if torn.any():
                ax.axvline(h["strain"][np.argmax(torn)], ls=":", color=ax.lines[-1].get_color(),
                           label=f"first tear ({lab})")
        finish_plot(fig, ax, out / fname, "strain [-]", ylabel, f"{title}: {labels[0]} against {labels[1]} ({name})")


def run_labelled(name: str, overrides: list[str], root: Path, variants) -> dict:
    """Run case ``name`` with ``overrides`` once per (label, extra overrides) of ``variants``, each into
    ``root``/<label>/; the summaries by label (a run that raised counts with the summary.json it left)."""
    from .run import run_case
    summaries = {}
    for label, extra in variants:
        case = load_case(name, [*overrides, *extra, f"output.directory={root}"])
        case.name = label
        try:
            summaries[label] = run_case(case)
        except Exception:                   # its folder and summary.json say what happened
            summaries[label] = json.loads((root / label / "summary.json").read_text())
    return summaries


def report(run_pair, name: str, overrides: list[str]) -> int:
    """The command of a paired study: ``run_pair(name, overrides)``, its scalar figures printed; exit code
    2 for a case that cannot run, 1 for a failed run, else 0."""
    try:
        res = run_pair(name, overrides)
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for k, v in res.items():
        if isinstance(v, float):
            print(f"  {k:42s} {v:.6g}")
        elif not isinstance(v, (dict, list)):
            print(f"  {k:42s} {v}")
    return 0 if res.get("status") == "ok" else 1


def run_pair(name: str, overrides: list[str], against: list[str] | tuple = ()) -> dict:
    """The case partitioned against the monolithic reference, or (``against``: overrides) against the
    same case with those overrides, the reference then (labels "case" and "against"); into
    results/<case>/compare/."""
    base = load_case(name, overrides)
    if base["scene"]["kind"] != "tensile" or not base["effects"]["flow"]:
        raise CaseError(f"scene.kind = {base['scene']['kind']!r}: make compare needs a coupled tensile case "
                        f"(effects.flow and effects.deformation)")
    root = Path(base["output"]["directory"]) / name / "compare"
    if against:
        load_case(name, [*overrides, *against])             # a bad AGAINST fails here, before any run
        labels, variants = ("case", "against"), (("case", []), ("against", list(against)))
    elif base["coupling"]["scheme"] == "monolithic":
        raise CaseError("coupling.scheme = 'monolithic': make compare runs the case partitioned against the "
                        "monolithic reference; leave the scheme partitioned")
    else:
        labels, variants = ("partitioned", "monolithic"), (("partitioned", []), ("monolithic", ["coupling.scheme=monolithic"]))
    summaries = run_labelled(name, overrides, root, variants)
    res = judge(root / labels[0], root / labels[1], summaries[labels[0]], summaries[labels[1]], labels, root, name)
    if against:
        res["against"] = list(against)
    res["case"] = name
    write_json(root / "compare.json", res)
    return res


def judge(dir_a: Path, dir_b: Path, sa: dict, sb: dict, labels, out: Path, name: str) -> dict:
    """:func:`metrics` and :func:`plots` of the runs in ``dir_a`` and ``dir_b`` (the reference), with
    their summaries; status ok when both runs are."""
    ha = _history(dir_a) if (dir_a / "history.h5").is_file() else None
    hb = _history(dir_b) if (dir_b / "history.h5").is_file() else None
    if ha is None or hb is None:
        return {"status": "failed", "errors": {labels[0]: sa.get("error"), labels[1]: sb.get("error")}}
    res = metrics(ha, hb, sa, sb, labels)
    res["status"] = "ok" if sa.get("status") == "ok" and sb.get("status") == "ok" else "failed"
    res["errors"] = {k: s.get("error") for k, s in zip(labels, (sa, sb)) if s.get("error")}
    plots(out, ha, hb, name, labels)
    return res


def compare_runs(dir_a: Path, dir_b: Path, out: Path | None = None) -> dict:
    """Two finished run folders (each with summary.json and history.h5; ``dir_b`` the reference) judged
    as make compare judges its pair, labels "a" and "b"; compare.json and the pictures into ``out``
    (default ``dir_a``/../compare-<name of dir_b's parent>)."""
    dir_a, dir_b = Path(dir_a), Path(dir_b)
    for d in (dir_a, dir_b):
        if not (d / "summary.json").is_file():
            raise CaseError(f"compare --runs: {d} has no summary.json (not a run folder)")
    sa, sb = (json.loads((d / "summary.json").read_text()) for d in (dir_a, dir_b))
    out = Path(out) if out else dir_a.parent.parent / f"compare-{dir_a.parent.name}-{dir_b.parent.name}"
    out.mkdir(parents=True, exist_ok=True)
    res = judge(dir_a, dir_b, sa, sb, ("a", "b"), out, sa.get("case", dir_a.name))
    res["runs"] = {"a": str(dir_a), "b": str(dir_b)}
    write_json(out / "compare.json", res)
    return res


def main(name: str, overrides: list[str], against=(), runs=()) -> int:
    if runs:
        return report(lambda *_: compare_runs(*runs), name, overrides)
    return report(lambda n, o: run_pair(n, o, against), name, overrides)
