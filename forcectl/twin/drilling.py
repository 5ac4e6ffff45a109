"""Spherical-burr drilling: bone removal, injury accounting and dirty-region field refresh.

The burr is a sphere of radius ``r`` [m] centred at the tool tip ``c`` (patient
frame). Its *footprint* is the set of voxels whose centres ``x_v`` satisfy
``|x_v - c| <= r``; it is found from a precomputed stencil of integer voxel
offsets ``o`` (every offset with ``|A o| <= r + half the voxel diagonal``, ``A``
the affine's linear part) around the voxel nearest to ``c``, tested exactly
with ``|A (b + o - u)|^2 = |A o|^2 + 2 (A o) . e + |e|^2 <= r^2`` where
``u`` is the continuous voxel coordinate of ``c``, ``b = round(u)`` and
``e = A (b - u)``. One compiled kernel (``_burr_k``) loops over the few hundred
stencil voxels and does the removal, injury and dirty-box bookkeeping in the
same pass; the digital twin's per-tick kernel calls it too.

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
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from .._jit import njit
from .._mapping import ReadOnlyMapping
from ..errors import ConfigError
from .anatomy import Anatomy
from .sdf import SignedDistanceField, _bbox, as_point

__all__ = ["BurrContact", "BurrDrilling", "ReadOnlyMapping"]

_NONE = 255  # structure index of voxels that belong to no (remaining) structure


# Integer state of a BurrDrilling (one int64 array, so the kernel takes few arguments):
# [0:3] volume shape, [3:5] strides of axes 0 and 1, [5:8] stencil half-extent, [8] n structures,
# [9] version, [10] removals, [11] injuries (change counters), then per structure (n each): critical flag, removed voxels, injured voxels,
# dirty box (7 each: flag, lo[3], hi[3]), voxels covered by the last footprint.
_HDR = 16


@njit
def _burr_k(
    x: float,
    y: float,
    z: float,
    geo: NDArray[np.float64],
    sti: NDArray[np.int64],
    stf: NDArray[np.float64],
    ist: NDArray[np.int64],
    sid: NDArray[np.uint8],
    removed: NDArray[np.bool_],
    injured: NDArray[np.bool_],
    drill: bool,
) -> tuple[int, int, int, int]:
    """One footprint of the burr centred at patient point (x, y, z); with ``drill`` also removal and injury.

    ``geo``: inverse affine (3 x 4, row-major) and the affine's linear part
    (3 x 3, row-major). ``sti`` (m, 4): stencil
    offsets and their flat offsets; ``stf`` (m, 4): ``A o`` and ``Q``. A stencil
    voxel is in the footprint when ``(A o).e + |e|^2 / 2 <= Q`` (module
    docstring). Writes the per-structure footprint counts into ``ist`` and
    updates removal, injury, dirty boxes (grown by the box of the removed
    voxels) and the version there.

    Returns (structures touched, bone voxels removed, new injured voxels,
    bit mask of the touched structures below 62).
    """
    n = ist[8]
    cnt = _HDR + 10 * n
    for i in range(n):
        ist[cnt + i] = 0
    u0 = geo[0] * x + geo[1] * y + geo[2] * z + geo[3]
    u1 = geo[4] * x + geo[5] * y + geo[6] * z + geo[7]
    u2 = geo[8] * x + geo[9] * y + geo[10] * z + geo[11]
    b0 = round(u0)
    b1 = round(u1)
    b2 = round(u2)
    sh0 = ist[0]
    sh1 = ist[1]
    sh2 = ist[2]
    ex0 = ist[5]
    ex1 = ist[6]
    ex2 = ist[7]
    if b0 + ex0 < 0 or b0 - ex0 >= sh0 or b1 + ex1 < 0 or b1 - ex1 >= sh1 or b2 + ex2 < 0 or b2 - ex2 >= sh2:
        return 0, 0, 0, 0
    a0 = b0 - u0
    a1 = b1 - u1
    a2 = b2 - u2
    e0 = geo[12] * a0 + geo[13] * a1 + geo[14] * a2
    e1 = geo[15] * a0 + geo[16] * a1 + geo[17] * a2
    e2 = geo[18] * a0 + geo[19] * a1 + geo[20] * a2
    half = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2)
    clip = not (
        b0 - ex0 >= 0 and b0 + ex0 < sh0 and b1 - ex1 >= 0 and b1 + ex1 < sh1 and b2 - ex2 >= 0 and b2 + ex2 < sh2
    )
    base = b0 * ist[3] + b1 * ist[4] + b2
    crit = _HDR
    n_removed = 0
    n_injured = 0
    # offsets (from the base voxel) of the removed voxels' box
    r0 = r1 = r2 = np.int64(1 << 40)
    q0 = q1 = q2 = np.int64(-(1 << 40))
    for m in range(stf.shape[0]):
        if stf[m, 0] * e0 + stf[m, 1] * e1 + stf[m, 2] * e2 + half > stf[m, 3]:
            continue
        if clip:
            i = b0 + sti[m, 0]
            j = b1 + sti[m, 1]
            k = b2 + sti[m, 2]
            if i < 0 or j < 0 or k < 0 or i >= sh0 or j >= sh1 or k >= sh2:
                continue
        f = base + sti[m, 3]
        sv = np.int64(sid[f])
        if sv >= n:
            continue  # no (remaining) structure
        ist[cnt + sv] += 1
        if drill:
            if ist[crit + sv] == 0:
                sid[f] = _NONE
                removed[f] = True
                n_removed += 1
                r0 = min(r0, sti[m, 0])
                r1 = min(r1, sti[m, 1])
                r2 = min(r2, sti[m, 2])
                q0 = max(q0, sti[m, 0])
                q1 = max(q1, sti[m, 1])
                q2 = max(q2, sti[m, 2])
            elif not injured[f]:
                injured[f] = True
                ist[_HDR + 2 * n + sv] += 1
                n_injured += 1
    touched = 0
    mask = 0
    for s in range(n):
        c = ist[cnt + s]
        if c == 0:
            continue
        touched += 1
        if s < 62:
            mask |= 1 << s
        if drill and ist[crit + s] == 0:
            ist[_HDR + n + s] += c
            d = _HDR + 3 * n + 7 * s
            # the box of this step's removed voxels (of every bone structure; they are within the
            # sphere's box): every voxel whose stored value the removal can change is within the band
            # of it
            for k in range(3):
                if k == 0:
                    lo = b0 + r0
                    hi = b0 + q0 + 1
                elif k == 1:
                    lo = b1 + r1
                    hi = b1 + q1 + 1
                else:
                    lo = b2 + r2
                    hi = b2 + q2 + 1
                if ist[d] == 0:
                    ist[d + 1 + k] = lo
                    ist[d + 4 + k] = hi
                else:
                    ist[d + 1 + k] = min(ist[d + 1 + k], lo)
                    ist[d + 4 + k] = max(ist[d + 4 + k], hi)
            ist[d] = 1
    if n_removed > 0:
        ist[9] += 1
        ist[10] += 1
    if n_injured > 0:
        ist[9] += 1
        ist[11] += 1
    return touched, n_removed, n_injured, mask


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
        self._removed = np.zeros(anatomy.shape, dtype=bool)
        self._injured = np.zeros(anatomy.shape, dtype=bool)
        self._ist = np.zeros(_HDR + 11 * n, dtype=np.int64)
        self._ist[8] = n
        self._ist[_HDR : _HDR + n] = self._critical
        self._views()
        self._any_dirty = False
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
        self._geo = np.concatenate([inv[:3].reshape(-1), self._A.reshape(-1)])
        self._touched: dict[int, tuple[int, ...]] = {}

    _VIEWS = ("_sid_flat", "_removed_flat", "_injured_flat", "_removed_count", "_injury_count", "_dirty")

    def _views(self) -> None:
        """Flat views of the volumes and named views of the kernel's integer state (table order)."""
        n = len(self._names)
        self._sid_flat = self._sid.reshape(-1)
        self._removed_flat = self._removed.reshape(-1)
        self._injured_flat = self._injured.reshape(-1)
        self._removed_count = self._ist[_HDR + n : _HDR + 2 * n]
        self._injury_count = self._ist[_HDR + 2 * n : _HDR + 3 * n]
        self._dirty = self._ist[_HDR + 3 * n : _HDR + 10 * n].reshape(n, 7)

    def __getstate__(self) -> dict[str, Any]:
        # views do not survive pickling or deepcopy as views: rebuilt by __setstate__
        return {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()

    def _build_stencil(self) -> None:
        A = self.anatomy.affine[:3, :3]
        sp = self.anatomy.spacing
        r = self.burr_radius
        half_diag = 0.5 * float(np.linalg.norm(sp))
        ext = np.ceil((r + half_diag) / sp).astype(int) + 1
        grid = np.indices(tuple(2 * ext + 1)).reshape(3, -1).T - ext
        world = grid @ A.T
        keep = np.einsum("ij,ij->i", world, world) <= (r + half_diag) ** 2
        offsets = grid[keep]
        P = world[keep]
        P2 = np.einsum("ij,ij->i", P, P)
        s0 = self._shape[1] * self._shape[2]
        s1 = self._shape[2]
        self._ist[0:3] = self._shape
        self._ist[3:5] = (s0, s1)
        self._ist[5:8] = np.abs(offsets).max(axis=0)
        self._A = A.copy()
        r2 = r * r
        # voxel centres exactly on the sphere (lattice ties) count as inside despite rounding:
        # |P + e|^2 <= r^2  <=>  P.e + |e|^2 / 2 <= (r^2 - |P|^2) / 2 = Q
        Q = 0.5 * (r2 * (1.0 + 1e-9) - P2)
        self._sti = np.ascontiguousarray(
            np.column_stack([offsets, offsets[:, 0] * s0 + offsets[:, 1] * s1 + offsets[:, 2]]), dtype=np.int64
        )
        self._stf = np.ascontiguousarray(np.column_stack([P, Q]), dtype=np.float64)

    # -- footprint -------------------------------------------------------
    def _structures(self, touched: int, mask: int) -> tuple[int, ...]:
        """Table indices of the structures of the last footprint (from the kernel's counts)."""
        if touched == 0:
            return ()
        if len(self._names) <= 62:
            t = self._touched.get(mask)
            if t is None:
                t = self._touched[mask] = tuple(i for i in range(len(self._names)) if mask >> i & 1)
            return t
        n = len(self._names)
        cnt = self._ist[_HDR + 10 * n : _HDR + 11 * n]
        return tuple(int(i) for i in np.flatnonzero(cnt))

    def burr_unchecked(self, x: float, y: float, z: float, drill: bool) -> tuple[int, int, int, int]:
        """Hot path, no validation: one footprint at patient point (x, y, z) [m] (finite floats).

        With ``drill`` removes bone and counts injury as :meth:`drill`, else changes
        no state (:meth:`contact`; only the footprint's scratch counts are written).
        Returns ``(touched, removed, new_injury, mask)``: the number of structures in
        the footprint, bone voxels removed, new injured voxels and a bit mask of the
        touched structure indices (bits below 62).
        """
        res = _burr_k(
            x,
            y,
            z,
            self._geo,
            self._sti,
            self._stf,
            self._ist,
            self._sid_flat,
            self._removed_flat,
            self._injured_flat,
            drill,
        )
        if res[1]:
            self._any_dirty = True
        return res

    def contact(self, burr_centre: ArrayLike) -> BurrContact:
        """Structures the footprint at ``burr_centre`` [m, patient] covers; no state change (scratch counts only)."""
        x, y, z = as_point("burr_centre", burr_centre)
        touched, _, _, mask = self.burr_unchecked(x, y, z, False)
        return BurrContact(self._structures(touched, mask), 0, 0)

    def drill(self, burr_centre: ArrayLike) -> BurrContact:
        """One drilling step: remove the bone voxels in the footprint, count critical voxels as injury.

        Args:
            burr_centre: Burr centre (tool tip) [m], patient frame.

        Returns:
            The footprint's structures before removal and this step's removal and
            new injury counts.
        """
        x, y, z = as_point("burr_centre", burr_centre)
        touched, removed, injury, mask = self.burr_unchecked(x, y, z, True)
        return BurrContact(self._structures(touched, mask), removed, injury)

    # -- field refresh -----------------------------------------------------
    @property
    def dirty(self) -> bool:
        """True when bone has been removed since the last refresh."""
        return self._any_dirty

    def dirty_box(self, index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]] | None:
        """Voxel box (lo, hi exclusive) of the removals not yet refreshed in field ``index``, or None."""
        b = self._dirty[index].tolist()
        if not b[0]:
            return None
        return (b[1], b[2], b[3]), (b[4], b[5], b[6])

    def refresh(self) -> int:
        """Recompute the bone fields over their dirty regions; return the number of fields refreshed.

        For each bone structure with a dirty box ``B``: the region ``R = B`` grown
        by the band (in voxels) is written back, computed from the current
        occupancy over ``R`` grown by the band again (isotropic grids: the
        band-limited kernel reads the structure ids in place; otherwise the
        occupancy there, cropped to the bounding box of the structure's remaining
        voxels grown by the band, plus ``R``).
        Never a whole-volume rebuild unless the dirty region covers the volume.
        """
        done = 0
        sh = self._shape
        for idx in range(len(self._names)):
            b = self._dirty[idx].tolist()
            if not b[0]:
                continue
            box = b[1:]
            self._dirty[idx, 0] = 0
            done += 1
            pad = self._pads[idx]
            r_lo = [max(box[k] - int(pad[k]), 0) for k in range(3)]
            r_hi = [min(box[3 + k] + int(pad[k]), sh[k]) for k in range(3)]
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
        self._any_dirty = False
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
        return int(self._ist[9])

    @property
    def removed_voxels(self) -> NDArray[np.int64]:
        """Removed voxels per structure, table order (a new array; zero for critical ones)."""
        return self._removed_count.copy()

    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (a new array; zero for bone)."""
        return self._injury_count.copy()

    def removed_volume_mm3(self) -> Mapping[str, float]:
        """Removed volume [mm^3] per structure name (read-only mapping, a snapshot)."""
        index = self.__dict__.get("_all_index")
        if index is None:
            index = self._all_index = {name: i for i, name in enumerate(self._names)}
        return CountsMapping(index, self._removed_count.tolist(), self.voxel_volume_mm3)

    def injury_voxels(self) -> Mapping[str, int]:
        """Unique injured voxels per critical structure name (read-only mapping, a snapshot)."""
        index = self.__dict__.get("_crit_index")
        if index is None:
            index = self._crit_index = {name: i for i, name in enumerate(self._names) if self._critical[i]}
        return CountsMapping(index, self._injury_count.tolist(), None)


class CountsMapping(Mapping[str, Any]):
    """Immutable name -> count (or count x scale) mapping over a snapshot of per-structure counts.

    Cheap to make once per tick: it shares the name -> index table and keeps the
    counts as a list; values are computed on access (``int(count)``, or
    ``float(count) * scale`` when ``scale`` is given). Equal to any mapping with
    the same items; item assignment raises TypeError; picklable.
    """

    __slots__ = ("_counts", "_index", "_scale")

    def __init__(self, index: dict[str, int], counts: list[int], scale: float | None):
        self._index = index
        self._counts = counts
        self._scale = scale

    def __getitem__(self, key: str) -> Any:
        c = self._counts[self._index[key]]
        return int(c) if self._scale is None else float(c) * self._scale

    def __iter__(self) -> Iterator[str]:
        return iter(self._index)

    def __len__(self) -> int:
        return len(self._index)

    def __repr__(self) -> str:
        return f"ReadOnlyMapping({dict(self)!r})"

    def __reduce__(self) -> tuple[Any, ...]:
        return (ReadOnlyMapping, (dict(self),))
