"""The admittance solve and the controller tick with the twin, this tree against another checkout, alternated.

Run: ``python benchmarks/solver_before_after.py /path/to/other/checkout [--rounds 5]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it, kernels
loaded before timing) that times ``AdmittanceSolver.solve`` on the REMS with a
read-only safety window and the Jacobian given (median of 20000 calls over 64
seeded ticks, as ``benchmarks/test_bench_control.py``), and
``SituationalAwareController.step`` with the twin in bone contact (median of
3000 ticks, as ``benchmarks/twin_before_after.py``). Rounds alternate the two
trees so that both see the same load; the table gives the median over the
rounds [us]. The other checkout is e.g. ``git archive <commit> | tar -x -C DIR``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import itertools, json, time
import numpy as np
from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.twin import DigitalTwin

def median_us(f, n):
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        f()
        out.append(time.perf_counter_ns() - t0)
    return float(np.median(out)) / 1e3

m = RobotModel.rems()
s = AdmittanceSolver(m)
rng = np.random.default_rng(1)
lo_, hi_ = np.array(m.q_lower), np.array(m.q_upper)
ticks = []
while len(ticks) < 64:
    q = rng.uniform(lo_ + 0.1 * (hi_ - lo_), hi_ - 0.1 * (hi_ - lo_))
    F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
    c = rng.normal(size=5) * 0.005
    lo, hi = c - 0.01, c + 0.01
    lo.setflags(write=False)
    hi.setflags(write=False)
    try:
        s.solve(q, F, 1.7, 0.002, dq_lower=lo, dq_upper=hi)
    except Exception:
        continue
    ticks.append((q, F, lo, hi, m.jacobian(q)))
cycle = itertools.cycle(ticks)
def solve():
    q, F, lo, hi, J = next(cycle)
    return s.solve(q, F, 1.7, 0.002, dq_lower=lo, dq_upper=hi, J=J)
for _ in range(2000):
    solve()
res = {"solve, REMS, window and J given": median_us(solve, 20000)}
q = np.array(m.q_neutral, dtype=np.float64)
tip, _ = m.tool_pose(q)
T = np.eye(4)
T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)
ctl = SituationalAwareController(m, twin=DigitalTwin(temporal_bone_phantom(seed=0), registration=T))
ctl.engage(0.0, q)
F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
F_T = np.array([0.0, 0.0, 0.9])
tt = [0.0]
def tick():
    tt[0] += 2e-3
    return ctl.step(tt[0], q, F_H, F_T)
for _ in range(300):
    tick()
res["controller tick with the twin"] = median_us(tick, 3000)
print(json.dumps(res))
"""


def _measure(root: Path) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, cwd=root, capture_output=True, text=True, check=True)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def main(argv: list[str] | None = None) -> int:
    """Measure both trees alternately and print a Markdown table (medians over the rounds [us])."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (its folder holds the forcectl package)")
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args(argv)
    here = Path(__file__).resolve().parents[1]
    trees = {"other": args.other.resolve(), "this": here}
    for root in trees.values():  # compile or load every kernel once, untimed
        _measure(root)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    for _ in range(args.rounds):
        for name, root in trees.items():
            runs[name].append(_measure(root))
    print("| per call [us] | other | this | this / other |")
    print("|---|---|---|---|")
    for k in runs["this"][0]:
        a = statistics.median(r[k] for r in runs["other"])
        b = statistics.median(r[k] for r in runs["this"])
        print(f"| {k} | {a:.2f} | {b:.2f} | {b / a:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
