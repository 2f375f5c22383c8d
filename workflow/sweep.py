"""Parameter sweeps and seed ensembles on Dask: ``make sweep CASE=<case> OVER="key=v1,v2 key2=v3,v4"``.

A sweep is the Cartesian product of the swept values; each member (a *run*) is a normal run of the case
(``python -m workflow run <case> --set <SET> <the run's values>``) in its own run directory
``results/<case>/sweep/<run>/`` (the run writes its usual folder ``<case>/`` inside, and ``run.out``
holds its terminal output). Runs are tasks on a dask.distributed cluster: a LocalCluster of
single-threaded worker processes on 127.0.0.1 by default, or the scheduler at ``sweep.scheduler``.

``geometry.seed`` is the replicate key: a *point* is one combination of the other swept keys, and its
runs over the seeds are aggregated per output y of ``sweep.outputs`` (a figure of summary.json) as

    n        = number of runs of the point that finished (status ok)
    n_peak_at_end = of those, the runs whose largest stress is their last increment's (strain_at_sigma_max =
               final_strain: the stress still rising when the test ended, sigma_max only a lower bound)
    y_mean   = (1/m) sum_i y_i                        over the m ok runs that report y
    y_std    = sqrt( sum_i (y_i - y_mean)^2 / (m-1) )  sample standard deviation (NaN for m < 2)

in the units of summary.json (Pa, strain [-]). Written under ``results/<case>/sweep/``: ``sweep.csv``
(one row per point: swept values except the seed, n, n_failed, n_peak_at_end, <y>_mean, <y>_std), ``points.csv`` (one
row per run: values, status, attempts, reason of a failure, wall times, outputs), ``paired.csv`` (with two
seeds or more: the step of each output between neighbouring values of the first swept key, paired by seed;
``paired_steps``), ``sweep.h5`` (per run a
group with the values, status, outputs and the run's whole history.h5), ``sweep.json`` (timings),
``sweep.log`` (a line per finished run) and the figure of ``sweep.figure`` (fig8.png, fig4.png, curves.png).

Resume: a run whose directory holds summary.json with ``status = "ok"`` and the ``case_hash`` of the same
resolved case (workflow.config.case_hash) is not run again. A failed run (non-zero exit, missing or
failed summary, a lost worker) is submitted again ``sweep.retries`` times, then recorded with its
reason (and sweep_failed.json in its directory, so that a later sweep of the same case does not run it
again unless ``sweep.rerun_failed``); a run that ended with its own verdict on the case (``VERDICTS``: a
guard, a coupling that could not be verified) is recorded at once, since it would fail the same way
again. A failure never stops the other runs. A run cut short by an interrupted
sweep has no such record and is run again.
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from .config import CaseError, case_hash, load_case, load_schema, parse_override
from .output import result_dir, write_json

SEED_KEY = "geometry.seed"          # the replicate key: aggregated over, not a coordinate of a point
RUN_OUT = "run.out"                 # a run's terminal output, in its run directory
LOOPBACK = "127.0.0.1"              # every socket of a LocalCluster listens here only
FAILED_MARK = "sweep_failed.json"   # in a run directory: the sweep gave the run up (case_hash, reason, attempts)
TAIL_CHARS = 300                    # characters of run.out quoted as the reason of a failure
# a run's own verdict on its case (summary.json's error starts with one): the same resolved case fails the
# same way again (the solvers are single-threaded and deterministic), so it is recorded, not retried
VERDICTS = ("RunFailed", "CouplingDiverged", "NoEquilibrium")


# ---------------------------------------------------------------------------------------------- spec
def split_values(text: str) -> list[str]:
    """``v1,v2,[a,b],"c,d"`` -> the values, splitting on commas outside brackets and quotes."""
    out, depth, quote, cur = [], 0, None, ""
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_over(text: str, schema: dict) -> dict[str, list]:
    """``"a.b=1,2 c.d=x,y"`` -> {"a.b": [1, 2], "c.d": ["x", "y"]}; keys checked against the schema."""
    spec: dict[str, list] = {}
    for item in text.split():
        if "=" not in item:
            raise CaseError(f"sweep.over item {item!r}: expected section.key=v1,v2,...")
        key, values = item.split("=", 1)
        section, _, name = key.partition(".")
        if section not in schema:
            raise CaseError(f"sweep.over: unknown section in {key!r}: allowed sections are {', '.join(schema)}")
        if name not in schema[section]:
            raise CaseError(f"sweep.over: unknown key {key}: allowed keys in [{section}] are "
                            f"{', '.join(schema[section])}")
        if section == "sweep" or key == "output.directory":
            raise CaseError(f"sweep.over: {key} cannot be swept (it says how and where the sweep runs)")
        if key in spec:
            raise CaseError(f"sweep.over: {key} given twice")
        vals = [parse_override(f"{key}={v}")[1] for v in split_values(values)]
        if any(v == "" for v in vals):
            raise CaseError(f"sweep.over: {key} = {values!r}: an empty value")
        if len(set(map(repr, vals))) != len(vals):
            raise CaseError(f"sweep.over: {key} = {values!r}: a value repeated")
        spec[key] = vals
    return spec


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ",".join(toml_value(x) for x in v) + "]"
    return repr(v)


def _label(v) -> str:
    text = "x".join(_label(x) for x in v) if isinstance(v, list) else (repr(v) if isinstance(v, float) else str(v))
    return re.sub(r"[^A-Za-z0-9.+-]", "", text)


@dataclass
class Run:
    name: str                      # directory name under results/<case>/sweep/
    values: dict                   # swept key -> value
    overrides: list                # SET + the run's values, as given to `workflow run --set`
    directory: Path
    case_hash: str
    status: str = "pending"        # pending, skipped (finished earlier), ok, failed
    attempts: int = 0
    reason: str = ""
    summary: dict = field(default_factory=dict)
    task_s: float = float("nan")   # wall time of the task on its worker (process start + run)
    worker: str = ""

    @property
    def summary_path(self) -> Path:
        return self.directory / self.case_name / "summary.json"

    case_name: str = ""


@dataclass
class Plan:
    case: object                   # the base case (SET applied)
    case_ref: str
    spec: dict
    runs: list
    root: Path                     # results/<case>/sweep


def plan(case_ref: str, over: str = "", overrides=()) -> Plan:
    """Validate everything (the base case, the swept keys, every run's case) before anything starts."""
    overrides = [o for item in overrides for o in item.split()]
    base = load_case(case_ref, overrides)
    schema = load_schema()
    spec = parse_over(base["sweep"]["over"], schema)
    spec.update(parse_over(over, schema))
    if not spec:
        raise CaseError(f"sweep.over = '': nothing to sweep; give OVER=\"section.key=v1,v2 ...\" or a [sweep] "
                        f"over in cases/{base.name}.toml")
    fixed = {parse_override(o)[0] for o in overrides}
    for key in spec:
        if key in fixed:
            raise CaseError(f"{key}: both swept (OVER) and set (SET); give it in one of them")
    keys = list(spec)
    short = [k.split(".", 1)[1] for k in keys]
    tags = [s if short.count(s) == 1 else k.replace(".", "-") for s, k in zip(short, keys)]
    if base["sweep"]["figure"] not in ("none", "curves") and len([k for k in keys if k != SEED_KEY]) < 1:
        raise CaseError(f"sweep.figure = {base['sweep']['figure']!r}: needs a swept key other than {SEED_KEY}")
    sw = base["sweep"]
    if sw["dashboard"]:
        host, _, port = sw["dashboard"].rpartition(":")
        if host not in (LOOPBACK, "localhost", "") or not port.isdigit():
            raise CaseError(f"sweep.dashboard = {sw['dashboard']!r}: expected {LOOPBACK}:PORT (the LocalCluster "
                            f"listens on the loopback interface only)")
    if sw["scheduler"] and not re.fullmatch(r"[a-z]+://[^:/\s]+:\d+", sw["scheduler"]):
        raise CaseError(f"sweep.scheduler = {sw['scheduler']!r}: expected a scheduler address like tcp://host:8786")
    need = {"fig8": "sigma_max_Pa", "fig4": "KSs2"}.get(base["sweep"]["figure"])
    if need and need not in base["sweep"]["outputs"]:
        raise CaseError(f"sweep.figure = {base['sweep']['figure']!r}: needs {need!r} in sweep.outputs")
    root = result_dir(base) / "sweep"
    runs, names = [], set()
    for combo in itertools.product(*(spec[k] for k in keys)):
        values = dict(zip(keys, combo))
        name = "__".join(f"{t}-{_label(v)}" for t, v in zip(tags, combo))
        if name in names:
            raise CaseError(f"sweep.over: two runs would share the directory {name!r}; use distinct values")
        names.add(name)
        directory = root / name
        point_ov = [f"{k}={toml_value(v)}" for k, v in values.items()]
        run_case = load_case(case_ref, overrides + point_ov + [f"output.directory={json.dumps(str(directory))}"])
        runs.append(Run(name, values, overrides + point_ov, directory, case_hash(run_case), case_name=run_case.name))
    return Plan(base, case_ref, spec, runs, root)


def finished_earlier(run: Run) -> dict | None:
    """The summary of an earlier finished run of the same resolved case, else None."""
    try:
        s = json.loads(run.summary_path.read_text())
    except (OSError, ValueError):
        return None
    return s if s.get("status") == "ok" and s.get("case_hash") == run.case_hash else None


def failed_earlier(run: Run) -> dict | None:
    """The record of an earlier sweep that gave this run up (after its retries) for the same case, else None."""
    try:
        m = json.loads((run.directory / FAILED_MARK).read_text())
    except (OSError, ValueError):
        return None
    return m if m.get("case_hash") == run.case_hash else None


# ---------------------------------------------------------------------------------------------- task
def _die_with_parent() -> list[str]:
    """Command prefix that sends the run SIGTERM when its worker dies (Linux PR_SET_PDEATHSIG through
    util-linux setpriv; without setpriv a run outlives a killed worker)."""
    return ["setpriv", "--pdeathsig", "TERM"] if shutil.which("setpriv") else []


def run_point(case_ref: str, overrides: list, directory: str, case_name: str) -> dict:
    """Dask task: one normal run of the case as a subprocess of the worker; returns its summary."""
    import socket
    t0 = time.perf_counter()
    root = Path(__file__).resolve().parent.parent          # this worker's checkout of the project
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    cmd = _die_with_parent() + [sys.executable, "-m", "workflow", "run", case_ref, "--set", *overrides,
           f"output.directory={json.dumps(str(d))}"]
    with open(d / RUN_OUT, "w") as fh:
        rc = subprocess.run(cmd, cwd=root, env=env, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL).returncode
    try:
        summary = json.loads((d / case_name / "summary.json").read_text())
    except (OSError, ValueError):
        summary = None
    tail = (d / RUN_OUT).read_text(errors="replace")[-TAIL_CHARS:] if rc else ""
    return {"returncode": rc, "summary": summary, "tail": tail, "task_s": time.perf_counter() - t0,
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def retryable(run: Run, result: dict) -> bool:
    """Whether a failed attempt is worth another: a lost worker, a crash, a kill, a solver that died or
    timed out (the machine's doing) are; a run that ended with its own verdict on the case (an error of
    VERDICTS in a summary.json of this case) is not."""
    s = result.get("summary") or {}
    return not (s.get("case_hash") == run.case_hash and s.get("status") == "failed"
                and str(s.get("error", "")).startswith(VERDICTS))


def judge(run: Run, result: dict) -> str:
    """'' if the run finished, else the reason it did not."""
    s = result.get("summary")
    if s is None:
        return f"exit {result['returncode']}, no summary.json: {result.get('tail', '').strip()[-TAIL_CHARS:]}"
    if s.get("case_hash") != run.case_hash:
        return (f"summary case_hash {s.get('case_hash')} != {run.case_hash}: the worker's checkout resolves "
                f"another case")
    if s.get("status") != "ok" or result["returncode"] != 0:
        return s.get("error") or f"exit {result['returncode']}, status {s.get('status')}"
    return ""


# ---------------------------------------------------------------------------------------------- engine
def open_client(case):
    """A dask Client: to sweep.scheduler if given, else to a LocalCluster on 127.0.0.1."""
    import logging
    from distributed import Client, LocalCluster
    sw = case["sweep"]
    if sw["scheduler"]:
        return Client(sw["scheduler"]), None

    n = sw["workers"] or len(os.sched_getaffinity(0))
    # Without a dashboard the scheduler still serves its small HTTP API (health, metrics): on a free
    # loopback port, not on 8787, so that sweeps of several users on one machine do not collide.
    extra = {} if sw["dashboard"] else {"scheduler_kwargs": {"dashboard_address": f"{LOOPBACK}:0"}}
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host=LOOPBACK,
                           dashboard_address=sw["dashboard"] or None, worker_dashboard_address=None,
                           silence_logs=logging.ERROR, **extra)
    return Client(cluster), cluster


def _fmt_outputs(summary: dict, outputs) -> str:
    parts = []
    for k in outputs:
        v = summary.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            parts.append(f"{k} {v:.4g}")
    return ", ".join(parts)


def run_sweep(case_ref: str, over: str = "", overrides=(), on_event=None) -> dict:
    """Plan, run what is not finished, aggregate. ``on_event(client)`` is called after each finished
    run while the cluster is up (tests watch the sockets with it). Returns sweep.json's content."""
    t0 = time.perf_counter()
    p = plan(case_ref, over, overrides)
    p.root.mkdir(parents=True, exist_ok=True)
    log = open(p.root / "sweep.log", "a")
    say = _sayer(log)
    say(f"sweep {p.case.name}: {len(p.runs)} runs over " + ", ".join(f"{k} ({len(v)})" for k, v in p.spec.items()))
    out = execute(p, say, on_event)
    sw = p.case["sweep"]
    rows = aggregate(p)
    write_tables(p, rows)
    write_h5(p)
    if sw["figure"] != "none":
        FIGURES[sw["figure"]](p, rows)
    out["wall_s"] = time.perf_counter() - t0
    write_json(p.root / "sweep.json", out)
    say(f"sweep {p.case.name}: {out['ran']} run, {out['skipped']} skipped, {out['failed']} failed; "
        f"{out['wall_s']:.1f} s; wrote {p.root}/sweep.csv, points.csv, sweep.h5")
    log.close()
    return out


def _sayer(log):
    from tqdm import tqdm

    def say(text):
        line = f"[{time.strftime('%H:%M:%S')}] {text}"
        log.write(line + "\n")
        log.flush()
        tqdm.write(line, file=sys.stderr)
    return say


def execute(p: Plan, say, on_event=None) -> dict:
    """The engine: run the plan's runs that are not finished (nor given up earlier) as Dask tasks, each
    a normal run in its own directory, retrying a failed one ``sweep.retries`` times; sets each Run's
    status, summary and times. ``say(line)`` logs. Returns the timings and counts of sweep.json (less
    the total wall time). Used by make sweep and by make accuracy (workflow/accuracy.py)."""
    from distributed import as_completed
    from tqdm import tqdm
    t0 = time.perf_counter()
    sw = p.case["sweep"]
    todo = []
    for r in p.runs:
        s = finished_earlier(r)
        m = None if s is not None or sw["rerun_failed"] else failed_earlier(r)
        if s is not None:
            r.status, r.summary = "skipped", s
        elif m is not None:
            r.status, r.reason, r.attempts = "failed", m["reason"], m["attempts"]
        else:
            todo.append(r)
    n_ok, n_bad = sum(r.status == "skipped" for r in p.runs), sum(r.status == "failed" for r in p.runs)
    if n_ok:
        say(f"{n_ok} runs finished earlier with the same case hash: not run again")
    if n_bad:
        say(f"{n_bad} runs failed in an earlier sweep with the same case hash: not run again "
            f"(sweep.rerun_failed = true runs them)")
    t_cluster = t_runs = 0.0
    n_workers = 0
    if todo:
        tc = time.perf_counter()
        client, cluster = open_client(p.case)
        try:
            info = client.scheduler_info().get("workers", {})
            n_workers, n_threads = len(info), sum(w.get("nthreads", 1) for w in info.values())
            t_cluster = time.perf_counter() - tc
            say(f"dask: {client.scheduler.address}, {n_workers} workers ({t_cluster:.1f} s to start)")
            tr = time.perf_counter()
            by_future = {}
            for r in todo:
                r.attempts = 1
                by_future[client.submit(run_point, p.case_ref, r.overrides, str(r.directory), r.case_name,
                                        pure=False)] = r
            ac = as_completed(list(by_future))
            done = failed = 0
            bar = tqdm(total=len(p.runs), initial=len(p.runs) - len(todo), desc="sweep", unit="run", file=sys.stderr)
            for fut in ac:
                r = by_future.pop(fut)
                try:
                    res = fut.result()
                    reason, again = judge(r, res), retryable(r, res)
                    r.task_s, r.worker, r.summary = res["task_s"], res["worker"], res["summary"] or {}
                except Exception as exc:          # the task itself died (a lost worker, ...)
                    reason, again = f"{type(exc).__name__}: {exc}", True
                fut.release()
                if reason and again and r.attempts <= sw["retries"]:
                    say(f"{r.name}: failed ({reason[:200]}); submitting again (attempt {r.attempts + 1})")
                    r.attempts += 1
                    nf = client.submit(run_point, p.case_ref, r.overrides, str(r.directory), r.case_name, pure=False)
                    by_future[nf] = r
                    ac.add(nf)
                    continue
                r.status, r.reason = ("failed", reason) if reason else ("ok", "")
                if reason:
                    write_json(r.directory / FAILED_MARK, {"case_hash": r.case_hash, "reason": reason,
                                                           "attempts": r.attempts})
                else:
                    (r.directory / FAILED_MARK).unlink(missing_ok=True)
                done += not reason
                failed += bool(reason)
                wall = r.summary.get("wall_s", float("nan"))
                say(f"{r.name}: {r.status}" + (f" ({reason[:300]})" if reason else
                                                f": {_fmt_outputs(r.summary, sw['outputs'])}; run {wall:.1f} s")
                    + f", task {r.task_s:.1f} s on {r.worker}, attempt {r.attempts}")
                running = min(sum(len(v) for v in client.processing().values()), len(by_future),
                              n_threads or len(by_future))
                bar.set_postfix(done=done, failed=failed, running=running)
                bar.update(1)
                if on_event is not None:
                    on_event(client)
            bar.close()
            t_runs = time.perf_counter() - tr
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return {"case": p.case.name, "runs": len(p.runs), "ran": len(todo), "skipped": len(p.runs) - len(todo),
            "ok": sum(r.status in ("ok", "skipped") for r in p.runs), "failed": sum(r.status == "failed" for r in p.runs),
            "workers": n_workers, "scheduler": sw["scheduler"] or "LocalCluster 127.0.0.1",
            "cluster_start_s": t_cluster, "runs_wall_s": t_runs, "wall_s": time.perf_counter() - t0,
            "task_s_sum": sum(r.task_s for r in todo if math.isfinite(r.task_s)),
            "run_wall_s_sum": sum(r.summary.get("wall_s", 0.0) for r in todo if r.summary)}


# ---------------------------------------------------------------------------------------------- tables
def _number(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _peak_at_end(summary: dict) -> bool:
    """The run's largest stress is its last increment's (no peak before the test ended)."""
    at, end = _number(summary.get("strain_at_sigma_max")), _number(summary.get("final_strain"))
    return at is not None and end is not None and at >= end - 1e-12


def aggregate(p: Plan) -> list[dict]:
    keys = [k for k in p.spec if k != SEED_KEY]
    groups: dict = {}
    for r in p.runs:
        groups.setdefault(tuple(toml_value(r.values[k]) for k in keys), []).append(r)
    rows = []
    for members in groups.values():
        row = {k: members[0].values[k] for k in keys}
        ok = [r for r in members if r.status in ("ok", "skipped")]
        row["n"], row["n_failed"] = len(ok), sum(r.status == "failed" for r in members)
        # runs whose stress was still at its maximum at the end of the test: sigma_max is then a lower bound
        row["n_peak_at_end"] = sum(1 for r in ok if _peak_at_end(r.summary))
        for y in p.case["sweep"]["outputs"]:
            vals = [v for v in (_number(r.summary.get(y)) for r in ok) if v is not None]
            m = sum(vals) / len(vals) if vals else float("nan")
            row[f"{y}_mean"] = m
            row[f"{y}_std"] = (math.sqrt(sum((v - m) ** 2 for v in vals) / (len(vals) - 1)) if len(vals) > 1
                               else float("nan"))
        rows.append(row)
    return rows


def paired_steps(runs, spec: dict, outputs) -> list[dict]:
    """The step of each output between neighbouring values of the first non-seed key, paired by seed.

    For a series (one combination of the other non-seed keys), neighbours x_j < x_{j+1} and an output y,
    over the seeds s whose runs of both values finished and report y:

        d_s = y(x_{j+1}, s) - y(x_j, s),   d_mean = (1/m) sum_s d_s,   d_std = sample std of the d_s,
        ratio = |d_mean| / d_std            (NaN for m < 2 or d_std = 0)

    plus n_up / n_down (the seeds whose d_s is > 0 / < 0). The same microstructure at both values takes the
    RVE's spread out of the step: a step is resolved when every seed moves the same way (the trend of
    Fig. 8 against the spread of its points). Empty without a seed axis of at least two seeds."""
    keys = [k for k in spec if k != SEED_KEY]
    if not keys or len(spec.get(SEED_KEY, [])) < 2:
        return []
    x, others = keys[0], keys[1:]
    table: dict = {}
    for r in runs:
        if r.status in ("ok", "skipped"):
            table[(tuple(toml_value(r.values[k]) for k in others), r.values[x], r.values[SEED_KEY])] = r.summary
    rows = []
    for other in sorted({k[0] for k in table}):
        xs = sorted({k[1] for k in table if k[0] == other})
        for a, b in zip(xs, xs[1:]):
            for y in outputs:
                d = []
                for seed in spec[SEED_KEY]:
                    ya = _number(table.get((other, a, seed), {}).get(y))
                    yb = _number(table.get((other, b, seed), {}).get(y))
                    if ya is not None and yb is not None:
                        d.append(yb - ya)
                m = sum(d) / len(d) if d else float("nan")
                sd = math.sqrt(sum((v - m) ** 2 for v in d) / (len(d) - 1)) if len(d) > 1 else float("nan")
                rows.append({**dict(zip(others, other)), "from": a, "to": b, "output": y, "n_seeds": len(d),
                             "step_mean": m, "step_std": sd, "n_up": sum(v > 0 for v in d),
                             "n_down": sum(v < 0 for v in d),
                             "ratio": abs(m) / sd if d and sd > 0 else float("nan")})
    return rows


def write_tables(p: Plan, rows: list[dict]) -> None:
    outputs = p.case["sweep"]["outputs"]
    with open(p.root / "sweep.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    extra = ["end", "wall_s"]
    fields = (["run"] + list(p.spec) + ["status", "attempts", "reason", "task_s", "worker", "case_hash"]
              + outputs + [e for e in extra if e not in outputs])
    with open(p.root / "points.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in p.runs:
            row = {"run": r.name, **r.values, "status": "ok" if r.status == "skipped" else r.status,
                   "attempts": r.attempts, "reason": r.reason, "task_s": r.task_s, "worker": r.worker,
                   "case_hash": r.case_hash}
            row.update({k: r.summary.get(k) for k in fields if k in outputs or k in extra})
            w.writerow(row)
    steps = paired_steps(p.runs, p.spec, outputs)
    if steps:
        with open(p.root / "paired.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(steps[0]))
            w.writeheader()
            w.writerows(steps)


def write_h5(p: Plan) -> None:
    import h5py
    import numpy as np
    with h5py.File(p.root / "sweep.h5", "w") as f:
        f.attrs["case"] = p.case.name
        f.attrs["swept_keys"] = list(p.spec)
        for r in p.runs:
            g = f.create_group(f"runs/{r.name}")
            for k, v in r.values.items():
                g.attrs[k] = v
            g.attrs["status"] = "ok" if r.status == "skipped" else r.status
            g.attrs["reason"] = r.reason
            g.attrs["attempts"] = r.attempts
            g.attrs["case_hash"] = r.case_hash
            for k, v in r.summary.items():
                if _number(v) is not None or isinstance(v, str):
                    g.attrs[f"summary.{k}"] = v
            hist = r.summary_path.parent / "history.h5"
            if hist.is_file():
                with h5py.File(hist, "r") as src:
                    h = g.create_group("history")
                    for name in src:
                        src.copy(src[name], h, name=name)
                    for k, v in src.attrs.items():
                        h.attrs[k] = v
        f.attrs["n_runs"] = np.int64(len(p.runs))


# ---------------------------------------------------------------------------------------------- figures
def _series(p: Plan, rows: list[dict]):
    """(x key, [(label, rows sorted by x)]): one series per combination of the other non-seed keys."""
    keys = [k for k in p.spec if k != SEED_KEY]
    x = keys[0]
    others = keys[1:]
    series: dict = {}
    for row in rows:
        series.setdefault(", ".join(f"{k} = {row[k]}" for k in others), []).append(row)
    return x, [(lab, sorted(rs, key=lambda r: r[x])) for lab, rs in series.items()]


def _fig8(p: Plan, rows: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .output import finish_plot
    x, series = _series(p, rows)
    seeds = len(p.spec.get(SEED_KEY, [p.case["geometry"]["seed"]]))
    fig, ax = plt.subplots(figsize=(6, 4.2))
    for lab, rs in series:
        ax.errorbar([r[x] for r in rs], [r["sigma_max_Pa_mean"] / 1e6 for r in rs],
                    yerr=[0.0 if math.isnan(r["sigma_max_Pa_std"]) else r["sigma_max_Pa_std"] / 1e6 for r in rs],
                    fmt="o-", capsize=3, label=(lab + "; " if lab else "") +
                    f"{p.case['geometry']['n_grains']} grains, mean +- std, {seeds} seeds (n/runs)")
        for r in rs:                      # runs that finished / runs of the point (failed ones: points.csv)
            if r["n"]:
                rising = (f", {r['n_peak_at_end']} still rising at the end (a lower bound)" if r["n_peak_at_end"]
                          else "")
                ax.annotate(f"{r['n']}/{r['n'] + r['n_failed']}{rising}", (r[x], r["sigma_max_Pa_mean"] / 1e6),
                            fontsize=7, textcoords="offset points", xytext=(5, -10))
        lost = [r[x] for r in rs if not r["n"]]
        if lost:
            ax.annotate("no run finished at " + ", ".join(f"{v:g}" for v in lost), (0.02, 0.02),
                        xycoords="axes fraction", fontsize=7)
    finish_plot(fig, ax, p.root / "fig8.png", "solid fraction $g_s$" if x.endswith("target_gs") else x,
                r"$\sigma_{max}$ [MPa]", f"Tensile strength, strain rate {p.case['mechanics']['strain_rate']:g} /s (Fig. 8)")


def _fig4(p: Plan, rows: list[dict]) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    x, series = _series(p, rows)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    from .scenes.permeability import carman_kozeny
    g = np.linspace(0.3, 0.99, 200)
    ax.semilogy(g, carman_kozeny(g), "k-", label="Carman-Kozeny $(1-g_s)^3/5$")
    for lab, rs in series:
        ax.errorbar([r[x] for r in rs], [r["KSs2_mean"] for r in rs],
                    yerr=[0.0 if math.isnan(r["KSs2_std"]) else r["KSs2_std"] for r in rs], fmt="o", capsize=3,
                    label=(lab + "; " if lab else "") + f"FFM ({p.case['flow']['solver']}), "
                    f"{p.case['geometry']['n_grains']} grains")
    ax.set_xlabel("solid fraction $g_s$" if x.endswith("target_gs") else x)
    ax.set_ylabel(r"$\mathcal{K} S_s^2$")
    ax.set_title("Normalised permeability (Fig. 4)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(p.root / "fig4.png", dpi=120)
    plt.close(fig)


def _curves(p: Plan, rows: list[dict]) -> None:
    """curves.png: the stress and the mean liquid pressure against strain of every finished run, one colour
    per point (the swept values other than the seed), one line per seed; a dot at each run's first tear."""
    import h5py
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    keys = [k for k in p.spec if k != SEED_KEY]
    points: dict = {}
    for r in p.runs:
        points.setdefault(tuple(r.values.get(k) for k in keys), []).append(r)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (vals, runs) in enumerate(points.items()):
        c = colours[i % len(colours)]
        label = ", ".join(f"{k.split('.')[-1]} = {v}" for k, v in zip(keys, vals)) or p.case.name
        drawn = 0
        for r in runs:
            hist = r.summary_path.parent / "history.h5"
            if r.status not in ("ok", "skipped") or not hist.is_file():
                continue
            with h5py.File(hist, "r") as f:
                eps, sig, pm, n_torn = f["strain"][:], f["stress"][:] / 1e6, f["p_mean"][:] / 1e6, f["n_torn"][:]
            ax.plot(eps, sig, "-", color=c, lw=1.2, label=label if not drawn else None)
            bx.plot(eps, pm - p.case["material"]["p_a"] / 1e6, "-", color=c, lw=1.2)
            first = np.nonzero(n_torn > 0)[0]
            if len(first):
                ax.plot(eps[first[0]], sig[first[0]], "o", color=c, ms=4)
            drawn += 1
    seeds = len(p.spec.get(SEED_KEY, [p.case["geometry"]["seed"]]))
    ax.set_xlabel("strain [-]")
    ax.set_ylabel("stress [MPa]")
    ax.set_title(f"{p.case.name}: every run ({seeds} seed(s) per point; dot = first tear)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    bx.set_xlabel("strain [-]")
    bx.set_ylabel("mean liquid pressure - p_a [MPa]")
    bx.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(p.root / "curves.png", dpi=120)
    plt.close(fig)


FIGURES = {"fig8": _fig8, "fig4": _fig4, "curves": _curves}


def report(study, where: str) -> int:
    """Exit status of a many-run command: run ``study()`` (a dict with ``runs`` and ``failed``); 2 with one
    line for a bad case, else 0, with a warning naming ``where`` the failures are told."""
    try:
        out = study()
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if out["failed"]:
        print(f"warning: {out['failed']} of {out['runs']} runs failed; {where} say why", file=sys.stderr)
    return 0


def main(case_ref: str, over: str = "", overrides=()) -> int:
    return report(lambda: run_sweep(case_ref, over, overrides), "points.csv and sweep.log")
