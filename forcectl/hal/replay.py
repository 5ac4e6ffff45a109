"""Replay backends: a recorded session played back as a Robot and as ForceSensors.

A recording (:func:`forcectl.io.read_recording`) holds one row per control tick
with the joint state (``q_<i>``, ``dq_<i>``) and the raw sensor samples
(``F_W_0..5``, ``F_D_0..5``). :func:`sample_columns` adds what an exact replay
needs (``state_seq``, ``F_W_t``, ``F_W_seq``, ``F_W_status`` and the same for
``F_D``); the runner merges it into each tick. The backends are driven by a
:class:`~forcectl.hal.base.Clock`:

* :class:`ReplayRobot`: :meth:`~ReplayRobot.read_state` returns the newest
  recorded state with ``t <= clock.now()``. Commands are validated (as for
  every :class:`~forcectl.hal.base.Robot`) and kept in
  :attr:`ReplayRobot.commands` so a modified controller can be compared with
  the recorded ``dq``; they do not move the replayed robot. :meth:`stop`
  freezes the replay at the current state with zero velocity.
* :class:`ReplayForceSensor`: :meth:`~ReplayForceSensor.latest` returns the
  newest recorded sample *delivered* by ``clock.now()``, i.e. first seen by the
  recorded controller at a tick ``<= now`` (so recorded latency, losses and
  repeated sequence numbers are replayed as they happened), with its own
  timestamp, sequence number and status word. :meth:`~ReplayForceSensor.tare`
  subtracts the current reading from later samples (a software bias).

Without the ``*_seq`` columns (recordings from other tools), a new sample is
assumed whenever the wrench changes, numbered consecutively, timestamped with
the tick.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector
from ..errors import RecordingError, SensorFault
from .base import STATUS_OK, Clock, ForceSensor, JointState, Robot, WrenchSample
from .sim_sensors import DRILL_DEFAULTS, WRIST_DEFAULTS

__all__ = ["SENSOR_PREFIXES", "ReplayForceSensor", "ReplayRobot", "sample_columns"]

#: Column prefix of each sensor in a recording.
SENSOR_PREFIXES = {"wrist": "F_W", "drill": "F_D"}
_FRAMES = {"wrist": "wrist_sensor", "drill": "tool_tip"}
_EPS_T = 1e-9


def sample_columns(
    state: JointState | None = None, wrist: WrenchSample | None = None, drill: WrenchSample | None = None
) -> dict[str, Any]:
    """Tick fields for an exact replay: joint state and raw samples with time, seq and status.

    Returns a flat dict: ``q_<i>``, ``dq_<i>``, ``state_seq`` (when ``state``
    is given) and, per sensor, ``F_W_0..5``, ``F_W_t``, ``F_W_seq``,
    ``F_W_status`` (NaN wrench, NaN time and seq -1 when the sample is None).
    """
    out: dict[str, Any] = {}
    if state is not None:
        for i, v in enumerate(state.q.tolist()):
            out[f"q_{i}"] = v
        for i, v in enumerate(state.dq.tolist()):
            out[f"dq_{i}"] = v
        out["state_seq"] = int(state.seq)
    for prefix, s in (("F_W", wrist), ("F_D", drill)):
        if s is None:
            for i in range(6):
                out[f"{prefix}_{i}"] = math.nan
            out[f"{prefix}_t"] = math.nan
            out[f"{prefix}_seq"] = -1
            out[f"{prefix}_status"] = 0
        else:
            for i, v in enumerate(s.wrench.tolist()):
                out[f"{prefix}_{i}"] = v
            out[f"{prefix}_t"] = float(s.t)
            out[f"{prefix}_seq"] = int(s.seq)
            out[f"{prefix}_status"] = int(s.status)
    return out


def _ticks(recording: Any) -> tuple[pd.DataFrame, dict[str, Any], str]:
    if isinstance(recording, str | os.PathLike):
        from ..io import read_recording

        recording = read_recording(recording)
    ticks = getattr(recording, "ticks", None)
    if not isinstance(ticks, pd.DataFrame):
        raise RecordingError(str(recording), "expected a path or a forcectl.io.Recording")
    path = str(getattr(recording, "path", "<recording>"))
    if "t" not in ticks.columns or len(ticks) == 0:
        raise RecordingError(path, "no ticks to replay")
    t = ticks["t"].to_numpy(dtype=np.float64)
    if np.any(np.diff(t) < 0):
        raise RecordingError(path, "tick times are not monotonic")
    return ticks, dict(getattr(recording, "metadata", {}) or {}), path


def _columns(ticks: pd.DataFrame, prefix: str, path: str) -> list[str]:
    cols = []
    i = 0
    while f"{prefix}_{i}" in ticks.columns:
        cols.append(f"{prefix}_{i}")
        i += 1
    if not cols:
        raise RecordingError(path, f"no {prefix}_0.. columns")
    return cols


class ReplayRobot(Robot):
    """A Robot that replays the joint states of a recording (see the module docstring).

    Args:
        recording: A :class:`forcectl.io.Recording` or a path to one.
        clock: Drives the replay (``SimClock`` for re-runs).
        model: Robot model; default ``forcectl.admittance.RobotModel.rems()``.
        control_rate_hz: Control rate; default from the tick spacing.
        time_offset: Added to ``clock.now()`` to get recording time [s].
    """

    def __init__(
        self,
        recording: Any,
        *,
        clock: Clock,
        model: Any = None,
        control_rate_hz: float | None = None,
        time_offset: float = 0.0,
    ):
        ticks, _, path = _ticks(recording)
        if model is None:
            from ..admittance import RobotModel

            model = RobotModel.rems()
        self._model = model
        self.clock = clock
        self.time_offset = float(time_offset)
        self._t = ticks["t"].to_numpy(dtype=np.float64)
        qc = _columns(ticks, "q", path)
        dqc = _columns(ticks, "dq", path)
        if len(qc) != int(model.nq) or len(dqc) != int(model.nv):
            raise RecordingError(path, f"recording has {len(qc)} joints, the model {model.nq}")
        self._q = ticks[qc].to_numpy(dtype=np.float64)
        self._dq = ticks[dqc].to_numpy(dtype=np.float64)
        if "state_seq" in ticks.columns:
            self._seq = ticks["state_seq"].to_numpy(dtype=np.int64)
        else:
            self._seq = np.arange(len(self._t), dtype=np.int64)
        if control_rate_hz is None:
            dt = float(np.median(np.diff(self._t))) if len(self._t) > 1 else 1.0 / 500.0
            control_rate_hz = 1.0 / dt if dt > 0 else 500.0
        self._control_rate_hz = float(control_rate_hz)
        self.commands: list[tuple[float, NDArray[np.float64]]] = []
        self._frozen: JointState | None = None
        self._frozen_seq = 0
        self._last_command_t = 0.0

    @property
    def recorded_times(self) -> NDArray[np.float64]:
        """Tick times of the recording [s] (read-only view)."""
        v = self._t.view()
        v.setflags(write=False)
        return v

    def _index(self) -> int:
        now = self.clock.now() + self.time_offset
        i = int(np.searchsorted(self._t, now + _EPS_T, side="right")) - 1
        return max(i, 0)

    def read_state(self) -> JointState:
        """The newest recorded state at ``clock.now()`` (frozen, zero velocity after :meth:`stop`)."""
        if self._frozen is not None:
            self._frozen_seq += 1
            return JointState(self.clock.now() + self.time_offset, self._frozen_seq, self._frozen.q, self._frozen.dq)
        i = self._index()
        return JointState(float(self._t[i]), int(self._seq[i]), self._q[i], self._dq[i])

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        self.commands.append((t, dq.copy()))

    def _halt(self) -> None:
        if self._frozen is None:
            i = self._index()
            self._frozen = JointState(float(self._t[i]), int(self._seq[i]), self._q[i], np.zeros(self._dq.shape[1]))
            self._frozen_seq = int(self._seq[i])
        self.commands.append((self._last_command_t, np.zeros(self._dq.shape[1])))

    def release(self) -> None:
        """Clear the stop latch and resume the replay at the clock's time."""
        super().release()
        self._frozen = None


