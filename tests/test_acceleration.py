"""Anderson acceleration (workbench.acceleration.Anderson)."""

import numpy as np
import pytest

from workbench.acceleration import Anderson
from workbench.errors import WorkbenchError


def _contraction(seed=0, n=40):
    """``G(x) = A x + b`` with a spectral radius 0.95: plain iteration converges slowly."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    A = Q @ np.diag(np.linspace(-0.5, 0.95, n)) @ Q.T
    b = rng.normal(size=n)
    return A, b, np.linalg.solve(np.eye(n) - A, b)


def _iterations(G, x, acc=None, tol=1e-10, cap=2000):
    for k in range(1, cap + 1):
        g = G(x)
        if np.linalg.norm(g - x) < tol:
            return k
        x = g if acc is None else acc.step(x, g)
    return cap


def test_it_reaches_the_fixed_point_of_a_linear_map_in_far_fewer_steps():
    A, b, x_star = _contraction()
    G = lambda x: A @ x + b
    plain = _iterations(G, np.zeros(len(b)))
    fast = _iterations(G, np.zeros(len(b)), Anderson(20))
    assert plain > 300                          # 0.95^k < 1e-11 needs ~500 steps
    assert fast < plain / 5                     # measured 432 -> 53 (window 3: 114)
    assert _iterations(G, np.zeros(len(b)), Anderson(3)) < plain / 2
    acc, x = Anderson(20), np.zeros(len(b))
    for _ in range(fast):
        x = acc.step(x, G(x))
    assert np.abs(x - x_star).max() < 1e-8


def test_the_first_step_after_a_reset_is_the_plain_map():
    A, b, _ = _contraction(1)
    acc = Anderson(3)
    x = np.ones(len(b))
    g = A @ x + b
    assert np.array_equal(acc.step(x, g), g) and not acc.accelerated
    x2 = acc.step(g, A @ g + b)
    assert acc.accelerated and not np.array_equal(x2, A @ g + b)
    acc.reset()
    assert np.array_equal(acc.step(x, g), g) and not acc.accelerated


def test_the_image_of_a_linear_map_follows_the_combination():
    A, b, _ = _contraction(2, n=12)
    T = np.random.default_rng(3).normal(size=(7, 12))           # any linear map of the iterates
    acc, x = Anderson(4), np.zeros(12)
    for _ in range(8):
        g = A @ x + b
        x = acc.step(x, g, image=T @ g)
        assert np.allclose(acc.image, T @ x)                    # T of the new iterate, without applying T


def test_an_overshooting_extrapolation_is_rejected_and_the_fallback_is_the_last_accepted_map():
    acc = Anderson(2)
    x0, g0 = np.zeros(3), np.ones(3)                             # residual sqrt(3)
    acc.step(x0, g0)
    x1 = acc.step(g0, g0 + 0.5)                                  # accelerated
    assert acc.accelerated
    assert acc.rejects(x1, x1 + 10.0)                            # the residual grew from 0.87 to 17
    assert not acc.rejects(x1, x1 + 0.1)
    assert np.array_equal(acc.fallback, g0 + 0.5)
    acc.reset()
    assert not acc.rejects(x1, x1 + 10.0)                        # a plain step is never rejected
    with pytest.raises(WorkbenchError, match="no plain step"):
        acc.fallback


def test_inputs_are_left_alone():
    acc = Anderson(2)
    x, g = np.zeros(4), np.ones(4)
    xs, gs = x.copy(), g.copy()
    out = acc.step(x, g, image=g)
    out += 1.0
    acc.step(g, 2 * g, image=2 * g)
    assert np.array_equal(x, xs) and np.array_equal(g, gs)


def test_bad_input_is_an_error():
    for bad in (0, -1, 1.5, True, "3"):
        with pytest.raises(WorkbenchError, match="window"):
            Anderson(bad)
    with pytest.raises(WorkbenchError, match="regularization"):
        Anderson(2, regularization=-1.0)
    acc = Anderson(2)
    with pytest.raises(WorkbenchError, match="differ in shape"):
        acc.step(np.zeros(3), np.zeros(4))
    with pytest.raises(WorkbenchError, match="non-finite"):
        acc.step(np.zeros(3), np.array([0.0, np.nan, 0.0]))
    acc.step(np.zeros(3), np.ones(3), image=np.ones(2))
    with pytest.raises(WorkbenchError, match="image"):
        acc.step(np.ones(3), np.ones(3) * 2)
