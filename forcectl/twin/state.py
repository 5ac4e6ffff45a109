"""What the digital twin reports at one instant: :class:`TwinState`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..classifier import ClassifierResult
from ..errors import ConfigError

__all__ = ["TwinState"]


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
