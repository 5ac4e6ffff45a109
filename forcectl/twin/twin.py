"""The digital twin: tool tip + anatomy + forces -> distances, closest and operating structure.

Per update the twin

1. maps the tip from the robot base to the patient frame with the registration
   ``T_patient_from_base`` (4 x 4 rigid): ``p = R x + t``;
2. reads the narrow-band signed distances ``phi_n(p)`` of every structure
   (:class:`~forcectl.twin.sdf.SignedDistanceField`) and reports them from the
   burr *surface*: ``d_n = phi_n(p) - r`` (touching means ``d_n <= 0``);
3. decides contact from the burr footprint on the current occupancy, exactly:
   a structure whose voxels the footprint covers gets ``d_n = min(d_n, 0)``.
   The footprint is only evaluated when it can be non-empty: the stored fields
   satisfy ``phi_n <= D_n + h_diag`` (``D_n`` the distance to the nearest voxel
   centre, ``h_diag`` the voxel diagonal; removal only increases ``D_n`` of bone),
   so ``min_n phi_n > r + h_diag`` proves the footprint empty;
4. drills (while ``drill_on``): removes the bone voxels in the footprint and
   counts critical voxels as injury (:class:`~forcectl.twin.drilling.BurrDrilling`);
5. refreshes the dirty bone fields when ``t - t_last_refresh >= 1 / refresh_rate_hz``;
6. classifies with :class:`~forcectl.classifier.StructureClassifier`: with
   ``|F_T| > C``, the operating structure is the closest critical structure within
   its margin (``d_n <= gamma_n``), else the closest bone structure within its
   margin (rule "critical_first"; "closest" is the literal rule).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from ..classifier import ClassifierResult, ClassifierRule, StructureClassifier
from ..config import StructureTable
from ..errors import ConfigError, InputError
from .anatomy import Anatomy
from .drilling import BurrContact, BurrDrilling, ReadOnlyMapping
from .sdf import DEFAULT_BAND_MARGIN, SignedDistanceField, as_point

__all__ = ["DigitalTwin", "TwinState"]


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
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


def _check_registration(T: ArrayLike | None) -> NDArray[np.float64]:
    if T is None:
        return np.eye(4)
    try:
        M = np.array(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError("registration", T, "expected a 4x4 rigid transform T_patient_from_base") from None
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise ConfigError(
            "registration", M.shape if M.shape != (4, 4) else "non-finite", "expected a finite 4x4 matrix"
        )
    if not np.allclose(M[3], [0, 0, 0, 1]):
        raise ConfigError("registration", M[3].tolist(), "last row must be [0, 0, 0, 1]")
    R = M[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ConfigError("registration", R.tolist(), "rotation part must be orthonormal with det +1 (rigid)")
    return M


class DigitalTwin:
    """Anatomy + signed distance fields + registration + drilling, updated once per control tick.

    Args:
        anatomy: The patient anatomy (for example ``temporal_bone_phantom()``).
        registration: 4 x 4 rigid ``T_patient_from_base`` [m]; identity when None.
        burr_radius: Burr radius r [m]. Default 1 mm.
        contact_threshold: C [N] of the classifier. Default 0.3.
        drilling: Whether ``update`` with ``drill_on`` removes bone and counts injury
            (False: a probe that never changes the anatomy). Default True.
        refresh_rate_hz: Rate of the dirty-region bone field refresh [Hz]. Default 50.
        table: Structure table for the classifier (thresholds, margins); must
            name the anatomy's structures in the same order. Default: the anatomy's.
        band: Narrow band of every field [m]; default per structure ``gamma_n + r + 0.5 mm``
            (3 mm for the critical structures, 1.5 mm for bone with a 1 mm burr; the bone
            fields are the ones refreshed while drilling, at a cost growing with the band cubed).
        classifier_rule: Operating-structure rule of the classifier, "critical_first"
            (default) or "closest" (see :mod:`forcectl.classifier`).

    Raises:
        ConfigError: a non-rigid registration, non-positive radius or rate, or a
            table whose names differ from the anatomy's.
    """

    def __init__(
        self,
        anatomy: Anatomy,
        *,
        registration: ArrayLike | None = None,
        burr_radius: float = 1e-3,
        contact_threshold: float = 0.3,
        drilling: bool = True,
        refresh_rate_hz: float = 50.0,
        table: StructureTable | None = None,
        band: float | None = None,
        classifier_rule: ClassifierRule = "critical_first",
    ):
        self.anatomy = anatomy
        self.table = table if table is not None else anatomy.structures
        if self.table.names != anatomy.structures.names:
            raise ConfigError(
                "table", self.table.names, f"must name the anatomy's structures in order {anatomy.structures.names}"
            )
        self.burr_radius = check_positive("burr_radius", burr_radius)
        self.refresh_rate_hz = check_positive("refresh_rate_hz", refresh_rate_hz)
        self.drilling_enabled = bool(drilling)
        self._T = _check_registration(registration)
        self.classifier = StructureClassifier(self.table, contact_threshold, classifier_rule)
        bands: float | list[float]
        if band is None:
            # each field only needs to be exact within its own margin of the burr surface
            bands = [max(float(m), 0.0) + self.burr_radius + DEFAULT_BAND_MARGIN for m in self.table.margins]
        else:
            bands = check_positive("band", band)
        self.fields = SignedDistanceField.build(anatomy, bands, burr_radius=self.burr_radius)
        self.burr = BurrDrilling(anatomy, self.fields, burr_radius=self.burr_radius)
        self.names = self.table.names
        self._contact_bound = self.burr_radius + float(np.linalg.norm(anatomy.spacing))
        self._Tt = tuple(tuple(float(x) for x in row) for row in self._T[:3])
        self._t = math.nan
        self._last_refresh = -math.inf
        self._period = 1.0 / self.refresh_rate_hz
        self._maps_version = -1
        self._injury: Mapping[str, int] = ReadOnlyMapping({})
        self._removed: Mapping[str, float] = ReadOnlyMapping({})
        self._empty = BurrContact((), 0, 0)

    # -- properties --------------------------------------------------------
    @property
    def registration(self) -> NDArray[np.float64]:
        """T_patient_from_base (a read-only copy)."""
        return _readonly(self._T.copy())

    @property
    def t(self) -> float:
        """Time of the last update [s] (NaN before the first)."""
        return self._t

    def base_to_patient(self, p_base: ArrayLike) -> NDArray[np.float64]:
        """Map a point from the robot base frame to the patient frame [m]."""
        x, y, z = self._point("tip_position_base", p_base)
        return np.array(self._transform(x, y, z))

    # -- internals -----------------------------------------------------------
    @staticmethod
    def _point(signal: str, p: ArrayLike) -> tuple[float, float, float]:
        x, y, z = as_point(signal, p)
        return x, y, z

    def _transform(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        a, b, c = self._Tt
        return (
            a[0] * x + a[1] * y + a[2] * z + a[3],
            b[0] * x + b[1] * y + b[2] * z + b[3],
            c[0] * x + c[1] * y + c[2] * z + c[3],
        )

    @staticmethod
    def _force(force_norm: float) -> float:
        try:
            F = float(force_norm)
        except (TypeError, ValueError):
            raise InputError("force_norm", "expected a number [N]", value=force_norm) from None
        if not math.isfinite(F) or F < 0:
            raise InputError("force_norm", "must be finite and >= 0 [N]", value=force_norm)
        return F

    def _maps(self) -> tuple[Mapping[str, int], Mapping[str, float]]:
        v = self.burr.version
        if v != self._maps_version:
            self._injury = self.burr.injury_voxels()
            self._removed = self.burr.removed_volume_mm3()
            self._maps_version = v
        return self._injury, self._removed

    def _state(
        self,
        t: float,
        p: tuple[float, float, float],
        phi: list[float],
        closest_guess: int,
        normal: tuple[float, float, float],
        F: float,
        contact: BurrContact,
        refreshed: bool,
    ) -> TwinState:
        d = np.array(phi)
        d -= self.burr_radius
        for idx in contact.structures:
            if d[idx] > 0.0:
                d[idx] = 0.0
        cls = self.classifier.classify(d, F)
        if cls.closest_index != closest_guess:
            _, g = self.fields.distance_and_gradient(p, cls.closest_index)
            nrm = _readonly(g)
        else:
            nrm = _readonly(np.array(normal))
        injury, removed = self._maps()
        d.setflags(write=False)
        return TwinState(
            t,
            _readonly(np.array(p)),
            d,
            self.names,
            cls.closest_name,
            cls.closest_distance,
            cls.name,
            cls,
            contact.in_contact,
            tuple(self.names[i] for i in contact.structures),
            nrm,
            injury,
            removed,
            contact.removed_voxels,
            refreshed,
        )

    # -- public API ------------------------------------------------------------
    def update(self, tip_position_base: ArrayLike, force_norm: float, t: float, *, drill_on: bool = True) -> TwinState:
        """Advance the twin to time ``t`` with the tip at ``tip_position_base``.

        Args:
            tip_position_base: Burr centre [m] in the robot base frame.
            force_norm: |F_T| [N], finite and >= 0.
            t: Time [s], finite and non-decreasing across updates.
            drill_on: Whether the drill spins (removal happens only when drilling
                is enabled on the twin and the burr overlaps bone).

        Returns:
            The new :class:`TwinState`.
        """
        x, y, z = self._point("tip_position_base", tip_position_base)
        F = self._force(force_norm)
        try:
            tt = float(t)
        except (TypeError, ValueError):
            raise InputError("t", "expected a time [s]", value=t) from None
        if not math.isfinite(tt):
            raise InputError("t", "must be finite [s]", value=t)
        if tt < self._t:
            raise InputError("t", f"went backwards from {self._t} s", value=tt)
        p = self._transform(x, y, z)
        phi, n, g = self.fields.distances_and_closest_normal(p)
        contact = self._empty
        if phi[n] <= self._contact_bound:
            if drill_on and self.drilling_enabled:
                contact = self.burr.drill(p)
            else:
                contact = self.burr.contact(p)
        refreshed = False
        if self.burr.dirty and tt - self._last_refresh >= self._period:
            self.burr.refresh()
            self._last_refresh = tt
            refreshed = True
            phi, n, g = self.fields.distances_and_closest_normal(p)
        self._t = tt
        return self._state(tt, p, phi, n, g, F, contact, refreshed)

    def query(self, tip_position_patient: ArrayLike, force_norm: float = 0.0) -> TwinState:
        """The twin's view of a tip at ``tip_position_patient`` [m, patient frame]; no side effects.

        No bone is removed, no field refreshed; contact is the footprint on the
        current occupancy. ``t`` of the result is the last update's time.
        """
        p = self._point("tip_position_patient", tip_position_patient)
        F = self._force(force_norm)
        phi, n, g = self.fields.distances_and_closest_normal(p)
        contact = self.burr.contact(p) if phi[n] <= self._contact_bound else self._empty
        return self._state(self._t, p, phi, n, g, F, contact, False)

    def refresh(self, t: float | None = None) -> int:
        """Refresh the dirty bone fields now; return the number of fields refreshed.

        Args:
            t: Time [s] recorded as the last refresh (for the rate schedule), or None.
        """
        done = self.burr.refresh()
        if t is not None:
            self._last_refresh = float(t)
        return done
