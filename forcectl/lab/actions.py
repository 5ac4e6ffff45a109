"""Operator actions mid-run that need the robot still: a re-tare, a sensor reset.

A sensor that saturated (its latch holds the fault until a new tare) or a Net
F/T box that stalled (:meth:`forcectl.hal.NetFTSensor.reset`) would otherwise
need a restart of ``forcectl run``. :class:`MaintenanceActions` runs both while
the loop keeps ticking (zero command, the safety layer watching):

* **re-tare** (:meth:`request_tare`; ``t`` + Enter): allowed only when the
  safety layer allows a tare (disengaged and the robot still:
  :meth:`~forcectl.safety.SafetySupervisor.tare_allowed`); the newest samples of
  both sensors are collected over ``tare_s`` (aborted if the loop engages or
  the robot moves), then :meth:`forcectl.loop.ControlLoop.tare` takes the biases
  (which also clears a saturation latch). Nobody may hold the tool meanwhile.
* **sensor reset** (:meth:`request_sensor_reset`; ``s`` + Enter): under the same
  rule, ``reset()`` of every sensor that has one (or of one role) runs on a
  helper thread (a Net F/T reset waits for the box), then a re-tare follows,
  since a reset sensor lost its bias.

Every outcome is an event in the recording: ``tare`` (from the loop),
``tare_refused``, ``sensor_reset``, ``sensor_reset_refused`` (with the reason).
Requests are thread-safe (the key thread, the API); :meth:`step` runs on the
control thread after every tick.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ForceCtlError
from ..hal.base import ForceSensor, WrenchSample

__all__ = ["MaintenanceActions"]


class MaintenanceActions:
    """Re-tare and sensor reset between ticks (see the module docstring).

    Args:
        loop: The :class:`~forcectl.loop.ControlLoop`.
        sensors: Role ("wrist", "drill") -> sensor.
        tare_s: Sampling time of a tare [s].
        timeout_s: Extra time allowed for the samples of a tare [s].
    """

    def __init__(self, loop: Any, sensors: Mapping[str, ForceSensor], *, tare_s: float, timeout_s: float):
        self.loop = loop
        self.sensors = dict(sensors)
        self.tare_s = float(tare_s)
        self.timeout_s = float(timeout_s)
        self._tare_requested = threading.Event()
        self._resets: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._done: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()  # (role, error or "")
        self._resetting = 0
        self._collect: tuple[list[WrenchSample], list[WrenchSample], float] | None = None

    @property
    def busy(self) -> bool:
        """True while a tare collects samples or a sensor reset runs (engaging is refused then)."""
        return self._collect is not None or self._resetting > 0

    # -- requests (any thread) -------------------------------------------------------------------
    def request_tare(self) -> None:
        """Re-tare at the next tick (refused, with an event, unless disengaged and still)."""
        self._tare_requested.set()

    def request_sensor_reset(self, role: str | None = None) -> None:
        """Reset ``role``'s sensor (None: every sensor that has ``reset()``), then re-tare."""
        self._resets.put(role)

    # -- the control thread ----------------------------------------------------------------------
    def _still(self) -> str:
        """Why the robot is not still enough for a tare or a reset ("" when it is)."""
        loop = self.loop
        if loop.engaged:
            return "the robot is engaged: disengage first"
        dq = loop.robot.read_state().dq
        if not loop.safety.tare_allowed(dq):
            return f"the robot is moving (|dq| max {float(np.max(np.abs(dq))):.3g})"
        return ""

    def step(self, tick: Any) -> None:
        """Advance the actions after a tick (the control thread)."""
        loop = self.loop
        while not self._done.empty():
            role, err = self._done.get()
            self._resetting -= 1
            if err:
                loop.event("sensor_reset_refused", err, sensor=role)
            else:
                loop.event("sensor_reset", f"{role} sensor reset; re-tare follows", sensor=role)
                self._tare_requested.set()
        while not self._resets.empty():
            self._start_resets(self._resets.get())
        if self._tare_requested.is_set() and self._collect is None and self._resetting == 0:
            self._tare_requested.clear()
            why = self._still()
            if why:
                loop.event("tare_refused", why)
            else:
                self._collect = ([], [], float(tick.t))
        if self._collect is not None:
            self._collect_samples(tick)

    def _start_resets(self, role: str | None) -> None:
        loop = self.loop
        roles = (
            [role] if role is not None else [r for r, s in self.sensors.items() if callable(getattr(s, "reset", None))]
        )
        if role is not None and role not in self.sensors:
            loop.event("sensor_reset_refused", f"no sensor role {role!r}; expected {sorted(self.sensors)}", sensor=role)
            return
        if not roles or not all(callable(getattr(self.sensors[r], "reset", None)) for r in roles):
            loop.event("sensor_reset_refused", "the sensor has no reset()", sensor=role or "all")
            return
        why = self._still()
        if why:
            loop.event("sensor_reset_refused", why, sensor=role or "all")
            return
        for r in roles:
            self._resetting += 1
            threading.Thread(target=self._reset, args=(r,), name=f"forcectl-reset-{r}", daemon=True).start()

    def _reset(self, role: str) -> None:
        try:
            self.sensors[role].reset()  # type: ignore[attr-defined]
            self._done.put((role, ""))
        except ForceCtlError as exc:
            self._done.put((role, str(exc)))
        except Exception as exc:  # a backend's own error: said, the run goes on disengaged
            self._done.put((role, f"{type(exc).__name__}: {exc}"))

    def _collect_samples(self, tick: Any) -> None:
        assert self._collect is not None
        w, d, t0 = self._collect
        loop = self.loop
        if loop.engaged:
            self._collect = None
            loop.event("tare_refused", "engaged during the tare")
            return
        for smp, out in ((tick.wrist, w), (tick.drill, d)):
            if smp is not None and (not out or smp.seq != out[-1].seq):
                out.append(smp)
        t = float(tick.t)
        if t - t0 < self.tare_s or len(w) < 2 or len(d) < 2:
            if t - t0 > self.tare_s + self.timeout_s:
                self._collect = None
                loop.event("tare_refused", f"{len(w)} wrist and {len(d)} drill samples in {t - t0:.3g} s")
            return
        self._collect = None
        try:
            loop.tare(w[-8:], d[-8:])
        except ForceCtlError as exc:  # not steady, flagged samples, the robot moved
            loop.event("tare_refused", str(exc))
