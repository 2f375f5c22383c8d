"""Back-diffusion model (workflow/solidification/microsegregation.py): absolute checks, not only limits.

1. The solid's diffusion operator in the volume coordinate v = (x/H)^3 against an exact decay mode
   of the same problem in the physical coordinate x (radial diffusion in a cone, area ~ x^2) with the
   front held at s = H f^(1/3): C - C* = A sin(pi x/s)/(pi x/s) exp(-D pi^2 t / s^2).
2. The whole model (moving front, solute balance, diffusion, the 9 D_s/H^2 of the coordinate change)
   against an independent solution of the same physics written here in x: a Landau front-fixing
   transform xi = x/s on Chebyshev points, the front moved by the Stefan condition and integrated by
   Radau with tight tolerances. It shares no code and no coefficient with the module.

No published back-diffusion f_s(T) curve for Al-2wt%Cu with numbers was found (the docs and pages
corpora give only Al-4.5/5Cu studies and phase-diagram pages), so there is no check against one.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from workflow.config import build_case
from workflow.solidification import alloy_of
from workflow.solidification.microsegregation import _diffuse, solidify_pyramid

D_S = 1.0e-13          # [m2/s] the default diffusivity of Cu in solid Al
RATE = 1.0             # [K/s]


@pytest.fixture(scope="module")
def alloy():
    return alloy_of(build_case({})["material"])


def _mode_integral(v, f):
    """Antiderivative in v of sin(pi r)/(pi r), r = (v/f)^(1/3) (dv = 3 f r^2 dr)."""
    r = (v / f) ** (1.0 / 3.0)
    return 3 * f / np.pi * (np.sin(np.pi * r) / np.pi ** 2 - r * np.cos(np.pi * r) / np.pi)


def test_solid_decay_mode_with_the_front_held():
    # 200 equal shells in v up to f = 0.5, initialised to the shell means of the first radial mode,
    # C* = 0 at the front; 200 backward-Euler steps to t = 1/lambda, lambda = D pi^2 / s^2 (the rate
    # the pyramid gives, s = H f^(1/3)). Against the backward-Euler decay of the exact mode,
    # (1 + lambda dt)^-n, the time error is removed and only the spatial one is left: measured 6.2e-5
    # at 200 shells (1.9e-4 at 100, 1.9e-5 at 400: second order); tolerance 2e-4. A wrong rate (e.g.
    # the coefficient 9 D/H^2 replaced by D/H^2, or another area exponent) is off by O(1).
    H, f, n = 4e-5, 0.5, 200
    s = H * f ** (1 / 3)
    lam = D_S * np.pi ** 2 / s ** 2
    vol = np.full(n, f / n)
    c = np.diff(_mode_integral(np.linspace(0.0, f, n + 1), f)) / vol
    m0 = vol @ c
    dt = 1.0 / lam / n
    for _ in range(n):
        c = _diffuse(vol, c, f, 9.0 * D_S / H ** 2 * dt, 0.0)
    assert (vol @ c) / m0 == pytest.approx((1 + lam * dt) ** -n, rel=2e-4)
    assert (vol @ c) / m0 == pytest.approx(np.exp(-1.0), rel=3e-3)   # the continuous decay, BE error 1/(2n)


def _chebyshev(N):
    """Chebyshev points x_j = cos(pi j / N) on [-1, 1] and the differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.r_[2.0, np.ones(N - 1), 2.0] * (-1.0) ** np.arange(N + 1)
    X = x[:, None] - x[None, :]
    D = np.outer(c, 1 / c) / (X + np.eye(N + 1))
    return D - np.diag(D.sum(axis=1)), x


