"""The increment loop of the partitioned hydro-mechanical coupling (paper section 2.5).

Interface data. Mechanics input: one liquid pressure per connected liquid cluster, x = (p_1..p_m) [Pa]
(the paper: "the pressure gradient ... is negligible for the SDM calculations ... the liquid pressure
is uniform"); a cluster is a connected set of wet channels (the flow participant's rule), linked by
triple lines; torn channels (and, with the dry rule, closed ones) carry p_a. Flow input: the channel full widths w_c [m] and their rates
wdot_c = (w_c - w_c,start) / dt [m/s]. The flow solve gives the full pressure field; its channel means
are what the failure rule tests and what is written out.
Why clusters and not every channel: the liquid is nearly incompressible (K_l = 45 GPa in micron
channels), so the flow maps any width change to an almost uniform pressure with a gain dH/dp of
order -1e4 to -1e5, while local channel-pressure perturbations move single grains and switch contacts:
iterating on every channel pressure is not smooth enough to converge; on cluster pressures it is.
One increment dt:
  save mechanics state; x_0 = cluster pressures of the last increment; a fresh per-cluster Bracket
  repeat: restore state, mechanics.advance(x_k) -> w, wdot (YADE settles the grains if they end moving)
          flow: div(2h^3/(3 mu) grad p) = wdot - q + (2h/K_l)(p - p_start)/dt on intact wet channels
                (q [m/s]: the liquid of the channels torn in this increment, delivered to their intact
                neighbours, failure.torn_liquid = "delivered"; adapters/failure.py),
                p <= p_a on the crack front (nodes shared with torn channels: liquid expelled into the crack)
          H(x_k) = area-weighted mean of p over each cluster; the bracket learns the sign of x_k - H(x_k)
          x_{k+1} = bracket.safeguard(accelerator(x_k, H(x_k)))
          verified (accept x_k, the pressures the mechanics carried, with its widths) when
            the update |x_{k+1} - x_k| is below rel_tol |x_{k+1}| or abs_tol (RMS), k > 0 in the round,
            every cluster's volume residual V_j |H_j - x_j| / K_l is below volume_tol of the swept volume
            (or its bracket is narrower than volume_tol x abs_tol: a jump of the response, pinned),
            and the state is quasi-static (kinetic/elastic at the end below mechanics.ke_ratio_max; once
            channels have torn, no grain left with an unbalanced force above mechanics.unbalanced_grain_max
            x the mean channel force, checked on the increment as accepted);
          a small update that is not verified steps on the bracket instead of repeating the point
          capillary limit: no iterate goes below x_lim,j (where cluster j's first channel open to the air
            reaches its threshold, with the last verified field's deviations) by more than a step; at or
            past it with f_j > 0 unbalanced there is no equilibrium with that channel intact: one
            generation tears there (limit tears) and a new round starts
          verified -> failure rule on the verified field (one generation of tears by default): new tears
              change the operator: the accelerator forgets (coupling.reuse_across_tears: carries its columns
              onto the new clusters), a new round starts with them; none -> accept
              (failure.cascade = "next_increment": accept, the generation torn from the next increment on);
              the accepted increment's liquid balance (FlowParticipant.liquid_balance) goes with it
With solidification during the test (effects.solidification, adapters/coupling/solidifying.py) each attempt
first sets the mechanics' half-widths to those of the cooling at its end, and the flow's wdot is the
walls' opening rate wdot + 2 v* (with the 2 beta v* source under effects.shrinkage).
An increment that does not converge within coupling.max_iterations, or is not quasi-static, is retried
with dt/2 (the same DEM step count), up to coupling.max_halvings times, then the run stops with
CouplingDiverged. Without flow the channel pressure is the imposed one (suction scene) or p_a (dry
test): one mechanics advance, no iteration. docs/coupling.md gives the reasons and the measurements.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..failure import channel_graph
from ..mechanics.base import NoEquilibrium
from .acceleration import converged, make_accelerator
from .clusters import Clusters


class CouplingDiverged(RuntimeError):
    """An increment failed; ``tears`` counts the channels the failed attempt had torn."""

    def __init__(self, message: str, tears: int = 0, reason: str = "iterations"):
        super().__init__(message)
        self.tears = tears
        # "iterations" | "equilibrium" (the grains lost static equilibrium) | "dynamic" (not quasi-static)
        # | "pressure" (non-finite) | "flow" (the flow solve failed): REASONS
        self.reason = reason


REASONS = ("iterations", "equilibrium", "dynamic", "pressure", "flow")


@dataclass
class IncrementResult:
    dt: float
    state: object                  # MechState accepted
    p_channel: np.ndarray          # (C,) [Pa]
    p_nodal: np.ndarray | None     # (n_nodes,) [Pa]
    torn: np.ndarray               # (C,) bool
    new_tears: int
    iterations: int
    residuals: list = field(default_factory=list)   # relative residual per iteration
    halvings: int = 0
    halved_because: list = field(default_factory=list)   # per halving: (reason, message) of the failed attempt
    p_mech: np.ndarray | None = None   # (C,) relative pressure the mechanics carried [Pa]
    volume_residual: float = 0.0       # largest cluster volume residual of the accepted iterate [-]
    verified: bool = True              # the accepted iterate passed the update, volume and quasi-static tests
    pinned: bool = False               # some cluster was accepted on a bracket narrower than volume_tol x abs_tol
    limit_tears: int = 0               # tears decided at the capillary limit (no equilibrium above it)
    liquid: dict | None = None         # the increment's liquid volumes [m3] (FlowParticipant.liquid_balance)
    solid: dict | None = None          # with solidification: its volumes [m3], T [K], g_s (SolidifyingChannels.volumes)


class Bracket:
    """Per-cluster bracket of the root of f(x) = x - H(x), a safeguard for the accelerator.

    More suction closes the channels, and a smaller liquid volume raises the flow's pressure: H falls as
    x rises, so f_j rises with x_j and has one physical root. Each evaluation narrows the bracket
    (f_j > 0: the root lies below x_j; f_j < 0: above). It starts from hard bounds [p_a - P, p_a + P]
    with P = gamma cos(Theta) / h_closed: no wet channel holds a deeper suction without cavitating (a
    connected one would tear), and the same magnitude of over-pressure bounds the other side. A proposal
    outside a bracket with both signs known is replaced by its regula-falsi point (Illinois-weighted,
    bisection when it stalls at an end); beyond an end whose sign is known it is reflected to the right
    side (capped at the bracket's midpoint); beyond a hard bound it goes halfway from the current iterate
    to that bound. The quasi-Newton update keeps its speed inside, and can no longer wander to a far root
    where every channel is squeezed shut, nor hand the DEM a GPa pressure that makes it explode.
    """

    def __init__(self, m: int, lo: float = -np.inf, hi: float = np.inf):
        self.bounds = (float(lo), float(hi))
        self.lo = np.full(m, float(lo))
        self.hi = np.full(m, float(hi))
        self.f_lo = np.full(m, np.nan)
        self.f_hi = np.full(m, np.nan)
        self.side = np.zeros(m, dtype=int)    # which end moved last (Illinois weighting)

    def update(self, x: np.ndarray, f: np.ndarray) -> None:
        for j in range(len(x)):
            # a sign against the bracket (f > 0 below lo, f <= 0 above hi): f is not monotone here (the
            # wet set or the contacts changed between the evaluations), so the far end is not trusted
            if f[j] > 0 and x[j] < self.lo[j]:
                self.lo[j], self.f_lo[j] = self.bounds[0], np.nan
            elif f[j] <= 0 and x[j] > self.hi[j]:
                self.hi[j], self.f_hi[j] = self.bounds[1], np.nan
            if f[j] > 0 and x[j] <= self.hi[j]:
                self.hi[j], self.f_hi[j] = x[j], f[j]
                if self.side[j] == 1 and np.isfinite(self.f_lo[j]):
                    self.f_lo[j] *= 0.5
                self.side[j] = 1
            elif f[j] <= 0 and x[j] >= self.lo[j]:
                self.lo[j], self.f_lo[j] = x[j], f[j]
                if self.side[j] == -1 and np.isfinite(self.f_hi[j]):
                    self.f_hi[j] *= 0.5
                self.side[j] = -1

    def width(self) -> np.ndarray:
        """hi - lo per cluster once both signs are known there, else inf [Pa]."""
        closed = np.isfinite(self.f_lo) & np.isfinite(self.f_hi)
        return np.where(closed, self.hi - self.lo, np.inf)

    def step(self, x: np.ndarray, hx: np.ndarray, omega: float, which: np.ndarray) -> np.ndarray:
        """A new iterate for the clusters ``which``: the bracket's midpoint where it is closed, else a
        relaxation step x + omega (H - x) (which overshoots with a stiff gain, and so closes it)."""
        out = np.array(x, dtype=float)
        closed = np.isfinite(self.f_lo) & np.isfinite(self.f_hi)
        for j in np.nonzero(which)[0]:
            out[j] = 0.5 * (self.lo[j] + self.hi[j]) if closed[j] else x[j] + omega * (hx[j] - x[j])
        return self.safeguard(out, x)

    def safeguard(self, x: np.ndarray, x_cur: np.ndarray | None = None) -> np.ndarray:
        x = np.array(x, dtype=float)
        x_cur = x if x_cur is None else np.asarray(x_cur, float)
        for j in range(len(x)):
            lo, hi = self.lo[j], self.hi[j]
            if lo < x[j] < hi:
                continue
            known_lo, known_hi = np.isfinite(self.f_lo[j]), np.isfinite(self.f_hi[j])
            if known_lo and known_hi:
                t = self.f_lo[j] / (self.f_lo[j] - self.f_hi[j])           # regula falsi, 0 < t < 1
                t = t if 0.05 < t < 0.95 else 0.5
                x[j] = lo + t * (hi - lo)
                continue
            mid = 0.5 * (lo + hi) if np.isfinite(lo) and np.isfinite(hi) else None
            if x[j] <= lo:
                if known_lo:            # the root lies above lo: reflect
                    x[j] = lo + abs(lo - x[j]) + 1e-9 * max(abs(lo), 1.0)
                    x[j] = min(x[j], mid) if mid is not None else x[j]
                else:                   # a hard bound: halfway from where we are
                    x[j] = 0.5 * (x_cur[j] + lo)
            else:
                if known_hi:            # the root lies below hi: reflect
                    x[j] = hi - abs(x[j] - hi) - 1e-9 * max(abs(hi), 1.0)
                    x[j] = max(x[j], mid) if mid is not None else x[j]
                else:
                    x[j] = 0.5 * (x_cur[j] + hi)
        return x


def torn_inflow(failure, torn_start, torn, wet_start, w_start, dt: float):
    """The delivered inflow per channel [m/s] of the channels torn so far in the increment dt [s] (torn now,
    not at its start), the volume delivered and the volume given to the crack [m3]: ``failure.torn_liquid``
    (adapters/failure.py TornLiquid); (None, 0, 0) without failure or with "lost"."""
    tl = None if failure is None else failure.torn_liquid
    if tl is None:
        return None, 0.0, 0.0
    return tl.inflow(torn_start, torn, wet_start, w_start, dt)


def step_with_halvings(attempt, restore, dt: float, max_halvings: int) -> IncrementResult:
    """``attempt(dt)``; an increment that raises :class:`CouplingDiverged` is retried from the saved state
    (``restore()``) with dt/2, up to ``max_halvings`` times, then the error is raised with the count. The
    result keeps why each attempt failed (``halved_because``)."""
    halvings, because = 0, []
    while True:
        try:
            res = attempt(dt)
            res.halvings, res.halved_because = halvings, because
            return res
        except CouplingDiverged as exc:
            because.append((exc.reason, str(exc)))
            if halvings >= max_halvings:
                raise CouplingDiverged(f"{exc}; gave up after {halvings} halvings of the increment "
                                       f"(coupling.max_halvings = {max_halvings})", exc.tears,
                                       exc.reason) from None
            restore()
            halvings += 1
            dt /= 2


def limit_step(x_lim, p_a: float, coupling) -> np.ndarray:
    """How far past the capillary limit x_lim an iterate is sent to test it: coupling.volume_tol of the
    threshold's depth |x_lim - p_a| (floored at coupling.abs_tol), so that the first channel is past its
    threshold by a margin the widths' changes between evaluations do not undo [Pa]."""
    depth = np.abs(p_a - np.where(np.isfinite(x_lim), x_lim, p_a))
    return np.maximum(coupling.volume_tol * depth, coupling.abs_tol)


def liquid_clusters(ms, flow, failure, p_a: float) -> Clusters:
    """The clusters of the microstructure ``ms`` under ``flow``'s wet rule, linked along the failure rule's
    channel graph (or a graph of its own without failure)."""
    C = len(ms.channels.half_width)
    graph = failure.graph if failure is not None else channel_graph(ms.network, C, [])
    return Clusters(graph.adjacency, ms.tess.facet_area[ms.channels.facet], flow.wet, ms.network, p_a)


class IncrementLoop:
    """The partitioned loop. ``coupling`` and ``material`` are the case's [coupling] and [material]
    settings, ``ms`` the microstructure, ``mech`` a mechanics solver, ``flow`` the flow participant
    (None: the channels carry ``imposed_pressure``, or p_a), ``failure`` the failure rule (None: no
    tears), ``ke_ratio_max`` the largest kinetic/elastic energy ratio of an accepted increment,
    ``mechanism_ratio`` the largest regularisation force of a regularised static mechanics over its largest
    force in an accepted increment (failure.mechanism_ratio; None: not checked), ``unbalanced_grain_max``
    the largest grain's unbalanced force ratio of a DEM mechanics' accepted state once channels have torn
    (mechanics.unbalanced_grain_max; None: not checked), ``solid`` the
    solidification component (adapters/coupling/solidifying.py; None: the widths are solidified once,
    before the test)."""

    def __init__(self, coupling, material, ms, mech, flow=None, failure=None, ke_ratio_max: float = 1e-2,
                 imposed_pressure=None, solid=None, mechanism_ratio: float | None = None,
                 unbalanced_grain_max: float | None = None):
        self.ms, self.mech, self.flow, self.failure, self.cp = ms, mech, flow, failure, coupling
        self.solid = solid
        self.mechanism_ratio = mechanism_ratio
        self.unbalanced_grain_max = unbalanced_grain_max
        self.p_a = material.p_a
        self.gamma = material.gamma_cos_theta
        initial_interface(self, ms, self.p_a if imposed_pressure is None else imposed_pressure)
        self.p_nodal = None
        self.acc = make_accelerator(coupling.acceleration, coupling.relaxation)
        self.acc_clusters = None     # (labels, count) of the clusters the accelerator's columns are on
        if flow is not None:
            self.cl = liquid_clusters(ms, flow, failure, self.p_a)
            self.h_closed = flow.h_closed
            self.p_nodal = np.full(ms.network.n_nodes, self.p_a)
        self.K_l = material.K_l
        self.ke_ratio_max = ke_ratio_max

    def mech_input(self, x, torn):
        """Relative pressure per channel for the mechanics: p_c - p_a, zero on torn channels."""
        return np.where(torn, 0.0, x - self.p_a)

    # --- one increment ------------------------------------------------------------------------
    def step(self, dt: float) -> IncrementResult:
        return step_with_halvings(self._try, self.mech.restore, dt, self.cp.max_halvings)

    def _try(self, dt: float) -> IncrementResult:
        mech = self.mech
        if self.solid is not None:
            self.solid.prepare(dt)      # the mechanics' half-widths at the end of this attempt, v* over it
        if self.flow is None:
            mech.save()                 # a halving restores the start of the increment
            p_mech = self.mech_input(self.p_channel, self.torn)
            st = mech.advance(p_mech, self.torn, dt)
            self._check_quasi_static(st, 0, self.torn)
            solid = None
            if self.solid is not None:      # (no liquid: only the clock, T and g_s)
                solid = self.solid.volumes(st.width, self.width, np.zeros(self.C, bool), np.zeros(self.C), dt)
                self.solid.accept(dt)
            self.width = st.width
            return IncrementResult(dt, st, self.p_channel.copy(), None, self.torn.copy(), 0, 1, [], p_mech=p_mech,
                                   solid=solid)
        mech.save()
        w_start = self.width.copy()
        torn = self.torn.copy()
        # the torn set whose liquid is gone (tears the last increment deferred deliver in this one)
        torn_from = self.torn & ~self.deferred
        wet_start = self.flow.wet(w_start, torn_from)
        lab, m = self.cl.clusters(w_start, torn)
        x = self.cl.cluster_mean(self.p_channel, lab, m)
        if self.cp.reuse_across_tears:
            self._clusters_changed(lab, m)
        self.acc.start_increment()
        residuals, vol_residuals = [], []
        n_new = 0
        n_limit = 0      # of them, tears at the capillary limit
        k = 0            # iterations of this round (a round ends when tears change the operator)
        total = 0
        first = True
        bracket = self.bracket(m)
        motion = None    # per cluster: the volume the walls swept in the round's first evaluation [m3]
        stalls = 0       # small updates without a balanced volume in this round
        while True:
            if not first:
                mech.restore()
            first = False
            p_mech = self.mech_input(self.cl.expand(x, lab), torn)
            try:
                st = mech.advance(p_mech, torn, dt)
            except NoEquilibrium as exc:
                raise CouplingDiverged(f"the mechanics lost equilibrium ({exc})", n_new, "equilibrium") from None
            if st.kinetic_state > max(st.elastic, 1e-300):
                raise CouplingDiverged(f"the mechanics lost equilibrium (non-affine kinetic energy "
                                       f"{st.kinetic_state:.3e} J > elastic {st.elastic:.3e} J at the end of the "
                                       f"increment)", n_new, "equilibrium")
            # the walls' opening rate (with solidification: not the front's advance, which moves no liquid)
            wdot = (st.width - w_start) / dt if self.solid is None else self.solid.flow_rates(st.width, w_start, dt)
            inflow, delivered, to_crack = torn_inflow(self.failure, torn_from, torn, wet_start, w_start, dt)
            try:
                pc, p_nodal = self.flow.solve(st.width, wdot, torn, dt, self.p_nodal, inflow)
            except FloatingPointError as exc:
                # a flow solve that cannot meet its backward error (an almost singular pocket): a shorter
                # increment raises its compressibility term; the run ends with this line if none helps
                raise CouplingDiverged(f"the flow solve failed ({exc})", n_new, "flow") from None
            hx = self.cl.cluster_mean(pc, lab, m)
            if not (np.all(np.isfinite(hx)) and np.all(np.isfinite(p_nodal))):
                raise CouplingDiverged("non-finite pressure in the coupling iterations", n_new, "pressure")
            # (an answer H beyond K_l from a tiny cluster is no reason to stop: it only narrows the bracket,
            # and the pressures the mechanics is given stay within the bracket's admissible bounds)
            if motion is None:
                motion = self.swept_volume(st.width, w_start, lab, m)
            rho = self.volume_residual(x, hx, st.width, lab, m, motion)
            bracket.update(x, x - hx)
            x_new = bracket.safeguard(self.acc.next(x, hx), x)
            ok, rel, rms = converged(x, x_new if self.acc.name != "constant" else hx, self.cp.rel_tol,
                                     self.cp.abs_tol)
            # the update alone is no proof: the first step of a round is a plain relaxation (its size says
            # nothing), and the mechanics must have carried these very pressures with a volume balance
            # that closes (verified), quasi-statically
            balanced = rho <= self.cp.volume_tol
            # where the DEM's response jumps (a contact switching, a grain snapping) f = x - H may change
            # sign with no root: a bracket narrower than volume_tol x abs_tol (1 Pa by default) pins the
            # pressure there (what is left is the jump, not an error of the iteration)
            pinned = bracket.width() <= self.cp.volume_tol * self.cp.abs_tol
            verified = ok and k > 0 and bool(np.all(balanced | pinned))
            if ok and k > 0 and not verified:
                # the update is small but the volume does not balance yet: never evaluate the same point
                # again, step on the bracket (or towards H while it is still open, a step that grows 4x
                # with every stall: a soft cluster's gain is far from the stiff one relaxation is set for)
                stalls += 1
                omega = min(1.0, self.cp.relaxation * 4.0 ** stalls)
                x_new = bracket.step(x, hx, omega, ~(balanced | pinned))
            if self.failure is not None and m:
                # the capillary limit: below x_lim the first channel open to the air tears, so no iterate needs
                # to go deeper; at or past it with the root still below (f > 0, unbalanced) there is no
                # equilibrium with that channel intact: it tears now
                dev = self.failure.limit_deviation(self.p_dev)
                x_lim = self.failure.first_tear_pressure(0.5 * st.width, torn, lab, m, dev)
                limited = (x <= x_lim) & (x - hx > 0) & ~balanced & ~verified
                if limited.any():
                    # the failure rule on the pressures the mechanics carried plus the deviations of the last
                    # verified field (the flow's own deviations are not converged here)
                    new = self.failure.limit_generation(x, lab, limited, dev, 0.5 * st.width, torn)
                    if (new & ~torn).any():
                        n_tear = int((new & ~torn).sum())
                        n_new += n_tear
                        n_limit += n_tear
                        torn = new
                        # the new clusters start from the uniform pressures the old ones carried
                        uniform = self.cl.expand(x, lab)
                        lab, m = self.cl.clusters(st.width, torn)
                        x = self.cl.cluster_mean(uniform, lab, m)
                        self._clusters_changed(lab, m)
                        bracket, motion, stalls = self.bracket(m), None, 0
                        residuals.append(rel)
                        vol_residuals.append(float(rho.max(initial=0.0)))
                        total += 1
                        k = 0          # (every round tears at least one channel: the rounds are finite)
                        continue
                target = np.minimum(x_lim - limit_step(x_lim, self.p_a, self.cp), bracket.hi)
                x_new = np.where(np.isfinite(x_lim) & (x_new < target), target, x_new)
            residuals.append(rel)
            vol_residuals.append(float(rho.max(initial=0.0)))
            k += 1
            total += 1
            if verified:
                pinned_any = bool(np.any(~balanced & pinned))
                self._check_quasi_static(st, n_new, torn)
                # the mechanics carried x: its uniform part is the accepted cluster pressure, the flow's
                # deviation from its cluster mean (for these very widths) is the rest
                # channels that opened during the increment join the cluster they connect to, and so take
                # its correction too (left alone they kept the flow's unconverged uniform part: +1-2 MPa
                # beside -16 kPa neighbours in gs094's first increment)
                lab_f = self.cl.extend_labels(lab, st.width, torn)
                pc = np.where(lab_f >= 0, pc - self.cl.expand(hx, lab_f) + self.cl.expand(x, lab_f), pc)
                deferred = np.zeros(self.C, dtype=bool)
                if self.failure is not None:
                    dev = self.cl.deviations(pc, st.width, torn) if self.failure.cluster_pressure else 0.0
                    new = self.failure.apply(self.failure.tested(pc, dev), 0.5 * st.width, torn)
                    if (new & ~torn).any() and self.failure.deferred:
                        # failure.cascade = "next_increment": this increment stands as solved; the generation
                        # is torn from the next one on (its liquid delivered there)
                        n_new += int((new & ~torn).sum())
                        deferred = new & ~torn
                    elif (new & ~torn).any():
                        n_new += int((new & ~torn).sum())
                        torn = new
                        lab_new, m = self.cl.clusters(st.width, torn)
                        x = self.cl.cluster_mean(pc, lab_new, m)
                        lab = lab_new
                        # the operator changed (other channels, other clusters): what the accelerator
                        # learnt about the old one is forgotten, or carried onto the new clusters
                        self._clusters_changed(lab, m)
                        bracket, motion, stalls = self.bracket(m), None, 0
                        k = 0
                        continue
                # the increment as it will be accepted (no tears left to make): its grains in balance
                self._check_balanced(n_new, torn | deferred)
                p_nodal = self.cl.shift_nodal(p_nodal, lab_f, x - hx)
                solid = None
                if self.solid is not None:
                    solid = self.solid.volumes(st.width, w_start, self.flow.wet(st.width, torn), self.flow.area, dt)
                liquid = self.flow.liquid_balance(dt, st.width, torn, w_start, torn_from, wet_start, delivered,
                                                  to_crack, solidified=0.0 if solid is None else solid["solidified"])
                if deferred.any():
                    torn = torn | deferred
                    pc = np.where(deferred, self.p_a, pc)
                break
            if k >= self.cp.max_iterations:
                raise CouplingDiverged(f"coupling did not converge in {k} iterations (last change "
                                       f"{rel:.3e} relative, {rms:.3e} Pa RMS, volume residual "
                                       f"{vol_residuals[-1]:.3e})", n_new)
            x = x_new
        self.torn = torn
        self.deferred = deferred
        self.width = st.width
        self.p_channel = pc
        self.p_nodal = p_nodal
        self.p_dev = self.cl.deviations(pc, st.width, torn)
        if self.solid is not None:
            self.solid.accept(dt)
        return IncrementResult(dt, st, pc.copy(), p_nodal.copy(), torn.copy(), n_new, total, residuals, p_mech=p_mech,
                               volume_residual=vol_residuals[-1], pinned=pinned_any, limit_tears=n_limit,
                               liquid=liquid, solid=solid)

    def _clusters_changed(self, lab, m: int) -> None:
        """Tears changed the clusters to ``lab`` (``m`` of them): the accelerator forgets what it learnt, or
        with coupling.reuse_across_tears carries it onto the new clusters (Accelerator.remap); also called at
        the start of an increment, when the clusters may differ from the last round's."""
        if not self.cp.reuse_across_tears:
            self.acc.forget()
            return
        old = self.acc_clusters
        self.acc_clusters = (lab.copy(), int(m))
        if old is not None and not (old[1] == m and np.array_equal(old[0], lab)):
            self.acc.remap(self.cl.transfer(old[0], old[1], lab, m))

    def bracket(self, m: int) -> Bracket:
        """A fresh per-cluster bracket within the admissible pressures p_a -+ gamma cos(Theta) / h_closed."""
        P = self.gamma / max(self.h_closed, 1e-300)
        return Bracket(m, self.p_a - P, self.p_a + P)

    def swept_volume(self, width, w_start, lab, m) -> np.ndarray:
        """Per cluster: M_j = sum A_c |w_c - w_c,start| [m3], the volume the channel walls swept."""
        sel = lab >= 0
        return np.bincount(lab[sel], weights=(self.cl.area * np.abs(width - w_start))[sel], minlength=m)

    def volume_residual(self, x, hx, width, lab, m, motion) -> np.ndarray:
        """Per cluster: the liquid volume the flow and the mechanics disagree on, over the volume the
        channel walls swept in the round's first evaluation [-].

        For cluster j with liquid volume V_j = sum A_c w_c, the flow's answer H_j(x) differs from the
        pressure x_j the mechanics carried by the compression K_l dV / V_j of a volume mismatch dV, so
        dV_j = V_j |H_j - x_j| / K_l, set against the motion M_j of the first evaluation of the round
        (the walls moving under the previous pressure: the scale of what the coupling has to balance;
        taken once per round so that an iterate squeezing every channel shut cannot inflate it) plus
        V_j abs_tol / K_l (so that an increment whose walls hardly move is held to abs_tol in pressure).
        Dimensionless: 1e-3 means the partners disagree on 0.1% of the volume that moved.
        """
        if m == 0:
            return np.zeros(0)
        sel = lab >= 0
        V = np.bincount(lab[sel], weights=(self.cl.area * width)[sel], minlength=m)
        dV = V * np.abs(hx - x) / self.K_l
        # floor: the compression of an abs_tol change of pressure (an increment whose walls hardly move
        # must still balance to ~volume_tol x abs_tol in pressure)
        return dV / (motion + V * self.cp.abs_tol / self.K_l + 1e-300)

    def _check_quasi_static(self, st, n_new, torn):
        """An accepted increment must be quasi-static: the non-affine kinetic energy of the grains below
        mechanics.ke_ratio_max of their elastic energy (else it is retried with a shorter increment); and a
        static mechanics that regularises must not be a mechanism: its regularisation (the drag that holds
        grains nothing else holds) at most ``mechanism_ratio`` of its largest force, else the grains have no
        static equilibrium (the reference mechanics held a grain whose channels had all torn but one by its
        drag, and moved it by millimetres: session 7). Checked once channels have torn (``torn``, the
        increment's torn set)."""
        if st.elastic > 0 and st.kinetic_state > self.ke_ratio_max * st.elastic:
            raise CouplingDiverged(f"not quasi-static: kinetic/elastic energy {st.kinetic_state / st.elastic:.3e} > "
                                   f"mechanics.ke_ratio_max = {self.ke_ratio_max:g}", n_new, "dynamic")
        reg = getattr(self.mech, "last_regularisation", None)
        # (only once channels have torn: before, the grains form a structure and the ratio is that of the
        # drag's weights, up to 0.03 with a near-coincident pair whose contact is 1e3 x stiffer)
        if (self.mechanism_ratio is not None and reg is not None and reg > self.mechanism_ratio
                and bool(np.any(torn))):
            raise CouplingDiverged(f"the mechanics lost equilibrium (a mechanism: its regularisation carries {reg:.3g} "
                                   f"of its largest force > failure.mechanism_ratio = {self.mechanism_ratio:g})",
                                   n_new, "equilibrium")

    def _check_balanced(self, n_new, torn):
        """Once channels have torn (``torn``, the increment's torn set), an accepted DEM state must not have
        a grain that a force nothing balances drives: the largest grain's unbalanced force ratio of the
        mechanics' last advance (NaN for a static mechanics: not checked) at most ``unbalanced_grain_max``,
        else the increment is not quasi-static (halved, then judged by the static reference). The kinetic
        test misses such a grain: the settle restarts each block of steps from rest, so a grain kept
        accelerating by an unbalanced force ends every block slow while it drifts (400-grain gs094 seed 3:
        22.7 at strain 0.038, then a channel wider than the RVE)."""
        limit = self.unbalanced_grain_max
        r = float(getattr(self.mech, "last_unbalanced_grain", float("nan")))
        if limit is not None and bool(np.any(torn)) and r > limit:
            raise CouplingDiverged(f"not quasi-static: grain {getattr(self.mech, 'last_unbalanced_at', -1)} is left "
                                   f"with an unbalanced force of {r:.3g} x the mean channel force > "
                                   f"mechanics.unbalanced_grain_max = {limit:g}", n_new, "dynamic")

    # --- checkpoint (workflow/checkpoint.py) ---------------------------------------------------
    def checkpoint_state(self) -> dict:
        """The loop's state between increments (plain arrays and numbers), its accelerator's and the
        solidification clock included."""
        solid = {} if self.solid is None else {"solid_time": self.solid.time}
        acc_cl = {} if self.acc_clusters is None else {"acc_labels": self.acc_clusters[0].copy(),
                                                        "acc_m": np.array(self.acc_clusters[1])}
        return {**interface_state(self), "acc": self.acc.checkpoint_state(), **solid, **acc_cl}

    def restore_state(self, d: dict) -> None:
        restore_interface(self, d)
        self.acc.restore_state(d["acc"])
        self.acc_clusters = (np.array(d["acc_labels"], dtype=np.int64), int(d["acc_m"])) if "acc_labels" in d else None
        if self.solid is not None:
            self.solid.time = float(d["solid_time"])


def initial_interface(loop, ms, p_channel: float) -> None:
    """A loop's state before the first increment: C channels, none torn, the solidified full widths,
    ``p_channel`` [Pa] on every channel."""
    loop.C = len(ms.channels.half_width)
    loop.torn = np.zeros(loop.C, dtype=bool)
    loop.width = 2 * ms.channels.half_width.copy()
    loop.p_channel = np.full(loop.C, p_channel, dtype=float)
    loop.p_dev = np.zeros(loop.C)      # each channel's deviation from its cluster mean, last accepted field [Pa]
    loop.deferred = np.zeros(loop.C, dtype=bool)   # torn at the end of the last increment, liquid not yet delivered


def interface_state(loop) -> dict:
    """What a loop carries from one increment to the next: torn set, widths, channel and nodal pressures, the
    channel pressures' deviations from their cluster means."""
    return {"torn": loop.torn.copy(), "width": loop.width.copy(), "p_channel": loop.p_channel.copy(),
            "p_nodal": None if loop.p_nodal is None else loop.p_nodal.copy(), "p_dev": loop.p_dev.copy(),
            "deferred": loop.deferred.copy()}


def restore_interface(loop, d: dict) -> None:
    loop.torn = np.array(d["torn"], dtype=bool)
    loop.width = np.array(d["width"], dtype=float)
    loop.p_channel = np.array(d["p_channel"], dtype=float)
    loop.p_nodal = None if d["p_nodal"] is None else np.array(d["p_nodal"], dtype=float)
    loop.p_dev = np.array(d["p_dev"], dtype=float)
    loop.deferred = np.array(d.get("deferred", np.zeros(len(loop.torn))), dtype=bool)
