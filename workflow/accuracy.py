"""``make accuracy CASE=<case> [SET="..."] [KNOBS="name ..."]``: what accuracy costs in time.

Each knob of ``accuracy.knobs`` (a case key with its values, coarsest first, finest last) is varied alone,
the rest of the case (with SET) as it is; every run is a normal run of the case to the end of its test
(bulk fracture or mechanics.max_strain), run by the sweep engine (workflow.sweep.execute: Dask tasks,
resume by case_hash, retries) in its own directory ``results/<case>/accuracy/<run>/``. Runs that resolve
to the same case (a knob's value equal to the case's own) are run once. Knobs of ``accuracy.seeded``
run over ``accuracy.seeds``; ``geometry.n_grains`` also scales geometry.box by (n / n_case)^(1/3) (the
same mean grain volume: a larger RVE of the same grains).

The reference of a knob (column ``reference``): the case run with ``coupling.scheme = "monolithic"`` (no
DEM dynamics, no coupling iterations: the converged answer of the partitioned knobs) when the case is
partitioned with lumped grains and the knob is not in ``accuracy.finest_reference``; otherwise the
knob's finest (last) value. Errors of a knob value against its reference R, from the runs' history.h5
(a value or reference with seeds: the means over its seeds that finished):

    sigma_max_rel_error            = |sigma_max - sigma_max,R| / |sigma_max,R|          (sigma_max = max stress [Pa])
    strain_at_sigma_max_rel_error  = |eps(sigma_max) - eps_R(sigma_max,R)| / eps_R       [-]
    crack_initiation_error_increments = |eps_init - eps_init,R| / d_eps                 [increments of the
                                     case's mechanics.strain_increment d_eps; eps_init: the strain of the
                                     first increment with a torn channel; empty when either never tore]
    p_mean_rms_error_Pa            = sqrt(mean_k (p(eps_k) - p_R(eps_k))^2)            over the reference's
                                     strains eps_k up to the last strain both reached, p the mean liquid
                                     pressure of the intact channels interpolated linearly in strain [Pa]
                                     (strains where either has no intact channel are left out, with a note);
    p_mean_rms_rel_error           = p_mean_rms_error_Pa / sqrt(mean_k p_R(eps_k)^2)     [-]
    torn_overlap                   = |T & T_R| / |T | T_R| of the torn channel sets at the last strain
                                     both runs reached (overlap_strain), the last increment of each at or
                                     before it; only between runs of the same microstructure (no seeds).

Written in ``results/<case>/accuracy/``: accuracy.csv (one row per knob value, with wall_s the mean run
wall time [s], the reference's wall time, and the work of a run as summary.json counts it: increments,
coupling_iterations_mean per increment, halvings; means over seeds), pareto.png (sigma_max_rel_error against wall_s, log-log, one
series per knob, the Pareto front of all knob values drawn), pareto_crack.png (the same for the
crack-initiation error, symlog below one increment), accuracy.json (timings, the sweep engine's counts),
accuracy.log, and each run's usual folder. A run that fails is a row with status failed and its reason.
"""
from __future__ import annotations

import csv
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import CaseError, case_hash, load_case, load_schema, parse_override, split_overrides
from .output import result_dir, write_json
from .sweep import SEED_KEY, Plan, Run, _label, _sayer, execute, parse_over, report, toml_value

MONOLITHIC = "coupling.scheme=monolithic"
GRAINS_KEY = "geometry.n_grains"
COST = ("increments", "coupling_iterations_mean", "halvings")    # summary.json figures of a run's work, machine-independent
FIELDS = ["knob", "value", "reference", "status", "n_runs", "n_ok", "wall_s", "reference_wall_s", *COST,
          "sigma_max_Pa", "sigma_max_std_Pa", "sigma_max_rel_error", "strain_at_sigma_max",
          "strain_at_sigma_max_rel_error", "crack_initiation_strain", "crack_initiation_error_increments",
          "p_mean_rms_error_Pa", "p_mean_rms_rel_error", "torn_overlap", "overlap_strain", "final_strain",
          "end", "pareto_sigma_max", "pareto_crack", "note", "runs"]


