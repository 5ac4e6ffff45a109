"""Sensor readings as the safety layer sees them: name, sequence number, timestamp, status.

:func:`readings_from` accepts what the rest of the library produces, so the
controller can pass its ``samples`` straight through:

- None (no sensor information this tick; freshness is then not checked);
- a ``hal.ForceEstimate`` (``wrist_seq``, ``wrist_age_s``, ``wrist_status`` and the
  same for ``drill``; a seq of None means "no sample yet");
- a mapping ``{sensor name: hal.WrenchSample | None}``;
- an iterable of ``hal.WrenchSample`` or :class:`SensorReading`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError

__all__ = ["SensorReading", "readings_from"]

_ESTIMATE_SENSORS = ("wrist", "drill")


@dataclass(frozen=True)
class SensorReading:
    """The newest sample of one sensor at a control tick.

    Attributes:
        sensor: Sensor name ("wrist", "drill").
        seq: Sequence number, or None when the sensor has delivered nothing.
        t: Sample timestamp [s] (same clock as the controller), or None.
        status: Status word (0 = OK; bit flags as in ``hal.base``).
        wrench: The raw reading (6,) [N, N*m] for finiteness and saturation
            checks, or None when not available.
    """

    sensor: str
    seq: int | None
    t: float | None = None
    status: int = 0
    wrench: NDArray[np.float64] | None = None


def _from_sample(name: str, s: Any) -> SensorReading:
    if s is None:
        return SensorReading(name, None)
    if isinstance(s, SensorReading):
        return s
    try:
        seq = s.seq
        t = s.t
        status = getattr(s, "status", 0)
        wrench = getattr(s, "wrench", None)
    except AttributeError:
        raise InputError(name, f"expected a WrenchSample or SensorReading, got {type(s).__name__}") from None
    return SensorReading(
        name,
        None if seq is None else int(seq),
        None if t is None else float(t),
        int(status),
        None if wrench is None else np.asarray(wrench, dtype=np.float64),
    )


def readings_from(samples: Any) -> tuple[SensorReading, ...]:
    """Normalise the ``samples`` argument of a tick into :class:`SensorReading` s (see module doc)."""
    if samples is None:
        return ()
    if hasattr(samples, "wrist_seq") or hasattr(samples, "drill_seq"):
        out = []
        t_est = float(getattr(samples, "t", math.nan))
        for name in _ESTIMATE_SENSORS:
            if not hasattr(samples, f"{name}_seq"):
                continue
            seq = getattr(samples, f"{name}_seq")
            age = getattr(samples, f"{name}_age_s", None)
            status = getattr(samples, f"{name}_status", 0)
            st: float | None = None
            if seq is not None and age is not None and math.isfinite(float(age)) and math.isfinite(t_est):
                st = t_est - float(age)
            out.append(SensorReading(name, None if seq is None else int(seq), st, int(status or 0)))
        return tuple(out)
    if isinstance(samples, Mapping):
        return tuple(_from_sample(str(k), v) for k, v in samples.items())
    if isinstance(samples, Iterable):
        out = []
        for s in samples:
            if isinstance(s, SensorReading):
                out.append(s)
            else:
                sensor = getattr(s, "sensor", None)
                if not isinstance(sensor, str):
                    raise InputError("samples", f"item of type {type(s).__name__} has no sensor name")
                out.append(_from_sample(sensor, s))
        return tuple(out)
    raise InputError("samples", f"unsupported type {type(samples).__name__}")
