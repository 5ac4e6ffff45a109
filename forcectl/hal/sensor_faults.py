"""Scheduled faults of a simulated force sensor: what the safety tests inject.

A :class:`Fault` is one entry (a kind, a start time, a duration, the channel
and the magnitude); a :class:`FaultInjection` is the schedule one
:class:`~forcectl.hal.sim_sensors.SimulatedForceSensor` consults at every
measurement (:meth:`FaultInjection.active`). The sensor applies the effects
(see its ``_apply_faults``); this module only says which faults are active when.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .._checks import check_positive, finite_float
from ..errors import ConfigError
from .base import STATUS_GAUGE_ERROR, STATUS_OK

__all__ = ["EPS_T", "Fault", "FaultInjection", "FaultKind"]

FaultKind = Literal["nan", "inf", "stuck", "status", "spike", "offset", "drift", "dropout"]
_KINDS: tuple[str, ...] = ("nan", "inf", "stuck", "status", "spike", "offset", "drift", "dropout")
EPS_T = 1e-9  # tolerance when comparing times on the sample grid [s]


@dataclass(frozen=True)
class Fault:
    """One scheduled fault on a simulated sensor.

    A fault is active for measurements with ``start_s <= t_k < start_s + duration_s``;
    ``duration_s = 0`` means exactly one sample (the first measured at or after
    ``start_s``). Use ``math.inf`` for a fault that never ends.

    Kinds:
        ``nan`` / ``inf``: the ``element`` (or every channel when None) is NaN,
            or ``+inf`` (``-inf`` if ``magnitude < 0``).
        ``stuck``: the last sample delivered before the fault is repeated,
            including its sequence number and timestamp.
        ``status``: ``status`` bits are set in the status word.
        ``spike``: ``magnitude`` [N or N*m] is added to ``element`` (all when None).
        ``offset``: a constant ``magnitude`` is added while active.
        ``drift``: an offset ramping from 0 at ``start_s`` to ``magnitude`` at
            ``start_s + duration_s`` and held afterwards (``duration_s`` > 0).
        ``dropout``: samples are lost (their sequence numbers are skipped).

    Attributes:
        kind: One of the kinds above.
        start_s: Start time [s].
        duration_s: Duration [s] (>= 0).
        element: Channel 0..5, or None for all channels.
        magnitude: Amplitude for spike/offset/drift [N or N*m]; sign for inf.
        status: Status bits for ``status`` faults.
    """

    kind: FaultKind
    start_s: float
    duration_s: float = 0.0
    element: int | None = None
    magnitude: float = 0.0
    status: int = STATUS_GAUGE_ERROR

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ConfigError("fault.kind", self.kind, f"expected one of {_KINDS}")
        finite_float("fault.start_s", self.start_s)
        d = float(self.duration_s)
        if math.isnan(d) or d < 0:
            raise ConfigError("fault.duration_s", self.duration_s, "must be >= 0 (math.inf for never ending)")
        if self.kind == "drift" and not (0 < d < math.inf):
            raise ConfigError("fault.duration_s", self.duration_s, "a drift fault needs a finite ramp duration > 0")
        if self.element is not None and not (0 <= int(self.element) <= 5):
            raise ConfigError("fault.element", self.element, "expected a channel 0..5 or None")
        finite_float("fault.magnitude", self.magnitude)
        if self.kind == "status" and int(self.status) == STATUS_OK:
            raise ConfigError("fault.status", self.status, "a status fault needs at least one bit set")

    @property
    def end_s(self) -> float:
        """End of the active window [s] (``start_s`` for one-shot faults)."""
        return self.start_s + self.duration_s


class FaultInjection:
    """A schedule of :class:`Fault` entries for one sensor (mutable: :meth:`add`).

    Args:
        faults: Initial faults.
    """

    def __init__(self, faults: Iterable[Fault] = ()):
        self._faults: list[Fault] = []
        self._fired: list[bool] = []
        for f in faults:
            self.add(f)

    def add(self, fault: Fault) -> None:
        """Schedule ``fault``."""
        if not isinstance(fault, Fault):
            raise ConfigError("fault", fault, "expected a forcectl.hal.Fault")
        self._faults.append(fault)
        self._fired.append(False)

    @property
    def faults(self) -> tuple[Fault, ...]:
        """The scheduled faults, in insertion order."""
        return tuple(self._faults)

    def __len__(self) -> int:
        return len(self._faults)

    def active(self, t: float) -> list[Fault]:
        """Faults active for a measurement at time ``t`` [s] (marks one-shot faults fired)."""
        out: list[Fault] = []
        for i, f in enumerate(self._faults):
            if t + EPS_T < f.start_s:
                continue
            if f.duration_s == 0.0:
                if not self._fired[i]:
                    self._fired[i] = True
                    out.append(f)
            elif t < f.end_s - EPS_T or f.kind == "drift":
                out.append(f)
        return out

    @classmethod
    def random_dropouts(
        cls, *, rate: float, burst_s: float, duration_s: float, seed: int = 0, start_s: float = 0.0
    ) -> FaultInjection:
        """Dropout bursts of ``burst_s`` starting as a Poisson process.

        Bursts start at rate ``rate / burst_s`` per second, so that about a
        fraction ``rate`` of ``[start_s, start_s + duration_s)`` is lost.
        """
        frac = check_positive("rate", rate)
        burst = check_positive("burst_s", burst_s)
        span = check_positive("duration_s", duration_s)
        rng = np.random.default_rng(seed)
        t = start_s
        out = cls()
        while True:
            t += rng.exponential(burst / frac)
            if t >= start_s + span:
                return out
            out.add(Fault("dropout", t, burst))
            t += burst
