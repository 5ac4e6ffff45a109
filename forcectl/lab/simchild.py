"""The simulated lab's child process: the physics at 1 kHz on the wall clock, the shared records, the watchdog.

The control process's side is :mod:`forcectl.lab.simprocess` (its docstring
describes the two records, the pipe and the watchdog); this module is what
runs in the child (:func:`child_main`, started by ``spawn``) and what both
sides share: the records' layouts (:func:`layouts`), the sequence-locked record
(:class:`SeqRecord`) and the robot side's stale-data rule (:class:`CommandWatchdog`).
"""

from __future__ import annotations

import gc
import math
import os
import signal
import time
import traceback
from collections.abc import Mapping
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ForceCtlError
from ..hal.base import WallClock

__all__ = ["PHYSICS_DT", "ROLES", "CommandWatchdog", "SeqRecord", "child_main", "field_views", "layouts"]

#: The sensor roles, in the records' order.
ROLES = ("wrist", "drill")
#: The physics step [s].
PHYSICS_DT = 1e-3
_N_DURATIONS = 1 << 19  # physics step durations kept for the timing report (a ring: 8.7 min at 1 kHz)


def layouts(nq: int, nv: int) -> tuple[np.dtype, np.dtype]:
    """The state record's and the command record's dtypes for ``nq`` joints and ``nv`` velocities."""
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
    cmd = np.dtype(
        [("seq", "i8"), ("t", "f8"), ("dq", "f8", (nv,)), ("data_t", "f8"), ("data_role", "i8"), ("engaged", "i8")]
    )
    return state, cmd


def field_views(dtype: np.dtype, buf: Any, offset: int = 0) -> dict[str, NDArray[Any]]:
    """Plain array views of every field of one ``dtype`` record at ``offset`` in ``buf`` (0-d for a scalar field).

    Reading or writing a field of a structured array builds a view per access and
    copying a structured record goes field by field; views made once cost a plain
    array's access.
    """
    out = {}
    fields = dtype.fields
    assert fields is not None  # a record dtype
    for name in dtype.names or ():
        fdt, off = fields[name][:2]
        out[name] = np.ndarray(fdt.shape, dtype=fdt.base, buffer=buf, offset=offset + off)
    return out


class SeqRecord:
    """One record in shared memory, written by one process under a sequence lock.

    The writer changes :attr:`live` (field views into the shared memory) between
    :meth:`begin` and :meth:`end`; a reader's :meth:`read` copies the record's
    bytes and returns field views of that copy (valid until the next :meth:`read`:
    copy what you keep).
    """

    def __init__(self, buf: Any, dtype: np.dtype, offset: int):
        self.dtype = dtype
        self._bytes = np.ndarray((dtype.itemsize,), dtype=np.uint8, buffer=buf, offset=offset)
        #: The fields in the shared memory (the writer's side).
        self.live = field_views(dtype, buf, offset)
        self._seq = self.live["seq"]
        self._copies = [np.zeros(dtype.itemsize, dtype=np.uint8) for _ in range(2)]
        self._views = [field_views(dtype, c) for c in self._copies]
        self._good = 0  # the copy holding the last consistent read
        np.copyto(self._copies[0], self._bytes)

    def begin(self) -> None:
        """Start a write (the sequence number goes odd)."""
        np.add(self._seq, 1, out=self._seq)

    def end(self) -> None:
        """End a write (even again)."""
        np.add(self._seq, 1, out=self._seq)

    def read(self) -> dict[str, NDArray[Any]]:
        """A consistent copy's fields (the last one if the writer stays mid-write for 10000 tries)."""
        seq, src = self._seq, self._bytes
        spare = 1 - self._good
        dst = self._copies[spare]
        for _ in range(10000):
            s1 = int(seq)
            if not s1 & 1:
                np.copyto(dst, src)
                if int(seq) == s1:
                    self._good = spare
                    return self._views[spare]
            time.sleep(0)
        return self._views[self._good]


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

    def check(self, t: float, seq: int, data_t: float, dq: NDArray[np.float64], engaged: bool = False) -> float | None:
        """The data's age [s] if command ``seq`` must stop now (once per command), else None.

        Args:
            t: The physics step's time [s].
            seq: The command's sequence number.
            data_t: Timestamp of the oldest sample the command was computed from [s] (nan: unknown).
            dq: The command [rad/s or m/s].
            engaged: The loop was engaged when it sent the command. A zero command of a
                disengaged loop never trips (nothing moves, nobody is assisted); an engaged
                loop holding zero on stale data does.
        """
        if seq == self._held or not math.isfinite(data_t) or not (engaged or np.any(dq)):
            return None
        age = t - data_t
        if age > self.limit_s + 1e-9:
            self._held = seq
            self.trips += 1
            return age
        return None


