"""AdmittanceSolver: the admittance law as a small box-constrained QP.

The joint velocity of one control tick is::

    dq = argmin_dq  |W (J dq - sigma G F_H)|^2 + damping |dq|^2
         s.t.       lower <= dq <= upper

with J (6, nv) the tool tip Jacobian (LOCAL_WORLD_ALIGNED, linear rows first),
F_H the hand wrench at the tip in world axes [N, N*m], G = diag(g_t, g_t, g_t,
g_r, g_r, g_r) the admittance gains [m/(s*N)], [rad/(s*N*m)], sigma the
dimensionless gain of the schedule and W a diagonal weighting. The box is the
intersection of the velocity limits, the position limits over one period dt
and the caller's extra bounds (see :mod:`forcectl.admittance.limits`).

Expanding the norm gives the QP ``min 0.5 dq'H dq + f'dq`` with::

    H = J' W^2 J + damping I,      f = -J' W^2 (sigma G F_H),

and objective = 2 (0.5 dq'H dq + f'dq) + |W sigma G F_H|^2. For nv < 6 (the
5-DOF REMS) this is an over-determined least squares; for nv >= 6 a redundant
one where the damping picks the small-velocity solution.

The hot path (:meth:`AdmittanceSolver.solve`) writes into buffers allocated
once; the only per-call arrays are the Jacobian and the returned dq.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from ..config import AdmittanceParams
from ..errors import ConfigError, SolverError
from .backends import DEFAULT_BACKEND, QPBackend, make_backend
from .kinematics import RobotModel, _fast_matrix, _fast_vector
from .limits import check_extra_bound

__all__ = ["AdmittanceSolver", "SolveResult"]


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of one admittance solve.

    Attributes:
        dq: Joint velocity [m/s or rad/s] (nv,), read-only.
        backend: Name of the QP backend that produced it.
        status: ``"solved"`` (failures raise SolverError instead).
        solve_time_s: Wall time of the whole solve (validation, Jacobian, QP) [s],
            measured with ``time.perf_counter`` (a measurement, not used in any logic).
        objective: |W (J dq - sigma G F_H)|^2 + damping |dq|^2 at dq.
        lower: The box lower bounds used [m/s or rad/s] (nv,), read-only.
        upper: The box upper bounds used [m/s or rad/s] (nv,), read-only.
    """

    dq: NDArray[np.float64]
    backend: str
    status: str
    solve_time_s: float
    objective: float
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    def bound_violation(self) -> float:
        """Largest amount [m/s or rad/s] by which dq leaves its box (0.0 when inside)."""
        return float(max(np.max(self.lower - self.dq), np.max(self.dq - self.upper), 0.0))

    def satisfies_bounds(self, tol: float = 0.0) -> bool:
        """True when lower - tol <= dq <= upper + tol for every joint."""
        return self.bound_violation() <= tol

    def check(self, tol: float = 0.0) -> None:
        """Raise SolverError unless dq is finite and within its box (tolerance ``tol``)."""
        if not np.all(np.isfinite(self.dq)):
            raise SolverError(self.backend, "non-finite dq", "joint bounds")
        v = self.bound_violation()
        if v > tol:
            raise SolverError(self.backend, f"bound violated by {v:.3g}", "joint bounds")


def _scalar(parameter: str, value: Any, *, allow_zero: bool) -> float:
    """Fast path for plain floats; ``check_positive`` (ConfigError naming the parameter) otherwise."""
    if isinstance(value, float) and (value >= 0.0 if allow_zero else value > 0.0) and value < math.inf:
        return value
    return check_positive(parameter, value, allow_zero=allow_zero)


