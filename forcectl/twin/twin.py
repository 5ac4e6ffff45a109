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

Steps 1-4 and 6 are one call of a compiled kernel
(:func:`~forcectl.twin.twin_kernel.twin_tick`, built from the fields',
drilling model's and classifier's own kernels, so each algorithm has one
implementation). Step 5 runs only when due and bone is dirty; such a tick then
queries the refreshed fields and repeats the finish and step 6 from Python (the
kernel skips them when bone was dirty before it), every other tick is the fused
call alone. The kernel reads the parts' state through their ``kernel_state``
(named records, documented by each part's kernel module) and the twin's own
constants from one :data:`~forcectl.twin.twin_kernel.TWIN_DTYPE` record.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive, real_number
from .._mapping import ReadOnlyMapping
from .._records import record_bytes, records
from ..classifier import ClassifierRule, StructureClassifier, classify_distances
from ..config import StructureTable
from ..errors import ConfigError, InputError
from .anatomy import Anatomy
from .drilling import BurrDrilling
from .field_kernels import query_fields
from .sdf import DEFAULT_BAND_MARGIN, SignedDistanceField, as_point
from .state import TickFixed, TwinState, TwinTick, state_of_tick
from .twin_kernel import TWIN_DTYPE, TwinTickResult, finish_distances, to_patient, twin_tick

__all__ = ["DigitalTwin", "TwinState", "TwinTick"]


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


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
        ConfigError: an anatomy that is not an Anatomy, a non-rigid registration,
            non-positive radius or rate, or a table whose names differ from the anatomy's.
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
        if not isinstance(anatomy, Anatomy):
            raise ConfigError("anatomy", type(anatomy).__name__, "expected a forcectl.twin.Anatomy")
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
        lo, hi = anatomy.bounds()
        pad = float(np.max(np.atleast_1d(bands))) + float(np.linalg.norm(anatomy.spacing))
        self._query_box = (lo - pad, hi + pad)  # where query() has meaningful distances (_inside_anatomy)
        self._t = math.nan
        self._last_refresh = -math.inf
        self._unfused_ticks = 0  # ticks classified from Python after a refresh (see _run); the rest are fused
        self._period = 1.0 / self.refresh_rate_hz
        self._removed_version = -1
        self._injury_version = -1
        self._injury: Mapping[str, int] = ReadOnlyMapping({})
        self._removed: Mapping[str, float] = ReadOnlyMapping({})
        self._contacts: dict[int, tuple[str, ...]] = {0: ()}
        self._owner = (self.names, self.classifier)  # what a TwinTick reads of the twin (fixed)
        self._pack()

    def _pack(self) -> None:
        """The tick kernel's state arguments: the twin's record, then the parts' kernel state (see ``twin_tick``)."""
        record = record_bytes(TWIN_DTYPE, 1)
        rec = records(record, TWIN_DTYPE)[0]
        rec["patient_from_base"] = self._T[:3]
        rec["burr_radius"] = self.burr_radius
        rec["contact_bound"] = self._contact_bound
        self._record = record
        query_record = record.copy()  # query(): the same kernel with the identity transform (exact)
        records(query_record, TWIN_DTYPE)[0]["patient_from_base"] = np.eye(4)[:3]
        parts = (*self.fields.kernel_state, *self.burr.kernel_state, *self.classifier.kernel_state)
        self._tick_state = (record, *parts)
        self._query_state = (query_record, *parts)
        self._n = len(self.names)

    # -- properties --------------------------------------------------------
    @property
    def registration(self) -> NDArray[np.float64]:
        """T_patient_from_base (a read-only copy)."""
        return _readonly(self._T.copy())

    @property
    def t(self) -> float:
        """Time of the last update [s] (NaN before the first)."""
        return self._t

    def surface_normal(self, index: int, tip_patient: ArrayLike) -> tuple[float, NDArray[np.float64]] | None:
        """Distance from the burr surface to structure ``index`` and its outward unit normal in the base frame.

        Read from the structure's current field (refreshed by the drilling) at
        the burr centre ``tip_patient`` [m, patient frame], for example
        ``TwinState.tip_patient``. Returns ``(d, n_base)``: ``d = phi - r`` [m]
        (no contact rule: see ``TwinState.distances``) and ``n_base`` (3,), the
        field's gradient direction rotated into the robot base frame (moving the
        tip along it moves away from the structure). None where the field gives
        no gradient: beyond its narrow band or its box, or in a cell touching
        the clamp (gradient norm below 0.2), so a caller never gets a NaN or a
        meaningless direction there. No state change.
        """
        d, g = self.fields.distance_and_gradient(tip_patient, index, normalize=False)
        gn = math.sqrt(float(g @ g))
        if not (gn >= 0.2 and d < self.fields.bands[index]):
            return None
        n_base = self._T[:3, :3].T @ (g / gn)
        return d - self.burr_radius, n_base

    def base_to_patient(self, p_base: ArrayLike) -> NDArray[np.float64]:
        """Map a point from the robot base frame to the patient frame [m]."""
        x, y, z = as_point("tip_position_base", p_base)
        return np.array(to_patient(self._record, x, y, z))

    # -- internals -----------------------------------------------------------
    def _inside_anatomy(self, signal: str, x: float, y: float, z: float) -> None:
        """Refuse a patient-frame point farther outside the volume than the widest field band.

        Out there every field reads "farther than its band": the distances would
        look ordinary but mean nothing, so the query says where the anatomy is.
        """
        lo, hi = self._query_box
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
            return
        raise InputError(
            signal,
            f"outside the anatomy: its volume spans ({', '.join(f'{v:.4g}' for v in lo)}) .. "
            f"({', '.join(f'{v:.4g}' for v in hi)}) m in the patient frame "
            "(with the fields' band); a query there has no meaningful distances",
            value=(x, y, z),
        )

    @staticmethod
    def _force(force_norm: float) -> float:
        F = force_norm if type(force_norm) is float else real_number("force_norm", force_norm, "N")
        if not 0.0 <= F < math.inf:  # also refuses NaN
            raise InputError("force_norm", "must be finite and >= 0 [N]", value=force_norm)
        return F

    def _contact_names(self, touched: int, mask: int) -> tuple[str, ...]:
        if touched == 0:
            return ()
        t = self._contacts.get(mask) if self._n <= 62 else None
        if t is None:
            t = tuple(self.names[i] for i in self.burr.structures_of(touched, mask))
            if self._n <= 62:
                self._contacts[mask] = t
        return t

    def _run(
        self, state: tuple[Any, ...], x: float, y: float, z: float, F: float, t: float, mode: int, refresh_due: bool
    ) -> TwinState:
        """The tick from validated inputs: one fused kernel call (plus the refresh when due) and the state.

        ``state``: the kernel's state arguments (``_tick_state`` or ``_query_state``).
        """
        out = np.empty(self._n + 6)
        found = twin_tick(x, y, z, mode, F, refresh_due, out, *state)
        out.setflags(write=False)  # the state's arrays are its views
        return self.tick_state(out, found, F, t, refresh_due)

    def tick_state(
        self, out: NDArray[np.float64], found: TwinTickResult, F: float, t: float, refresh_due: bool
    ) -> TwinState:
        """The :class:`TwinState` of a tick whose :func:`~forcectl.twin.twin_kernel.twin_tick` call ran.

        :meth:`tick_view`'s state, built at once (arguments and effects as
        there); :meth:`update` returns it.
        """
        fixed = self._advance(out, found, F, t, refresh_due)
        f = fixed[2]  # the kernel's result (refreshed)
        return state_of_tick(fixed, self.classifier.result(f[4], f[5], f[6], fixed[3]), self.names)

    def tick_view(
        self, out: NDArray[np.float64], found: TwinTickResult, F: float, t: float, refresh_due: bool
    ) -> TwinTick:
        """The tick of a :func:`~forcectl.twin.twin_kernel.twin_tick` call that ran: the twin moved on, the state on request.

        For compiled callers that ran the kernel themselves (the controller's
        fused tick). ``out`` and ``found``: the kernel's output array, made
        read-only by the caller (the state's arrays are its views), and its
        result tuple; ``F`` [N] and ``refresh_due`` as given to the kernel
        (``refresh_due`` from :meth:`begin_tick`), ``t`` [s] the time
        :meth:`begin_tick` checked, which becomes the twin's time. When the
        refresh was due and bone is dirty after the footprint, the kernel
        left the distances unfinished: the dirty fields are refreshed here,
        then the tip queried, the distances finished and classified again,
        on the refreshed fields (into a copy of ``out``, whose views the
        state then holds). Everything the state needs from the twin's
        changing parts (the removal and injury snapshots, the normal of a
        closest structure other than the kernel's) is taken now; the
        :class:`TwinTick` builds the :class:`TwinState` from it when asked.
        """
        return TwinTick(self._advance(out, found, F, t, refresh_due), self._owner)

    def _advance(
        self, out: NDArray[np.float64], found: TwinTickResult, F: float, t: float, refresh_due: bool
    ) -> TickFixed:
        """The tick's effects on the twin (see :meth:`tick_view`) and what they fixed: :class:`TwinTick`'s arguments."""
        self._t = t
        closest, touched, removed, mask, op, cc, d_cc, removals, injuries, dirty = found
        refreshed = refresh_due and dirty
        if refreshed:  # query again on the refreshed fields, then finish and classify
            out = out.copy()
            closest, op, cc = self._refresh_and_classify(out, F, t, touched)
            found = (closest, touched, removed, mask, op, cc, float(out[cc]), removals, injuries, dirty)
            out.setflags(write=False)  # the views below are read-only too
        nrm = None  # the kernel's own: the closest structure's
        if cc != closest:  # the contact rule made another structure the closest: its normal
            n = self._n
            _, nrm = self.fields.distance_and_gradient(out[n : n + 3], cc)
            nrm.setflags(write=False)
        if removals != self._removed_version:  # snapshots only when their counts changed
            self._removed = self.burr.removed_volume_mm3()
            self._removed_version = removals
        if injuries != self._injury_version:
            self._injury = self.burr.injury_voxels()
            self._injury_version = injuries
        contacts = self._contacts.get(mask) or self._contact_names(touched, mask) if touched else ()
        in_contact = F > self.classifier.contact_threshold
        return t, out, found, in_contact, contacts, nrm, self._injury, self._removed, refreshed

    def _refresh_and_classify(self, out: NDArray[np.float64], F: float, t: float, touched: int) -> tuple[int, int, int]:
        """Refresh the dirty fields, then query, finish and classify again into ``out``: (closest, op, cc)."""
        n = self._n
        d = out[:n]
        self.burr.refresh()
        self._last_refresh = t
        self._unfused_ticks += 1
        values, layout, vfp = self.fields.kernel_state
        closest = query_fields(
            values, layout, vfp, float(out[n]), float(out[n + 1]), float(out[n + 2]), d, out[n + 3 :]
        )
        finish_distances(d, self.burr_radius, self.burr.kernel_state.structures, touched)
        op, cc, _ = classify_distances(d, F, *self.classifier.kernel_state)
        return int(closest), int(op), int(cc)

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

        Raises:
            InputError: the tip is not 3 finite coordinates (text is not a
                point), the force is not a finite number >= 0, or ``t`` is not
                finite or went backwards.
        """
        x, y, z = as_point("tip_position_base", tip_position_base)
        F = self._force(force_norm)
        tt, mode, refresh_due = self._begin(t, drill_on)
        return self._run(self._tick_state, x, y, z, F, tt, mode, refresh_due)

    def begin_tick(self, t: float, *, drill_on: bool = True) -> tuple[int, bool]:
        """Start the update at time ``t``: ``(mode, refresh_due)`` for :func:`~forcectl.twin.twin_kernel.twin_tick`.

        The first part of :meth:`update`, for a compiled caller that runs the
        twin's kernel itself with :attr:`tick_kernel_state` and then builds the
        state with :meth:`tick_state` (which makes ``t`` the twin's time; a
        tick whose kernel did not run leaves the twin as it was). ``mode``: 2
        drill (``drill_on`` and drilling enabled), else 1 (contact only);
        ``refresh_due``: the refresh period has passed since the last refresh.

        Raises:
            InputError: ``t`` is not finite or went backwards.
        """
        _, mode, refresh_due = self._begin(t, drill_on)
        return mode, refresh_due

    def _begin(self, t: float, drill_on: bool) -> tuple[float, int, bool]:
        """``t`` checked (finite, not before the twin's time) as a float [s], the kernel's mode and refresh_due."""
        tt = t if type(t) is float else real_number("t", t, "s")
        if not math.isfinite(tt):
            raise InputError("t", "must be finite [s]", value=t)
        if tt < self._t:
            raise InputError("t", f"went backwards from {self._t} s", value=tt)
        return tt, 2 if drill_on and self.drilling_enabled else 1, tt - self._last_refresh >= self._period

    @property
    def tick_kernel_state(self) -> tuple[Any, ...]:
        """The state arguments of :func:`~forcectl.twin.twin_kernel.twin_tick` after ``out`` (shared, not copied).

        The twin's :data:`~forcectl.twin.twin_kernel.TWIN_DTYPE` record, then the
        fields', the drilling model's and the classifier's ``kernel_state``:
        ``twin_tick(x, y, z, mode, F, refresh_due, out, *twin.tick_kernel_state)``
        is the kernel part of :meth:`update` (see :meth:`begin_tick`, :meth:`tick_state`).
        """
        return self._tick_state

    def query(self, tip_position_patient: ArrayLike, force_norm: float = 0.0) -> TwinState:
        """The twin's view of a tip at ``tip_position_patient`` [m, patient frame]; no state change.

        No bone is removed, no field refreshed (only the footprint's scratch
        counts are written); contact is the footprint on the current occupancy.
        ``t`` of the result is the last update's time.

        Raises:
            InputError: the point is not 3 finite coordinates (a string is not a
                point), lies outside the anatomy's volume by more than the widest
                field band, or the force is not a finite number >= 0.
        """
        p = as_point("tip_position_patient", tip_position_patient)
        self._inside_anatomy("tip_position_patient", *p)
        F = self._force(force_norm)
        # the same kernel with the identity transform (exact), no removal, no refresh
        return self._run(self._query_state, p[0], p[1], p[2], F, self._t, 1, False)

    def refresh(self, t: float | None = None) -> int:
        """Refresh the dirty bone fields now; return the number of fields refreshed.

        Args:
            t: Time [s] recorded as the last refresh (for the rate schedule), or None.
        """
        done = self.burr.refresh()
        if t is not None:
            self._last_refresh = float(t)
        return done
