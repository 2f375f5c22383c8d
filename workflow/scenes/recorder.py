"""What a tensile or suction run keeps of each increment, and what it writes at the end.

Per accepted increment: a row of history.h5 (strain, stress [Pa], mean and minimum liquid pressure over
the intact channels [Pa], p_c,max [Pa], torn count, iterations, residuals, halvings, energies [J], the
largest overlap [m], volume residual, verified and pinned flags, the DEM steps of the accepted state's
advance and its unbalanced force ratios, the mean over the free grains and the largest grain's [-] (NaN
for a solver without DEM), the liquid balance liquid_start,
_volume, _compression, _faces, _delivered, _crack, _lost [m3] (FlowParticipant.liquid_balance; NaN without
flow)), each grain's von Mises stress [Pa],
the increment's wall time wall_s [s] (all its attempts; a cost, not part of the answer: two runs differ in it),
the halvings by the reason the attempt failed, halvings_<reason> (adapters.coupling.loop.REASONS),
the torn flags and the increment at which each channel tore; the ParaView time series
(workflow/timeseries.py). At the end: Figs. 5-7 and the scene's summary figures.
"""
from __future__ import annotations

import numpy as np

from adapters.coupling import REASONS

from ..output import box_axes, finish_plot
from ..timeseries import TensileSeries


LIQUID = ("start", "volume", "compression", "faces", "delivered", "crack", "lost", "solidified")


def liquid_columns(liquid: dict | None) -> dict:
    """The history columns ``liquid_<name>`` [m3] of an increment's liquid balance (NaN without flow)."""
    return {f"liquid_{k}": (np.nan if liquid is None else float(liquid.get(k, 0.0))) for k in LIQUID}


def liquid_summary(rows) -> dict:
    """The run's liquid balance (coupled scenes): the largest per-increment error of
    start = volume + compression + faces + crack + lost + solidified, relative to the start volume (film rule: the flow
    solver's tolerance; dry rule: the liquid of the channels that closed too), and the torn liquid
    delivered to the network, given to the crack and lost over the run [m3]."""
    L = {k: np.array([r.get(f"liquid_{k}", 0.0) for r in rows], float) for k in LIQUID}
    if not len(rows) or not np.all(np.isfinite(L["start"])):
        return {}
    rest = L["volume"] + L["compression"] + L["faces"] + L["crack"] + L["lost"] + L["solidified"]
    return {"liquid_balance_error_max": float(np.max(np.abs(L["start"] - rest) / L["start"])),
            "liquid_start_m3": float(L["start"][0]), "liquid_end_m3": float(L["volume"][-1]),
            "torn_liquid_delivered_m3": float(L["delivered"].sum()), "liquid_to_crack_m3": float(L["crack"].sum()),
            "torn_liquid_lost_m3": float(L["lost"].sum())}


def wall_split(rows) -> dict:
    """Where a run's increment time went: the wall time [s] of the increments before the first tear and of
    those from it on (each increment's every attempt, halvings included; set-up and output not counted)."""
    wall = np.array([r.get("wall_s", np.nan) for r in rows], float)
    if not len(rows) or not np.all(np.isfinite(wall)):
        return {}
    torn = np.array([r["n_torn"] for r in rows]) > 0
    return {"increments_wall_before_first_tear_s": float(wall[~torn].sum()),
            "increments_wall_from_first_tear_s": float(wall[torn].sum())}


SOLID = ("temperature_K", "gs", "shrinkage", "deformation", "solidified", "shear_stiffness_growth",
         "shear_stiffness_growth_max")
KEEP = ("temperature_K", "gs", "shear_stiffness_growth", "shear_stiffness_growth_max")    # no volume_ prefix


def solid_columns(solid: dict | None) -> dict:
    """With solidification during the test: the history columns temperature_K [K], gs [-] at the end of the
    increment, its volumes volume_shrinkage, volume_deformation, volume_solidified [m3] and the growth of the
    channel shear stiffness since the start, summed and of the channel that grew most [-]
    (adapters/coupling/solidifying.py); nothing without."""
    if solid is None:
        return {}
    return {(k if k in KEEP else f"volume_{k}"): float(solid[k]) for k in SOLID}


