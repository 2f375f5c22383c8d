"""Coupling acceleration on a model problem where plain fixed-point iteration diverges.

Model: n closed liquid pockets of volume V_i between spring-supported walls (stiffness k_i, area A),
weakly linked by springs. Mechanics: w = w0 + (u - A p) / k (walls pulled by u, sucked in by p).
Flow (nearly incompressible liquid): p = -K_l (w - w0) A / V. The partitioned map H(p) has a gain
K_l A^2 / (k V) ~ 1e4 on the uniform mode: constant relaxation with w = 0.5 diverges, Aitken and
IQN-ILS converge to the monolithic solution (I - J) p = H(0).
"""
import numpy as np
import pytest

from adapters.coupling.acceleration import converged, make_accelerator


def model(n=12, seed=0):
    rng = np.random.default_rng(seed)
    K, A, V = 4.5e10, 1e-8, 1e-14
    k = rng.uniform(1e4, 3e4, n)
    Kc = np.diag(k) + 2e3 * (np.eye(n) * 2 - np.eye(n, k=1) - np.eye(n, k=-1))
    u = rng.uniform(1e-9, 2e-9, n)
    C = np.linalg.inv(Kc)                       # wall compliance

    def H(p):
        dw = C @ (k * u - A * p)
        return -K * dw * A / V

    J = -K * A / V * (C @ (-A * np.eye(n)))    # dH/dp
    p_exact = np.linalg.solve(np.eye(n) - J, H(np.zeros(n)))
    return H, p_exact


def iterate(name, omega, H, n, measure="update", max_it=200):
    acc = make_accelerator(name, omega)
    acc.start_increment()
    x = np.zeros(n)
    for k in range(1, max_it + 1):
        hx = H(x)
        if not np.all(np.isfinite(hx)) or np.abs(hx).max() > 1e30:
            return x, k, False
        x_new = acc.next(x, hx)
        ok, _, _ = converged(x, x_new if measure == "update" else hx, 1e-10, 1e-12)
        x = x_new
        if ok:
            return x, k, True
    return x, max_it, False


def test_fixed_point_diverges_on_the_model():
    H, p_exact = model()
    x, k, ok = iterate("constant", 0.5, H, len(p_exact), measure="residual")
    assert not ok
    assert np.linalg.norm(H(x) - x) > 1e6 * np.linalg.norm(p_exact)


@pytest.mark.parametrize("name, max_iterations", [("aitken", 60), ("iqn-ils", 30)])
def test_aitken_and_iqn_converge_to_the_monolithic_answer(name, max_iterations):
    H, p_exact = model()
    x, k, ok = iterate(name, 1e-3, H, len(p_exact))
    assert ok and k <= max_iterations
    assert np.abs(x - p_exact).max() <= 1e-6 * np.abs(p_exact).max()


def test_iqn_reuses_previous_increments():
    # the same operator in a second increment converges in fewer iterations with reused columns
    H, p_exact = model()
    acc = make_accelerator("iqn-ils", 1e-3)
    counts = []
    for _ in range(2):
        acc.start_increment()
        x = np.zeros(len(p_exact))
        for k in range(1, 100):
            x_new = acc.next(x, H(x))
            done = converged(x, x_new, 1e-10, 1e-12)[0]
            x = x_new
            if done:
                break
        counts.append(k)
        assert np.abs(x - p_exact).max() <= 1e-6 * np.abs(p_exact).max()
    assert counts[1] < counts[0]
