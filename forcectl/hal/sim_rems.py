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
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from ..errors import ConfigError, InputError
from .base import JointState, Robot

__all__ = ["SimulatedREMS"]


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
        self.encoder_noise = check_positive("encoder_noise", encoder_noise, allow_zero=True)
        self.velocity_noise = check_positive("velocity_noise", velocity_noise, allow_zero=True)
        self.command_timeout_s = float(command_timeout_s)
        if math.isnan(self.command_timeout_s) or self.command_timeout_s <= 0:
            raise ConfigError("command_timeout_s", command_timeout_s, "must be > 0 (math.inf disables the watchdog)")
        self._lo = np.array(model.q_lower, dtype=np.float64)
        self._hi = np.array(model.q_upper, dtype=np.float64)
        self._vmax = np.array(model.velocity_limits, dtype=np.float64)
        self._nq = int(model.nq)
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
        self._q = q
        self._dq = np.zeros(self._nq)
        self._u = np.zeros(self._nq)
        self._t = float(t0)
        self._cmd_t = float(t0)
        self._seq = 0
        self._rng = np.random.default_rng(seed)
        self._last_command_t = float(t0)

    # ------------------------------------------------------------------ simulator side
    @property
    def t(self) -> float:
        """Hardware time [s] (advanced by :meth:`advance`)."""
        return self._t

    @property
    def true_state(self) -> JointState:
        """Noise-free state (for the simulator and tests), ``seq = -1``."""
        return JointState(self._t, -1, self._q, self._dq)

    @property
    def commanded_velocity(self) -> NDArray[np.float64]:
        """The velocity currently applied as the actuator target (clipped), a copy."""
        return self._u.copy()

    def advance(self, dt: float) -> None:
        """Integrate the actuator lag and joint limits over ``dt`` seconds (> 0)."""
        h = float(dt)
        if not (h > 0 and math.isfinite(h)):
            raise InputError("dt", "step must be finite and > 0", value=dt)
        if self._t + h - self._cmd_t > self.command_timeout_s + 1e-12 and self._u.any():
            self._u[:] = 0.0
        u = self._u
        a = math.exp(-h / self.time_constant)
        diff = self._dq - u
        q = self._q + u * h + diff * (self.time_constant * (1.0 - a))
        dq = u + diff * a
        np.clip(dq, -self._vmax, self._vmax, out=dq)
        lo = q <= self._lo
        hi = q >= self._hi
        if lo.any() or hi.any():
            q = np.clip(q, self._lo, self._hi)
            dq[lo & (dq < 0)] = 0.0
            dq[hi & (dq > 0)] = 0.0
        if self._stopped:
            dq[np.abs(dq) < 1e-9] = 0.0
        self._q = q
        self._dq = dq
        self._t += h

    # ------------------------------------------------------------------ Robot interface
    def read_state(self) -> JointState:
        """Encoder reading at the current hardware time (noisy q and dq)."""
        self._seq += 1
        q = self._q
        dq = self._dq
        if self.encoder_noise > 0:
            q = q + self.encoder_noise * self._rng.standard_normal(self._nq)
        if self.velocity_noise > 0:
            dq = dq + self.velocity_noise * self._rng.standard_normal(self._nq)
        return JointState(self._t, self._seq, q, dq)

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        np.clip(dq, -self._vmax, self._vmax, out=self._u)
        self._cmd_t = self._t

    def _halt(self) -> None:
        """Zero the actuator target; the lag brings the joints to rest (time constant tau)."""
        self._u[:] = 0.0
        self._cmd_t = self._t
