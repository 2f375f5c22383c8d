"""Tensile test of the semi-solid RVE (paper section 3, Figs. 5-7) and the suction check.

Kinds:
- ``tensile``: the pulled face moves at strain_rate * L; with effects.flow the channel pressure comes
  from the coupled flow solve (all faces closed for the flow in the paper's test), with
  effects.failure the capillary rule tears channels open to the air; with effects.solidification the
  temperature falls at solidification.cooling_rate during the pull and the widths close with it
  (adapters/coupling/solidifying.py; effects.shrinkage adds the 2 beta v* source). A dry test (no flow) never
  starts FreeFEM: channels carry p_a.
- ``suction``: the same loading under a uniform imposed liquid pressure on every channel and no flow;
  the stress on the pulled face must be -p (verification of the pressure-force coupling).
Stress = reaction of the pulled face support / face area [Pa], tension positive; strain = u / L.
The test ends at bulk fracture (workflow/scenes/fracture.py): the stress has fallen below
failure.fracture_stress_fraction * sigma_max after the maximum, or unstable crack growth (an increment
that fails after all halvings with the grains losing equilibrium once tearing has begun past the
maximum); else at mechanics.max_strain. This module drives the loop; workflow/scenes/recorder.py keeps
the history, the fields, the figures and the summary.
"""
from __future__ import annotations

import time

import numpy as np

from adapters.coupling import CouplingDiverged
from adapters.mechanics import increment_time

from .. import checkpoint
from ..guards import check_increment
from ..rundir import raise_if_interrupted
from .fracture import FractureCriterion
from .recorder import TensileRecorder


