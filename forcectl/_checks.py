"""Input normalisation shared by every API boundary (internal).

Public functions accept array-likes; these helpers convert them once, check
shape and finiteness, and raise :class:`~forcectl.errors.InputError` or
:class:`~forcectl.errors.ConfigError` naming the signal or parameter.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError, InputError

__all__ = ["as_finite_array", "as_finite_vector", "check_positive", "finite_float", "number_array", "real_number"]


def _refuse_text(signal: str, value: Any) -> None:
    """Strings are not numbers, even when numpy would parse them ("123", ["1", "2"])."""
    if isinstance(value, (str, bytes)) or (
        isinstance(value, (list, tuple)) and any(isinstance(v, (str, bytes)) for v in value)
    ):
        raise InputError(signal, "expected numbers, not text", value=value)


def number_array(value: Any) -> NDArray[np.float64] | None:
    """``value`` as a float64 array (no copy when it is one) when it holds numbers (float or int), else None.

    The cheap first step of a validated hot path: text (``["0", ...]`` would
    convert to floats), booleans, objects and ragged sequences give None, and the
    caller's full validation then names the signal and the problem. Shapes and
    values (finite) are the caller's to check.
    """
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        return None
    if arr.dtype.kind not in "fiu":
        return None
    return arr if arr.dtype == np.float64 else arr.astype(np.float64)


def as_finite_vector(signal: str, value: ArrayLike, size: int | None = None) -> NDArray[np.float64]:
    """Return ``value`` as a finite 1-D float64 array, or raise InputError naming ``signal``.

    Args:
        signal: Name used in the error message ("F_H", "q", ...).
        value: Array-like input.
        size: Required length, or None for any length.
    """
    _refuse_text(signal, value)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(signal, f"cannot convert to a float array ({exc})") from None
    if arr.ndim != 1 or (size is not None and arr.shape[0] != size):
        want = f"({size},)" if size is not None else "a 1-D vector"
        raise InputError(signal, f"expected shape {want}", value=arr.shape)
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise InputError(signal, "non-finite element", element=bad, value=float(arr[bad]))
    return arr


def as_finite_array(signal: str, value: ArrayLike, shape: tuple[int | None, ...]) -> NDArray[np.float64]:
    """Return ``value`` as a finite float64 array of ``shape`` (None = any size on that axis)."""
    _refuse_text(signal, value)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(signal, f"cannot convert to a float array ({exc})") from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)):
        raise InputError(signal, f"expected shape {shape}", value=arr.shape)
    if not np.all(np.isfinite(arr)):
        flat = int(np.flatnonzero(~np.isfinite(arr.ravel()))[0])
        raise InputError(signal, "non-finite element", element=flat, value=float(arr.ravel()[flat]))
    return arr


def finite_float(parameter: str, value: Any, source: str | None = None) -> float:
    """Return ``value`` as a finite float, or raise ConfigError naming ``parameter``.

    Text is refused even when ``float()`` would parse it (``"1.7"``,
    ``b"0.1"``): a number given as a string is a mistake upstream (a quoted
    YAML value, an unparsed command-line word), not a number. Numbers of any
    type (int, float, numpy scalars, 0-d arrays) are accepted.
    """
    if isinstance(value, (str, bytes, bytearray)):
        raise ConfigError(parameter, value, "expected a number, not text (write it without quotes)", source)
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(parameter, value, "expected a number", source) from None
    if not math.isfinite(out):
        raise ConfigError(parameter, value, "must be finite", source)
    return out


def check_positive(parameter: str, value: Any, source: str | None = None, *, allow_zero: bool = False) -> float:
    """Return ``value`` as a finite float > 0 (or >= 0), else raise ConfigError."""
    out = finite_float(parameter, value, source)
    if out < 0 or (out == 0 and not allow_zero):
        raise ConfigError(parameter, value, "must be >= 0" if allow_zero else "must be > 0", source)
    return out


def real_number(signal: str, value: Any, unit: str = "") -> float:
    """Return ``value`` as a float, or raise InputError naming ``signal``.

    Refuses what ``float()`` would take but is not a number: strings ("0.5",
    "abc"), bytes, None and bools. Finiteness is the caller's check.
    """
    if type(value) is float:
        return value
    want = f"expected a number{f' [{unit}]' if unit else ''}"
    if value is None:
        raise InputError(signal, f"{want}, got None")
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise InputError(signal, want, value=value)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InputError(signal, want, value=value) from None
