"""The record the force estimator's compiled kernels share, and the kernels on it.

One :data:`ESTIMATOR_STATE` record per :class:`~forcectl.hal.estimation.ForceEstimator`
(a NumPy structured dtype with named fields: the biases, the sensor-to-tip
map ``M``, the tool weight and centre of mass, the newest raw estimates, the
Kalman gains, the Kalman filters' states and the sample period), owned and written by that estimator
(:meth:`~forcectl.hal.estimation.ForceEstimator.tare` and ``__init__``).
:func:`estimator_measure` is the wrench algebra of the estimation model (see
:mod:`forcectl.hal.estimation`), :func:`estimator_step` the estimator's hot path
with the default filter (algebra, :func:`~forcectl.hal.filters.kalman_step` and
extrapolation in one call), :func:`estimator_tick` that step with the tool pose
from the model's compiled kinematics first (the whole update of a control tick
in one call). They take the record as a 1-element array; other
compiled code may call them on an estimator's
:attr:`~forcectl.hal.estimation.ForceEstimator.state`, and only the estimator
writes its fields outside these two kernels.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..admittance._chain import frame_pose_kernel
from .filters import kalman_step

__all__ = ["ESTIMATOR_STATE", "estimator_measure", "estimator_step", "estimator_tick"]

#: The record the estimator's kernels share (one per :class:`ForceEstimator`, a 1-element array).
ESTIMATOR_STATE = np.dtype(
    [
        ("drill_bias", np.float64, (6,)),  # b_D, drill frame (tool axes) [N, N*m]
        ("wrist_bias", np.float64, (6,)),  # b_W, wrist-sensor frame [N, N*m]
        ("M", np.float64, (6, 6)),  # sensor-frame wrench about the sensor -> tool-frame wrench about the tip
        ("tool_weight_N", np.float64, (3,)),  # m g, world axes [N]
        ("com_tip_m", np.float64, (3,)),  # c_T: the tool's centre of mass relative to the tip, tool axes [m]
        ("F_T_raw_N", np.float64, (3,)),  # newest unfiltered tissue force, world axes [N]
        ("F_H_raw", np.float64, (6,)),  # newest unfiltered hand wrench at the tip, world axes [N, N*m]
        ("gain_T", np.float64, (6,)),  # Kalman gains of F_T, kalman_step's layout [k0 x3, k1 x3 (1/s)]
        ("gain_H", np.float64, (12,)),  # Kalman gains of F_H [k0 x6, k1 x6 (1/s)]
        ("period_s", np.float64),  # sensor sample period [s]
        ("p_T_m", np.float64, (3,)),  # tool-tip position of the newest estimator_tick, world axes [m]
        ("R_T", np.float64, (3, 3)),  # tool rotation of the newest estimator_tick (tool axes -> world axes)
        ("X_T", np.float64, (6,)),  # F_T's Kalman state [x (3), x' (3)] [N, N/s] (the filter's X is a view)
        ("X_H", np.float64, (12,)),  # F_H's Kalman state [x (6), x' (6)] [N, N*m, per s] (likewise)
    ]
)

#: Stands in for a missing sample in the kernels' calls (read-only: samples are, so one kernel signature).
NO_SAMPLE = np.zeros(6)
NO_SAMPLE.setflags(write=False)


@njit
def all_finite(x: NDArray[np.float64]) -> bool:
    """True when every element of the 1-D ``x`` is finite (the check of a sample's wrench)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@njit
def all_finite_3x3(R: NDArray[np.float64]) -> bool:
    """True when every element of the (3, 3) ``R`` is finite (the check of a caller-supplied ``R_T``)."""
    for i in range(3):
        for j in range(3):
            if not math.isfinite(R[i, j]):
                return False
    return True


@njit
def _m_row(M: NDArray[np.float64], r: int, w: tuple[float, float, float, float, float, float]) -> float:
    """Row ``r`` of ``M w``."""
    acc = 0.0
    for c in range(6):
        acc += M[r, c] * w[c]
    return acc


@njit
def estimator_measure(
    S: NDArray[Any],
    R_T: NDArray[np.float64],
    D: NDArray[np.float64],
    W: NDArray[np.float64],
    drill: bool,
    wrist: bool,
) -> None:
    """Raw estimates from the samples (the model of the module docstring), into the record ``S[0]``.

    ``drill``: ``F_T = R_T (D - b_D)[:3]`` into ``F_T_raw_N``; ``wrist``:
    ``F_H = blockdiag(R_T, R_T) M (W - b_W) - [m g + F_T, (R_T c_T) x m g]``
    with the newest ``F_T`` into ``F_H_raw``. ``S`` is a 1-element
    :data:`ESTIMATOR_STATE` array; ``R_T`` the tool rotation (3, 3); ``D`` and
    ``W`` the drill and wrist readings (6,).
    """
    s = S[0]
    b_D, F_T = s["drill_bias"], s["F_T_raw_N"]
    if drill:
        d0, d1, d2 = D[0] - b_D[0], D[1] - b_D[1], D[2] - b_D[2]
        for r in range(3):
            F_T[r] = R_T[r, 0] * d0 + R_T[r, 1] * d1 + R_T[r, 2] * d2
    if not wrist:
        return
    b_W, M, c, mg, F_H = s["wrist_bias"], s["M"], s["com_tip_m"], s["tool_weight_N"], s["F_H_raw"]
    w = (W[0] - b_W[0], W[1] - b_W[1], W[2] - b_W[2], W[3] - b_W[3], W[4] - b_W[4], W[5] - b_W[5])
    v0 = _m_row(M, 0, w)  # v = M w, row by row
    v1 = _m_row(M, 1, w)
    v2 = _m_row(M, 2, w)
    v3 = _m_row(M, 3, w)
    v4 = _m_row(M, 4, w)
    v5 = _m_row(M, 5, w)
    # gravity moment about the tip: (R_T c_T) x m g
    c0 = R_T[0, 0] * c[0] + R_T[0, 1] * c[1] + R_T[0, 2] * c[2]
    c1 = R_T[1, 0] * c[0] + R_T[1, 1] * c[1] + R_T[1, 2] * c[2]
    c2 = R_T[2, 0] * c[0] + R_T[2, 1] * c[1] + R_T[2, 2] * c[2]
    gm = (c1 * mg[2] - c2 * mg[1], c2 * mg[0] - c0 * mg[2], c0 * mg[1] - c1 * mg[0])
    for r in range(3):
        f = R_T[r, 0] * v0 + R_T[r, 1] * v1 + R_T[r, 2] * v2
        tq = R_T[r, 0] * v3 + R_T[r, 1] * v4 + R_T[r, 2] * v5
        F_H[r] = f - (mg[r] + F_T[r])
        F_H[3 + r] = tq - gm[r]


@njit
def estimator_step(
    S: NDArray[Any],
    XT: NDArray[np.float64],
    XH: NDArray[np.float64],
    R_T: NDArray[np.float64],
    D: NDArray[np.float64],
    W: NDArray[np.float64],
    steps_d: int,
    steps_w: int,
    tau_t: float,
    tau_h: float,
    F_H: NDArray[np.float64],
    F_T: NDArray[np.float64],
) -> None:
    """A whole Kalman-filtered estimate: :func:`estimator_measure`, :func:`~forcectl.hal.filters.kalman_step`, extrapolation.

    ``steps_d`` / ``steps_w``: 0 no new drill / wrist sample, k >= 1 a new one k
    periods after the previous, -1 a new one that restarts its filter. ``XT``
    (6,) and ``XH`` (12,) are the filter states. Outputs ``F_T = x + tau_t x'``
    and ``F_H = x + tau_h x'`` (zeros for a negative tau: filter not started).
    """
    estimator_measure(S, R_T, D, W, steps_d != 0, steps_w != 0)
    s = S[0]
    if steps_d != 0:
        kalman_step(XT, s["gain_T"], s["period_s"], s["F_T_raw_N"], steps_d)
    if steps_w != 0:
        kalman_step(XH, s["gain_H"], s["period_s"], s["F_H_raw"], steps_w)
    for i in range(3):
        F_T[i] = XT[i] + tau_t * XT[3 + i] if tau_t >= 0.0 else 0.0
    for i in range(6):
        F_H[i] = XH[i] + tau_h * XH[6 + i] if tau_h >= 0.0 else 0.0


@njit
def estimator_tick(
    S: NDArray[Any],
    q: NDArray[np.float64],
    tab: NDArray[np.float64],
    G: int,
    row: int,
    D: NDArray[np.float64],
    W: NDArray[np.float64],
    steps_d: int,
    steps_w: int,
    tau_t: float,
    tau_h: float,
    F: NDArray[np.float64],
) -> bool:
    """A control tick's whole estimate: the tool pose at ``q``, then :func:`estimator_step` on the record's filters.

    ``q`` (nq,) float64 and ``(tab, G, row)`` the model's compiled kinematics of the
    tool frame (``RobotModel.kernel_tables``); the pose goes to the record's ``p_T_m``
    and ``R_T``. The filter states are the record's ``X_T`` and ``X_H``; the estimate
    goes to ``F`` (9,) as ``[F_H (6), F_T (3)]``. The other arguments are
    :func:`estimator_step`'s. Returns False, and changes nothing, when ``q`` has a
    non-finite element. (Fewer array arguments than :func:`estimator_step`: each
    one is unboxed on every call from Python.)
    """
    s = S[0]
    R_T = s["R_T"]
    if not frame_pose_kernel(q, tab, G, row, s["p_T_m"], R_T):
        return False
    estimator_step(S, s["X_T"], s["X_H"], R_T, D, W, steps_d, steps_w, tau_t, tau_h, F[:6], F[6:])
    return True
