"""The simulated surgeon's hands in ``forcectl run``: the deadman, the withdrawal after a force fault, the reset.

The simulated backends of :mod:`forcectl.lab` give the robot to a simulated
surgeon who behaves like the one of the simulated sessions
(:mod:`forcectl.sim.runner`):

* the surgeon takes the tool and presses the deadman ``grab_s`` after the
  run's first tick (after the tare, so the tare sees nobody holding the tool);
* after a latched fault the surgeon waits ``fault_reset_s``; when the fault is
  one the recovery mode handles (:mod:`forcectl.safety.recovery`, the hard
  force limit), the hand pulls the tool back out between the plan's approach
  and the felt tissue force (the robot admits only motion along that force;
  :meth:`forcectl.sim.surgeons.SimulatedSurgeon.withdrawal_wrench`) until the tissue force is below the contact
  threshold, for at most :data:`~forcectl.sim.operator.WITHDRAW_MAX_S`;
* then the surgeon presses the reset (:meth:`forcectl.loop.ControlLoop.reset`,
  the same action as ``r`` + Enter or :meth:`forcectl.lab.Lab.reset`),
  retrying every ``fault_reset_s`` while the safety layer refuses; the deadman
  stays pressed throughout, so a successful reset resumes the assistance.

The runner calls :meth:`SimulatedOperator.after_tick` after every tick
(``RobotBackend.after_tick``); the physics reads :attr:`grabbed` and
:attr:`withdrawing`.
"""

from __future__ import annotations

import math
from typing import Any

from .._checks import check_positive

__all__ = ["SimulatedOperator"]


class SimulatedOperator:
    """The simulated surgeon's deadman and fault handling (see the module docstring).

    Args:
        grab_s: Delay from the first deadman query to the grab [s].
        fault_reset_s: Wait after a fault before withdrawing ends and the reset is tried, and between
            refused resets [s].
        withdraw_max_s: Longest withdrawal before the reset is tried anyway [s]
            (default: the simulated sessions' :data:`~forcectl.sim.operator.WITHDRAW_MAX_S`).
    """

    def __init__(self, grab_s: float = 0.3, fault_reset_s: float = 0.5, withdraw_max_s: float | None = None):
        from ..sim.operator import WITHDRAW_MAX_S

        self.grab_s = check_positive("grab_s", grab_s, allow_zero=True)
        self.fault_reset_s = check_positive("fault_reset_s", fault_reset_s)
        self.withdraw_max_s = check_positive(
            "withdraw_max_s", WITHDRAW_MAX_S if withdraw_max_s is None else withdraw_max_s
        )
        self._grab_at: float | None = None
        #: True once the hand holds the tool (the physics applies the hand's wrench only then).
        self.grabbed = False
        #: True while the hand pulls the tool back out after a force fault.
        self.withdrawing = False
        self._since = math.nan  # time of the fault (or of the last refused reset)
        #: Faults seen, resets tried and resets refused.
        self.faults = 0
        self.resets = 0
        self.refused = 0

    def deadman(self, now: float) -> bool:
        """The deadman input at time ``now`` [s]: pressed from ``grab_s`` after the first query on."""
        if self._grab_at is None:
            self._grab_at = now + self.grab_s
        self.grabbed = now >= self._grab_at
        return self.grabbed

    def after_tick(self, loop: Any, tick: Any) -> None:
        """Watch the robot after every tick: withdraw after a force fault, then reset.

        Args:
            loop: The :class:`~forcectl.loop.ControlLoop` (its recovery mode, ``reset()``).
            tick: The tick's :class:`~forcectl.loop.LoopTick`.
        """
        if tick.fault is None:
            self._since = math.nan
            self.withdrawing = False
            return
        t = float(tick.t)
        if math.isnan(self._since):
            self._since = t
            self.faults += 1
            recovery = loop.controller.recovery
            self.withdrawing = recovery is not None and recovery.applies(tick.fault)
        waited = t - self._since
        if waited < self.fault_reset_s - 1e-9:
            return
        C = float(loop.controller.gain_params.contact_threshold)
        if self.withdrawing and tick.force_norm >= C and waited < self.fault_reset_s + self.withdraw_max_s:
            return
        self.resets += 1
        if loop.reset():
            self._since = math.nan
            self.withdrawing = False
        else:  # the cause persists: keep withdrawing (when it applies) and try again in fault_reset_s
            self.refused += 1
            self._since = t
