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

State: the limits of one robot as one :func:`limits_dtype` record (per-joint
fields of shape (nv,), the tool-tip cap and 1/dt), built once by
:class:`CommandLimiter` (:attr:`CommandLimiter.record`) and never changed; the
supervisor copies it into its tick record. The compiled kernels
(:func:`hard_window`, :func:`window`, :func:`limit`, :func:`stop`) take that
record and report what they changed as :class:`LimitFlag` / :class:`WindowFlag` bits.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ._numeric import mn, mx
from .params import SafetyLimits

__all__ = [
    "CAP_SHRINK",
    "DESCRIPTIONS",
    "REPORTS",
    "CommandLimiter",
    "LimitFlag",
    "LimitReport",
    "WindowFlag",
    "hard_window",
    "limit",
    "limits_dtype",
    "stop",
    "window",
]

#: Scale applied to a Cartesian-capped command so rounding never leaves it above the cap.
CAP_SHRINK = 1.0 - 1e-12


class LimitFlag(IntEnum):
    """What :func:`limit` changed (bits; the fields of :class:`LimitReport`)."""

    CLIPPED = 1  # some joint moved to the edge of its window
    CARTESIAN = 2  # the tool-tip speed cap was active
    RELAXED = 4  # the acceleration window was left for the hard limits
    BRAKING = 8  # some joint's window was narrowed by braking


class WindowFlag(IntEnum):
    """What :func:`window` found (bits)."""

    DISJOINT = 1  # hard and acceleration windows disjoint for some joint
    BRAKING = 2  # braking narrowed some joint's hard window


@functools.cache
def limits_dtype(nv: int) -> np.dtype[Any]:
    """The limits record of a robot with ``nv`` joints (the same dtype object for the same nv)."""
    return np.dtype(
        [
            ("v", np.float64, (nv,)),  # velocity cap per joint [unit/s]
            ("a_dt", np.float64, (nv,)),  # acceleration limit * dt: the largest change per tick [unit/s]
            ("two_b", np.float64, (nv,)),  # 2 * braking deceleration [unit/s^2]
            ("stop_dv", np.float64, (nv,)),  # stop deceleration * dt [unit/s] (inf: immediate stop)
            ("q_lower", np.float64, (nv,)),  # position limits [unit]
            ("q_upper", np.float64, (nv,)),
            ("free_lo", np.float64, (nv,)),  # the braking-free zone [free_lo, free_hi]: there H = [-v, v] [unit]
            ("free_hi", np.float64, (nv,)),
            ("inv_dt", np.float64),  # 1 / dt [1/s]
            ("tip_c2", np.float64),  # tool-tip speed cap squared [m^2/s^2]
            ("tip_c", np.float64),  # tool-tip speed cap [m/s]
        ],
        align=True,
    )


@njit
def hard_window(L: Any, q: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> bool:
    """Velocity caps with braking before the position limits into (lo, hi); True outside the braking zone.

    ``L`` is the :func:`limits_dtype` record, ``q`` the measured positions [unit].
    """
    nv = q.shape[0]
    vv, free_lo, free_hi = L["v"], L["free_lo"], L["free_hi"]
    q_lo, q_hi, two_b, inv_dt = L["q_lower"], L["q_upper"], L["two_b"], L["inv_dt"]
    free = True
    for i in range(nv):
        v = q[i]
        if not (free_lo[i] <= v <= free_hi[i]):
            free = False
            break
    if free:
        for i in range(nv):
            lo[i] = -vv[i]
            hi[i] = vv[i]
        return True
    for i in range(nv):
        v = vv[i]
        d_up = q_hi[i] - q[i]
        if d_up < 0.0:
            d_up = 0.0
        d_lo = q[i] - q_lo[i]
        if d_lo < 0.0:
            d_lo = 0.0
        up = mn(v, mn(math.sqrt(two_b[i] * d_up), d_up * inv_dt))
        dn = mn(v, mn(math.sqrt(two_b[i] * d_lo), d_lo * inv_dt))
        lo[i] = -dn
        hi[i] = up
    return False


@njit
def window(
    L: Any, q: NDArray[np.float64], dq_prev: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]
) -> int:
    """The command window W = H intersect A into (lo, hi) (H wins when disjoint); :class:`WindowFlag` bits."""
    free = hard_window(L, q, lo, hi)
    vv, a_dt = L["v"], L["a_dt"]
    disjoint = False
    braking = False
    for i in range(q.shape[0]):
        lo_h = lo[i]
        hi_h = hi[i]
        v = vv[i]
        lo_a = dq_prev[i] - a_dt[i]
        hi_a = dq_prev[i] + a_dt[i]
        lo[i] = mx(lo_h, mn(lo_a, hi_h))
        hi[i] = mn(hi_h, mx(hi_a, lo_h))
        if not free:
            if hi_h < lo_a or lo_h > hi_a:
                disjoint = True
            if hi_h < v or lo_h > -v:
                braking = True
    return (WindowFlag.DISJOINT if disjoint else 0) | (WindowFlag.BRAKING if braking else 0)


