"""1D micro-segregation in a pyramid: infinite mixing in the liquid, back-diffusion in the solid.

A pyramid of height H solidifies from its apex; with the solid front at distance s from the apex its
solid fraction is f_s = (s/H)^3, so the 1D problem has a cross-section ~ x^2. In the volume coordinate
v = (x/H)^3 in [0, 1], Fick's law in the solid reads

    dC_s/dt = (9 D_s / H^2) d/dv ( v^(4/3) dC_s/dv ),        0 < v < f_s,

with C_s = k C_l at the front (v = f_s), no flux at the apex, and the liquid uniform at the liquidus
composition C_l(T) = (T - T_m)/m_l. The temperature falls at a uniform rate |Tdot| [K/s]. The front
position follows from the solute balance of the whole pyramid, exactly conserved at each step:

    int_0^{f_s} C_s dv + C_l (1 - f_s) = C0.

Discretisation: one solid shell per temperature step (a Lagrangian grid in v), formed at the mean
interface composition of the step; the shells diffuse implicitly (finite volumes, backward Euler);
the balance is linear in the new f_s. Steps are uniform in ln C_l from C0 to C_eut. Limits:
D_s = 0 gives Scheil, f_s = 1 - (C_l/C0)^(1/(k-1)); D_s -> infinity gives the lever rule,
f_s = (C_l - C0)/(C_l (1 - k)) (both are verified in tests/). When C_l reaches C_eut the rest is
eutectic at T_eut. The problem depends on H only through the Fourier number D_s t / H^2, so it is
solved once on a table of heights and interpolated in ln H.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_banded


@dataclass(frozen=True)
class Alloy:
    C0: float       # [wt%]
    k: float        # [-]
    m_l: float      # [K/wt%]
    T_m: float      # [K]
    T_eut: float    # [K]
    C_eut: float    # [wt%]

    @property
    def T_liq(self) -> float:
        return self.T_m + self.m_l * self.C0

    def C_l(self, T):
        return (np.asarray(T) - self.T_m) / self.m_l


def scheil(alloy: Alloy, T) -> np.ndarray:
    cl = np.clip(alloy.C_l(T), alloy.C0, alloy.C_eut)
    return 1.0 - (cl / alloy.C0) ** (1.0 / (alloy.k - 1.0))


def lever(alloy: Alloy, T) -> np.ndarray:
    cl = np.maximum(alloy.C_l(T), alloy.C0)
    return np.minimum((cl - alloy.C0) / (cl * (1.0 - alloy.k)), 1.0)


def solidify_pyramid(alloy: Alloy, H: float, D_s: float, cooling_rate: float, n_steps: int):
    """Solid fraction of one pyramid on the temperature grid, down to T_eut (primary phase only).

    Returns (T, f_s) with T decreasing from T_liq to T_eut; f_s stops growing once it reaches 1.
    ``D_s = inf`` selects the lever limit exactly (uniform solid at k C_l).
    """
    cl = alloy.C0 * np.exp(np.linspace(0.0, np.log(alloy.C_eut / alloy.C0), n_steps + 1))
    T = alloy.T_m + alloy.m_l * cl
    fs = np.zeros(n_steps + 1)
    vol = np.zeros(n_steps)      # shell volumes in v
    conc = np.zeros(n_steps)     # shell compositions
    nsh = 0
    fs_now = 0.0
    coef = 9.0 * D_s / H ** 2 if np.isfinite(D_s) else np.inf
    k = alloy.k
    for i in range(1, n_steps + 1):
        dt = (T[i - 1] - T[i]) / cooling_rate
        ci = k * cl[i]
        if fs_now >= 1.0:
            fs[i] = 1.0
            continue
        if nsh and np.isinf(coef):
            conc[:nsh] = ci
        elif nsh and coef > 0.0:
            conc[:nsh] = _diffuse(vol[:nsh], conc[:nsh], fs_now, coef * dt, ci)
        q_old = float(vol[:nsh] @ conc[:nsh])
        c_new = ci if np.isinf(coef) else 0.5 * k * (cl[i - 1] + cl[i])
        # q_old + (f - fs_now) c_new + cl_i (1 - f) = C0, linear in f
        f = (alloy.C0 - q_old + fs_now * c_new - cl[i]) / (c_new - cl[i])
        if f >= 1.0:
            f = 1.0
        dv = f - fs_now
        if dv > 0.0:
            vol[nsh] = dv
            conc[nsh] = c_new
            nsh += 1
        fs_now = max(fs_now, f)
        fs[i] = fs_now
    return T, fs


def _diffuse(vol, conc, fs, coef_dt, c_front):
    """One backward-Euler step of d/dt C = coef d/dv(v^(4/3) dC/dv) on shells, C = c_front at v = fs."""
    edges = np.concatenate([[0.0], np.cumsum(vol)])
    centres = 0.5 * (edges[:-1] + edges[1:])
    n = len(vol)
    # conductance between shell j and j+1 at edges[j+1]; front at edges[n] = fs (half-shell distance)
    g = np.zeros(n)
    if n > 1:
        g[:-1] = edges[1:-1] ** (4.0 / 3.0) / (centres[1:] - centres[:-1])
    g_front = fs ** (4.0 / 3.0) / max(fs - centres[-1], 1e-300)
    a = coef_dt
    diag = vol.copy()
    diag[:-1] += a * g[:-1]
    diag[1:] += a * g[:-1]
    diag[-1] += a * g_front
    rhs = vol * conc
    rhs[-1] += a * g_front * c_front
    ab = np.zeros((3, n))
    ab[0, 1:] = -a * g[:-1]
    ab[1] = diag
    ab[2, :-1] = -a * g[:-1]
    return solve_banded((1, 1), ab, rhs)


@dataclass
class SolidificationTable:
    """f_s(T, H) on a temperature grid and a table of heights, for interpolation."""
    T: np.ndarray          # (nT,) decreasing [K]
    heights: np.ndarray    # (nH,) increasing [m]
    fs: np.ndarray         # (nH, nT)

    def fraction(self, H: np.ndarray, T_index: int) -> np.ndarray:
        col = self.fs[:, T_index]
        if len(self.heights) == 1:
            return np.full(len(H), col[0])
        return np.interp(np.log(H), np.log(self.heights), col)


def build_table(alloy: Alloy, heights: np.ndarray, model: str, D_s: float, cooling_rate: float,
                n_steps: int, n_heights: int) -> SolidificationTable:
    lo, hi = float(np.min(heights)), float(np.max(heights))
    Hs = np.geomspace(lo, hi, n_heights) if hi > lo * (1 + 1e-9) else np.array([lo])
    if model == "scheil":
        D_s = 0.0
    elif model == "lever":
        D_s = np.inf
    rows = []
    T = None
    for H in Hs:
        T, fs = solidify_pyramid(alloy, H, D_s, cooling_rate, n_steps)
        rows.append(fs)
        if D_s == 0.0 or np.isinf(D_s):     # independent of H
            rows = [fs] * len(Hs)
            break
    return SolidificationTable(T=T, heights=Hs, fs=np.asarray(rows))


def fractions_at_temperature(table: SolidificationTable, pyr_height, T: float) -> np.ndarray:
    """Solid fraction of pyramids of heights ``pyr_height`` [m] at temperature T [K], T_eut <= T <= T_liq:
    linear in T between the grid temperatures (as :func:`state_at_solid_fraction` interpolates)."""
    Tg = table.T
    if not Tg[-1] <= T <= Tg[0]:
        raise ValueError(f"temperature {T:.6g} K outside the solidification path [{Tg[-1]:.6g}, {Tg[0]:.6g}] K")
    j = min(max(int(np.searchsorted(-Tg, -T)), 1), len(Tg) - 1)    # Tg[j - 1] >= T >= Tg[j]
    a = (Tg[j - 1] - T) / (Tg[j - 1] - Tg[j])
    return (1 - a) * table.fraction(pyr_height, j - 1) + a * table.fraction(pyr_height, j)


@dataclass
class SolidState:
    gs: float                # RVE solid fraction reached
    temperature_K: float
    eutectic: bool           # the target lies on the eutectic plateau
    pyramid_fs: np.ndarray   # (P,) solid fraction of each pyramid


def state_at_solid_fraction(table: SolidificationTable, pyr_height, pyr_volume, box_volume: float,
                            target_gs: float, T_eut: float) -> SolidState:
    """Temperature at which the RVE reaches ``target_gs`` and the solid fraction of every pyramid.

    Above the eutectic: linear interpolation in T between grid temperatures of the pyramid fractions.
    On the eutectic plateau (target above the primary solid fraction at T_eut), every pyramid's liquid
    fraction is scaled by the same factor (1 - target)/(1 - g_s,eut): the plateau is isothermal and the
    model carries no heat balance to tell the pyramids apart.
    """
    w = pyr_volume / box_volume
    gs_T = np.array([w @ table.fraction(pyr_height, j) for j in range(len(table.T))])
    if target_gs > gs_T[-1]:
        fs_eut = table.fraction(pyr_height, len(table.T) - 1)
        scale = (1.0 - target_gs) / (1.0 - gs_T[-1])
        fs = 1.0 - (1.0 - fs_eut) * scale
        return SolidState(float(w @ fs), T_eut, True, fs)
    j = int(np.searchsorted(gs_T, target_gs))   # gs_T is non-decreasing along the grid
    j = max(j, 1)
    g0, g1 = gs_T[j - 1], gs_T[j]
    a = 0.0 if g1 == g0 else (target_gs - g0) / (g1 - g0)
    fs = (1 - a) * table.fraction(pyr_height, j - 1) + a * table.fraction(pyr_height, j)
    T = (1 - a) * table.T[j - 1] + a * table.T[j]
    return SolidState(float(w @ fs), float(T), False, fs)
