"""Coupling acceleration (adapters/coupling/acceleration.py) on problems whose iterates are known exactly.

- constant relaxation: x + w (H(x) - x), a literal number;
- Aitken on a scalar affine map h(x) = a x + b: the second factor is the secant slope,
  w_1 = 1 / (1 - a), so the second update lands on the fixed point b / (1 - a) (round-off);
- IQN-ILS on an affine map of R^n: the least-squares update is exact on the span of the collected
  differences, so it reaches the fixed point after n + 1 residuals; with the n columns of a past
  increment reused, the first update of the next increment is already exact;
- the convergence measures |r| / |H(x)| and RMS(r) on literal vectors.
Tolerances are round-off (1e-12 relative) because every expected value is exact.
"""
import numpy as np
import pytest

from adapters.coupling.acceleration import IQNILS, Aitken, ConstantRelaxation, converged, make_accelerator


def test_constant_relaxation_step():
    acc = ConstantRelaxation(0.25)
    assert acc.next(np.array([1.0, 2.0]), np.array([3.0, -1.0])) == pytest.approx([1.5, 1.25], rel=1e-15)


def test_aitken_secant_lands_on_the_fixed_point_and_carries_its_factor():
    # h(x) = -3 x + 0.02: plain iteration diverges (|a| = 3), fixed point 0.005. Residuals are small
    # (|dr|^2 = 1.6e-3 < 1), so a guard on the size of |dr|^2 would show.
    a, b = -3.0, 0.02
    h = lambda x: a * x + b                                    # noqa: E731
    acc = make_accelerator("aitken", 0.5)
    acc.start_increment()
    x0 = np.array([0.0])
    x1 = acc.next(x0, h(x0))
    assert x1 == pytest.approx([0.5 * b], rel=1e-15)           # first step: the initial factor
    x2 = acc.next(x1, h(x1))
    assert acc.w == pytest.approx(1 / (1 - a), rel=1e-12)
    assert x2 == pytest.approx([b / (1 - a)], rel=1e-12)
    # the next increment starts from min(omega, |last factor|) = 0.25
    acc.start_increment()
    assert acc.w == pytest.approx(0.25, rel=1e-12) and acc.r_old is None
    # an unchanged residual (dr = 0) leaves the factor as it is
    acc.next(x1, h(x1))
    acc.next(x1, h(x1))
    assert acc.w == pytest.approx(0.25, rel=1e-12)


def test_aitken_never_starts_above_the_initial_factor():
    # h(x) = 0.5 x + 1: the secant factor is 1 / (1 - 0.5) = 2 > omega; the next increment starts at omega
    acc = Aitken(0.5)
    acc.start_increment()
    x = np.array([0.0])
    for _ in range(2):
        x = acc.next(x, 0.5 * x + 1.0)
    assert acc.w == pytest.approx(2.0, rel=1e-12) and x == pytest.approx([2.0], rel=1e-12)
    acc.start_increment()
    assert acc.w == 0.5


def _affine(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(0, 2.0, (n, n))                              # spectral radius > 1: plain iteration diverges
    b = rng.normal(0, 1.0, n)
    return (lambda x: A @ x + b), np.linalg.solve(np.eye(n) - A, b)


def test_iqn_is_exact_on_an_affine_map_after_n_plus_one_residuals():
    n = 4
    H, xs = _affine(n, 0)
    acc = make_accelerator("iqn-ils", 0.1)
    acc.start_increment()
    x = np.zeros(n)
    x = acc.next(x, H(x))
    assert x == pytest.approx(0.1 * H(np.zeros(n)), rel=1e-15)   # first step: constant relaxation
    for _ in range(n):
        x = acc.next(x, H(x))
    assert x == pytest.approx(xs, rel=1e-9, abs=1e-9 * np.abs(xs).max())


def test_iqn_reuses_the_newest_past_increment_first():
    # reuse = 1: after increments on maps H1 then H2 only H2's columns are kept, so the first update of
    # the next increment on H2 is exact; H1's columns would not be.
    n = 3
    H1, _ = _affine(n, 1)
    H2, x2 = _affine(n, 2)
    acc = IQNILS(0.1, reuse=1)
    for H in (H1, H2):
        acc.start_increment()
        x = np.zeros(n)
        for _ in range(n + 1):
            x = acc.next(x, H(x))
    acc.start_increment()
    x = np.full(n, 0.3)
    x = acc.next(x, H2(x))
    assert x == pytest.approx(x2, rel=1e-9, abs=1e-9 * np.abs(x2).max())
    assert len(acc.old_V) == 1
    acc.forget()
    assert acc.old_V == [] and acc.V == [] and acc.W == []
    x0 = np.full(n, 0.3)
    assert acc.next(x0, H2(x0)) == pytest.approx(x0 + 0.1 * (H2(x0) - x0), rel=1e-15)   # nothing left to reuse


@pytest.mark.parametrize("scale", [1e3, 1e-3])
def test_iqn_filter_drops_columns_nearly_in_the_span_of_earlier_ones(scale):
    # eps = 1e-3 relative to each column's own norm, whatever the scale of the columns
    acc = IQNILS(0.5, eps=1e-3)
    e1, e2, e3 = np.eye(3)
    V = scale * np.column_stack([e1, e1 + 1e-4 * e2, e1 + 1e-2 * e2, e1 + 1e-2 * e2, e3])
    # column 1 is within 1e-4 of column 0: dropped; column 2 leaves 1e-2: kept; column 3 repeats 2: dropped
    assert acc._filter(V) == [0, 2, 4]


def test_convergence_measures():
    x = np.zeros(4)
    hx = np.array([3.0, 4.0, 0.0, 0.0])
    ok, rel, rms = converged(x, hx, 0.5, 1.0)
    assert (ok, rel, rms) == (False, pytest.approx(1.0, rel=1e-15), pytest.approx(2.5, rel=1e-15))
    assert converged(x, hx, 1.5, 1.0)[0] and converged(x, hx, 0.5, 3.0)[0]     # either measure suffices
    assert not converged(x, hx, 1.0, 2.5)[0]                                     # strict inequalities
    small = np.array([0.003, 0.004])
    assert converged(np.zeros(2), small, 0.5, 1e-9)[1] == pytest.approx(1.0, rel=1e-15)   # relative to |H(x)| < 1
    assert converged(np.zeros(1), np.array([2.0]), 0.5, 1.0)[2] == pytest.approx(2.0, rel=1e-15)


def test_iqn_with_one_column_is_the_secant_step_and_a_repeated_iterate_falls_back_to_relaxation():
    a, b = -3.0, 0.02
    acc = make_accelerator("iqn-ils", 0.5)
    acc.start_increment()
    x0 = np.array([0.0])
    x1 = acc.next(x0, a * x0 + b)
    x2 = acc.next(x1, a * x1 + b)                               # one column: the secant through x0, x1
    assert x2 == pytest.approx([b / (1 - a)], rel=1e-12)
    acc.start_increment()
    acc.forget()
    x = np.array([0.3])
    acc.next(x, a * x + b)
    # the same iterate again: its difference column is zero and is filtered out
    assert acc.next(x, a * x + b) == pytest.approx(x + 0.5 * (a * x + b - x), rel=1e-15)


def test_iqn_keeps_the_eight_most_recent_increments_by_default():
    H, _ = _affine(2, 3)
    acc = make_accelerator("iqn-ils", 0.1)
    for _ in range(10):
        acc.start_increment()
        x = np.zeros(2)
        for _ in range(2):
            x = acc.next(x, H(x))
    acc.start_increment()
    assert len(acc.old_V) == 8
