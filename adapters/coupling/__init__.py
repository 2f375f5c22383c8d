"""Coupling of the mechanics and flow solvers, increment by increment (paper section 2.5)."""
from .acceleration import make_accelerator, converged  # noqa: F401 (the package's public names)
from .loop import IncrementLoop, IncrementResult, CouplingDiverged, REASONS  # noqa: F401 (the package's public names)
