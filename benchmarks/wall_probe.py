"""Where the wall-clock run's time goes: per-phase times of the control thread, the simulator and the GC.

python benchmarks/wall_probe.py SECONDS [fifo|nice|none] [BUSY]

Runs ``forcectl run``'s Lab with the simulated backends in this process for
SECONDS, with timing hooks on the control thread's phases (the pacer's wake-up
lateness, the operator step, the tick up to the command, the work after the
command: events, the recorder's row and chunk writes, subscribers), on the
simulated robot's calls, on every physics step of the simulator (when it runs
in this process) and on the garbage collector (``gc.callbacks``); BUSY busy
background processes run meanwhile. Prints one line per phase: count,
p50 / p99 / p99.9 / max [ms] and how many took more than 1 ms, then the ticks
whose period exceeded 4 ms with what overlapped them.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from forcectl.lab import Lab, parse_lab_config

pc = time.perf_counter
_SPANS: dict[str, list[tuple[float, float]]] = defaultdict(list)


def _timed(name, fn):
    spans = _SPANS[name]

    def wrapper(*a, **k):
        t0 = pc()
        try:
            return fn(*a, **k)
        finally:
            spans.append((t0, pc()))

    return wrapper


def _gc_hook():
    spans = _SPANS["gc"]
    start = [0.0]

    def cb(phase, info):
        if phase == "start":
            start[0] = pc()
        else:
            spans.append((start[0], pc()))
            _SPANS[f"gc gen{info['generation']}"].append((start[0], pc()))

    gc.callbacks.append(cb)


def _pacer_hook() -> None:
    from forcectl.lab import pacing

    wait = pacing.Pacer.wait
    spans = _SPANS["pacer.wait (sleep+spin)"]
    late = _SPANS["pacer wake-up lateness"]

    def timed_wait(self):
        t0 = pc()
        out = wait(self)
        t1 = pc()
        spans.append((t0, t1))
        late.append((t1 - max(out - self.deadline, 0.0), t1))
        return out

    pacing.Pacer.wait = timed_wait


def _instrument(lab: Lab) -> None:
    _pacer_hook()
    loop = lab.loop
    assert loop is not None
    loop.tick = _timed("tick (whole)", loop.tick)
    rec = getattr(loop.recorder, "recorder", loop.recorder)  # the SessionRecorder behind the writer thread
    if rec is not None:
        rec.write_flat = _timed("recorder.write_flat", rec.write_flat)
        rec._emit_batch = _timed("recorder chunk encode+write", rec._emit_batch)
        rec._flush = _timed("recorder file flush", rec._flush)
    loop._events = _timed("tick events", loop._events)
    loop.controller.step = _timed("controller.step", loop.controller.step)
    robot = loop.robot
    robot.read_state = _timed("robot.read_state", robot.read_state)
    robot._apply_velocity = _timed("robot.command", robot._apply_velocity)
    lab._operator = _timed("operator", lab._operator)
    sim = getattr(getattr(lab.backend, "drill", None), "_step", None)
    if sim is not None:
        lab.backend.drill._step = _timed("physics step (thread)", sim)


def _kernels() -> dict[str, tuple[str, ...]]:
    """Compiled signatures of every numba dispatcher in forcectl's modules."""
    from numba.core.registry import CPUDispatcher

    out = {}
    for name, mod in list(sys.modules.items()):
        if not name.startswith("forcectl") or mod is None:
            continue
        for v in list(vars(mod).values()):
            if isinstance(v, CPUDispatcher):
                out[f"{v.py_func.__module__}.{v.py_func.__name__}"] = tuple(map(str, v.signatures))
    return out


def _table(t0: float) -> None:
    print(f"{'phase':34s} {'n':>7s} {'p50':>7s} {'p99':>7s} {'p99.9':>7s} {'max':>7s} {'>1ms':>6s}")
    for name, spans in sorted(_SPANS.items()):
        if not spans:
            continue
        d = np.array([b - a for a, b in spans]) * 1e3
        p50, p99, p999 = np.percentile(d, [50, 99, 99.9])
        print(f"{name:34s} {d.size:7d} {p50:7.3f} {p99:7.3f} {p999:7.3f} {d.max():7.2f} {(d > 1).sum():6d}")


def _late_ticks(t0: float) -> None:
    starts = np.array([a for a, _ in _SPANS["tick (whole)"]])
    if starts.size < 2:
        return
    per = np.diff(starts)
    late = np.flatnonzero(per > 4e-3)
    print(f"\nperiods > 4 ms: {late.size}")
    others = {k: np.array(v) for k, v in _SPANS.items() if k != "tick (whole)" and v}
    for i in late[:15]:
        a, b = starts[i], starts[i + 1]
        over = []
        for k, arr in others.items():
            m = (arr[:, 1] > a) & (arr[:, 0] < b)
            if m.any():
                dur = (np.minimum(arr[m, 1], b) - np.maximum(arr[m, 0], a)).sum() * 1e3
                if dur > 0.2:
                    over.append(f"{k} {dur:.2f}")
        print(f"  t={a - t0:8.3f} s period {per[i] * 1e3:6.2f} ms: " + "; ".join(over))


def _slow_ticks() -> None:
    """How many ticks over 1 ms overlapped each other phase (the writer thread's, the GC's)."""
    ticks = np.array(_SPANS["tick (whole)"])
    if ticks.size == 0:
        return
    slow = ticks[(ticks[:, 1] - ticks[:, 0]) > 1e-3]
    print(f"\nticks > 1 ms: {len(slow)} of {len(ticks)}; of them overlapping:")
    for k, v in sorted(_SPANS.items()):
        if (
            k in ("tick (whole)", "controller.step", "tick events", "robot.read_state", "robot.command", "operator")
            or k.startswith("pacer")
            or not v
        ):
            continue
        arr = np.array(v)
        n = sum(bool(((arr[:, 1] > a) & (arr[:, 0] < b)).any()) for a, b in slow)
        print(f"  {k:34s} {n:6d}")


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    priority = sys.argv[2] if len(sys.argv) > 2 else "fifo"
    busy = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    extra = sys.argv[4:]  # key=value robot options
    robot = {"kind": "simulated", "grab_s": 0.2}
    for kv in extra:
        k, _, v = kv.partition("=")
        robot[k] = v
    with tempfile.TemporaryDirectory() as tmp:
        cfg = parse_lab_config(
            {
                "robot": robot,
                "sensors": {"wrist": {"kind": "simulated"}, "drill": {"kind": "simulated"}},
                "recording": str(Path(tmp) / "probe.mcap"),
                "control": {
                    "engage": "deadman",
                    "duration_s": seconds,
                    "priority": priority,
                    "startup_timeout_s": 30.0,
                },
            }
        )
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
        lab = Lab(cfg)
        try:
            lab.start()
            _instrument(lab)
            _gc_hook()
            before = _kernels()
            t0 = pc()
            res = lab.run()
            after = _kernels()
            late = sorted((k, set(n) - set(before.get(k, ()))) for k, n in after.items() if n != before.get(k, ()))
            print(f"kernels first loaded during the run: {late}")
        finally:
            lab.shutdown()
            for h in hogs:
                h.kill()
                h.wait()
        print(f"{res}; load {os.getloadavg()[0]:.2f}; gc thresholds {gc.get_threshold()}")
        _table(t0)
        _slow_ticks()
        _late_ticks(t0)


if __name__ == "__main__":
    main()