def run(ctx) -> dict:
    case, out, log = ctx.case, ctx.out, ctx.log
    kind = case["scene"]["kind"]
    mech_cfg = case["mechanics"]
    monolithic = ctx.modules.monolithic and case["effects"]["flow"]
    imposed = mech_cfg["imposed_pressure"] if kind == "suction" else None
    loop = ctx.modules.loop(imposed)
    mech = loop.mech
    scene = mech.scene
    failure = ctx.modules.failure()
    face = scene.pulled_face
    rate = mech_cfg["strain_rate"]
    dt0 = increment_time(case.settings.mechanics)
    strain = 0.0
    fracture = FractureCriterion(kind, case["failure"]["fracture_stress_fraction"], monolithic,
                                 case["failure"]["mechanism_ratio"], case["failure"]["unstable_stress_fraction"])
    from tqdm import tqdm
    bar = tqdm(total=mech_cfg["max_strain"], unit="strain", bar_format="{l_bar}{bar}| {n:.4f}/{total:.4f} {postfix}",
               disable=None)
    record = TensileRecorder(out, case, ctx.ms, mech, loop)
    res = None
    every = case["output"]["checkpoint_every"]
    diagonal = float(np.linalg.norm(case["geometry"]["box"]))

    def scene_state():          # what a checkpoint keeps of the running figures
        kept = record.state()
        return {"strain": strain, "sigma_max": fracture.sigma_max, "eps_at_max": fracture.eps_at_max,
                "init_strain": record.init_strain, "ke_ratio": kept["ke_ratio"], "unstable": fracture.unstable,
                **{k: kept[k] for k in ("tear_increment", "vm_hist", "torn_hist", "reg", "rows")},
                "res": checkpoint.result_to_dict(res)}

    if ctx.restart is not None:
        s = ctx.restart.apply(loop, mech)
        strain, fracture.sigma_max, fracture.eps_at_max = s["strain"], s["sigma_max"], s["eps_at_max"]
        fracture.unstable = s["unstable"]
        record.restore(s)
        res = checkpoint.result_from_dict(s["res"])
        bar.update(strain)

    try:
        while strain < mech_cfg["max_strain"] - 1e-12:
            raise_if_interrupted()             # a SIGTERM whose exception was swallowed still ends the run
            dt = min(dt0, (mech_cfg["max_strain"] - strain) / rate)
            t_step = time.perf_counter()
            try:
                res = loop.step(dt)
            except CouplingDiverged as exc:
                static = (lambda: static_check(case, ctx.ms, scene, loop, res, strain / rate + dt)) if res else None
                if fracture.unstable_growth(exc, loop.torn.any(), record.rows[-1]["stress"] if record.rows else None,
                                            static):
                    log.say(f"unstable crack growth at strain {strain:.4f} ({int(loop.torn.sum())} torn; "
                            f"{exc.tears} more counted in the failed increment, not kept): {exc}; the run ends here"
                            + (f" (static reference: mechanism ratio {fracture.static_ratio:.3g})"
                               if fracture.static_ratio is not None else ""))
                    break
                if fracture.static_ratio is not None:
                    raise CouplingDiverged(f"{exc}; not unstable crack growth: the static reference mechanics holds "
                                           f"with this torn set (mechanism ratio {fracture.static_ratio:.3g} <= "
                                           f"failure.mechanism_ratio = {case['failure']['mechanism_ratio']:g})",
                                           exc.tears, exc.reason) from None
                raise
            st = res.state
            strain = st.time * rate
            sigma = st.stress(scene, face)
            pcm = failure.cavitation_pressure_max(0.5 * loop.width, loop.torn) if failure else float("nan")
            ratio = record.record(res, strain, sigma, pcm, time.perf_counter() - t_step)
            fracture.observe(strain, sigma)
            record.flush()
            ctx.progress(increments=len(record.rows), final_strain=strain)
            check_increment(case, strain, sigma, res, ratio, diagonal)     # RunFailed: meaningless from here
            bar.set_postfix_str(f"stress {sigma / 1e6:7.3f} MPa, it {res.iterations}, torn {int(res.torn.sum())}")
            if len(record.rows) % 10 == 0 or res.new_tears or res.halvings:
                log.say(f"strain {strain:.4f}: stress {sigma / 1e6:.3f} MPa, mean p {record.rows[-1]['p_mean'] / 1e6:.3f} MPa, "
                        f"{int(res.torn.sum())} torn (+{res.new_tears}), {res.iterations} iterations, {res.halvings} halvings"
                        + "".join(f"; halved: {msg[:200]}" for _, msg in res.halved_because))
            bar.update(strain - bar.n)
            record.fields(res, sigma)
            if fracture.fractured(strain, sigma):
                break
            if every and len(record.rows) % every == 0:
                checkpoint.write(out, len(record.rows), case, loop, mech, scene_state(), log)
    finally:
        bar.close()
        record.flush()
    record.finish(res)
    summary = record.summary(strain, fracture, imposed, monolithic, failure, int(loop.torn.sum()))
    if not summary["quasi_static"]:
        log.say(f"warning: kinetic/elastic energy reached {summary['kinetic_to_elastic_max']:.3g} > "
                f"mechanics.ke_ratio_max = {mech_cfg['ke_ratio_max']:g}: not quasi-static")
    return summary


def static_check(case, ms, scene, loop, res, t_end: float) -> float:
    """The static reference mechanics' mechanism ratio (adapters.mechanics.reference.mechanism_ratio) with
    the loop's torn set and the pressures the mechanics carried in the last accepted increment ``res``,
    at time t_end [s]: the check that a partitioned run's lost equilibrium is the physics'."""
    from adapters.mechanics import make_reference
    from adapters.mechanics.reference import mechanism_ratio
    s = case.settings
    ref = make_reference(s.mechanics, s.material, s.geometry.box, ms, s.effects.viscoplasticity, scene=scene)
    if getattr(loop, "solid", None) is not None:
        ref.set_half_width(loop.solid.end.half_width)     # the gaps the failed increment solidified to
    return mechanism_ratio(ref, loop.torn, res.p_mech, t_end)