def solid_summary(rows, init_strain) -> dict:
    """The cooling's figures: temperature, g_s and the shear stiffness growth at the end, and up to the first
    tear (or the end) the
    liquid volumes the shrinkage drew and the walls' opening gave [m3] (in a closed box the walls close in:
    negative; the pressure split against the isothermal test is workflow/cooling.py's)."""
    if not rows or "gs" not in rows[0]:
        return {}
    upto = [r for r in rows if init_strain is None or r["strain"] <= init_strain + 1e-12]
    sh = float(sum(r["volume_shrinkage"] for r in upto))
    de = float(sum(r["volume_deformation"] for r in upto))
    return {"temperature_end_K": rows[-1]["temperature_K"], "gs_end": rows[-1]["gs"],
            "shear_stiffness_growth_end": rows[-1]["shear_stiffness_growth"],
            "shear_stiffness_growth_max_end": rows[-1]["shear_stiffness_growth_max"],
            "shrinkage_volume_to_first_tear_m3": sh, "deformation_volume_to_first_tear_m3": de}


class TensileRecorder:
    def __init__(self, out, case, ms, mech, loop):
        self.out, self.case, self.ms, self.mech = out, case, ms, mech
        self.hist = History()
        self.reg, self.ke_ratio = [], []
        self.tear_increment = np.full(len(ms.channels.half_width), -1)
        self.vm_hist, self.torn_hist = [], []
        self.init_strain = None
        self.series = TensileSeries(out, ms, mech, loop, case)    # channels.xdmf, grains.xdmf, view.py
        self.stress_y = case["mechanics"]["bc_y_max"] != "free"

    @property
    def rows(self) -> list:
        return self.hist.rows

    def record(self, res, strain: float, sigma: float, p_c_max: float, wall: float = float("nan")) -> float:
        """Keep the accepted increment ``res`` at ``strain`` with stress ``sigma``, solved in ``wall`` seconds
        (every attempt of it, halvings included); returns its kinetic to elastic energy ratio."""
        st, mech, scene = res.state, self.mech, self.mech.scene
        if mech.last_regularisation is not None:
            self.reg.append(mech.last_regularisation)
        ratio = st.kinetic_state / st.elastic if st.elastic > 0 else 0.0
        self.ke_ratio.append(ratio)
        self.hist.add(strain=strain, stress=sigma, p_mean=_mean(res.p_channel, ~res.torn), p_min=_min(res.p_channel, ~res.torn),
                      p_c_max=p_c_max, n_torn=int(res.torn.sum()), iterations=res.iterations, halvings=res.halvings,
                      kinetic=st.kinetic_max, elastic=st.elastic, stress_y=st.stress(scene, 3) if self.stress_y else np.nan,
                      residuals=res.residuals, max_overlap=float(st.overlap.max()) if len(st.overlap) else 0.0,
                      volume_residual=res.volume_residual, verified=float(res.verified), pinned=float(res.pinned),
                      limit_tears=res.limit_tears, unbalanced=mech.last_unbalanced,
                      unbalanced_grain=mech.last_unbalanced_grain, dem_steps=mech.last_dem_steps, wall_s=wall,
                      **{f"halvings_{r}": sum(1 for why, _ in res.halved_because if why == r) for r in REASONS},
                      **liquid_columns(res.liquid), **solid_columns(res.solid))
        self.tear_increment[res.torn & (self.tear_increment < 0)] = len(self.hist.rows) - 1
        self.vm_hist.append(mech.grain_von_mises(st, res.p_mech))
        self.torn_hist.append(res.torn.copy())
        if res.torn.any() and self.init_strain is None:
            self.init_strain = strain
        return ratio

    def fields(self, res, sigma: float) -> None:
        """The ParaView series at this increment, if it is one of the states it keeps."""
        self.series.increment(res, self.vm_hist[-1], sigma)

    def flush(self) -> None:
        """history.h5 after every increment (atomic: temporary file, then rename)."""
        extra = {"tear_increment": self.tear_increment}
        if self.vm_hist:
            extra["grain_von_mises_Pa"] = np.array(self.vm_hist)
            extra["torn_channels"] = np.array(self.torn_hist)
        tmp = self.out / ".history.h5.tmp"
        self.hist.write(tmp, **extra)
        if tmp.exists():
            tmp.replace(self.out / "history.h5")

    def state(self) -> dict:
        """What a checkpoint keeps of the record."""
        return {"ke_ratio": self.ke_ratio, "tear_increment": self.tear_increment, "vm_hist": self.vm_hist,
                "torn_hist": self.torn_hist, "reg": self.reg, "rows": self.hist.rows}

    def restore(self, s: dict) -> None:
        self.init_strain = s["init_strain"]
        self.ke_ratio, self.tear_increment = list(s["ke_ratio"]), np.asarray(s["tear_increment"])
        self.vm_hist, self.torn_hist = list(s["vm_hist"]), [np.asarray(t, bool) for t in s["torn_hist"]]
        self.reg, self.hist.rows = list(s["reg"]), s["rows"]

    def finish(self, res) -> None:
        """The last fields of the series and the figures (Fig. 5, 6; Fig. 7 for a tensile test)."""
        case = self.case
        if self.vm_hist:
            self.series.finish(res, self.vm_hist[-1])
        if case["output"]["png"]:
            self.hist.plots(self.out, case, self.init_strain)
            if case["scene"]["kind"] == "tensile" and self.vm_hist:
                _fig7(self.out, self.ms, self.hist, np.array(self.vm_hist), np.array(self.torn_hist), case)
            if self.rows and "gs" in self.rows[0]:
                _cooling_figure(self.out, self.hist, self.init_strain, case)

    def summary(self, strain: float, fracture, imposed, monolithic: bool, failure, n_torn: int) -> dict:
        """The scene's summary figures (README, "What a run writes")."""
        case, rows = self.case, self.hist.rows
        mech_cfg = case["mechanics"]
        ke_ratio = self.ke_ratio
        summary = {
            "grain_model": mech_cfg["grain_model"],
            "strain_rate": mech_cfg["strain_rate"],
            "increments": len(rows),
            "final_strain": strain,
            "stress_xx_Pa": rows[-1]["stress"],
            "sigma_max_Pa": fracture.sigma_max,
            "strain_at_sigma_max": fracture.eps_at_max,
            "kinetic_to_elastic_max": float(max(ke_ratio)) if ke_ratio else 0.0,
            "kinetic_to_elastic_limit": mech_cfg["ke_ratio_max"],
            "quasi_static": bool(max(ke_ratio) <= mech_cfg["ke_ratio_max"]) if ke_ratio else True,
            "max_overlap_over_h": float(max(r["max_overlap"] for r in rows) / self.ms.channels.half_width.mean()),
            "end": fracture.status,
            "tears_in_unstable_increment": fracture.unstable,
            "static_mechanism_ratio": fracture.static_ratio,
            "halvings": int(sum(r["halvings"] for r in rows)),
            "halvings_by_reason": {why: int(sum(r.get(f"halvings_{why}", 0) for r in rows)) for why in REASONS},
            "unconverged_increments": int(sum(1 for r in rows if not r["verified"])),
            "volume_residual_max": float(max((r["volume_residual"] for r in rows), default=0.0)),
            "pinned_increments": int(sum(1 for r in rows if r["pinned"])),
            "limit_tears": int(sum(r["limit_tears"] for r in rows)),
            **wall_split(rows),
            **liquid_summary(rows),
            **solid_summary(rows, self.init_strain),
        }
        if case["scene"]["kind"] == "suction":
            summary["imposed_pressure_Pa"] = imposed
            summary["stress_over_minus_p"] = rows[-1]["stress"] / (-imposed)
        if self.mech.dem_steps_taken is not None and self.mech.dem_advances:
            # every mechanics advance of the run (coupling iterations and halvings included), and the
            # accepted increments' end states
            summary["stepping"] = mech_cfg["stepping"]
            summary["dem_steps_per_increment"] = mech_cfg["steps_per_increment"]
            summary["dem_steps_per_advance_mean"] = self.mech.dem_steps_taken / self.mech.dem_advances
            summary["dem_steps_accepted_max"] = int(max(r["dem_steps"] for r in rows))
            summary["unbalanced_force_max"] = float(max(r["unbalanced"] for r in rows))
            summary["unbalanced_grain_max"] = float(max(r["unbalanced_grain"] for r in rows))
        if self.reg:
            summary["regularisation"] = mech_cfg["regularisation"]
            summary["regularisation_force_ratio_max"] = float(max(self.reg))
        if case["effects"]["flow"]:
            its = [r["iterations"] for r in rows]
            summary.update({
                "coupling_iterations_mean": float(np.mean(its)), "coupling_iterations_max": int(np.max(its)),
                "scheme": case["coupling"]["scheme"],
                "acceleration": case["coupling"]["acceleration"] if not monolithic else None, "p_min_Pa": float(np.nanmin([r["p_min"] for r in rows])),
            })
        if failure is not None:
            summary["crack_initiation_strain"] = self.init_strain
            summary["n_torn_channels"] = n_torn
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

    def write(self, path, units: str = "strain [-], stress/pressures [Pa], energies [J]", **extra):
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
            f.attrs["units"] = units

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
    """Fig. 7: von Mises stress of the grains on the channel network, torn channels white, at the paper's
    three states: (a) the last increment before the first tear, (b) during propagation (the increment
    halfway in strain between the first tear and sigma_max; the first tear itself when sigma_max comes
    no later than one increment after it), (c) sigma_max. Without any tear: (a) mid-test, (b) sigma_max,
    (c) the end."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    stress = np.array([r["stress"] for r in hist.rows])
    strain = np.array([r["strain"] for r in hist.rows])
    n_torn = torn.sum(axis=1)
    peak = int(np.argmax(stress))
    if n_torn.any():
        from ..timeseries import propagation_index
        first = int(np.argmax(n_torn > 0))
        k = propagation_index(strain[first:], strain[peak])
        during = first if k is None else first + k
        picks = [("a, before the first tear", max(first - 1, 0)), ("b, propagation", during),
                 ("c, sigma_max", peak)]
    else:
        picks = [("a", len(stress) // 2), ("b, sigma_max", peak), ("c, end", len(stress) - 1)]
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
        box_axes(ax, box / 1e6, f"({label})\nstrain {strain[i]:.4f}, {stress[i] / 1e6:.2f} MPa, {int(n_torn[i])} torn")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cm)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="von Mises stress of the grains [MPa]")
    fig.suptitle(f"Von Mises stress and torn channels (white), {case.name}")
    fig.savefig(out / "fig7_von_mises.png", dpi=100)
    plt.close(fig)


def _cooling_figure(out, hist, init_strain, case):
    """cooling_contributions.png: what the liquid pressure answers while the RVE cools under load, the
    cumulative liquid volumes drawn by the shrinkage (2 beta v*) and by the walls' opening (the deformation)
    [um3], and the mean liquid pressure with g_s."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = hist.rows
    eps = np.array([r["strain"] for r in rows])
    sh = np.cumsum([r["volume_shrinkage"] for r in rows]) * 1e18       # [um3]
    de = np.cumsum([r["volume_deformation"] for r in rows]) * 1e18
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax.plot(eps, sh, "-", label="shrinkage: sum dt 2 beta v* A")
    ax.plot(eps, de, "-", label="walls' opening: sum dt (wdot + 2 v*) A")
    ax.plot(eps, sh + de, "k--", lw=0.8, label="both (the compression and the faces take the rest)")
    if init_strain is not None:
        ax.axvline(init_strain, color="r", ls=":", label=f"first tear, strain {init_strain:.4f}")
    ax.set_xlabel("strain [-]")
    ax.set_ylabel("liquid volume drawn [um^3]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    bx.plot(eps, [r["p_mean"] / 1e6 for r in rows], "-")
    bx.set_xlabel("strain [-]")
    bx.set_ylabel("mean liquid pressure [MPa]")
    gx = bx.twinx()
    gx.plot(eps, [r["gs"] for r in rows], "g-", lw=0.8)
    gx.set_ylabel("g_s [-]", color="g")
    bx.grid(alpha=0.3)
    fig.suptitle(f"{case.name}: tensile test while cooling at {case['solidification']['cooling_rate']:g} K/s, "
                 f"strain rate {case['mechanics']['strain_rate']:g} /s")
    fig.tight_layout()
    fig.savefig(out / "cooling_contributions.png", dpi=110)
    plt.close(fig)
