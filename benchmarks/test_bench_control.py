"""Kinematics, admittance solve and controller tick: compiled kernels against Pinocchio / DAQP baselines.

python -m pytest benchmarks/test_bench_control.py --benchmark-enable -q -s

Each group holds the compiled variant and its baseline measured in the same
process (the machine is shared, so compare within a group, medians):

* ``pose``: ``RobotModel.tool_pose`` / ``frame_pose`` / ``tip_and_jacobian`` (compiled
  serial chain) against the same call through Pinocchio's Python bindings, as
  RobotModel did before (forwardKinematics + updateFramePlacement + copies,
  computeFrameJacobian).
* ``solve``: one REMS admittance solve with the safety window, Jacobian given,
  default ``boxqp`` backend (build and solve in one compiled call) against
  ``daqp`` (compiled build, DAQP solve).
* ``tick``: ``SituationalAwareController.step`` with the distances given (no twin),
  default backend against ``daqp``; the tick's own ``timings`` are printed.
* ``solve, the call's cost``: ``AdmittanceSolver.solve`` (validation, one kernel call,
  the result) against the bare kernel called with the solver's ``kernel_state``
  (what a compiled caller pays), same ticks, same dq.
* ``tick with the twin``: ``SituationalAwareController.step`` with the twin in bone
  contact (the tick of a simulated session; stages after the check in one compiled
  call, ``forcectl.tick_kernel``) against its parts called one after the other
  through their public methods (safety check, kinematics, twin, gains, fixtures,
  solve, safety finish) and against the same ``step`` stage by stage
  (``staged``: ``compiled = False``, what the controller runs without a twin or with
  another QP backend).
* ``a kernel's status``: a compiled function returning a ``TickStatus`` member
  against one returning its ``.value`` (what ``forcectl.tick_kernel`` returns):
  numba boxes an ``IntEnum`` member through a Python call.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import pytest

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.admittance._qp import admittance_kernel
from forcectl.controller import SituationalAwareController

DT = 0.002


@pytest.fixture(scope="module")
def rems() -> RobotModel:
    return RobotModel.rems()


def _qs(model: RobotModel, n: int = 64) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    return [rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)) for _ in range(n)]


def _pinocchio_calls(model: RobotModel):
    pm = model.pinocchio_model()
    pd = pm.createData()
    tool = pm.getFrameId(model.tool_frame)
    sensor = pm.getFrameId(model.sensor_frame or model.tool_frame)
    lwa = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

    def pose(q, fid):
        pin.forwardKinematics(pm, pd, q)
        M = pin.updateFramePlacement(pm, pd, fid)
        return np.array(M.translation), np.array(M.rotation)

    def tip_and_jacobian(q):
        J = pin.computeFrameJacobian(pm, pd, q, tool, lwa)
        M = pd.oMf[tool]
        return np.array(M.translation), np.array(M.rotation), J

    return {
        "tool_pose": lambda q: pose(q, tool),
        "frame_pose": lambda q: pose(q, sensor),
        "tip_and_jacobian": tip_and_jacobian,
    }


@pytest.mark.parametrize("call", ["tool_pose", "frame_pose", "tip_and_jacobian"])
@pytest.mark.parametrize("variant", ["compiled", "pinocchio"])
def test_bench_kinematics(benchmark, rems, call, variant):
    compiled = {
        "tool_pose": rems.tool_pose,
        "frame_pose": lambda q: rems.frame_pose(q, "wrist_sensor"),
        "tip_and_jacobian": rems.tip_and_jacobian,
    }[call]
    baseline = _pinocchio_calls(rems)[call]
    qs = _qs(rems)
    for q in qs:  # same values up to rounding
        for a, b in zip(compiled(q), baseline(q), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)
    fn = compiled if variant == "compiled" else baseline
    benchmark.group = f"pose {call}"
    cycle = itertools.cycle(qs)
    benchmark(lambda: fn(next(cycle)))


@pytest.mark.parametrize("backend", ["boxqp", "daqp"])
def test_bench_solve_with_window(benchmark, rems, backend):
    solver = AdmittanceSolver(rems, backend=backend)
    ref = AdmittanceSolver(rems, backend="daqp")
    rng = np.random.default_rng(1)
    ticks = []
    for q in _qs(rems):
        F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
        c = rng.normal(size=5) * 0.005
        lo, hi = c - 0.01, c + 0.01
        try:
            ref.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi)
        except Exception:  # an empty window: not a timing case
            continue
        ticks.append((q, F, lo, hi, rems.jacobian(q)))
    for q, F, lo, hi, J in ticks:
        np.testing.assert_allclose(
            solver.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J),
            ref.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J),
            atol=1e-9,
        )
    benchmark.group = "solve rems with safety window"
    cycle = itertools.cycle(ticks)

    def run():
        q, F, lo, hi, J = next(cycle)
        return solver.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J)

    benchmark(run)


@pytest.mark.parametrize("backend", ["boxqp", "daqp"])
def test_bench_tick_given_distances(benchmark, rems, backend):
    ctl = SituationalAwareController(rems, assist=True, backend=backend)
    q = np.array(rems.q_neutral, dtype=np.float64)
    ctl.engage(0.0, q)
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    d = np.array([2e-3, 2e-3, 2e-3, -0.2e-3, 1e-3])
    t = [0.0]
    parts: dict[str, float] = {}
    n = [0]

    def tick():
        t[0] += DT
        res = ctl.step(t[0], q, F_H, F_T, d)
        for k, v in res.timings.items():
            parts[k] = parts.get(k, 0.0) + v
        n[0] += 1
        return res

    for _ in range(200):  # load every compiled kernel first (else the calibration sees ms-long ticks)
        tick()
    parts.clear()
    n[0] = 0
    benchmark.group = "controller tick, distances given"
    res = benchmark(tick)
    assert res.fault is None and res.operating == "cortical_bone"
    mean = {k: v / n[0] * 1e6 for k, v in parts.items()}
    benchmark.extra_info["timings_us_mean"] = mean
    print(f"\n{backend}: tick parts, us mean: " + ", ".join(f"{k} {v:.1f}" for k, v in mean.items()))


@pytest.mark.parametrize("variant", ["solve", "bare-kernel"])
def test_bench_solve_call_cost(benchmark, rems, variant):
    solver = AdmittanceSolver(rems)
    rng = np.random.default_rng(2)
    ticks = []
    for q in _qs(rems):
        F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
        c = rng.normal(size=5) * 0.005
        lo, hi = c - 0.01, c + 0.01
        lo.setflags(write=False)  # as the safety layer hands its window out
        hi.setflags(write=False)
        try:
            solver.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi)
        except Exception:  # an empty window: not a timing case
            continue
        ticks.append((q, F, lo, hi, rems.jacobian(q)))
    state = solver.kernel_state

    def bare(q, F, lo, hi, J):
        x = np.empty(5)
        code, _ = admittance_kernel(q, J, F, 1.7, DT, lo, hi, state, x, True, None, None)
        assert code == 0
        return x

    solver.reset()
    a = [solver.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J) for q, F, lo, hi, J in ticks]
    solver.reset()
    b = [bare(*tk) for tk in ticks]
    np.testing.assert_array_equal(a, b)  # the same kernel on the same state: the same dq, bit for bit
    benchmark.group = "solve, the call's cost"
    cycle = itertools.cycle(ticks)

    def run_solve():
        q, F, lo, hi, J = next(cycle)
        return solver.solve(q, F, 1.7, DT, dq_lower=lo, dq_upper=hi, J=J)

    benchmark(run_solve if variant == "solve" else lambda: bare(*next(cycle)))


@pytest.mark.parametrize("variant", ["step", "parts", "staged"])
def test_bench_tick_with_twin(benchmark, rems, variant):
    from forcectl.twin.phantom import temporal_bone_phantom
    from forcectl.twin.twin import DigitalTwin

    q = np.array(rems.q_neutral, dtype=np.float64)
    tip, _ = rems.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)  # the burr 0.2 mm into the phantom's bone
    ctl = SituationalAwareController(rems, twin=DigitalTwin(temporal_bone_phantom(seed=0), registration=T))
    ctl.engage(0.0, q)
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    t = [0.0]
    sup, twin, schedule, solver, fixtures = ctl.safety, ctl.twin, ctl.schedule, ctl.solver, ctl.fixtures
    assert twin is not None

    def step():
        t[0] += DT
        return ctl.step(t[0], q, F_H, F_T)

    def parts():
        t[0] += DT
        chk = sup.check(t[0], q, F_H, F_T, None)
        p, _R, J = rems.tip_and_jacobian(q)
        ts = twin.update(p, chk.force_norm, t[0])
        sigma = schedule.update(chk.force_norm, ts.classification.U, t[0])
        rows = fixtures.rows(ts, J, chk.F_T) if fixtures is not None else None
        kw = {} if rows is None else {"A_ineq": rows[0], "b_ineq": rows[1]}
        dq = solver.solve(chk.q, chk.F_H, sigma, DT, dq_lower=chk.dq_lower, dq_upper=chk.dq_upper, J=J, **kw)
        return sup.finish(dq, J, sigma=sigma)

    if variant == "staged":
        ctl.compiled = False  # the check as its own call, then stage by stage, each through its method
    for _ in range(300):  # load every kernel; the twin settles in contact
        res = step()
    assert res.fault is None and res.operating == "cortical_bone" and not res.stopped
    benchmark.group = "controller tick with the twin"
    benchmark(parts if variant == "parts" else step)


@pytest.mark.parametrize("variant", ["enum-member", "int-value"])
def test_bench_kernel_status_return(benchmark, variant):
    import numba

    from forcectl.tick_kernel import TickStatus

    @numba.njit
    def member(x: float) -> tuple[TickStatus, float]:
        return TickStatus.DONE, x

    @numba.njit
    def value(x: float) -> tuple[int, float]:
        return TickStatus.DONE.value, x

    f = member if variant == "enum-member" else value
    status, _ = f(1.0)
    assert status == TickStatus.DONE and (type(status) is int) == (variant == "int-value")
    benchmark.group = "a kernel's status"
    benchmark(f, 1.0)
