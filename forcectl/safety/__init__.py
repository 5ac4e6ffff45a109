"""Safety layer: input validation, freshness watchdogs, command limits, latched faults.

:class:`SafetySupervisor` composes the parts for one control loop (the
controller calls :meth:`~SafetySupervisor.check` before and
:meth:`~SafetySupervisor.finish` after every tick), configured by
:class:`SafetyParams` (the limits in force for one robot:
:class:`SafetyLimits`). A tick hands it :class:`SensorReading` s and gets a
:class:`TickCheck`, then a :class:`TickOutcome` (the command to send). The
parts are usable on their own: :class:`FreshnessWatchdog`,
:class:`CommandLimiter`, :class:`ForceLimitMonitor`, :class:`DeadlineMonitor`
and :class:`FaultLatch`. The guide page "Safety behaviour" says what happens on
each fault.

Helpers stay importable from their modules: the status masks
(``DEFAULT_ERROR_MASK``, ``DEFAULT_SATURATION_MASK``) and the robot protocol
``LimitedRobot`` in :mod:`forcectl.safety.supervisor`, ``SafetyState`` in
:mod:`forcectl.safety.engagement`, ``FreshnessState`` and ``SampleCounts`` in
:mod:`forcectl.safety.freshness`, ``DeadlineStatus`` and the ``Clock``
protocol in :mod:`forcectl.safety.deadline`, ``LimitReport`` in
:mod:`forcectl.safety.limiter`, ``TickRecord`` (a fault's last ticks) in
:mod:`forcectl.safety.latch`, ``readings_from`` in :mod:`forcectl.safety.readings`.
"""

from __future__ import annotations

from .command import TickOutcome
from .deadline import DeadlineMonitor
from .force_monitor import ForceLimitMonitor
from .freshness import FreshnessWatchdog
from .latch import FaultLatch
from .limiter import CommandLimiter
from .params import SafetyLimits, SafetyParams
from .readings import SensorReading
from .supervisor import SafetySupervisor
from .tick import TickCheck

__all__ = [
    "CommandLimiter",
    "DeadlineMonitor",
    "FaultLatch",
    "ForceLimitMonitor",
    "FreshnessWatchdog",
    "SafetyLimits",
    "SafetyParams",
    "SafetySupervisor",
    "SensorReading",
    "TickCheck",
    "TickOutcome",
]
