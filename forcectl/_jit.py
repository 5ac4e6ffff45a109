"""The one place numba is configured: every compiled kernel of the library uses :func:`njit`.

Kernels are plain functions on floats and NumPy arrays (no objects), compiled on
first call and cached on disk next to their module (``__pycache__``), so a
fresh process or a Dask worker loads them instead of compiling again. The public
classes stay the API: they validate at the boundary and call the kernels, so a
kernel has exactly one implementation, used by the class and by the session loop.

``NUMBA_DISABLE_JIT=1`` (numba's own switch) runs every kernel as plain Python,
for debugging and line coverage; results are the same, only slower.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

__all__ = ["njit"]

F = TypeVar("F", bound=Callable[..., Any])


def njit(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached on disk, releasing the GIL, without fastmath.

    fastmath stays off so compiled and interpreted runs agree to the last bit on
    the operations IEEE 754 defines (no reassociation), which the equivalence
    tests rely on.
    """
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
