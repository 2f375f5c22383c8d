"""When a tensile test has fractured (bulk fracture), from the stress history and the coupling's failures.

With sigma_max the largest stress so far [Pa] and eps_at_max its strain:
- stress criterion: after the maximum (strain > eps_at_max), sigma < failure.fracture_stress_fraction x
  sigma_max ends the test, ``end = "fractured (stress below fracture_stress_fraction of sigma_max)"``;
- unstable crack growth: an increment that fails after all its halvings because the grains lost static
  equilibrium or did not come to rest (or, in the monolithic scheme, because Newton failed) once tearing
  has begun and the last recorded stress is below failure.unstable_stress_fraction (0.8) x sigma_max, and
  the static reference mechanics
  given the same torn set and pressures has no equilibrium either (its mechanism regularisation carries
  more than failure.mechanism_ratio of its largest contact force, or Newton finds none; the monolithic
  scheme is that check itself): the quasi-static solution no longer exists,
  ``end = "fractured (unstable crack growth)"``. Tears counted inside that failed increment are never
  reported: they were not verified. Where the static grains still hold, the failure is the run's.
A suction scene never fractures; a test that does neither ends at mechanics.max_strain.
"""
from __future__ import annotations

import numpy as np


class FractureCriterion:
    def __init__(self, kind: str, fracture_stress_fraction: float, monolithic: bool, mechanism_ratio: float = 1e-2,
                 unstable_stress_fraction: float = 0.8):
        self.applies = kind == "tensile"
        self.fraction = fracture_stress_fraction
        self.unstable_fraction = unstable_stress_fraction
        self.monolithic = monolithic
        self.mechanism_ratio = mechanism_ratio
        self.static_ratio = None    # the static check's mechanism ratio, where it was made
        self.sigma_max, self.eps_at_max = -np.inf, 0.0
        self.status = "max_strain"
        self.unstable = 0           # tears counted in the failed increment of unstable crack growth

    def observe(self, strain: float, sigma: float) -> None:
        """An accepted increment at ``strain`` with stress ``sigma`` [Pa]."""
        if sigma > self.sigma_max:
            self.sigma_max, self.eps_at_max = sigma, strain

    def fractured(self, strain: float, sigma: float) -> bool:
        """The stress criterion on the increment just observed."""
        if (self.applies and self.sigma_max > 0 and sigma < self.fraction * self.sigma_max
                and strain > self.eps_at_max):
            self.status = "fractured (stress below fracture_stress_fraction of sigma_max)"
            return True
        return False

    def unstable_growth(self, exc, torn_any: bool, last_stress: float | None, static=None) -> bool:
        """Whether the failed increment ``exc`` (CouplingDiverged) is unstable crack growth; ``static()``
        gives the static reference mechanics' mechanism ratio for the partitioned scheme."""
        lost = ((exc.reason in ("equilibrium", "dynamic") or self.monolithic) and torn_any
                and last_stress is not None and last_stress < self.unstable_fraction * self.sigma_max)
        if lost and not self.monolithic and static is not None and self.applies and self.sigma_max > 0:
            self.static_ratio = static()
            lost = self.static_ratio > self.mechanism_ratio
        if self.applies and self.sigma_max > 0 and lost:
            self.status = "fractured (unstable crack growth)"
            self.unstable = exc.tears
            return True
        return False
