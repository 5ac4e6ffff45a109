"""Hardware interfaces: Robot and ForceSensor, the samples they produce, and clocks.

Every backend (simulated, replayed, real) implements one of the two abstract
classes here. The base classes do the shared work, so that a backend only
writes the small pieces:

* :class:`Robot` validates every velocity command at the boundary (shape,
  finiteness; a non-finite command stops the robot *before* the error is
  raised), keeps the stop latch and exposes the model's limits. A backend
  implements :meth:`Robot._apply_velocity` and :meth:`Robot.read_state`.
* :class:`ForceSensor` declares name, rate, frame and calibrated range. A backend
  implements :meth:`ForceSensor.latest` and :meth:`ForceSensor.tare`.

Samples carry their own timestamp [s], a sequence number and (for wrenches) the
frame they are expressed in and an ATI-like status word of bit flags. A sample
whose status is not :data:`STATUS_OK` is invalid (see :func:`status_names`).

Clocks are injected (:class:`SimClock` in tests and simulation,
:class:`WallClock` on hardware); no logic here reads the system time itself.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import finite_float
from ..errors import ConfigError, InputError

__all__ = [
    "STATUS_COMMS_ERROR",
    "STATUS_ERROR_MASK",
    "STATUS_GAUGE_ERROR",
    "STATUS_OK",
    "STATUS_OVERTEMPERATURE",
    "STATUS_SATURATED",
    "STATUS_STUCK",
    "STATUS_SUPPLY_ERROR",
    "Clock",
    "ForceSensor",
    "JointState",
    "Robot",
    "SimClock",
    "WRENCH_UNITS",
    "WallClock",
    "WrenchSample",
    "joint_units",
    "status_names",
]

#: Units of the six wrench channels ``[fx, fy, fz, tx, ty, tz]``.
WRENCH_UNITS = ("N", "N", "N", "N*m", "N*m", "N*m")

# --------------------------------------------------------------------------- status word
#: No error: the sample is valid.
STATUS_OK = 0
#: A channel exceeded the saturation level (ATI: above 105 % of the calibrated range).
#: Latched by the sensor until the next :meth:`ForceSensor.tare`.
STATUS_SATURATED = 1 << 0
#: A strain gauge reading is out of its electrical range (broken or disconnected gauge).
STATUS_GAUGE_ERROR = 1 << 1
#: Communication error between the sensor electronics and the host (CRC, framing).
STATUS_COMMS_ERROR = 1 << 2
#: The transducer temperature is outside its compensated range.
STATUS_OVERTEMPERATURE = 1 << 3
#: The excitation / supply voltage is out of range.
STATUS_SUPPLY_ERROR = 1 << 4
#: The electronics report that the reading has not been refreshed (frozen data).
STATUS_STUCK = 1 << 5
#: Every defined flag; any of them makes a sample invalid.
STATUS_ERROR_MASK = (
    STATUS_SATURATED
    | STATUS_GAUGE_ERROR
    | STATUS_COMMS_ERROR
    | STATUS_OVERTEMPERATURE
    | STATUS_SUPPLY_ERROR
    | STATUS_STUCK
)

_STATUS_NAMES = (
    (STATUS_SATURATED, "SATURATED"),
    (STATUS_GAUGE_ERROR, "GAUGE_ERROR"),
    (STATUS_COMMS_ERROR, "COMMS_ERROR"),
    (STATUS_OVERTEMPERATURE, "OVERTEMPERATURE"),
    (STATUS_SUPPLY_ERROR, "SUPPLY_ERROR"),
    (STATUS_STUCK, "STUCK"),
)


def status_names(status: int) -> tuple[str, ...]:
    """Names of the flags set in ``status`` (``()`` for :data:`STATUS_OK`).

    Bits outside :data:`STATUS_ERROR_MASK` are reported as ``"BIT<n>"``.
    """
    out = [name for bit, name in _STATUS_NAMES if status & bit]
    rest = int(status) & ~STATUS_ERROR_MASK
    n = 0
    while rest:
        if rest & 1:
            out.append(f"BIT{n}")
        rest >>= 1
        n += 1
    return tuple(out)


# --------------------------------------------------------------------------- clocks
@runtime_checkable
class Clock(Protocol):
    """A source of time in seconds (monotonic, arbitrary origin)."""

    def now(self) -> float:
        """Current time [s]."""
        ...


class SimClock:
    """A manually driven clock for tests and simulation.

    Args:
        t0: Initial time [s].
    """

    def __init__(self, t0: float = 0.0):
        self._t = finite_float("t0", t0)

    def now(self) -> float:
        """Current simulated time [s]."""
        return self._t

    def advance(self, dt: float) -> float:
        """Move time forward by ``dt`` >= 0 seconds and return the new time."""
        step = finite_float("dt", dt)
        if step < 0:
            raise ConfigError("dt", dt, "a clock cannot run backwards (dt must be >= 0)")
        self._t += step
        return self._t

    def set(self, t: float) -> None:
        """Set the time to ``t`` [s], which must not be earlier than :meth:`now`."""
        new = finite_float("t", t)
        if new < self._t:
            raise ConfigError("t", t, f"a clock cannot run backwards (now {self._t!r} s)")
        self._t = new


class WallClock:
    """The host's monotonic clock (``time.monotonic``), for hardware backends."""

    def now(self) -> float:
        """Seconds since an arbitrary origin, monotonic."""
        return time.monotonic()


