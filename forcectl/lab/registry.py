"""Backend registry of ``forcectl run``: YAML ``kind:`` -> a lazily imported ``"module:function"`` factory.

Sensor backends (``sensors.wrist`` / ``sensors.drill``)::

    sensor_from_config(config: Mapping[str, Any], *, name: str, where: str, clock: Clock,
                       truth: Callable[[float], NDArray] | None) -> ForceSensor

``where`` is the YAML path for error messages ("sensors.wrist"); ``truth(t)``
gives the true 6-vector wrench of that sensor when the robot is simulated
(None on hardware). A sensor reads on its own thread with its own timestamps
and may have a ``close()`` method (called at shutdown).

Robot backends (``robot``)::

    robot_from_config(config: Mapping[str, Any], *, where: str, clock: Clock,
                      anatomy: Anatomy) -> RobotBackend

A ``kind`` that is not registered may name the factory itself
(``kind: mylab.robot:robot_from_config``). An unknown kind, or a factory that
cannot be imported, is one :class:`~forcectl.errors.ConfigError` naming the field.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ..hal.base import Robot

__all__ = ["ROBOT_BACKENDS", "SENSOR_BACKENDS", "RobotBackend", "resolve_factory"]

SENSOR_BACKENDS: dict[str, str] = {
    "simulated": "forcectl.lab.simulated:sensor_from_config",
    "netft": "forcectl.hal.netft:sensor_from_config",
}
"""The built-in sensor backends: a lab YAML's ``kind:`` -> ``"module:factory"`` (any other kind is itself ``module:factory``)."""
ROBOT_BACKENDS: dict[str, str] = {
    "simulated": "forcectl.lab.simulated:robot_from_config",
}
"""The built-in robot backends: a lab YAML's ``kind:`` -> ``"module:factory"`` (any other kind is itself ``module:factory``)."""


@dataclass
class RobotBackend:
    """What a robot factory returns: the robot and what the runner needs around it.

    Attributes:
        robot: The :class:`~forcectl.hal.Robot` (velocity commands, joint states).
        tool_mass: Mass of everything beyond the wrist sensor [kg] (for the gravity compensation).
        tool_com: Its centre of mass in the wrist-sensor frame (3,) [m].
        truth: Per sensor role ("wrist", "drill"), the true wrench at time t, when simulated.
        registration: ``T_patient_from_base`` (4 x 4) known to the backend (a simulator), or None.
        drill: The drill's enable line (``set_enabled(on)``), or None.
        deadman: Returns True while the operator holds the deadman input, or None.
        start: Called once before the tare, from the control thread after its priority
            request (threads or the process of a simulator), or None.
        close: Called at shutdown after the robot is stopped, or None.
        after_tick: Called after every tick with the loop and its LoopTick (a simulated
            operator's hands: withdrawal and reset after a fault), or None.
        before_tick: Called before every paced tick with the loop (a robot-side watchdog's
            trip latched as the loop's fault before the tick computes), or None.
        sensors: Per sensor role, a factory ``(options, where) -> ForceSensor`` of the sensors
            a simulator samples itself; the runner uses it for ``kind: simulated``.
    """

    robot: Robot
    tool_mass: float = 0.0
    tool_com: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    truth: Mapping[str, Callable[[float], NDArray[np.float64]]] = field(default_factory=dict)
    registration: NDArray[np.float64] | None = None
    drill: Any = None
    deadman: Callable[[], bool] | None = None
    start: Callable[[], None] | None = None
    close: Callable[[], None] | None = None
    after_tick: Callable[[Any, Any], None] | None = None
    before_tick: Callable[[Any], None] | None = None
    sensors: Mapping[str, Callable[[Mapping[str, Any], str], Any]] = field(default_factory=dict)


def resolve_factory(
    kind: Any, registry: Mapping[str, str], where: str, source: str | None = None
) -> Callable[..., Any]:
    """The factory of ``kind`` (a registered name or ``"module:function"``), imported now.

    Raises:
        ConfigError: ``where + ".kind"`` unknown, not importable, or not callable.
    """
    if not isinstance(kind, str) or not kind:
        raise ConfigError(f"{where}.kind", kind, f"expected one of {sorted(registry)} or 'module:function'", source)
    target = registry.get(kind, kind)
    if ":" not in target:
        raise ConfigError(
            f"{where}.kind", kind, f"unknown backend; expected one of {sorted(registry)} or 'module:function'", source
        )
    module, _, func = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(
            f"{where}.kind", kind, f"backend unavailable: cannot import {module} ({exc})", source
        ) from None
    factory = getattr(mod, func, None)
    if not callable(factory):
        raise ConfigError(f"{where}.kind", kind, f"backend unavailable: {module} has no function {func}", source)
    return factory
