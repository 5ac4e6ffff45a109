"""The digital twin's per-tick cost, this tree against another checkout of forcectl, alternated in one run.

Run: ``python benchmarks/twin_before_after.py /path/to/other/checkout [--rounds 5]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it, kernels
loaded from its cache before timing) that times, on the phantom of seed 0:
``DigitalTwin.update`` in free space and in contact with the drill off (median
of 2000 calls), ``update`` along 5 s of drilling at 500 Hz with the 10 Hz
refresh (mean per update over 2500 updates, a fresh twin), and the controller
tick with the twin in bone contact (median of 3000 ticks, as
``benchmarks/test_bench_session.py::test_controller_tick_with_twin``). Rounds
alternate the two trees so that both see the same load; the table gives the
median over the rounds [us].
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
import json, time
import numpy as np
from forcectl.admittance.kinematics import RobotModel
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

ph = temporal_bone_phantom(seed=0)
res = {}
twin = DigitalTwin(ph)
t = [0.0]
def upd(p):
    def f():
        t[0] += 0.002
        return twin.update(p, 0.5, t[0], drill_on=False)
    return f
for _ in range(300):
    upd([0.0, 0.0, 1.5e-3])()
    upd([0.0, 0.0, 0.5e-3])()
res["update, free space"] = median_us(upd([0.0, 0.0, 1.5e-3]), 2000)
res["update, in contact, drill off"] = median_us(upd([0.0, 0.0, 0.5e-3]), 2000)
rng = np.random.default_rng(0)
c = np.array([-4e-3, -3e-3, 0.6e-3]); v = np.array([0.004, 0.002, -0.0015]); path = []
for _ in range(2500):
    path.append(c.copy()); c = c + v * 0.002 + rng.normal(0.0, 2e-6, 3)
path = np.array(path)
warm = DigitalTwin(ph, refresh_rate_hz=10.0)
for k in range(200):
    warm.update(path[k], 0.5, k * 0.002)
dt = DigitalTwin(ph, refresh_rate_hz=10.0)
t0 = time.perf_counter_ns()
for k in range(len(path)):
    dt.update(path[k], 0.5, k * 0.002)
res["update while drilling, 10 Hz refresh (mean)"] = (time.perf_counter_ns() - t0) / 1e3 / len(path)
model = RobotModel.rems()
q = np.array(model.q_neutral, dtype=np.float64)
tip, _ = model.tool_pose(q)
T = np.eye(4)
T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)
ctl = SituationalAwareController(model, twin=DigitalTwin(ph, registration=T), assist=True)
ctl.engage(0.0, q)
F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]); F_T = np.array([0.0, 0.0, 0.9]); tt = [0.0]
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
    keys = list(runs["this"][0])
    print("| per call [us] | other | this | this / other |")
    print("|---|---|---|---|")
    for k in keys:
        a = statistics.median(r[k] for r in runs["other"])
        b = statistics.median(r[k] for r in runs["this"])
        print(f"| {k} | {a:.2f} | {b:.2f} | {b / a:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
