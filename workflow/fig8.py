"""Fig. 8: tensile strength sigma_max (mean +- std over seeds) against g_s from the coupled model.

``python -m workflow fig8 [--set key=value ...]`` (``make fig8``) is the sweep declared in the [sweep]
table of cases/fig8.toml (g_s x seeds of the gs094 test), run by workflow/sweep.py:
results/fig8/sweep/ holds sweep.csv, points.csv, sweep.h5 and fig8.png. The experimental curve of
Ludwig et al. (2005) is not drawn: its numbers were not found in any public copy.
"""
from __future__ import annotations


def main(overrides) -> int:
    from .sweep import main as sweep
    return sweep("fig8", "", overrides)