class _Child:
    """The simulator process's state: the lab, its sensors, the records, the pipe."""

    def __init__(self, shm: SharedMemory, conn: Any, anatomy: Any, options: Mapping[str, Any], nq: int, nv: int):
        from .simulated import SimulatedLab

        self.conn = conn
        sdt, cdt = layouts(nq, nv)
        self.state = SeqRecord(shm.buf, sdt, 0)
        self.cmd = SeqRecord(shm.buf, cdt, sdt.itemsize)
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
        a = st.live
        st.begin()
        a["t"][()] = js.t if math.isfinite(js.t) else self.t
        a["js_seq"][()] = js.seq
        a["q"][:] = js.q
        a["dq"][:] = js.dq
        a["true_w"][0] = self.lab.W_true
        a["true_w"][1] = self.lab.D_true
        for i, s in enumerate(self.sensors):
            smp = s.latest() if s is not None else None
            if smp is None:
                a["s_seq"][i] = -1
            else:
                a["s_seq"][i] = smp.seq
                a["s_t"][i] = smp.t
                a["s_w"][i] = smp.wrench
                a["s_status"][i] = smp.status
        st.end()

    def step(self, t: float) -> None:
        lab = self.lab
        c = self.cmd.read()
        seq = int(c["seq"])
        if seq != self.cmd_seq:
            self.cmd_seq = seq
            lab.sim.command_velocity(c["dq"].copy(), float(c["t"]))
        age = self.watchdog.check(t, seq, float(c["data_t"]), c["dq"], bool(c["engaged"]))
        if age is not None:  # the command's data passed the deadline: stop, drill off, said to the loop
            lab.sim.command_velocity(np.zeros(lab.sim.nv), t)
            lab.set_enabled(False)
            a = self.state.live  # the count last: the control process reads it first (stores stay in order on x86-64)
            a["wd_t"][()] = t
            a["wd_age_s"][()] = age
            a["wd_role"][()] = int(c["data_role"])
            a["wd_trips"][()] = self.watchdog.trips
        lab.step(t)
        for s, truth in zip(self.sensors, (lab.W_true, lab.D_true), strict=True):
            if s is not None:
                s.set_truth(t, truth)
        self.publish()

    def run(self) -> None:
        """Handle the pipe; once started, step the physics every millisecond of wall time."""
        conn, clock = self.conn, self.clock
        a = self.state.live
        n_steps = 0
        while not self.quit:
            while conn.poll(0 if self.started else 0.05):
                self.handle(conn.recv())
            if not self.started:
                continue
            now = clock.now()
            n = 0
            while self.t + PHYSICS_DT <= now and n < 20:  # catch up, at most 20 ms at once
                self.t += PHYSICS_DT
                c0 = time.perf_counter()
                self.step(self.t)
                d = time.perf_counter() - c0
                self.durations[n_steps % _N_DURATIONS] = d
                n_steps += 1
                a["steps"][()] = n_steps
                if d > a["step_max_s"]:
                    a["step_max_s"][()] = d
                n += 1
            if n == 20:
                self.t = now  # fell behind: the world time jumps instead of bursting
                a["behind"][()] += 1
            time.sleep(max(self.t + PHYSICS_DT - clock.now(), 0.0))
        self.conn.send(("report", self.timing_report(n_steps)))

    def timing_report(self, n_steps: int) -> dict[str, Any]:
        d = self.durations[: min(n_steps, _N_DURATIONS)]
        p = np.percentile(d, [50, 99, 99.9]) if d.size else np.full(3, np.nan)
        a = self.state.live
        return {
            "steps": n_steps,
            "behind": int(a["behind"]),
            "step_p50_s": float(p[0]),
            "step_p99_s": float(p[1]),
            "step_p999_s": float(p[2]),
            "step_max_s": float(a["step_max_s"]),
            "steps_over_1ms": int((d > 1e-3).sum()),
            "long_steps_s": [  # (physics time since the start [s], duration [s]) of the first 20 steps over 1 ms
                (round(float(i) * PHYSICS_DT, 3), float(d[i])) for i in np.flatnonzero(d > 1e-3)[:20]
            ],
        }


def child_main(shm_name: str, conn: Any, anatomy: Any, options: dict[str, Any], nq: int, nv: int) -> None:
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
