"""The outcome of one control tick: :class:`TickResult` (built by :meth:`SituationalAwareController.step`)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

from .errors import SafetyFault, SolverError
from .gains import Regime

if TYPE_CHECKING:
    from .classifier import ClassifierResult
    from .twin import TwinState

__all__ = ["TickResult"]

_NO_TIMINGS: Mapping[str, float] = MappingProxyType({})


class TickResult(NamedTuple):
    """Outcome of one control tick (immutable).

    Attributes:
        t: Controller time [s].
        dq: Commanded joint velocity (nv,) [rad/s or m/s]; zeros on a fault or stop.
        sigma: Gain used this tick (1.0 when assistance is off).
        regime: Gain-schedule regime ("free", "contact", "decay").
        operating: Name of the operating structure, or None.
        U: Force threshold in force [N].
        safety_limit: U + safety margin [N].
        fallback: Contact without an operating structure (conservative U used).
        force_norm: |F_T| [N].
        distances: Signed distances used (table order) [m], read-only.
        twin: The twin state, when a twin supplied the distances.
        fault: The latched fault, or None.
        stopped: True when the command was forced to zero (fault, stale data, solver failure,
            not engaged).
        solver_error: The solver failure of this tick, if any.
        timings: Seconds spent per part: "safety" (the check and, stage by stage, the
            finish; with the twin's whole tick, the check's Python part before the call),
            "tick" (the compiled call of a tick with the twin, with its states built),
            "twin", "gains", "solver" (where those stages ran in Python), "total".
        drill_enabled: False in the FAULT state: the drill must be switched off.
        hold: Stopped because a sensor's data is stale (not a latched fault).
        report: What the safety layer limited or why it stopped ("" when nothing).
        tip: Tool-tip position in the robot base frame (3,) [m], read-only; None when q was invalid.
        recovery: The command is a fault-recovery withdrawal (:mod:`forcectl.safety.recovery`):
            the fault stays latched, the drill off, only motion that lowers |F_T| is admitted.
    """

    t: float
    dq: NDArray[np.float64]
    sigma: float
    regime: Regime
    operating: str | None
    U: float
    safety_limit: float
    fallback: bool
    force_norm: float
    distances: NDArray[np.float64]
    twin: TwinState | None = None
    fault: SafetyFault | None = None
    stopped: bool = False
    solver_error: SolverError | None = None
    timings: Mapping[str, float] = _NO_TIMINGS
    drill_enabled: bool = True
    hold: bool = False
    report: str = ""
    tip: NDArray[np.float64] | None = None
    recovery: bool = False

    @classmethod
    def commanded(
        cls,
        t: float,
        force_norm: float,
        dq: NDArray[np.float64],
        drill_enabled: bool,
        report: str,
        sigma: float,
        regime: Regime,
        classification: ClassifierResult,
        distances: NDArray[np.float64],
        twin: TwinState | None,
        tip: NDArray[np.float64],
        timings: Mapping[str, float],
    ) -> TickResult:
        """The result of a tick that commanded the limited admittance velocity (no fault, not stopped).

        ``t`` and ``force_norm``: the tick's checked time [s] and |F_T| [N];
        ``dq``, ``drill_enabled``, ``report``: the safety outcome's command
        [unit/s], drill switch and report; the rest as the fields.
        """
        return cls(  # positional (the order of the fields): a keyword call costs the tick a microsecond
            t,
            dq,
            sigma,
            regime,
            classification.name,
            classification.U,
            classification.safety_limit,
            classification.fallback,
            force_norm,
            distances,
            twin,
            None,  # fault
            False,  # stopped
            None,  # solver_error
            timings,
            drill_enabled,
            False,  # hold
            report,
            tip,
        )