@dataclass
class Point:
    knob: str                   # the case key
    value: object
    runs: list                  # Run per seed (one without seeds)
    reference: str = ""         # what the point is judged against, in words
    ref_runs: list = field(default_factory=list)
    is_reference: bool = False  # the point is its own reference (its errors are zero by construction)


@dataclass
class Study:
    plan: Plan                  # the sweep engine's plan: every distinct run once
    points: list
    increment: float            # the case's mechanics.strain_increment [-]: the unit of the crack-initiation error


def parse_knobs(items, schema) -> dict:
    """accuracy.knobs items 'section.key=v1,v2,...' -> {key: [values]} (checked like sweep.over)."""
    knobs: dict = {}
    for item in items:
        spec = parse_over(item, schema)
        if len(spec) != 1:
            raise CaseError(f"accuracy.knobs item {item!r}: expected one 'section.key=v1,v2,...'")
        (key, values), = spec.items()
        if key == SEED_KEY:
            raise CaseError(f"accuracy.knobs: {SEED_KEY} is not a knob; the seeds of accuracy.seeded knobs are "
                            f"accuracy.seeds")
        if key.startswith("accuracy."):
            raise CaseError(f"accuracy.knobs: {key} cannot be a knob (it says how the study runs)")
        if key in knobs:
            raise CaseError(f"accuracy.knobs: {key} given twice")
        if len(values) < 2:
            raise CaseError(f"accuracy.knobs: {key} = {values!r}: needs two values at least (coarsest ... finest)")
        knobs[key] = values
    return knobs


