"""Wrench algebra and the measurement model of the wrist and drill sensors.

A wrench is ``w = [f, tau]`` (force first) about a reference point, in some axes.

* Rotation into other axes: ``[R f, R tau]``.
* Transport of the reference point from ``A`` to ``B``:
  ``tau_B = tau_A + (A - B) x f`` (the force is unchanged).

Measurement model (quasi-static; the wrist sensor sits between the robot flange
and the drill handle, the drill sensor measures the burr force):

* The tool assembly distal of the wrist sensor has mass ``m`` with centre of
  mass ``c_S`` (sensor frame). Gravity ``g`` (world, default ``[0, 0, -9.81]``
  m/s^2, z up) gives, in sensor axes about the sensor origin,
  ``G_S(R_S) = [R_S^T m g, c_S x R_S^T m g]``.
* The wrist sensor reports the wrench the tool exerts on it, which is the sum of
  the external wrenches on the tool, transported to the sensor origin:
  ``W = blockdiag(R_S^T, R_S^T) (T(p_T -> p_S) F_H + [F_T, (p_T - p_S) x F_T]) + G_S``
  where ``F_H`` is the hand wrench at the tool tip in world axes and ``F_T``
  the tissue force on the tool at the tip (burr centre), world axes.
* The drill sensor reports the tissue force in tool axes:
  ``D = [R_T^T F_T, 0, 0, 0]`` (a point contact through the burr centre has no
  moment about it).

:class:`WrenchModel` evaluates this model from a robot model and its inverse
(used by :class:`~forcectl.hal.estimation.ForceEstimator`). The forward model is
a compiled kernel, :func:`wrist_truth_into`; :func:`sensor_truth` gives both true
readings at once (the simulator's 200 Hz sensor feed; :meth:`WrenchModel.truth`
validates and calls it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from .._jit import njit
from ..admittance._chain import frame_pose_kernel
from ..errors import ModelError

__all__ = [
    "STANDARD_GRAVITY",
    "ToolLoad",
    "WrenchModel",
    "rotate_wrench",
    "sensor_truth",
    "sensor_truth_q",
    "transport_wrench",
    "wrist_truth_into",
]

#: Gravity in the world (robot base) frame [m/s^2], z up.
STANDARD_GRAVITY = np.array([0.0, 0.0, -9.81])


@njit
def wrist_truth_into(
    p_S: NDArray[np.float64],
    R_S: NDArray[np.float64],
    p_T: NDArray[np.float64],
    F_H: NDArray[np.float64],
    F_T: NDArray[np.float64],
    mg: NDArray[np.float64],
    com: NDArray[np.float64],
    W: NDArray[np.float64],
) -> None:
    """True wrist-sensor wrench (sensor axes, about its origin) into ``W`` (6,).

    ``f = F_H[:3] + F_T``, ``r = p_T - p_S``,
    ``W = [R_S^T (f + m g), R_S^T (F_H[3:] + r x f) + c_S x R_S^T m g]``:
    the model of the module docstring, with ``mg`` = m g (world axes) and
    ``com`` = c_S (sensor frame).
    """
    f0 = F_H[0] + F_T[0]
    f1 = F_H[1] + F_T[1]
    f2 = F_H[2] + F_T[2]
    r0 = p_T[0] - p_S[0]
    r1 = p_T[1] - p_S[1]
    r2 = p_T[2] - p_S[2]
    t0 = F_H[3] + (r1 * f2 - r2 * f1)
    t1 = F_H[4] + (r2 * f0 - r0 * f2)
    t2 = F_H[5] + (r0 * f1 - r1 * f0)
    a0 = f0 + mg[0]
    a1 = f1 + mg[1]
    a2 = f2 + mg[2]
    for i in range(3):  # column i of R_S is row i of R_S^T
        W[i] = R_S[0, i] * a0 + R_S[1, i] * a1 + R_S[2, i] * a2
        W[3 + i] = R_S[0, i] * t0 + R_S[1, i] * t1 + R_S[2, i] * t2
    # the weight in sensor axes, R_S^T m g, for the gravity moment c_S x R_S^T m g
    gs0 = R_S[0, 0] * mg[0] + R_S[1, 0] * mg[1] + R_S[2, 0] * mg[2]
    gs1 = R_S[0, 1] * mg[0] + R_S[1, 1] * mg[1] + R_S[2, 1] * mg[2]
    gs2 = R_S[0, 2] * mg[0] + R_S[1, 2] * mg[1] + R_S[2, 2] * mg[2]
    W[3] += com[1] * gs2 - com[2] * gs1
    W[4] += com[2] * gs0 - com[0] * gs2
    W[5] += com[0] * gs1 - com[1] * gs0


@njit
def sensor_truth(
    p_S: NDArray[np.float64],
    R_S: NDArray[np.float64],
    p_T: NDArray[np.float64],
    R_T: NDArray[np.float64],
    F_H: NDArray[np.float64],
    F_T: NDArray[np.float64],
    mg: NDArray[np.float64],
    com: NDArray[np.float64],
    W: NDArray[np.float64],
    D: NDArray[np.float64],
) -> None:
    """Both true readings in one call: the wrist wrench into ``W``, the drill's into ``D``.

    ``W`` as :func:`wrist_truth_into`, ``D = [R_T^T F_T, 0, 0, 0]`` (tool axes). Poses in world axes (``p_S``, ``R_S`` the wrist sensor, ``p_T``, ``R_T`` the
    tool tip), ``F_H`` the hand wrench at the tip and ``F_T`` the tissue force,
    world axes; ``mg`` = m g [N] (world), ``com`` the tool's centre of mass in the
    sensor frame [m].
    """
    wrist_truth_into(p_S, R_S, p_T, F_H, F_T, mg, com, W)
    for i in range(3):
        D[i] = R_T[0, i] * F_T[0] + R_T[1, i] * F_T[1] + R_T[2, i] * F_T[2]
        D[3 + i] = 0.0


@njit
def sensor_truth_q(
    q: NDArray[np.float64],
    tab: NDArray[np.float64],
    G: int,
    row: int,
    p_T: NDArray[np.float64],
    R_T: NDArray[np.float64],
    F_H: NDArray[np.float64],
    F_T: NDArray[np.float64],
    mg: NDArray[np.float64],
    com: NDArray[np.float64],
    S: NDArray[np.float64],
    W: NDArray[np.float64],
    D: NDArray[np.float64],
) -> bool:
    """:func:`sensor_truth` with the wrist-sensor pose computed from ``q`` by the compiled kinematics.

    ``(tab, G, row)``: the sensor frame's kinematics tables
    (:meth:`~forcectl.admittance.RobotModel.kernel_tables`); ``S`` (4, 3) is
    scratch (receives ``[p_S; R_S]``). Returns False, writing nothing, for a
    non-finite ``q``.
    """
    if not frame_pose_kernel(q, tab, G, row, S[0], S[1:]):
        return False
    sensor_truth(S[0], S[1:], p_T, R_T, F_H, F_T, mg, com, W, D)
    return True


def _f64(x: ArrayLike) -> NDArray[np.float64]:
    return np.ascontiguousarray(x, dtype=np.float64)


def rotate_wrench(wrench: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Express ``wrench`` in rotated axes: ``[R f, R tau]`` (same reference point)."""
    out = np.empty(6)
    out[:3] = R @ wrench[:3]
    out[3:] = R @ wrench[3:]
    return out


