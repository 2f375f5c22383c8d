"""The shrinkage component of the flow participant: the 2 beta v* source of eq. 2 (effects.shrinkage).

Solidification moves both solid-liquid interfaces of a channel into the liquid at the speed v* [m/s]
(the full width 2h closes at 2 v*); the solid formed, 2 v* per unit channel area and unit time, is
denser than the liquid it replaces (beta = rho_s/rho_l - 1, ``material.beta``), so the network must
bring 2 beta v* [m/s] of liquid to each unit area of channel. The rate per channel is set by whoever
advances the solidification (the feeding scene: :mod:`workflow.solidification.cooling`, v* from the
micro-segregation model as the temperature falls) before each increment; the flow participant puts it
into every increment problem it builds (FlowProblem.v_star, assembled by both flow solvers). The
component exists only in a scene with effects.shrinkage: without it the problems carry no v* and no
solver assembles or receives the term.
"""
from __future__ import annotations

import numpy as np


class Shrinkage:
    """``beta`` [-]; ``v_star`` per channel [m/s] (zero until :meth:`set_rate`)."""

    def __init__(self, beta: float, n_channels: int):
        self.beta = float(beta)
        self.v_star = np.zeros(n_channels)

    def set_rate(self, v_star: np.ndarray) -> None:
        """The solidification speed of each channel's interfaces over the coming increment [m/s]."""
        v = np.asarray(v_star, float)
        if v.shape != self.v_star.shape or not np.all(np.isfinite(v)):
            raise FloatingPointError(f"shrinkage: v* must be {len(self.v_star)} finite values, one per channel")
        self.v_star = v.copy()

    def demand(self, area: np.ndarray, wet: np.ndarray) -> float:
        """The liquid volume per unit time [m3/s] solidification draws from the wet channels of area [m2]:
        sum 2 beta v* A (what the fed faces must deliver once the pressure is steady)."""
        return float(2 * self.beta * (self.v_star * area)[wet].sum())
