"""NumPy's small products of the fixture rows, reproduced bit for bit in compiled code.

The virtual fixtures' rows were NumPy expressions (``normals @ J[:3]``,
``f @ J[:3]``, ``g @ g``, ``R.T @ v``), which NumPy hands to its BLAS
(OpenBLAS). The BLAS does not sum a product of length 3 in one fixed way: the
order and whether a fused multiply-add (one rounding for ``a * b + c``) is used
depend on the routine NumPy picks for the shapes. Measured against NumPy's
OpenBLAS on x86-64 (random and recorded inputs, ``tests/admittance/test_fixture_products.py``),
with ``p_i = a_i * b_i`` rounded:

- a vector dot product (``g @ g``, ``ddot``): ``(p_0 + p_1) + p_2``;
- one vector times a matrix or a matrix times a vector (``f @ J[:3]``,
  ``R.T @ v``, a single row ``normals @ J[:3]``: ``dgemv``): the same per entry;
- two or more rows times ``J[:3]`` (``dgemm``): ``fma(a_2, b_2, fma(a_1, b_1, p_0))``
  per entry; with a single column (nv = 1, ``dgemv`` transposed)
  ``fma(a_2, b_2, fma(a_0, b_0, p_1))``.

Every result that is zero is +0.0 (the BLAS adds into a zeroed output): the
helpers add ``0.0`` last, which changes nothing else. numba's ``np.dot`` calls
another BLAS (SciPy's) with its own choice of routine, and LLVM does not fuse
on its own (no ``fastmath``), so the helpers write the sums out and fuse
explicitly with :func:`fma` (LLVM's ``llvm.fma``: one rounding, in hardware
where the CPU has it). Interpreted (``NUMBA_DISABLE_JIT=1``), :func:`fma` is
computed exactly with fractions and rounded once, the same value.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic, overload
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["dot3", "fma", "rotate_back", "row_times", "rows_times"]


def fma(a: float, b: float, c: float) -> float:
    """``a * b + c`` rounded once (a fused multiply-add), for floats.

    Compiled code gets LLVM's ``llvm.fma.f64``; this plain-Python body (used by
    interpreted kernels) computes the exact value with fractions and rounds it
    once. A non-finite input gives what the fused operation gives (NaN, or the
    infinity of the exact sum).
    """
    if not (math.isfinite(a) and math.isfinite(b)):
        return a * b + c  # an infinite or NaN factor: the product is exact (inf or NaN)
    if not math.isfinite(c):
        return c  # a finite product does not change an infinite or NaN c
    exact = Fraction(a) * Fraction(b) + Fraction(c)
    if exact == 0:
        return a * b + c  # exact: IEEE's sign of a zero sum
    try:
        return float(exact)  # int / int: correctly rounded
    except OverflowError:
        return math.inf if exact > 0 else -math.inf


@intrinsic
def _llvm_fma(typingctx: Any, a: Any, b: Any, c: Any) -> Any:
    """``llvm.fma.f64(a, b, c)``: the fused multiply-add of three float64."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@overload(fma)
def _fma_compiled(a: Any, b: Any, c: Any) -> Any:
    def impl(a: Any, b: Any, c: Any) -> Any:  # pragma: no cover - compiled (the typing's own signature)
        return _llvm_fma(float(a), float(b), float(c))  # type: ignore[call-arg]  # numba passes typingctx

    return impl


@njit
def dot3(x0: float, x1: float, x2: float, y0: float, y1: float, y2: float) -> float:
    """``x @ y`` of two 3-vectors as NumPy computes it (``ddot``): ``(x0 y0 + x1 y1) + x2 y2``."""
    return ((0.0 + x0 * y0) + x1 * y1) + x2 * y2


@njit
def rotate_back(R: NDArray[np.float64], v0: float, v1: float, v2: float, out: NDArray[np.float64]) -> None:
    """``R.T @ v`` into ``out`` (3,) as NumPy computes it, ``R`` (3, 3) any layout (a rotation's inverse)."""
    for i in range(3):
        out[i] = ((R[0, i] * v0 + R[1, i] * v1) + R[2, i] * v2) + 0.0


@njit
def row_times(v0: float, v1: float, v2: float, J: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """``v @ J[:3]`` into ``out`` (nv,) as NumPy computes it: one 3-vector times the Jacobian's linear rows."""
    for j in range(out.size):
        out[j] = ((v0 * J[0, j] + v1 * J[1, j]) + v2 * J[2, j]) + 0.0


@njit
def rows_times(N: NDArray[np.float64], k: int, J: NDArray[np.float64], out: NDArray[np.float64]) -> None:
    """``N[:k] @ J[:3]`` into ``out[:k]`` (k, nv) as NumPy computes it for a (k, 3) array ``N``.

    One row is :func:`row_times`; two or more are NumPy's matrix product, fused
    (module docstring).
    """
    nv = out.shape[1]
    if k == 1:
        row_times(N[0, 0], N[0, 1], N[0, 2], J, out[0])
        return
    for r in range(k):
        a0 = N[r, 0]
        a1 = N[r, 1]
        a2 = N[r, 2]
        for j in range(nv):
            if nv == 1:
                s = fma(a2, J[2, j], fma(a0, J[0, j], a1 * J[1, j]))
            else:
                s = fma(a2, J[2, j], fma(a1, J[1, j], a0 * J[0, j]))
            out[r, j] = s + 0.0