def transport_wrench(wrench: NDArray[np.float64], r: NDArray[np.float64]) -> NDArray[np.float64]:
    """Move the reference point: ``r = A - B`` from new point B to old point A [m].

    Returns ``[f, tau_A + r x f]`` (same axes as the input).
    """
    out = wrench.copy()
    out[3:] += np.cross(r, wrench[:3])
    return out


@dataclass(frozen=True)
class ToolLoad:
    """The passive load carried by the wrist sensor (drill, handle, burr).

    Attributes:
        mass: Mass distal of the wrist sensor [kg] (default 0.35 kg, a small
            otologic drill handpiece with handle).
        com: Its centre of mass in the wrist-sensor frame [m] (default 6 cm
            below the sensor along -z, towards the tip of the REMS tool).
        gravity: Gravity in world axes [m/s^2].
    """

    mass: float = 0.35
    com: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, -0.06]))
    gravity: NDArray[np.float64] = field(default_factory=lambda: STANDARD_GRAVITY.copy())

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass", check_positive("tool_mass", self.mass, allow_zero=True))
        for name in ("com", "gravity"):
            arr = as_finite_vector(f"tool_{name}", getattr(self, name), 3).copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def gravity_wrench(self, R_S: NDArray[np.float64]) -> NDArray[np.float64]:
        """``G_S = [R_S^T m g, c_S x R_S^T m g]`` in sensor axes about its origin [N, N*m]."""
        f = R_S.T @ (self.mass * self.gravity)
        out = np.empty(6)
        out[:3] = f
        out[3:] = np.cross(self.com, f)
        return out


