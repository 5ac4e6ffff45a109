"""QP backends for the admittance problem: a strictly convex QP with a box and a few rows.

Every backend solves::

    minimise   0.5 * x^T H x + f^T x     subject to   lower <= x <= upper,   A x >= b

with H (n, n) symmetric positive (semi)definite and ``A`` (m, n) optional
general rows (the virtual fixtures of :mod:`forcectl.admittance.fixtures`;
m = 0 or ``A = None`` is the box QP). The backends differ in how they keep
state between control ticks:

* ``"daqp"``: a persistent :class:`daqp.Model` workspace, set up once
  and updated each tick; DAQP is a dual active-set solver and keeps the
  previous active set as warm start. Exact to machine precision.
* ``"osqp"``: a persistent :class:`osqp.OSQP` workspace (ADMM) whose sparsity
  pattern (dense upper triangle of H, identity constraint matrix) is fixed at
  set-up; each tick updates ``Px``, ``q``, ``l``, ``u`` and warm-starts from the
  previous solution. Polishing and tight tolerances are on by default so the
  result agrees with the active-set solution to about 1e-9.
* ``"boxqp"`` (default): forcectl's own compiled primal active-set solver for box
  constraints (:func:`forcectl.admittance._qp.box_qp_kernel`), warm-started by
  the previous active set and solution; exact (the KKT conditions hold to
  rounding). :class:`~forcectl.admittance.AdmittanceSolver` fuses it with the
  QP build into one compiled call per tick. With rows it uses the compiled exact
  dual active-set solver of :mod:`forcectl.admittance._rows` instead (cold-started;
  the box solver keeps the box-only ticks). It needs H positive definite on
  the free variables (damping > 0, or a non-singular J for nv <= 6). It is the
  default because it is exact and faster: on 1000 random Panda and UR5 ticks its
  KKT residual is 1e-15 where DAQP's reaches 4e-3 (damping 1e-6 makes H
  ill-conditioned), and a REMS tick costs less than with DAQP (docs/benchmarks.md).
* ``"qpsolvers/<name>"`` or a bare ``"<name>"`` of any other solver that
  :mod:`qpsolvers` knows: the problem is handed to ``qpsolvers.solve_problem``
  fresh each tick (no persistent workspace; simple but slow), followed by
  :func:`refine_active_set` (option ``refine``, default True) so that
  first-order solvers agree with the exact active-set solution.

Every backend accepts ``options``: the solver's own settings, plus
``refine`` for the osqp and qpsolvers backends.

Infeasible rows (no x in the box satisfies them) are reported as a failed
solve (x None, the backend's status); what the robot then does is decided once,
for every backend, by :class:`~forcectl.admittance.AdmittanceSolver`.
"""

from __future__ import annotations

import abc
import importlib.metadata
import math
import re
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError
from ._qp import QP_ITERATION_LIMIT, QP_NOT_CONVEX, QP_NOT_FINITE, box_qp_kernel
from ._rows import ROWS_INFEASIBLE, rows_qp_kernel

__all__ = [
    "DEFAULT_BACKEND",
    "BoxQPBackend",
    "DaqpBackend",
    "OsqpBackend",
    "QPBackend",
    "QpsolversBackend",
    "available_backends",
    "make_backend",
    "refine_active_set",
]

DEFAULT_BACKEND = "boxqp"
"""The QP backend of a solver built without ``backend=``: the exact bounded-variable active-set method."""
_QPSOLVERS_PREFIX = "qpsolvers/"
_PERSISTENT = ("daqp", "osqp", "boxqp")
_BIG = 1e20  # finite stand-in for an infinite bound (solvers differ in how they take inf)


