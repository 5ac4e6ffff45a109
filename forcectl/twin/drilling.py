"""Spherical-burr drilling: bone removal, injury accounting and dirty-region field refresh.

The burr's footprint (the voxels whose centres lie within the burr radius of
the tool tip) is found by the compiled kernel of :mod:`forcectl.twin.burr_kernel`,
which also documents the records of the drilling state.

While the drill is on, every *bone* voxel (structures of kind "bone") in the
footprint is removed; *critical* voxels are never removed, and each critical
voxel the footprint covers counts once (unique voxels) as injury to its
structure. Removed volume per structure = removed voxels x voxel volume.

The bone fields are refreshed only where removal can have changed them: the
voxel box of the removed voxels (the *dirty box*) grown by the band is
recomputed from the current occupancy over that region grown by the band
again (so every distance within the band sees all the bone that matters), and
only the grown dirty box is written back. The fields of critical structures
never change. Where a voxel belongs to a critical and a bone structure, it is
treated as critical (never removed).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from .._mapping import ReadOnlyMapping
from .._records import record_bytes, records
from ..errors import ConfigError
from .anatomy import Anatomy
from .burr_kernel import BURR_DTYPE, BURR_STRUCTURE_DTYPE, NO_STRUCTURE, burr_footprint, stencil, structure_counts
from .distance_transform import MAX_WINDOW, voxel_bbox, window
from .refresh_kernel import REFRESH_DTYPE, refresh_fields
from .sdf import SignedDistanceField, as_point

__all__ = ["BurrContact", "BurrDrilling", "BurrKernelState", "CountsMapping"]


class BurrKernelState(NamedTuple):
    """The arrays the footprint kernel reads and writes (:func:`~forcectl.twin.burr_kernel.burr_footprint`).

    Attributes:
        burr: One :data:`~forcectl.twin.burr_kernel.BURR_DTYPE` record (geometry, change counters).
        structures: One :data:`~forcectl.twin.burr_kernel.BURR_STRUCTURE_DTYPE` record per structure.
        stencil: The :data:`~forcectl.twin.burr_kernel.STENCIL_DTYPE` records of the burr.

    The three records are stored as their bytes (``uint8``; :func:`forcectl._records.records` views them).
        structure_ids: Structure index of every voxel (uint8, the anatomy's shape; 255 for none).
        removed: Removed-voxel mask (the anatomy's shape).
        injured: Injured critical voxels (the anatomy's shape).
    """

    burr: NDArray[np.uint8]
    structures: NDArray[np.uint8]
    stencil: NDArray[np.uint8]
    structure_ids: NDArray[np.uint8]
    removed: NDArray[np.bool_]
    injured: NDArray[np.bool_]


@dataclass(frozen=True)
class BurrContact:
    """What the burr footprint covered at one step.

    Attributes:
        structures: Table indices of the structures with voxels in the footprint
            (current occupancy, before this step's removal), ascending.
        removed_voxels: Bone voxels removed by this step (0 when only probing).
        new_injury_voxels: Critical voxels covered for the first time by this step.
    """

    structures: tuple[int, ...]
    removed_voxels: int
    new_injury_voxels: int

    @property
    def in_contact(self) -> bool:
        """True when the footprint covers any structure voxel."""
        return bool(self.structures)


class BurrDrilling:
    """Bone removal by a spherical burr on an anatomy, keeping its signed distance fields current.

    Args:
        anatomy: The anatomy being drilled (its labels are not modified; removal
            is tracked in a separate occupancy mask).
        fields: The anatomy's signed distance fields; the bone fields are
            refreshed in place by :meth:`refresh`.
        burr_radius: Burr radius r [m]. Default 1 mm (the paper's 2 mm burr).

    Attributes:
        anatomy, fields, burr_radius: As given.
        voxel_volume_mm3: Volume of one voxel [mm^3].
    """

    def __init__(self, anatomy: Anatomy, fields: SignedDistanceField, *, burr_radius: float = 1e-3):
        self.anatomy = anatomy
        self.fields = fields
        self.burr_radius = check_positive("burr_radius", burr_radius)
        table = anatomy.structures
        self._names = table.names
        n = len(self._names)
        if fields.names != self._names:
            raise ConfigError("fields", fields.names, f"built for other structures; the anatomy has {self._names}")
        if n >= NO_STRUCTURE:
            raise ConfigError("structures", n, f"at most {NO_STRUCTURE - 1} structures can be drilled")
        self._critical = table.critical_mask
        self._shape = anatomy.shape
        self._sid = np.full(anatomy.shape, NO_STRUCTURE, dtype=np.uint8)
        for idx in list(np.flatnonzero(~self._critical)) + list(np.flatnonzero(self._critical)):
            self._sid[anatomy.mask(self._names[int(idx)])] = idx  # critical last: it wins overlaps
        # structures whose every voxel carries their own index (no overlap with a later one): their
        # current occupancy is simply sid == index (removed voxels carry NO_STRUCTURE)
        counts = np.bincount(self._sid.reshape(-1), minlength=256)
        self._exclusive = [
            bool(counts[i] == sum(int(np.count_nonzero(anatomy.labels == v)) for v in anatomy.label_values[nm]))
            for i, nm in enumerate(self._names)
        ]
        self._removed = np.zeros(anatomy.shape, dtype=bool)
        self._injured = np.zeros(anatomy.shape, dtype=bool)
        self._structures_bytes = record_bytes(BURR_STRUCTURE_DTYPE, n)
        self._structures["critical"] = self._critical
        self.voxel_volume_mm3 = anatomy.voxel_volume_mm3()
        A = anatomy.affine[:3, :3]
        stencil_records = stencil(A, anatomy.spacing, self._shape, self.burr_radius)
        self._stencil_bytes = np.ascontiguousarray(stencil_records).view(np.uint8).copy()
        self._burr_bytes = record_bytes(BURR_DTYPE, 1)
        g = self._burr[0]
        g["shape"] = self._shape
        g["strides"] = (self._shape[1] * self._shape[2], self._shape[2])
        g["reach"] = np.abs(stencil_records["offset"]).max(axis=0)
        g["voxel_from_patient"] = np.linalg.inv(anatomy.affine)[:3]
        g["linear"] = A
        sp = anatomy.spacing
        # a removal changes stored values (phi = D -+ h/2, clamped at the band) only where the distance D
        # to the removed voxels is <= band + h/2, and those values need the occupancy within that
        # distance again: ceil((band + h/2) / h_k) voxels along axis k each (+1 for the normal-dependent
        # half-voxel correction of anisotropic grids, which looks at the neighbours)
        iso = bool(np.ptp(sp) <= 1e-9 * sp.max())
        # (per field: each has its own band)
        self._pads = [np.ceil((b + 0.5 * sp.max()) / sp - 1e-9).astype(int) + (0 if iso else 1) for b in fields.bands]
        self._plan_refresh(iso)
        self._touched: dict[int, tuple[int, ...]] = {}
        self._all_index = {name: i for i, name in enumerate(self._names)}
        self._crit_index = {name: i for i, name in enumerate(self._names) if self._critical[i]}

    def _plan_refresh(self, iso: bool) -> None:
        """The :data:`~forcectl.twin.refresh_kernel.REFRESH_DTYPE` records: which fields one compiled call refreshes.

        Those whose Python path (:meth:`_refresh_one`) is the band-limited kernel on the
        structure ids in place: an exclusive structure on an isotropic grid, its window
        within the kernel's.
        """
        h = self._refresh_h = float(self.fields.anatomy.spacing[0])
        self._plan_bytes = record_bytes(REFRESH_DTYPE, len(self._names))
        plan = records(self._plan_bytes, REFRESH_DTYPE)
        for i, band in enumerate(self.fields.bands):
            p = window(band, h)
            plan[i]["pad"] = self._pads[i]
            plan[i]["window"] = p
            plan[i]["compiled"] = self._exclusive[i] and iso and self.fields.isotropic and p <= MAX_WINDOW
        # nothing is dirty yet: the call only loads the compiled refresh (from the disk cache, or compiles it), so
        # the first refresh of a session does not stall its tick for that (tens of milliseconds)
        values, layout, _ = self.fields.kernel_state
        refresh_fields(self._structures_bytes, self._plan_bytes, self._sid, values, layout, h)

    @property
    def refresh_plan(self) -> NDArray[np.uint8]:
        """The :data:`~forcectl.twin.refresh_kernel.REFRESH_DTYPE` records (as stored, shared): how each field is refreshed.

        Clearing a record's ``compiled`` sends that field's refresh through the
        Python path (:meth:`refresh`), the path the compiled call replaces.
        """
        return self._plan_bytes

    @property
    def kernel_state(self) -> BurrKernelState:
        """The arrays of the footprint kernel (:mod:`forcectl.twin.burr_kernel`), shared, not copied.

        For compiled callers such as the digital twin's tick, which call
        :func:`~forcectl.twin.burr_kernel.burr_footprint` with them (in this
        order, then the ``drill`` flag); the kernel keeps every count, dirty box
        and counter in the records, so nothing else needs telling.
        """
        return BurrKernelState(
            self._burr_bytes, self._structures_bytes, self._stencil_bytes, self._sid, self._removed, self._injured
        )

    @property
    def _burr(self) -> NDArray[np.void]:
        return records(self._burr_bytes, BURR_DTYPE)

    @property
    def _structures(self) -> NDArray[np.void]:
        return records(self._structures_bytes, BURR_STRUCTURE_DTYPE)

    # -- footprint -------------------------------------------------------
    def structures_of(self, touched: int, mask: int) -> tuple[int, ...]:
        """Table indices of the structures of the last footprint (``touched``, ``mask`` as the kernel returned)."""
        if touched == 0:
            return ()
        if len(self._names) <= 62:
            t = self._touched.get(mask)
            if t is None:
                t = self._touched[mask] = tuple(i for i in range(len(self._names)) if mask >> i & 1)
            return t
        return tuple(int(i) for i in np.flatnonzero(self._structures["covered"]))

    def _step(self, burr_centre: ArrayLike, drill: bool) -> BurrContact:
        x, y, z = as_point("burr_centre", burr_centre)
        touched, removed, injury, mask = burr_footprint(x, y, z, *self.kernel_state, drill)
        return BurrContact(self.structures_of(touched, mask), int(removed), int(injury))

    def contact(self, burr_centre: ArrayLike) -> BurrContact:
        """Structures the footprint at ``burr_centre`` [m, patient] covers; no state change (scratch counts only)."""
        return self._step(burr_centre, False)

    def drill(self, burr_centre: ArrayLike) -> BurrContact:
        """One drilling step: remove the bone voxels in the footprint, count critical voxels as injury.

        Args:
            burr_centre: Burr centre (tool tip) [m], patient frame.

        Returns:
            The footprint's structures before removal and this step's removal and
            new injury counts.
        """
        return self._step(burr_centre, True)

    # -- field refresh -----------------------------------------------------
    @property
    def dirty(self) -> bool:
        """True when bone has been removed since the last refresh."""
        return bool(self._structures["dirty"].any())

    def dirty_box(self, index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
        """Voxel box (lo, hi exclusive) of the removals not yet refreshed in field ``index``, or None."""
        rec = self._structures[index]
        if not rec["dirty"]:
            return None
        lo = rec["dirty_lo"].tolist()
        hi = rec["dirty_hi"].tolist()
        return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])

    def refresh(self) -> int:
        """Recompute the bone fields over their dirty regions; return the number of fields refreshed.

        For each bone structure with a dirty box ``B``: the region ``R = B`` grown
        by the band (in voxels) is written back, computed from the current
        occupancy over ``R`` grown by the band again (isotropic grids: the
        band-limited kernel reads the structure ids in place; otherwise the
        occupancy there, cropped to the bounding box of the structure's remaining
        voxels grown by the band, plus ``R``).
        Never a whole-volume rebuild unless the dirty region covers the volume.
        The fields refreshed by the band-limited kernel on the structure ids in place
        are refreshed in one compiled call (:func:`~forcectl.twin.refresh_kernel.refresh_fields`,
        the same kernel on the same values); the others from Python.
        """
        values, layout, _ = self.fields.kernel_state
        done, pending = refresh_fields(
            self._structures_bytes, self._plan_bytes, self._sid, values, layout, self._refresh_h
        )
        if not pending:
            return done
        for idx in range(len(self._names)):
            box = self.dirty_box(idx)
            if box is None:
                continue
            self._structures[idx]["dirty"] = False
            done += 1
            self._refresh_one(idx, box)
        return done

    def _refresh_one(self, idx: int, box: tuple[tuple[int, int, int], tuple[int, int, int]]) -> None:
        sh = self._shape
        pad = self._pads[idx]
        r_lo = [max(box[0][k] - int(pad[k]), 0) for k in range(3)]
        r_hi = [min(box[1][k] + int(pad[k]), sh[k]) for k in range(3)]
        if self._exclusive[idx] and self.fields.isotropic:
            # the band-limited kernel reads the structure ids in place (no occupancy copy); it only
            # looks a band beyond the region, which is the compute box below
            self.fields.recompute_region(idx, self._sid, (0, 0, 0), r_lo, r_hi, label=idx)
            return
        c_lo = [max(r_lo[k] - int(pad[k]), 0) for k in range(3)]
        c_hi = [min(r_hi[k] + int(pad[k]), sh[k]) for k in range(3)]
        occ = self.occupancy_box(idx, c_lo, c_hi)
        # crop away compute-box parts farther than the margin from any remaining voxel of the
        # structure (typically the air above the drilled surface): they hold no seed that any
        # distance within the band of the region can reach
        b_lo, b_hi = voxel_bbox(occ)
        if b_lo is not None and b_hi is not None:
            k_lo = [max(min(c_lo[k] + b_lo[k] - int(pad[k]), r_lo[k]), c_lo[k]) for k in range(3)]
            k_hi = [min(max(c_lo[k] + b_hi[k] + int(pad[k]), r_hi[k]), c_hi[k]) for k in range(3)]
            occ = occ[tuple(slice(k_lo[k] - c_lo[k], k_hi[k] - c_lo[k]) for k in range(3))]
            c_lo = k_lo
        self.fields.recompute_region(idx, occ, c_lo, r_lo, r_hi)

    # -- state -------------------------------------------------------------
    def occupancy_box(self, index: int, lo: list[int], hi: list[int]) -> NDArray[np.bool_]:
        """Current occupancy of structure ``index`` over the voxel box ``[lo, hi)`` (a new array)."""
        sl = tuple(slice(int(lo[k]), int(hi[k])) for k in range(3))
        if self._exclusive[index]:
            return self._sid[sl] == index
        name = self._names[index]
        occ = np.isin(self.anatomy.labels[sl], self.anatomy.label_values[name])
        if not self._critical[index]:
            occ &= ~self._removed[sl]
        return occ

    def occupancy(self, name: str) -> NDArray[np.bool_]:
        """Current occupancy of structure ``name`` over the whole volume (a new array)."""
        idx = self.anatomy.structures.index(name)
        return self.occupancy_box(idx, [0, 0, 0], list(self._shape))

    @property
    def removed_mask(self) -> NDArray[np.bool_]:
        """Read-only view of the removed-voxel mask (True where bone was drilled away)."""
        v = self._removed.view()
        v.setflags(write=False)
        return v

    @property
    def injured_mask(self) -> NDArray[np.bool_]:
        """Read-only view of the critical voxels the burr has covered."""
        v = self._injured.view()
        v.setflags(write=False)
        return v

    @property
    def version(self) -> int:
        """Counter incremented whenever removal or injury state changes."""
        return int(self._burr[0]["version"])

    @property
    def removal_changes(self) -> int:
        """Counter incremented by every step that removed bone."""
        return int(self._burr[0]["removal_changes"])

    @property
    def injury_changes(self) -> int:
        """Counter incremented by every step that injured a critical structure."""
        return int(self._burr[0]["injury_changes"])

    @property
    def removed_voxels(self) -> NDArray[np.int64]:
        """Removed voxels per structure, table order (a new array; zero for critical ones)."""
        return self._structures["removed"].copy()

    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (a new array; zero for bone)."""
        return self._structures["injured"].copy()

    def removed_volume_mm3(self) -> Mapping[str, float]:
        """Removed volume [mm^3] per structure name (read-only mapping, a snapshot)."""
        return CountsMapping.of_records(self._all_index, self._structures_bytes, False, self.voxel_volume_mm3)

    def injury_voxels(self) -> Mapping[str, int]:
        """Unique injured voxels per critical structure name (read-only mapping, a snapshot)."""
        return CountsMapping.of_records(self._crit_index, self._structures_bytes, True, None)


class CountsMapping(Mapping[str, Any]):
    """Immutable name -> count (or count x scale) mapping over a snapshot of per-structure counts.

    Cheap to make once per tick: it shares the name -> index table and keeps the
    counts as a list, or (:meth:`of_records`) a copy of the drilling model's
    structure records, read into the list on first access; values are computed
    on access (``int(count)``, or ``float(count) * scale`` when ``scale`` is
    given). Equal to any mapping with the same items; item assignment raises
    TypeError; picklable.
    """

    __slots__ = ("_counts", "_index", "_injured", "_records", "_scale")

    def __init__(
        self,
        index: dict[str, int],
        counts: list[int] | None,
        scale: float | None,
        records: NDArray[np.uint8] | None = None,
        injured: bool = False,
    ):
        if (counts is None) == (records is None):
            raise ValueError("CountsMapping takes either counts or records (the structure records' bytes), not both")
        self._index = index
        self._counts = counts
        self._scale = scale
        self._records = records  # the structure records' bytes, read into _counts on first access
        self._injured = injured

    @classmethod
    def of_records(
        cls, index: dict[str, int], structures_bytes: NDArray[np.uint8], injured: bool, scale: float | None
    ) -> CountsMapping:
        """The counts of the structure records as they are now (their bytes copied, the counts read on first access).

        ``injured``: the ``injured`` (True) or ``removed`` counts
        (:func:`~forcectl.twin.burr_kernel.structure_counts`). A tick that takes
        a snapshot and never reads it pays a copy of a few hundred bytes, not the
        kernel call.
        """
        return cls(index, None, scale, records=structures_bytes.copy(), injured=injured)

    def _values(self) -> list[int]:
        counts = self._counts
        if counts is None:  # of_records' snapshot, read once
            counts = self._counts = structure_counts(cast(NDArray[np.uint8], self._records), self._injured).tolist()
            self._records = None
        return counts

    def __getitem__(self, key: str) -> Any:
        c = self._values()[self._index[key]]
        return int(c) if self._scale is None else float(c) * self._scale

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def __repr__(self) -> str:
        return f"ReadOnlyMapping({dict(self)!r})"

    def __reduce__(self) -> tuple[Any, ...]:
        return (ReadOnlyMapping, (dict(self),))
