"""Ludwik creep (n = 0) of an elastic overlap held at fixed total closure, integrated exactly.

d(delta_e)/dt = -rate (delta_e)^(1/m),  rate = d (k / (A k_s))^(1/m)  [m^(1 - 1/m)/s]
(d: member length [m], k: its stiffness [N/m], A: its cross-section [m2], k_s, m: Ludwik's law
sigma = k_s epsdot^m). Solution over dt, with q = 1/m:
delta_e(dt) = (delta_e^(1-q) + (q - 1) rate dt)^(1/(1-q)).
Used by the YADE server (contacts and bonds) and by the reference mechanics; numpy only, so Debian's
python3 can import it too.
"""
from __future__ import annotations

import numpy as np


def relaxed_overlap(de, length, k, area, k_s, m, dt):
    """Elastic overlap left after creeping for dt [m]; ``de`` >= 0 [m] (scalar or array)."""
    q = 1.0 / m
    rate = length * (k / (area * k_s)) ** q
    return (np.asarray(de, float) ** (1 - q) + (q - 1) * rate * dt) ** (1 / (1 - q))