def plan_study(case_ref: str, overrides=()) -> Study:
    """Validate the case, the knobs and every run's case before anything starts; one Run per distinct case."""
    overrides = split_overrides(overrides)
    base = load_case(case_ref, overrides)
    if base["scene"]["kind"] != "tensile":
        raise CaseError(f"scene.kind = {base['scene']['kind']!r}: make accuracy measures tensile tests, allowed "
                        f"value is 'tensile'")
    schema = load_schema()
    acc = base["accuracy"]
    knobs = parse_knobs(acc["knobs"], schema)
    for what in ("seeded", "finest_reference"):
        for key in acc[what]:
            section, _, name = key.partition(".")
            if name not in schema.get(section, {}):
                raise CaseError(f"accuracy.{what}: {key!r} is not a case key")
    only = acc["only"].split()
    for name in only:
        if name not in knobs:
            raise CaseError(f"accuracy.only = {acc['only']!r}: {name!r} is not a knob; the knobs of accuracy.knobs "
                            f"are {', '.join(knobs)}")
    chosen = list(dict.fromkeys(only)) or list(knobs)
    fixed = {parse_override(o)[0] for o in overrides}
    for key in chosen:
        if key in fixed:
            raise CaseError(f"{key}: both a knob (accuracy.knobs) and set (SET); give it in one of them, or "
                            f"leave it out with KNOBS")
        if key in acc["seeded"] and SEED_KEY in fixed:
            raise CaseError(f"{SEED_KEY}: set (SET) while the knob {key} runs over accuracy.seeds; set "
                            f"accuracy.seeds instead")
    root = result_dir(base) / "accuracy"
    registry: dict[str, Run] = {}
    names: set = set()
    base_hash = case_hash(base)
    short = [k.split(".", 1)[1] for k in chosen]
    tags = {k: s if short.count(s) == 1 else k.replace(".", "-") for s, k in zip(short, chosen)}

    def run_of(name: str, extra: list) -> Run:
        ov = overrides + extra
        case = load_case(case_ref, ov + [f"output.directory={json.dumps(str(root / name))}"])
        h = case_hash(case)
        name = "base" if h == base_hash else name           # the case as it is, whichever knob asks for it
        if h not in registry:
            if name in names:
                raise CaseError(f"accuracy.knobs: two runs would share the directory {name!r}; use distinct values")
            names.add(name)
            registry[h] = Run(name, dict(parse_override(e) for e in extra), ov, root / name, h, case_name=case.name)
        return registry[h]

    mono_applies = base["coupling"]["scheme"] == "partitioned" and base["mechanics"]["grain_model"] == "lumped"
    n0, box0 = base["geometry"]["n_grains"], base["geometry"]["box"]
    points = []
    for key in chosen:
        tag = tags[key]
        seeds = list(acc["seeds"]) if key in acc["seeded"] else [None]
        if not seeds:
            raise CaseError(f"accuracy.seeds = []: the seeded knob {key} needs a seed at least")

        def extras(value, seed, key=key):
            ex = [f"{key}={toml_value(value)}"]
            if key == GRAINS_KEY:
                scale = (value / n0) ** (1.0 / 3.0)
                ex.append(f"geometry.box={toml_value([float(b * scale) for b in box0])}")
            return ex + ([f"{SEED_KEY}={seed}"] if seed is not None else [])

        def name(value, seed, tag=tag):
            return f"{tag}-{_label(value)}" + (f"__seed-{seed}" if seed is not None else "")

        if mono_applies and key not in acc["finest_reference"]:
            ref_label = MONOLITHIC
            ref = [run_of("monolithic" + (f"__seed-{s}" if s is not None else ""),
                          [MONOLITHIC] + ([f"{SEED_KEY}={s}"] if s is not None else [])) for s in seeds]
        else:
            finest = knobs[key][-1]
            ref_label = f"{key}={toml_value(finest)} (finest)"
            ref = [run_of(name(finest, s), extras(finest, s)) for s in seeds]
        for value in knobs[key]:
            runs = [run_of(name(value, s), extras(value, s)) for s in seeds]
            points.append(Point(key, value, runs, ref_label, ref,
                                is_reference=[r.case_hash for r in runs] == [r.case_hash for r in ref]))
    p = Plan(base, case_ref, {k: knobs[k] for k in chosen}, list(registry.values()), root)
    return Study(p, points, base["mechanics"]["strain_increment"])


# ---------------------------------------------------------------------------------------------- errors
def read_history(run: Run) -> dict | None:
    """The run's history.h5 as arrays, None if it did not finish."""
    import h5py
    path = run.summary_path.parent / "history.h5"
    if run.status not in ("ok", "skipped") or not path.is_file():
        return None
    with h5py.File(path, "r") as f:
        return {k: f[k][:] for k in f}


def figures(h: dict) -> dict:
    """sigma_max [Pa], its strain, the crack-initiation strain (None: no tear) and the final strain of a history."""
    i = int(np.argmax(h["stress"]))
    torn = h["n_torn"] > 0
    return {"sigma_max": float(h["stress"][i]), "eps_sigma": float(h["strain"][i]),
            "init": float(h["strain"][np.argmax(torn)]) if torn.any() else None, "final": float(h["strain"][-1])}


def _jaccard(a: np.ndarray, b: np.ndarray) -> float | None:
    union = (a | b).sum()
    return float((a & b).sum() / union) if union else None


def _rel(a: float, b: float) -> float | None:
    return abs(a - b) / abs(b) if b != 0 else None


def own_figures(hs: list) -> dict:
    """A point's own figures from the histories of its finished runs (means over them; the sample std of
    sigma_max over two or more), without errors: for a row whose reference, or one of whose seeds, failed."""
    fs = [figures(h) for h in hs]
    init = [f["init"] for f in fs]
    return {"sigma_max_Pa": float(np.mean([f["sigma_max"] for f in fs])),
            "sigma_max_std_Pa": float(np.std([f["sigma_max"] for f in fs], ddof=1)) if len(fs) > 1 else None,
            "strain_at_sigma_max": float(np.mean([f["eps_sigma"] for f in fs])),
            "crack_initiation_strain": float(np.mean(init)) if None not in init else None,
            "final_strain": float(np.mean([f["final"] for f in fs]))}


