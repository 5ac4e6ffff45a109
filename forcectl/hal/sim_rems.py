"""SimulatedREMS: a velocity-controlled robot with actuator lag and hardware limits.

The simulated hardware integrates, at the rate the simulator calls
:meth:`SimulatedREMS.advance` (1 kHz in :mod:`forcectl.sim.runner`), a
first-order actuator lag

    d(dq)/dt = (u - dq) / tau,    dq_q/dt = dq

exactly over each step of length ``h`` (``a = exp(-h / tau)``):

    dq' = u + (dq - u) a,     q' = q + u h + (dq - u) tau (1 - a)

where ``u`` is the commanded velocity clipped to the velocity limits. The
hardware enforces its own limits: ``|dq| <= velocity_limits`` and
``q_lower <= q <= q_upper`` (a joint reaching a limit stops there; the velocity
component pushing outwards is zeroed). A command older than
``command_timeout_s`` is replaced by zero (the drive watchdog).

:meth:`read_state` reports the state with Gaussian noise (``encoder_noise``
[rad or m] on q, ``velocity_noise`` [rad/s or m/s] on dq); :attr:`true_state`
is the noise-free state for the simulator. After :meth:`~Robot.stop` the target
is zero and the lag brings the joints to rest; velocities below 1e-9 are then
snapped to exactly zero (the brake engages).

Speed: the step, the encoder reading and the command are compiled kernels
(:func:`rems_advance`, :func:`rems_read`, :func:`rems_command`) on state arrays
preallocated in ``__init__``; the encoder noise is drawn from the robot's
generator in blocks, which gives the same values in the same order as one draw
per reading. The true states are rows of a write-once ring (``true_q`` is a
read-only view of one, no copy per snapshot); so are the readings (a
:class:`~forcectl.hal.base.JointState` of :meth:`~SimulatedREMS.read_state`
holds read-only views of its row: it is built with ``copy=False``). For the
simulator, :meth:`SimulatedREMS.advance_with_pose`
also writes the tool-tip pose of the new state, through the model's compiled
kinematics, in the same kernel call (:func:`rems_advance_pose`: what
``advance`` + ``true_state.q`` + ``tool_pose`` do, in one call). Compiled
callers that step the robot inside their own kernel (the simulated backends'
physics, :func:`forcectl.sim.physics.physics_steps`) take its state with
:meth:`SimulatedREMS.kernel_steps` (a :class:`RemsSteps`), step it with
:func:`rems_step` and report the steps with :meth:`SimulatedREMS.kernel_stepped`.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from .._jit import njit
from ..admittance._chain import frame_pose_kernel
from ..errors import ConfigError, InputError
from .base import JointState, Robot

__all__ = [
    "RemsSteps",
    "SimulatedREMS",
    "rems_advance",
    "rems_advance_into",
    "rems_advance_pose",
    "rems_command",
    "rems_read",
    "rems_step",
]

_NOISE_BLOCK = 1024  # encoder readings per block of noise draws
_ROWS = 256  # states per block of the state and reading rings


class _Ring:
    """Blocks of (2, n) rows written once each, read through a read-only view.

    Snapshots handed out are read-only views of rows that are never written
    again (a full block is replaced by a new one, the old one lives on while a
    snapshot refers to it): no copy and no ``setflags`` per snapshot.
    """

    __slots__ = ("w", "_r", "k")

    def __init__(self, n: int):
        self.w = np.zeros((_ROWS, 2, n))
        self._r = self._view()
        self.k = 0

    def _view(self) -> NDArray[np.float64]:
        r = self.w.view()
        r.setflags(write=False)
        return r

    @property
    def r(self) -> NDArray[np.float64]:
        """The read-only view of the current block (made again when it is not one of ``w``: a copy, a new block)."""
        r = self._r
        if r.base is not self.w:
            r = self._r = self._view()
        return r

    def new_block(self) -> int:
        """Start a new block with the current row as row 0; returns 1, the next fresh row."""
        last = self.w[self.k]
        self.w = np.empty_like(self.w)
        self.w[0] = last
        self._r = self._view()
        self.k = 0
        return 1


@njit
def rems_advance(
    X: NDArray[np.float64],
    i: int,
    j: int,
    u: NDArray[np.float64],
    lim: NDArray[np.float64],
    h: float,
    tau: float,
    stopped: bool,
    stale: bool,
) -> None:
    """One exact step of the actuator lag and the hardware limits: state ``X[i]`` -> ``X[j]``.

    ``X[k]`` is a state ``[q, dq]`` (2, n) (``i == j`` steps in place). ``lim``
    is (3, n): lower and upper position limits and velocity limits. ``stale``:
    the command is older than the watchdog timeout (``u`` is zeroed).
    ``stopped``: velocities below 1e-9 snap to zero (brake).
    """
    n = u.shape[0]
    if stale:
        for k in range(n):
            if u[k] != 0.0:
                u[:] = 0.0
                break
    a = math.exp(-h / tau)
    c = tau * (1.0 - a)
    for k in range(n):
        uk = u[k]
        diff = X[i, 1, k] - uk
        qk = X[i, 0, k] + uk * h + diff * c
        vk = uk + diff * a
        vmax = lim[2, k]
        if vk < -vmax:
            vk = -vmax
        elif vk > vmax:
            vk = vmax
        if qk <= lim[0, k]:
            qk = lim[0, k]
            if vk < 0.0:
                vk = 0.0
        elif qk >= lim[1, k]:
            qk = lim[1, k]
            if vk > 0.0:
                vk = 0.0
        if stopped and abs(vk) < 1e-9:
            vk = 0.0
        X[j, 0, k] = qk
        X[j, 1, k] = vk


@njit
def rems_advance_into(
    X: NDArray[np.float64],
    i: int,
    j: int,
    u: NDArray[np.float64],
    lim: NDArray[np.float64],
    h: float,
    tau: float,
    stopped: bool,
    stale: bool,
    q_out: NDArray[np.float64],
) -> None:
    """:func:`rems_advance` ``X[i] -> X[j]``, then the new joint positions ``X[j, 0]`` into ``q_out`` (n,)."""
    rems_advance(X, i, j, u, lim, h, tau, stopped, stale)
    for k in range(q_out.shape[0]):
        q_out[k] = X[j, 0, k]


@njit
def rems_step(
    X: NDArray[np.float64],
    i: int,
    u: NDArray[np.float64],
    lim: NDArray[np.float64],
    h: float,
    tau: float,
    stopped: bool,
    t: float,
    command_t: float,
    command_timeout_s: float,
    q_out: NDArray[np.float64],
) -> None:
    """One step ``X[i] -> X[i + 1]`` of the robot at time ``t`` [s], the watchdog decided here; new q into ``q_out``.

    What :meth:`SimulatedREMS.advance` does for a step of ``h`` [s] from robot
    time ``t`` with the last command at ``command_t``: the command is stale when
    ``t + h - command_t > command_timeout_s + 1e-12`` (the same expression, so the
    same decision), then :func:`rems_advance_into`. The arguments are
    :class:`RemsSteps`' (:meth:`SimulatedREMS.kernel_steps`).
    """
    stale = t + h - command_t > command_timeout_s + 1e-12
    rems_advance_into(X, i, i + 1, u, lim, h, tau, stopped, stale, q_out)


class RemsSteps(NamedTuple):
    """What compiled code needs to step a :class:`SimulatedREMS` (:meth:`SimulatedREMS.kernel_steps`).

    Step ``m`` (0, 1, ...) of a compiled caller is ``rems_step(X, row + m, u,
    lim, h, time_constant_s, stopped, t_m, command_t_s, command_timeout_s, q)``
    with ``t_0 = t_s`` and ``t_{m+1} = t_m + h``; the caller reports the steps it
    took with :meth:`SimulatedREMS.kernel_stepped`.

    Attributes:
        X: The state ring's current block (rows, 2, n), rows ``row + 1 ...`` free.
        row: The current state's row.
        u: The commanded velocity (n,), zeroed in place by a stale step.
        lim: Lower and upper position limits and velocity limits (3, n).
        time_constant_s: Actuator lag ``tau`` [s].
        stopped: The robot is stopped (velocities below 1e-9 snap to zero).
        t_s: The robot's time [s].
        command_t_s: The robot's time of the last command [s].
        command_timeout_s: The watchdog's timeout [s].
    """

    X: NDArray[np.float64]
    row: int
    u: NDArray[np.float64]
    lim: NDArray[np.float64]
    time_constant_s: float
    stopped: bool
    t_s: float
    command_t_s: float
    command_timeout_s: float


@njit
def rems_advance_pose(
    X: NDArray[np.float64],
    i: int,
    j: int,
    u: NDArray[np.float64],
    lim: NDArray[np.float64],
    h: float,
    tau: float,
    stopped: bool,
    stale: bool,
    tab: NDArray[np.float64],
    G: int,
    row: int,
    p: NDArray[np.float64],
    R: NDArray[np.float64],
) -> None:
    """:func:`rems_advance` ``X[i] -> X[j]``, then the pose of one frame at the new q into ``p``, ``R``.

    ``(tab, G, row)`` are the model's compiled kinematics
    (:meth:`~forcectl.admittance.RobotModel.kernel_tables`); the pose is exactly
    the model's ``frame_pose`` (the state stays within the limits, so q is finite).
    """
    rems_advance(X, i, j, u, lim, h, tau, stopped, stale)
    frame_pose_kernel(X[j, 0], tab, G, row, p, R)


@njit
def rems_read(
    X: NDArray[np.float64],
    i: int,
    z: NDArray[np.float64],
    zi: int,
    encoder_noise: float,
    velocity_noise: float,
    out: NDArray[np.float64],
    k: int,
) -> int:
    """Noisy encoder reading of state ``X[i] = [q, dq]`` into ``out[k] = [q + encoder_noise z, dq + velocity_noise z']``.

    ``z[zi:]`` are the next standard normal draws (n for q when
    ``encoder_noise > 0``, then n for dq when ``velocity_noise > 0``); returns
    the index after the draws used.
    """
    n = X.shape[2]
    if encoder_noise > 0.0:
        for m in range(n):
            out[k, 0, m] = X[i, 0, m] + encoder_noise * z[zi + m]
        zi += n
    else:
        out[k, 0, :] = X[i, 0, :]
    if velocity_noise > 0.0:
        for m in range(n):
            out[k, 1, m] = X[i, 1, m] + velocity_noise * z[zi + m]
        zi += n
    else:
        out[k, 1, :] = X[i, 1, :]
    return zi


@njit
def rems_command(dq: NDArray[np.float64], vmax: NDArray[np.float64], u: NDArray[np.float64], stopped: bool) -> bool:
    """Apply a velocity command: ``u = clip(dq, -vmax, vmax)`` (zero when ``stopped``).

    Returns False, leaving ``u`` untouched, if an element of ``dq`` is not finite.
    """
    n = dq.shape[0]
    for i in range(n):
        if not math.isfinite(dq[i]):
            return False
    for i in range(n):
        x = 0.0 if stopped else dq[i]
        v = vmax[i]
        u[i] = -v if x < -v else (v if x > v else x)
    return True


class SimulatedREMS(Robot):
    """Simulated REMS-like robot (see the module docstring for the dynamics).

    Args:
        model: Robot model; None loads ``forcectl.admittance.RobotModel.rems()``.
        q0: Initial configuration (default ``model.q_neutral``), must be within limits.
        time_constant: Actuator lag ``tau`` [s] (0.01 s).
        encoder_noise: Standard deviation of the reported joint positions [rad or m].
        velocity_noise: Standard deviation of the reported joint velocities [rad/s or m/s].
        seed: Seed of the encoder-noise generator.
        control_rate_hz: Rate at which commands are expected [Hz] (500).
        command_timeout_s: Watchdog: a command older than this is replaced by
            zero velocity [s] (default 0.05 s; ``math.inf`` disables it).
        t0: Initial time [s].
    """

    def __init__(
        self,
        model: Any = None,
        *,
        q0: ArrayLike | None = None,
        time_constant: float = 0.01,
        encoder_noise: float = 1e-5,
        velocity_noise: float = 1e-4,
        seed: int = 0,
        control_rate_hz: float = 500.0,
        command_timeout_s: float = 0.05,
        t0: float = 0.0,
    ):
        if model is None:
            from ..admittance import RobotModel

            model = RobotModel.rems()
        self._model = model
        self._control_rate_hz = check_positive("control_rate_hz", control_rate_hz)
        self.time_constant = check_positive("time_constant", time_constant)
        self._nq = int(model.nq)
        self._draws = 0  # noise draws per reading (n per noisy signal)
        self.encoder_noise = encoder_noise
        self.velocity_noise = velocity_noise
        self.command_timeout_s = float(command_timeout_s)
        if math.isnan(self.command_timeout_s) or self.command_timeout_s <= 0:
            raise ConfigError("command_timeout_s", command_timeout_s, "must be > 0 (math.inf disables the watchdog)")
        self._lo = np.array(model.q_lower, dtype=np.float64)
        self._hi = np.array(model.q_upper, dtype=np.float64)
        self._vmax = np.array(model.velocity_limits, dtype=np.float64)
        if self._nq != int(model.nv):
            raise ConfigError(
                "model", getattr(model, "name", model), "SimulatedREMS needs nq == nv (no free-flyer joints)"
            )
        q = np.array(model.q_neutral if q0 is None else q0, dtype=np.float64)
        q = as_finite_vector("q0", q, self._nq).copy()
        outside = (q < self._lo) | (q > self._hi)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise ConfigError(f"q0[{i}]", float(q[i]), f"outside the joint limits [{self._lo[i]}, {self._hi[i]}]")
        self._X = _Ring(self._nq)  # the true state [q, dq], one row per step
        self._X.w[0, 0] = q
        self._readings = _Ring(self._nq)  # the encoder readings, one row each (JointStates are views of them)
        tables = getattr(model, "kernel_tables", None)
        self._kin = tables() if callable(tables) else None  # the tool frame's compiled kinematics, or None
        self._u = np.zeros(self._nq)
        self._lim = np.ascontiguousarray(np.stack((self._lo, self._hi, self._vmax)))
        self._t = float(t0)
        self._cmd_t = float(t0)
        self._seq = 0
        self._rng = np.random.default_rng(seed)
        self._z = np.empty(0)  # block of encoder-noise draws, consumed from _zi on
        self._zi = 0
        self._true: JointState | None = None  # true_state of the current step, built on demand
        self._last_command_t = float(t0)

    # ------------------------------------------------------------------ simulator side
    @property
    def encoder_noise(self) -> float:
        """Standard deviation of the reported joint positions [rad or m] (assignable)."""
        return self._enc

    @encoder_noise.setter
    def encoder_noise(self, value: float) -> None:
        self._enc = check_positive("encoder_noise", value, allow_zero=True)
        self._draws = self._nq * ((self._enc > 0) + (getattr(self, "_vel", 0.0) > 0))

    @property
    def velocity_noise(self) -> float:
        """Standard deviation of the reported joint velocities [rad/s or m/s] (assignable)."""
        return self._vel

    @velocity_noise.setter
    def velocity_noise(self, value: float) -> None:
        self._vel = check_positive("velocity_noise", value, allow_zero=True)
        self._draws = self._nq * ((self._enc > 0) + (self._vel > 0))

    @property
    def t(self) -> float:
        """Hardware time [s] (advanced by :meth:`advance`)."""
        return self._t

    @property
    def true_state(self) -> JointState:
        """Noise-free state (for the simulator and tests), ``seq = -1``.

        A snapshot: the same object until the next :meth:`advance`.
        """
        js = self._true
        if js is None:  # a new step (a copy's snapshot holds its own arrays: it stays valid)
            X = self._X
            js = self._true = JointState(self._t, -1, X.r[X.k, 0], X.r[X.k, 1])
        return js

    @property
    def true_q(self) -> NDArray[np.float64]:
        """Noise-free joint positions (read-only; the values of ``true_state.q``), without building a JointState.

        The simulator's hot path (cheaper than ``true_state.q`` on a new step).
        A snapshot: later steps do not change it.
        """
        X = self._X
        return X.r[X.k, 0]

    @property
    def commanded_velocity(self) -> NDArray[np.float64]:
        """The velocity currently applied as the actuator target (clipped), a copy."""
        return self._u.copy()

    def advance(self, dt: float, q_out: NDArray[np.float64] | None = None) -> None:
        """Integrate the actuator lag and joint limits over ``dt`` seconds (> 0) (kernel :func:`rems_advance`).

        Args:
            dt: Step [s] (finite, > 0).
            q_out: A writable float64 (nq,) array that receives the new true joint
                positions (the values of :attr:`true_q`) in the same kernel call
                (:func:`rems_advance_into`; not checked). The simulator's hot path:
                compiled code takes a writable array faster than the read-only
                :attr:`true_q`, and no view is made.
        """
        h = float(dt)
        if not (h > 0 and math.isfinite(h)):
            raise InputError("dt", "step must be finite and > 0", value=dt)
        stale = self._t + h - self._cmd_t > self.command_timeout_s + 1e-12
        X = self._X
        j = X.k + 1
        if j == _ROWS:
            j = X.new_block()
        if q_out is None:
            rems_advance(X.w, X.k, j, self._u, self._lim, h, self.time_constant, self._stopped, stale)
        else:
            rems_advance_into(X.w, X.k, j, self._u, self._lim, h, self.time_constant, self._stopped, stale, q_out)
        X.k = j
        self._t += h
        self._true = None

    def kernel_steps(self, dt: float, n: int) -> RemsSteps:
        """The state of the next ``n`` steps of ``dt`` [s] for a compiled caller (:func:`rems_step`); rows for them are free.

        The simulated backends step the robot inside their own physics kernel
        (:func:`forcectl.sim.physics.physics_steps`); a caller reports the steps
        it took with :meth:`kernel_stepped`. Starting a new block of the ring
        early, when fewer than ``n`` rows are left, changes no value (a new block
        starts with the current state, as :meth:`advance` does when it is full).

        Raises:
            InputError: ``dt`` is not finite and > 0 (checked as in :meth:`advance`).
        """
        h = float(dt)
        if not (h > 0 and math.isfinite(h)):
            raise InputError("dt", "step must be finite and > 0", value=dt)
        X = self._X
        if X.k + n >= _ROWS:
            X.new_block()
        return RemsSteps(
            X.w,
            X.k,
            self._u,
            self._lim,
            self.time_constant,
            self._stopped,
            self._t,
            self._cmd_t,
            self.command_timeout_s,
        )

    def kernel_stepped(self, dt: float, n: int) -> None:
        """Take ``n`` steps of ``dt`` [s] a compiled caller made on :meth:`kernel_steps` (the clock as :meth:`advance`'s)."""
        h = float(dt)
        self._X.k += n
        for _ in range(n):
            self._t += h
        self._true = None

    def advance_with_pose(self, dt: float, p: NDArray[np.float64], R: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`advance`, then the tool-tip pose at the new true q into ``p`` and ``R`` (the simulator's hot path).

        Args:
            dt: Step [s] (finite, > 0; checked as in :meth:`advance`).
            p: Preallocated float64 (3,), receives the tool-tip position [m] (world).
            R: Preallocated float64 (3, 3), receives the tool rotation (world).

        Returns:
            The new true joint positions (read-only; the same array as
            ``true_state.q``). ``p`` and ``R`` are exactly ``model.tool_pose(q)``.

        One compiled call (:func:`rems_advance_pose`) when the model has compiled
        kinematics (``RobotModel.kernel_tables()``), else :meth:`advance` and
        ``model.tool_pose``. ``p`` and ``R`` are not checked.
        """
        kin = self._kin
        if kin is None:
            self.advance(dt)
            q = self.true_state.q
            pp, RR = self._model.tool_pose(q)
            p[:] = pp
            R[:] = RR
            return q
        h = float(dt)
        if not (h > 0 and math.isfinite(h)):
            raise InputError("dt", "step must be finite and > 0", value=dt)
        stale = self._t + h - self._cmd_t > self.command_timeout_s + 1e-12
        X = self._X
        j = X.k + 1
        if j == _ROWS:
            j = X.new_block()
        rems_advance_pose(
            X.w, X.k, j, self._u, self._lim, h, self.time_constant, self._stopped, stale, kin[0], kin[1], kin[2], p, R
        )
        X.k = j
        self._t += h
        self._true = None
        return X.r[j, 0]

    # ------------------------------------------------------------------ Robot interface
    def read_state(self) -> JointState:
        """Encoder reading at the current hardware time (noisy q and dq; kernel :func:`rems_read`)."""
        self._seq += 1
        need = self._draws
        if self._zi + need > self._z.shape[0]:  # next block; the leftover draws come first
            fresh = self._rng.standard_normal(_NOISE_BLOCK * max(need, 1))
            self._z = np.concatenate((self._z[self._zi :], fresh))
            self._zi = 0
        X, R = self._X, self._readings
        k = R.k + 1
        if k == _ROWS:
            k = R.new_block()
        self._zi = rems_read(X.w, X.k, self._z, self._zi, self._enc, self._vel, R.w, k)
        R.k = k
        r = R.r
        return JointState(self._t, self._seq, r[k, 0], r[k, 1], copy=False)  # rows never written again: no copy

    def command_velocity(self, dq: ArrayLike, t: float) -> None:
        """Command joint velocities ``dq`` at time ``t`` (see :meth:`Robot.command_velocity`).

        A finite float64 (nv,) array with a finite float time takes the compiled
        path (:func:`rems_command`); anything else, including every invalid
        command, goes through the checks of :meth:`Robot.command_velocity`.
        """
        if (
            type(dq) is np.ndarray
            and isinstance(t, float)
            and dq.shape == self._u.shape
            and dq.dtype == np.float64
            and math.isfinite(t)
            and rems_command(dq, self._vmax, self._u, self._stopped)
        ):
            self._last_command_t = float(t)
            self._cmd_t = self._t
            return
        super().command_velocity(dq, t)

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        rems_command(np.ascontiguousarray(dq, dtype=np.float64), self._vmax, self._u, False)
        self._cmd_t = self._t

    def _halt(self) -> None:
        """Zero the actuator target; the lag brings the joints to rest (time constant tau)."""
        self._u[:] = 0.0
        self._cmd_t = self._t
