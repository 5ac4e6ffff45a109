"""The simulated lab in its own process: the robot, the world and the sensors beside the control process.

Real hardware is a separate device: the robot controller and the sensors run on
their own and the control process only sends commands and reads the newest
state and samples. ``robot: {kind: simulated}`` (``process: true``, the
default) gives the simulation the same shape: a child process (started with
``spawn``) owns the :class:`~forcectl.lab.simulated.SimulatedLab` (the REMS,
the drilling world, the surgeon's hand, the two sensor models) and advances it
at 1 kHz on the wall clock in one thread; it shares nothing with the control
process but two records in shared memory and a pipe:

* the *command* record (written by the control process): the newest joint
  velocity command, its time and the timestamp of the oldest of the two sensor
  samples it was computed from (``data_t``: see the watchdog below);
* the *state* record (written by the simulator after every physics step): the
  measured joint state, the newest delivered sample of each sensor (its own
  timestamp, sequence number and status), the true wrench at each sensor (for a
  sensor emulated in the control process, e.g. an emulated Net F/T box) and the
  simulator's timing counters;
* the pipe carries the rare messages: sensor set-up, start, stop / release,
  drill on / off, the hand's grab and withdrawal, quit, errors and the final
  timing report.

Each record is written by one side only, under a sequence lock (odd while being
written; a reader copies the record and retries until the number is even and
unchanged), so neither side ever waits for the other: the control process keeps
only its control thread, and no simulator work holds its interpreter lock. The
sequence lock relies on the stores of one process becoming visible to the other
in program order (x86-64's memory model; on weaker memory models a torn record
is possible, caught by the retry only when the sequence number itself is seen late).

The robot side's watchdog (:class:`CommandWatchdog`, in the simulator process):
a command of an engaged loop (or any moving command) computed from a sample older
than the safety layer's stale-data deadline (``fault_after_s``, 20 ms) is not
executed: at the physics step where the command's data passes the deadline the
simulated robot gets zero velocity and the drill goes off, whether or not the
control loop ticks on time. The trip (its
time, the data's age, the sensor) goes into the state record; the control
process latches it as the stale-data fault before its next tick
(:meth:`SimulatorProcess.before_tick`). A real robot's controller has the same
rule when it stops on a command that is not renewed in time.

The simulated surgeon's deadman and fault handling
(:class:`~forcectl.lab.hand.SimulatedOperator`) run in the control process
after every tick and send the hand's grab / withdrawal to the simulator.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Mapping
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ForceCtlError
from ..hal.base import ForceSensor, JointState, Robot, WallClock, WrenchSample
from .hand import SimulatedOperator
from .simchild import ROLES, CommandWatchdog, SeqRecord, child_main, layouts

__all__ = ["CommandWatchdog", "ProcessRobot", "ProcessSensor", "SimulatorProcess"]

_STARTUP_S = 300.0  # the child's imports and kernel loading (compiles on a fresh cache, under load)


class ProcessRobot(Robot):
    """The simulated REMS seen from the control process: commands into shared memory, states out of it."""

    def __init__(self, sim: SimulatorProcess, model: Any):
        self._sim = sim
        self._model = model
        self._control_rate_hz = 500.0
        self._js: JointState | None = None
        self._js_seq = -1

    def read_state(self) -> JointState:
        """The simulator's newest measured joint state (its own time and sequence number)."""
        r = self._sim.state.read()
        seq = int(r["js_seq"])
        if seq != self._js_seq or self._js is None:
            self._js_seq = seq
            self._js = JointState(float(r["t"]), seq, r["q"], r["dq"])
        return self._js

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        data_t, role = self._sim.data_time()
        c = self._sim.cmd
        a = c.live
        c.begin()
        a["t"][()] = t
        a["dq"][:] = dq
        a["data_t"][()] = data_t
        a["data_role"][()] = role
        a["engaged"][()] = self._sim.engaged
        c.end()

    def _halt(self) -> None:
        self._apply_velocity(np.zeros(self.nv), self._last_command_t)
        self._sim.send("stop")

    def release(self) -> None:
        """Clear the stop latch here and in the simulator."""
        super().release()
        self._sim.send("release")


