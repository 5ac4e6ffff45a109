"""The controller tick with the twin: its compiled call through the ``KernelEntry`` against numba's dispatcher, in one process.

Run: ``python benchmarks/tick_entry_ab.py [--batches 20] [--ticks 500]``, or
``python benchmarks/tick_entry_ab.py --session 30`` for a simulated novice session's ticks.

Builds the tick of ``benchmarks/test_bench_control.py::test_bench_tick_with_twin``
(REMS, the phantom of seed 0, the burr 0.2 mm into its bone, 800 ticks to
settle), then alternates two ways of making the compiled tick's one call
(``forcectl.tick_kernel.checked_tick``) in batches: through the compiled
tick's :class:`forcectl._jit.KernelEntry` (what ``step`` does) and through
the kernel's numba dispatcher (``checked_tick(*args)``, what it did before).
Each batch times ``SituationalAwareController.step`` over ``--ticks`` ticks
(``perf_counter_ns``, after 100 untimed ticks); the output is the median over
the batches of each way's batch median [us] and their difference. One
process, the same objects and the same memory for both ways: the
difference is the call's, which alternated processes (``tick_before_after.py``)
cannot resolve below about a microsecond on a shared machine.

With ``--session SECONDS``: a 1 s warm-up session, then one novice session of
SECONDS (``forcectl.sim.runner.run_session``, the sensors' samples in the
tick, so in the entry's key), the two ways alternated every 50 ticks of its
controller; the output is each way's median ``step`` [us] over the session.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import Any

import numpy as np

import forcectl.compiled_tick as compiled_module
from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.tick_kernel import checked_tick
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.twin import DigitalTwin

DT = 0.002


def _dispatcher(_key: Any, *args: Any) -> Any:
    """The compiled tick's call through numba's dispatcher (what the entry replaces)."""
    return checked_tick(*args)


def session(seconds: float) -> None:
    """A novice session's ``step``, the two ways alternated every 50 ticks (see the module docstring)."""
    from forcectl.sim.runner import run_session

    made: list[Any] = []
    init = compiled_module.CompiledTick.__init__
    step = SituationalAwareController.step
    times: dict[str, list[int]] = {"KernelEntry": [], "dispatcher": []}
    entries: dict[int, Any] = {}
    count = [0]

    def noting_init(self: Any, *a: Any, **k: Any) -> None:
        init(self, *a, **k)
        made.append(self)
        entries[id(self)] = self._checked

    def alternating_step(self: Any, *a: Any, **k: Any) -> Any:
        way = "KernelEntry" if (count[0] // 50) % 2 == 0 else "dispatcher"
        if made:
            made[-1]._checked = entries[id(made[-1])] if way == "KernelEntry" else _dispatcher
        count[0] += 1
        t0 = time.perf_counter_ns()
        result = step(self, *a, **k)
        times[way].append(time.perf_counter_ns() - t0)
        return result

    compiled_module.CompiledTick.__init__ = noting_init  # type: ignore[method-assign]
    SituationalAwareController.step = alternating_step  # type: ignore[method-assign]
    run_session(duration=1.0)
    for v in times.values():
        v.clear()
    run_session(duration=seconds)
    a, b = (statistics.median(times[k]) / 1e3 for k in ("dispatcher", "KernelEntry"))
    n = len(times["KernelEntry"])
    print(
        f"{seconds:.0f} s novice session, {n} ticks each: step through numba's dispatcher {a:.2f} us; "
        f"through the KernelEntry {b:.2f} us; {b - a:+.2f} us"
    )


def main(argv: list[str] | None = None) -> int:
    """Alternate the two calls and print their medians [us]."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, default=20)
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--session", type=float, default=None, help="a novice session of this many seconds instead")
    args = ap.parse_args(argv)
    if args.session is not None:
        session(args.session)
        return 0
    m = RobotModel.rems()
    q = np.array(m.q_neutral, dtype=np.float64)
    tip, _ = m.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)
    ctl = SituationalAwareController(m, twin=DigitalTwin(temporal_bone_phantom(seed=0), registration=T))
    ctl.engage(0.0, q)
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    clock = [0.0]
    ns = time.perf_counter_ns

    def step() -> None:
        clock[0] += DT
        ctl.step(clock[0], q, F_H, F_T)

    for _ in range(800):
        step()
    compiled = ctl._compiled_tick()
    assert compiled is not None, "the benchmark's controller runs the compiled tick"
    entry = compiled._checked
    ways: dict[str, Any] = {"KernelEntry": entry, "dispatcher": _dispatcher}
    medians: dict[str, list[float]] = {k: [] for k in ways}
    for _ in range(args.batches):
        for name, call in ways.items():
            compiled._checked = call
            for _ in range(100):
                step()
            out = []
            for _ in range(args.ticks):
                t0 = ns()
                step()
                out.append(ns() - t0)
            medians[name].append(statistics.median(out) / 1e3)
    compiled._checked = entry
    a, b = (statistics.median(medians[k]) for k in ("dispatcher", "KernelEntry"))
    print(
        f"step, the call through numba's dispatcher: {a:.2f} us; through the KernelEntry: {b:.2f} us; {b - a:+.2f} us"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
