"""The loop engineer's parts alone, this tree against another checkout, alternated in one run.

Run: ``python benchmarks/loop_parts_before_after.py /path/to/other/checkout [--rounds 3]``

Each round starts, per tree (``PYTHONPATH`` set to it), one subprocess that
measures:

* the start-up: ``import forcectl.sim`` (with the phantom module), then the
  first 0.5 s novice session in that process (``run_session``, no recording:
  the filters' design and the kernels' loads from the disk cache are in it);
  the names of ``filterpy`` and ``scipy.stats`` if they were imported;
* the estimator's update on a session's own calls: a 10 s novice session is run
  with ``ForceEstimator.update`` wrapped to keep a deep copy of the estimator at
  its 500th call and the arguments of the 4000 calls after it; those calls are
  then replayed on fresh deep copies, 15 times, timed with ``time.thread_time``
  (CPU time of the process's thread: less moved by the other processes on the
  machine than wall time); the minimum and the median per call [us]. The
  replayed calls have the session's mix of new and repeated samples.

The summary gives the median over the rounds per tree and the ratios this/other.
The other checkout is e.g. ``git archive <commit> | tar -x -C DIR``.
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
import copy, json, sys, time
t0 = time.perf_counter()
import forcectl.sim
from forcectl.sim import DrillingPlan, run_session
from forcectl.twin.phantom import temporal_bone_phantom
import forcectl.hal.estimation as E
import_s = time.perf_counter() - t0
ph = temporal_bone_phantom()
plan = DrillingPlan.from_anatomy(ph)
t0 = time.perf_counter()
run_session(ph, "novice", True, seed=0, duration=0.5, recording=None, plan=plan, progress=False)
first_s = time.perf_counter() - t0
loaded = [m for m in ("filterpy", "scipy.stats") if m in sys.modules]

calls, start = [], {}
update = E.ForceEstimator.update


def keep(self, t, q, w, d, **kw):
    if len(calls) == 500 and "est" not in start:
        start["est"] = copy.deepcopy(self)
    if len(calls) < 500 or ("est" in start and len(calls) < 4500):
        calls.append((t, q, w, d))
    return update(self, t, q, w, d, **kw)


E.ForceEstimator.update = keep
run_session(ph, "novice", True, seed=0, duration=10.0, recording=None, plan=plan, progress=False)
E.ForceEstimator.update = update
replay = calls[500:]
per_call = []
for _ in range(15):
    est = copy.deepcopy(start["est"])
    u = est.update
    c0 = time.thread_time()
    for t, q, w, d in replay:
        u(t, q, w, d)
    per_call.append((time.thread_time() - c0) / len(replay) * 1e6)
print(json.dumps({"import_s": import_s, "first_session_s": first_s, "loaded": loaded,
                  "update_min_us": min(per_call), "update_median_us": sorted(per_call)[len(per_call) // 2]}))
"""

_KEYS = ("import_s", "first_session_s", "update_min_us", "update_median_us")


def _run(tree: Path) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, cwd=tree, check=True, capture_output=True, text=True)
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    """Alternate the two trees for ``--rounds`` rounds and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (the 'before' tree)")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    trees = {"before": args.other.resolve(), "after": Path(__file__).resolve().parents[1]}
    runs: dict[str, list[dict[str, object]]] = {k: [] for k in trees}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        for name, tree in trees.items():
            res = _run(tree)
            runs[name].append(res)
            print(f"round {r + 1} {name}: " + ", ".join(f"{k} {float(str(res[k])):.3f}" for k in _KEYS), flush=True)
        loads.append(os.getloadavg()[0])
    med = {name: {k: statistics.median(float(str(x[k])) for x in rs) for k in _KEYS} for name, rs in runs.items()}
    print(f"{'medians':>8}" + "".join(f"{k:>18}" for k in _KEYS) + "  imported")
    for name, rs in runs.items():
        print(f"{name:>8}" + "".join(f"{med[name][k]:18.3f}" for k in _KEYS) + f"  {rs[-1]['loaded']}")
    print(f"{'ratio':>8}" + "".join(f"{med['after'][k] / med['before'][k]:18.3f}" for k in _KEYS))
    print(f"load (1 min) {', '.join(f'{x:.1f}' for x in loads)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
