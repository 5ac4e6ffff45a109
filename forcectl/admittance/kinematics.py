"""RobotModel: a Pinocchio model with a named tool frame, forward kinematics, Jacobian and limits.

Conventions (see docs/CONTRACTS.md): world = robot base; poses are returned as
a position ``p`` [m] (3,) and a rotation matrix ``R`` (3, 3) mapping frame axes
to world axes. The Jacobian is the 6 x nv frame Jacobian at the tool tip in
Pinocchio's LOCAL_WORLD_ALIGNED convention (origin at the tip, world axes),
linear rows first::

    [v_tip; omega] = J(q) @ dq     (v_tip [m/s], omega [rad/s], world axes)

Every array handed out is either a fresh copy or read-only, so that callers
can never alter the model's state.

Speed: when every joint is a 1-DOF revolute or prismatic joint (the REMS, the
Panda, the UR5), poses and Jacobians come from compiled kernels built once from
the Pinocchio model (:mod:`forcectl.admittance._chain`, cheaper than
Pinocchio's Python bindings); any other model
uses Pinocchio. Both give the same values up to floating-point rounding.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_array, as_finite_vector, finite_float, number_array, real_number
from ..errors import InputError, ModelError
from ._chain import chain_tables, frame_jacobian_kernel, frame_pose_kernel
from .limits import JointLimits
from .robots import REMS_SENSOR_FRAME, REMS_TOOL_FRAME, example_robot, rems_urdf_path

__all__ = ["RobotModel"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_UNBOUNDED = 1e10  # |limit| at or beyond this (Pinocchio's "no limit" fill values) means unbounded


def finite_vector(signal: str, x: ArrayLike, size: int) -> NDArray[np.float64]:
    """Validated (size,) float64 vector; a cheap check for well-formed arrays, the full one otherwise.

    A float64 ndarray of the right shape whose dot product with itself is finite
    has only finite elements; anything else goes through ``as_finite_vector``,
    which raises the precise InputError (or accepts huge-but-finite values).
    """
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (size,) and math.isfinite(x.dot(x)):
        return x
    return as_finite_vector(signal, x, size)


def finite_matrix(signal: str, x: ArrayLike, shape: tuple[int, int]) -> NDArray[np.float64]:
    """Validated float64 matrix of ``shape``; cheap check first, ``as_finite_array`` otherwise."""
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == shape and math.isfinite(x.sum()):
        return x
    return as_finite_array(signal, x, shape)


def _optional_vector(name: str, value: ArrayLike | None, default: NDArray[np.float64], nv: int) -> NDArray[np.float64]:
    if value is None:
        return default
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelError("limits", f"{name}: cannot convert to a float array ({exc})") from None
    if arr.shape != (nv,):
        raise ModelError("limits", f"{name} has shape {arr.shape}, expected ({nv},)")
    if np.isnan(arr).any():
        raise ModelError("limits", f"{name} contains NaN")
    return arr


def _model_joints(
    m: pin.Model,
) -> tuple[tuple[str, ...], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Names, limits and configuration indices of a model's velocity coordinates, read from the model.

    Args:
        m: The Pinocchio model.

    Returns:
        ``(names, lower, upper, velocity, q_index)``: the joint name of each
        velocity coordinate (``"name[k]"`` for the k-th of a multi-DOF joint),
        its position limits [m or rad] (infinite where the model has none or
        Pinocchio's "no limit" fill values, or where q and v differ in size),
        its velocity limit [m/s or rad/s] and its index in q (-1 where the joint's
        q and v differ in size).
    """
    names: list[str] = []
    lo = np.full(m.nv, -math.inf)
    hi = np.full(m.nv, math.inf)
    vel = np.full(m.nv, math.inf)
    qidx = np.full(m.nv, -1, dtype=np.intp)
    for j in range(1, m.njoints):
        joint = m.joints[j]
        for k in range(joint.nv):
            iv = joint.idx_v + k
            names.append(m.names[j] if joint.nv == 1 else f"{m.names[j]}[{k}]")
            vel[iv] = m.velocityLimit[iv]
            if joint.nq == joint.nv:
                iq = joint.idx_q + k
                qidx[iv] = iq
                lo[iv] = m.lowerPositionLimit[iq] if m.lowerPositionLimit[iq] > -_UNBOUNDED else -math.inf
                hi[iv] = m.upperPositionLimit[iq] if m.upperPositionLimit[iq] < _UNBOUNDED else math.inf
    return tuple(names), lo, hi, vel, qidx