class AdmittanceSolver:
    """Joint velocity from the hand wrench through a persistent box-constrained QP.

    Example:
        >>> model = RobotModel.rems()
        >>> solver = AdmittanceSolver(model)            # persistent DAQP workspace
        >>> dq = solver.solve(model.q_neutral, [2.0, 0, 0, 0, 0, 0], sigma=1.0, dt=0.002)

    Attributes:
        model: The robot model.
        params: Admittance gains, weights and damping.
        backend: Name of the QP backend.
    """

    def __init__(
        self,
        model: RobotModel,
        params: AdmittanceParams | None = None,
        backend: str = DEFAULT_BACKEND,
        *,
        backend_options: Mapping[str, Any] | None = None,
    ):
        """Set up the workspace once.

        Args:
            model: Robot model (tool frame Jacobian and joint limits).
            params: Admittance parameters; default ``AdmittanceParams()``.
            backend: ``"daqp"`` (default, persistent), ``"osqp"`` (persistent),
                ``"qpsolvers/<name>"`` or any other qpsolvers solver name.
            backend_options: Solver settings passed through to the backend.

        Raises:
            ConfigError: unknown or uninstalled backend, wrong parameter types.
        """
        if not isinstance(model, RobotModel):
            raise ConfigError("model", type(model).__name__, "expected a forcectl RobotModel")
        if params is None:
            params = AdmittanceParams()
        if not isinstance(params, AdmittanceParams):
            raise ConfigError("params", type(params).__name__, "expected AdmittanceParams")
        self.model = model
        self.params = params
        nv = model.nv
        self._backend: QPBackend = make_backend(backend, nv, backend_options)
        self.backend = self._backend.name
        self._limits = model.limits
        w2 = params.weight_diagonal**2
        self._w2col = w2.reshape(6, 1).copy()
        self._w2 = w2
        self._neg_g = -params.gain_matrix_diagonal  # -G diagonal [m/(s*N)], [rad/(s*N*m)]
        self._damping = float(params.damping)
        # buffers reused every tick
        self._WJ = np.empty((6, nv))
        self._H = np.empty((nv, nv))
        self._H_diag = np.einsum("ii->i", self._H)  # writable view of the diagonal
        self._b = np.empty(6)  # -(sigma G F_H)
        self._f = np.empty(nv)
        self._lower = np.empty(nv)
        self._upper = np.empty(nv)
        self._work = np.empty((2, nv))
        self._scale = np.zeros((2, 1))  # [[1/dt], [-1/dt]] for the last dt seen
        self._scale_dt = math.nan
        self._weighted = params.weights is not None

    def __repr__(self) -> str:
        return f"AdmittanceSolver(model={self.model!r}, backend={self.backend!r})"

    def reset(self) -> None:
        """Forget the backend's warm start (e.g. after a fault); the next solve starts cold."""
        self._backend.reset()

    # -- the QP ------------------------------------------------------------
    def _build(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        dq_lower: ArrayLike | None,
        dq_upper: ArrayLike | None,
        J: ArrayLike | None,
    ) -> None:
        """Validate inputs and fill H, f, lower, upper (buffers)."""
        qv = self.model.check_q(q)
        F = _fast_vector("F_H", F_H, 6)
        s = _scalar("sigma", sigma, allow_zero=True)
        dt_s = _scalar("dt", dt, allow_zero=False)
        nv = self.model.nv
        xl = None if dq_lower is None else check_extra_bound("dq_lower", dq_lower, nv, math.inf)
        xu = None if dq_upper is None else check_extra_bound("dq_upper", dq_upper, nv, -math.inf)
        if J is None:
            Jm = self.model.jacobian_unchecked(qv)
        else:
            Jm = _fast_matrix("J", J, (6, nv))
        try:
            if dt_s != self._scale_dt:
                self._scale_dt = dt_s
                self._scale[0, 0] = 1.0 / dt_s
                self._scale[1, 0] = -1.0 / dt_s
            self._limits.bounds_into(qv, self._scale, xl, xu, self._work, self._lower, self._upper)
        except SolverError as exc:
            raise SolverError(self.backend, exc.status, exc.constraint_set) from None
        if self._weighted:
            np.multiply(self._w2col, Jm, out=self._WJ)  # W^2 J
            WJ = self._WJ
        else:
            WJ = Jm  # W = I
        np.dot(Jm.T, WJ, out=self._H)  # J' W^2 J
        self._H_diag += self._damping
        np.multiply(self._neg_g, F, out=self._b)
        self._b *= s  # b = -sigma G F_H, the target twist with a minus sign [m/s, rad/s]
        np.dot(WJ.T, self._b, out=self._f)  # f = -J' W^2 sigma G F_H

    def _run(self) -> tuple[NDArray[np.float64], float]:
        x, status, fval = self._backend.solve(self._H, self._f, self._lower, self._upper)
        if x is None:
            raise SolverError(self.backend, status, "joint bounds (velocity, position over dt, extra)")
        if not (x.shape == (self.model.nv,) and math.isfinite(x.dot(x))):
            self._backend.reset()
            raise SolverError(self.backend, "non-finite solution", "joint bounds (velocity, position over dt, extra)")
        # project onto the box: a no-op up to the solver's tolerance, so the bounds hold exactly
        np.minimum(x, self._upper, out=x)
        np.maximum(x, self._lower, out=x)
        return x, fval

    def solve(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        *,
        dq_lower: ArrayLike | None = None,
        dq_upper: ArrayLike | None = None,
        J: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Joint velocity dq (nv,) [m/s or rad/s] for one control tick (a new array).

        Args:
            q: Configuration (nq,).
            F_H: Hand wrench at the tip, world axes, [fx, fy, fz, tx, ty, tz] [N, N*m].
            sigma: Admittance gain of the schedule, finite and >= 0 (dimensionless).
            dt: Control period [s], > 0 (position limits must hold at q + dq dt).
            dq_lower: Extra lower bounds (nv,) intersected with the joint box; -inf allowed.
            dq_upper: Extra upper bounds (nv,) intersected with the joint box; +inf allowed.
            J: Precomputed tool Jacobian (6, nv) at q, or None to compute it.

        Raises:
            InputError: q, F_H, J, dq_lower or dq_upper malformed or non-finite (names the signal).
            ConfigError: sigma < 0 or non-finite, dt <= 0 or non-finite.
            SolverError: the extra bounds make the box empty, or the QP failed;
                the caller should command zero velocity for this tick.
        """
        self._build(q, F_H, sigma, dt, dq_lower, dq_upper, J)
        return self._run()[0]

    def solve_result(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        *,
        dq_lower: ArrayLike | None = None,
        dq_upper: ArrayLike | None = None,
        J: ArrayLike | None = None,
    ) -> SolveResult:
        """Like :meth:`solve`, returning a :class:`SolveResult` with status, timing, objective and box."""
        t0 = time.perf_counter()
        self._build(q, F_H, sigma, dt, dq_lower, dq_upper, J)
        x, fval = self._run()
        elapsed = time.perf_counter() - t0
        const = float(self._b @ (self._w2 * self._b))  # |W sigma G F_H|^2
        objective = max(2.0 * fval + const, 0.0)
        lower = self._lower.copy()
        upper = self._upper.copy()
        for arr in (x, lower, upper):
            arr.setflags(write=False)
        return SolveResult(x, self.backend, "solved", elapsed, objective, lower, upper)

    def qp(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        *,
        dq_lower: ArrayLike | None = None,
        dq_upper: ArrayLike | None = None,
        J: ArrayLike | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The QP of one tick, ``(H, f, lower, upper)`` with min 0.5 x'Hx + f'x s.t. lower <= x <= upper (copies).

        Useful to hand the same problem to another solver or to check optimality.
        """
        self._build(q, F_H, sigma, dt, dq_lower, dq_upper, J)
        return self._H.copy(), self._f.copy(), self._lower.copy(), self._upper.copy()

    def objective(self, q: ArrayLike, F_H: ArrayLike, sigma: float, dq: ArrayLike) -> float:
        """|W (J dq - sigma G F_H)|^2 + damping |dq|^2 evaluated at a given dq."""
        qv = self.model.check_q(q)
        F = _fast_vector("F_H", F_H, 6)
        s = _scalar("sigma", sigma, allow_zero=True)
        d = _fast_vector("dq", dq, self.model.nv)
        J = self.model.jacobian_unchecked(qv)
        r = np.sqrt(self._w2) * (J @ d + self._neg_g * s * F)
        return float(r @ r + self._damping * d @ d)
