"""Joint position and velocity limits as box bounds on the joint velocity dq.

The admittance QP has only box constraints ``lower <= dq <= upper`` (one pair
per velocity coordinate). They are the intersection of

* the **velocity limits** ``-v_max <= dq <= v_max`` [m/s or rad/s];
* the **position limits** for one control period ``dt`` [s]: the next
  configuration ``q + dq * dt`` must stay within ``[q_lower, q_upper]``, i.e.
  ``(q_lower - q) / dt <= dq <= (q_upper - q) / dt``;
* optional **extra bounds** ``dq_lower <= dq <= dq_upper`` from the caller (the
  safety layer passes its acceleration or braking window here).

Rule when ``q`` is already outside its position limits (after a disturbance,
an override or numerical drift): the position bounds never exclude zero.
Per joint, the position-derived upper bound is ``max((q_upper - q) / dt, 0)``
and the lower bound ``min((q_lower - q) / dt, 0)``. A joint beyond its upper
limit may therefore stand still or move back in (at up to its velocity
limit), but never move further out, and no jump back into range is ever
demanded. Velocity limits are symmetric and positive, so the joint box always
contains zero.

Rule when the extra bounds make the box empty (``lower > upper`` for some
joint, e.g. an acceleration window that does not reach the joint box): there
is no admissible dq, and :class:`~forcectl.errors.SolverError` is raised with
status ``"infeasible"`` and a constraint set that names the joint and both
windows. The controller turns that error into zero velocity for the tick.

Joints without a scalar position coordinate (continuous, spherical or
free-flyer joints, where ``nq != nv`` for the joint) get no position bound;
their velocity limits still apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from ..errors import InputError, ModelError, SolverError
from ._qp import bounds_kernel

__all__ = ["JointLimits"]

_BOUNDS_SET = "joint bounds"


def _readonly(x: ArrayLike) -> NDArray[np.float64]:
    arr = np.array(x, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


def check_extra_bound(signal: str, value: ArrayLike, size: int, forbidden: float) -> NDArray[np.float64]:
    """An extra bound vector: finite or the harmless infinity (-inf for lower, +inf for upper)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(signal, f"cannot convert to a float array ({exc})") from None
    if arr.shape != (size,):
        raise InputError(signal, f"expected shape ({size},)", value=arr.shape)
    bad = np.isnan(arr) | (arr == forbidden)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(signal, "NaN or an infinity that excludes every velocity", element=i, value=float(arr[i]))
    return arr