class WrenchModel:
    """Forward and inverse sensor model for a robot carrying a force-sensing drill.

    Args:
        model: A robot model with ``tool_pose(q)`` and ``frame_pose(q, frame)``
            (:class:`forcectl.admittance.RobotModel`).
        tool: The passive tool load on the wrist sensor.
        sensor_frame: Frame of the wrist sensor; default ``model.sensor_frame``.
    """

    def __init__(self, model: Any, tool: ToolLoad | None = None, *, sensor_frame: str | None = None):
        self.model = model
        self.tool = tool if tool is not None else ToolLoad()
        frame = sensor_frame if sensor_frame is not None else getattr(model, "sensor_frame", None)
        if not frame:
            raise ModelError(
                str(getattr(model, "name", type(model).__name__)), "no wrist sensor frame: pass sensor_frame="
            )
        self.sensor_frame: str = frame
        self.tool_frame: str = str(getattr(model, "tool_frame", "tool_tip"))
        self._mg = np.ascontiguousarray(self.tool.mass * self.tool.gravity, dtype=np.float64)
        self._com = np.ascontiguousarray(self.tool.com, dtype=np.float64)
        tables = getattr(model, "kernel_tables", None)
        self._kin_S = tables(frame) if callable(tables) else None  # the sensor frame's compiled kinematics
        self._pose_S = np.empty((4, 3))

    def poses(
        self, q: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(p_S, R_S, p_T, R_T)``: wrist-sensor and tool-tip poses in the world [m]."""
        p_S, R_S = self.model.frame_pose(q, self.sensor_frame)
        p_T, R_T = self.model.tool_pose(q)
        return np.asarray(p_S), np.asarray(R_S), np.asarray(p_T), np.asarray(R_T)

    # ------------------------------------------------------------------ forward model
    def wrist(self, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike) -> NDArray[np.float64]:
        """True wrist reading (sensor frame, about its origin) for hand wrench and tissue force.

        Args:
            q: Joint configuration.
            F_H: Hand wrench at the tool tip, world axes (6,) [N, N*m].
            F_T: Tissue force on the tool at the tip, world axes (3,) [N].
        """
        fh = as_finite_vector("F_H", F_H, 6)
        ft = as_finite_vector("F_T", F_T, 3)
        p_S, R_S, p_T, _ = self.poses(q)
        return self.wrist_at(p_S, R_S, p_T, fh, ft)

    def wrist_at(
        self,
        p_S: NDArray[np.float64],
        R_S: NDArray[np.float64],
        p_T: NDArray[np.float64],
        F_H: NDArray[np.float64],
        F_T: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """:meth:`wrist` from precomputed poses (no validation; kernel :func:`wrist_truth_into`), a new array."""
        W = np.empty(6)
        wrist_truth_into(_f64(p_S), _f64(R_S), _f64(p_T), _f64(F_H), _f64(F_T), self._mg, self._com, W)
        return W

    def truth(self, q: ArrayLike, F_H: ArrayLike, F_T: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Both true readings ``(W, D)`` (6,) each at the joint positions ``q``: the wrist's and the drill's.

        ``W`` as :meth:`wrist`, ``D`` as :meth:`drill`, in one evaluation of the
        poses: one compiled call (:func:`sensor_truth_q`) when the model has
        compiled kinematics, else the model's poses and :func:`sensor_truth`.
        Compiled callers call those kernels directly.

        Args:
            q: Joint positions (nq,).
            F_H: Hand wrench at the tool tip, world axes (6,) [N, N*m].
            F_T: Tissue force on the tool at the tip, world axes (3,) [N].

        Raises:
            InputError: ``q``, ``F_H`` or ``F_T`` has the wrong size or a non-finite value.
        """
        fh = as_finite_vector("F_H", F_H, 6)
        ft = as_finite_vector("F_T", F_T, 3)
        p_T, R_T = self.model.tool_pose(q)  # validates q
        qa = _f64(q)
        p_T, R_T = _f64(p_T), _f64(R_T)
        W, D = np.empty(6), np.empty(6)
        kin = self._kin_S
        if kin is not None and sensor_truth_q(
            qa, kin[0], kin[1], kin[2], p_T, R_T, fh, ft, self._mg, self._com, self._pose_S, W, D
        ):
            return W, D
        p_S, R_S = self.model.frame_pose(qa, self.sensor_frame)
        sensor_truth(_f64(p_S), _f64(R_S), p_T, R_T, fh, ft, self._mg, self._com, W, D)
        return W, D

    def drill(self, q: ArrayLike, F_T: ArrayLike) -> NDArray[np.float64]:
        """True drill reading ``[R_T^T F_T, 0, 0, 0]`` (tool axes, about the tip)."""
        ft = as_finite_vector("F_T", F_T, 3)
        _, R_T = self.model.tool_pose(q)
        out = np.zeros(6)
        out[:3] = np.asarray(R_T).T @ ft
        return out

    # ------------------------------------------------------------------ inverse model
    def tissue_force(self, R_T: NDArray[np.float64], drill_wrench: NDArray[np.float64]) -> NDArray[np.float64]:
        """``F_T = R_T D[:3]`` in world axes [N] from a bias-free drill reading."""
        return R_T @ drill_wrench[:3]

    def hand_wrench(
        self,
        p_S: NDArray[np.float64],
        R_S: NDArray[np.float64],
        p_T: NDArray[np.float64],
        wrist_wrench: NDArray[np.float64],
        F_T: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """Invert :meth:`wrist_at`: ``F_H`` at the tip in world axes from a bias-free wrist reading.

        ``F_H = T(p_S -> p_T) (blockdiag(R_S, R_S) (W - G_S) - [F_T, (p_T - p_S) x F_T])``.
        """
        r = p_T - p_S
        w = rotate_wrench(wrist_wrench - self.tool.gravity_wrench(R_S), R_S)
        w[:3] -= F_T
        w[3:] -= np.cross(r, F_T)
        return transport_wrench(w, -r)
