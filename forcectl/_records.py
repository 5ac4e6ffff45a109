"""Kernel state records stored as raw bytes: named in the kernels, plain arrays at the call.

The state compiled kernels share is declared as NumPy structured dtypes
(records with named fields, one per concept, documented by the module that
owns it). It is *stored* as the records' bytes, a plain ``uint8`` array, and
every kernel views it as its records first (``raw.view(DTYPE)``, free in
compiled code and in NumPy): numba types a structured array argument of a
Python-level call through its slow path, a plain array through its fast one,
and the digital twin's tick takes six records (the measured difference is in
the benchmarks page and ``docs/design/twin-state.md``). Stored so, a record is one
ordinary array: it copies and pickles by default, and there is no second view
that a copy could detach. Python code reads it through :func:`records` too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["record_bytes", "records"]


def record_bytes(dtype: np.dtype, n: int) -> NDArray[np.uint8]:
    """Zeroed storage for ``n`` records of ``dtype`` (a C-contiguous ``uint8`` array of ``n * itemsize`` bytes)."""
    return np.zeros(n * dtype.itemsize, dtype=np.uint8)


def records(raw: NDArray[np.uint8], dtype: np.dtype) -> NDArray[np.void]:
    """The records of ``dtype`` stored in ``raw`` (a view: writing it writes the state)."""
    return raw.view(dtype)
