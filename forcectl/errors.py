"""Exceptions raised by forcectl.

Every error derives from :class:`ForceCtlError`, and each subclass carries the
values involved (the parameter, signal, element, file or field) as attributes,
so that a caller can react programmatically and a person reading the message
knows what to fix.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "AnatomyError",
    "ConfigError",
    "ForceCtlError",
    "InputError",
    "ModelError",
    "RecordingError",
    "RegistrationError",
    "SafetyFault",
    "SensorFault",
    "SolverError",
]


class ForceCtlError(Exception):
    """Root of every error raised by forcectl."""


class ConfigError(ForceCtlError, ValueError):
    """A parameter is missing, of the wrong type, or inconsistent with another.

    Attributes:
        parameter: Dotted name of the offending parameter (``"gains.sigma_low"``).
        value: The value received.
        reason: What is wrong and what is expected.
        source: File the parameter came from, if any.
    """

    def __init__(self, parameter: str, value: Any, reason: str, source: str | None = None):
        self.parameter = parameter
        self.value = value
        self.reason = reason
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}invalid parameter {parameter}={value!r}: {reason}")


class InputError(ForceCtlError, ValueError):
    """A signal passed to the API has the wrong shape or a non-finite element.

    Attributes:
        signal: Name of the signal (``"F_H"``, ``"q"``, ``"distances"``, ...).
        element: Index of the offending element, or None for a shape error.
        value: The offending value (element value or received shape).
        reason: What is wrong.
    """

    def __init__(self, signal: str, reason: str, element: int | None = None, value: Any = None):
        self.signal = signal
        self.element = element
        self.value = value
        self.reason = reason
        at = f"[{element}]" if element is not None else ""
        super().__init__(f"signal {signal}{at}: {reason}" + (f" (got {value!r})" if value is not None else ""))


class ModelError(ForceCtlError, ValueError):
    """A robot model could not be built or queried (URDF, frame or joint names).

    Attributes:
        source: The URDF path or robot name.
        detail: What is wrong; lists the valid names where that helps.
    """

    def __init__(self, source: str, detail: str):
        self.source = source
        self.detail = detail
        super().__init__(f"robot model {source}: {detail}")


class SolverError(ForceCtlError, RuntimeError):
    """The admittance QP failed or was infeasible.

    Attributes:
        backend: Name of the QP backend.
        status: The backend's status (string or code).
        constraint_set: Which constraints were active ("velocity bounds",
            "position bounds", ...).
    """

    def __init__(self, backend: str, status: Any, constraint_set: str = "joint bounds"):
        self.backend = backend
        self.status = status
        self.constraint_set = constraint_set
        super().__init__(f"QP backend {backend!r} failed with status {status!r} (constraints: {constraint_set})")


class AnatomyError(ForceCtlError, ValueError):
    """An anatomy could not be loaded or is inconsistent.

    Attributes:
        source: File or folder (or "<array>" for in-memory data).
        field: The header field, structure or label involved.
        detail: What is wrong.
    """

    def __init__(self, source: str, field: str, detail: str):
        self.source = source
        self.field = field
        self.detail = detail
        super().__init__(f"anatomy {source}: {field}: {detail}")


class RegistrationError(ForceCtlError, ValueError):
    """Registration or calibration input is degenerate (too few or collinear points).

    Attributes:
        detail: What is wrong.
        n_points: Number of points or poses received.
    """

    def __init__(self, detail: str, n_points: int | None = None):
        self.detail = detail
        self.n_points = n_points
        super().__init__(f"registration: {detail}" + (f" ({n_points} points)" if n_points is not None else ""))


class RecordingError(ForceCtlError, ValueError):
    """A recording is missing, corrupt, or lacks a required channel or field.

    Attributes:
        path: The recording file.
        detail: What is wrong.
    """

    def __init__(self, path: str, detail: str):
        self.path = path
        self.detail = detail
        super().__init__(f"recording {path}: {detail}")


class SensorFault(ForceCtlError, RuntimeError):
    """A force sensor reported an error, saturated, or its data is invalid.

    Attributes:
        signal: Sensor name ("wrist", "drill").
        detail: What happened.
        status: The sample's status word, if any.
    """

    def __init__(self, signal: str, detail: str, status: int | None = None):
        self.signal = signal
        self.detail = detail
        self.status = status
        super().__init__(f"sensor {signal}: {detail}" + (f" (status 0x{status:04x})" if status is not None else ""))


class SafetyFault(ForceCtlError, RuntimeError):
    """A latched safety fault: the robot is stopped until an explicit reset.

    Attributes:
        signal: The signal that tripped the fault ("F_H", "F_T", "q", "wrist",
            "drill", "solver", "deadline", ...).
        element: Index of the offending element, or None.
        value: The offending value.
        limit: The limit that was exceeded, or None.
        t: Controller time of the fault [s].
        reason: Short description.
        history: The last ticks before the fault (oldest first), a tuple of
            per-tick records (see :class:`forcectl.safety.latch.TickRecord`).
    """

    def __init__(
        self,
        signal: str,
        reason: str,
        *,
        element: int | None = None,
        value: Any = None,
        limit: Any = None,
        t: float = float("nan"),
        history: tuple[Any, ...] = (),
    ):
        self.signal = signal
        self.reason = reason
        self.element = element
        self.value = value
        self.limit = limit
        self.t = t
        self.history = history
        at = f"[{element}]" if element is not None else ""
        lim = f", limit {limit!r}" if limit is not None else ""
        super().__init__(f"safety fault at t={t:.4f} s: {signal}{at}: {reason} (value {value!r}{lim})")
