"""Simulated six-axis force sensors: the wrist sensor and the force-sensing drill.

The simulator feeds the true wrench in the sensor's frame at its own rate
(:meth:`SimulatedForceSensor.set_truth`, typically 1 kHz); the sensor measures
on its own grid ``t_k = t0 + k / rate_hz`` (200 Hz by default) and delivers
each sample ``latency_s`` later. A measurement is

    raw_k = clip(truth(t_k) + b(t_k) + n_k + faults, +-s * range)
    out_k = quantise(raw_k, resolution) - tare_offset

with ``n_k ~ N(0, noise_std^2)`` per channel, a bias ``b`` that starts at
``bias`` and drifts as a random walk (``bias_drift`` [unit/sqrt(s)]), and the
saturation level ``s * range`` (``s = saturation_fraction`` = 1.05, as ATI
flags loads above 105 % of the calibrated range). Saturation sets
:data:`~forcectl.hal.base.STATUS_SATURATED`, which stays set on every sample
until :meth:`~SimulatedForceSensor.tare`.

Every measurement consumes a sequence number, also when it is lost
(``drop_rate`` or a ``"dropout"`` fault): the gap is visible downstream.

Faults are injected from a :class:`FaultInjection` schedule of :class:`Fault`
entries (kinds ``nan``, ``inf``, ``stuck``, ``status``, ``spike``, ``offset``,
``drift``, ``dropout``; defined in :mod:`forcectl.hal.sensor_faults` and
re-exported here); the safety tests use them. All randomness comes from
``numpy.random.default_rng(seed)``.

Defaults (documented in the README, "Hardware abstraction"):

* wrist (ATI Mini40-like): range +-40/40/120 N, +-2 N*m; noise 20 mN, 0.5 mN*m;
  resolution 10 mN, 0.25 mN*m; bias drift 2 mN/sqrt(s); latency 1 ms.
* drill (force-sensing drill, JHU-like): range +-10 N, +-0.5 N*m; noise 5 mN,
  0.1 mN*m; resolution 1 mN, 0.01 mN*m; bias drift 0.5 mN/sqrt(s); latency 1 ms.

Kernel state: what the compiled kernels share is one record of
:data:`SENSOR_STATE` (a NumPy structured dtype with named fields: the truth,
the bias, the measurement being built, the noise, drift, saturation,
resolution and tare parameters and the tare history's book-keeping), owned by
the sensor that built it, plus the tare history itself (an (n, 6) ring); the
record and the kernels are in :mod:`forcectl.hal.sim_sensor_kernels`. The
properties' setters write the parameters into the record. A measurement is
one compiled kernel (:func:`sensor_measure`: bias walk, noise, saturation,
quantisation, tare offset, tare history) unless a fault is active (then the
fault effects are applied between its two halves, :func:`sensor_measure_raw`
and :func:`sensor_measure_finish`). A truth that makes exactly one
measurement due, with no fault scheduled and no random drops (a simulated
session's sensors), is set and measured in one call
(:func:`sensor_truth_measure`), the same values as the two steps; the
sample then holds the kernel's output array itself (read-only, no copy).
Without random drops the Gaussian draws
come from the sensor's generator in blocks, which gives the same values in
the same order as one draw per measurement (with ``drop_rate > 0`` the
uniform draws interleave, so each measurement draws its own).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive, finite_float
from ..errors import ConfigError, InputError, SensorFault
from .base import STATUS_OK, STATUS_SATURATED, ForceSensor, WrenchSample
from .sensor_faults import EPS_T, Fault, FaultInjection, FaultKind
from .sim_sensor_kernels import (
    SENSOR_STATE,
    sensor_measure,
    sensor_measure_finish,
    sensor_measure_raw,
    sensor_set_truth,
    sensor_truth_measure,
)

__all__ = [
    "DRILL_DEFAULTS",
    "WRIST_DEFAULTS",
    "Fault",
    "FaultInjection",
    "FaultKind",
    "SimulatedDrillSensor",
    "SimulatedForceSensor",
    "SimulatedWristSensor",
    "SENSOR_STATE",
    "sensor_measure",
    "sensor_measure_finish",
    "sensor_measure_raw",
    "sensor_set_truth",
    "sensor_truth_measure",
]

_NOISE_BLOCK = 512  # measurements per block of Gaussian draws


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    """A read-only view of ``a`` (the sensor's state stays writable for its kernels)."""
    v = a.view()
    v.setflags(write=False)
    return v


def _channels(parameter: str, value: ArrayLike, *, allow_zero: bool = True) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(6, float(arr))
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise ConfigError(parameter, value, "expected a finite scalar or 6 values [fx, fy, fz, tx, ty, tz]")
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        raise ConfigError(parameter, value, "must be " + (">= 0" if allow_zero else "> 0") + " on every channel")
    out = arr.copy()
    out.setflags(write=False)
    return out


class SimulatedForceSensor(ForceSensor):
    """A simulated six-axis force/torque sensor (see the module docstring for the model).

    Args:
        name: Sensor name written into every sample.
        frame: Frame the truth and the samples are expressed in.
        calibrated_range: Full scale per channel [N, N*m] (scalar or (6,)).
        noise_std: White noise standard deviation per channel [N, N*m].
        resolution: Quantisation step per channel [N, N*m] (0: none).
        bias: Initial bias (6,) [N, N*m]; None draws it from ``N(0, bias_std^2)``.
        bias_std: Standard deviation of the random initial bias.
        bias_drift: Random-walk intensity of the bias [unit/sqrt(s)].
        latency_s: Delay between measurement and delivery [s].
        drop_rate: Probability that a sample is lost (independent per sample).
        saturation_fraction: Saturation level as a fraction of the range (1.05).
        faults: Scheduled faults.
        rate_hz: Sample rate [Hz].
        t0: Time of the first measurement [s].
        tare_samples: Number of recent raw measurements averaged by :meth:`tare`.
        seed: Seed of the sensor's random generator.
    """

    def __init__(
        self,
        name: str,
        frame: str,
        *,
        calibrated_range: ArrayLike,
        noise_std: ArrayLike = 0.0,
        resolution: ArrayLike = 0.0,
        bias: ArrayLike | None = None,
        bias_std: ArrayLike = 0.0,
        bias_drift: ArrayLike = 0.0,
        latency_s: float = 0.0,
        drop_rate: float = 0.0,
        saturation_fraction: float = 1.05,
        faults: FaultInjection | Sequence[Fault] | None = None,
        rate_hz: float = 200.0,
        t0: float = 0.0,
        tare_samples: int = 8,
        seed: int = 0,
    ):
        self._name = str(name)
        self._frame = str(frame)
        self._rate_hz = check_positive("rate_hz", rate_hz)
        self._range = _channels("calibrated_range", calibrated_range, allow_zero=False)
        noise = _channels("noise_std", noise_std)
        res = _channels("resolution", resolution)
        drift = _channels("bias_drift", bias_drift)
        self.latency_s = check_positive("latency_s", latency_s, allow_zero=True)
        self.drop_rate = finite_float("drop_rate", drop_rate)
        if not 0.0 <= self.drop_rate < 1.0:
            raise ConfigError("drop_rate", drop_rate, "must be in [0, 1)")
        sat = check_positive("saturation_fraction", saturation_fraction)
        if int(tare_samples) < 1:
            raise ConfigError("tare_samples", tare_samples, "must be >= 1")
        self._rng = np.random.default_rng(seed)
        self._state = np.zeros(1, dtype=SENSOR_STATE)
        self._history = np.zeros((int(tare_samples), 6))  # the tare history, a ring (SENSOR_STATE's history_*)
        if bias is None:
            self._state["bias"][0] = self._rng.standard_normal(6) * _channels("bias_std", bias_std)
        else:
            self._state["bias"][0] = as_finite_vector("bias", bias, 6)
        # the kernel reads these from S: the properties' setters keep it up to date
        self.noise_std = noise
        self.resolution = res
        self.bias_drift = drift
        self.saturation_fraction = sat
        self.faults = faults if isinstance(faults, FaultInjection) else FaultInjection(faults or ())
        self._t0 = finite_float("t0", t0)
        self._period = 1.0 / self._rate_hz
        self._k = 0  # index of the next measurement
        self._next_t = self._t0  # its time on the grid
        self._seq = 0  # next sequence number
        self._truth_t = -math.inf
        self._bias_t = self._t0
        self._queue: deque[tuple[float, WrenchSample]] = deque()
        self._latest: WrenchSample | None = None
        self._z = np.empty(0)  # block of Gaussian draws, consumed from _zi on
        self._zi = 0
        self._tared = False
        self._saturated = False
        self.n_measured = 0
        self.n_dropped = 0

    # ------------------------------------------------------------------ properties
    @property
    def calibrated_range(self) -> NDArray[np.float64]:
        """Full-scale range per channel [N, N, N, N*m, N*m, N*m] (read-only (6,))."""
        return _readonly(self._range)

    @property
    def noise_std(self) -> NDArray[np.float64]:
        """White noise standard deviation per channel [N, N*m] (read-only (6,); assignable)."""
        return _readonly(self._state["noise_std"][0])

    @noise_std.setter
    def noise_std(self, value: ArrayLike) -> None:
        noise = _channels("noise_std", value)
        self._state["noise_std"][0] = noise
        self._noisy = bool(np.any(noise > 0))  # the record's flag, also kept here for _measure's draw count
        self._state["noisy"][0] = self._noisy

    @property
    def resolution(self) -> NDArray[np.float64]:
        """Quantisation step per channel [N, N*m] (read-only (6,); assignable)."""
        return _readonly(self._state["resolution"][0])

    @resolution.setter
    def resolution(self, value: ArrayLike) -> None:
        self._state["resolution"][0] = _channels("resolution", value)

    @property
    def bias_drift(self) -> NDArray[np.float64]:
        """Random-walk intensity of the bias per channel [unit/sqrt(s)] (read-only (6,); assignable)."""
        return _readonly(self._state["bias_drift"][0])

    @bias_drift.setter
    def bias_drift(self, value: ArrayLike) -> None:
        drift = _channels("bias_drift", value)
        self._state["bias_drift"][0] = drift
        self._drifts = bool(np.any(drift > 0))  # the record's flag, also kept here for _measure's draw count
        self._state["drifts"][0] = self._drifts

    @property
    def saturation_fraction(self) -> float:
        """Saturation level as a fraction of the calibrated range (assignable)."""
        return self._saturation_fraction

    @saturation_fraction.setter
    def saturation_fraction(self, value: float) -> None:
        self._saturation_fraction = check_positive("saturation_fraction", value)
        self._state["saturation"][0] = self._range * self._saturation_fraction

    @property
    def is_tared(self) -> bool:
        """True once :meth:`tare` succeeded."""
        return self._tared

    @property
    def is_saturated(self) -> bool:
        """True while the saturation latch is set (cleared by :meth:`tare`)."""
        return self._saturated

    @property
    def bias(self) -> NDArray[np.float64]:
        """The current true bias (6,) [N, N*m] (simulation truth, a copy)."""
        return self._state["bias"][0].copy()

    @property
    def tare_offset(self) -> NDArray[np.float64]:
        """Offset subtracted since the last tare (6,) (a copy)."""
        return self._state["tare_offset"][0].copy()

    @property
    def next_measurement_time(self) -> float:
        """Time of the next measurement on the sample grid [s]."""
        return self._t0 + self._k / self._rate_hz

    def inject(self, fault: Fault) -> None:
        """Schedule ``fault`` (shortcut for ``self.faults.add``)."""
        self.faults.add(fault)

    # ------------------------------------------------------------------ simulation interface
    def set_truth(self, t: float, wrench: ArrayLike) -> WrenchSample | None:
        """Feed the true wrench (sensor frame, about its origin) at time ``t`` [s].

        Measures every grid point ``t_k <= t`` not yet measured (zero-order
        hold on the truth), delivers the samples due by ``t`` and returns
        :meth:`latest`.

        Raises:
            InputError: ``t`` is earlier than the previous truth or ``wrench``
                is not a finite (6,) vector (named ``"<name>.truth"``).
        """
        tt = float(t)
        if not math.isfinite(tt) or tt < self._truth_t:
            raise InputError(
                f"{self._name}.t", f"truth time must be finite and non-decreasing (previous {self._truth_t})", value=t
            )
        tk = self._next_t
        if (  # one grid point due, no fault scheduled, no random drops: truth and measurement in one call
            tk <= tt + EPS_T
            and self._t0 + (self._k + 1) * self._period > tt + EPS_T
            and not self.drop_rate > 0
            and not len(self.faults)
            and type(wrench) is np.ndarray
            and wrench.shape == (6,)
            and wrench.dtype == np.float64
            and self._truth_and_measure(tk, wrench)
        ):
            self._truth_t = tt
            self._k += 1
            self._next_t = self._t0 + self._k * self._period
            return self.sample(tt)
        if not (
            type(wrench) is np.ndarray
            and wrench.shape == (6,)
            and wrench.dtype == np.float64
            and sensor_set_truth(self._state, wrench)
        ):
            self._state["truth"][0] = as_finite_vector(f"{self._name}.truth", wrench, 6)
        self._truth_t = tt
        while self._next_t <= tt + EPS_T:
            self._measure(self._next_t)
            self._k += 1
            self._next_t = self._t0 + self._k * self._period
        return self.sample(tt)

    def sample(self, t: float) -> WrenchSample | None:
        """Deliver the samples due by time ``t`` [s] (measured + latency) and return the newest."""
        q = self._queue
        while q and q[0][0] <= t + EPS_T:
            self._latest = q.popleft()[1]
        return self._latest

    def latest(self) -> WrenchSample | None:
        """The newest delivered sample (None before the first delivery)."""
        return self._latest

    def tare(self) -> None:
        """Zero the output at the current load: the mean of the last raw measurements.

        Clears the saturation latch.

        Raises:
            SensorFault: No measurement yet, or the current load saturates the sensor.
        """
        s = self._state[0]
        nxt, filled = int(s["history_next"]), int(s["history_filled"])
        if not filled:
            raise SensorFault(self._name, "cannot tare before the first measurement")
        hist = self._history
        rows = np.arange(nxt - filled, nxt) % hist.shape[0]  # oldest first
        raw = np.mean(hist[rows], axis=0)
        if np.any(np.abs(raw) >= s["saturation"]):
            raise SensorFault(self._name, "cannot tare while the load saturates the sensor", STATUS_SATURATED)
        s["tare_offset"] = raw
        self._tared = True
        self._saturated = False

    # ------------------------------------------------------------------ internals
    def _block(self, dt: float) -> NDArray[np.float64]:
        """The block of Gaussian draws, with the draws of a measurement ``dt`` [s] after the last one from ``_zi`` on."""
        need = (6 if dt > 0 and self._drifts else 0) + (6 if self._noisy else 0)
        if self._zi + need > self._z.shape[0]:  # next block; the leftover draws come first
            fresh = self._rng.standard_normal(12 * _NOISE_BLOCK)
            self._z = np.concatenate((self._z[self._zi :], fresh))
            self._zi = 0
        return self._z

    def _truth_and_measure(self, tk: float, wrench: NDArray[np.float64]) -> bool:
        """The measurement at grid time ``tk`` [s] of the truth ``wrench`` (float64 (6,)) without faults or drops.

        The same values as ``set_truth``'s truth and ``_measure`` (one kernel call,
        :func:`sensor_truth_measure`); False, with no value changed, when ``wrench``
        is not finite (a new block of draws may have been started: the draws' order stays).
        """
        dt = tk - self._bias_t
        out = np.empty(6)
        zi, sat = sensor_truth_measure(self._state, self._history, wrench, self._block(dt), self._zi, dt, out)
        if zi < 0:
            return False
        self._zi = zi
        self.n_measured += 1
        self._bias_t = tk
        if sat:
            self._saturated = True
        seq = self._seq
        self._seq += 1
        status = STATUS_SATURATED if self._saturated else STATUS_OK
        out.setflags(write=False)  # the sample's own array, never written again: taken without a copy
        self._queue.append(
            (tk + self.latency_s, WrenchSample(self._name, tk, seq, out, self._frame, status, copy=False))
        )
        return True

    def _measure(self, tk: float) -> None:
        self.n_measured += 1
        dt = tk - self._bias_t
        self._bias_t = tk
        rng = self._rng
        if self.drop_rate > 0:  # uniform draws interleave with the Gaussian ones: this measurement's own
            need = (6 if dt > 0 and self._drifts else 0) + (6 if self._noisy else 0)
            z = rng.standard_normal(need) if need else self._z
            zi = 0
            lost = rng.random() < self.drop_rate
        else:
            z = self._block(dt)
            zi = self._zi
            lost = False
        active = self.faults.active(tk) if len(self.faults) else None
        out = np.empty(6)
        if not active:
            zi, sat = sensor_measure(self._state, self._history, z, zi, dt, out)
            status = STATUS_OK
        else:
            zi = sensor_measure_raw(self._state, z, zi, dt)
            status, stuck, lost, nonfinite = self._apply_faults(active, tk, self._state["raw"][0], lost)
            sat = sensor_measure_finish(self._state, self._history, out)
            for element, value in nonfinite:
                if element is None:
                    out[:] = value
                else:
                    out[element] = value
        if self.drop_rate <= 0:
            self._zi = zi
        if sat:
            self._saturated = True
        if self._saturated:
            status |= STATUS_SATURATED
        seq = self._seq
        self._seq += 1
        if lost:
            self.n_dropped += 1
            return
        if active and stuck:
            prev = self._queue[-1][1] if self._queue else self._latest
            if prev is not None:
                self._queue.append((tk + self.latency_s, prev))
                return
        sample = WrenchSample(self._name, tk, seq, out, self._frame, status)
        self._queue.append((tk + self.latency_s, sample))

    def _apply_faults(
        self, active: list[Fault], tk: float, w: NDArray[np.float64], lost: bool
    ) -> tuple[int, bool, bool, list[tuple[int | None, float]]]:
        """Fault effects on the raw measurement ``w`` (in place): ``(status, stuck, lost, non-finite)``."""
        status = STATUS_OK
        stuck = False
        nonfinite: list[tuple[int | None, float]] = []
        for f in active:
            kind = f.kind
            if kind in ("spike", "offset"):
                self._add(w, f.element, f.magnitude)
            elif kind == "drift":
                frac = min(1.0, max(0.0, (tk - f.start_s) / f.duration_s))
                self._add(w, f.element, f.magnitude * frac)
            elif kind == "status":
                status |= int(f.status)
            elif kind == "dropout":
                lost = True
            elif kind == "stuck":
                stuck = True
            elif kind == "nan":
                nonfinite.append((f.element, math.nan))
            elif kind == "inf":
                nonfinite.append((f.element, -math.inf if f.magnitude < 0 else math.inf))
        return status, stuck, lost, nonfinite

    @staticmethod
    def _add(w: NDArray[np.float64], element: int | None, value: float) -> None:
        if element is None:
            w += value
        else:
            w[element] += value


#: Defaults of :class:`SimulatedWristSensor` (ATI Mini40-like, SI units).
WRIST_DEFAULTS: dict[str, tuple[float, ...] | float] = {
    "calibrated_range": (40.0, 40.0, 120.0, 2.0, 2.0, 2.0),
    "noise_std": (0.02, 0.02, 0.02, 5e-4, 5e-4, 5e-4),
    "resolution": (0.01, 0.01, 0.01, 2.5e-4, 2.5e-4, 2.5e-4),
    "bias_std": (0.3, 0.3, 0.3, 0.01, 0.01, 0.01),
    "bias_drift": (2e-3, 2e-3, 2e-3, 5e-5, 5e-5, 5e-5),
    "latency_s": 1e-3,
}

#: Defaults of :class:`SimulatedDrillSensor` (force-sensing drill, mN resolution).
DRILL_DEFAULTS: dict[str, tuple[float, ...] | float] = {
    "calibrated_range": (10.0, 10.0, 10.0, 0.5, 0.5, 0.5),
    "noise_std": (5e-3, 5e-3, 5e-3, 1e-4, 1e-4, 1e-4),
    "resolution": (1e-3, 1e-3, 1e-3, 1e-5, 1e-5, 1e-5),
    "bias_std": (0.05, 0.05, 0.05, 1e-3, 1e-3, 1e-3),
    "bias_drift": (5e-4, 5e-4, 5e-4, 1e-5, 1e-5, 1e-5),
    "latency_s": 1e-3,
}


class SimulatedWristSensor(SimulatedForceSensor):
    """The wrist sensor between robot flange and drill handle (ATI Mini40-like).

    It measures the hand wrench, the drill's weight and the reaction of the
    tool-tissue force, in its own frame (see :class:`forcectl.hal.wrench.WrenchModel`).
    Every keyword of :class:`SimulatedForceSensor` may be overridden; the
    defaults are :data:`WRIST_DEFAULTS` at 200 Hz.
    """

    def __init__(self, *, name: str = "wrist", frame: str = "wrist_sensor", seed: int = 0, **overrides: object):
        kwargs: dict[str, object] = {**WRIST_DEFAULTS, **overrides}
        super().__init__(name, frame, seed=seed, **kwargs)  # type: ignore[arg-type]


class SimulatedDrillSensor(SimulatedForceSensor):
    """The force-sensing drill: tissue force on the burr in the tool frame (mN resolution).

    Defaults are :data:`DRILL_DEFAULTS` at 200 Hz; every keyword of
    :class:`SimulatedForceSensor` may be overridden.
    """

    def __init__(self, *, name: str = "drill", frame: str = "tool_tip", seed: int = 1, **overrides: object):
        kwargs: dict[str, object] = {**DRILL_DEFAULTS, **overrides}
        super().__init__(name, frame, seed=seed, **kwargs)  # type: ignore[arg-type]
