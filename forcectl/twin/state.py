"""What the digital twin reports at one instant: :class:`TwinState`, and :class:`TwinTick`, a tick's state built on request."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from ..classifier import ClassifierResult
from ..errors import ConfigError

if TYPE_CHECKING:
    from ..classifier import StructureClassifier
    from .twin_kernel import TwinTickResult

__all__ = ["TickFixed", "TwinState", "TwinTick", "state_of_tick"]

#: What a twin's tick fixed, in this order: ``t`` [s], ``out`` (the kernel's read-only output, n + 6,:
#: distances, tip in the patient frame, normal), ``found`` (the kernel's result,
#: :data:`~forcectl.twin.twin_kernel.TwinTickResult`; after a refresh, with the refreshed closest,
#: operating and classified-closest indices and distance), ``in_contact`` (|F_T| > C), ``contacts``
#: (the names of the structures the footprint covered), ``normal`` (the closest structure's normal
#: (3,) when it is not ``out``'s own, else None), then the tick's ``injury_voxels``,
#: ``removed_volume_mm3`` and ``fields_refreshed``.
TickFixed = tuple[
    float,
    NDArray[np.float64],
    "TwinTickResult",
    bool,
    tuple[str, ...],
    "NDArray[np.float64] | None",
    Mapping[str, int],
    Mapping[str, float],
    bool,
]


@dataclass(frozen=True, init=False)
class TwinState:
    """The twin's view of one instant (immutable; arrays are read-only).

    Attributes:
        t: Time of the update [s] (for :meth:`DigitalTwin.query`, the last update's time, NaN before any).
        tip_patient: Burr centre in the patient frame [m], (3,).
        distances: Signed distances from the burr surface to every structure [m],
            table order, (n,); negative means the burr overlaps the structure.
        names: Structure names in table order.
        closest: Name of the closest structure (classifier tie-breaking).
        closest_distance: Its distance [m].
        operating: Name of the operating structure, or None.
        classification: The classifier's full result (U, safety limit, fallback, ...).
        in_contact: The burr footprint covers voxels of some structure (geometric
            contact, exact on the current occupancy).
        contacts: Names of the structures the footprint covers, table order.
        normal: Unit outward normal of the closest structure at the tip [patient
            frame], (3,); zeros where that field is clamped (far away).
        injury_voxels: Unique injured voxels per critical structure.
        removed_volume_mm3: Removed volume per structure [mm^3].
        removed_voxels: Bone voxels removed by this update.
        fields_refreshed: Whether this update refreshed the bone fields.
    """

    t: float
    tip_patient: NDArray[np.float64]
    distances: NDArray[np.float64]
    names: tuple[str, ...]
    closest: str
    closest_distance: float
    operating: str | None
    classification: ClassifierResult
    in_contact: bool
    contacts: tuple[str, ...]
    normal: NDArray[np.float64]
    injury_voxels: Mapping[str, int]
    removed_volume_mm3: Mapping[str, float]
    removed_voxels: int = 0
    fields_refreshed: bool = False

    def __init__(
        self,
        t: float,
        tip_patient: NDArray[np.float64],
        distances: NDArray[np.float64],
        names: tuple[str, ...],
        closest: str,
        closest_distance: float,
        operating: str | None,
        classification: ClassifierResult,
        in_contact: bool,
        contacts: tuple[str, ...],
        normal: NDArray[np.float64],
        injury_voxels: Mapping[str, int],
        removed_volume_mm3: Mapping[str, float],
        removed_voxels: int = 0,
        fields_refreshed: bool = False,
    ):
        # the fields stored straight into the instance's dictionary: the twin builds one state per tick,
        # and the frozen dataclass's generated __init__ (one object.__setattr__ per field) costs twice as much
        d = self.__dict__
        d["t"] = t
        d["tip_patient"] = tip_patient
        d["distances"] = distances
        d["names"] = names
        d["closest"] = closest
        d["closest_distance"] = closest_distance
        d["operating"] = operating
        d["classification"] = classification
        d["in_contact"] = in_contact
        d["contacts"] = contacts
        d["normal"] = normal
        d["injury_voxels"] = injury_voxels
        d["removed_volume_mm3"] = removed_volume_mm3
        d["removed_voxels"] = removed_voxels
        d["fields_refreshed"] = fields_refreshed

    def distance(self, name: str) -> float:
        """Distance [m] from the burr surface to structure ``name``."""
        try:
            return float(self.distances[self.names.index(name)])
        except ValueError:
            raise ConfigError("structure", name, f"unknown structure; the twin has {list(self.names)}") from None

    @property
    def total_injury_voxels(self) -> int:
        """Sum of the injured voxels over all critical structures."""
        return int(sum(self.injury_voxels.values()))


class TwinTick:
    """One tick of the twin, fixed when it happened: its :class:`TwinState` and classification built on first access.

    Made by :meth:`DigitalTwin.tick_view <forcectl.twin.DigitalTwin.tick_view>`
    once the tick has changed the twin (its time, a due refresh, the removal
    and injury snapshots, the normal of another closest structure). It holds
    only what that tick fixed (:data:`TickFixed`: the kernel's read-only
    output, its result tuple, the classifier's decision inputs and the
    snapshots), so the state it builds later is the state of that tick,
    whatever the twin did since. A caller that reads nothing of it (the
    controller's compiled tick, whose result is read when asked) builds
    nothing.

    Args:
        fixed: What the tick fixed (:data:`TickFixed`).
        owner: ``(names, classifier)`` of the twin (fixed at its construction).
    """

    __slots__ = ("_classification", "_decided", "_fixed", "_owner", "_state")

    def __init__(self, fixed: TickFixed, owner: tuple[tuple[str, ...], StructureClassifier]):
        self._fixed = fixed
        self._owner = owner
        self._classification: ClassifierResult | None = None
        self._decided: tuple[str | None, float] | None = None
        self._state: TwinState | None = None

    @property
    def t(self) -> float:
        """Time of the update [s]."""
        return self._fixed[0]

    @property
    def distances(self) -> NDArray[np.float64]:
        """Signed distances from the burr surface [m], table order (n,), read-only (see :class:`TwinState`)."""
        return self._fixed[1][: len(self._owner[0])]

    @property
    def tip_patient(self) -> NDArray[np.float64]:
        """Burr centre in the patient frame (3,) [m], read-only: the state's ``tip_patient``, without building the state."""
        n = len(self._owner[0])
        return self._fixed[1][n : n + 3]

    @property
    def operating(self) -> tuple[str | None, float]:
        """The classification's operating structure name (or None) and U [N], without building the classification."""
        decided = self._decided
        if decided is None:
            cls = self._classification
            decided = (cls.name, cls.U) if cls is not None else self._owner[1].operating(self._fixed[2][4])
            self._decided = decided
        return decided

    @property
    def classification(self) -> ClassifierResult:
        """The classifier's result of the tick (built once)."""
        cls = self._classification
        if cls is None:
            f, in_contact = self._fixed[2], self._fixed[3]
            cls = self._classification = self._owner[1].result(f[4], f[5], f[6], in_contact)
        return cls

    @property
    def state(self) -> TwinState:
        """The tick's :class:`TwinState` (built once)."""
        s = self._state
        if s is None:
            s = self._state = state_of_tick(self._fixed, self.classification, self._owner[0])
        return s


def state_of_tick(fixed: TickFixed, classification: ClassifierResult, names: tuple[str, ...]) -> TwinState:
    """The :class:`TwinState` of one tick from what it fixed (:data:`TickFixed`) and its classification."""
    t, out, found, _, contacts, normal, injury, removed, refreshed = fixed
    n = len(names)
    return TwinState(
        t,
        out[n : n + 3],
        out[:n],
        names,
        classification.closest_name,
        classification.closest_distance,
        classification.name,
        classification,
        found[1] > 0,
        contacts,
        normal if normal is not None else out[n + 3 :],
        injury,
        removed,
        found[2],
        refreshed,
    )
