"""Wall-clock pacing of the control thread: sleep, then spin the last fraction of a millisecond.

:class:`Pacer` schedules tick ``k`` at ``t0 + k * period`` (from the previous
deadline, never ``now + period``); it sleeps until ``spin_s`` before the
deadline and busy-waits the rest, so the tick starts within microseconds of
its deadline when the scheduler wakes the thread in time (each turn of the spin
is a ``sleep(0)``, which hands the interpreter lock to the other threads). A tick that starts
late skips the deadlines it missed (no burst of catch-up ticks).

The three pacing modes of ``control.pacing``:

* ``sleep`` (default): sleep, then spin the last ``spin_s``. Costs the tick's
  compute plus ``spin_s`` per period. A core that has nothing to run while the
  thread sleeps goes idle; on a virtual machine an idle virtual CPU halts to the
  host, and its wake-up can take milliseconds (the tail of the period).
* ``spin``: busy-wait the whole period (``Pacer(spin_whole=True)``): the control
  thread's core never idles. Costs one core at 100 %. Refused with SCHED_FIFO
  (the kernel's real-time throttling stops a thread that never sleeps for
  about 50 ms every second).
* ``guard``: ``sleep`` pacing plus a :class:`KeepAwake`: one busy process per
  CPU at the lowest scheduling class (``SCHED_IDLE``), which runs only when
  nothing else wants that CPU, so no core ever idles and every wake-up (the
  control thread's, the simulator's, the recording writer's, an interpreter
  lock hand-over) lands on a running CPU. Costs every core at 100 % as the
  operating system counts it (the load average rises by the number of CPUs;
  power and heat as under full load); other work loses next to nothing to it.

:func:`request_priority` asks for real-time scheduling and a CPU, and says what
it got; :func:`helper_thread_policy` puts a helper thread (the recording's
writer) one real-time priority below the control thread, so the control thread preempts it.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable

from .._checks import check_positive

__all__ = ["KeepAwake", "Pacer", "SavedPriority", "helper_thread_policy", "request_priority"]


class Pacer:
    """Deadlines every ``period_s`` on ``now`` (default ``time.monotonic``).

    Args:
        rate_hz: Tick rate [Hz].
        spin_s: Busy-wait this long before each deadline [s].
        now: The clock [s].
        sleep: Sleep function [s].
        spin_whole: Busy-wait the whole period (``pacing: spin``; ``spin_s`` is then unused).
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        spin_s: float = 0.3e-3,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        spin_whole: bool = False,
    ):
        self.period_s = 1.0 / check_positive("rate_hz", rate_hz)
        self.spin_s = math.inf if spin_whole else check_positive("spin_s", spin_s, allow_zero=True)
        self._now = now
        self._sleep = sleep
        self._deadline: float | None = None
        #: Deadlines that passed before the tick could start.
        self.missed = 0

    @property
    def deadline(self) -> float:
        """The deadline of the current tick [s] (nan before the first :meth:`wait`)."""
        return math.nan if self._deadline is None else self._deadline

    def wait(self) -> float:
        """Block until the next deadline; returns the time the tick starts [s]."""
        now = self._now()
        if self._deadline is None:
            self._deadline = now
            return now
        self._deadline += self.period_s
        if now > self._deadline:  # late: start now, back on the grid from the last missed deadline
            skip = math.floor((now - self._deadline) / self.period_s)
            self.missed += skip + 1
            self._deadline += skip * self.period_s
            return now
        rest = self._deadline - now - self.spin_s
        if rest > 0:
            self._sleep(rest)
        deadline = self._deadline
        t = self._now()
        while t < deadline:  # the spin yields the GIL on every turn: the sensor threads keep running
            self._sleep(0.0)
            t = self._now()
        return t


class SavedPriority:
    """The calling thread's scheduling policy and CPU set before :func:`request_priority`, to restore."""

    def __init__(self) -> None:
        try:
            self.policy = os.sched_getscheduler(0)
            self.param = os.sched_getparam(0)
            self.cpus = os.sched_getaffinity(0)
        except (AttributeError, OSError):
            self.policy = -1

    def restore(self) -> None:
        """Put the policy and the CPU set back (best effort)."""
        if self.policy < 0:
            return
        try:
            os.sched_setscheduler(0, self.policy, self.param)
            os.sched_setaffinity(0, self.cpus)
        except (PermissionError, OSError):
            pass


