r"""Fault recovery: after a latched force fault, let the surgeon withdraw the tool, nothing else.

When the hard force limit latched a fault (|F_T| above ``force_limit`` for
longer than ``force_sustain_s``, signal ``"F_T"``), the burr is loaded against
tissue and stopping alone traps it: the force never falls, so no reset can
succeed. The recovery mode admits exactly one kind of motion while the fault
stays latched and the drill stays off:

* direction: the unit vector :math:`n = F_T / |F_T|` of the tissue force on
  the tool (base frame), which points out of the tissue: moving along it lowers
  the penetration and so |F_T|; motion with any component into the tissue is
  refused (zero command);
* magnitude: the hand's push along that direction through the admittance
  ``gain`` [m/(s*N)], :math:`s = g\,(F_H \cdot n)`, capped at ``speed_limit``
  [m/s]; a hand pushing into the tissue (:math:`s \le 0`) gives zero;
* critical structures: when the closest structure is critical and within its
  margin, a withdrawal direction pointing towards it (:math:`v \cdot n_c < 0`,
  ``n_c`` its outward normal in the base frame) is refused;
* below ``min_force_N`` there is no reliable direction: zero command (the cause
  is gone by then, and a reset is what the operator does next).

The tip velocity :math:`v = \min(s, v_{max})\,n` is turned into joint rates by
damped least squares on the tool Jacobian (orientation rows asked to stay
still, weighted by ``angular_weight``); the result is re-checked (its tip
velocity must still point along ``n`` and stay under the cap) and then goes
through the safety layer's limiter like every command
(:meth:`~forcectl.safety.SafetySupervisor.finish_recovery`: joint caps,
braking, acceleration from the previous command).

Only faults whose signal is in ``signals`` (default ``("F_T",)``) and only
ticks whose inputs are valid and fresh with no other cause present enter
recovery (:meth:`~forcectl.safety.SafetySupervisor.recovery_allowed`); any
other fault keeps the robot stopped. The mode ends with a successful
:meth:`~forcectl.controller.SituationalAwareController.reset`, which the
supervisor grants only once |F_T| is back under the limit.

Why only along ``n`` (and not the hand's push with its into-tissue part
removed, :math:`v \cdot n \ge 0`): the guarantee is that every admitted motion
lowers the penetration, to first order, at the loaded contact. A motion
perpendicular to ``n`` (an axial pull on a burr wedged sideways) slides the
stopped burr along the wall: the force need not fall and on a curved cavity it
can rise, with nothing the law could check. The operator therefore has to pull
*away from the load*; any pull with a component along ``n`` is admitted, at the
speed that component asks for. The simulated surgeon does so
(:meth:`~forcectl.sim.surgeons.SimulatedSurgeon.withdrawal_wrench`: between the
approach and the felt force).

Limits: the direction comes from the *measured* tissue force, so a drifting or
biased drill sensor steers the withdrawal (the drift is bounded by the sensor
checks: a saturated or flagged sensor stops recovery); the critical-structure
check uses only the closest structure (the twin's normal), and the withdrawal
is the straight line along the force, not a planned path out of a cavity. A
pull perpendicular to the force (for instance exactly along the tool's axis
while the burr is loaded sideways) is refused, and a pull at a steep angle to
it moves the tool only at ``gain`` times its small component along ``n``: a
hand that does not push away from the load does not free the tool.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import ConfigError, SafetyFault

__all__ = ["RecoveryCommand", "RecoveryMode", "RecoveryParams"]


@dataclass(frozen=True)
class RecoveryParams:
    """Parameters of the recovery mode (validated at construction).

    Attributes:
        speed_limit: Tool-tip speed cap while recovering [m/s]. Default 2 mm/s.
        gain: Tip speed per newton of hand force along the withdrawal direction
            [m/(s*N)]. Default 1.5 mm/(s*N) (sigma_low 0.3 times the default admittance 5 mm/(s*N)).
        min_force_N: Below this |F_T| there is no withdrawal direction [N]. Default 0.3 (the contact threshold).
        angular_weight: Weight of the orientation rows of the Jacobian in the
            least-squares solve [m/rad]. Default 0.05.
        damping: Damping of the least-squares solve [m/s per unit/s]. Default 1e-4.
        signals: Fault signals that enter recovery. Default ("F_T",): the hard force limit.
    """

    speed_limit: float = 2e-3
    gain: float = 1.5e-3
    min_force_N: float = 0.3
    angular_weight: float = 0.05
    damping: float = 1e-4
    signals: tuple[str, ...] = ("F_T",)

    def __post_init__(self) -> None:
        for name in ("speed_limit", "gain", "min_force_N", "angular_weight", "damping"):
            object.__setattr__(self, name, check_positive(f"recovery.{name}", getattr(self, name)))
        sig = tuple(self.signals)
        if not sig or not all(isinstance(x, str) and x for x in sig):
            raise ConfigError("recovery.signals", self.signals, "expected a non-empty list of fault signal names")
        object.__setattr__(self, "signals", sig)


@dataclass(frozen=True)
class RecoveryCommand:
    """One recovery tick's command before the safety layer's limiter.

    Attributes:
        dq: Joint velocity (nv,) [unit/s]; zeros when refused.
        v_tip: Its tool-tip velocity, base frame (3,) [m/s].
        direction: The withdrawal direction n (3,), zeros without one.
        refused: Why the command is zero ("" when moving).
    """

    dq: NDArray[np.float64]
    v_tip: NDArray[np.float64]
    direction: NDArray[np.float64]
    refused: str


class RecoveryMode:
    """The withdrawal law of the recovery mode (see the module docstring).

    Args:
        params: The parameters (defaults when None).
    """

    def __init__(self, params: RecoveryParams | None = None):
        if params is not None and not isinstance(params, RecoveryParams):
            raise ConfigError("recovery", params, "expected RecoveryParams or None")
        self.params = params if params is not None else RecoveryParams()
        w = self.params.angular_weight
        self._W = np.array([1.0, 1.0, 1.0, w, w, w])

    def applies(self, fault: SafetyFault | None) -> bool:
        """True when ``fault`` is one that recovery handles (its signal is in ``params.signals``)."""
        return fault is not None and fault.signal in self.params.signals

    def _zero(self, nv: int, n: NDArray[np.float64], why: str) -> RecoveryCommand:
        return RecoveryCommand(np.zeros(nv), np.zeros(3), n, why)

    def command(
        self,
        J: NDArray[np.float64],
        F_H: NDArray[np.float64],
        F_T: NDArray[np.float64],
        critical_normal: NDArray[np.float64] | None = None,
    ) -> RecoveryCommand:
        """The withdrawal command for one tick (validated, finite inputs from the safety check).

        Args:
            J: Tool-tip Jacobian (6, nv) at the measured q [m/unit, rad/unit].
            F_H: Hand wrench (6,) [N, N*m], base axes at the tip.
            F_T: Tissue force on the tool (3,) [N], base axes.
            critical_normal: Outward unit normal (3,) of a critical structure within
                its margin, base axes, or None.
        """
        p = self.params
        nv = int(J.shape[1])
        f = math.sqrt(float(F_T @ F_T))
        if not f >= p.min_force_N:
            return self._zero(nv, np.zeros(3), f"|F_T| {f:.3g} N below {p.min_force_N} N: no withdrawal direction")
        n = np.asarray(F_T, dtype=np.float64) / f
        s = p.gain * float(F_H[:3] @ n)
        if s <= 0.0:
            return self._zero(nv, n, "the hand pushes into the tissue")
        v = min(s, p.speed_limit) * n
        if critical_normal is not None and float(v @ critical_normal) < 0.0:
            return self._zero(nv, n, "the withdrawal direction points towards a critical structure")
        A = J * self._W[:, None]
        b = np.zeros(6)
        b[:3] = v
        dq = np.linalg.solve(A.T @ A + p.damping**2 * np.eye(nv), A.T @ b)
        v_tip = J[:3] @ dq
        along = float(v_tip @ n)
        if not (along > 0.0 and np.all(np.isfinite(dq))):
            return self._zero(nv, n, "no joint motion withdraws along the force")
        speed = math.sqrt(float(v_tip @ v_tip))
        if speed > p.speed_limit:
            scale = p.speed_limit / speed
            dq = dq * scale
            v_tip = v_tip * scale
        return RecoveryCommand(dq, v_tip, n, "")