def errors(hs: list, hr: list, increment: float) -> dict:
    """The errors of the histories ``hs`` (one per seed) against the reference histories ``hr`` (module
    docstring); means over the members of each list. Keys with None do not apply."""
    fs, fr = [figures(h) for h in hs], [figures(h) for h in hr]
    mean = lambda xs: float(np.mean(xs))  # noqa: E731
    out = own_figures(hs)
    sig_r, eps_r = mean([f["sigma_max"] for f in fr]), mean([f["eps_sigma"] for f in fr])
    out.update(sigma_max_rel_error=_rel(out["sigma_max_Pa"], sig_r),
               strain_at_sigma_max_rel_error=_rel(out["strain_at_sigma_max"], eps_r))
    init, init_r = [f["init"] for f in fs], [f["init"] for f in fr]
    notes = []
    if None in init or None in init_r:
        out["crack_initiation_error_increments"] = None
        notes.append("no tear in " + " and ".join(w for w, xs in (("the run", init), ("the reference", init_r))
                                                   if None in xs))
    else:
        out["crack_initiation_error_increments"] = abs(mean(init) - mean(init_r)) / increment
    # mean pressure at equal strain: on the reference's strains up to the last strain every run reached
    common = min(f["final"] for f in fs + fr)
    start = max(float(h["strain"][0]) for h in hs + hr)
    grid = hr[0]["strain"][(hr[0]["strain"] >= start - 1e-12) & (hr[0]["strain"] <= common + 1e-12)]
    if len(grid):
        p = np.mean([np.interp(grid, h["strain"], h["p_mean"]) for h in hs], axis=0)
        p_r = np.mean([np.interp(grid, h["strain"], h["p_mean"]) for h in hr], axis=0)
        defined = np.isfinite(p) & np.isfinite(p_r)       # the mean over intact channels: none once all are torn
        if not defined.all():
            notes.append(f"mean pressure undefined (no intact channel) at {int((~defined).sum())} of {len(grid)} strains")
        grid, p, p_r = grid[defined], p[defined], p_r[defined]
    if len(grid):
        rms, rms_r = float(np.sqrt(np.mean((p - p_r) ** 2))), float(np.sqrt(np.mean(p_r ** 2)))
        out["p_mean_rms_error_Pa"] = rms
        out["p_mean_rms_rel_error"] = rms / rms_r if rms_r > 0 else None
    else:
        out["p_mean_rms_error_Pa"] = out["p_mean_rms_rel_error"] = None
        notes.append("no common strain")
    # torn sets: only between runs of one microstructure (the same channels)
    out["torn_overlap"] = out["overlap_strain"] = None
    if len(hs) == 1 and len(hr) == 1 and "torn_channels" in hs[0] and "torn_channels" in hr[0] \
            and hs[0]["torn_channels"].shape[1:] == hr[0]["torn_channels"].shape[1:]:
        i = int(np.searchsorted(hs[0]["strain"], common + 1e-12) - 1)
        j = int(np.searchsorted(hr[0]["strain"], common + 1e-12) - 1)
        if i >= 0 and j >= 0:
            out["torn_overlap"] = _jaccard(hs[0]["torn_channels"][i].astype(bool), hr[0]["torn_channels"][j].astype(bool))
            out["overlap_strain"] = float(common)
            if out["torn_overlap"] is None:
                notes.append(f"no torn channel in either at strain {common:.4g}")
    elif len(hs) > 1:
        notes.append("torn sets of different microstructures are not compared")
    else:
        notes.append("different channel networks: torn sets not compared")
    out["note"] = "; ".join(notes)
    return out


