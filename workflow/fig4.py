"""Fig. 4: K S_s^2 against g_s from the flow module with the Carman-Kozeny line (1 - g_s)^3 / 5.

``python -m workflow fig4 [--set key=value ...]`` (``make fig4``) is the sweep declared in the [sweep]
table of cases/fig4.toml: one permeability run per g_s on the same tessellation (geometry.seed fixed),
run by workflow/sweep.py; results/fig4/sweep/ holds sweep.csv (KSs2, carman_kozeny and their ratio per
g_s), points.csv, sweep.h5 and fig4.png.
"""
from __future__ import annotations


def main(overrides) -> int:
    from .sweep import main as sweep
    return sweep("fig4", "", overrides)
