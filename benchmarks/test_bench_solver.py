"""Per-tick admittance solve on the REMS and the Panda: forcectl against the naive and pink baselines.

Every variant solves the same tick, from (q, F_H, sigma) to dq, Jacobian
included, cycling through the same 64 seeded ticks (random q inside the
limits, hand wrenches up to ~30 N so that some ticks hit a bound):

* ``forcectl-boxqp``  AdmittanceSolver, compiled exact box-QP solver fused with the build (the default)
* ``forcectl-daqp``   AdmittanceSolver, persistent DAQP workspace
* ``forcectl-osqp``   AdmittanceSolver, persistent OSQP workspace + exact refinement
* ``naive-qpsolvers-osqp``  Jacobian + numpy QP + ``qpsolvers.solve_qp(..., solver="osqp")``
  set up fresh each tick (tight tolerances, polishing on)
* ``pink-daqp`` / ``pink-osqp``  ``pink.solve_ik`` with a task whose Jacobian is the
  tip Jacobian and whose error is -sigma G F_H dt, plus pink's configuration
  (gain 1) and velocity limits. pink solves for the displacement dq*dt, so its
  QP is the same problem scaled by dt^2; its solvers get tight tolerances
  (OSQP eps 1e-12; DAQP primal_tol 1e-12, with the default 1e-6 pink's DAQP
  result exceeded the REMS stage speed limit by 0.85 %).

Before timing, each test checks on all 64 ticks that the variant gives the
same dq as forcectl's default within ``AGREE`` [m/s or rad/s] and records the
largest difference in the benchmark's ``extra_info``.
Run: ``python -m pytest benchmarks/test_bench_solver.py --benchmark-enable -q``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
import pink
import pinocchio as pin
import pytest
import qpsolvers
from pink.limits import ConfigurationLimit, VelocityLimit
from pink.tasks import Task

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.config import AdmittanceParams

DT = 0.002  # control period [s] (500 Hz)
SIGMA = 1.7  # free-motion gain of the schedule (dimensionless)
N_TICKS = 64  # distinct ticks cycled through
# agreement required with forcectl's default [m/s or rad/s]: exact solvers to 1e-6; OSQP without
# forcectl's active-set refinement stops at residual 1e-10, which on the redundant Panda (damping
# 1e-6 in the null space) leaves up to ~1e-4 in dq, as measured here before.
AGREE = {"naive-qpsolvers-osqp": 3e-4, "pink-osqp": 3e-4}
AGREE_DEFAULT = 1e-6

ROBOTS = ("rems", "panda")
VARIANTS = ("forcectl-boxqp", "forcectl-daqp", "forcectl-osqp", "naive-qpsolvers-osqp", "pink-daqp", "pink-osqp")


def load(robot: str) -> RobotModel:
    return RobotModel.rems() if robot == "rems" else RobotModel.from_example_robot_data(robot)


def ticks(model: RobotModel, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Seeded (q, F_H) pairs: q in the middle 80 % of each range, forces up to ~30 N, torques ~1 N*m."""
    rng = np.random.default_rng(seed)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    out = []
    for _ in range(N_TICKS):
        q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
        F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
        out.append((q, F))
    return out


class _AdmittanceTask(Task):
    """pink task whose QP term is |W (J dq dt - sigma G F_H dt)|^2 (J: tip Jacobian, world-aligned)."""

    def __init__(self, model: pin.Model, frame: str, weights: np.ndarray):
        super().__init__(cost=weights, gain=1.0, lm_damping=0.0)
        self._fid = model.getFrameId(frame)
        self.target_twist = np.zeros(6)  # sigma G F_H [m/s, rad/s]
        self.dt = DT

    def __repr__(self) -> str:
        return f"_AdmittanceTask(frame_id={self._fid})"

    def compute_error(self, configuration: pink.Configuration) -> np.ndarray:
        return -self.target_twist * self.dt  # pink drives J dq dt towards -gain * error

    def compute_jacobian(self, configuration: pink.Configuration) -> np.ndarray:
        return pin.getFrameJacobian(
            configuration.model, configuration.data, self._fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )


def make_variant(name: str, model: RobotModel) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A function (q, F_H) -> dq for one variant; set-up cost is paid here, not per tick."""
    params = AdmittanceParams()
    if name.startswith("forcectl-"):
        solver = AdmittanceSolver(model, params, backend=name.split("-", 1)[1])
        return lambda q, F: solver.solve(q, F, SIGMA, DT)
    G = params.gain_matrix_diagonal
    lam = params.damping
    if name == "naive-qpsolvers-osqp":
        vmax, qlo, qhi = np.array(model.velocity_limits), np.array(model.q_lower), np.array(model.q_upper)

        def naive(q: np.ndarray, F: np.ndarray) -> np.ndarray:
            J = model.jacobian(q)
            H = J.T @ J + lam * np.eye(model.nv)
            f = -J.T @ (SIGMA * G * F)
            lb = np.maximum(-vmax, np.minimum((qlo - q) / DT, 0.0))
            ub = np.minimum(vmax, np.maximum((qhi - q) / DT, 0.0))
            x = qpsolvers.solve_qp(
                H, f, lb=lb, ub=ub, solver="osqp", eps_abs=1e-10, eps_rel=1e-10, polishing=True, verbose=False
            )
            return np.asarray(x)

        return naive
    if name.startswith("pink-"):
        pmodel = model.pinocchio_model()
        pdata = pmodel.createData()
        task = _AdmittanceTask(pmodel, model.tool_frame, params.weight_diagonal)
        limits = [ConfigurationLimit(pmodel, config_limit_gain=1.0), VelocityLimit(pmodel)]
        configuration = pink.Configuration(pmodel, pdata, np.array(model.q_neutral))
        qp_solver = name.split("-", 1)[1]
        # pink's QP is scaled by dt^2 (displacements, not velocities): OSQP needs tolerances far below
        # the default or its bound residual, divided by dt, exceeds the velocity limits
        if qp_solver == "osqp":
            opts: dict = {"eps_abs": 1e-12, "eps_rel": 1e-12, "polishing": True, "max_iter": 100000}
        else:  # DAQP's default primal tolerance 1e-6 on displacements is 5e-4 m/s at 500 Hz
            opts = {"primal_tol": 1e-12}

        def with_pink(q: np.ndarray, F: np.ndarray) -> np.ndarray:
            configuration.update(q)
            task.target_twist = SIGMA * G * F
            return pink.solve_ik(configuration, [task], DT, solver=qp_solver, damping=lam, limits=limits, **opts)

        return with_pink
    raise ValueError(name)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_bench_solve_tick(benchmark, robot, variant):
    model = load(robot)
    data = ticks(model)
    ref = make_variant("forcectl-boxqp", model)
    run = make_variant(variant, model)
    worst = 0.0
    for q, F in data:
        expected = ref(q, F)
        got = run(q, F)
        worst = max(worst, float(np.max(np.abs(got - expected))))
        # every variant keeps every bound
        assert np.all(np.abs(got) <= model.velocity_limits * (1 + 1e-9))
    tol = AGREE.get(variant, AGREE_DEFAULT)
    assert worst <= tol, f"{variant} differs from forcectl-boxqp by {worst:.3g} (allowed {tol:.1g})"
    benchmark.group = f"solve tick {robot}"
    benchmark.extra_info["max_abs_diff_vs_default"] = worst
    cycle = itertools.cycle(data)

    def tick() -> np.ndarray:
        q, F = next(cycle)
        return run(q, F)

    benchmark(tick)
