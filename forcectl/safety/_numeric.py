"""Numeric kernels the safety layer's checks share: first non-finite element, |(a, b, c)|, min / max.

Plain functions on floats and float64 arrays (see :mod:`forcectl._jit`); the
kernels of the freshness, force, limiter and tick modules call them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["first_nonfinite", "first_nonfinite_2d", "hypot3", "mn", "mx", "vector_or_reason"]


@njit
def first_nonfinite(x: NDArray[np.float64]) -> int:
    """Index of the first NaN / +-Inf element of a 1-D array, or -1."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return i
    return -1


@njit
def first_nonfinite_2d(x: NDArray[np.float64]) -> int:
    """Row-major (C order) flat index of the first NaN / +-Inf element of a 2-D array, or -1."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        for c in range(n):
            if not math.isfinite(x[r, c]):
                return r * n + c
    return -1


@njit
def _dl_mul(x: float, y: float) -> tuple[float, float]:
    # Dekker's exact product as (hi, lo), as CPython's math.hypot does it
    t = x * 134217729.0  # Veltkamp constant 2**27 + 1
    xh = t - (t - x)
    xl = x - xh
    t = y * 134217729.0
    yh = t - (t - y)
    yl = y - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    zz = p - z + q + xl * yl
    return z, zz


@njit
def hypot3(a: float, b: float, c: float) -> float:
    """|(a, b, c)| exactly as ``math.hypot(a, b, c)`` computes it (CPython's vector_norm), bit for bit."""
    a = abs(a)
    b = abs(b)
    c = abs(c)
    mx = 0.0  # as CPython: a NaN never becomes the maximum
    if a > mx:
        mx = a
    if b > mx:
        mx = b
    if c > mx:
        mx = c
    if math.isinf(mx):
        return mx
    if a != a or b != b or c != c:
        return math.nan
    if mx == 0.0:
        return mx
    _m, e = math.frexp(mx)
    if e < -1023:  # subnormal: CPython 3.11 divides by the largest element instead of scaling
        csum = 1.0
        frac = 0.0
        for x in (a, b, c):
            x /= mx
            x = x * x
            old = csum
            csum += x
            frac += (old - csum) + x
        return mx * math.sqrt(csum - 1.0 + frac)
    scale = math.ldexp(1.0, -e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a, b, c):
        x *= scale
        hi, lo = _dl_mul(x, x)
        s = csum + hi  # dl_fast_sum(csum, hi)
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit
def mn(a: float, b: float) -> float:
    """np.minimum of two floats (ties and NaN as NumPy: the first operand)."""
    return a if (a <= b or a != a) else b


@njit
def mx(a: float, b: float) -> float:
    """np.maximum of two floats (ties and NaN as NumPy: the first operand)."""
    return a if (a >= b or a != a) else b


def vector_or_reason(x: Any, n: int) -> tuple[NDArray[np.float64] | None, tuple[str, Any] | None]:
    """``x`` as a float64 (n,) array (no copy when it is one), or (None, (reason, value))."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        return None, ("cannot convert to a float array", repr(type(x).__name__))
    if arr.shape != (n,):
        return None, (f"expected shape ({n},)", arr.shape)
    return arr, None
