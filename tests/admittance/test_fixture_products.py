"""The fixture rows' products in compiled code equal NumPy's bit for bit (``forcectl.admittance._products``).

NumPy's ``@`` on these shapes goes through its BLAS, which sums and fuses in a
way of its own per routine; the kernels must give the very same bits (the
recorded sessions depend on them). Compared as bit patterns (``-0.0`` is not
``0.0``), over random values of many magnitudes, exact zeros of both signs and
every shape the fixtures make: 1-8 rows, 1-9 joints.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl._jit import njit
from forcectl.admittance._products import dot3, fma, rotate_back, row_times, rows_times


def bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.int64)


def assert_bits_equal(got, expected, what: str) -> None:
    np.testing.assert_array_equal(bits(got), bits(expected), err_msg=what)


def random_values(rng: np.random.Generator, shape, zeros: bool = True) -> np.ndarray:
    """Normal values times 10^U(-4, 4), with some exact zeros of both signs and some ones."""
    x = rng.normal(size=shape) * 10.0 ** rng.uniform(-4, 4, size=shape)
    if zeros:
        pick = rng.uniform(size=shape)
        x[pick < 0.1] = 0.0
        x[(pick >= 0.1) & (pick < 0.15)] = -0.0
        ones = (pick >= 0.15) & (pick < 0.2)
        x[ones] = np.where(x[ones] < 0.0, -1.0, 1.0)
    return x


@njit
def _fma_compiled(a: float, b: float, c: float) -> float:
    return fma(a, b, c)


def test_fma_rounds_once_compiled_and_interpreted():
    """The fused multiply-add: one rounding (not a * b + c), the same compiled and in plain Python."""
    rng = np.random.default_rng(0)
    fused_differs = 0
    for _ in range(3000):
        a, b, c = (float(v) for v in random_values(rng, 3, zeros=False))
        got = _fma_compiled(a, b, c)
        assert bits(got) == bits(fma(a, b, c)), (a, b, c)
        fused_differs += got != a * b + c
    assert fused_differs > 100  # the test sees the single rounding
    eps = 2.0**-52
    assert fma(1.0 + eps, 1.0 - eps, -1.0) == -(eps**2) == _fma_compiled(1.0 + eps, 1.0 - eps, -1.0)
    for a, b, c in ((math.inf, 0.0, 1.0), (math.nan, 1.0, 1.0), (1.0, 1.0, math.inf), (1e300, 1e300, 0.0)):
        want, got = fma(a, b, c), _fma_compiled(a, b, c)
        assert bits(want) == bits(got) or (math.isnan(want) and math.isnan(got)), (a, b, c)
    assert math.copysign(1.0, fma(-0.0, 1.0, -0.0)) == -1.0 == math.copysign(1.0, _fma_compiled(-0.0, 1.0, -0.0))
    assert math.copysign(1.0, fma(1.0, 1.0, -1.0)) == 1.0


@njit
def _rows(N, k, J):
    out = np.empty((k, J.shape[1]))
    rows_times(N, k, J, out)
    return out


@njit
def _row(v, J):
    out = np.empty(J.shape[1])
    row_times(v[0], v[1], v[2], J, out)
    return out


@njit
def _rotated(R, v):
    out = np.empty(3)
    rotate_back(R, v[0], v[1], v[2], out)
    return out


@pytest.mark.parametrize("nv", range(1, 10))
def test_rows_times_the_jacobian_equal_numpy(nv):
    """``N @ J[:3]`` (k rows: ``dgemv`` for one, ``dgemm`` for more) and ``v @ J[:3]``, every entry's bits."""
    rng = np.random.default_rng(nv)
    for trial in range(400):
        J = random_values(rng, (6, nv))
        k = 1 + trial % 8
        N = random_values(rng, (k, 3))
        assert_bits_equal(_rows(N, k, J), N @ J[:3], f"{k} rows, nv {nv}")
        v = N[0].copy()
        assert_bits_equal(_row(v, J), v @ J[:3], f"one vector, nv {nv}")
        assert_bits_equal(_rows(N[:1].copy(), 1, J), N[:1] @ J[:3], f"one row, nv {nv}")


def test_dot_and_rotation_equal_numpy():
    """``g @ g`` and ``R.T @ v`` with ``R`` the rotation block of a 4 x 4 transform (as the twin holds it)."""
    rng = np.random.default_rng(7)
    for _ in range(3000):
        g = random_values(rng, 3)
        h = random_values(rng, 3)
        assert bits(dot3(g[0], g[1], g[2], g[0], g[1], g[2])) == bits(g @ g)
        assert bits(dot3(g[0], g[1], g[2], h[0], h[1], h[2])) == bits(g @ h)
        T = np.eye(4)
        T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        if rng.uniform() < 0.3:
            T[:3, :3] = np.round(T[:3, :3])  # exact zeros and ones
        v = g / math.sqrt(float(g @ g)) if g @ g > 0 else g
        assert_bits_equal(_rotated(T[:3, :3], v), T[:3, :3].T @ v, "R.T @ v")


def test_zero_results_are_positive_zero_as_numpy_gives_them():
    """Products of signed zeros: NumPy's BLAS adds into a zeroed output, so every zero is +0.0."""
    J = np.zeros((6, 5))
    J[:3, 1] = 1.0
    N = np.array([[-1.0, -1.0, -1.0], [-0.0, 2.0, -3.0]])
    assert_bits_equal(_rows(N, 2, J), N @ J[:3], "two rows")
    assert_bits_equal(_row(N[0].copy(), J), N[0] @ J[:3], "one row")
    assert_bits_equal(_rotated(np.zeros((3, 3)), N[0].copy()), np.zeros((4, 4))[:3, :3].T @ N[0], "rotation")
    assert bits(_row(N[0].copy(), J)[0]) == bits(0.0)