def rows_of(study: Study) -> list[dict]:
    """One accuracy.csv row per knob value."""
    rows = []
    for pt in study.points:
        ok = [r for r in pt.runs if r.status in ("ok", "skipped")]
        ref_ok = [r for r in pt.ref_runs if r.status in ("ok", "skipped")]
        walls = [r.summary["wall_s"] for r in ok if _finite(r.summary.get("wall_s"))]
        ref_walls = [r.summary["wall_s"] for r in ref_ok if _finite(r.summary.get("wall_s"))]
        row = {k: None for k in FIELDS}
        row.update({"knob": pt.knob, "value": pt.value, "reference": pt.reference, "n_runs": len(pt.runs),
                    "n_ok": len(ok), "wall_s": float(np.mean(walls)) if walls else None,
                    "reference_wall_s": float(np.mean(ref_walls)) if ref_walls else None,
                    "end": "; ".join(sorted({str(r.summary.get("end")) for r in ok})) or None,
                    "runs": ";".join(r.name for r in pt.runs), "note": ""})
        for k in COST:
            vals = [r.summary[k] for r in ok if _finite(r.summary.get(k))]
            row[k] = float(np.mean(vals)) if vals else None
        if len(ok) < len(pt.runs) or len(ref_ok) < len(pt.ref_runs):
            # no errors; the figures of the runs that finished (n_ok of n_runs), so that a seeded point
            # still gives its mean and spread
            own = len(ok) < len(pt.runs)
            row["status"] = "failed" if own else "reference failed"
            row["note"] = "; ".join(f"{r.name}: {r.reason[:200]}" for r in (pt.runs if own else pt.ref_runs)
                                    if r.status == "failed")
            hs = [read_history(r) for r in ok]
            if hs and all(h is not None for h in hs):
                row.update(own_figures(hs))
        else:
            hs, hr = [read_history(r) for r in ok], [read_history(r) for r in ref_ok]
            if any(h is None for h in hs + hr):
                row.update(status="failed", note="a history.h5 is missing")
            else:
                row.update(errors(hs, hr, study.increment))
                row["status"] = "reference" if pt.is_reference else "ok"
        rows.append(row)
    for err, flag in (("sigma_max_rel_error", "pareto_sigma_max"), ("crack_initiation_error_increments", "pareto_crack")):
        idx = [i for i, r in enumerate(rows) if r["status"] == "ok" and _finite(r[err]) and _finite(r["wall_s"])]
        front = pareto_front([rows[i]["wall_s"] for i in idx], [rows[i][err] for i in idx])
        for i in idx:
            rows[i][flag] = False
        for k in front:
            rows[idx[k]][flag] = True
    return rows


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def pareto_front(cost, error) -> list[int]:
    """Indices of the points (cost_i, error_i) that no other point dominates (another with cost <= and
    error <= and one of them <), sorted by increasing cost (their errors then decrease). Of identical
    points one is kept."""
    order = sorted(range(len(cost)), key=lambda i: (cost[i], error[i]))
    front, best = [], math.inf
    for i in order:
        if error[i] < best:
            front.append(i)
            best = error[i]
    return front


# ---------------------------------------------------------------------------------------------- outputs
def write_csv(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in FIELDS})


