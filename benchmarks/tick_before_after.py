"""The controller tick with the twin, stage by stage, this tree against another checkout, alternated in one run.

Run: ``python benchmarks/tick_before_after.py /path/to/other/checkout [--rounds 5]``

Each round starts one subprocess per tree (``PYTHONPATH`` set to it, kernels
loaded before timing). The subprocess builds the tick of
``benchmarks/test_bench_control.py::test_bench_tick_with_twin`` (REMS, the
phantom of seed 0, the burr 0.2 mm into its bone, 300 ticks to settle) and
times:

* the tick's stages called one after the other through their public methods
  (the ``parts`` variant): safety check, kinematics (``tip_and_jacobian``),
  ``DigitalTwin.update``, ``GainSchedule.update``, the fixtures' ``rows``,
  ``AdmittanceSolver.solve`` and the safety finish, each the median of its
  own ``perf_counter_ns`` delta over 5000 ticks, and the sum of the stages;
* ``SituationalAwareController.step``, median of 5000 ticks; in a tree with
  the fused tick (:mod:`forcectl.tick_kernel`) also the compiled call alone
  (``checked_tick``'s, the check included, where the tree has it, else
  ``fused_tick``'s: dispatch and body, median of 5000), the rest of ``step``
  (the difference) and the same tree's stage-by-stage path
  (``SituationalAwareController.compiled = False``, what a controller without
  a twin or with another QP backend runs), median of 5000 ticks;
* ``StructureClassifier.classify`` on given distances, median of 20000 calls;
* ``solve`` against the bare kernel on the same 64 seeded ticks with a
  read-only window and J given (as ``test_bench_solve_call_cost``), medians of
  20000 calls each, and their difference (the wrapper's cost).

Rounds alternate the two trees so that both see the same load; the table gives
the median over the rounds [us]. The other checkout is e.g.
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
import itertools, json, time
import numpy as np
from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.admittance._qp import admittance_kernel
from forcectl.classifier import StructureClassifier
from forcectl.controller import SituationalAwareController
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.twin import DigitalTwin

ns = time.perf_counter_ns
DT = 0.002

def median_us(f, n):
    out = []
    for _ in range(n):
        t0 = ns()
        f()
        out.append(ns() - t0)
    return float(np.median(out)) / 1e3

m = RobotModel.rems()
q = np.array(m.q_neutral, dtype=np.float64)
tip, _ = m.tool_pose(q)
T = np.eye(4)
T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)
ctl = SituationalAwareController(m, twin=DigitalTwin(temporal_bone_phantom(seed=0), registration=T))
ctl.engage(0.0, q)
F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
F_T = np.array([0.0, 0.0, 0.9])
sup, twin, schedule, solver, fixtures = ctl.safety, ctl.twin, ctl.schedule, ctl.solver, ctl.fixtures
tt = [0.0]

def step():
    tt[0] += DT
    return ctl.step(tt[0], q, F_H, F_T)

names = ("safety check", "kinematics", "twin update", "gains", "fixture rows", "solve", "safety finish")
deltas = [[] for _ in names]

def parts():
    tt[0] += DT
    t0 = ns()
    chk = sup.check(tt[0], q, F_H, F_T, None)
    t1 = ns()
    p, _R, J = m.tip_and_jacobian(q)
    t2 = ns()
    ts = twin.update(p, chk.force_norm, tt[0])
    t3 = ns()
    sigma = schedule.update(chk.force_norm, ts.classification.U, tt[0])
    t4 = ns()
    rows = fixtures.rows(ts, J, chk.F_T) if fixtures is not None else None
    t5 = ns()
    kw = {} if rows is None else {"A_ineq": rows[0], "b_ineq": rows[1]}
    dq = solver.solve(chk.q, chk.F_H, sigma, DT, dq_lower=chk.dq_lower, dq_upper=chk.dq_upper, J=J, **kw)
    t6 = ns()
    sup.finish(dq, J, sigma=sigma)
    t7 = ns()
    for k, d in enumerate((t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t7 - t6)):
        deltas[k].append(d)

for _ in range(300):
    res = step()
assert res.fault is None and res.operating == "cortical_bone" and not res.stopped
for _ in range(500):
    parts()
for d in deltas:
    d.clear()
for _ in range(5000):
    parts()
out = {f"parts: {k}": float(np.median(d)) / 1e3 for k, d in zip(names, deltas)}
out["parts: sum of the stages"] = sum(out.values())
for _ in range(500):
    step()
out["step"] = median_us(step, 5000)
if hasattr(ctl, "_proceed"):  # a tree with the fused tick (forcectl.tick_kernel)
    try:  # where the tree calls the kernel from
        import forcectl.compiled_tick as cm
    except ImportError:
        import forcectl.controller as cm

    name = "checked_tick" if hasattr(cm, "checked_tick") else "fused_tick"  # the whole tick's call
    ct = ctl._compiled_tick() if hasattr(ctl, "_compiled_tick") else None
    # a tree whose compiled tick calls the kernel through its KernelEntry (forcectl._jit) holds it
    owner, attr = (ct, "_checked") if hasattr(ct, "_checked") else (cm, name)
    kernel = getattr(owner, attr)
    calls = []

    def timed_kernel(*a):
        t0 = ns()
        r = kernel(*a)
        calls.append(ns() - t0)
        return r

    setattr(owner, attr, timed_kernel)
    median_us(step, 5000)
    setattr(owner, attr, kernel)
    out["step: the compiled call alone"] = float(np.median(calls)) / 1e3
    out["step: everything but the compiled call"] = out["step"] - out["step: the compiled call alone"]
    if hasattr(ctl, "compiled"):  # the same tree's stage-by-stage path
        ctl.compiled = False
    else:  # a tree whose controller is its compiled tick's mixin
        ctl._whole_tick = getattr(ctl, "_check_apart", None)
        ctl._fused = ctl._proceed
    for _ in range(500):
        step()
    out["step, stage by stage (no fused call)"] = median_us(step, 5000)

cl = StructureClassifier(ctl.table)
d = np.array([2e-3, 2e-3, 2e-3, -0.2e-3, 1e-3])
out["classifier.classify, distances given"] = median_us(lambda: cl.classify(d, 0.9), 20000)

s = AdmittanceSolver(m)
rng = np.random.default_rng(2)
lo_, hi_ = np.array(m.q_lower), np.array(m.q_upper)
ticks = []
for _ in range(64):
    qq = rng.uniform(lo_ + 0.1 * (hi_ - lo_), hi_ - 0.1 * (hi_ - lo_))
    F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
    c = rng.normal(size=5) * 0.005
    lo, hi = c - 0.01, c + 0.01
    lo.setflags(write=False)
    hi.setflags(write=False)
    try:
        s.solve(qq, F, 1.7, DT, dq_lower=lo, dq_upper=hi)
    except Exception:
        continue
    ticks.append((qq, F, lo, hi, m.jacobian(qq)))
state = s.kernel_state
cyc = itertools.cycle(ticks)

def solve():
    qq, F, lo, hi, J = next(cyc)
    return s.solve(qq, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J)

def bare():
    qq, F, lo, hi, J = next(cyc)
    x = np.empty(5)
    admittance_kernel(qq, J, F, 1.7, DT, lo, hi, state, x, True, None, None)
    return x

for _ in range(2000):
    solve()
    bare()
out["solve, window and J given"] = median_us(solve, 20000)
out["bare kernel, same ticks"] = median_us(bare, 20000)
out["solve - bare kernel"] = out["solve, window and J given"] - out["bare kernel, same ticks"]
print(json.dumps(out))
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
        b = statistics.median(r[k] for r in runs["this"])
        if k not in runs["other"][0]:  # measured in this tree only
            print(f"| {k} | - | {b:.2f} | - |")
            continue
        a = statistics.median(r[k] for r in runs["other"])
        ratio = f"{b / a:.3f}" if a > 0 else "-"
        print(f"| {k} | {a:.2f} | {b:.2f} | {ratio} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
