"""The simulated operator's fault handling: withdraw after a force fault, then reset.

A simulated session (:func:`~forcectl.sim.runner.run_session`) hands every tick
that carries a latched fault, and the tick after one, to a
:class:`SessionOperator`. It plays the person at the robot:

* after a fault it waits ``fault_reset_s`` and then asks for the reset,
  retrying every tick while the safety layer refuses it;
* when the fault is one the recovery mode handles
  (:meth:`forcectl.safety.recovery.RecoveryMode.applies`), the surgeon first
  pulls the tool back, which is all the robot admits, and asks for the reset
  once the tissue force is below the contact threshold, or after
  :data:`WITHDRAW_MAX_S` of withdrawing;
* the pull is re-aimed every control tick between the plan's approach and the
  tissue force felt now
  (:meth:`~forcectl.sim.backends.SimulatedSetup.steer_withdrawal`): the
  recovery law moves the tool only along the tissue force, so a pull along the
  approach alone would leave a burr loaded sideways stuck for good.

What it counts (faults, ticks stopped, ticks of admitted withdrawal) is a
:class:`FaultTally` that the session's result reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..loop import ControlLoop, LoopTick
    from .backends import SimulatedSetup

__all__ = ["WITHDRAW_MAX_S", "FaultTally", "SessionOperator"]

#: Longest withdrawal before the simulated operator tries the reset anyway [s].
WITHDRAW_MAX_S = 2.0


@dataclass
class FaultTally:
    """What the operator saw of the faults of one session.

    Attributes:
        faults: Faults latched (a fault that stays latched over many ticks counts once).
        fault_ticks: Control ticks with a latched fault.
        recovery_ticks: Of those, ticks in which the recovery mode admitted a withdrawal.
    """

    faults: int = 0
    fault_ticks: int = 0
    recovery_ticks: int = 0


class SessionOperator:
    """The operator of a simulated session (see the module docstring).

    Args:
        setup: The session's simulated backends (the surgeon's withdrawal is set there).
        loop: The session's control loop (the reset goes through it).
        fault_reset_s: Wait after a fault before the first reset [s]; None: never reset.
        tally: Where the faults are counted.
    """

    def __init__(self, setup: SimulatedSetup, loop: ControlLoop, fault_reset_s: float | None, tally: FaultTally):
        self.setup = setup
        self.loop = loop
        self.reset_s = fault_reset_s
        self.tally = tally
        #: Time [s] the current fault was first seen; None while no fault is latched.
        self.since: float | None = None
        self.C = float(setup.controller.gain_params.contact_threshold)
        self.recovery = setup.controller.recovery

    def after_tick(self, t: float, tick: LoopTick) -> None:
        """Count, withdraw and reset after the tick at ``t`` [s] (called for a faulted tick and the one after)."""
        tally = self.tally
        if tick.fault is None:
            self.since = None
            self.setup.withdrawing = False
            return
        tally.fault_ticks += 1
        tally.recovery_ticks += tick.recovery
        if self.since is None:
            self.since = t
            tally.faults += 1
            self.setup.withdrawing = self.recovery is not None and self.recovery.applies(tick.fault)
        if self.setup.withdrawing:
            self.setup.steer_withdrawal()  # the surgeon pulls away from the load felt now
        waited = t - self.since
        if self.reset_s is None or waited < self.reset_s - 1e-9:
            return
        if self.setup.withdrawing and tick.force_norm >= self.C and waited < self.reset_s + WITHDRAW_MAX_S:
            return
        # the operator acknowledges the stop; the reset is refused while the cause persists
        if self.loop.reset():
            self.since = None
            self.setup.withdrawing = False
