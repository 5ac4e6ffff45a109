"""The safety layer's check + finish per tick: the packed buffer, this session's start and now, one process each.

Run: ``python benchmarks/safety_before_after.py [--rounds 30]``

Why one process per version: numba's dispatcher recognises a structured
(record) array argument by its dtype object; an *equal* dtype that is another
object (a second copy of the same module, as when two versions of the safety
package are imported side by side) is compared field by field on every call,
about 3 us per record argument on this machine. In one process, every named
version but the first one typed pays that, which no real session does.

Each version (``forcectl/safety`` at ``BASELINE`` (packed float buffers), at
``SESSION_START`` and the working tree's) runs in its own long-lived
subprocess, read from git as in ``benchmarks/test_bench_safety_state.py``.
The parent asks each in turn for one round, so all see the same load; a round
is the best of 5 runs of 200 ticks [us per tick]. Two ticks are timed:
``samples`` (two sensors, a samples dict per tick, read-only q, F_H, F_T, no
distances: the tick of a session) and ``none`` (no samples: the controller's
tick without sensors). The table gives, over the rounds, the minimum and the
median, and their ratio to the packed buffer's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VERSIONS = ("packed", "session_start", "named")

_CHILD = r"""
import json, sys, tempfile, timeit
from pathlib import Path
sys.path.insert(0, sys.argv[2])
import numpy as np
import test_bench_safety_state as B

version = sys.argv[1]
tmp = Path(tempfile.mkdtemp())
if version == "packed":
    pkg = B._baseline_package(tmp)
elif version == "session_start":
    pkg = B._baseline_package(tmp, B.SESSION_START, "forcectl._safety_session_start")
else:
    pkg = sys.modules["forcectl.safety"]

def make(with_samples):
    q = np.asarray(B.MODEL.q_neutral, dtype=float) + np.array([0.01, -0.01, 0.0, 0.05, -0.05])
    F_H, F_T = np.array([2.0, 1.0, -1.5, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.5])
    J = B.MODEL.jacobian(q)
    dq = np.linalg.lstsq(J, 0.7 * 0.005 * F_H, rcond=None)[0]
    sup = B._supervisor(pkg, q)
    ticks = B._Ticks(F_H, F_T)
    q, F_H, F_T = B._readonly(q, F_H, F_T)

    def tick():
        t, s = ticks.next()
        sup.check(t, q, F_H, F_T, samples=s if with_samples else None)
        out = sup.finish(dq, J, sigma=0.7)
        return out

    for _ in range(300):
        out = tick()
    assert not out.stopped and out.fault is None
    np.testing.assert_allclose(out.dq, dq, atol=1e-15)
    return tick

cases = {"samples": make(True), "none": make(False)}
print("ready", flush=True)
for line in sys.stdin:
    res = {k: min(timeit.repeat(f, number=200, repeat=5)) / 200 * 1e6 for k, f in cases.items()}
    print(json.dumps(res), flush=True)
"""


def main() -> int:
    """Run the rounds and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=30)
    args = ap.parse_args()
    env = {"PYTHONPATH": str(ROOT)}
    import os

    env = {**os.environ, **env}
    procs = {
        v: subprocess.Popen(
            [sys.executable, "-c", _CHILD, v, str(ROOT / "benchmarks")],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=ROOT,
        )
        for v in VERSIONS
    }
    for v, p in procs.items():
        assert p.stdout is not None
        if p.stdout.readline().strip() != "ready":
            raise SystemExit(f"{v}: the worker did not start")
    rounds: dict[str, dict[str, list[float]]] = {v: {"samples": [], "none": []} for v in VERSIONS}
    for _ in range(args.rounds):
        for v, p in procs.items():
            assert p.stdin is not None and p.stdout is not None
            p.stdin.write("go\n")
            p.stdin.flush()
            for k, x in json.loads(p.stdout.readline()).items():
                rounds[v][k].append(x)
    for p in procs.values():
        assert p.stdin is not None
        p.stdin.close()
        p.wait()
    print(f"{args.rounds} rounds, us per tick: min / median over the rounds (ratio to packed)")
    for case in ("samples", "none"):
        base = rounds["packed"][case]
        b_min, b_med = min(base), statistics.median(base)
        for v in VERSIONS:
            xs = rounds[v][case]
            lo, med = min(xs), statistics.median(xs)
            print(f"{case:8s} {v:14s} {lo:7.2f} ({lo / b_min:.2f}) / {med:7.2f} ({med / b_med:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