# --------------------------------------------------------------------------- samples
_F64 = np.dtype(np.float64)  # native float64 (copy=False takes arrays of it as they are)


def _readonly(x: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(x, dtype=np.float64)  # always a private copy
    arr.setflags(write=False)
    return arr


def _taken(name: str, x: ArrayLike) -> NDArray[np.float64]:
    """``x`` as it is (a reading's ``copy=False``): it must be a read-only float64 array; InputError naming ``name`` otherwise."""
    if not isinstance(x, np.ndarray) or x.dtype != _F64 or x.flags.writeable:
        what = f"{type(x).__name__}" if not isinstance(x, np.ndarray) else f"{x.dtype}, writeable={x.flags.writeable}"
        raise InputError(name, "copy=False takes a read-only float64 array as it is", value=what)
    return x


@dataclass(frozen=True, slots=True, init=False)
class JointState:
    """A joint state reading.

    The constructor copies ``q`` and ``dq`` into private read-only float64
    arrays. A backend that hands out rows of a buffer it never writes again
    (e.g. :class:`~forcectl.hal.SimulatedREMS`'s reading ring) passes
    ``copy=False``: the arrays are then taken as they are and must already be
    read-only float64 (the backend guarantees nobody writes their memory
    later). The constructor sets its slots directly instead of through the
    frozen dataclass's generated ``__init__`` (it is called once per tick).

    Attributes:
        t: Time of the reading [s].
        seq: Sequence number (strictly increasing per robot).
        q: Joint positions [rad or m], read-only (nq,).
        dq: Joint velocities [rad/s or m/s], read-only (nv,).

    Raises:
        InputError: with ``copy=False``, ``q`` or ``dq`` is not a read-only float64 array.
    """

    t: float
    seq: int
    q: NDArray[np.float64]
    dq: NDArray[np.float64]

    def __init__(self, t: float, seq: int, q: ArrayLike, dq: ArrayLike, *, copy: bool = True) -> None:
        _JS_T(self, t)
        _JS_SEQ(self, seq)
        _JS_Q(self, _readonly(q) if copy else _taken("joint_state.q", q))
        _JS_DQ(self, _readonly(dq) if copy else _taken("joint_state.dq", dq))

    def __reduce__(self) -> tuple[Any, ...]:
        """Copies and pickles are made by the constructor (so their arrays are read-only too)."""
        return (JointState, (self.t, self.seq, self.q, self.dq))


# the slots' own setters (a frozen dataclass refuses plain assignment)
_JS_T, _JS_SEQ, _JS_Q, _JS_DQ = (JointState.__dict__[name].__set__ for name in ("t", "seq", "q", "dq"))


@dataclass(frozen=True, slots=True, init=False)
class WrenchSample:
    """One force/torque sample as delivered by a sensor.

    The wrench is *not* validated here: a sensor may deliver NaN, saturated or
    flagged data, and the consumer (estimator, safety layer) must check it.
    The constructor copies it into a private read-only float64 array and
    checks its shape; a backend that builds a new array per sample (e.g. the
    simulated sensors) passes ``copy=False``: the wrench is then taken as it
    is and must already be a read-only float64 array nobody writes later. The
    constructor sets its slots directly instead of through the frozen
    dataclass's generated ``__init__`` (sensors build one per sample).

    Attributes:
        sensor: Name of the sensor that produced it ("wrist", "drill").
        t: Measurement time [s].
        seq: Sequence number; a lost sample leaves a gap, a repeated number
            means the data was not refreshed.
        wrench: ``[fx, fy, fz, tx, ty, tz]`` [N, N*m] about the origin of
            ``frame`` and in its axes, read-only (6,).
        frame: Name of the frame the wrench is expressed in.
        status: Status word (bit flags ``STATUS_*``); 0 means valid.

    Raises:
        InputError: ``wrench`` is not of shape (6,), or with ``copy=False`` not
            a read-only float64 array.
    """

    sensor: str
    t: float
    seq: int
    wrench: NDArray[np.float64]
    frame: str
    status: int = STATUS_OK

    def __init__(
        self,
        sensor: str,
        t: float,
        seq: int,
        wrench: ArrayLike,
        frame: str,
        status: int = STATUS_OK,
        *,
        copy: bool = True,
    ) -> None:
        w = _readonly(wrench) if copy else _taken(f"{sensor}.wrench", wrench)
        if w.shape != (6,):
            raise InputError(f"{sensor}.wrench", "expected shape (6,)", value=w.shape)
        _WS_SENSOR(self, sensor)
        _WS_T(self, t)
        _WS_SEQ(self, seq)
        _WS_WRENCH(self, w)
        _WS_FRAME(self, frame)
        _WS_STATUS(self, status)

    def __reduce__(self) -> tuple[Any, ...]:
        """Copies and pickles are made by the constructor (so the wrench is read-only too)."""
        return (WrenchSample, (self.sensor, self.t, self.seq, self.wrench, self.frame, self.status))

    @property
    def ok(self) -> bool:
        """True when no status flag is set and every element is finite."""
        return self.status == STATUS_OK and bool(np.all(np.isfinite(self.wrench)))

    @property
    def force(self) -> NDArray[np.float64]:
        """The force part ``[fx, fy, fz]`` [N]."""
        return self.wrench[:3]

    @property
    def torque(self) -> NDArray[np.float64]:
        """The torque part ``[tx, ty, tz]`` [N*m]."""
        return self.wrench[3:]


_WS_SENSOR, _WS_T, _WS_SEQ, _WS_WRENCH, _WS_FRAME, _WS_STATUS = (
    WrenchSample.__dict__[name].__set__ for name in ("sensor", "t", "seq", "wrench", "frame", "status")
)


# --------------------------------------------------------------------------- robot
def joint_units(model: Any) -> tuple[str, ...]:
    """Unit of each velocity degree of freedom: ``"m"`` (prismatic) or ``"rad"`` (revolute).

    Read from ``model.joint_units`` when the model has it, else from the
    Pinocchio joint types (``JointModelP*`` are prismatic); other joints are
    reported as ``"rad"``.
    """
    given = getattr(model, "joint_units", None)
    if given is not None and not callable(given):
        return tuple(str(u) for u in given)
    factory = getattr(model, "pinocchio_model", None)
    if callable(factory):
        pm = factory()
        out: list[str] = []
        for joint in list(pm.joints)[1:]:
            kind = joint.shortname()
            unit = "m" if kind.startswith("JointModelP") else "rad"
            out.extend([unit] * int(joint.nv))
        if len(out) == int(model.nv):
            return tuple(out)
    return ("rad",) * int(model.nv)


class Robot(ABC):
    """A velocity-controlled robot arm.

    The public :meth:`command_velocity` validates the command and then calls the
    backend's :meth:`_apply_velocity`. A non-finite or wrongly shaped command
    never reaches the actuators: the robot is stopped first, then
    :class:`~forcectl.errors.InputError` naming ``"dq"`` (and the element) is
    raised. :meth:`stop` latches: while stopped, commands are accepted but the
    applied velocity is zero, until :meth:`release` is called.

    Subclasses set ``self._model`` and ``self._control_rate_hz`` (or override
    the properties) and implement :meth:`read_state` and
    :meth:`_apply_velocity`.
    """

    _model: Any
    _control_rate_hz: float
    _stopped: bool = False
    _last_command_t: float = 0.0
    _joint_units: tuple[str, ...] | None = None

    @property
    def model(self) -> Any:
        """The kinematic model (:class:`forcectl.admittance.RobotModel`)."""
        return self._model

    @property
    def control_rate_hz(self) -> float:
        """Rate at which the robot expects velocity commands [Hz]."""
        return self._control_rate_hz

    @property
    def nv(self) -> int:
        """Number of velocity degrees of freedom."""
        return int(self._model.nv)

    @property
    def joint_units(self) -> tuple[str, ...]:
        """Unit of each joint position (``"m"`` or ``"rad"``; velocities are per second)."""
        units = getattr(self, "_joint_units", None)
        if units is None:
            units = joint_units(self._model)
            self._joint_units = units
        return units

    @property
    def q_lower(self) -> NDArray[np.float64]:
        """Lower joint position limits [rad or m] (read-only)."""
        return np.asarray(self._model.q_lower)

    @property
    def q_upper(self) -> NDArray[np.float64]:
        """Upper joint position limits [rad or m] (read-only)."""
        return np.asarray(self._model.q_upper)

    @property
    def velocity_limits(self) -> NDArray[np.float64]:
        """Symmetric joint velocity limits [rad/s or m/s] (read-only)."""
        return np.asarray(self._model.velocity_limits)

    @property
    def is_stopped(self) -> bool:
        """True after :meth:`stop` until :meth:`release`."""
        return self._stopped

    @abstractmethod
    def read_state(self) -> JointState:
        """The newest joint state (monotonic ``t``, strictly increasing ``seq``)."""

    @abstractmethod
    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        """Send a validated, finite (nv,) velocity command to the actuators."""

    def command_velocity(self, dq: ArrayLike, t: float) -> None:
        """Command joint velocities ``dq`` [rad/s or m/s] at time ``t`` [s].

        Raises:
            InputError: ``dq`` has the wrong shape or a non-finite element, or
                ``t`` is not finite; the robot is stopped before raising.
        """
        if not isinstance(t, (int, float, np.floating, np.integer)) or not math.isfinite(float(t)):
            self.stop()
            raise InputError("t", "command time must be a finite number", value=t)
        try:
            arr = np.asarray(dq, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            self.stop()
            raise InputError("dq", f"cannot convert to a float array ({exc})") from None
        if arr.shape != (self.nv,):
            self.stop()
            raise InputError("dq", f"expected shape ({self.nv},)", value=arr.shape)
        finite = np.isfinite(arr)
        if not finite.all():
            self.stop()
            bad = int(np.flatnonzero(~finite)[0])
            raise InputError("dq", "non-finite velocity command; robot stopped", element=bad, value=float(arr[bad]))
        if self._stopped:
            arr = np.zeros(self.nv)
        self._last_command_t = float(t)
        self._apply_velocity(arr, float(t))

    def stop(self) -> None:
        """Command zero velocity and latch the stop (until :meth:`release`)."""
        self._stopped = True
        self._halt()

    def release(self) -> None:
        """Clear the stop latch; the next command is applied again."""
        self._stopped = False

    def _halt(self) -> None:
        """Bring the actuators to zero velocity (backends override; default: zero command)."""
        self._apply_velocity(np.zeros(self.nv), self._last_command_t)


# --------------------------------------------------------------------------- force sensor
class ForceSensor(ABC):
    """A six-axis force/torque sensor.

    Attributes (properties):
        name: Sensor name, copied into every sample.
        rate_hz: Sample rate [Hz].
        frame: Frame the wrenches are expressed in (about its origin).
        calibrated_range: Full-scale range per channel [N, N, N, N*m, N*m, N*m].

    Saturation (status :data:`STATUS_SATURATED`) stays latched until
    :meth:`tare` is called.
    """

    _name: str
    _rate_hz: float
    _frame: str
    _range: NDArray[np.float64]

    @property
    def name(self) -> str:
        """Sensor name ("wrist", "drill", ...)."""
        return self._name

    @property
    def rate_hz(self) -> float:
        """Sample rate [Hz]."""
        return self._rate_hz

    @property
    def period_s(self) -> float:
        """Sample period [s]."""
        return 1.0 / self._rate_hz

    @property
    def frame(self) -> str:
        """Frame of the delivered wrenches."""
        return self._frame

    @property
    def calibrated_range(self) -> NDArray[np.float64]:
        """Full-scale range per channel [N, N*m] (read-only (6,))."""
        return self._range

    @property
    def units(self) -> tuple[str, ...]:
        """Units of the six channels (:data:`WRENCH_UNITS`)."""
        return WRENCH_UNITS

    @abstractmethod
    def latest(self) -> WrenchSample | None:
        """The newest delivered sample, or None before the first one."""

    @abstractmethod
    def tare(self) -> None:
        """Zero the sensor at its current load and clear the saturation latch."""

    @property
    @abstractmethod
    def is_tared(self) -> bool:
        """True once :meth:`tare` succeeded."""
