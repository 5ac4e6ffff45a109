"""The recorder's CPU per tick, this tree against another revision of forcectl, alternated in one run.

Run: ``python benchmarks/recording_before_after.py [--before REV] [--rounds 3] [--seconds 10] [--setups ...]``

``REV`` is a git revision of this repository (default ``5e5d02e``, the end of the
fourth session) extracted with ``git archive`` into a temporary folder, or the path
of another checkout. Each round starts one subprocess per tree (``PYTHONPATH`` set
to it) that writes ``--seconds`` of a simulated session at 500 Hz through
``SessionRecorder.write_flat`` (the session runner's path; the rows are built
before the timing) in three set-ups: the chunked ``binary`` writer (the earlier
default, the baseline of issue 13), the Foxglove per-tick format, and the Foxglove
format with the scene (the tool following the REMS's joints, the phantom's
structures and the drilled bone carved along a sweep through it). It reports per
tick: the calling thread's CPU time (``time.thread_time``) and the whole
process's CPU time over the same span, the writer's thread included
(``time.process_time``; with the scene also the bone's re-meshing thread), both
up to the last chunk on the OS. Rounds alternate the two trees so that both see
the same load; the table gives the median over the rounds [us per tick].
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

_CHILD = r"""
import json, os, sys, tempfile, time
import numpy as np
from forcectl.io.recording import SessionRecorder, flatten_tick

SECONDS = float(sys.argv[1])
TICKS = int(500 * SECONDS)
sys.path.insert(0, sys.argv[2])  # this tree's benchmarks: the same first tick as test_bench_recording.py
from test_bench_recording import _first_tick as first_tick

def rows_like(first, rng, sweep=None):
    proto = list(flatten_tick(first).values())
    cols = list(flatten_tick(first))
    floats = [i for i, v in enumerate(proto) if type(v) is float]
    ti = cols.index("t")
    tip = [cols.index(f"tip_patient_{i}") for i in range(3)]
    q = [cols.index(f"q_{i}") for i in range(5)]
    noise = rng.standard_normal((TICKS, len(floats))).tolist()
    out = []
    for k in range(TICKS):
        row = proto.copy()
        for j, i in enumerate(floats):
            row[i] = noise[k][j]
        for i in q:
            row[i] = 0.05 * row[i]  # joint positions near the neutral pose
        t = 0.002 * (k + 1)
        row[ti] = t
        if sweep is not None:  # a 6 mm/s sweep through the bone, in contact
            c, top = sweep
            s = t * 6e-3
            row[tip[0]], row[tip[1]], row[tip[2]] = c[0] + 2e-3 * np.sin(s * 300), c[1], top - 1e-3 - s
            row[cols.index("force_norm")] = 1.0
        out.append(row)
    return out

def measure(name, make):
    rng = np.random.default_rng(0)
    path = os.path.join(tempfile.mkdtemp(), name + ".mcap")
    rec, first, sweep = make(path, rng)
    rows = rows_like(first, rng, sweep)
    rec.write_tick(first)
    write = rec.write_flat
    warm = 250  # half a second untimed: kernels (the robot model's) loaded, the bone's thread started
    for row in rows[:warm]:
        write(row)
    rec.flush()
    c0, p0 = time.thread_time(), time.process_time()
    for row in rows[warm:]:
        write(row)
    rec.flush()  # the last chunk on the OS, as the ticks before it
    c1, p1 = time.thread_time(), time.process_time()
    rec.close()
    n = len(rows) - warm
    return {"thread": 1e6 * (c1 - c0) / n, "process": 1e6 * (p1 - p0) / n, "bytes": os.path.getsize(path)}

def binary(path, rng):
    return SessionRecorder(path, {"bench": True}, tick_format="binary"), first_tick(rng), None

def foxglove(path, rng):
    return SessionRecorder(path, {"bench": True}), first_tick(rng), None

def scene(path, rng):
    from forcectl.admittance.kinematics import RobotModel
    from forcectl.twin.phantom import temporal_bone_phantom
    from forcectl.view.drilled import scene_options
    anatomy = temporal_bone_phantom(seed=0)
    lo, hi = anatomy.bounds()
    c = (lo + hi) / 2
    rec = SessionRecorder(path, {"bench": True}, **scene_options(anatomy, 1e-3, robot=RobotModel.rems()))
    first = first_tick(rng)
    first["tip_patient"] = c.copy()
    return rec, first, (c, float(hi[2]))

import forcectl
print("forcectl from", forcectl.__file__, file=sys.stderr)
res = {}
SETUPS = {"binary": binary, "foxglove": foxglove, "scene": scene}
for key in sys.argv[3].split(","):
    res["foxglove + scene" if key == "scene" else key] = measure(key, SETUPS[key])
print(json.dumps(res))
"""


def _tree(spec: str, repo: Path, tmp: Path) -> Path:
    """A folder holding the ``forcectl`` package of ``spec`` (a checkout's path, or a git revision of ``repo``)."""
    if Path(spec).is_dir():
        return Path(spec)
    out = tmp / "before"
    out.mkdir()
    archive = subprocess.run(["git", "-C", str(repo), "archive", spec, "forcectl"], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive.stdout, check=True)
    return out


def _child(tree: Path, seconds: float, setups: str) -> dict[str, dict[str, float]]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run(  # run in the tree: a "-c" child has its working folder first on the path
        [sys.executable, "-c", _CHILD, str(seconds), str(Path(__file__).resolve().parent), setups],
        env=env,
        cwd=tree,
        check=True,
        capture_output=True,
        text=True,
    )
    print(out.stderr.strip(), file=sys.stderr)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="5e5d02e", help="git revision or checkout path of the 'before' tree")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=10.0, help="recorded seconds per set-up [s]")
    ap.add_argument(
        "--setups",
        default="binary,foxglove,scene",
        help="comma-separated set-ups: binary, foxglove, scene (the scene's needs the kernels compiled in both trees)",
    )
    args = ap.parse_args()
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"before": _tree(args.before, here, Path(tmp)), "after": here}
        runs: dict[str, list[dict[str, dict[str, float]]]] = {k: [] for k in trees}
        for r in range(args.rounds):
            for label in ("before", "after") if r % 2 == 0 else ("after", "before"):
                runs[label].append(_child(trees[label], args.seconds, args.setups))
                print(f"round {r + 1} {label}: {runs[label][-1]}", file=sys.stderr)
    print(f"load average: {os.getloadavg()[0]:.2f}, {args.rounds} rounds, {args.seconds:g} s at 500 Hz each")
    print("| set-up | before: calling thread / all threads [us/tick] | after | after / before (all threads) |")
    print("|---|---|---|---|")
    for name in runs["after"][0]:
        med = {
            k: {m: statistics.median(run[name][m] for run in runs[k]) for m in ("thread", "process", "bytes")}
            for k in runs
        }
        b, a = med["before"], med["after"]
        print(
            f"| {name} | {b['thread']:.2f} / {b['process']:.2f} | {a['thread']:.2f} / {a['process']:.2f} "
            f"| {a['process'] / b['process']:.2f} (file {a['bytes'] / b['bytes']:.2f}x) |"
        )


if __name__ == "__main__":
    main()
