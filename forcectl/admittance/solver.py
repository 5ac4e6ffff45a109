"""AdmittanceSolver: the admittance law as a small QP with the joint box and optional rows.

The joint velocity of one control tick is::

    dq = argmin_dq  |W (J dq - sigma G F_H)|^2 + damping |dq|^2
         s.t.       lower <= dq <= upper,     A_ineq dq >= b_ineq  (optional, a few rows)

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
once; the only per-call arrays are the Jacobian and the returned dq. The QP
matrices and the box are built by one compiled kernel
(:func:`forcectl.admittance._qp.admittance_kernel`) for every backend; with the
``"boxqp"`` backend the same call also solves the QP, so a tick costs one
compiled call after cheap type checks (inputs that are not float64 arrays of
the right shape, or that the kernel finds non-finite, go through the full
validators, which name the signal).

General rows ``A_ineq dq >= b_ineq`` (the virtual fixtures of
:mod:`forcectl.admittance.fixtures`, one row per active fixture) are solved
exactly by every backend (boxqp: the compiled dual active-set kernel of
:mod:`forcectl.admittance._rows`). When the rows cannot hold inside the box
(the tip already inside a safety distance with a retreat the joint window does
not allow, or the window conflicting with a fixture) the solve does not fail;
its answer is defined once, for every backend, in two levels:

1. **Retreat relaxed** (status ``"relaxed: retreat"``): the rows with ``b_i > 0``
   (a retreat demanded) are relaxed to ``A_i dq >= (1 - t) b_i`` with the
   smallest ``t`` in [0, 1] that is feasible, the others kept exactly. At
   ``t <= 1`` no such row is approached (``A_i dq >= 0``: the tip goes no deeper)
   and every other fixture holds; whenever zero velocity is in the box this level
   always succeeds.
2. **Least violation** (status ``"relaxed: approach"``): only when the box itself
   forces an approach (e.g. the safety layer's braking window), every row is
   relaxed by the same smallest ``t >= 0`` [the rows' units, m/s for fixtures],
   ``A dq >= b - t``: the motion whose largest row violation is smallest.

In both the relaxed rows are then solved exactly (the admittance optimum
among the least-violating motions). The box always holds exactly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive, number_array
from ..config import AdmittanceParams
from ..errors import ConfigError, SolverError
from ._qp import BUILD_BAD_INPUT, BUILD_INFEASIBLE, admittance_kernel
from ._rows import ROWS_INFEASIBLE, ROWS_OK, STATUS_SOLVED, check_rows, relaxed_rhs, rows_qp_kernel
from .backends import DEFAULT_BACKEND, BoxQPBackend, QPBackend, make_backend
from .kinematics import RobotModel, finite_matrix, finite_vector
from .limits import check_extra_bound
from .solver_state import new_solver_state, solver_sections

_SHAPE6 = (6,)
_BOX = "joint bounds (velocity, position over dt, extra)"
_ROWS = "joint bounds and inequality rows"

__all__ = ["AdmittanceSolver", "SolveResult"]


@dataclass(frozen=True, eq=False)
class SolveResult:
    """Outcome of one admittance solve.

    Attributes:
        dq: Joint velocity [m/s or rad/s] (nv,), read-only.
        backend: Name of the QP backend that produced it.
        status: ``"solved"``, or with rows that could not all hold ``"relaxed: retreat"``
            / ``"relaxed: approach"`` (see the module docstring); failures raise SolverError.
        solve_time_s: Wall time of the whole solve (validation, Jacobian, QP) [s],
            measured with ``time.perf_counter`` (a measurement, not used in any logic).
        objective: |W (J dq - sigma G F_H)|^2 + damping |dq|^2 at dq.
        lower: The box lower bounds used [m/s or rad/s] (nv,), read-only.
        upper: The box upper bounds used [m/s or rad/s] (nv,), read-only.
        A_ineq: The inequality rows (m, nv), read-only, or None without rows.
        b_ineq: Their right-hand side as enforced (after a relaxation) (m,), read-only, or None.
        relaxation: The relaxation ``t`` applied (0.0 when solved exactly; a fraction of
            the retreat for ``"relaxed: retreat"``, the rows' units for ``"relaxed: approach"``).
    """

    dq: NDArray[np.float64]
    backend: str
    status: str
    solve_time_s: float
    objective: float
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    A_ineq: NDArray[np.float64] | None = None
    b_ineq: NDArray[np.float64] | None = None
    relaxation: float = 0.0

    def row_violation(self) -> float:
        """Largest amount by which dq violates an enforced row ``A_ineq dq >= b_ineq`` (0.0 when none)."""
        if self.A_ineq is None or self.b_ineq is None or self.b_ineq.size == 0:
            return 0.0
        return float(max(np.max(self.b_ineq - self.A_ineq @ self.dq), 0.0))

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
        >>> solver = AdmittanceSolver(model)            # compiled box-QP solver, warm-started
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
            backend: ``"boxqp"`` (default: compiled exact active set, fused with the build),
                ``"daqp"`` (persistent), ``"osqp"`` (persistent),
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
        self._limits = lim = model.limits
        w2 = params.weight_diagonal**2
        self._w2 = w2
        self._neg_g = -params.gain_matrix_diagonal  # -G diagonal [m/(s*N)], [rad/(s*N*m)]
        self._damping = float(params.damping)
        # everything the kernel reads and writes, in named sections (forcectl.admittance.solver_state)
        self._state = new_solver_state(
            lim.q_upper, lim.q_lower, lim.velocity, lim.q_index, w2, self._neg_g, self._damping
        )
        self._nv = nv
        # what the last solve found and enforced (for solve_result): fval, status, relaxation, rows A, b
        self._last: tuple[float, str, float, Any, Any] = (0.0, STATUS_SOLVED, 0.0, None, None)
        self._qshape = (model.nq,)
        self._vshape = (nv,)
        self._jshape = (6, nv)
        # the boxqp backend is solved inside the build kernel (one compiled call per tick; its
        # warm start is the state's warm_start section)
        self._fused = isinstance(self._backend, BoxQPBackend)
        self._warm_up()

    @property
    def kernel_state(self) -> NDArray[np.uint8]:
        """The solver's state bytes (shared, not copied): the entry point for compiled callers.

        A compiled caller solves a tick with
        ``admittance_kernel(q, J, F_H, sigma, dt, dq_lower, dq_upper, solver.kernel_state, dq, True, A, b)``
        (:mod:`forcectl.admittance._qp`; inputs float64 arrays of their shapes, None for
        absent bounds or rows); the sections are named in
        :mod:`forcectl.admittance.solver_state`. Python callers use :meth:`solve`.
        """
        return self._state

    def _qp_now(self) -> tuple[NDArray[np.float64], ...]:
        """``(H, f, lower, upper, target)`` as the last build wrote them (views of the state, made on use)."""
        sections = getattr(solver_sections, "py_func", solver_sections)(self._state)
        return sections[5], sections[6], sections[7], sections[8], sections[0][0]["target"]

    def _warm_up(self) -> None:
        """Load the compiled kernel now (numba's disk cache, a few ms) rather than on the first tick.

        Runs the kernel on the neutral configuration without extra bounds and
        with writable and read-only ones (each is its own compiled variant) on a
        copy of the state, so the solver's workspaces and warm start are not touched.
        """
        scratch = self._state.copy()
        q0 = np.array(self.model.q_neutral, dtype=np.float64)
        J0 = self.model.jacobian(q0)
        lo = np.full(self._nv, -math.inf)
        hi = np.full(self._nv, math.inf)
        lo_ro, hi_ro = lo.copy(), hi.copy()
        lo_ro.setflags(write=False)  # the safety layer hands its window out read-only
        hi_ro.setflags(write=False)
        A0, b0 = np.zeros((1, self._nv)), np.array([-math.inf])  # with rows: their own variants
        variants = [
            (xl, xu, A, b) for xl, xu in ((None, None), (lo, hi), (lo_ro, hi_ro)) for A, b in ((None, None), (A0, b0))
        ]
        for xl, xu, A, b in variants:
            admittance_kernel(
                q0,
                J0,
                np.zeros(6),
                0.0,
                1.0,
                xl,
                xu,
                scratch,
                np.empty(self._nv),
                self._fused,
                A,
                b,
            )

    def __repr__(self) -> str:
        return f"AdmittanceSolver(model={self.model!r}, backend={self.backend!r})"

    def reset(self) -> None:
        """Forget the backend's warm start (e.g. after a fault); the next solve starts cold."""
        self._backend.reset()
        getattr(solver_sections, "py_func", solver_sections)(self._state)[9][:] = 0.0  # the fused warm start

    # -- the QP ------------------------------------------------------------
    def _validated(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        dq_lower: ArrayLike | None,
        dq_upper: ArrayLike | None,
        J: ArrayLike | None,
    ) -> tuple[Any, ...]:
        """The full validation (raises naming the first bad signal or parameter)."""
        qv = self.model.check_q(q)
        F = finite_vector("F_H", F_H, 6)
        s = _scalar("sigma", sigma, allow_zero=True)
        dt_s = _scalar("dt", dt, allow_zero=False)
        nv = self._nv
        xl = None if dq_lower is None else check_extra_bound("dq_lower", dq_lower, nv, math.inf)
        xu = None if dq_upper is None else check_extra_bound("dq_upper", dq_upper, nv, -math.inf)
        Jm = self.model.jacobian(qv) if J is None else finite_matrix("J", J, (6, nv))
        return qv, Jm, F, s, dt_s, xl, xu

    def _call_kernel(
        self,
        out: NDArray[np.float64],
        solve: bool,
        q: Any,
        F_H: Any,
        sigma: Any,
        dt: Any,
        dq_lower: Any,
        dq_upper: Any,
        J: Any,
        A_ineq: Any,
        b_ineq: Any,
    ) -> tuple[int, float] | None:
        """:func:`admittance_kernel` on the inputs as they are: ``(code, fval)``, or None when they are not its kind.

        The kernel takes float64 arrays of its shapes (J computed when None) and
        checks their values itself (finite, the bounds' infinities). Anything
        else (text, objects, ragged input, other shapes, a sigma or dt out of
        range) gives None and sends the caller to the full validation, which
        names the bad signal or parameter. Every array input goes through
        :func:`number_array` (no copy for a float64 array).
        """
        qa = number_array(q)
        Fa = number_array(F_H)
        if qa is None or Fa is None or qa.shape != self._qshape or Fa.shape != _SHAPE6:
            return None
        if not (isinstance(sigma, float) and 0.0 <= sigma < math.inf and isinstance(dt, float) and 0.0 < dt < math.inf):
            return None
        xl = xu = A = b = None
        if dq_lower is not None:
            xl = number_array(dq_lower)
            if xl is None or xl.shape != self._vshape:
                return None
        if dq_upper is not None:
            xu = number_array(dq_upper)
            if xu is None or xu.shape != self._vshape:
                return None
        Ja: NDArray[np.float64] | None
        if J is None:
            Ja = self.model.jacobian(qa)
        else:
            Ja = number_array(J)
            if Ja is None or Ja.shape != self._jshape:
                return None
        if A_ineq is not None or b_ineq is not None:  # rows: (m, nv) and (m,), m > 0 (else the full validation)
            A, b = number_array(A_ineq), number_array(b_ineq)
            if A is None or b is None or b.ndim != 1 or b.size == 0 or A.shape != (b.size, self._nv):
                return None
        return admittance_kernel(qa, Ja, Fa, sigma, dt, xl, xu, self._state, out, solve, A, b)

    def _kernel(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        dq_lower: ArrayLike | None,
        dq_upper: ArrayLike | None,
        J: ArrayLike | None,
        x: NDArray[np.float64] | None,
        rows: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    ) -> float | None:
        """Build the QP into the buffers and, when ``x`` is given (boxqp only), solve it into x; returns fval.

        With ``rows`` (validated, boxqp) the box + rows QP is solved; None is returned
        when the rows cannot hold (the QP is built: the caller relaxes them).
        """
        solve = x is not None
        out = x if x is not None else np.empty(self._nv)
        A, b = (None, None) if rows is None else rows
        fast = self._call_kernel(out, solve, q, F_H, sigma, dt, dq_lower, dq_upper, J, A, b)
        if fast is not None:
            code, fval = fast
            if code == 0:
                return fval
            if code == ROWS_INFEASIBLE:
                return None
            if code != BUILD_BAD_INPUT:
                self._fail(code)
        # not the fast types, or a bad value: validate in full (raises naming the signal)
        qv, Jv, F, s, dt_s, xl, xu = self._validated(q, F_H, sigma, dt, dq_lower, dq_upper, J)
        code, fval = admittance_kernel(qv, Jv, F, s, dt_s, xl, xu, self._state, out, solve, A, b)
        if code == BUILD_BAD_INPUT:  # pragma: no cover - the validators accept only finite values
            raise SolverError(self.backend, "non-finite input", _BOX)
        if code == ROWS_INFEASIBLE:
            return None
        if code != 0:
            self._fail(code)
        return fval

    def _fail(self, code: int) -> None:
        """Raise the SolverError of a kernel failure code."""
        if code == BUILD_INFEASIBLE:
            _, _, lower, upper, _ = self._qp_now()
            i = int(np.flatnonzero(lower > upper)[0])
            raise self._limits.empty_box_error(i, lower, upper, self.backend)
        raise SolverError(self.backend, BoxQPBackend.STATUS.get(code, f"code {code}"), _BOX)

    def _run(self) -> tuple[NDArray[np.float64], float]:
        H, f, lower, upper, _ = self._qp_now()
        x, status, fval = self._backend.solve(H, f, lower, upper)
        if x is None:
            raise SolverError(self.backend, status, _BOX)
        if not (x.shape == (self.model.nv,) and math.isfinite(x.dot(x))):
            self._backend.reset()
            raise SolverError(self.backend, "non-finite solution", _BOX)
        # project onto the box: a no-op up to the solver's tolerance, so the bounds hold exactly
        np.minimum(x, upper, out=x)
        np.maximum(x, lower, out=x)
        return x, fval

    def resolve(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        *,
        dq_lower: ArrayLike | None = None,
        dq_upper: ArrayLike | None = None,
        J: ArrayLike | None = None,
        A_ineq: ArrayLike | None = None,
        b_ineq: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """What :meth:`solve` does after its compiled call did not solve: validate in full, then solve.

        For a compiled caller whose own ``admittance_kernel`` call on :attr:`kernel_state`
        returned a failure code (the controller's fused tick): the rest of :meth:`solve`.
        """
        return self._solve_validated(q, F_H, sigma, dt, dq_lower, dq_upper, J, A_ineq, b_ineq)

    @property
    def solves_in_kernel(self) -> bool:
        """True when ``admittance_kernel(..., solve=True, ...)`` solves the QP (the ``"boxqp"`` backend)."""
        return self._fused

    def _solve_validated(
        self,
        q: ArrayLike,
        F_H: ArrayLike,
        sigma: float,
        dt: float,
        dq_lower: ArrayLike | None,
        dq_upper: ArrayLike | None,
        J: ArrayLike | None,
        A_ineq: ArrayLike | None,
        b_ineq: ArrayLike | None,
    ) -> NDArray[np.float64]:
        """:meth:`solve` for what one compiled call did not solve: validated in full, in order, then solved.

        A bad value raises naming its signal; a failure raises SolverError; rows
        that cannot all hold get the defined relaxation. Records ``_last``.
        """
        rows = check_rows(A_ineq, b_ineq, self._nv)
        if self._fused:
            x = np.empty(self._nv)
            fval = self._kernel(q, F_H, sigma, dt, dq_lower, dq_upper, J, x, rows)
            if fval is not None:
                A, b = (None, None) if rows is None else rows
                self._last = (fval, STATUS_SOLVED, 0.0, A, b)
                return x
        else:
            self._kernel(q, F_H, sigma, dt, dq_lower, dq_upper, J, None)
        if rows is not None:  # another backend, or rows that cannot all hold: the defined relaxation
            return self._solve_rows(rows[0], rows[1])
        x, fval = self._run()
        self._last = (fval, STATUS_SOLVED, 0.0, None, None)
        return x

    def _rows_backend(
        self, A: NDArray[np.float64], b: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        H, f, lower, upper, _ = self._qp_now()
        x, status, fval = self._backend.solve(H, f, lower, upper, A, b)
        if x is not None and not (x.shape == (self._nv,) and math.isfinite(x.dot(x))):
            self._backend.reset()
            return None, "non-finite solution", math.nan
        return x, status, fval

    def _solve_rows(self, A: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
        """The QP with rows on the built H, f and box: exact, else the defined relaxation (module docstring).

        Records ``_last`` (fval, status, relaxation and the rows as enforced).
        """
        H, f, lower, upper, _ = self._qp_now()
        x, status, fval = self._rows_backend(A, b)
        b_used, solved, relaxation = b, STATUS_SOLVED, 0.0
        if x is None:
            relaxed = relaxed_rhs(lower, upper, A, b)
            if relaxed is None:  # the rows were feasible: the backend failed for another reason
                raise SolverError(self.backend, status, _ROWS)
            b_rel, x1, solved, relaxation = relaxed
            b_used = b_rel
            x, _, fval = self._rows_backend(A, b_rel)
            if x is None:  # the backend refuses a feasible problem: the exact kernel, then the phase-1 point
                x = np.empty(self._nv)
                code, fval = rows_qp_kernel(H, f, lower, upper, A, b_rel, x)
                if code != ROWS_OK:
                    x = x1
                    fval = float(0.5 * x @ H @ x + f @ x)
        np.minimum(x, upper, out=x)
        np.maximum(x, lower, out=x)
        self._last = (fval, solved, relaxation, A, b_used)
        return x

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
        A_ineq: ArrayLike | None = None,
        b_ineq: ArrayLike | None = None,
    ) -> NDArray[np.float64]:
        """Joint velocity dq (nv,) [m/s or rad/s] for one control tick (a new array).

        Args:
            q: Configuration (nq,).
            F_H: Hand wrench at the tip, world axes, (fx, fy, fz, tx, ty, tz) [N, N*m].
            sigma: Admittance gain of the schedule, finite and >= 0 (dimensionless).
            dt: Control period [s], > 0 (position limits must hold at q + dq dt).
            dq_lower: Extra lower bounds (nv,) intersected with the joint box; -inf allowed.
            dq_upper: Extra upper bounds (nv,) intersected with the joint box; +inf allowed.
            J: Precomputed tool Jacobian (6, nv) at q, or None to compute it.
            A_ineq: Inequality rows (m, nv) of ``A_ineq dq >= b_ineq`` (finite), or None.
            b_ineq: Their right-hand side (m,) [the rows' units]; -inf marks a row that cannot bind.
                Rows that cannot all hold are relaxed as the module docstring defines
                (never an error).

        Raises:
            InputError: q, F_H, J, dq_lower, dq_upper, A_ineq or b_ineq malformed or
                non-finite (names the signal).
            ConfigError: sigma < 0 or non-finite, dt <= 0 or non-finite.
            SolverError: the extra bounds make the box empty, or the QP failed;
                the caller should command zero velocity for this tick.
        """
        if self._fused:  # boxqp: inputs of the kernel's kinds and shapes are built and solved in one compiled call
            x = np.empty(self._nv)
            fast = self._call_kernel(x, True, q, F_H, sigma, dt, dq_lower, dq_upper, J, A_ineq, b_ineq)
            if fast is not None and fast[0] == 0:  # solved (the kernel checked the values)
                self._last = (fast[1], STATUS_SOLVED, 0.0, A_ineq, b_ineq)
                return x
        return self._solve_validated(q, F_H, sigma, dt, dq_lower, dq_upper, J, A_ineq, b_ineq)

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
        A_ineq: ArrayLike | None = None,
        b_ineq: ArrayLike | None = None,
    ) -> SolveResult:
        """Like :meth:`solve`, returning a :class:`SolveResult` with status, timing, objective, box and rows."""
        t0 = time.perf_counter()
        x = self.solve(q, F_H, sigma, dt, dq_lower=dq_lower, dq_upper=dq_upper, J=J, A_ineq=A_ineq, b_ineq=b_ineq)
        elapsed = time.perf_counter() - t0
        fval, status, relaxation, A_used, b_used = self._last
        _, _, lower_now, upper_now, target = self._qp_now()
        const = float(target @ (self._w2 * target))  # |W sigma G F_H|^2
        objective = max(2.0 * fval + const, 0.0)
        lower = lower_now.copy()
        upper = upper_now.copy()
        # the rows as the kernel or the validation took them (number arrays), copied
        A = None if A_used is None else np.array(A_used, dtype=np.float64)
        b = None if b_used is None else np.array(b_used, dtype=np.float64)
        for arr in (x, lower, upper, A, b):
            if arr is not None:
                arr.setflags(write=False)
        return SolveResult(x, self.backend, status, elapsed, objective, lower, upper, A, b, relaxation)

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
        self._kernel(q, F_H, sigma, dt, dq_lower, dq_upper, J, None)  # validate and fill H, f, lower, upper
        H, f, lower, upper, _ = self._qp_now()
        return H.copy(), f.copy(), lower.copy(), upper.copy()

    def objective(self, q: ArrayLike, F_H: ArrayLike, sigma: float, dq: ArrayLike) -> float:
        """|W (J dq - sigma G F_H)|^2 + damping |dq|^2 evaluated at a given dq."""
        qv = self.model.check_q(q)
        F = finite_vector("F_H", F_H, 6)
        s = _scalar("sigma", sigma, allow_zero=True)
        d = finite_vector("dq", dq, self.model.nv)
        J = self.model.jacobian(qv)
        r = np.sqrt(self._w2) * (J @ d + self._neg_g * s * F)
        return float(r @ r + self._damping * d @ d)
