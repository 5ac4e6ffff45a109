"""The outcome of one control tick: :class:`TickResult` (built by :meth:`SituationalAwareController.step`).

A tick's scalars (time, gain, regime, |F_T|, the safety state) are the
result's own fields; its arrays and what the classifier decided (``dq``,
``distances``, ``tip``, ``twin``, ``operating``, ``U``, ``safety_limit``,
``fallback``) are read from its :attr:`TickResult.outputs`, an object with
those attributes (:class:`TickOutputs`): :class:`TickValues` where the tick's
Python stages computed them, the compiled tick's
:class:`~forcectl.compiled_tick.KernelOutputs` where its one compiled call
wrote them, which builds each on first access from the tick's read-only
output block. So a tick whose caller reads only some of them builds only
those.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING, NamedTuple, Protocol

import numpy as np
from numpy.typing import NDArray

from .errors import SafetyFault, SolverError
from .gains import Regime

if TYPE_CHECKING:
    from .classifier import ClassifierResult
    from .twin import TwinState

__all__ = ["FIELDS", "TickOutputs", "TickResult", "TickValues"]

_NO_TIMINGS: Mapping[str, float] = MappingProxyType({})


class TickOutputs(Protocol):
    """What a :class:`TickResult` reads from its outputs (see the attributes of :class:`TickResult`)."""

    @property
    def dq(self) -> NDArray[np.float64]: ...  # noqa: D102

    @property
    def operating(self) -> str | None: ...  # noqa: D102

    @property
    def U(self) -> float: ...  # noqa: D102

    @property
    def safety_limit(self) -> float: ...  # noqa: D102

    @property
    def fallback(self) -> bool: ...  # noqa: D102

    @property
    def distances(self) -> NDArray[np.float64]: ...  # noqa: D102

    @property
    def twin(self) -> TwinState | None: ...  # noqa: D102

    @property
    def tip(self) -> NDArray[np.float64] | None: ...  # noqa: D102

    @property
    def tip_patient(self) -> NDArray[np.float64] | None: ...  # noqa: D102


class TickValues(NamedTuple):
    """A tick's outputs as computed (the tick's Python stages): the attributes of :class:`TickResult` of the same names."""

    dq: NDArray[np.float64]
    operating: str | None
    U: float
    safety_limit: float
    fallback: bool
    distances: NDArray[np.float64]
    twin: TwinState | None = None
    tip: NDArray[np.float64] | None = None

    @property
    def tip_patient(self) -> NDArray[np.float64] | None:
        """The twin state's ``tip_patient`` (3,) [m], or None without a twin."""
        twin = self.twin
        return None if twin is None else twin.tip_patient


class TickResult(NamedTuple):
    """Outcome of one control tick (immutable).

    Attributes:
        t: Controller time [s].
        sigma: Gain used this tick (1.0 when assistance is off).
        regime: Gain-schedule regime ("free", "contact", "decay").
        force_norm: |F_T| [N].
        outputs: The tick's arrays and classification (:class:`TickOutputs`),
            read through the properties below.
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
        recovery: The command is a fault-recovery withdrawal (:mod:`forcectl.safety.recovery`):
            the fault stays latched, the drill off, only motion that lowers |F_T| is admitted.
    """

    t: float
    sigma: float
    regime: Regime
    force_norm: float
    outputs: TickOutputs
    fault: SafetyFault | None = None
    stopped: bool = False
    solver_error: SolverError | None = None
    timings: Mapping[str, float] = _NO_TIMINGS
    drill_enabled: bool = True
    hold: bool = False
    report: str = ""
    recovery: bool = False

    @property
    def dq(self) -> NDArray[np.float64]:
        """Commanded joint velocity (nv,) [rad/s or m/s], read-only; zeros on a fault or stop."""
        return self.outputs.dq

    @property
    def operating(self) -> str | None:
        """Name of the operating structure, or None."""
        return self.outputs.operating

    @property
    def U(self) -> float:
        """Force threshold in force [N]."""
        return self.outputs.U

    @property
    def safety_limit(self) -> float:
        """U + safety margin [N]."""
        return self.outputs.safety_limit

    @property
    def fallback(self) -> bool:
        """Contact without an operating structure (conservative U used)."""
        return self.outputs.fallback

    @property
    def distances(self) -> NDArray[np.float64]:
        """Signed distances used (table order) [m], read-only."""
        return self.outputs.distances

    @property
    def twin(self) -> TwinState | None:
        """The twin state, when a twin supplied the distances."""
        return self.outputs.twin

    @property
    def tip(self) -> NDArray[np.float64] | None:
        """Tool-tip position in the robot base frame (3,) [m], read-only; None when q was invalid."""
        return self.outputs.tip

    @property
    def tip_patient(self) -> NDArray[np.float64] | None:
        """The burr centre in the patient frame (3,) [m], read-only: ``twin.tip_patient`` without building the twin state; None without a twin."""
        return self.outputs.tip_patient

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
        [unit/s], drill switch and report; the rest as the attributes.
        """
        c = classification
        values = TickValues(dq, c.name, c.U, c.safety_limit, c.fallback, distances, twin, tip)
        # positional (the order of the fields): a keyword call costs the tick a microsecond
        return cls(t, sigma, regime, force_norm, values, None, False, None, timings, drill_enabled, False, report)


#: Every attribute of a :class:`TickResult` (its fields but ``outputs``, and what it reads from them).
FIELDS: tuple[str, ...] = (
    "t",
    "dq",
    "sigma",
    "regime",
    "operating",
    "U",
    "safety_limit",
    "fallback",
    "force_norm",
    "distances",
    "twin",
    "fault",
    "stopped",
    "solver_error",
    "timings",
    "drill_enabled",
    "hold",
    "report",
    "tip",
    "tip_patient",
    "recovery",
)
