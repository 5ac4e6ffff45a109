"""Hardware abstraction: the robot, force-sensor and clock interfaces and the backends a user composes.

The concepts: :class:`Robot`, :class:`ForceSensor` (their samples
:class:`JointState`, :class:`WrenchSample`), the clocks :class:`Clock`,
:class:`SimClock`, :class:`WallClock`; the force estimation
(:class:`ForceEstimator`, :class:`ForceEstimate`); the backends: the ATI Net
F/T sensor (:class:`NetFTSensor`), the simulated REMS (:class:`SimulatedREMS`)
and sensors (:class:`SimulatedWristSensor`, :class:`SimulatedDrillSensor`, with
their :class:`Fault` / :class:`FaultInjection` schedules) and the replay of a
recording (:class:`ReplayRobot`, :class:`ReplayForceSensor`).

Helpers stay in their modules: status words and units in :mod:`forcectl.hal.base`
(``STATUS_*``, ``status_names``, ``joint_units``), the wrench model in
:mod:`forcectl.hal.wrench`, the filters in :mod:`forcectl.hal.filters`, the Net
F/T calibration and counters in :mod:`forcectl.hal.netft_protocol` /
:mod:`forcectl.hal.netft`, the sample columns of a recording in :mod:`forcectl.hal.replay`.
"""

from __future__ import annotations

from .base import Clock, ForceSensor, JointState, Robot, SimClock, WallClock, WrenchSample
from .estimation import ForceEstimate, ForceEstimator
from .netft import NetFTSensor
from .replay import ReplayForceSensor, ReplayRobot
from .sim_rems import SimulatedREMS
from .sim_sensors import Fault, FaultInjection, SimulatedDrillSensor, SimulatedWristSensor

__all__ = [
    "Clock",
    "Fault",
    "FaultInjection",
    "ForceEstimate",
    "ForceEstimator",
    "ForceSensor",
    "JointState",
    "NetFTSensor",
    "ReplayForceSensor",
    "ReplayRobot",
    "Robot",
    "SimClock",
    "SimulatedDrillSensor",
    "SimulatedREMS",
    "SimulatedWristSensor",
    "WallClock",
    "WrenchSample",
]
