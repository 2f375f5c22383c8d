"""Tensile test of the semi-solid RVE (paper section 3, Figs. 5-7) and the suction check.

Kinds:
- ``tensile``: the pulled face moves at strain_rate * L; with effects.flow the channel pressure comes
  from the coupled flow solve (all faces closed for the flow in the paper's test), with
  effects.failure the capillary rule tears channels open to the air. A dry test (no flow) never
  starts FreeFEM: channels carry p_a.
- ``suction``: the same loading under a uniform imposed liquid pressure on every channel and no flow;
  the stress on the pulled face must be -p (verification of the pressure-force coupling).
Stress = reaction of the pulled face support / face area [Pa], tension positive; strain = u / L.
The test ends at bulk fracture: the stress has fallen below failure.fracture_stress_fraction *
sigma_max after the maximum, or unstable crack growth (an increment that fails after all halvings
with a large tear cascade, or with the grains losing equilibrium once tearing has begun past the
maximum); else at mechanics.max_strain.
"""
from __future__ import annotations

import numpy as np

from adapters.coupling import CouplingDiverged
from adapters.mechanics import increment_time

from .. import checkpoint
from ..guards import check_increment
from ..output import box_axes, finish_plot
from ..timeseries import TensileSeries


def run(ctx) -> dict:
    case, ms, out, log = ctx.case, ctx.ms, ctx.out, ctx.log
    kind = case["scene"]["kind"]
    mech_cfg = case["mechanics"]
    monolithic = ctx.modules.monolithic and case["effects"]["flow"]
    imposed = mech_cfg["imposed_pressure"] if kind == "suction" else None
    loop = ctx.modules.loop(imposed)
    mech = loop.mech
    scene = mech.scene
    failure = ctx.modules.failure()
    reg = []
    face = scene.pulled_face
    rate = mech_cfg["strain_rate"]
    dt0 = increment_time(case.settings.mechanics)
    hist = History()
    strain, sigma_max, eps_at_max, init_strain = 0.0, -np.inf, 0.0, None
    ke_ratio = []
    fracture_frac = case["failure"]["fracture_stress_fraction"]
    from tqdm import tqdm
    bar = tqdm(total=mech_cfg["max_strain"], unit="strain", bar_format="{l_bar}{bar}| {n:.4f}/{total:.4f} {postfix}",
               disable=None)
    status = "max_strain"
    unstable = 0
    tear_increment = np.full(len(ms.channels.half_width), -1)
    vm_hist, torn_hist = [], []
    series = TensileSeries(out, ms, mech, loop, case)    # channels.xdmf, grains.xdmf, view.py
    res = None
    every = case["output"]["checkpoint_every"]
    diagonal = float(np.linalg.norm(case["geometry"]["box"]))

    def scene_state():          # what a checkpoint keeps of this function's running figures
        return {"strain": strain, "sigma_max": sigma_max, "eps_at_max": eps_at_max, "init_strain": init_strain,
                "ke_ratio": ke_ratio, "unstable": unstable, "tear_increment": tear_increment, "vm_hist": vm_hist,
                "torn_hist": torn_hist, "reg": reg, "rows": hist.rows,
                "res": checkpoint.result_to_dict(res)}

    if ctx.restart is not None:
        s = ctx.restart.apply(loop, mech)
        strain, sigma_max, eps_at_max, init_strain = s["strain"], s["sigma_max"], s["eps_at_max"], s["init_strain"]
        ke_ratio, unstable, tear_increment = list(s["ke_ratio"]), s["unstable"], np.asarray(s["tear_increment"])
        vm_hist, torn_hist = list(s["vm_hist"]), [np.asarray(t, bool) for t in s["torn_hist"]]
        reg, hist.rows = list(s["reg"]), s["rows"]
        res = checkpoint.result_from_dict(s["res"])
        bar.update(strain)

    def flush():                # history.h5 after every increment (atomic: temporary file, then rename)
        extra = {"tear_increment": tear_increment}
        if vm_hist:
            extra["grain_von_mises_Pa"] = np.array(vm_hist)
            extra["torn_channels"] = np.array(torn_hist)
        tmp = out / ".history.h5.tmp"
        hist.write(tmp, **extra)
        if tmp.exists():
            tmp.replace(out / "history.h5")

    try:
        while strain < mech_cfg["max_strain"] - 1e-12:
            dt = min(dt0, (mech_cfg["max_strain"] - strain) / rate)
            try:
                res = loop.step(dt)
            except CouplingDiverged as exc:
                # unstable crack growth ends the test: the grains losing static equilibrium once tearing has
                # begun and the stress is past its maximum (the quasi-static solution no longer exists; the
                # monolithic Newton failing there is the same loss). Tears counted inside the failed
                # increment are never reported: they were not verified.
                lost = ((exc.reason == "equilibrium" or monolithic) and loop.torn.any()
                        and hist.rows and hist.rows[-1]["stress"] < 0.8 * sigma_max)
                if kind == "tensile" and sigma_max > 0 and lost:
                    status = "fractured (unstable crack growth)"
                    log.say(f"unstable crack growth at strain {strain:.4f} ({int(loop.torn.sum())} torn; "
                            f"{exc.tears} more counted in the failed increment, not kept): {exc}; the run ends here")
                    unstable = exc.tears
                    break
                raise
            st = res.state
            strain = st.time * rate
            sigma = st.stress(scene, face)
            if mech.last_regularisation is not None:
                reg.append(mech.last_regularisation)
            ratio = st.kinetic_state / st.elastic if st.elastic > 0 else 0.0
            ke_ratio.append(ratio)
            pcm = failure.cavitation_pressure_max(0.5 * loop.width, loop.torn) if failure else float("nan")
            hist.add(strain=strain, stress=sigma, p_mean=_mean(res.p_channel, ~res.torn), p_min=_min(res.p_channel, ~res.torn),
                     p_c_max=pcm, n_torn=int(res.torn.sum()), iterations=res.iterations, halvings=res.halvings,
                     kinetic=st.kinetic_max, elastic=st.elastic, stress_y=st.stress(scene, 3) if mech_cfg["bc_y_max"] != "free" else np.nan,
                     residuals=res.residuals, max_overlap=float(st.overlap.max()) if len(st.overlap) else 0.0,
                     volume_residual=res.volume_residual, verified=float(res.verified), pinned=float(res.pinned))
            tear_increment[res.torn & (tear_increment < 0)] = len(hist.rows) - 1
            vm_hist.append(mech.grain_von_mises(st, res.p_mech))
            torn_hist.append(res.torn.copy())
            if res.torn.any() and init_strain is None:
                init_strain = strain
            if sigma > sigma_max:
                sigma_max, eps_at_max = sigma, strain
            flush()
            ctx.progress(increments=len(hist.rows), final_strain=strain)
            check_increment(case, strain, sigma, res, ratio, diagonal)     # RunFailed: meaningless from here
            bar.set_postfix_str(f"stress {sigma / 1e6:7.3f} MPa, it {res.iterations}, torn {int(res.torn.sum())}")
            if len(hist.rows) % 10 == 0 or res.new_tears or res.halvings:
                log.say(f"strain {strain:.4f}: stress {sigma / 1e6:.3f} MPa, mean p {hist.rows[-1]['p_mean'] / 1e6:.3f} MPa, "
                        f"{int(res.torn.sum())} torn (+{res.new_tears}), {res.iterations} iterations, {res.halvings} halvings")
            bar.update(strain - bar.n)
            series.increment(res, vm_hist[-1], sigma)
            if kind == "tensile" and sigma_max > 0 and sigma < fracture_frac * sigma_max and strain > eps_at_max:
                status = "fractured (stress below fracture_stress_fraction of sigma_max)"
                break
            if every and len(hist.rows) % every == 0:
                checkpoint.write(out, len(hist.rows), case, loop, mech, scene_state(), log)
    finally:
        bar.close()
        flush()
    if vm_hist:
        series.finish(res, vm_hist[-1])
    if case["output"]["png"]:
        hist.plots(out, case, init_strain)
        if kind == "tensile" and vm_hist:
            _fig7(out, ms, hist, np.array(vm_hist), np.array(torn_hist), case)
    summary = {
        "grain_model": mech_cfg["grain_model"],
        "strain_rate": rate,
        "increments": len(hist.rows),
        "final_strain": strain,
        "stress_xx_Pa": hist.rows[-1]["stress"],
        "sigma_max_Pa": sigma_max,
        "strain_at_sigma_max": eps_at_max,
        "kinetic_to_elastic_max": float(max(ke_ratio)) if ke_ratio else 0.0,
        "kinetic_to_elastic_limit": mech_cfg["ke_ratio_max"],
        "quasi_static": bool(max(ke_ratio) <= mech_cfg["ke_ratio_max"]) if ke_ratio else True,
        "max_overlap_over_h": float(max(r["max_overlap"] for r in hist.rows) / ms.channels.half_width.mean()),
        "end": status,
        "tears_in_unstable_increment": unstable,
        "dem_steps_per_increment": mech_cfg["steps_per_increment"],
        "halvings": int(sum(r["halvings"] for r in hist.rows)),
        "unconverged_increments": int(sum(1 for r in hist.rows if not r["verified"])),
        "volume_residual_max": float(max((r["volume_residual"] for r in hist.rows), default=0.0)),
        "pinned_increments": int(sum(1 for r in hist.rows if r["pinned"])),
    }
    if kind == "suction":
        summary["imposed_pressure_Pa"] = imposed
        summary["stress_over_minus_p"] = hist.rows[-1]["stress"] / (-imposed)
    if reg:
        summary["regularisation"] = mech_cfg["regularisation"]
        summary["regularisation_force_ratio_max"] = float(max(reg))
    if case["effects"]["flow"]:
        its = [r["iterations"] for r in hist.rows]
        summary.update({
            "coupling_iterations_mean": float(np.mean(its)), "coupling_iterations_max": int(np.max(its)),
            "scheme": case["coupling"]["scheme"],
            "acceleration": case["coupling"]["acceleration"] if not monolithic else None, "p_min_Pa": float(np.nanmin([r["p_min"] for r in hist.rows])),
        })
    if failure is not None:
        summary["crack_initiation_strain"] = init_strain
        summary["n_torn_channels"] = int(loop.torn.sum())
    if not summary["quasi_static"]:
        log.say(f"warning: kinetic/elastic energy reached {summary['kinetic_to_elastic_max']:.3g} > "
                f"mechanics.ke_ratio_max = {mech_cfg['ke_ratio_max']:g}: not quasi-static")
    return summary