@dataclass(frozen=True, eq=False)
class JointLimits:
    """Per-joint position and velocity limits in velocity-coordinate order.

    Attributes:
        names: Joint name of each velocity coordinate.
        q_lower: Lower position limit [m or rad], (nv,); -inf where unbounded.
        q_upper: Upper position limit [m or rad], (nv,); +inf where unbounded.
        velocity: Velocity limit v_max > 0 [m/s or rad/s], (nv,).
        q_index: For each velocity coordinate, the index of its position
            coordinate in q, or -1 when the joint has no scalar position
            (then the position bounds are infinite).
        nq: Size of the configuration vector q.
        q_index_float: ``q_index`` as float64 (read-only), the form the compiled
            bound kernels take (derived, not an argument).
    """

    names: tuple[str, ...]
    q_lower: NDArray[np.float64]
    q_upper: NDArray[np.float64]
    velocity: NDArray[np.float64]
    q_index: NDArray[np.intp]
    nq: int
    _identity: bool = field(init=False, repr=False)
    _gather: NDArray[np.intp] = field(init=False, repr=False)
    q_index_float: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        nv = len(self.names)
        lo = _readonly(self.q_lower)
        hi = _readonly(self.q_upper)
        vel = _readonly(self.velocity)
        idx = np.array(self.q_index, dtype=np.intp, copy=True)
        for name, arr in (("q_lower", lo), ("q_upper", hi), ("velocity_limits", vel), ("q_index", idx)):
            if arr.shape != (nv,):
                raise ModelError("limits", f"{name} has shape {arr.shape}, expected ({nv},) for joints {self.names}")
        for i, n in enumerate(self.names):
            if math.isnan(lo[i]) or math.isnan(hi[i]) or lo[i] > hi[i]:
                raise ModelError("limits", f"joint {n!r}: position limits [{lo[i]}, {hi[i]}] need lower <= upper")
            if not (math.isfinite(vel[i]) and vel[i] > 0):
                raise ModelError(
                    "limits", f"joint {n!r}: velocity limit {vel[i]} must be finite and > 0 (pass velocity_limits=)"
                )
            if idx[i] >= self.nq or idx[i] < -1:
                raise ModelError("limits", f"joint {n!r}: q index {idx[i]} outside [-1, {self.nq})")
            if idx[i] < 0 and (math.isfinite(lo[i]) or math.isfinite(hi[i])):
                raise ModelError("limits", f"joint {n!r} has no scalar position; its position limits must be infinite")
        idx.setflags(write=False)
        object.__setattr__(self, "q_lower", lo)
        object.__setattr__(self, "q_upper", hi)
        object.__setattr__(self, "velocity", vel)
        object.__setattr__(self, "q_index", idx)
        object.__setattr__(self, "_identity", self.nq == nv and bool(np.all(idx == np.arange(nv))))
        object.__setattr__(self, "_gather", np.where(idx >= 0, idx, 0))
        q_index_f = idx.astype(np.float64)  # the kernels take one float dtype
        q_index_f.setflags(write=False)
        object.__setattr__(self, "q_index_float", q_index_f)

    @property
    def nv(self) -> int:
        """Number of velocity coordinates."""
        return len(self.names)

    def joint_positions(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Scalar joint positions in velocity order (0 where the joint has none)."""
        if self._identity:
            return q
        out = q[self._gather]
        out[self.q_index < 0] = 0.0
        return out

    def bounds(
        self,
        q: ArrayLike,
        dt: float,
        *,
        dq_lower: ArrayLike | None = None,
        dq_upper: ArrayLike | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Box bounds ``lower <= dq <= upper`` [m/s or rad/s] for one control period.

        ``upper = min(v_max, max((q_upper - q) / dt, 0), dq_upper)`` and
        ``lower = max(-v_max, min((q_lower - q) / dt, 0), dq_lower)``; see the
        module docstring for the out-of-range and empty-box rules.

        Args:
            q: Configuration (nq,).
            dt: Control period [s], > 0.
            dq_lower: Extra lower bounds (nv,), -inf allowed, or None.
            dq_upper: Extra upper bounds (nv,), +inf allowed, or None.

        Returns:
            (lower, upper), two new (nv,) arrays.

        Raises:
            InputError: q, dq_lower or dq_upper malformed (names the signal).
            ConfigError: dt not finite or not > 0.
            SolverError: the extra bounds make the box empty for some joint.
        """
        qv = as_finite_vector("q", q, self.nq)
        dt_s = check_positive("dt", dt)
        lo = np.empty(self.nv)
        hi = np.empty(self.nv)
        xl = None if dq_lower is None else check_extra_bound("dq_lower", dq_lower, self.nv, math.inf)
        xu = None if dq_upper is None else check_extra_bound("dq_upper", dq_upper, self.nv, -math.inf)
        self.bounds_into(qv, self.scale(dt_s), xl, xu, np.empty((2, self.nv)), lo, hi)
        return lo, hi

    @staticmethod
    def scale(dt: float) -> NDArray[np.float64]:
        """The (2, 1) column ``[[1/dt], [-1/dt]]`` [1/s] that :meth:`bounds_into` takes."""
        return np.array([[1.0 / dt], [-1.0 / dt]])

    def bounds_into(
        self,
        q: NDArray[np.float64],
        scale: NDArray[np.float64],
        dq_lower: NDArray[np.float64] | None,
        dq_upper: NDArray[np.float64] | None,
        work: NDArray[np.float64],
        lower: NDArray[np.float64],
        upper: NDArray[np.float64],
    ) -> None:
        """Hot-path form of :meth:`bounds`: validated inputs, results written into ``lower``/``upper``.

        ``scale`` is :meth:`scale` of dt, ``work`` a (2, nv) scratch array owned by
        the caller (kept for compatibility; the compiled kernel needs no scratch).
        No validation is done here. One implementation with the solver's hot path
        (:func:`forcectl.admittance._qp.bounds_kernel`).
        """
        bad = bounds_kernel(
            q,
            self.q_upper,
            self.q_lower,
            self.velocity,
            self.q_index_float,
            float(scale[0, 0]),
            float(scale[1, 0]),
            dq_lower,
            dq_upper,
            lower,
            upper,
        )
        if bad >= 0:
            raise self.empty_box_error(bad, lower, upper)

    def empty_box_error(
        self, i: int, lower: NDArray[np.float64], upper: NDArray[np.float64], backend: str = "bounds"
    ) -> SolverError:
        """The error of a box that the extra bounds make empty at joint ``i`` (naming the joint and the interval).

        Args:
            i: The joint index (``lower[i] > upper[i]``).
            lower: The box's lower bounds (nv,) [m/s or rad/s].
            upper: The box's upper bounds (nv,) [m/s or rad/s].
            backend: The solver reported in the error (``"bounds"`` for the box alone).
        """
        return SolverError(
            backend,
            "infeasible",
            f"{_BOUNDS_SET} with extra bounds dq_lower/dq_upper: empty at joint {self.names[i]!r} "
            f"(joint box ∩ extra window gives [{lower[i]:.6g}, {upper[i]:.6g}])",
        )

    def violation(self, q: ArrayLike, dq: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Per-joint amount [m/s or rad/s] by which ``dq`` leaves the box of :meth:`bounds` (0 inside)."""
        lo, hi = self.bounds(q, dt)
        d = as_finite_vector("dq", dq, self.nv)
        return np.maximum(np.maximum(lo - d, d - hi), 0.0)