@njit
def _jv(J: NDArray[np.float64], x: NDArray[np.float64]) -> tuple[float, float, float]:
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for j in range(x.shape[0]):
        v0 += J[0, j] * x[j]
        v1 += J[1, j] * x[j]
        v2 += J[2, j] * x[j]
    return v0, v1, v2


@njit
def limit(
    L: Any,
    dq_des: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    J: NDArray[np.float64],
    wflags: int,
    out: NDArray[np.float64],
) -> int:
    """Limit dq_des to the window (lo, hi) and the tool-tip cap of ``L`` into ``out``; :class:`LimitFlag` bits.

    ``J`` is the Jacobian (its first three rows, the linear part, are used);
    ``wflags`` the :class:`WindowFlag` bits of the window. A command inside
    every limit comes out bit for bit (flags 0).
    """
    c2, c = L["tip_c2"], L["tip_c"]
    nv = dq_des.shape[0]
    clipped = False
    for i in range(nv):
        x = dq_des[i]
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        out[i] = x
        if x != dq_des[i]:
            clipped = True
    disjoint = (wflags & WindowFlag.DISJOINT) != 0
    brk = LimitFlag.BRAKING if (wflags & WindowFlag.BRAKING) != 0 else 0
    base = (LimitFlag.CLIPPED if clipped else 0) | (LimitFlag.RELAXED if disjoint else 0)
    v0, v1, v2 = _jv(J, out)
    if v0 * v0 + v1 * v1 + v2 * v2 <= c2:
        return base | brk if base != 0 else 0
    a0 = 0.0
    a1 = 0.0
    a2_ = 0.0
    for j in range(nv):  # the anchor: the smallest command in the window, clip(0, lo, hi)
        a = 0.0
        if a < lo[j]:
            a = lo[j]
        if a > hi[j]:
            a = hi[j]
        a0 += J[0, j] * a
        a1 += J[1, j] * a
        a2_ += J[2, j] * a
    ca = a0 * a0 + a1 * a1 + a2_ * a2_
    if ca <= c2:
        w0 = v0 - a0
        w1 = v1 - a1
        w2 = v2 - a2_
        aa = w0 * w0 + w1 * w1 + w2 * w2
        b = a0 * w0 + a1 * w1 + a2_ * w2
        cc = ca - c2
        s = (-b + math.sqrt(max(b * b - aa * cc, 0.0))) / aa if aa > 0 else 0.0
        s = min(max(s, 0.0), 1.0) * CAP_SHRINK
        for j in range(nv):
            a = 0.0
            if a < lo[j]:
                a = lo[j]
            if a > hi[j]:
                a = hi[j]
            out[j] = a + s * (out[j] - a)
        return base | LimitFlag.CARTESIAN | brk
    f = c / math.sqrt(ca) * CAP_SHRINK
    for j in range(nv):
        a = 0.0
        if a < lo[j]:
            a = lo[j]
        if a > hi[j]:
            a = hi[j]
        out[j] = a * f
    return base | LimitFlag.CARTESIAN | LimitFlag.RELAXED | brk


