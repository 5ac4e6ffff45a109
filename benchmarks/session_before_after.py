"""A simulated novice session in-process, this tree against another checkout, alternated in one run.

Run: ``python benchmarks/session_before_after.py /path/to/other/checkout [--rounds 3] [--duration 60]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it). The
subprocess builds the phantom and its plan, runs a 0.5 s session first (the
kernels load from the cache outside the timed session), then the timed
session: the novice with the assistance, seed 0, recorded to an MCAP file, as
``benchmarks/test_bench_loop.py::test_session_before_and_after`` runs it. It
reports the session's wall time (``SessionResult.wall_time_s``: the loop from
the engage to the end), the process CPU time of the whole call, the
per-part seconds of ``SessionResult.timings_s`` and the controller's
``total``, and the digest of the recording (every column but the timing ones,
``tests/sim/test_sim_pinned.py``'s digest), which must agree between the two
trees: the speed work keeps sessions bit for bit.

Rounds alternate the two trees so that both see the same load; the summary
gives the best and the median wall time per tree, the real-time factors, the
median CPU time and the ratios this/other of the medians (CPU time moves less
with the machine's load than wall time). The other checkout is e.g.
``git archive <commit> | tar -x -C DIR``.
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
import json, sys, tempfile, time
from pathlib import Path
from forcectl.sim import DrillingPlan, run_session
from forcectl.twin.phantom import temporal_bone_phantom

sys.path.insert(0, str(Path(sys.argv[2]) / "tests" / "sim"))
from test_sim_pinned import recording_digest

duration = float(sys.argv[1])
ph = temporal_bone_phantom()
plan = DrillingPlan.from_anatomy(ph)
with tempfile.TemporaryDirectory() as tmp:
    run_session(ph, "novice", True, seed=0, duration=0.5, recording=Path(tmp) / "w.mcap", plan=plan, progress=False)
    c0 = time.process_time()
    res = run_session(ph, "novice", True, seed=0, duration=duration, recording=Path(tmp) / "s.mcap", plan=plan,
                      progress=False)
    cpu = time.process_time() - c0
    digest = recording_digest(Path(tmp) / "s.mcap")
n = res.n_ticks
parts = {k: v / n * 1e6 for k, v in res.timings_s.items()}
parts["controller"] = res.controller_timings_s.get("total", float("nan")) / n * 1e6
print(json.dumps({"wall_s": res.wall_time_s, "cpu_s": cpu, "ticks": n, "parts_us": parts, "digest": digest}))
"""


def _run(tree: Path, duration: float) -> dict[str, object]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(duration), str(tree)],
        env=env,
        cwd=tree,
        check=True,
        capture_output=True,
        text=True,
    )
    result: dict[str, object] = json.loads(out.stdout.strip().splitlines()[-1])
    return result


def main() -> int:
    """Alternate the two trees for ``--rounds`` rounds and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("other", type=Path, help="the other checkout (the 'before' tree)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds of the timed session")
    args = ap.parse_args()
    trees = {"before": args.other.resolve(), "after": Path(__file__).resolve().parents[1]}
    runs: dict[str, list[dict[str, object]]] = {k: [] for k in trees}
    loads = [os.getloadavg()[0]]
    for r in range(args.rounds):
        for name, tree in trees.items():
            res = _run(tree, args.duration)
            runs[name].append(res)
            print(f"round {r + 1} {name}: wall {res['wall_s']:.2f} s, cpu {res['cpu_s']:.2f} s", flush=True)
        loads.append(os.getloadavg()[0])
    digests = {name: {str(x["digest"]) for x in rs} for name, rs in runs.items()}
    med, cpu = {}, {}
    for name, rs in runs.items():
        walls = [float(str(x["wall_s"])) for x in rs]
        med[name] = statistics.median(walls)
        cpu[name] = statistics.median(float(str(x["cpu_s"])) for x in rs)
        parts = {k: statistics.median(float(x["parts_us"][k]) for x in rs) for k in rs[0]["parts_us"]}  # type: ignore[index]
        print(
            f"{name}: {args.duration:.0f} s session, wall best {min(walls):.2f} s median {med[name]:.2f} s "
            f"= {args.duration / med[name]:.1f}x real time, CPU median {cpu[name]:.2f} s; per tick [us] "
            + ", ".join(f"{k} {v:.1f}" for k, v in parts.items())
        )
    same = digests["before"] == digests["after"] and len(digests["after"]) == 1
    print(
        f"after/before (medians) wall {med['after'] / med['before']:.3f}, CPU {cpu['after'] / cpu['before']:.3f}; "
        f"recordings identical: {same}; "
        f"load (1 min) {', '.join(f'{x:.1f}' for x in loads)}"
    )
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
