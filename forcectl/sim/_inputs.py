"""Input checks of the simulator's per-step methods: the same errors as :mod:`forcectl._checks`, cheap when valid.

A physics step takes two or three 3-vectors; the general checks
(:func:`~forcectl._checks.as_finite_vector`) cost more than the step's own
kernel. These take the same values and raise the same errors (they call the
general check whenever a value is not plainly valid), with a cheaper test for
the valid case.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector

__all__ = ["finite_vector3", "vector3"]


def vector3(signal: str, value: ArrayLike) -> NDArray[np.float64]:
    """``value`` as a float64 (3,) array (finiteness not checked: the caller's kernel does); else the InputError.

    Text is refused by the general check: a string converts to a 0-d array or
    not at all, and a list of strings is not a numeric array.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return as_finite_vector(signal, value, 3)  # raises the error naming the signal and the value
    if arr.shape != (3,) or arr.dtype.kind not in "biuf":
        return as_finite_vector(signal, value, 3)  # raises the error naming the signal and the value
    return arr if arr.dtype == np.float64 else arr.astype(np.float64)


def finite_vector3(signal: str, value: ArrayLike) -> NDArray[np.float64]:
    """``value`` as a finite float64 (3,) array, else the InputError of :func:`~forcectl._checks.as_finite_vector`.

    The sum of three floats is finite when all three are (an overflowing sum of
    finite values goes to the full check, which accepts them).
    """
    arr = vector3(signal, value)
    if not math.isfinite(sum(arr.tolist())):
        return as_finite_vector(signal, arr, 3)
    return arr