class ProcessSensor(ForceSensor):
    """A simulated sensor sampled in the simulator process; :meth:`latest` reads its newest sample."""

    def __init__(self, sim: SimulatorProcess, role: str, meta: Mapping[str, Any]):
        self._sim = sim
        self._i = ROLES.index(role)
        self._name = str(meta["name"])
        self._rate_hz = float(meta["rate_hz"])
        self._frame = str(meta["frame"])
        self._range = np.asarray(meta["calibrated_range"], dtype=np.float64)
        self._latest: WrenchSample | None = None
        self._seq = -1
        self._tared = False

    @property
    def sample_t(self) -> float:
        """Timestamp of the newest sample :meth:`latest` returned [s] (nan before the first)."""
        return math.nan if self._latest is None else self._latest.t

    def latest(self) -> WrenchSample | None:
        """The newest delivered sample (own timestamp), or None before the first."""
        r = self._sim.state.read()
        i = self._i
        seq = int(r["s_seq"][i])
        if seq != self._seq and seq >= 0:
            self._seq = seq
            self._latest = WrenchSample(
                self._name, float(r["s_t"][i]), seq, r["s_w"][i], self._frame, int(r["s_status"][i])
            )
        return self._latest

    def tare(self) -> None:
        """Zero the sensor model at its current load (clears its saturation latch); the runner tares the estimator."""
        self._sim.send("tare", ROLES[self._i])
        self._tared = True

    @property
    def is_tared(self) -> bool:
        """True once :meth:`tare` was called."""
        return self._tared


