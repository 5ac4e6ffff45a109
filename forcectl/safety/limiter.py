r"""Command limiter: the last word on every joint velocity command.

Per joint i, with v the velocity cap, a the acceleration limit, b the braking
deceleration, dt the control period, q the measured position and dq_prev the
previous command:

.. math::

    d^+ = \max(q^+ - q, 0),\quad d^- = \max(q - q^-, 0)

    \text{hard window } H = [\,-\min(v, \sqrt{2 b d^-}, d^-/dt),\;
                               \min(v, \sqrt{2 b d^+}, d^+/dt)\,]

    \text{acceleration window } A = [dq_{prev} - a\,dt,\; dq_{prev} + a\,dt]

The command window is W = H \cap A. H always contains 0 (so a stop is always
allowed); if A misses H (the measured state jumped), H wins and the point of H
nearest to A is used: position and speed safety take precedence over
smoothness. The braking term makes the allowed speed towards a limit fall to
zero at the limit and never lets one tick of motion cross it
(q + dq * dt <= q^+).

Then the tool-tip speed cap |J_v dq| <= c: the clipped command x = clip(dq_des, W)
is kept if it satisfies the cap; otherwise the result is the point of the
segment from the anchor p = clip(0, W) (the smallest command in W) to x where
|J_v dq| = c. If even p exceeds c, p is scaled down to the cap (leaving A; the
tick is flagged ``acceleration_relaxed``).

A command inside every limit comes out unchanged (bit for bit).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from . import _kernels as K
from .params import SafetyLimits

__all__ = ["CommandLimiter", "LimitReport"]

# Scale applied to a Cartesian-capped command so rounding never leaves it above the cap.
_CAP_SHRINK = K.CAP_SHRINK


@dataclass(frozen=True)
class LimitReport:
    """What the limiter changed on one tick.

    Attributes:
        clipped: Some joint was moved to the edge of its window.
        cartesian_scaled: The tool-tip speed cap was active.
        acceleration_relaxed: The acceleration window may have been left for the
            hard limits (position/velocity/Cartesian) to hold: the braking window
            and the acceleration window were disjoint (the measured state jumped),
            or the tool-tip cap was out of reach within the acceleration window.
        braking: Some joint's window was narrowed by braking before a position limit.
    """

    clipped: bool = False
    cartesian_scaled: bool = False
    acceleration_relaxed: bool = False
    braking: bool = False

    @property
    def unchanged(self) -> bool:
        """True when the command passed through untouched."""
        return not (self.clipped or self.cartesian_scaled or self.acceleration_relaxed)


#: The report of each combination of the kernel's ``LIM_*`` flags (made once, shared).
REPORTS: tuple[LimitReport, ...] = tuple(
    LimitReport(
        clipped=bool(f & K.LIM_CLIPPED),
        cartesian_scaled=bool(f & K.LIM_CARTESIAN),
        acceleration_relaxed=bool(f & K.LIM_RELAXED),
        braking=bool(f & K.LIM_BRAKING),
    )
    for f in range(16)
)
_PASS = REPORTS[0]


def _describe(rep: LimitReport) -> str:
    parts = []
    if rep.clipped:
        parts.append("joint window" + (" (braking)" if rep.braking else ""))
    if rep.cartesian_scaled:
        parts.append("tool-tip speed cap")
    if rep.acceleration_relaxed:
        parts.append("acceleration relaxed for the hard limits")
    return "limited: " + ", ".join(parts)


#: The report text of each combination of the flags ("" when the command passed unchanged).
DESCRIPTIONS: tuple[str, ...] = tuple("" if r.unchanged else _describe(r) for r in REPORTS)


def _f64(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(x, dtype=np.float64)


class CommandLimiter:
    """Enforces velocity, acceleration, braking and tool-tip speed limits on joint commands.

    The arithmetic is in compiled kernels (:mod:`forcectl.safety._kernels`:
    ``hard_window``, ``window``, ``limit``, ``stop``) on the constants prepared
    here (``C``, ``K``); the supervisor's tick calls the same kernels.

    Args:
        limits: The resolved limits (see :meth:`SafetyParams.resolve`).
    """

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self._v = np.asarray(limits.velocity)
        self._a_dt = np.asarray(limits.acceleration) * limits.dt
        self._c = limits.cartesian_speed
        two_b = 2.0 * np.asarray(limits.braking)
        lo_q = np.asarray(limits.q_lower)
        hi_q = np.asarray(limits.q_upper)
        # outside the braking zone the hard window is just +-v: the zone where sqrt(2 b d) >= v and d / dt >= v
        zone = np.maximum(self._v**2 / np.where(two_b > 0, two_b, np.inf), self._v * limits.dt)
        C = np.empty((8, limits.nv))
        C[K.C_V] = self._v
        C[K.C_ADT] = self._a_dt
        C[K.C_TWO_B] = two_b
        C[K.C_DDT] = np.asarray(limits.stop_deceleration) * limits.dt
        C[K.C_LO_Q] = lo_q
        C[K.C_HI_Q] = hi_q
        C[K.C_FREE_LO] = lo_q + zone
        C[K.C_FREE_HI] = hi_q - zone
        C.flags.writeable = False
        self.C = C
        self.K = np.array([1.0 / limits.dt, self._c**2, self._c])
        self.K.flags.writeable = False
        self._lo = np.empty(limits.nv)  # scratch
        self._hi = np.empty(limits.nv)
        self._zero3 = np.zeros((3, limits.nv))

    # -- windows ------------------------------------------------------------------
    def hard_window(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Velocity caps with braking before the position limits: (lower, upper) [unit/s]."""
        lo = np.empty(self.limits.nv)
        hi = np.empty(self.limits.nv)
        K.hard_window(_f64(q), self.C, float(self.K[K.K_INV_DT]), lo, hi)
        return lo, hi

    def window(
        self, q: NDArray[np.float64], dq_prev: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The command window W = H intersect A (H wins when they are disjoint): (lower, upper).

        This is the per-joint box to hand to the admittance QP
        (``AdmittanceSolver.solve(..., dq_lower=lo, dq_upper=hi)``).
        """
        lo, hi, _ = self.window_info(q, dq_prev)
        return lo, hi

    def window_info(
        self, q: NDArray[np.float64], dq_prev: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
        """:meth:`window` and whether H and A were disjoint for some joint (acceleration relaxed)."""
        lo = np.empty(self.limits.nv)
        hi = np.empty(self.limits.nv)
        w = K.window(_f64(q), _f64(dq_prev), self.C, float(self.K[K.K_INV_DT]), lo, hi)
        return lo, hi, bool(w & K.WIN_DISJOINT)

    # -- limiting -------------------------------------------------------------
    def limit(
        self,
        dq_des: NDArray[np.float64],
        q: NDArray[np.float64],
        dq_prev: NDArray[np.float64],
        J_lin: NDArray[np.float64],
        window: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
        disjoint: bool | None = None,
    ) -> tuple[NDArray[np.float64], LimitReport]:
        """Limit a desired command (all inputs finite, validated by the caller).

        Args:
            dq_des: Desired joint velocity (nv,) [unit/s].
            q: Measured joint positions (nv,) [unit].
            dq_prev: Previous command (nv,) [unit/s].
            J_lin: Linear rows of the tool-tip Jacobian (3, nv) [m/unit] (or the
                whole (6, nv) Jacobian: its first three rows are used).
            window: The precomputed :meth:`window` for (q, dq_prev) (e.g. the one the QP
                was given): its bounds are used as they are; the braking flags are
                recomputed from (q, dq_prev), a few floating-point operations.
            disjoint: The flag of :meth:`window_info` for that window (computed when None).

        Returns:
            (dq, report): dq satisfies the hard window and the tool-tip cap on
            every call, and the acceleration window unless
            ``report.acceleration_relaxed``.
        """
        w = K.window(_f64(q), _f64(dq_prev), self.C, float(self.K[K.K_INV_DT]), self._lo, self._hi)
        if window is None:
            lo, hi = self._lo, self._hi
        else:
            lo, hi = _f64(window[0]), _f64(window[1])
            if disjoint is not None:
                w = (w & K.WIN_BRAKING) | (K.WIN_DISJOINT if disjoint else 0)
        out = np.empty(self.limits.nv)
        f = K.limit(_f64(dq_des), lo, hi, _f64(J_lin), float(self.K[K.K_C2]), self._c, w, out)
        return out, REPORTS[f]

    def stop(
        self,
        dq_prev: NDArray[np.float64],
        q: NDArray[np.float64] | None = None,
        J_lin: NDArray[np.float64] | None = None,
    ) -> NDArray[np.float64]:
        r"""The command of a stopping tick: towards zero along the same path, at the stop deceleration.

        With an infinite stop deceleration (the default) this is exactly zero.
        Otherwise the previous command is scaled by one common factor

        .. math:: s = \max_i \max(1 - d_i\,dt / |dq_i|, 0)

        the largest one for which no joint slows faster than its stop
        deceleration d_i: the tool keeps its direction, every joint reaches zero
        at the same tick, after max_i |dq_i| / d_i, and the limiting joint
        decelerates at exactly d_i. The result is clipped to the hard window and
        scaled under the tool-tip cap (when J_lin is known). Without q the
        command is zero.
        """
        out = np.empty(self.limits.nv)
        K.stop(
            _f64(dq_prev),
            self._lo if q is None else _f64(q),
            q is not None,
            self._zero3 if J_lin is None else _f64(J_lin),
            J_lin is not None,
            self.C,
            self.K,
            self._lo,
            self._hi,
            out,
        )
        return out

    # -- checks (used by tests and the supervisor's post-check) ---------------------
    def violations(
        self,
        dq: NDArray[np.float64],
        q: NDArray[np.float64],
        dq_prev: NDArray[np.float64] | None,
        J_lin: NDArray[np.float64] | None,
        rtol: float = 1e-9,
    ) -> list[str]:
        """Names of the limits ``dq`` breaks at state (q, dq_prev), relative tolerance ``rtol``.

        One of "velocity", "braking", "acceleration" (only if dq_prev is given)
        and "cartesian" (only if J_lin is given) per limit broken.
        """
        out = []
        tol = rtol * (1.0 + self._v)
        if np.any(np.abs(dq) > self._v + tol):
            out.append("velocity")
        lo_h, hi_h = self.hard_window(q)
        if np.any(dq > hi_h + tol) or np.any(dq < lo_h - tol):
            out.append("braking")
        if dq_prev is not None and np.any(np.abs(dq - dq_prev) > self._a_dt + tol):
            out.append("acceleration")
        if J_lin is not None:
            v = J_lin @ dq
            if float(np.sqrt(v @ v)) > self._c * (1.0 + rtol):
                out.append("cartesian")
        return out
