"""Spherical-burr drilling: bone removal, injury accounting and dirty-region field refresh.

The burr is a sphere of radius ``r`` [m] centred at the tool tip ``c`` (patient
frame). Its *footprint* is the set of voxels whose centres ``x_v`` satisfy
``|x_v - c| <= r``; it is found from a precomputed stencil of integer voxel
offsets ``o`` (every offset with ``|A o| <= r + half the voxel diagonal``, ``A``
the affine's linear part) around the voxel nearest to ``c``, tested exactly
with ``|A (b + o - u)|^2 = |A o|^2 + 2 (A o) . e + |e|^2 <= r^2`` where
``u`` is the continuous voxel coordinate of ``c``, ``b = round(u)`` and
``e = A (b - u)``. Everything is vectorised over the few hundred stencil voxels.

While the drill is on, every *bone* voxel (structures of kind "bone") in the
footprint is removed; *critical* voxels are never removed, and each critical
voxel the footprint covers counts once (unique voxels) as injury to its
structure. Removed volume per structure = removed voxels x voxel volume.

The bone fields are refreshed only where removal can have changed them: the
voxel box of the removed footprints (the *dirty box*) grown by the band is
recomputed from the current occupancy over that region grown by the band
again (so every distance within the band sees all the bone that matters), and
only the grown dirty box is written back. The fields of critical structures
never change. Where a voxel belongs to a critical and a bone structure, it is
treated as critical (never removed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from .._mapping import ReadOnlyMapping
from ..errors import ConfigError
from .anatomy import Anatomy
from .sdf import SignedDistanceField, _bbox, as_point

__all__ = ["BurrContact", "BurrDrilling", "ReadOnlyMapping"]

_NONE = 255  # structure index of voxels that belong to no (remaining) structure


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
        if n >= _NONE:
            raise ConfigError("structures", n, f"at most {_NONE - 1} structures can be drilled")
        self._critical = table.critical_mask
        self._shape = anatomy.shape
        self._sid = np.full(anatomy.shape, _NONE, dtype=np.uint8)
        for idx in list(np.flatnonzero(~self._critical)) + list(np.flatnonzero(self._critical)):
            self._sid[anatomy.mask(self._names[int(idx)])] = idx  # critical last: it wins overlaps
        # structures whose every voxel carries their own index (no overlap with a later one): their
        # current occupancy is simply sid == index (removed voxels carry _NONE)
        counts = np.bincount(self._sid.reshape(-1), minlength=256)
        self._exclusive = [
            bool(counts[i] == sum(int(np.count_nonzero(anatomy.labels == v)) for v in anatomy.label_values[nm]))
            for i, nm in enumerate(self._names)
        ]
        self._sid_flat = self._sid.reshape(-1)
        self._removed = np.zeros(anatomy.shape, dtype=bool)
        self._removed_flat = self._removed.reshape(-1)
        self._injured = np.zeros(anatomy.shape, dtype=bool)
        self._injured_flat = self._injured.reshape(-1)
        self._is_bone = np.zeros(256, dtype=bool)
        self._is_bone[:n] = ~self._critical
        self._is_crit = np.zeros(256, dtype=bool)
        self._is_crit[:n] = self._critical
        self._removed_count = np.zeros(n, dtype=np.int64)
        self._injury_count = np.zeros(n, dtype=np.int64)
        self._dirty: list[list[int] | None] = [None] * n
        self.voxel_volume_mm3 = anatomy.voxel_volume_mm3()
        self._build_stencil()
        sp = anatomy.spacing
        # a removal changes stored values (phi = D -+ h/2, clamped at the band) only where the distance D
        # to the removed voxels is <= band + h/2, and those values need the occupancy within that
        # distance again: ceil((band + h/2) / h_k) voxels along axis k each (+1 for the normal-dependent
        # half-voxel correction of anisotropic grids, which looks at the neighbours)
        iso = bool(np.ptp(sp) <= 1e-9 * sp.max())
        # (per field: each has its own band)
        self._pads = [np.ceil((b + 0.5 * sp.max()) / sp - 1e-9).astype(int) + (0 if iso else 1) for b in fields.bands]
        inv = np.linalg.inv(anatomy.affine)
        self._inv = tuple(tuple(float(x) for x in row) for row in inv[:3])
        # half-extent [voxels] of the burr sphere along each index axis: r * |row k of A^-1|
        self._sphere_ext = tuple(float(self.burr_radius * np.linalg.norm(inv[k, :3])) * (1 + 1e-9) for k in range(3))
        self._version = 0

    def _build_stencil(self) -> None:
        A = self.anatomy.affine[:3, :3]
        sp = self.anatomy.spacing
        r = self.burr_radius
        half_diag = 0.5 * float(np.linalg.norm(sp))
        ext = np.ceil((r + half_diag) / sp).astype(int) + 1
        grid = np.indices(tuple(2 * ext + 1)).reshape(3, -1).T - ext
        world = grid @ A.T
        keep = np.einsum("ij,ij->i", world, world) <= (r + half_diag) ** 2
        self._offsets = np.ascontiguousarray(grid[keep])
        self._P = np.ascontiguousarray(world[keep])
        self._P2 = np.einsum("ij,ij->i", self._P, self._P)
        self._ext = np.abs(self._offsets).max(axis=0)
        s0 = self._shape[1] * self._shape[2]
        s1 = self._shape[2]
        self._strides = (s0, s1)
        self._off_flat = self._offsets[:, 0] * s0 + self._offsets[:, 1] * s1 + self._offsets[:, 2]
        self._A = A.copy()
        self._Arows = tuple(tuple(float(x) for x in row) for row in A)
        self._r2 = r * r
        # voxel centres exactly on the sphere (lattice ties) count as inside despite rounding
        self._Q = 0.5 * (self._r2 * (1.0 + 1e-9) - self._P2)
        self._buf = np.empty(len(self._P))

    # -- footprint -------------------------------------------------------
    def _footprint(self, c: ArrayLike) -> tuple[NDArray[np.int64], tuple[float, float, float]]:
        """Flat indices of the voxels whose centres lie within the burr, and the centre's voxel coordinates."""
        x, y, z = as_point("burr_centre", c)
        a, b, cc = self._inv
        u = (
            a[0] * x + a[1] * y + a[2] * z + a[3],
            b[0] * x + b[1] * y + b[2] * z + b[3],
            cc[0] * x + cc[1] * y + cc[2] * z + cc[3],
        )
        base = (round(u[0]), round(u[1]), round(u[2]))
        ex = self._ext
        sh = self._shape
        if any(base[k] + ex[k] < 0 or base[k] - ex[k] >= sh[k] for k in range(3)):
            return np.empty(0, dtype=np.int64), u
        # |P + e|^2 <= r^2  <=>  P.e + |e|^2 / 2 <= (r^2 - |P|^2) / 2 = Q
        a0, a1, a2 = base[0] - u[0], base[1] - u[1], base[2] - u[2]
        A = self._Arows
        e0 = A[0][0] * a0 + A[0][1] * a1 + A[0][2] * a2
        e1 = A[1][0] * a0 + A[1][1] * a1 + A[1][2] * a2
        e2 = A[2][0] * a0 + A[2][1] * a1 + A[2][2] * a2
        buf = self._buf
        np.dot(self._P, np.array((e0, e1, e2)), out=buf)
        buf += 0.5 * (e0 * e0 + e1 * e1 + e2 * e2)
        sel = buf <= self._Q
        base_flat = base[0] * self._strides[0] + base[1] * self._strides[1] + base[2]
        if all(base[k] - ex[k] >= 0 and base[k] + ex[k] < sh[k] for k in range(3)):
            return base_flat + self._off_flat[sel], u
        idx = self._offsets[sel] + np.array(base)
        ok = np.all((idx >= 0) & (idx < np.array(sh)), axis=1)
        return base_flat + self._off_flat[sel][ok], u

    def contact(self, burr_centre: ArrayLike) -> BurrContact:
        """Structures the footprint at ``burr_centre`` [m, patient] covers; no side effects."""
        flat, _ = self._footprint(burr_centre)
        counts = np.bincount(self._sid_flat[flat], minlength=256)[: len(self._names)].tolist()
        return BurrContact(tuple(i for i, c in enumerate(counts) if c), 0, 0)

    def drill(self, burr_centre: ArrayLike) -> BurrContact:
        """One drilling step: remove the bone voxels in the footprint, count critical voxels as injury.

        Args:
            burr_centre: Burr centre (tool tip) [m], patient frame.

        Returns:
            The footprint's structures before removal and this step's removal and
            new injury counts.
        """
        flat, u = self._footprint(burr_centre)
        s = self._sid_flat[flat]
        n = len(self._names)
        counts = np.bincount(s, minlength=256)[:n]
        touched = np.flatnonzero(counts)
        if touched.size == 0:
            return BurrContact((), 0, 0)
        removed = 0
        new_injury = 0
        bone = self._is_bone[s]
        if bone.any():
            gone = flat[bone]
            self._sid_flat[gone] = _NONE
            self._removed_flat[gone] = True
            ext = self._sphere_ext
            for idx in touched:
                if not self._critical[idx]:
                    self._removed_count[idx] += counts[idx]
                    removed += int(counts[idx])
                    box = self._dirty[idx]
                    # index-space bounding box of the sphere: every voxel it can hold
                    lo = [max(math.ceil(u[k] - ext[k]), 0) for k in range(3)]
                    hi = [min(math.floor(u[k] + ext[k]) + 1, self._shape[k]) for k in range(3)]
                    if box is None:
                        self._dirty[idx] = lo + hi
                    else:
                        for k in range(3):
                            box[k] = min(box[k], lo[k])
                            box[3 + k] = max(box[3 + k], hi[k])
            self._version += 1
        crit = self._is_crit[s]
        if crit.any():
            cflat = flat[crit]
            fresh = ~self._injured_flat[cflat]
            if fresh.any():
                newly = cflat[fresh]
                self._injured_flat[newly] = True
                self._injury_count += np.bincount(s[crit][fresh], minlength=256)[:n]
                new_injury = int(newly.size)
                self._version += 1
        return BurrContact(tuple(int(i) for i in touched), removed, new_injury)

    # -- field refresh -----------------------------------------------------
    @property
    def dirty(self) -> bool:
        """True when bone has been removed since the last refresh."""
        return any(b is not None for b in self._dirty)

    def dirty_box(self, index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
        """Voxel box (lo, hi exclusive) of the removals not yet refreshed in field ``index``, or None."""
        b = self._dirty[index]
        if b is None:
            return None
        return (b[0], b[1], b[2]), (b[3], b[4], b[5])

    def refresh(self) -> int:
        """Recompute the bone fields over their dirty regions; return the number of fields refreshed.

        For each bone structure with a dirty box ``B``: the region ``R = B`` grown
        by the band (in voxels) is written back, computed from the current
        occupancy over ``R`` grown by the band again, cropped to the bounding box
        of the structure's remaining voxels there grown by the band (plus ``R``).
        Never a whole-volume rebuild unless the dirty region covers the volume.
        """
        done = 0
        sh = self._shape
        for idx, box in enumerate(self._dirty):
            if box is None:
                continue
            pad = self._pads[idx]
            r_lo = [max(box[k] - int(pad[k]), 0) for k in range(3)]
            r_hi = [min(box[3 + k] + int(pad[k]), sh[k]) for k in range(3)]
            self._dirty[idx] = None
            done += 1
            if self._exclusive[idx] and self.fields._isotropic:
                # the band-limited kernel reads the structure ids in place (no occupancy copy); it only
                # looks a band beyond the region, which is the compute box below
                self.fields._region_iso(idx, self._sid, idx, (0, 0, 0), r_lo, r_hi)
                continue
            c_lo = [max(r_lo[k] - int(pad[k]), 0) for k in range(3)]
            c_hi = [min(r_hi[k] + int(pad[k]), sh[k]) for k in range(3)]
            occ = self.occupancy_box(idx, c_lo, c_hi)
            # crop away compute-box parts farther than the margin from any remaining voxel of the
            # structure (typically the air above the drilled surface): they hold no seed that any
            # distance within the band of the region can reach
            b_lo, b_hi = _bbox(occ)
            if b_lo is not None and b_hi is not None:
                k_lo = [max(min(c_lo[k] + b_lo[k] - int(pad[k]), r_lo[k]), c_lo[k]) for k in range(3)]
                k_hi = [min(max(c_lo[k] + b_hi[k] + int(pad[k]), r_hi[k]), c_hi[k]) for k in range(3)]
                occ = occ[tuple(slice(k_lo[k] - c_lo[k], k_hi[k] - c_lo[k]) for k in range(3))]
                c_lo = k_lo
            self.fields.recompute_region(idx, occ, c_lo, r_lo, r_hi)
        return done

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
        return self._version

    @property
    def removed_voxels(self) -> NDArray[np.int64]:
        """Removed voxels per structure, table order (a new array; zero for critical ones)."""
        return self._removed_count.copy()

    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (a new array; zero for bone)."""
        return self._injury_count.copy()

    def removed_volume_mm3(self) -> ReadOnlyMapping[float]:
        """Removed volume [mm^3] per structure name (read-only mapping)."""
        return ReadOnlyMapping(
            {name: float(self._removed_count[i]) * self.voxel_volume_mm3 for i, name in enumerate(self._names)}
        )

    def injury_voxels(self) -> ReadOnlyMapping[int]:
        """Unique injured voxels per critical structure name (read-only mapping)."""
        return ReadOnlyMapping(
            {name: int(self._injury_count[i]) for i, name in enumerate(self._names) if self._critical[i]}
        )