def plot_pareto(path: Path, rows: list[dict], err: str, flag: str, ylabel: str, title: str, symlog: float = 0.0) -> None:
    """Error against wall time, one series per knob (its values in order), the Pareto front as a staircase.
    ``symlog`` > 0: the error axis is linear below it (errors of zero are drawn), logarithmic above."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 5))
    zero = []
    for knob in dict.fromkeys(r["knob"] for r in rows):
        pts = [r for r in rows if r["knob"] == knob and r["status"] == "ok" and _finite(r[err]) and _finite(r["wall_s"])]
        if not symlog:
            zero += [f"{knob}={r['value']}" for r in pts if r[err] == 0]
            pts = [r for r in pts if r[err] > 0]
        if not pts:
            continue
        line, = ax.plot([r["wall_s"] for r in pts], [r[err] for r in pts], "o-", ms=5, label=knob)
        for r in pts:
            ax.annotate(str(r["value"]), (r["wall_s"], r[err]), fontsize=7, textcoords="offset points", xytext=(4, 4),
                        color=line.get_color())
    front = sorted((r for r in rows if r[flag]), key=lambda r: r["wall_s"])
    front = [r for r in front if symlog or r[err] > 0]
    if front:
        xs, ys = [r["wall_s"] for r in front], [r[err] for r in front]
        ax.step(xs + [xs[-1] * 1.5], ys + [ys[-1]], where="post", color="k", lw=1, ls="--", label="Pareto front")
        ax.plot(xs, ys, "o", mfc="none", mec="k", ms=10)
    ax.set_xscale("log")
    if symlog:
        ax.set_yscale("symlog", linthresh=symlog)
        drawn = [r[err] for r in rows if r["status"] == "ok" and _finite(r[err])]
        ax.set_ylim(0, max([4 * symlog] + [2 * v for v in drawn]))
    else:
        ax.set_yscale("log")
    refs = sorted({f"{r['knob']}={r['value']} ({r['wall_s']:.0f} s)" for r in rows
                   if r["status"] == "reference" and _finite(r["wall_s"])})
    refs += sorted({f"{r['reference']} ({r['reference_wall_s']:.0f} s)" for r in rows
                    if r["reference"].startswith("coupling.scheme=monolithic") and _finite(r["reference_wall_s"])})
    refs = list(dict.fromkeys(refs))      # the monolithic run is both a knob's value and the others' judge
    foot = ["references (error 0 by construction, not drawn): " + ", ".join(refs)] if refs else []
    foot += ["error 0 (not drawn): " + ", ".join(zero)] if zero else []
    if foot:
        fig.text(0.01, 0.005, "\n".join(foot), fontsize=6, va="bottom", wrap=True)
    ax.set_xlabel("wall time of a run [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ax.lines:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout(rect=(0, 0.04 * len(foot), 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_study(case_ref: str, overrides=()) -> dict:
    """Plan, run what is not finished through the sweep engine, compute the errors, write the outputs."""
    t0 = time.perf_counter()
    study = plan_study(case_ref, overrides)
    p = study.plan
    p.root.mkdir(parents=True, exist_ok=True)
    with open(p.root / "accuracy.log", "a") as log:
        say = _sayer(log)
        say(f"accuracy {p.case.name}: {len(p.spec)} knobs, {len(study.points)} values, {len(p.runs)} distinct runs")
        out = execute(p, say)
        rows = rows_of(study)
        write_csv(p.root / "accuracy.csv", rows)
        name = p.case.name
        plot_pareto(p.root / "pareto.png", rows, "sigma_max_rel_error", "pareto_sigma_max",
                    r"relative error of $\sigma_{max}$ [-]", f"{name}: error of sigma_max against cost")
        plot_pareto(p.root / "pareto_crack.png", rows, "crack_initiation_error_increments", "pareto_crack",
                    "error of the crack-initiation strain [increments]",
                    f"{name}: error of crack initiation against cost", symlog=1.0)
        out.update(wall_s=time.perf_counter() - t0, knobs=list(p.spec), points=len(study.points),
                   strain_increment=study.increment)
        write_json(p.root / "accuracy.json", out)
        say(f"accuracy {name}: {out['ran']} run, {out['skipped']} finished earlier, {out['failed']} failed; "
            f"{out['wall_s']:.1f} s; wrote {p.root}/accuracy.csv, pareto.png, pareto_crack.png")
    return out


def main(case_ref: str, overrides=(), knobs=()) -> int:
    ov = split_overrides(overrides) + ([f"accuracy.only={json.dumps(' '.join(knobs))}"] if knobs else [])
    return report(lambda: run_study(case_ref, ov), "accuracy.csv and accuracy.log")
