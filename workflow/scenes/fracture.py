"""When a tensile test has fractured (bulk fracture), from the stress history and the coupling's failures.

With sigma_max the largest stress so far [Pa] and eps_at_max its strain:
- stress criterion: after the maximum (strain > eps_at_max), sigma < failure.fracture_stress_fraction x
  sigma_max ends the test, ``end = "fractured (stress below fracture_stress_fraction of sigma_max)"``;
- unstable crack growth: an increment that fails after all its halvings because the grains lost static
  equilibrium (or, in the monolithic scheme, because Newton failed) once tearing has begun and the last
  recorded stress is below 0.8 sigma_max: the quasi-static solution no longer exists,
  ``end = "fractured (unstable crack growth)"``. Tears counted inside that failed increment are never
  reported: they were not verified.
A suction scene never fractures; a test that does neither ends at mechanics.max_strain.
"""
from __future__ import annotations

import numpy as np


class FractureCriterion:
    def __init__(self, kind: str, fracture_stress_fraction: float, monolithic: bool):
        self.applies = kind == "tensile"
        self.fraction = fracture_stress_fraction
        self.monolithic = monolithic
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

    def unstable_growth(self, exc, torn_any: bool, last_stress: float | None) -> bool:
        """Whether the failed increment ``exc`` (CouplingDiverged) is unstable crack growth."""
        lost = ((exc.reason == "equilibrium" or self.monolithic) and torn_any
                and last_stress is not None and last_stress < 0.8 * self.sigma_max)
        if self.applies and self.sigma_max > 0 and lost:
            self.status = "fractured (unstable crack growth)"
            self.unstable = exc.tears
            return True
        return False
