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
a moving command computed from a sample older than the safety layer's stale-data
deadline (``fault_after_s``, 20 ms) is not executed: at the physics step where the
command's data passes the deadline the simulated robot gets zero velocity and the
drill goes off, whether or not the control loop ticks on time. The trip (its
time, the data's age, the sensor) goes into the state record; the control
process latches it as the stale-data fault before its next tick
(:meth:`SimulatorProcess.before_tick`). A real robot's controller has the same
rule when it stops on a command that is not renewed in time.

The simulated surgeon's deadman and fault handling
(:class:`~forcectl.lab.hand.SimulatedOperator`) run in the control process
after every tick and send the hand's grab / withdrawal to the simulator.
"""

from __future__ import annotations

import gc
import math
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections.abc import Mapping
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ForceCtlError
from ..hal.base import ForceSensor, JointState, Robot, WallClock, WrenchSample
from .hand import SimulatedOperator

__all__ = ["CommandWatchdog", "ProcessRobot", "ProcessSensor", "SimulatorProcess"]

ROLES = ("wrist", "drill")
_PHYSICS_DT = 1e-3
_STARTUP_S = 300.0  # the child's imports and kernel loading (compiles on a fresh cache, under load)
_N_DURATIONS = 1 << 19  # physics step durations kept for the timing report (a ring: 8.7 min at 1 kHz)


def _layouts(nq: int, nv: int) -> tuple[np.dtype, np.dtype]:
    state = np.dtype(
        [
            ("seq", "i8"),
            ("t", "f8"),
            ("js_seq", "i8"),
            ("q", "f8", (nq,)),
            ("dq", "f8", (nv,)),
            ("s_seq", "i8", (2,)),  # the sample's own sequence number, -1 before the first
            ("s_t", "f8", (2,)),
            ("s_w", "f8", (2, 6)),
            ("s_status", "i8", (2,)),
            ("true_w", "f8", (2, 6)),  # the true wrench at each sensor (for sensors emulated elsewhere)
            ("steps", "i8"),
            ("behind", "i8"),  # times the physics fell 20 steps behind and jumped
            ("step_max_s", "f8"),
            ("wd_trips", "i8"),  # the robot-side watchdog's trips so far
            ("wd_t", "f8"),  # the newest trip's time [s]
            ("wd_age_s", "f8"),  # the command's data age at that trip [s]
            ("wd_role", "i8"),  # the sensor (ROLES index) whose sample was the oldest
        ]
    )
    cmd = np.dtype([("seq", "i8"), ("t", "f8"), ("dq", "f8", (nv,)), ("data_t", "f8"), ("data_role", "i8")])
    return state, cmd


class _SeqRecord:
    """One record in shared memory, written by one process under a sequence lock."""

    def __init__(self, buf: Any, dtype: np.dtype, offset: int):
        self.a = np.ndarray((1,), dtype=dtype, buffer=buf, offset=offset)
        self._last = self.a.copy()[0]

    def begin(self) -> None:
        """Start a write (the sequence number goes odd)."""
        self.a["seq"] += 1

    def end(self) -> None:
        """End a write (even again)."""
        self.a["seq"] += 1

    def read(self) -> Any:
        """A consistent copy of the record (the last one if the writer stays mid-write for 10000 tries)."""
        a = self.a
        for _ in range(10000):
            s1 = int(a["seq"][0])
            if not s1 & 1:
                snap = a.copy()
                if int(a["seq"][0]) == s1:
                    self._last = snap[0]
                    return self._last
            time.sleep(0)
        return self._last


class CommandWatchdog:
    """The robot side's stale-data rule: no motion on a command computed from data older than ``limit_s``.

    Args:
        limit_s: The deadline [s] (the safety layer's ``fault_after_s``; inf: off until set).
    """

    def __init__(self, limit_s: float = math.inf):
        self.limit_s = float(limit_s)
        #: Trips so far.
        self.trips = 0
        self._held = -1

    def check(self, t: float, seq: int, data_t: float, dq: NDArray[np.float64]) -> float | None:
        """The data's age [s] if command ``seq`` must stop now (once per command), else None.

        Args:
            t: The physics step's time [s].
            seq: The command's sequence number.
            data_t: Timestamp of the oldest sample the command was computed from [s] (nan: unknown).
            dq: The command [rad/s or m/s] (a zero command never trips).
        """
        if seq == self._held or not math.isfinite(data_t) or not np.any(dq):
            return None
        age = t - data_t
        if age > self.limit_s + 1e-9:
            self._held = seq
            self.trips += 1
            return age
        return None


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
        c.begin()
        a = c.a
        a["t"] = t
        a["dq"][0] = dq
        a["data_t"] = data_t
        a["data_role"] = role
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
        sdt, cdt = _layouts(model.nq, model.nv)
        self._shm = SharedMemory(create=True, size=sdt.itemsize + cdt.itemsize)
        self.state = _SeqRecord(self._shm.buf, sdt, 0)
        self.cmd = _SeqRecord(self._shm.buf, cdt, sdt.itemsize)
        self._lock = threading.Lock()
        self._closed = False
        self._hand = (False, False)
        self._sensors: dict[int, ProcessSensor] = {}
        self._wd_trips = 0
        self._wd_armed = False
        #: The child's timing report after :meth:`close` (physics step percentiles, counters), or {}.
        self.report: dict[str, Any] = {}
        #: The child's error text, if it failed.
        self.error = ""
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_child_main,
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
        a = self.state.a
        if int(a["wd_trips"][0]) == self._wd_trips:  # one aligned 8-byte read: no lock needed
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


# -- the child process -------------------------------------------------------------------------------
class _Child:
    """The simulator process's state: the lab, its sensors, the records, the pipe."""

    def __init__(self, shm: SharedMemory, conn: Any, anatomy: Any, options: Mapping[str, Any], nq: int, nv: int):
        from .simulated import SimulatedLab

        self.conn = conn
        sdt, cdt = _layouts(nq, nv)
        self.state = _SeqRecord(shm.buf, sdt, 0)
        self.cmd = _SeqRecord(shm.buf, cdt, sdt.itemsize)
        self.clock = WallClock()
        self.lab = SimulatedLab(anatomy, self.clock, **options)
        self.sensors: list[Any] = [None, None]
        self.cmd_seq = 0
        self.watchdog = CommandWatchdog()
        self.started = False
        self.quit = False
        self.durations = np.zeros(_N_DURATIONS)
        self.t = self.clock.now()
        lab = self.lab
        lab.step(self.t)  # kernels loaded, the truth set
        self.publish()
        w = lab.wmodel
        conn.send(("ready", {"T_pb": lab.T_pb.tolist(), "tool_mass": w.tool.mass, "tool_com": list(w.tool.com)}))

    def handle(self, msg: tuple[Any, ...]) -> None:
        kind, args = msg[0], msg[1:]
        lab, sim = self.lab, self.lab.sim
        if kind == "hand":
            lab.operator.grabbed, lab.operator.withdrawing = bool(args[0]), bool(args[1])
        elif kind == "drill":
            lab.set_enabled(bool(args[0]))
        elif kind == "stop":
            sim.stop()
        elif kind == "release":
            sim.release()
        elif kind == "tare":
            s = self.sensors[ROLES.index(args[0])]
            if s is not None:
                s.tare()
        elif kind == "sensor":
            self.add_sensor(str(args[0]), args[1])
        elif kind == "start":
            self.start(str(args[0]), args[1])
        elif kind == "watchdog":
            self.watchdog.limit_s = float(args[0])
        elif kind == "quit":
            self.quit = True

    def add_sensor(self, role: str, options: Mapping[str, Any]) -> None:
        from ..hal import SimulatedDrillSensor, SimulatedWristSensor

        cls = SimulatedWristSensor if role == "wrist" else SimulatedDrillSensor
        s = cls(t0=self.clock.now(), **options)
        self.sensors[ROLES.index(role)] = s
        meta = {"name": s.name, "rate_hz": s.rate_hz, "frame": s.frame, "calibrated_range": s.calibrated_range.tolist()}
        self.conn.send(("sensor", meta))

    def start(self, policy: str, avoid_cpu: int | None) -> None:
        from .pacing import request_priority

        got = request_priority(policy) if policy != "none" else "normal priority"
        others = set(range(os.cpu_count() or 1)) - {avoid_cpu}
        if avoid_cpu is not None and others:
            try:
                os.sched_setaffinity(0, others)
                got += f"; off CPU {avoid_cpu}"
            except (AttributeError, OSError):
                pass
        gc.collect()
        gc.freeze()  # the set-up's objects out of the collector's sight: a full collection scans only the run's
        self.t = self.clock.now()
        self.started = True
        self.conn.send(("started", got))

    def publish(self) -> None:
        """The measured joint state and the sensors' newest samples into the state record."""
        js = self.lab.sim.read_state()
        st = self.state
        a = st.a
        st.begin()
        a["t"] = js.t if math.isfinite(js.t) else self.t
        a["js_seq"] = js.seq
        a["q"][0] = js.q
        a["dq"][0] = js.dq
        a["true_w"][0, 0] = self.lab.W_true
        a["true_w"][0, 1] = self.lab.D_true
        for i, s in enumerate(self.sensors):
            smp = s.latest() if s is not None else None
            if smp is None:
                a["s_seq"][0, i] = -1
            else:
                a["s_seq"][0, i] = smp.seq
                a["s_t"][0, i] = smp.t
                a["s_w"][0, i] = smp.wrench
                a["s_status"][0, i] = smp.status
        st.end()

    def step(self, t: float) -> None:
        lab = self.lab
        c = self.cmd.read()
        seq = int(c["seq"])
        if seq != self.cmd_seq:
            self.cmd_seq = seq
            lab.sim.command_velocity(c["dq"].copy(), float(c["t"]))
        age = self.watchdog.check(t, seq, float(c["data_t"]), c["dq"])
        if age is not None:  # the command's data passed the deadline: stop, drill off, said to the loop
            lab.sim.command_velocity(np.zeros(lab.sim.nv), t)
            lab.set_enabled(False)
            a = self.state.a  # the count last: the control process reads it first (stores stay in order on x86-64)
            a["wd_t"] = t
            a["wd_age_s"] = age
            a["wd_role"] = int(c["data_role"])
            a["wd_trips"] = self.watchdog.trips  # last: the control process reads the count first
        lab.step(t)
        for s, truth in zip(self.sensors, (lab.W_true, lab.D_true), strict=True):
            if s is not None:
                s.set_truth(t, truth)
        self.publish()

    def run(self) -> None:
        """Handle the pipe; once started, step the physics every millisecond of wall time."""
        conn, clock = self.conn, self.clock
        a = self.state.a
        n_steps = 0
        while not self.quit:
            while conn.poll(0 if self.started else 0.05):
                self.handle(conn.recv())
            if not self.started:
                continue
            now = clock.now()
            n = 0
            while self.t + _PHYSICS_DT <= now and n < 20:  # catch up, at most 20 ms at once
                self.t += _PHYSICS_DT
                c0 = time.perf_counter()
                self.step(self.t)
                d = time.perf_counter() - c0
                self.durations[n_steps % _N_DURATIONS] = d
                n_steps += 1
                a["steps"] = n_steps
                if d > a["step_max_s"][0]:
                    a["step_max_s"] = d
                n += 1
            if n == 20:
                self.t = now  # fell behind: the world time jumps instead of bursting
                a["behind"] += 1
            time.sleep(max(self.t + _PHYSICS_DT - clock.now(), 0.0))
        self.conn.send(("report", self.timing_report(n_steps)))

    def timing_report(self, n_steps: int) -> dict[str, Any]:
        d = self.durations[: min(n_steps, _N_DURATIONS)]
        p = np.percentile(d, [50, 99, 99.9]) if d.size else np.full(3, np.nan)
        a = self.state.a
        return {
            "steps": n_steps,
            "behind": int(a["behind"][0]),
            "step_p50_s": float(p[0]),
            "step_p99_s": float(p[1]),
            "step_p999_s": float(p[2]),
            "step_max_s": float(a["step_max_s"][0]),
            "steps_over_1ms": int((d > 1e-3).sum()),
            "long_steps_s": [  # (physics time since the start [s], duration [s]) of the first 20 steps over 1 ms
                (round(float(i) * _PHYSICS_DT, 3), float(d[i])) for i in np.flatnonzero(d > 1e-3)[:20]
            ],
        }


def _child_main(shm_name: str, conn: Any, anatomy: Any, options: dict[str, Any], nq: int, nv: int) -> None:
    """The simulator process's entry point (errors go back through the pipe, one line).

    Ctrl-C on the terminal reaches the whole process group: the child ignores it and
    stops when the control process, which handles it, says "quit" (or goes away).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    shm = SharedMemory(name=shm_name)
    child: _Child | None = None
    try:
        child = _Child(shm, conn, anatomy, options, nq, nv)
        child.run()
    except (EOFError, BrokenPipeError):  # the control process is gone
        pass
    except ForceCtlError as exc:
        _send_error(conn, str(exc))
    except Exception as exc:  # the control process sees the stale samples and faults; the error is said
        _send_error(conn, f"{type(exc).__name__}: {exc} ({traceback.format_exc(limit=-1).strip().splitlines()[-2]})")
    finally:
        if child is not None:
            del child.state, child.cmd
        shm.close()


def _send_error(conn: Any, text: str) -> None:
    try:
        conn.send(("error", text))
    except (BrokenPipeError, OSError):
        pass
