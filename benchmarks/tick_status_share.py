"""Where a simulated session's controller time goes, by how the fused tick ended.

python benchmarks/tick_status_share.py [SECONDS]

Runs a 2 s warm-up session, then one novice session of SECONDS (default 30)
with the controller's ``step`` timed and the fused call's status
(:class:`forcectl.tick_kernel.TickStatus`) noted on every tick, and prints per
status: ticks, mean, median and 99th percentile of ``step`` [us] and the
share of the session's controller time (a mean far above its median comes from
a few long ticks: preemption under load, or a kernel loaded on first use). Ticks that never reach the fused call (stopped, faulted, no twin) are
counted as "no fused call". The steady tick of the controller benchmark is the
``DONE`` row; the others are the ticks the fused call hands back to Python. The
status is noted at the compiled tick's kernel entries (a subclass of
:class:`forcectl._jit.KernelEntry`), so the ticks run through the overloads'
entry points as in a session without the count.
"""

from __future__ import annotations

import collections
import statistics
import sys
import time
from typing import Any

import forcectl.compiled_tick as compiled
import forcectl.controller as controller
from forcectl._jit import KernelEntry
from forcectl.sim.runner import run_session
from forcectl.tick_kernel import TickStatus

_seconds: collections.defaultdict[int, list[float]] = collections.defaultdict(list)
_last = {"status": -1}
_step = controller.SituationalAwareController.step


class _NotingEntry(KernelEntry):
    """The compiled tick's entry, noting the last call's status (after a check in Python: the fused call's)."""

    def __call__(self, key: Any, *args: Any) -> Any:
        result = super().__call__(key, *args)
        _last["status"] = int(result[0])
        return result


def _timed_step(self: Any, *args: Any, **kwargs: Any) -> Any:
    _last["status"] = -1
    t0 = time.perf_counter()
    result = _step(self, *args, **kwargs)
    _seconds[_last["status"]].append(time.perf_counter() - t0)
    return result


def main(argv: list[str]) -> int:
    seconds = float(argv[1]) if len(argv) > 1 else 30.0
    compiled.KernelEntry = _NotingEntry  # type: ignore[misc]  # the entries CompiledTick.of builds
    controller.SituationalAwareController.step = _timed_step  # type: ignore[method-assign]
    run_session(duration=2.0)
    _seconds.clear()
    t0 = time.perf_counter()
    run_session(duration=seconds)
    wall = time.perf_counter() - t0
    ticks = sum(len(v) for v in _seconds.values())
    total = sum(sum(v) for v in _seconds.values())
    print(f"{seconds:.0f} s novice session: wall {wall:.2f} s, {ticks} ticks, step {1e6 * total / ticks:.1f} us mean")
    for status in sorted(_seconds):
        name = "no fused call" if status < 0 else TickStatus(status).name
        us = sorted(1e6 * x for x in _seconds[status])
        n = len(us)
        mean_us = sum(us) / n
        print(
            f"  {name:14s} {n:6d} ticks, mean {mean_us:8.1f} us, median {statistics.median(us):8.1f} us, "
            f"p99 {us[min(n - 1, int(0.99 * n))]:8.1f} us, {100 * sum(us) / 1e6 / total:5.1f} % of step time"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