def request_priority(policy: str, cpu: int | None = None) -> str:
    """Ask for the control thread's priority ("fifo": SCHED_FIFO 50, "nice": -10, "none") and CPU.

    Returns:
        One line saying what was granted and what was refused (and why).
    """
    parts = []
    if policy == "fifo":
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            parts.append("SCHED_FIFO priority 50")
        except (AttributeError, PermissionError, OSError) as exc:
            parts.append(f"SCHED_FIFO refused ({type(exc).__name__}: {exc}); normal priority")
    elif policy == "nice":
        try:
            os.nice(-10)
            parts.append("nice -10")
        except (AttributeError, PermissionError, OSError) as exc:
            parts.append(f"nice -10 refused ({type(exc).__name__}: {exc}); normal priority")
    else:
        parts.append("normal priority (control.priority: none)")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
            parts.append(f"pinned to CPU {cpu}")
        except (AttributeError, PermissionError, OSError) as exc:
            parts.append(f"CPU {cpu} refused ({type(exc).__name__}: {exc})")
    return "; ".join(parts)


def helper_thread_policy() -> None:
    """Put the calling helper thread (the recording's writer, the keys) one real-time priority below the control thread.

    A helper started after :func:`request_priority` inherits the control
    thread's SCHED_FIFO priority; at the same priority the control thread cannot
    preempt it on a shared CPU. One below, the control thread preempts it, and it
    still preempts every normal process: at normal scheduling a helper holding the
    interpreter lock could be preempted by any other process while the control
    thread waits for that lock. Nothing changes for a thread at normal
    scheduling; best effort (nothing is raised where the call is not available).
    """
    try:
        policy = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
        if policy in (os.SCHED_FIFO, os.SCHED_RR) and prio > 1:
            os.sched_setscheduler(0, policy, os.sched_param(prio - 1))
    except (AttributeError, PermissionError, OSError):
        pass


_GUARD_CODE = """
import os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
cpu, parent = int(sys.argv[1]), int(sys.argv[2])
try:
    os.sched_setaffinity(0, {cpu})
except (AttributeError, OSError):
    pass
try:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    got = "SCHED_IDLE"
except (AttributeError, PermissionError, OSError):
    os.nice(19)
    got = "nice 19"
sys.stdout.write(got + "\\n")
sys.stdout.flush()
sys.stdout.close()
while os.getppid() == parent:  # ends by itself if the control process is gone
    for _ in range(200000):
        pass
"""


class KeepAwake:
    """One busy process per CPU at the lowest scheduling class, so that no CPU ever idles (``pacing: guard``).

    Each process pins itself to its CPU, takes ``SCHED_IDLE`` (``nice 19`` where
    that is refused) and spins until :meth:`stop` (or until the process that
    started it is gone). See the module docstring for what it costs.

    Args:
        cpus: The CPUs to keep awake (default: every CPU this process may run on).
    """

    def __init__(self, cpus: set[int] | None = None):
        if cpus is None:
            try:
                cpus = set(os.sched_getaffinity(0))
            except AttributeError:
                cpus = set(range(os.cpu_count() or 1))
        self.cpus = sorted(cpus)
        self._procs: list[subprocess.Popen[str]] = []
        #: One line: what each process got, or why none runs.
        self.report = ""

    def start(self) -> str:
        """Start the processes (idempotent); returns :attr:`report`."""
        if self._procs:
            return self.report
        got = []
        try:
            for cpu in self.cpus:
                p = subprocess.Popen(
                    [sys.executable, "-c", _GUARD_CODE, str(cpu), str(os.getpid())],
                    stdout=subprocess.PIPE,
                    stdin=subprocess.DEVNULL,
                    text=True,
                )
                self._procs.append(p)
                assert p.stdout is not None
                got.append(f"CPU {cpu} {p.stdout.readline().strip() or 'not started'}")
                p.stdout.close()
        except OSError as exc:
            self.stop()
            self.report = f"keep-awake refused ({type(exc).__name__}: {exc})"
            return self.report
        self.report = "keep-awake: " + ", ".join(got)
        return self.report

    @property
    def running(self) -> int:
        """Processes still running."""
        return sum(p.poll() is None for p in self._procs)

    def stop(self) -> None:
        """End every process (idempotent)."""
        for p in self._procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        self._procs = []