def reference_fraction(alloy, H, D_s, rate, C_l, N=31, eps=1e-6):
    """Solid fraction f = (s/H)^3 at the liquid compositions ``C_l`` (increasing), solved in x.

    dC/dt = D (1/x^2) d/dx (x^2 dC/dx) on 0 < x < s, C(s) = k C_l, regular at x = 0; liquid uniform at
    C_l(t) = C0 - Tdot t / m_l. Mapped to xi = x/s in [-1, 1] (even solution, N odd: no node at 0):
        dC/dt|_xi = D/s^2 (C'' + 2 C'/xi) + xi (ds/dt / s) C'.
    Front (the time derivative of the solute balance, the flux into the solid D dC/dx s^2 over H^3/3):
        (1 - k) C_l df/dt = (1 - f) dC_l/dt + 3 D s^2 (dC/dx)(s) / H^3,   s = H f^(1/3).
    Starts from Scheil at C_l = C0 (1 + eps) (the solid there is 1e-6 of the pyramid).
    """
    D1, x = _chebyshev(N)
    D2 = D1 @ D1
    k = alloy.k
    dCl = -rate / alloy.m_l
    xi = x[1:N]

    def rhs(t, y):
        cl = alloy.C0 + dCl * t
        f = y[-1]
        c = np.r_[k * cl, y[:-1], k * cl]
        d1, d2 = D1 @ c, D2 @ c
        s = H * f ** (1 / 3)
        fdot = ((1 - f) * dCl + 3 * D_s * s ** 2 * (d1[0] / s) / H ** 3) / ((1 - k) * cl)
        dc = D_s / s ** 2 * (d2[1:N] + 2 * d1[1:N] / xi) + xi * fdot / (3 * f) * d1[1:N]
        return np.r_[dc, fdot]

    f0 = 1 - (1 + eps) ** (1 / (k - 1))
    y0 = np.r_[k * alloy.C0 * (1 - f0 * np.abs(xi) ** 3) ** (k - 1), f0]
    t = (np.asarray(C_l) - alloy.C0) / dCl
    sol = solve_ivp(rhs, (alloy.C0 * eps / dCl, t[-1]), y0, method="Radau", t_eval=t, rtol=1e-10, atol=1e-13)
    assert sol.success
    return sol.y[-1]


@pytest.mark.parametrize("H, rate", [(3e-5, 1.0), (5e-5, 1.0), (2e-5, 4.0)])
def test_back_diffusion_against_an_independent_solution(alloy, H, rate):
    # Fourier numbers D t_f / H^2 = 0.012, 0.004, 0.007 (t_f = 105 s / rate to the eutectic): the solid
    # fraction at the eutectic is 0.994 / 0.981 / 0.986 here, Scheil 0.966. The reference is converged
    # to 4e-8 (N = 31 against N = 61 and eps = 1e-7). The module at 400 steps is within 3.1e-4 /
    # 2.6e-4 / 2.8e-4 of it over the whole path (1600 steps: 9.7e-5 / 8.6e-5 / 9.1e-5, first order);
    # tolerances 1e-3 at 400 steps and 2e-4 at 1600. The coefficient 9 D_s/H^2 -> D_s/H^2 is off by
    # 2.0e-2 / 1.2e-2, 12x the first tolerance; 10 D_s/H^2 by 1.3e-3 at 1600 steps (6x the second).
    T, fs = solidify_pyramid(alloy, H, D_S, rate, 400)
    ref = reference_fraction(alloy, H, D_S, rate, alloy.C_l(T[1:]))
    assert np.abs(fs[1:] - ref).max() < 1e-3
    assert fs[-1] == pytest.approx(ref[-1], abs=5e-4)
    T, fs = solidify_pyramid(alloy, H, D_S, rate, 1600)
    ref = reference_fraction(alloy, H, D_S, rate, alloy.C_l(T[1:]))
    assert np.abs(fs[1:] - ref).max() < 2e-4                       # it converges to the reference


def test_two_shell_step_written_out():
    # backward Euler on two shells [0, 0.1], [0.1, 0.3], front at 0.3 held at C* = 1: conductances
    # v^(4/3) / distance at the shared edge (centres 0.05, 0.2) and at the front (half a shell away)
    vol, c, a = np.array([0.1, 0.2]), np.array([0.2, 0.5]), 0.01
    g01 = 0.1 ** (4 / 3) / (0.2 - 0.05)
    gf = 0.3 ** (4 / 3) / (0.3 - 0.2)
    M = np.array([[0.1 + a * g01, -a * g01], [-a * g01, 0.2 + a * g01 + a * gf]])
    expected = np.linalg.solve(M, [0.1 * 0.2, 0.2 * 0.5 + a * gf * 1.0])
    assert _diffuse(vol, c, 0.3, a, 1.0) == pytest.approx(expected, rel=1e-13)
