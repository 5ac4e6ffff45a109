"""The controller tick with active virtual fixtures, this tree against another checkout, alternated in one run.

Run: ``python benchmarks/fixtures_before_after.py /path/to/other/checkout [--rounds 5] [--ticks 3000]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it). The
subprocess builds the tick of
``benchmarks/test_bench_fixtures.py::test_bench_tick_with_fixtures`` (REMS,
the phantom of seed 0 registered so that the neutral tip is 0.8 mm from the
tegmen, the hand pushing towards it, |F_T| = 0.9 N: the tegmen's distance row
and its feed row are both in the QP), settles it for 300 ticks (every kernel
loaded), then times ``SituationalAwareController.step`` with the fixtures on
and off (``fixtures=False``), each the median of ``--ticks`` ticks
(``perf_counter_ns``), and checks that the fixtures acted on every timed tick.

Rounds alternate the two trees so that both see the same load; the summary
gives the median over the rounds [us] per tree and the ratios this/other. The
other checkout is e.g. ``git archive <commit> | tar -x -C DIR``.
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
import json, statistics, sys, time
import numpy as np
from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.sim.plan import DrillingPlan
from forcectl.twin import DigitalTwin
from forcectl.twin.phantom import temporal_bone_phantom

DT = 0.002
n_ticks = int(sys.argv[1])
rems = RobotModel.rems()
ph = temporal_bone_phantom(seed=0)
plan = DrillingPlan.from_anatomy(ph, burr_radius=1e-3)
probe = DigitalTwin(ph, burr_radius=1e-3)
i = ph.structures.names.index("tegmen")
region = next(r for r in plan.regions if r.structure == "tegmen")
d = np.array([probe.fields.distances(w)[i] - 1e-3 for w in region.waypoints])
target = region.waypoints[int(np.argmin(np.abs(d - 0.8e-3)))]
T = np.eye(4)
T[:3, 3] = target - rems.tool_pose(np.array(rems.q_neutral))[0]
n = DigitalTwin(ph, registration=T, burr_radius=1e-3).surface_normal(i, target)[1]
out = {}
for on in (True, False):
    ctl = SituationalAwareController(rems, twin=DigitalTwin(ph, registration=T, burr_radius=1e-3), dt=DT, fixtures=on)
    q = np.array(rems.q_neutral, dtype=np.float64)
    ctl.engage(0.0, q)
    F_H = np.concatenate([-2.0 * n, np.zeros(3)])
    F_T = 0.9 * np.array([0.6, 0.0, 0.8])
    t = 0.0
    for _ in range(300):
        t += DT
        ctl.step(t, q, F_H, F_T)
    ns, acted = [], 0
    pc = time.perf_counter_ns
    for _ in range(n_ticks):
        t += DT
        t0 = pc()
        res = ctl.step(t, q, F_H, F_T)
        ns.append(pc() - t0)
        assert res.fault is None and res.operating == "tegmen"
        acted += on and ctl.fixtures.active == ("tegmen",) and ctl.fixtures.feed == "tegmen"
    assert acted == (n_ticks if on else 0), acted
    out["on" if on else "off"] = statistics.median(ns) / 1e3
print(json.dumps(out))
"""


def _run(tree: Path, ticks: int) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(ticks)], env=env, capture_output=True, text=True, check=True, cwd=tree
    )
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (e.g. the tree before the change)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--ticks", type=int, default=3000)
    args = ap.parse_args(argv)
    this = Path(__file__).resolve().parent.parent
    trees = {"this": this, "other": args.other.resolve()}
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in trees}
    for r in range(args.rounds):
        for name, tree in trees.items():
            runs[name].append(_run(tree, args.ticks))
            print(f"round {r + 1} {name}: {runs[name][-1]}", flush=True)
    print(f"median of {args.rounds} rounds, step [us] ({args.ticks} ticks each):")
    med = {name: {k: statistics.median(x[k] for x in rs) for k in ("on", "off")} for name, rs in runs.items()}
    for k in ("on", "off"):
        print(
            f"  fixtures {k:3s}: this {med['this'][k]:7.1f}  other {med['other'][k]:7.1f}  "
            f"this/other {med['this'][k] / med['other'][k]:.3f}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
