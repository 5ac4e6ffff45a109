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

from .params import SafetyLimits

__all__ = ["CommandLimiter", "LimitReport"]

# Scale applied to a Cartesian-capped command so rounding never leaves it above the cap.
_CAP_SHRINK = 1.0 - 1e-12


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


_PASS = LimitReport()


class CommandLimiter:
    """Enforces velocity, acceleration, braking and tool-tip speed limits on joint commands.

    Args:
        limits: The resolved limits (see :meth:`SafetyParams.resolve`).
    """

    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self._v = np.asarray(limits.velocity)
        self._a_dt = np.asarray(limits.acceleration) * limits.dt
        self._two_b = 2.0 * np.asarray(limits.braking)
        self._d_dt = np.asarray(limits.stop_deceleration) * limits.dt
        self._lo_q = np.asarray(limits.q_lower)
        self._hi_q = np.asarray(limits.q_upper)
        self._inv_dt = 1.0 / limits.dt
        self._c2 = limits.cartesian_speed**2
        self._c = limits.cartesian_speed
        self._zero = np.zeros(limits.nv)
        # outside the braking zone the hard window is just +-v: the zone where sqrt(2 b d) >= v and d / dt >= v
        zone = np.maximum(self._v**2 / np.where(self._two_b > 0, self._two_b, np.inf), self._v * limits.dt)
        self._free_lo: list[float] = (self._lo_q + zone).tolist()
        self._free_hi: list[float] = (self._hi_q - zone).tolist()
        self._neg_v = -self._v
        self._neg_v.flags.writeable = False

    # -- windows ------------------------------------------------------------------
    def hard_window(self, q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Velocity caps with braking before the position limits: (lower, upper) [unit/s].

        The returned arrays may be shared and read-only; do not modify them.
        """
        for v, a, b in zip(q.tolist(), self._free_lo, self._free_hi, strict=True):
            if not a <= v <= b:
                break
        else:
            return self._neg_v, self._v
        d_up = np.maximum(self._hi_q - q, 0.0)
        d_lo = np.maximum(q - self._lo_q, 0.0)
        up = np.minimum(self._v, np.minimum(np.sqrt(self._two_b * d_up), d_up * self._inv_dt))
        lo = np.minimum(self._v, np.minimum(np.sqrt(self._two_b * d_lo), d_lo * self._inv_dt))
        return -lo, up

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
        lo_h, hi_h = self.hard_window(q)
        lo_a = dq_prev - self._a_dt
        hi_a = dq_prev + self._a_dt
        lo = np.maximum(lo_h, np.minimum(lo_a, hi_h))
        hi = np.minimum(hi_h, np.maximum(hi_a, lo_h))
        if hi_h is self._v:  # outside the braking zone: |dq_prev| <= v, so A always meets H
            return lo, hi, False
        return lo, hi, bool(np.any(hi_h < lo_a) or np.any(lo_h > hi_a))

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
            J_lin: Linear rows of the tool-tip Jacobian (3, nv) [m/unit].
            window: The precomputed :meth:`window` for (q, dq_prev), to save work.
            disjoint: The flag of :meth:`window_info` for that window (computed when None).

        Returns:
            (dq, report): dq satisfies the hard window and the tool-tip cap on
            every call, and the acceleration window unless
            ``report.acceleration_relaxed``.
        """
        if window is None:
            lo, hi, disjoint = self.window_info(q, dq_prev)
        else:
            lo, hi = window
            if disjoint is None:
                disjoint = self.window_info(q, dq_prev)[2]
        x = np.minimum(np.maximum(dq_des, lo), hi)
        clipped = x.tolist() != dq_des.tolist()
        v = J_lin @ x
        if float(v @ v) <= self._c2:
            if not clipped and not disjoint:
                return x, _PASS
            return x, LimitReport(clipped=clipped, acceleration_relaxed=disjoint, braking=self._braking_active(q))
        anchor = np.minimum(np.maximum(self._zero, lo), hi)
        va = J_lin @ anchor
        ca = float(va @ va)
        if ca <= self._c2:
            w = v - va
            a2 = float(w @ w)
            b = float(va @ w)
            c = ca - self._c2
            s = (-b + np.sqrt(max(b * b - a2 * c, 0.0))) / a2 if a2 > 0 else 0.0
            s = min(max(s, 0.0), 1.0) * _CAP_SHRINK
            out = anchor + s * (x - anchor)
            return out, LimitReport(
                clipped=clipped, cartesian_scaled=True, acceleration_relaxed=disjoint, braking=self._braking_active(q)
            )
        out = anchor * (self._c / np.sqrt(ca) * _CAP_SHRINK)
        return out, LimitReport(
            clipped=clipped, cartesian_scaled=True, acceleration_relaxed=True, braking=self._braking_active(q)
        )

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
        if q is None or not np.any(dq_prev):
            return self._zero.copy()
        mag = np.abs(dq_prev)
        moving = mag > 0
        ratio = np.maximum(1.0 - self._d_dt[moving] / mag[moving], 0.0)  # an infinite deceleration gives 0
        s = float(ratio.max())
        if s <= 0.0:
            return self._zero.copy()
        lo, hi = self.hard_window(q)
        out = np.minimum(np.maximum(dq_prev * s, lo), hi)
        if J_lin is not None:
            v = J_lin @ out
            s2 = float(v @ v)
            if s2 > self._c2:
                out = out * (self._c / np.sqrt(s2) * _CAP_SHRINK)
        return out

    def _braking_active(self, q: NDArray[np.float64]) -> bool:
        lo_h, hi_h = self.hard_window(q)
        return bool(np.any(hi_h < self._v) or np.any(lo_h > -self._v))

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