class SimulatorProcess:
    """The simulated lab's child process, its shared records and its pipe (the control process's side).

    Args:
        anatomy: The true anatomy (pickled to the child, which drills its own copy).
        model: The robot model (the child builds the same ``RobotModel.rems()``).
        options: :class:`~forcectl.lab.simulated.SimulatedLab` keyword arguments (surgeon, seed, ...).
        grab_s: The simulated surgeon's grab delay [s].
        fault_reset_s: Its wait before a reset [s].

    Raises:
        ForceCtlError: the child failed to start (its error, one line).
    """

    def __init__(
        self,
        anatomy: Any,
        model: Any,
        options: Mapping[str, Any],
        *,
        grab_s: float = 0.3,
        fault_reset_s: float = 0.5,
    ):
        self.model = model
        self.operator = SimulatedOperator(grab_s, fault_reset_s)
        self.clock = WallClock()
        sdt, cdt = layouts(model.nq, model.nv)
        self._shm = SharedMemory(create=True, size=sdt.itemsize + cdt.itemsize)
        self.state = SeqRecord(self._shm.buf, sdt, 0)
        self.cmd = SeqRecord(self._shm.buf, cdt, sdt.itemsize)
        self._lock = threading.Lock()
        self._closed = False
        self._hand = (False, False)
        self._sensors: dict[int, ProcessSensor] = {}
        self._wd_trips = 0
        self._wd_armed = False
        #: The control loop was engaged at its last :meth:`before_tick` (travels with each command).
        self.engaged = False
        #: The child's timing report after :meth:`close` (physics step percentiles, counters), or {}.
        self.report: dict[str, Any] = {}
        #: The child's error text, if it failed.
        self.error = ""
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=child_main,
            args=(self._shm.name, child, anatomy, dict(options), model.nq, model.nv),
            name="forcectl-simulator",
            daemon=True,
        )
        try:
            self._proc.start()
            child.close()
            meta = self._expect("ready", _STARTUP_S)
        except BaseException:
            self.close()
            raise
        self.T_pb = np.asarray(meta["T_pb"], dtype=np.float64)
        self.tool_mass = float(meta["tool_mass"])
        self.tool_com = np.asarray(meta["tool_com"], dtype=np.float64)
        self.robot = ProcessRobot(self, model)

    # -- the pipe ------------------------------------------------------------------------------------
    def send(self, *msg: Any) -> None:
        """Send one message to the simulator (ignored after :meth:`close` or once the child is gone)."""
        with self._lock:
            if self._closed:
                return
            try:
                self._conn.send(msg)
            except (BrokenPipeError, EOFError, OSError):
                pass

    def _expect(self, kind: str, timeout: float) -> Any:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self._conn.poll(0.05):
                try:
                    msg = self._conn.recv()
                except EOFError:
                    break
                if msg[0] == kind:
                    return msg[1]
                if msg[0] == "error":
                    self.error = str(msg[1])
                    raise ForceCtlError(f"simulator process: {msg[1]}")
            elif not self._proc.is_alive():
                break
        code = self._proc.exitcode
        raise ForceCtlError(f"simulator process: no '{kind}' within {timeout:g} s (exit code {code})")

    # -- the backend's parts -------------------------------------------------------------------------
    def truth(self, role: str) -> Any:
        """The true wrench at the ``role`` sensor, newest physics step (a sensor emulated in this process)."""
        i = ROLES.index(role)

        def value(t: float) -> NDArray[np.float64]:
            return np.array(self.state.read()["true_w"][i], dtype=np.float64)

        return value

    def sensor(self, role: str, options: Mapping[str, Any]) -> ProcessSensor:
        """Set up the sensor model of ``role`` in the simulator (options: seed, rate_hz, latency_s)."""
        self.send("sensor", role, dict(options))
        sensor = ProcessSensor(self, role, self._expect("sensor", 60.0))
        self._sensors[ROLES.index(role)] = sensor
        return sensor

    def data_time(self) -> tuple[float, int]:
        """The oldest of the sensors' newest samples as the control loop last read them: (timestamp [s], role index).

        (nan, -1) while a sensor has delivered nothing.
        """
        times = [(s.sample_t, i) for i, s in self._sensors.items()]
        if not times or any(not math.isfinite(t) for t, _ in times):
            return math.nan, -1
        return min(times)

    def before_tick(self, loop: Any) -> None:
        """The robot-side watchdog: its deadline set from the loop's safety layer; a new trip latched as the fault."""
        if not self._wd_armed:
            self._wd_armed = True
            self.send("watchdog", float(loop.safety.params.fault_after_s))
        self.engaged = bool(loop.engaged)
        if int(self.state.live["wd_trips"]) == self._wd_trips:  # one aligned 8-byte read: no lock needed
            return
        r = self.state.read()
        self._wd_trips = int(r["wd_trips"])
        role = int(r["wd_role"])
        sensor = self._sensors.get(role)
        name = sensor.name if sensor is not None else ROLES[role] if 0 <= role < len(ROLES) else "sensors"
        age = float(r["wd_age_s"])
        loop.safety.trip(
            name,
            f"no new sample within the fault deadline: the robot's watchdog stopped it at a data age of "
            f"{age * 1e3:.3g} ms (the control loop's next command was late)",
            value=age,
            limit=float(loop.safety.params.fault_after_s),
            t=float(r["wd_t"]),
        )

    def start(self) -> None:
        """Start the physics (1 kHz) at the calling thread's real-time policy, off its CPU when it is pinned to one.

        Called by the runner from the control thread after its priority request.
        """
        policy, avoid = "none", None
        try:
            if os.sched_getscheduler(0) == os.SCHED_FIFO:
                policy = "fifo"
            cpus = os.sched_getaffinity(0)
            if len(cpus) == 1:
                avoid = next(iter(cpus))
        except (AttributeError, OSError):
            pass
        self.send("start", policy, avoid)
        #: What the simulator's priority request got (one line).
        self.priority = str(self._expect("started", 60.0))

    def set_enabled(self, on: bool) -> None:
        """The drill interlock (the burr stops in the fault state)."""
        self.send("drill", bool(on))

    def deadman(self) -> bool:
        """The simulated surgeon's deadman (see :class:`~forcectl.lab.hand.SimulatedOperator`)."""
        pressed = self.operator.deadman(self.clock.now())
        self._sync_hand()
        return pressed

    def after_tick(self, loop: Any, tick: Any) -> None:
        """The simulated surgeon watches the tick: withdrawal after a force fault, then the reset."""
        self.operator.after_tick(loop, tick)
        self._sync_hand()

    def _sync_hand(self) -> None:
        op = self.operator
        hand = (op.grabbed, op.withdrawing)
        if hand != self._hand:
            self._hand = hand
            self.send("hand", *hand)

    def close(self) -> None:
        """Stop the simulator (its timing report into :attr:`report`) and free the shared memory (idempotent)."""
        if self._closed:
            return
        try:
            if self._proc.is_alive():
                self.send("quit")
                try:
                    self.report = self._expect("report", 5.0)
                except ForceCtlError:
                    pass
                self._proc.join(2.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(2.0)
        finally:
            with self._lock:
                self._closed = True
                self._conn.close()
            del self.state, self.cmd  # the numpy views before the buffer
            self._shm.close()
            self._shm.unlink()
