"""Safety parameters (:class:`SafetyParams`) and the limits they resolve to for one robot.

Defaults and why (SI units; joint quantities are rad or m per joint type):

- ``cartesian_speed_limit`` 0.05 m/s: otologic drilling feeds run at a few
  mm/s up to about 20 mm/s; the default admittance (5 mm/(s*N), sigma_high 1.7)
  asks for 50 mm/s at a 6 N push. Capping there never limits intended motion
  yet bounds how fast the tip can close the 1.5 mm margin of a critical
  structure (at least 30 ms, i.e. 15 control ticks).
- ``force_limit`` 5 N on |F_T|, sustained for more than ``force_sustain_s``
  (10 ms): the published thresholds are 0.8 N (critical) and 1.3 N (bone), the
  metric safety limits 1.0 N and 1.5 N, and attending surgeons stay near those;
  5 N is more than three times the bone threshold (no false stops in normal
  drilling) and half the +-10 N range of the drill-side sensor (``hal``'s
  simulated force-sensing drill), so it trips well before that sensor saturates.
- ``stale_after_s`` 10 ms = 2 periods of a 200 Hz sensor; ``fault_after_s``
  20 ms (libfranka stops after 20 missed 1 ms cycles).
- ``acceleration_limits``: when not given, ``velocity_limit / acceleration_ramp_s``
  with a ramp of 0.1 s (full joint speed in 50 ticks at 500 Hz); a 100 N spike
  then moves the command by at most 2 % of the joint speed limit per tick.
- ``stop_deceleration`` None: a stop (fault, stale data) commands exactly zero
  velocity on the tick it is decided; the robot's servo does the deceleration
  (at these speeds, <= 50 mm/s at the tip, that is the shortest stop). A
  finite per-joint value ramps the command down instead, along the same path,
  in the shortest time in which no joint decelerates faster than that value;
  it must be at least the acceleration limit.
- ``braking_fraction`` 0.5: joints brake towards their position limits at half
  the acceleration limit, ``|v| <= sqrt(2 * 0.5 * a_max * d)``, leaving margin
  so the acceleration window can always follow the braking curve.
- ``debounce_ticks`` 5 (10 ms at 500 Hz): a range violation must persist this
  many consecutive ticks; one 200 Hz sample is seen by at most 3 ticks, so a
  single-sample spike never trips.
- Plausible ranges: |F_H force| <= 150 N, |F_H torque| <= 15 N*m (a hand
  cannot push a tool harder; larger means a broken estimate), |F_T| <= 50 N.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive, finite_float
from ..errors import ConfigError

__all__ = ["SafetyLimits", "SafetyParams"]

_SECTION = "safety"


def _opt_vector(name: str, value: Any, source: str | None) -> tuple[float, ...] | None:
    if value is None:
        return None
    if isinstance(value, (int, float)):
        value = (value,)
    try:
        items = tuple(value)
    except TypeError:
        raise ConfigError(f"{_SECTION}.{name}", value, "expected a list of numbers or null", source) from None
    if not items:
        raise ConfigError(f"{_SECTION}.{name}", value, "expected at least one value", source)
    return tuple(check_positive(f"{_SECTION}.{name}[{i}]", v, source) for i, v in enumerate(items))


def _count(name: str, value: Any, source: str | None, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{_SECTION}.{name}", value, "expected an integer", source)
    if value < minimum:
        raise ConfigError(f"{_SECTION}.{name}", value, f"must be >= {minimum}", source)
    return int(value)


@dataclass(frozen=True)
class SafetyParams:
    """Every limit and timing of the safety layer (validated at construction).

    Joint-space values are per joint, in the joint's unit (rad for revolute,
    m for prismatic joints); a single value is broadcast to every joint.

    Attributes:
        velocity_limits: |dq_i| cap [unit/s], or None for the robot model's
            limits. May only tighten the model's limits.
        acceleration_limits: a_max per joint [unit/s^2]:
            |dq(k) - dq(k-1)| <= a_max * dt; None derives
            ``velocity_limits / acceleration_ramp_s``.
        acceleration_ramp_s: Ramp time used when acceleration_limits is None [s]. Default 0.1.
        stop_deceleration: Per-joint deceleration of a stop [unit/s^2] (the
            command is scaled down along its path, no joint decelerating faster),
            or None (default) for an immediate zero command.
        braking_fraction: Share of a_max used to brake before position limits
            (0, 1]. Default 0.5.
        cartesian_speed_limit: Tool-tip linear speed cap |J_v dq| [m/s]. Default 0.05.
        force_limit: Hard limit on |F_T| [N]. Default 5.0.
        force_sustain_s: |F_T| above force_limit for longer than this latches a fault [s]. Default 0.010.
        stale_after_s: No new sample (by sequence number) for longer than this
            gives zero admittance velocity [s]. Default 0.010.
        fault_after_s: No new sample for longer than this latches a fault [s]. Default 0.020.
        deadline_factor: A tick longer than factor * period is a deadline miss. Default 2.0.
        deadline_misses: Consecutive misses that latch a fault. Default 5.
        debounce_ticks: Consecutive ticks an over-range condition (or a failing
            solver) must persist to latch a fault. Default 5.
        history_length: Ticks kept in the ring buffer attached to a fault. Default 50.
        hand_force_range: Plausible |F_H[:3]| [N]. Default 150.
        hand_torque_range: Plausible |F_H[3:]| [N*m]. Default 15.
        tissue_force_range: Plausible |F_T| [N]. Default 50.
        joint_limit_tolerance: Measured q may exceed its limits by this much
            before it counts as out of range [unit]. Default 1e-3.
        require_tare: Refuse to engage before every registered sensor is tared. Default True.
        standstill_speed: |dq_i| below which the robot counts as still (tare allowed) [unit/s]. Default 1e-3.
        saturation_fraction: A raw reading at or above this fraction of the
            sensor's calibrated range counts as saturation. Default 1.05 (ATI).
    """

    velocity_limits: tuple[float, ...] | None = None
    acceleration_limits: tuple[float, ...] | None = None
    acceleration_ramp_s: float = 0.1
    stop_deceleration: tuple[float, ...] | None = None
    braking_fraction: float = 0.5
    cartesian_speed_limit: float = 0.05
    force_limit: float = 5.0
    force_sustain_s: float = 0.010
    stale_after_s: float = 0.010
    fault_after_s: float = 0.020
    deadline_factor: float = 2.0
    deadline_misses: int = 5
    debounce_ticks: int = 5
    history_length: int = 50
    hand_force_range: float = 150.0
    hand_torque_range: float = 15.0
    tissue_force_range: float = 50.0
    joint_limit_tolerance: float = 1e-3
    require_tare: bool = True
    standstill_speed: float = 1e-3
    saturation_fraction: float = 1.05

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, source: str | None = None) -> None:
        """Check every field; raise ConfigError naming the parameter (``safety.<name>``)."""
        s = _SECTION
        for name in ("velocity_limits", "acceleration_limits", "stop_deceleration"):
            object.__setattr__(self, name, _opt_vector(name, getattr(self, name), source))
        for name in (
            "acceleration_ramp_s",
            "cartesian_speed_limit",
            "force_limit",
            "force_sustain_s",
            "stale_after_s",
            "fault_after_s",
            "hand_force_range",
            "hand_torque_range",
            "tissue_force_range",
            "standstill_speed",
        ):
            object.__setattr__(self, name, check_positive(f"{s}.{name}", getattr(self, name), source))
        tol = check_positive(f"{s}.joint_limit_tolerance", self.joint_limit_tolerance, source, allow_zero=True)
        object.__setattr__(self, "joint_limit_tolerance", tol)
        frac = finite_float(f"{s}.braking_fraction", self.braking_fraction, source)
        if not 0.0 < frac <= 1.0:
            raise ConfigError(f"{s}.braking_fraction", self.braking_fraction, "must be in (0, 1]", source)
        object.__setattr__(self, "braking_fraction", frac)
        factor = finite_float(f"{s}.deadline_factor", self.deadline_factor, source)
        if not factor > 1.0:
            raise ConfigError(f"{s}.deadline_factor", self.deadline_factor, "must be > 1", source)
        object.__setattr__(self, "deadline_factor", factor)
        sat = finite_float(f"{s}.saturation_fraction", self.saturation_fraction, source)
        if not 0.0 < sat <= 2.0:
            raise ConfigError(f"{s}.saturation_fraction", self.saturation_fraction, "must be in (0, 2]", source)
        object.__setattr__(self, "saturation_fraction", sat)
        for name in ("deadline_misses", "debounce_ticks", "history_length"):
            object.__setattr__(self, name, _count(name, getattr(self, name), source))
        if not isinstance(self.require_tare, bool):
            raise ConfigError(f"{s}.require_tare", self.require_tare, "expected true or false", source)
        if not self.fault_after_s > self.stale_after_s:
            raise ConfigError(
                f"{s}.fault_after_s", self.fault_after_s, f"must be > stale_after_s ({self.stale_after_s})", source
            )
        if self.force_limit >= self.tissue_force_range:
            raise ConfigError(
                f"{s}.force_limit",
                self.force_limit,
                f"must be < tissue_force_range ({self.tissue_force_range})",
                source,
            )

    # -- YAML -----------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str | None = None) -> SafetyParams:
        """Build from a mapping (YAML section ``safety``); unknown keys are refused."""
        if not isinstance(data, Mapping):
            raise ConfigError(_SECTION, data, "expected a mapping", source)
        allowed = {f.name for f in dataclasses.fields(cls)}
        for key in data:
            if key not in allowed:
                raise ConfigError(
                    f"{_SECTION}.{key}", data[key], f"unknown parameter; expected one of {sorted(allowed)}", source
                )
        try:
            params = cls(**dict(data))
            params.validate(source)
        except ConfigError as exc:
            raise ConfigError(exc.parameter, exc.value, exc.reason, source) from None
        return params

    def to_dict(self) -> dict[str, Any]:
        """Return the parameters as plain YAML-friendly values (tuples become lists)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    # -- resolution against a robot -----------------------------------------------
    def resolve(
        self,
        velocity_limits: ArrayLike,
        q_lower: ArrayLike,
        q_upper: ArrayLike,
        dt: float,
        source: str | None = None,
    ) -> SafetyLimits:
        """Combine with a robot's limits into the per-joint arrays the safety layer enforces.

        Args:
            velocity_limits: The robot's joint velocity limits (nv,) [unit/s].
            q_lower: Lower joint position limits (nv,) [unit].
            q_upper: Upper joint position limits (nv,) [unit].
            dt: Control period [s].
            source: Where the robot settings came from (for error messages).

        Raises:
            ConfigError: a length that does not match the robot, a limit above the
                robot's, NaN or inverted position limits (+-inf is allowed for
                continuous joints), non-finite velocity limits, dt <= 0, a stop
                deceleration below the acceleration limit.
        """
        dt = check_positive("dt", dt, source)
        v_model = self._robot_vector("robot.velocity_limits", velocity_limits, source)
        n = v_model.size
        if np.any(v_model <= 0):
            i = int(np.flatnonzero(v_model <= 0)[0])
            raise ConfigError(f"robot.velocity_limits[{i}]", float(v_model[i]), "must be > 0", source)
        lo = self._robot_vector("robot.q_lower", q_lower, source, n, allow_inf=True)
        hi = self._robot_vector("robot.q_upper", q_upper, source, n, allow_inf=True)
        bad = np.flatnonzero(~(lo < hi))
        if bad.size:
            i = int(bad[0])
            raise ConfigError(
                f"robot.q_lower[{i}]", float(lo[i]), f"lower limit must be < upper limit ({float(hi[i])})", source
            )
        v = v_model if self.velocity_limits is None else self._broadcast("velocity_limits", self.velocity_limits, n)
        over = np.flatnonzero(v > v_model)
        if over.size:
            i = int(over[0])
            raise ConfigError(
                f"{_SECTION}.velocity_limits[{i}]",
                float(v[i]),
                f"may not exceed the robot's limit ({float(v_model[i])})",
                source,
            )
        if self.acceleration_limits is None:
            a = v / self.acceleration_ramp_s
        else:
            a = self._broadcast("acceleration_limits", self.acceleration_limits, n)
        if self.stop_deceleration is None:
            d = np.full(n, np.inf)
        else:
            d = self._broadcast("stop_deceleration", self.stop_deceleration, n)
            low = np.flatnonzero(d < a)
            if low.size:
                i = int(low[0])
                raise ConfigError(
                    f"{_SECTION}.stop_deceleration[{i}]",
                    float(d[i]),
                    f"must be >= the acceleration limit ({float(a[i])})",
                    source,
                )
        return SafetyLimits(
            velocity=_ro(v),
            acceleration=_ro(a),
            braking=_ro(a * self.braking_fraction),
            stop_deceleration=_ro(d),
            q_lower=_ro(lo),
            q_upper=_ro(hi),
            cartesian_speed=self.cartesian_speed_limit,
            force=self.force_limit,
            dt=dt,
        )

    @staticmethod
    def _robot_vector(
        name: str, value: ArrayLike, source: str | None, n: int | None = None, allow_inf: bool = False
    ) -> NDArray[np.float64]:
        try:
            arr = np.array(value, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise ConfigError(name, value, "expected a vector of numbers", source) from None
        if n is not None and arr.size != n:
            raise ConfigError(name, value, f"expected {n} values, one per joint", source)
        if arr.size == 0:
            raise ConfigError(name, value, "expected at least one joint", source)
        bad = np.flatnonzero(np.isnan(arr) if allow_inf else ~np.isfinite(arr))
        if bad.size:
            i = int(bad[0])
            raise ConfigError(
                f"{name}[{i}]", float(arr[i]), "must be a number" if allow_inf else "must be finite", source
            )
        return arr

    @staticmethod
    def _broadcast(name: str, values: tuple[float, ...], n: int) -> NDArray[np.float64]:
        if len(values) == 1:
            return np.full(n, values[0])
        if len(values) != n:
            raise ConfigError(f"{_SECTION}.{name}", list(values), f"expected 1 or {n} values (one per joint)")
        return np.array(values, dtype=np.float64)


def _ro(a: NDArray[np.float64]) -> NDArray[np.float64]:
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True)
class SafetyLimits:
    """The limits in force for one robot and control period (read-only arrays, per joint).

    Attributes:
        velocity: |dq_i| cap [unit/s].
        acceleration: a_max [unit/s^2].
        braking: Deceleration used for braking before position limits [unit/s^2].
        stop_deceleration: Deceleration of a stop [unit/s^2]; inf = immediate zero.
        q_lower: Lower position limits [unit] (-inf for a continuous joint).
        q_upper: Upper position limits [unit] (+inf for a continuous joint).
        cartesian_speed: Tool-tip linear speed cap [m/s].
        force: Hard |F_T| limit [N].
        dt: Control period [s].
    """

    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    braking: NDArray[np.float64]
    stop_deceleration: NDArray[np.float64]
    q_lower: NDArray[np.float64]
    q_upper: NDArray[np.float64]
    cartesian_speed: float
    force: float
    dt: float

    @property
    def nv(self) -> int:
        """Number of joints."""
        return int(self.velocity.size)

    def max_step(self) -> NDArray[np.float64]:
        """a_max * dt per joint [unit/s], the largest change of dq between ticks."""
        return self.acceleration * self.dt

    def __post_init__(self) -> None:
        if not math.isfinite(self.dt) or self.dt <= 0:
            raise ConfigError("dt", self.dt, "must be finite and > 0")
