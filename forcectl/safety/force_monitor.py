"""Hard force limit on the tool-tissue force: spikes pass, sustained force stops.

With F = |F_T| and L the hard limit: the monitor remembers the first tick time
t_a of the current run of ticks with F > L; when t - t_a > sustain (default
10 ms) it trips. A tick with F <= L ends the run. A single 200 Hz sample (held
for 5 ms) can never trip it; it only changes sigma, and the command changes by
at most the acceleration limit per tick.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import ConfigError
from . import _kernels as K

__all__ = ["ForceLimitMonitor"]

_EPS = 1e-9


class ForceLimitMonitor:
    """Trips when |F_T| stays above ``limit_N`` for longer than ``sustain_s``.

    The state is one small array updated in place by the compiled kernel
    :func:`forcectl.safety._kernels.force_update` (the supervisor's tick kernel
    calls the same function).

    Args:
        limit_N: Hard limit [N].
        sustain_s: Allowed duration above the limit [s].
        state: Optional float64 array of 4 elements to keep the state in (the
            supervisor passes a view of its state buffer).
    """

    def __init__(self, limit_N: float = 5.0, sustain_s: float = 0.010, *, state: NDArray[np.float64] | None = None):
        self._s = np.zeros(4) if state is None else state
        if self._s.shape != (4,) or self._s.dtype != np.float64:
            raise ConfigError("state", self._s.shape, "expected a float64 array of 4 elements")
        self._s[:] = (0.0, math.nan, 0.0, 0.0)
        self.limit_N = limit_N
        self.sustain_s = sustain_s
        self.reset()

    @property
    def limit_N(self) -> float:
        """The hard limit on |F_T| [N] (assignable; the kernel's state follows)."""
        return self._limit_N

    @limit_N.setter
    def limit_N(self, value: float) -> None:
        self._limit_N = check_positive("safety.force_limit", value)
        self._s[K.FM_LIMIT] = self._limit_N

    @property
    def sustain_s(self) -> float:
        """How long |F_T| may stay above the limit before it trips [s] (assignable)."""
        return self._sustain_s

    @sustain_s.setter
    def sustain_s(self, value: float) -> None:
        self._sustain_s = check_positive("safety.force_sustain_s", value)
        self._s[K.FM_SUSTAIN] = self._sustain_s + _EPS

    def reset(self) -> None:
        """End any run above the limit."""
        self._s[K.FM_ACTIVE] = 0.0

    def update(self, t: float, force_norm: float) -> bool:
        """Account |F_T| = ``force_norm`` [N] at tick time ``t`` [s]; True when it trips."""
        return bool(K.force_update(self._s, float(t), float(force_norm)))

    @property
    def above(self) -> bool:
        """True while the force is in a run above the limit."""
        return bool(self._s[K.FM_ACTIVE])

    @property
    def above_since(self) -> float | None:
        """Start of the current run above the limit [s], or None."""
        return float(self._s[K.FM_SINCE]) if self._s[K.FM_ACTIVE] else None