def _mean(p, mask):
    return float(p[mask].mean()) if mask.any() else float("nan")


def _min(p, mask):
    return float(p[mask].min()) if mask.any() else float("nan")


class History:
    """Per-increment records -> history.h5 and the Fig. 5/6 pictures."""

    def __init__(self):
        self.rows = []

    def add(self, **row):
        self.rows.append(row)

    def write(self, path, **extra):
        import h5py
        if not self.rows:
            return
        with h5py.File(path, "w") as f:
            for key, value in extra.items():
                f[key] = value
            for key in self.rows[0]:
                if key == "residuals":
                    flat = np.concatenate([np.asarray(r["residuals"], float) for r in self.rows]) if self.rows else []
                    f["residuals"] = np.asarray(flat)
                    f["residual_offsets"] = np.concatenate([[0], np.cumsum([len(r["residuals"]) for r in self.rows])])
                else:
                    f[key] = np.array([r[key] for r in self.rows], dtype=float)
            f.attrs["units"] = "strain [-], stress/pressures [Pa], energies [J]"

    def plots(self, out, case, init_strain):
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        eps = np.array([r["strain"] for r in self.rows])
        sig = np.array([r["stress"] for r in self.rows]) / 1e6
        gs = case["solidification"]["target_gs"]
        fig, ax = plt.subplots(figsize=(6, 4.2))
        ax.plot(np.r_[0, eps], np.r_[0, sig], "-o", ms=3, label=f"gs = {gs:.2f}")
        if init_strain is not None:
            ax.axvline(init_strain, color="r", ls=":", label=f"first tear, strain {init_strain:.4f}")
        finish_plot(fig, ax, out / "fig5_stress_strain.png", "strain [-]", "stress [MPa]",
                    f"Stress-strain ({case.name}), strain rate {case['mechanics']['strain_rate']:g} /s")
        pm = np.array([r["p_mean"] for r in self.rows]) / 1e6
        if np.all(~np.isfinite(pm)) or case["scene"]["kind"] == "suction":
            return
        fig, ax = plt.subplots(figsize=(6, 4.2))
        ax.plot(eps, pm, "-", label="mean liquid pressure")
        ax.plot(eps, np.array([r["p_min"] for r in self.rows]) / 1e6, "-", lw=0.8, label="minimum liquid pressure")
        pc = np.array([r["p_c_max"] for r in self.rows]) / 1e6
        if np.any(np.isfinite(pc)):
            ax.plot(eps, pc, "--", label="p_c,max = p_a - 3.2/h_max")
        if init_strain is not None:
            ax.axvline(init_strain, color="r", ls=":", label="first tear")
        finish_plot(fig, ax, out / "fig6_pressure_strain.png", "strain [-]", "pressure [MPa]",
                    f"Liquid pressure and cavitation pressure ({case.name})")