class ReplayForceSensor(ForceSensor):
    """A ForceSensor that replays the raw samples of one sensor from a recording.

    Args:
        recording: A :class:`forcectl.io.Recording` or a path to one.
        name: ``"wrist"`` or ``"drill"`` (or any name with ``prefix``).
        clock: Drives the replay.
        prefix: Column prefix (default ``SENSOR_PREFIXES[name]``).
        frame: Frame name (default from metadata ``sensors.<name>.frame``, else
            ``"wrist_sensor"`` / ``"tool_tip"``).
        rate_hz: Sample rate (default from metadata ``sensors.<name>.rate_hz`` or
            ``rates_hz.sensors``, else sequence numbers per second of the samples).
        calibrated_range: Range (default from metadata, else the simulated defaults).
        time_offset: Added to ``clock.now()`` to get recording time [s].
    """

    def __init__(
        self,
        recording: Any,
        name: str,
        *,
        clock: Clock,
        prefix: str | None = None,
        frame: str | None = None,
        rate_hz: float | None = None,
        calibrated_range: ArrayLike | None = None,
        time_offset: float = 0.0,
    ):
        ticks, meta, path = _ticks(recording)
        self._name = str(name)
        pre = prefix if prefix is not None else SENSOR_PREFIXES.get(self._name)
        if pre is None:
            raise RecordingError(path, f"unknown sensor {name!r}; pass prefix= (known: {sorted(SENSOR_PREFIXES)})")
        cols = [f"{pre}_{i}" for i in range(6)]
        missing = [c for c in cols if c not in ticks.columns]
        if missing:
            raise RecordingError(path, f"sensor {name!r}: missing columns {missing}")
        info = dict((meta.get("sensors") or {}).get(self._name, {}))
        self.clock = clock
        self.time_offset = float(time_offset)
        tick_t = ticks["t"].to_numpy(dtype=np.float64)
        W = ticks[cols].to_numpy(dtype=np.float64)
        if f"{pre}_seq" in ticks.columns:
            seq = ticks[f"{pre}_seq"].to_numpy(dtype=np.int64)
            st = ticks[f"{pre}_t"].to_numpy(dtype=np.float64) if f"{pre}_t" in ticks.columns else tick_t
            status = (
                ticks[f"{pre}_status"].to_numpy(dtype=np.int64)
                if f"{pre}_status" in ticks.columns
                else np.zeros(len(tick_t), dtype=np.int64)
            )
            new = seq >= 0
            prev_seq = np.r_[-2, seq[:-1]]
            prev_t = np.r_[-np.inf, st[:-1]]
            new &= (seq != prev_seq) | (st != prev_t)
        else:
            same = np.r_[False, np.all((W[1:] == W[:-1]) | (np.isnan(W[1:]) & np.isnan(W[:-1])), axis=1)]
            new = ~same & ~np.all(np.isnan(W), axis=1)
            seq = np.cumsum(new) - 1
            st = tick_t
            status = np.zeros(len(tick_t), dtype=np.int64)
        idx = np.flatnonzero(new)
        self._deliver_t = tick_t[idx]
        self._samples_t = st[idx]
        self._samples_seq = seq[idx]
        self._samples_status = status[idx]
        self._samples_W = W[idx]
        self._frame = str(frame if frame is not None else info.get("frame", _FRAMES.get(self._name, self._name)))
        if rate_hz is None:
            rate_hz = info.get("rate_hz")
        if rate_hz is None:
            rate_hz = (meta.get("rates_hz") or {}).get("sensors")
        if rate_hz is None:
            # sequence numbers per second (lost samples consumed numbers too); in the fallback
            # mode the numbers are consecutive, so this is the mean spacing of the samples
            ok = np.isfinite(self._samples_t)
            ts, ns = self._samples_t[ok], self._samples_seq[ok]
            span = float(ts[-1] - ts[0]) if len(ts) > 1 else 0.0
            rate_hz = float(ns[-1] - ns[0]) / span if span > 0 and ns[-1] > ns[0] else 200.0
        self._rate_hz = float(rate_hz)
        if calibrated_range is None:
            calibrated_range = info.get("calibrated_range")
        if calibrated_range is None:
            defaults = WRIST_DEFAULTS if self._name == "wrist" else DRILL_DEFAULTS
            calibrated_range = defaults["calibrated_range"]
        rng = as_finite_vector(f"{self._name}.calibrated_range", calibrated_range, 6).copy()
        rng.setflags(write=False)
        self._range = rng
        self._offset = np.zeros(6)
        self._tared = False
        self._cache: tuple[int, WrenchSample] | None = None

    @property
    def n_samples(self) -> int:
        """Number of distinct recorded samples."""
        return int(len(self._samples_t))

    def latest(self) -> WrenchSample | None:
        """The newest recorded sample delivered by ``clock.now()`` (None before the first)."""
        now = self.clock.now() + self.time_offset
        i = int(np.searchsorted(self._deliver_t, now + _EPS_T, side="right")) - 1
        if i < 0:
            return None
        if self._cache is not None and self._cache[0] == i:
            return self._cache[1]
        s = WrenchSample(
            self._name,
            float(self._samples_t[i]),
            int(self._samples_seq[i]),
            self._samples_W[i] - self._offset,
            self._frame,
            int(self._samples_status[i]),
        )
        self._cache = (i, s)
        return s

    def tare(self) -> None:
        """Subtract the current reading from later samples.

        Raises:
            SensorFault: No sample yet, or the current one is flagged or non-finite.
        """
        s = self.latest()
        if s is None:
            raise SensorFault(self._name, "cannot tare before the first replayed sample")
        if s.status != STATUS_OK or not np.all(np.isfinite(s.wrench)):
            raise SensorFault(self._name, "cannot tare on a flagged or non-finite sample", s.status)
        self._offset = self._offset + s.wrench
        self._tared = True
        self._cache = None

    @property
    def is_tared(self) -> bool:
        """True after :meth:`tare`."""
        return self._tared