def refine_active_set(
    H: NDArray[np.float64],
    f: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    x: NDArray[np.float64],
    dual: NDArray[np.float64] | None = None,
    *,
    tol: float = 1e-7,
    A: NDArray[np.float64] | None = None,
    b: NDArray[np.float64] | None = None,
    row_dual: NDArray[np.float64] | None = None,
) -> NDArray[np.float64] | None:
    """One exact active-set step from an approximate solution (a "polish" for first-order solvers).

    The active set is read from ``x`` (within ``tol`` of a bound, relative to
    the velocity scale) and, when given, from the box duals (``dual > 0`` at
    the upper bound, ``< 0`` at the lower, OSQP's sign convention); a row of
    ``A x >= b`` is active within ``tol`` of equality or where ``row_dual < 0``.
    Active variables are fixed at their bound, active rows held with
    equality, and the KKT system of the rest solved exactly. The refined point
    is returned only if it is optimal: within the box and the rows, every
    active bound's gradient ``g = H x + f - A_act' mu`` pointing outwards
    (``g <= 0`` at an upper bound, ``g >= 0`` at a lower one) and every active
    row's multiplier ``mu >= 0`` (tolerance ``tol * (1 + |g|_inf)``);
    otherwise None and the caller keeps ``x``.
    """
    n = x.size
    scale = tol * (1.0 + np.abs(x))
    at_upper = x >= upper - scale
    at_lower = (x <= lower + scale) & ~at_upper
    if dual is not None:
        dtol = 1e-6 * (1.0 + float(np.abs(dual).max()))
        at_upper |= dual > dtol
        at_lower |= (dual < -dtol) & ~at_upper
    free = ~(at_upper | at_lower)
    rows = np.zeros((0, n)) if A is None or b is None else np.asarray(A, dtype=np.float64)
    rb = np.zeros(0) if A is None or b is None else np.asarray(b, dtype=np.float64)
    act = np.zeros(rb.size, dtype=bool)
    if rb.size:
        act = rows @ x <= rb + tol * (1.0 + np.abs(rb))
        if row_dual is not None:
            act |= row_dual < -1e-6 * (1.0 + float(np.abs(row_dual).max()))
        act &= np.isfinite(rb)
    Ra = rows[act]
    k = Ra.shape[0]
    # one (n + k) system: free rows H x - Ra' mu = -f, fixed rows x_i = bound_i, active rows Ra x = b
    M = np.zeros((n + k, n + k))
    M[:n, :n] = np.where(free[:, None], H, np.eye(n))
    M[:n, n:] = np.where(free[:, None], -Ra.T, 0.0)
    M[n:, :n] = Ra
    r = np.concatenate([np.where(free, -f, np.where(at_upper, upper, lower)), rb[act]])
    try:
        sol = np.linalg.solve(M, r)
    except np.linalg.LinAlgError:
        return None
    xr, mu = sol[:n], sol[n:]
    if not math.isfinite(sol.dot(sol)) or (xr > upper).any() or (xr < lower).any():
        return None
    g = H @ xr + f - Ra.T @ mu
    gtol = tol * (1.0 + float(np.abs(g).max()) + float(np.abs(mu).max(initial=0.0)))
    if (g[at_upper] > gtol).any() or (g[at_lower] < -gtol).any() or (mu < -gtol).any():
        return None
    if rb.size and (rows @ xr < rb - tol * (1.0 + np.abs(rb))).any():
        return None
    return xr


def _rows_of(A: NDArray[np.float64] | None) -> int:
    """Number of general rows (0 for None)."""
    return 0 if A is None else int(A.shape[0])


