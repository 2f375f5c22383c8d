"""Solidification during a test (effects.solidification): the microstructure's path continued in time.

The temperature falls from the microstructure's T_0 at the uniform rate |Tdot| = solidification.cooling_rate
[K/s], T(t) = T_0 - |Tdot| t, along the micro-segregation path the SM solved at that same rate (the
f_s(T, H) table of back-diffusion, Scheil or lever, linear in T between its grid temperatures). At every
temperature each pyramid's f_s, hence every channel's half-width (channels.py: 2 h_f = sum V_p (1 - f_s,p)
/ A_f, the exact liquid volume) and the RVE's g_s, follow from it. Over an increment dt the solid fronts
on both faces of channel f advance at

    v*_f = (h_f(T) - h_f(T - |Tdot| dt)) / dt        [m/s]

(the full width closes at 2 v*), which conserves each channel's liquid exactly: sum_f 2 v*_f A_f dt is
the liquid volume the interior facets lose in the increment. v* feeds the 2 beta v* source of the flow
(adapters/flow/shrinkage.py). In the feeding scene the grains do not move; in a tensile test with
effects.solidification (adapters/coupling/solidifying.py) the same half-widths h_f(T(t)) are the
solidified part of the widths, w_f = 2 h_f(T(t)) + (u_b - u_a) . n, and :meth:`Cooling.at_time` gives them at
the loop's clock. The path ends at T_eut: below it the rest is eutectic, which the model cannot time
without a heat balance, so a cooling state there is refused (:meth:`Cooling.time_to_eutectic` says when).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .channels import channel_widths
from .microsegregation import fractions_at_temperature


@dataclass
class CoolingState:
    time_s: float
    temperature_K: float
    gs: float                 # RVE solid fraction [-]
    half_width: np.ndarray    # (C,) [m]
    v_star: np.ndarray        # (C,) solidification speed over the increment that ended here [m/s]


class Cooling:
    """``ms`` a Microstructure (with its table), ``cooling_rate`` |Tdot| [K/s]."""

    def __init__(self, ms, cooling_rate: float):
        if ms.solid.eutectic:
            raise ValueError(f"g_s = {ms.solid.gs:.6g} lies on the eutectic plateau (T = T_eut): the cooling path "
                             f"has no primary solidification left to follow")
        self.ms = ms
        self.rate = float(cooling_rate)
        self.box_volume = float(np.prod(ms.tess.box))
        T0 = float(ms.solid.temperature_K)
        self.state = self.at(T0, 0.0, np.zeros(len(ms.channels.half_width)))

    def at(self, T: float, time_s: float = 0.0, v_star: np.ndarray | None = None) -> CoolingState:
        """The state at temperature T [K] (T_eut <= T <= T_liq), with the given v* (default zero)."""
        fs = fractions_at_temperature(self.ms.table, self.ms.pyr.height, T)
        h = channel_widths(self.ms.tess, self.ms.pyr, fs).half_width
        v = np.zeros(len(h)) if v_star is None else v_star
        return CoolingState(time_s, T, float(self.ms.pyr.volume @ fs) / self.box_volume, h, v)

    def at_time(self, time_s: float) -> CoolingState:
        """The state time_s [s] after the start, T = T_0 - |Tdot| t (v* zero); ValueError past T_eut."""
        return self.at(float(self.ms.solid.temperature_K) - self.rate * time_s, time_s)

    def time_to_eutectic(self) -> float:
        """The time [s] the cooling takes from T_0 to T_eut, the end of the primary solidification path."""
        return (float(self.ms.solid.temperature_K) - float(self.ms.table.T[-1])) / self.rate

    def advance(self, dt: float) -> CoolingState:
        """The state dt [s] later, v* the mean front speed over that increment."""
        old = self.state
        new = self.at(old.temperature_K - self.rate * dt, old.time_s + dt)
        new.v_star = (old.half_width - new.half_width) / dt
        self.state = new
        return new
