"""How late the bare machine wakes a real-time thread: the floor under the loop's periods.

python benchmarks/bare_latency.py [SECONDS]
python benchmarks/bare_latency.py --spin [SECONDS]

Runs ``cyclictest`` (Debian/Ubuntu package ``rt-tests``) with nothing of
forcectl loaded: one SCHED_FIFO thread at priority 80, memory locked, waking
every 2 ms (the control loop's period) for SECONDS (default 300, the wall-clock
benchmark's length), and reads the CPU time the hypervisor took from the
machine (the ``steal`` column of ``/proc/stat``) before and after. Prints the
wake-up latency p50 / p99 / p99.9 / max and how many wake-ups were more than
1, 2 and 4 ms late. A wake-up more than 2 ms late is a period longer than 4 ms
for a loop paced at 2 ms, whatever the loop computes: when the bare thread
shows them, the wall-clock benchmark's periods above 4 ms are the machine's,
not the loop's. Needs root (SCHED_FIFO, mlockall).

``--spin`` takes the wake-up out of the measurement: one thread that never
sleeps, SCHED_FIFO 80, pinned to the last CPU, memory locked, with the kernel's
real-time throttling switched off for the run (``/proc/sys/kernel/
sched_rt_runtime_us`` set to -1 and restored afterwards, also on Ctrl-C),
reads the monotonic clock in a tight loop for SECONDS and counts the gaps
between two reads longer than 1, 2 and 4 ms. Nothing in the guest can preempt
that thread, so a gap is time the virtual CPU did not run: the hypervisor's.
When the spinning thread shows gaps above 4 ms, no pacing of the loop (sleep,
guard or spin) can keep every period under 4 ms on this machine.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
import time

import numpy as np


def _steal_jiffies() -> int:
    with open("/proc/stat") as stat:
        fields = stat.readline().split()
    return int(fields[8])


def _histogram(text: str) -> np.ndarray:
    """Latency of every wake-up [us] from cyclictest's histogram lines."""
    values: list[int] = []
    counts: list[int] = []
    for line in text.splitlines():
        if line.startswith("#") or not line.strip():
            continue
        latency_us, count = line.split()[:2]
        if int(count):
            values.append(int(latency_us))
            counts.append(int(count))
    return np.repeat(np.asarray(values), np.asarray(counts))


_RT_RUNTIME = "/proc/sys/kernel/sched_rt_runtime_us"


def _spin_gaps_ns(seconds: int) -> tuple[np.ndarray, int]:
    """Gaps longer than 0.5 ms between two clock reads of a spinning thread [ns], and the reads."""
    clock = time.perf_counter_ns
    gaps: list[int] = []
    reads = 0
    previous = clock()
    end = previous + seconds * 1_000_000_000
    while previous < end:
        now = clock()
        if now - previous > 500_000:
            gaps.append(now - previous)
        previous = now
        reads += 1
    return np.asarray(gaps, dtype=np.int64), reads


def spin(seconds: int) -> int:
    """The ``--spin`` measurement: gaps a never-sleeping real-time thread sees."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    mcl_current_future = 3
    if ctypes.CDLL(None, use_errno=True).mlockall(mcl_current_future) != 0:
        print(f"bare_latency --spin: mlockall failed (errno {ctypes.get_errno()})")
        return 1
    with open(_RT_RUNTIME) as f:
        rt_runtime = f.read().strip()
    steal_before = _steal_jiffies()
    try:
        with open(_RT_RUNTIME, "w") as f:
            f.write("-1")
        gaps_ns, reads = _spin_gaps_ns(seconds)
    finally:
        with open(_RT_RUNTIME, "w") as f:
            f.write(rt_runtime)
    steal_after = _steal_jiffies()
    print(f"bare_latency --spin: {reads} clock reads in {seconds} s on CPU {cpu}, SCHED_FIFO 80,")
    print(f"  real-time throttling off for the run (restored to {rt_runtime})")
    longest_ms = gaps_ns.max() / 1e6 if gaps_ns.size else 0.0
    print(f"  longest gap between two reads {longest_ms:.2f} ms")
    for limit_ms in (1, 2, 4):
        print(f"  gaps longer than {limit_ms} ms: {int((gaps_ns > limit_ms * 1_000_000).sum())}")
    print(f"  hypervisor steal during the run: {steal_after - steal_before} jiffies")
    return 0


def main(argv: list[str]) -> int:
    args = argv[1:]
    if args[:1] == ["--spin"]:
        return spin(int(args[1]) if len(args) > 1 else 300)
    seconds = int(args[0]) if args else 300
    if shutil.which("cyclictest") is None:
        print("bare_latency: cyclictest not found (apt-get install rt-tests)")
        return 1
    hist_bins_us = 60_000
    command = ["cyclictest", "-m", "-p", "80", "-i", "2000", "-t", "1"]
    command += ["-D", str(seconds), "-q", "-h", str(hist_bins_us)]
    steal_before = _steal_jiffies()
    run = subprocess.run(command, capture_output=True, text=True, check=False)
    steal_after = _steal_jiffies()
    if run.returncode != 0:
        print(f"bare_latency: cyclictest exited {run.returncode}: {run.stderr.strip()}")
        return 1
    late_us = _histogram(run.stdout)
    overflows = [line for line in run.stdout.splitlines() if "Overflows" in line]
    p50, p99, p999 = np.percentile(late_us, [50, 99, 99.9])
    print(f"bare_latency: {late_us.size} wake-ups at 2 ms, {seconds} s, SCHED_FIFO 80, mlockall")
    print(f"  latency p50 {p50:.0f} us  p99 {p99:.0f} us  p99.9 {p999:.0f} us  max {late_us.max()} us")
    for limit_ms in (1, 2, 4):
        print(f"  late by more than {limit_ms} ms: {int((late_us > limit_ms * 1000).sum())}")
    print(f"  hypervisor steal during the run: {steal_after - steal_before} jiffies")
    if overflows:
        print(f"  {overflows[0].strip()} (latencies above {hist_bins_us} us)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