class QPBackend(abc.ABC):
    """A QP solver for ``min 0.5 x'Hx + f'x  s.t. lower <= x <= upper`` of fixed size n.

    Attributes:
        name: Backend name as accepted by :func:`make_backend`.
        n: Number of variables.
    """

    name: str

    def __init__(self, n: int):
        self.n = int(n)

    @abc.abstractmethod
    def solve(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        A: NDArray[np.float64] | None = None,
        b: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        """Solve one QP.

        Args:
            H: Hessian (n, n), symmetric positive definite.
            f: Linear term (n,).
            lower: Box lower bounds (n,), -inf allowed.
            upper: Box upper bounds (n,), +inf allowed.
            A: General rows (m, n) of ``A x >= b``, or None.
            b: Their right-hand side (m,); -inf marks a row that cannot bind.

        Returns:
            (x, status, fval): x is None when the solve failed; status is
            ``"solved"`` on success, else the backend's own status text;
            fval = 0.5 x'Hx + f'x (nan when failed).
        """

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget warm-start information (the next solve starts cold)."""


class DaqpBackend(QPBackend):
    """Persistent DAQP workspace (dual active set, exact; warm-started by the previous active set)."""

    name = "daqp"

    # DAQP exit flags (https://darnstrom.github.io/daqp/parameters)
    _EXITFLAGS = {
        1: "solved",
        2: "solved (soft constraints violated)",
        -1: "primal infeasible",
        -2: "cycling detected",
        -3: "unbounded",
        -4: "iteration limit reached",
        -5: "nonconvex problem",
        -6: "initial active set overdetermined",
    }

    def __init__(self, n: int, options: Mapping[str, Any] | None = None):
        super().__init__(n)
        import daqp

        self._daqp = daqp
        self._options = dict(options or {})
        self._model: Any = None
        self._m = 0  # general rows of the current workspace (a change of m sets it up again)

    def _setup(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        A: NDArray[np.float64],
        bu: NDArray[np.float64],
        bl: NDArray[np.float64],
    ) -> None:
        model = self._daqp.Model()
        if self._options:
            model.settings = self._options
        flag, _ = model.setup(H, f, A, bu, bl)
        if flag < 0:
            raise ConfigError("backend.daqp", self._options, f"DAQP set-up failed with exit flag {flag}")
        self._model = model
        self._m = A.shape[0]

    def solve(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        A: NDArray[np.float64] | None = None,
        b: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        """Update the persistent model with this tick's data and solve (set up again when m changes)."""
        m = _rows_of(A)
        if m and A is not None and b is not None:
            Am = np.ascontiguousarray(A, dtype=np.float64)
            bu = np.concatenate([upper, np.full(m, _BIG)])
            bl = np.concatenate([lower, np.clip(b, -_BIG, _BIG)])
        else:
            Am = np.zeros((0, self.n))
            bu, bl = upper, lower
        if self._model is None or m != self._m:
            self._setup(H, f, Am, bu, bl)
        elif m:
            self._model.update(H=H, f=f, A=Am, bupper=bu, blower=bl)
        else:
            self._model.update(H=H, f=f, bupper=bu, blower=bl)
        x, fval, flag, _info = self._model.solve()
        if flag != 1:
            self._model = None  # never warm-start from a failed state
            return None, self._EXITFLAGS.get(int(flag), f"exit flag {flag}"), math.nan
        return x, "solved", float(fval)

    def reset(self) -> None:
        """Drop the workspace; it is rebuilt (cold) on the next solve."""
        self._model = None


class BoxQPBackend(QPBackend):
    """forcectl's compiled exact active-set solvers: the box (warm-started) and box + rows; no options.

    Attributes:
        state: The warm start (2, n): the last active set (-1 lower, +1 upper,
            0 free) and the last solution; :meth:`reset` clears it.
    """

    name = "boxqp"
    STATUS = {
        QP_NOT_CONVEX: "Hessian not positive definite on the free variables",
        QP_ITERATION_LIMIT: "iteration limit reached",
        QP_NOT_FINITE: "non-finite QP (H or f overflowed)",
        ROWS_INFEASIBLE: "infeasible",
    }

    def __init__(self, n: int, options: Mapping[str, Any] | None = None):
        super().__init__(n)
        if options:
            raise ConfigError("backend.boxqp", dict(options), "the boxqp backend takes no options")
        self.state = np.zeros((2, self.n))

    def solve(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        A: NDArray[np.float64] | None = None,
        b: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        """Solve exactly: the box alone from the previous active set, with rows by the dual active-set kernel.

        On a box failure the warm start is cleared.
        """
        x = np.empty(self.n)
        Hc = np.asarray(H, dtype=np.float64)
        fc = np.asarray(f, dtype=np.float64)
        lo = np.asarray(lower, dtype=np.float64)
        hi = np.asarray(upper, dtype=np.float64)
        if _rows_of(A) and A is not None and b is not None:
            code, fval = rows_qp_kernel(
                Hc, fc, lo, hi, np.asarray(A, dtype=np.float64), np.asarray(b, dtype=np.float64), x
            )
        else:
            code, fval = box_qp_kernel(Hc, fc, lo, hi, x, self.state)
        if code != 0:
            return None, self.STATUS.get(code, f"code {code}"), math.nan
        return x, "solved", fval

    def reset(self) -> None:
        """Clear the warm start (the next solve starts from the box-clipped origin, all free)."""
        self.state[:] = 0.0


class OsqpBackend(QPBackend):
    """Persistent OSQP workspace (ADMM) with warm start and polishing.

    The sparsity of P (the full upper triangle of H, explicit zeros included)
    and of A (identity) is fixed at set-up, so each tick only updates values.
    Default settings: ``eps_abs = eps_rel = 1e-10``, ``polishing = False``,
    ``warm_starting = True``, ``max_iter = 20000``, ``verbose = False``;
    ``options`` overrides them. With ``refine=True`` (default) the OSQP
    solution is followed by :func:`refine_active_set` using OSQP's duals: an
    exact active-set polish that also works where OSQP skips its own
    polishing (no active bound) and H is ill-conditioned (redundant robots
    with small damping). OSQP's own polishing stays available
    (``options={"polishing": True}``); note that OSQP 1.1 then prints
    "Polishing not needed" on stdout whenever no bound is active.
    """

    name = "osqp"
    _DEFAULTS: Mapping[str, Any] = {
        "verbose": False,
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "polishing": False,
        "warm_starting": True,
        "max_iter": 20000,
    }

    def __init__(self, n: int, options: Mapping[str, Any] | None = None):
        super().__init__(n)
        import osqp
        import scipy.sparse as sp

        self._osqp = osqp
        opts = dict(options or {})
        self.refine = bool(opts.pop("refine", True))
        self._settings = {**self._DEFAULTS, **opts}
        # column-major upper triangle: (0,0), (0,1), (1,1), (0,2), ...
        self._rows = np.array([i for j in range(self.n) for i in range(j + 1)], dtype=np.intp)
        self._cols = np.array([j for j in range(self.n) for _ in range(j + 1)], dtype=np.intp)
        self._indptr = np.concatenate([[0], np.cumsum(np.arange(1, self.n + 1))]).astype(np.int64)
        self._sp = sp
        self._px = np.empty(self._rows.size)
        self._solver: Any = None
        self._m = 0  # general rows of the current workspace (a change of m sets it up again)

    def _constraint_matrix(self, A: NDArray[np.float64] | None) -> Any:
        """``[I; A]`` in CSC with every entry of A stored (so that its pattern is fixed for ``update(Ax=)``)."""
        n, m = self.n, _rows_of(A)
        Ad = np.zeros((m, n)) if A is None else np.asarray(A, dtype=np.float64)
        data = np.empty(n * (m + 1))
        idx = np.empty(n * (m + 1), dtype=np.int64)
        for j in range(n):
            o = j * (m + 1)
            data[o] = 1.0
            idx[o] = j
            data[o + 1 : o + 1 + m] = Ad[:, j]
            idx[o + 1 : o + 1 + m] = n + np.arange(m)
        indptr = np.arange(0, n * (m + 1) + 1, m + 1, dtype=np.int64)
        return self._sp.csc_matrix((data, idx, indptr), shape=(n + m, n))

    def _setup(self, f: NDArray[np.float64], Ac: Any, lo: NDArray[np.float64], hi: NDArray[np.float64]) -> None:
        P = self._sp.csc_matrix((self._px.copy(), self._rows.copy(), self._indptr.copy()), shape=(self.n, self.n))
        solver = self._osqp.OSQP()
        try:
            solver.setup(P, f, Ac, lo, hi, **self._settings)
        except (ValueError, TypeError) as exc:
            raise ConfigError("backend.osqp", self._settings, f"OSQP set-up failed ({exc})") from None
        self._solver = solver

    def solve(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        A: NDArray[np.float64] | None = None,
        b: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        """Update values of the persistent workspace (P, q, A, l, u) and solve, warm-started."""
        m = _rows_of(A) if b is not None else 0
        np.take(H, self._rows * self.n + self._cols, out=self._px)
        bm = np.zeros(0) if b is None or not m else np.asarray(b, dtype=np.float64)
        lo = np.clip(np.concatenate([lower, bm]), -_BIG, _BIG)
        hi = np.clip(np.concatenate([upper, np.full(m, _BIG)]), -_BIG, _BIG)
        Ac = self._constraint_matrix(A if m else None)
        if self._solver is None or m != self._m:
            self._setup(f, Ac, lo, hi)
            self._m = m
        elif m:
            self._solver.update(Px=self._px, q=f, Ax=Ac.data, l=lo, u=hi)
        else:
            self._solver.update(Px=self._px, q=f, l=lo, u=hi)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        if res.info.status_val != 1:  # OSQP_SOLVED
            self._solver = None
            return None, status, math.nan
        x = np.array(res.x, dtype=np.float64)
        if self.refine:
            y = np.asarray(res.y, dtype=np.float64)
            xr = refine_active_set(
                H, f, lower, upper, x, y[: self.n], A=A if m else None, b=bm if m else None, row_dual=y[self.n :]
            )
            if xr is not None:
                return xr, "solved", float(0.5 * xr @ H @ xr + f @ xr)
        return x, "solved", float(res.info.obj_val)

    def reset(self) -> None:
        """Drop the workspace; it is rebuilt (cold) on the next solve."""
        self._solver = None


class QpsolversBackend(QPBackend):
    """Any solver known to qpsolvers, called through ``qpsolvers.solve_problem`` fresh each tick."""

    def __init__(self, n: int, solver: str, options: Mapping[str, Any] | None = None):
        super().__init__(n)
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.solver = solver
        self.name = _QPSOLVERS_PREFIX + solver
        opts = dict(options or {})
        self.refine = bool(opts.pop("refine", True))
        defaults: dict[str, Any] = {}
        if solver == "osqp":
            defaults = {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 20000}
        self._options = {**defaults, **opts}

    def solve(
        self,
        H: NDArray[np.float64],
        f: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
        A: NDArray[np.float64] | None = None,
        b: NDArray[np.float64] | None = None,
    ) -> tuple[NDArray[np.float64] | None, str, float]:
        """Build a qpsolvers.Problem from this tick's data (rows as ``-A x <= -b``) and solve it from scratch."""
        lb = np.clip(lower, -_BIG, _BIG)
        ub = np.clip(upper, -_BIG, _BIG)
        P: Any = np.array(H)
        m = _rows_of(A) if b is not None else 0
        G: Any = None
        h = None
        if m and A is not None and b is not None:
            keep = np.isfinite(b)  # rows with b = -inf cannot bind
            G = -np.asarray(A, dtype=np.float64)[keep]
            h = -np.asarray(b, dtype=np.float64)[keep]
            if not keep.any():
                G = h = None
        sparse = self.solver not in self._qpsolvers.dense_solvers
        if sparse:
            import scipy.sparse as sp

            P = sp.csc_matrix(P)
            if G is not None:
                G = sp.csc_matrix(G)
        problem = self._qpsolvers.Problem(P, np.array(f), G=G, h=h, lb=lb, ub=ub)
        try:
            with warnings.catch_warnings():  # solver-side deprecation notices, not the user's concern
                warnings.simplefilter("ignore", PendingDeprecationWarning)
                warnings.simplefilter("ignore", UserWarning)  # "exited with status ...": reported below
                sol = self._qpsolvers.solve_problem(problem, solver=self.solver, **self._options)
        except Exception as exc:  # qpsolvers re-raises many solver-specific errors
            return None, f"{type(exc).__name__}: {exc}", math.nan
        if not sol.found or sol.x is None:
            return None, "not found", math.nan
        x = np.asarray(sol.x, dtype=np.float64)
        if self.refine:
            xr = refine_active_set(H, f, lower, upper, x, A=A if m else None, b=b if m else None)
            x = x if xr is None else xr
        return x, "solved", float(0.5 * x @ H @ x + f @ x)

    def reset(self) -> None:
        """Nothing to forget: every tick is solved from scratch."""


def _qpsolvers_known() -> tuple[str, ...]:
    from qpsolvers import solvers

    suffix = "_solve_problem"
    return tuple(sorted(n[: -len(suffix)] for n in dir(solvers) if n.endswith(suffix)))


def _qpsolvers_installed() -> tuple[str, ...]:
    import qpsolvers

    return tuple(sorted(qpsolvers.available_solvers))


def _pip_package(solver: str) -> str:
    """The pip requirement qpsolvers declares for ``solver`` (its extra), else ``qpsolvers[<solver>]``."""
    try:
        requires = importlib.metadata.requires("qpsolvers") or []
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - qpsolvers is a dependency
        requires = []
    pkgs = [
        re.split(r"[\s;<>=!~\[]", req.strip(), maxsplit=1)[0]
        for req in requires
        if re.search(rf"extra\s*==\s*['\"]{re.escape(solver)}['\"]", req)
    ]
    if pkgs:
        return f"{' '.join(pkgs)} (or qpsolvers[{solver}])"
    return f"qpsolvers[{solver}]"


def available_backends() -> tuple[str, ...]:
    """Names accepted by :func:`make_backend` that can run on this installation.

    The persistent ``"daqp"``, ``"osqp"`` and ``"boxqp"`` first, then ``"qpsolvers/<name>"``
    for each solver qpsolvers finds installed.
    """
    return _PERSISTENT + tuple(_QPSOLVERS_PREFIX + s for s in _qpsolvers_installed())


def make_backend(name: str, n: int, options: Mapping[str, Any] | None = None) -> QPBackend:
    """Build the backend ``name`` for QPs with ``n`` variables.

    Args:
        name: ``"daqp"``, ``"osqp"``, ``"boxqp"`` (persistent workspaces), ``"qpsolvers/<solver>"``
            or the bare name of any other solver qpsolvers knows.
        n: Number of variables.
        options: Solver settings passed to the backend (names are the solver's own).

    Raises:
        ConfigError: unknown name (lists the available backends) or a qpsolvers
            solver that is not installed (names the pip package to install).
    """
    if not isinstance(name, str):
        raise ConfigError("backend", name, f"expected a backend name; available: {list(available_backends())}")
    if name == "daqp":
        return DaqpBackend(n, options)
    if name == "osqp":
        return OsqpBackend(n, options)
    if name == "boxqp":
        return BoxQPBackend(n, options)
    solver = name[len(_QPSOLVERS_PREFIX) :] if name.startswith(_QPSOLVERS_PREFIX) else name
    if solver in _qpsolvers_installed():
        return QpsolversBackend(n, solver, options)
    if solver in _qpsolvers_known():
        raise ConfigError(
            "backend",
            name,
            f"qpsolvers knows solver {solver!r} but it is not installed; pip install {_pip_package(solver)}",
        )
    raise ConfigError("backend", name, f"unknown QP backend; available: {list(available_backends())}")
