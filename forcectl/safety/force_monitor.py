"""Hard force limit on the tool-tissue force: spikes pass, sustained force stops.

With F = |F_T| and L the hard limit: the monitor remembers the first tick time
t_a of the current run of ticks with F > L; when t - t_a > sustain (default
10 ms) it trips. A tick with F <= L ends the run. A single 200 Hz sample (held
for 5 ms) can never trip it; it only changes sigma, and the command changes by
at most the acceleration limit per tick.

State: one :data:`FORCE_MONITOR` record, updated in place by the compiled
:func:`force_update`. :class:`ForceLimitMonitor` owns one; the safety
supervisor keeps one as the ``force`` field of its tick record
(:mod:`forcectl.safety.tick`) and its tick kernel calls :func:`force_update`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .._checks import check_positive
from .._jit import njit

__all__ = ["FORCE_MONITOR", "ForceLimitMonitor", "end_run", "force_update", "init_force_monitor"]

#: The monitor's state (a record).
FORCE_MONITOR = np.dtype(
    [
        ("active", np.bool_),  # in a run of ticks above the limit
        ("since", np.float64),  # start of that run [s] (nan before the first)
        ("limit_N", np.float64),  # the hard limit on |F_T| [N]
        ("sustain_s", np.float64),  # allowed time above the limit + rounding tolerance [s]
    ],
    align=True,
)

_EPS = 1e-9  # rounding tolerance of the sustain time [s]


@njit
def force_update(fm: Any, t: float, force_norm: float) -> bool:
    """Account |F_T| = ``force_norm`` [N] at tick time ``t`` [s] on record ``fm``; True when it trips."""
    if force_norm > fm["limit_N"]:
        if not fm["active"]:
            fm["active"] = True
            fm["since"] = t
        return t - fm["since"] > fm["sustain_s"]
    fm["active"] = False
    return False


@njit
def _update_row(FM: Any, t: float, force_norm: float) -> bool:
    return force_update(FM[0], t, force_norm)


def init_force_monitor(fm: Any, limit_N: float, sustain_s: float) -> None:
    """Set record ``fm`` up for a limit [N] and sustain time [s] (validated, > 0), with no run above it."""
    fm["active"] = False
    fm["since"] = math.nan
    fm["limit_N"] = check_positive("safety.force_limit", limit_N)
    fm["sustain_s"] = check_positive("safety.force_sustain_s", sustain_s) + _EPS


def end_run(fm: Any) -> None:
    """End any run above the limit on record ``fm``."""
    fm["active"] = False


class ForceLimitMonitor:
    """Trips when |F_T| stays above ``limit_N`` for longer than ``sustain_s``.

    Args:
        limit_N: Hard limit [N].
        sustain_s: Allowed duration above the limit [s].
    """

    def __init__(self, limit_N: float = 5.0, sustain_s: float = 0.010):
        #: The kernel's record: a 1-element :data:`FORCE_MONITOR` array, owned by this monitor.
        self.record = np.zeros(1, dtype=FORCE_MONITOR)
        self._limit_N = check_positive("safety.force_limit", limit_N)
        self._sustain_s = check_positive("safety.force_sustain_s", sustain_s)
        init_force_monitor(self.record[0], self._limit_N, self._sustain_s)

    @property
    def limit_N(self) -> float:
        """The hard limit on |F_T| [N] (assignable; the kernel's record follows)."""
        return self._limit_N

    @limit_N.setter
    def limit_N(self, value: float) -> None:
        self._limit_N = check_positive("safety.force_limit", value)
        self.record[0]["limit_N"] = self._limit_N

    @property
    def sustain_s(self) -> float:
        """How long |F_T| may stay above the limit before it trips [s] (assignable)."""
        return self._sustain_s

    @sustain_s.setter
    def sustain_s(self, value: float) -> None:
        self._sustain_s = check_positive("safety.force_sustain_s", value)
        self.record[0]["sustain_s"] = self._sustain_s + _EPS

    def reset(self) -> None:
        """End any run above the limit."""
        end_run(self.record[0])

    def update(self, t: float, force_norm: float) -> bool:
        """Account |F_T| = ``force_norm`` [N] at tick time ``t`` [s]; True when it trips."""
        return bool(_update_row(self.record, float(t), float(force_norm)))

    @property
    def above(self) -> bool:
        """True while the force is in a run above the limit."""
        return bool(self.record[0]["active"])

    @property
    def above_since(self) -> float | None:
        """Start of the current run above the limit [s], or None."""
        fm = self.record[0]
        return float(fm["since"]) if fm["active"] else None
