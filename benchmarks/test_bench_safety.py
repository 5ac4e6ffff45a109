"""Cost of the safety layer per control tick, against baselines measured in the same run.

Groups:
- ``safety-tick``: SafetySupervisor.check + finish (every check of the layer) against a bare
  velocity clip (the least a controller does) and against a naive composition of the shared
  validation helpers (forcectl._checks) plus numpy clips, which checks less; also with
  read-only inputs as the simulator passes them (JointState.q, WrenchSample.wrench) and
  without distances (the controller with a twin).
- ``controller-tick``: SituationalAwareController.step with the safety layer against the same
  kinematics + gain schedule + solver without it.
"""

import numpy as np
import pytest

from forcectl._checks import as_finite_vector
from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.classifier import StructureClassifier
from forcectl.config import StructureTable
from forcectl.controller import SituationalAwareController
from forcectl.gains import GainSchedule
from forcectl.hal import WrenchSample
from forcectl.safety import SafetyParams, SafetySupervisor

DT = 0.002
MODEL = RobotModel.rems()
Q = np.asarray(MODEL.q_neutral, dtype=float) + np.array([0.01, -0.01, 0.0, 0.05, -0.05])
F_H = np.array([2.0, 1.0, -1.5, 0.0, 0.0, 0.0])
F_T = np.array([0.0, 0.0, 0.5])
D = np.array([3e-3, 4e-3, 5e-3, -1e-4, 1e-3])
J = MODEL.jacobian(Q)
DQ = np.linalg.lstsq(J, 0.7 * 0.005 * F_H, rcond=None)[0]


_N = 200000  # enough samples for every round of the benchmarks (the sequence number must not wrap)
_W = [WrenchSample("wrist", i * 0.005, i, F_H, "tip") for i in range(_N)]
_D = [WrenchSample("drill", i * 0.005, i, np.r_[F_T, 0, 0, 0], "tip") for i in range(_N)]


class Ticker:
    """Tick times at 500 Hz and the newest 200 Hz samples (made in advance: not timed)."""

    def __init__(self):
        self.k = 0

    def next(self):
        self.k += 1
        i = (self.k * 2 // 5) % _N
        return self.k * DT, {"wrist": _W[i], "drill": _D[i]}


def make_supervisor():
    sup = SafetySupervisor.for_model(
        MODEL,
        SafetyParams(),
        DT,
        sensors=("wrist", "drill"),
        calibrated_ranges={"wrist": (40, 40, 120, 2, 2, 2), "drill": (10, 10, 10, 0.5, 0.5, 0.5)},
        n_structures=5,
    )
    sup.mark_tared("wrist")
    sup.mark_tared("drill")
    sup.engage(0.0, Q)
    return sup


@pytest.mark.benchmark(group="safety-tick")
def test_baseline_velocity_clip(benchmark):
    v = np.asarray(MODEL.velocity_limits)
    out = benchmark(lambda: np.clip(DQ, -v, v))
    assert np.all(np.abs(out) <= v)


@pytest.mark.benchmark(group="safety-tick")
def test_baseline_naive_checks(benchmark):
    v = np.asarray(MODEL.velocity_limits)
    a_dt = v / 0.1 * DT
    prev = DQ.copy()

    def tick():
        as_finite_vector("q", Q, 5)
        as_finite_vector("F_H", F_H, 6)
        as_finite_vector("F_T", F_T, 3)
        as_finite_vector("distances", D, 5)
        x = np.clip(DQ, prev - a_dt, prev + a_dt)
        x = np.clip(x, -v, v)
        s = np.linalg.norm(J[:3] @ x)
        return x if s <= 0.05 else x * (0.05 / s)

    out = benchmark(tick)
    assert np.all(np.abs(out) <= v)


@pytest.mark.benchmark(group="safety-tick")
def test_supervisor_check_and_finish(benchmark):
    sup = make_supervisor()
    ticker = Ticker()
    for _ in range(200):  # ramp up to the admittance command
        t, s = ticker.next()
        sup.check(t, Q, F_H, F_T, D, samples=s)
        sup.finish(DQ, J, sigma=0.7)

    def tick():
        t, s = ticker.next()
        sup.check(t, Q, F_H, F_T, D, samples=s)
        return sup.finish(DQ, J, sigma=0.7)

    out = benchmark(tick)
    assert not out.stopped and out.fault is None
    np.testing.assert_allclose(out.dq, DQ, atol=1e-15)  # inside every limit: passes unchanged


@pytest.mark.benchmark(group="safety-tick")
def test_supervisor_check_and_finish_as_in_a_session(benchmark):
    sup = make_supervisor()
    ticker = Ticker()
    q, fh, ft = (np.array(x) for x in (Q, F_H, F_T))
    for x in (q, fh, ft):
        x.setflags(write=False)
    for _ in range(200):
        t, s = ticker.next()
        sup.check(t, q, fh, ft, samples=s)
        sup.finish(DQ, J, sigma=0.7)

    def tick():
        t, s = ticker.next()
        sup.check(t, q, fh, ft, samples=s)
        return sup.finish(DQ, J, sigma=0.7)

    out = benchmark(tick)
    assert not out.stopped and out.fault is None
    np.testing.assert_allclose(out.dq, DQ, atol=1e-15)


@pytest.mark.benchmark(group="controller-tick")
def test_tick_without_safety_layer(benchmark):
    solver = AdmittanceSolver(MODEL)
    schedule = GainSchedule()
    classifier = StructureClassifier(StructureTable.default(), 0.3)
    ticker = Ticker()

    def tick():
        t, _ = ticker.next()
        _p, _R, Jq = MODEL.tip_and_jacobian(Q)
        cls = classifier.classify(D, 0.5)
        sigma = schedule.update(0.5, cls.U, t)
        return solver.solve(Q, F_H, sigma, DT, J=Jq)

    out = benchmark(tick)
    assert np.all(np.isfinite(out))


@pytest.mark.benchmark(group="controller-tick")
def test_tick_with_safety_layer(benchmark):
    ctl = SituationalAwareController(MODEL, safety=make_supervisor(), dt=DT)
    ctl.engage(0.0, Q)
    ticker = Ticker()
    for _ in range(200):
        t, s = ticker.next()
        ctl.step(t, Q, F_H, F_T, D, samples=s)

    def tick():
        t, s = ticker.next()
        return ctl.step(t, Q, F_H, F_T, D, samples=s)

    out = benchmark(tick)
    assert not out.stopped and out.fault is None
