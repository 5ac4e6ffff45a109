"""Safety layer: input validation, freshness watchdogs, command limits, latched faults.

The parts are usable on their own; :class:`SafetySupervisor` composes them for
one control loop (the controller calls it before and after every tick). See
the README section "Safety behaviour" for what happens on each fault.
"""

from __future__ import annotations

from .deadline import Clock, DeadlineMonitor, DeadlineStatus
from .force_monitor import ForceLimitMonitor
from .freshness import FreshnessState, FreshnessWatchdog, SampleCounts
from .latch import FaultLatch, TickRecord
from .limiter import CommandLimiter, LimitReport
from .params import SafetyLimits, SafetyParams
from .readings import SensorReading, readings_from
from .supervisor import (
    DEFAULT_ERROR_MASK,
    DEFAULT_SATURATION_MASK,
    LimitedRobot,
    SafetyState,
    SafetySupervisor,
    TickCheck,
    TickOutcome,
)

__all__ = [
    "DEFAULT_ERROR_MASK",
    "DEFAULT_SATURATION_MASK",
    "Clock",
    "CommandLimiter",
    "DeadlineMonitor",
    "DeadlineStatus",
    "FaultLatch",
    "ForceLimitMonitor",
    "FreshnessState",
    "FreshnessWatchdog",
    "LimitReport",
    "LimitedRobot",
    "SafetyLimits",
    "SafetyParams",
    "SafetyState",
    "SafetySupervisor",
    "SampleCounts",
    "SensorReading",
    "TickCheck",
    "TickOutcome",
    "TickRecord",
    "readings_from",
]