@njit
def stop(
    L: Any,
    dq_prev: NDArray[np.float64],
    q: NDArray[np.float64],
    has_q: bool,
    J: NDArray[np.float64],
    has_J: bool,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """The command of a stopping tick into ``out`` (see :meth:`CommandLimiter.stop`); lo, hi are scratch."""
    stop_dv = L["stop_dv"]
    nv = dq_prev.shape[0]
    s = 0.0
    moving = False
    for i in range(nv):
        m = abs(dq_prev[i])
        if m > 0:
            moving = True
            r = 1.0 - stop_dv[i] / m  # an infinite deceleration gives 0
            if r < 0.0:
                r = 0.0
            if r > s:
                s = r
    if not has_q or not moving or s <= 0.0:
        for i in range(nv):
            out[i] = 0.0
        return
    hard_window(L, q, lo, hi)
    for i in range(nv):
        x = dq_prev[i] * s
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        out[i] = x
    if has_J:
        v0, v1, v2 = _jv(J, out)
        s2 = v0 * v0 + v1 * v1 + v2 * v2
        if s2 > L["tip_c2"]:
            f = L["tip_c"] / math.sqrt(s2) * CAP_SHRINK
            for i in range(nv):
                out[i] = out[i] * f


@njit
def _hard_window_row(LR: Any, q: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> bool:
    return hard_window(LR[0], q, lo, hi)


@njit
def _window_row(
    LR: Any, q: NDArray[np.float64], dq_prev: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]
) -> int:
    return window(LR[0], q, dq_prev, lo, hi)


@njit
def _limit_row(
    LR: Any,
    dq_des: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    J: NDArray[np.float64],
    wflags: int,
    out: NDArray[np.float64],
) -> int:
    return limit(LR[0], dq_des, lo, hi, J, wflags, out)


@njit
def _stop_row(
    LR: Any,
    dq_prev: NDArray[np.float64],
    q: NDArray[np.float64],
    has_q: bool,
    J: NDArray[np.float64],
    has_J: bool,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    stop(LR[0], dq_prev, q, has_q, J, has_J, lo, hi, out)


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


#: The report of each combination of the :class:`LimitFlag` bits (made once, shared).
REPORTS: tuple[LimitReport, ...] = tuple(
    LimitReport(
        clipped=bool(f & LimitFlag.CLIPPED),
        cartesian_scaled=bool(f & LimitFlag.CARTESIAN),
        acceleration_relaxed=bool(f & LimitFlag.RELAXED),
        braking=bool(f & LimitFlag.BRAKING),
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

    The arithmetic is in the compiled kernels of this module on the limits
    record built here (:attr:`record`); the supervisor's tick calls the same kernels.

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
        #: The kernels' record: a 1-element :func:`limits_dtype` array (read-only; the limits never change).
        self.record = np.zeros(1, dtype=limits_dtype(limits.nv))
        L = self.record[0]
        L["v"] = self._v
        L["a_dt"] = self._a_dt
        L["two_b"] = two_b
        L["stop_dv"] = np.asarray(limits.stop_deceleration) * limits.dt
        L["q_lower"] = lo_q
        L["q_upper"] = hi_q
        L["free_lo"] = lo_q + zone
        L["free_hi"] = hi_q - zone
        L["inv_dt"] = 1.0 / limits.dt
        L["tip_c2"] = self._c**2
        L["tip_c"] = self._c
        self.record.flags.writeable = False
        self._zero3 = np.zeros((3, limits.nv))
        self._zero3.flags.writeable = False

    # -- windows ------------------------------------------------------------------
    def hard_window(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Velocity caps with braking before the position limits: (lower, upper) [unit/s]."""
        lo = np.empty(self.limits.nv)
        hi = np.empty(self.limits.nv)
        _hard_window_row(self.record, _f64(q), lo, hi)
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
        w = _window_row(self.record, _f64(q), _f64(dq_prev), lo, hi)
        return lo, hi, bool(w & WindowFlag.DISJOINT)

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
        nv = self.limits.nv
        lo, hi = np.empty(nv), np.empty(nv)
        w = _window_row(self.record, _f64(q), _f64(dq_prev), lo, hi)
        if window is not None:
            lo, hi = _f64(window[0]), _f64(window[1])
            if disjoint is not None:
                w = (w & WindowFlag.BRAKING) | (WindowFlag.DISJOINT if disjoint else 0)
        out = np.empty(nv)
        f = _limit_row(self.record, _f64(dq_des), lo, hi, _f64(J_lin), w, out)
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
        nv = self.limits.nv
        out = np.empty(nv)
        lo, hi = np.empty(nv), np.empty(nv)
        _stop_row(
            self.record,
            _f64(dq_prev),
            lo if q is None else _f64(q),
            q is not None,
            self._zero3 if J_lin is None else _f64(J_lin),
            J_lin is not None,
            lo,
            hi,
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
