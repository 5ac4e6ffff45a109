"""The loop's own per-tick path in a recorded session, this tree against another checkout, alternated in one run.

Run: ``python benchmarks/loop_path_before_after.py /path/to/other/checkout [--rounds 3] [--duration 10]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it). The
subprocess runs a 0.5 s session first (the kernels load from the cache outside
the timed session), then the timed session: the novice with the assistance,
seed 0, recorded to an MCAP file, as ``benchmarks/session_before_after.py``
runs it, with a ``perf_counter`` wrapper around each of these methods (the same
wrappers in both trees, so their own cost is in both):
``ControlLoop.tick`` (the whole tick), ``SituationalAwareController.step`` (the
controller), the simulated backends' calls from the tick (``read_state``,
``command_velocity``, ``SimulatedSetup.values``: the session engineer's side),
``ForceEstimator.update`` (the estimator) and ``ControlLoop._record`` (the
recorder's row and writer). It reports per tick: the tick, the controller, the
backends, the estimator, the recorder and what the tick spends besides them
(the loop's bookkeeping: events, subscribers, the tick's result), and
``loop own`` = tick - controller - backends (the loop engineer's share: the
estimator, the recorder and the bookkeeping). Rounds alternate the two trees so
that both see the same load; the table gives the median over the rounds [us per
tick] and the ratios this/other.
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
import collections, json, sys, tempfile, time
from pathlib import Path
import forcectl.controller as C
import forcectl.hal.estimation as E
import forcectl.hal.sim_rems as SR
import forcectl.loop as L
import forcectl.sim.backends as B
from forcectl.sim import DrillingPlan, run_session
from forcectl.twin.phantom import temporal_bone_phantom

acc = collections.defaultdict(float)
pc = time.perf_counter


def wrap(cls, name, label):
    f = getattr(cls, name)

    def timed(*a, **k):
        t0 = pc()
        try:
            return f(*a, **k)
        finally:
            acc[label] += pc() - t0

    setattr(cls, name, timed)


for cls, name, label in [
    (L.ControlLoop, "tick", "tick"),
    (C.SituationalAwareController, "step", "controller"),
    (SR.SimulatedREMS, "read_state", "backends"),
    (SR.SimulatedREMS, "command_velocity", "backends"),
    (B.SimulatedSetup, "values", "backends"),
    (E.ForceEstimator, "update", "estimator"),
    (L.ControlLoop, "_record", "recorder"),
]:
    wrap(cls, name, label)
duration = float(sys.argv[1])
ph = temporal_bone_phantom()
plan = DrillingPlan.from_anatomy(ph)
with tempfile.TemporaryDirectory() as tmp:
    run_session(ph, "novice", True, seed=0, duration=0.5, recording=Path(tmp) / "w.mcap", plan=plan, progress=False)
    acc.clear()
    res = run_session(ph, "novice", True, seed=0, duration=duration, recording=Path(tmp) / "s.mcap", plan=plan,
                      progress=False)
n = res.n_ticks
us = {k: v / n * 1e6 for k, v in acc.items()}
us["bookkeeping"] = us["tick"] - us["controller"] - us["backends"] - us["estimator"] - us["recorder"]
us["loop own"] = us["tick"] - us["controller"] - us["backends"]
print(json.dumps({"us": us, "wall_s": res.wall_time_s}))
"""

_ORDER = ("tick", "controller", "backends", "estimator", "recorder", "bookkeeping", "loop own")


def _run(tree: Path, duration: float) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(duration)], env=env, cwd=tree, check=True, capture_output=True, text=True
    )
    result: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])["us"]
    return result


def main() -> int:
    """Alternate the two trees for ``--rounds`` rounds and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (the 'before' tree)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds of the timed session")
    args = ap.parse_args()
    trees = {"before": args.other.resolve(), "after": Path(__file__).resolve().parents[1]}
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in trees}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        for name, tree in trees.items():
            runs[name].append(_run(tree, args.duration))
            print(f"round {r + 1} {name}: loop own {runs[name][-1]['loop own']:.1f} us per tick", flush=True)
        loads.append(os.getloadavg()[0])
    med = {name: {k: statistics.median(x[k] for x in rs) for k in _ORDER} for name, rs in runs.items()}
    print("per tick [us], medians of", args.rounds, "rounds:", " ".join(f"{k:>12}" for k in _ORDER))
    for name in trees:
        print(f"{name:>6}{'':38}", " ".join(f"{med[name][k]:12.2f}" for k in _ORDER))
    print(f"{'after/before':>12}{'':32}", " ".join(f"{med['after'][k] / med['before'][k]:12.3f}" for k in _ORDER))
    print(f"load (1 min) {', '.join(f'{x:.1f}' for x in loads)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
