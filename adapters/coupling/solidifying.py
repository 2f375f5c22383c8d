"""Solidification during a coupled test (effects.solidification with a tensile scene): the loop's component.

The channel widths are the solidified part plus the grains' motion,

    w_c(t) = max(0, 2 h_c(T(t)) + (u_b - u_a) . n_c)        [m],   T(t) = T_0 - |Tdot| t,

with h_c(T) the half-width the micro-segregation path gives at temperature T (``path.at_time(t)``: the
SM's cooling, workflow/solidification/cooling.py). Before each increment [t, t + dt] (every attempt,
halvings included) the component hands the mechanics the half-widths at t + dt
(``MechanicsSolver.set_half_width``: the contact closes at the new gap, the channel shear stiffness is
E_c A / (2 max(h, h_min))) and computes the solidification speed of each channel's interfaces over the
increment, v*_c = (h_c(t) - h_c(t + dt)) / dt [m/s]. What the flow sees, per channel:
- the walls' own opening rate (the grains' motion), wdot_c + 2 v*_c with wdot_c = (w_c - w_c,start) / dt:
  the front's advance changes the width but moves no liquid through the network;
- with effects.shrinkage the 2 beta v*_c source of eq. 2 (adapters/flow/shrinkage.py), the liquid the
  denser solid draws.
A channel that starts or ends the increment closed (w = 0, grains in contact) has no liquid to solidify:
v*_c = 0 there. The liquid the increment turned into solid, dt sum 2 (1 + beta) v*_c A_c over the wet
channels [m3] (beta = 0 without effects.shrinkage: the solid then takes the liquid's volume), closes the
network's liquid balance (start = volume + compression + faces + crack + lost + solidified; its test,
tests/integration/test_cooling_tensile.py, fails by ~1% of the volume per increment without the + 2 v*
of the walls' rate). The volumes the walls' opening gave, dt sum A_c (wdot_c + 2 v*_c), and the shrinkage
drew, dt sum 2 beta v*_c A_c, go to the history; the split of the pressure drop is workflow/cooling.py's.
The grains' masses and the DEM step stay those of the start. What the thinner channels do to the shear
stiffness goes to the history too: the growth of the summed channel shear stiffness over all channels,
sum_c A_c / max(h_c(t), h_min) over its value at t = 0, and the largest growth of one channel [-]
(docs/deformation.md).
"""
from __future__ import annotations

import numpy as np


class SolidifyingChannels:
    """``path`` with ``at_time(t)`` -> a state with ``half_width`` (C,) [m], ``gs`` [-] and ``temperature_K``
    [K]; ``mech`` the mechanics solver (``set_half_width``); ``flow`` the flow participant (None in a dry
    test); ``beta`` the shrinkage factor when the flow carries the 2 beta v* source (effects.shrinkage),
    else 0 (no source); ``h_min`` [m] the lower bound of h in the channel shear stiffness and ``area`` (C,)
    [m2] the channels' areas (both only for the stiffness growth the history records)."""

    def __init__(self, path, mech, flow=None, beta: float = 0.0, *, h_min: float, area):
        self.path, self.mech = path, mech
        self.shrinkage = None if flow is None else flow.shrinkage
        self.beta = float(beta) if self.shrinkage is not None else 0.0
        self.time = 0.0
        self.start = path.at_time(0.0)
        self.end = self.start
        self.v_star = np.zeros(len(self.start.half_width))
        self.h_min, self.area = float(h_min), np.asarray(area, float)
        self._ks0 = self.area / np.maximum(self.start.half_width, self.h_min)

    def prepare(self, dt: float) -> None:
        """The increment [time, time + dt]: the mechanics' half-widths at its end, v* over it."""
        self.start = self.path.at_time(self.time)
        self.end = self.path.at_time(self.time + dt)
        self.v_star = np.maximum(self.start.half_width - self.end.half_width, 0.0) / dt
        self.mech.set_half_width(self.end.half_width)

    def speeds(self, width: np.ndarray, w_start: np.ndarray) -> np.ndarray:
        """v* [m/s] of the channels that hold liquid at both ends of the increment (zero where closed)."""
        return np.where((np.asarray(w_start) > 0) & (np.asarray(width) > 0), self.v_star, 0.0)

    def flow_rates(self, width: np.ndarray, w_start: np.ndarray, dt: float) -> np.ndarray:
        """The walls' opening rate wdot + 2 v* per channel [m/s] for the flow, with the shrinkage component
        given this iterate's v*."""
        v = self.speeds(width, w_start)
        if self.shrinkage is not None:
            self.shrinkage.set_rate(v)
        return (width - w_start) / dt + 2 * v

    def volumes(self, width, w_start, wet, area, dt: float) -> dict:
        """The increment's volumes [m3] over the ``wet`` channels of ``area`` [m2]: solidified (the liquid turned
        into solid), shrinkage (drawn by the denser solid) and deformation (the walls' opening), with the
        temperature [K] and g_s [-] at its end."""
        v = self.speeds(width, w_start)
        wet = np.asarray(wet, bool)
        return {"solidified": dt * float((2 * (1 + self.beta) * v * area)[wet].sum()),
                "shrinkage": dt * float((2 * self.beta * v * area)[wet].sum()),
                "deformation": float((((width - w_start) + 2 * v * dt) * area)[wet].sum()),
                "temperature_K": float(self.end.temperature_K), "gs": float(self.end.gs), **self.stiffness_growth()}

    def stiffness_growth(self) -> dict:
        """The channel shear stiffness E_c A / (2 max(h, h_min)) at the increment's end against the start of
        the test: summed over all channels, and the largest ratio of one channel [-]."""
        ks = self.area / np.maximum(self.end.half_width, self.h_min)
        return {"shear_stiffness_growth": float(ks.sum() / self._ks0.sum()),
                "shear_stiffness_growth_max": float(np.max(ks / self._ks0))}

    def accept(self, dt: float) -> None:
        self.time += dt
