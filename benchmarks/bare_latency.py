"""How late the bare machine wakes a real-time thread: the floor under the loop's periods.

python benchmarks/bare_latency.py [SECONDS]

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
"""

from __future__ import annotations

import shutil
import subprocess
import sys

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


def main(argv: list[str]) -> int:
    seconds = int(argv[1]) if len(argv) > 1 else 300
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