def _neutral_configuration(source: str, m: pin.Model, q_neutral: ArrayLike | None) -> NDArray[np.float64]:
    """The model's neutral configuration (nq,), a read-only float64 copy.

    Args:
        source: Name of the model in error messages.
        m: The Pinocchio model.
        q_neutral: The given neutral configuration (nq,), or None for ``pinocchio.neutral``.

    Returns:
        The neutral configuration [m or rad], read-only.

    Raises:
        ModelError: ``q_neutral`` is not a finite vector of size nq.
    """
    if q_neutral is None:
        qn = pin.neutral(m)
    else:
        try:
            qn = as_finite_vector("q_neutral", q_neutral, int(m.nq))
        except InputError as exc:
            raise ModelError(source, str(exc)) from None
    out = np.array(qn, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


class RobotModel:
    """Kinematics of a fixed-base robot with a tool tip frame.

    Build with :meth:`rems`, :meth:`from_urdf` or :meth:`from_example_robot_data`
    rather than directly.

    Attributes:
        nq: Size of the configuration vector q.
        nv: Number of velocity coordinates (columns of the Jacobian).
        joint_names: Names of the actuated joints in velocity order.
        tool_frame: Name of the tool tip frame.
        sensor_frame: Name of the wrist force/torque sensor frame, or None.
        source: URDF path or robot name the model came from.
    """

    def __init__(
        self,
        model: pin.Model,
        tool_frame: str,
        *,
        sensor_frame: str | None = None,
        q_lower: ArrayLike | None = None,
        q_upper: ArrayLike | None = None,
        velocity_limits: ArrayLike | None = None,
        q_neutral: ArrayLike | None = None,
        source: str = "<model>",
    ):
        """Wrap a Pinocchio model.

        Args:
            model: The Pinocchio model (copied; the caller's model is untouched).
            tool_frame: Name of the tool tip frame.
            sensor_frame: Name of the wrist sensor frame, or None.
            q_lower: Override of the lower position limits (nv,) [m or rad]; -inf allowed.
            q_upper: Override of the upper position limits (nv,) [m or rad]; +inf allowed.
            velocity_limits: Override of the velocity limits (nv,) [m/s or rad/s], > 0.
            q_neutral: Neutral configuration (nq,); default ``pinocchio.neutral``.
            source: Name used in error messages (URDF path or robot name).

        Raises:
            ModelError: unknown frame names (the message lists the valid ones),
                inconsistent limits or a model without joints.
        """
        self.source = str(source)
        if not isinstance(model, pin.Model):
            raise ModelError(self.source, f"parameter model: expected a pinocchio.Model, got {type(model).__name__}")
        self._model = pin.Model(model)
        self._data = self._model.createData()
        m = self._model
        if m.nv == 0:
            raise ModelError(self.source, "the model has no moving joints")
        self._frame_names = tuple(f.name for f in m.frames)
        self._frame_ids = {name: int(m.getFrameId(name)) for name in self._frame_names}
        self.tool_frame = str(tool_frame)
        self._tool_id = self._frame_id(self.tool_frame)
        self.sensor_frame = None if sensor_frame is None else str(sensor_frame)
        if self.sensor_frame is not None:
            self._frame_id(self.sensor_frame)
        self.nq = int(m.nq)
        self.nv = int(m.nv)

        names, lo, hi, vel, qidx = _model_joints(m)
        self.joint_names = names
        lo = _optional_vector("q_lower", q_lower, lo, self.nv)
        hi = _optional_vector("q_upper", q_upper, hi, self.nv)
        vel = _optional_vector("velocity_limits", velocity_limits, vel, self.nv)
        try:
            self._limits = JointLimits(self.joint_names, lo, hi, vel, qidx, self.nq)
        except ModelError as exc:
            raise ModelError(self.source, exc.detail) from None

        self._q_neutral = _neutral_configuration(self.source, m, q_neutral)
        # compiled kinematics (None: a joint type the kernels do not cover, Pinocchio is used)
        self._chain = chain_tables(m)
        self._qshape = (self.nq,)
        self._jshape = (6, self.nv)
        self._row0 = 0 if self._chain is None else self._chain.frame_row(0)  # row of frame id k: _row0 + k
        self._tool_row = self._row0 + self._tool_id
        self._tab = None if self._chain is None else self._chain.tab  # the hot calls read these directly
        self._G = 0 if self._chain is None else self._chain.G
        self._p_scratch = np.empty(3)
        self._R_scratch = np.empty((3, 3))

    # -- construction ------------------------------------------------------
    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        tool_frame: str,
        *,
        sensor_frame: str | None = None,
        q_lower: ArrayLike | None = None,
        q_upper: ArrayLike | None = None,
        velocity_limits: ArrayLike | None = None,
        q_neutral: ArrayLike | None = None,
    ) -> RobotModel:
        """Build a model from a URDF file (kinematics and inertias only; meshes are not loaded).

        Args:
            path: URDF file.
            tool_frame: Name of the tool tip frame (a link or fixed joint of the URDF).
            sensor_frame: Name of the wrist sensor frame, or None.
            q_lower: Override of the URDF's lower position limits (nv,).
            q_upper: Override of the URDF's upper position limits (nv,).
            velocity_limits: Override of the URDF's velocity limits (nv,).
            q_neutral: Neutral configuration (nq,); default ``pinocchio.neutral``.

        Raises:
            ModelError: ``path`` is not a path (None, a number), the file cannot
                be read or parsed, ``tool_frame`` is not a name, or a frame is unknown.
        """
        if path is None or not isinstance(path, (str, os.PathLike)) or str(path) == "":
            raise ModelError(repr(path), "parameter path: expected the path of a URDF file (str or os.PathLike)")
        if not isinstance(tool_frame, str) or not tool_frame:
            raise ModelError(str(path), f"parameter tool_frame: expected a frame name (str), got {tool_frame!r}")
        p = Path(path)
        if not p.is_file():
            raise ModelError(str(p), "URDF file not found")
        try:
            model = pin.buildModelFromUrdf(str(p))
        except (RuntimeError, ValueError) as exc:
            raise ModelError(str(p), f"cannot parse URDF ({exc})") from None
        return cls(
            model,
            tool_frame,
            sensor_frame=sensor_frame,
            q_lower=q_lower,
            q_upper=q_upper,
            velocity_limits=velocity_limits,
            q_neutral=q_neutral,
            source=str(p),
        )

    @classmethod
    def rems(
        cls,
        *,
        q_lower: ArrayLike | None = None,
        q_upper: ArrayLike | None = None,
        velocity_limits: ArrayLike | None = None,
    ) -> RobotModel:
        """The bundled REMS-like model: X, Y, Z stages, roll, tilt; tool tip 0.15 m below tilt.

        Joint order ``x_stage, y_stage, z_stage, roll, tilt``; tool frame
        ``"tool_tip"``, sensor frame ``"wrist_sensor"``. ``q_neutral`` is zero
        (the middle of every range), where the drill points straight down
        (-z world) with the tip at (0, 0, 0.25) m. Limits (assumptions, see the
        URDF): stages +-0.05 m at 0.02 m/s, roll/tilt +-0.5236 rad at 0.25 rad/s.
        """
        with rems_urdf_path() as path:
            return cls.from_urdf(
                path,
                REMS_TOOL_FRAME,
                sensor_frame=REMS_SENSOR_FRAME,
                q_lower=q_lower,
                q_upper=q_upper,
                velocity_limits=velocity_limits,
            )

    @classmethod
    def from_example_robot_data(
        cls,
        name: str,
        tool_frame: str | None = None,
        *,
        q_lower: ArrayLike | None = None,
        q_upper: ArrayLike | None = None,
        velocity_limits: ArrayLike | None = None,
    ) -> RobotModel:
        """Load a robot of the installed ``example-robot-data`` package by name.

        Known names: ``"panda"`` (7 arm joints; the two finger joints are locked
        at 0 so nv = 7; default tool frame ``"panda_hand"``) and ``"ur5"``
        (6 joints; default tool frame ``"tool0"``). The neutral configuration is
        a typical non-singular "ready" pose of the arm.

        Raises:
            ModelError: unknown robot name (the message lists the known ones),
                package files missing, or an unknown tool frame.
        """
        spec = example_robot(name)
        try:
            full = pin.buildModelFromUrdf(str(spec.urdf))
        except (RuntimeError, ValueError) as exc:
            raise ModelError(str(spec.urdf), f"cannot parse URDF ({exc})") from None
        if spec.locked_joints:
            ids = [full.getJointId(j) for j in spec.locked_joints]
            model = pin.buildReducedModel(full, ids, pin.neutral(full))
        else:
            model = full
        return cls(
            model,
            spec.tool_frame if tool_frame is None else tool_frame,
            sensor_frame=None,
            q_lower=q_lower,
            q_upper=q_upper,
            velocity_limits=velocity_limits,
            q_neutral=spec.q_neutral,
            source=f"example-robot-data:{spec.name}",
        )

    # -- properties --------------------------------------------------------
    @property
    def limits(self) -> JointLimits:
        """The joint limits (read-only arrays) in velocity order."""
        return self._limits

    @property
    def q_lower(self) -> NDArray[np.float64]:
        """Lower position limits [m or rad], read-only (nv,); -inf where unbounded."""
        return self._limits.q_lower

    @property
    def q_upper(self) -> NDArray[np.float64]:
        """Upper position limits [m or rad], read-only (nv,); +inf where unbounded."""
        return self._limits.q_upper

    @property
    def velocity_limits(self) -> NDArray[np.float64]:
        """Velocity limits [m/s or rad/s], read-only (nv,)."""
        return self._limits.velocity

    @property
    def q_neutral(self) -> NDArray[np.float64]:
        """Neutral configuration, read-only (nq,)."""
        return self._q_neutral

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Names of every frame of the model."""
        return self._frame_names

    def pinocchio_model(self) -> pin.Model:
        """A copy of the underlying Pinocchio model (changing it does not change this RobotModel)."""
        return pin.Model(self._model)

    def __repr__(self) -> str:
        return f"RobotModel(source={self.source!r}, nv={self.nv}, tool_frame={self.tool_frame!r})"

    # -- kinematics --------------------------------------------------------
    def _frame_id(self, frame: str) -> int:
        fid = self._frame_ids.get(frame) if isinstance(frame, str) else None
        if fid is None:
            raise ModelError(self.source, f"unknown frame {frame!r}; valid frames: {list(self._frame_names)}")
        return fid

    def check_q(self, q: ArrayLike) -> NDArray[np.float64]:
        """Return q as a finite (nq,) float64 array or raise InputError naming ``q``."""
        return finite_vector("q", q, self.nq)

    @property
    def compiled(self) -> bool:
        """True when poses and Jacobians come from the compiled kernels (else Pinocchio)."""
        return self._chain is not None

    def kernel_tables(self, frame: str | None = None) -> tuple[NDArray[np.float64], int, int] | None:
        """``(tab, G, row)`` for calling the compiled kinematics from other compiled code, or None.

        With them, ``forcectl.admittance._chain.frame_pose_kernel(q, tab, G, row, p, R)``
        and ``frame_jacobian_kernel(q, tab, G, row, p, R, J)`` (njit functions,
        callable from Python or from inside another njit kernel) give exactly what
        :meth:`frame_pose` / :meth:`tip_and_jacobian` give for ``frame`` (default:
        the tool frame), written into ``p`` (3,), ``R`` (3, 3), ``J`` (6, nv) and
        returning False for a non-finite q. ``q`` must be a float64 (nq,) array
        (not checked there). ``tab`` is this model's own workspace: use it from
        one thread at a time, as the model itself. None when the model is not
        :attr:`compiled`.

        Raises:
            ModelError: unknown frame.
        """
        fid = self._tool_id if frame is None else self._frame_id(frame)
        if self._tab is None:
            return None
        return self._tab, self._G, self._row0 + fid

    def _pose(self, q: ArrayLike, fid: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        ch = self._chain
        if ch is not None:
            p = np.empty(3)
            R = np.empty((3, 3))
            qa = self._q_array(q)
            if qa is not None and frame_pose_kernel(qa, ch.tab, ch.G, self._row0 + fid, p, R):
                return p, R
            frame_pose_kernel(self.check_q(q), ch.tab, ch.G, self._row0 + fid, p, R)
            return p, R
        qv = self.check_q(q)
        pin.forwardKinematics(self._model, self._data, qv)
        M = pin.updateFramePlacement(self._model, self._data, fid)
        return np.array(M.translation), np.array(M.rotation)

    def tool_pose(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Tool tip position p [m] (3,) and rotation R (3, 3) in world axes (new arrays).

        Raises:
            InputError: q malformed.
        """
        return self._pose(q, self._tool_id)

    def frame_pose(self, q: ArrayLike, frame: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Position [m] (3,) and rotation (3, 3) of any frame in world axes (new arrays).

        Raises:
            ModelError: unknown frame (the message lists the valid ones).
            InputError: q malformed.
        """
        fid = self._frame_ids.get(frame) if type(frame) is str else None
        if fid is None:
            fid = self._frame_id(frame)
        return self._pose(q, fid)

    def _q_array(self, q: ArrayLike) -> NDArray[np.float64] | None:
        """The joint positions as a float64 (nq,) array when they are numbers of that shape, else None.

        Numbers only (float, int): text such as ``["0", ...]`` would convert to
        floats, so it goes to :meth:`check_q`, which refuses it. The values are
        checked by the kernels.
        """
        qa = number_array(q)  # no copy for a float64 array
        return qa if qa is not None and qa.shape == self._qshape else None

    def jacobian(self, q: ArrayLike) -> NDArray[np.float64]:
        """Tool tip frame Jacobian (6, nv), LOCAL_WORLD_ALIGNED, linear rows first (a new array).

        Raises:
            InputError: q malformed or non-finite.
        """
        ch = self._chain
        if ch is not None:
            J = np.empty(self._jshape)
            qa = self._q_array(q)
            if qa is not None and frame_jacobian_kernel(
                qa, ch.tab, ch.G, self._tool_row, self._p_scratch, self._R_scratch, J
            ):
                return J
            self.check_q(q)  # raises naming q (the kernel refuses only a non-finite q)
        return pin.computeFrameJacobian(self._model, self._data, self.check_q(q), self._tool_id, _LWA)

    def tip_and_jacobian(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Tip position p [m], rotation R and Jacobian J from one kinematics pass (new arrays).

        Raises:
            InputError: q malformed.
        """
        ch = self._chain
        if ch is not None:
            p = np.empty(3)
            R = np.empty((3, 3))
            J = np.empty(self._jshape)
            qa = self._q_array(q)
            if qa is not None and frame_jacobian_kernel(qa, ch.tab, ch.G, self._tool_row, p, R, J):
                return p, R, J
            frame_jacobian_kernel(self.check_q(q), ch.tab, ch.G, self._tool_row, p, R, J)
            return p, R, J
        # computeFrameJacobian runs the forward kinematics and updates the tool frame placement
        qv = self.check_q(q)
        Jp = pin.computeFrameJacobian(self._model, self._data, qv, self._tool_id, _LWA)
        M = self._data.oMf[self._tool_id]
        return np.array(M.translation), np.array(M.rotation), Jp

    def integrate(self, q: ArrayLike, dq: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Configuration reached from q moving at velocity dq for dt [s] (q ⊕ dq dt; a new array)."""
        qv = self.check_q(q)
        dv = finite_vector("dq", dq, self.nv)
        dt_s = finite_float("dt", dt)
        return np.asarray(pin.integrate(self._model, qv, dv * dt_s), dtype=np.float64)

    def within_limits(self, q: ArrayLike, tol: float = 0.0) -> bool:
        """True when every scalar joint position lies in [q_lower - tol, q_upper + tol]."""
        qp = self._limits.joint_positions(self.check_q(q))
        margin = tol if type(tol) is float else real_number("tol", tol)
        return bool(np.all(qp >= self.q_lower - margin) and np.all(qp <= self.q_upper + margin))