def _fig7(out, ms, hist, vm, torn, case):
    """Fig. 7: von Mises stress of the grains on the channel network, torn channels white, at three
    strains: (a) the last increment before the first tear (or mid-test), (b) sigma_max, (c) the end."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    stress = np.array([r["stress"] for r in hist.rows])
    strain = np.array([r["strain"] for r in hist.rows])
    n_torn = torn.sum(axis=1)
    first = int(np.argmax(n_torn > 0)) if n_torn.any() else len(stress) // 2
    picks = [("a", max(first - 1, 0)), ("b", int(np.argmax(stress))), ("c", len(stress) - 1)]
    net = ms.network
    pairs = ms.tess.facet_grains[ms.channels.facet]
    tri = net.points[net.triangles] * 1e6
    box = np.asarray(case["geometry"]["box"]) * 1e6
    vmax = float(np.percentile(vm[[i for _, i in picks]], 99)) / 1e6
    norm = colors.Normalize(vmin=0, vmax=max(vmax, 1e-9))
    cm = plt.get_cmap("jet")
    fig = plt.figure(figsize=(15, 5))
    for k, (label, i) in enumerate(picks):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        ch_vm = 0.5 * (vm[i][pairs[:, 0]] + vm[i][pairs[:, 1]]) / 1e6
        fc = cm(norm(ch_vm[net.tri_channel]))
        fc[torn[i][net.tri_channel]] = (1, 1, 1, 1)
        ax.add_collection3d(Poly3DCollection(tri, facecolors=fc, edgecolors="none"))
        box_axes(ax, box / 1e6, f"({label}) strain {strain[i]:.4f}, {stress[i] / 1e6:.2f} MPa, {int(n_torn[i])} torn")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cm)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="von Mises stress of the grains [MPa]")
    fig.suptitle(f"Von Mises stress and torn channels (white), {case.name}")
    fig.savefig(out / "fig7_von_mises.png", dpi=100)
    plt.close(fig)
