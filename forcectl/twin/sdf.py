"""Narrow-band signed distance fields, one per structure, with trilinear value and gradient.

For each structure ``n`` of the anatomy's table the field ``phi_n`` [m] is
positive outside the structure, negative inside and zero on its surface
(:func:`~forcectl.twin.distance_transform.signed_distance` computes it from the
structure's voxel occupancy, with the zero level on the voxel faces). Against
analytic spheres, slabs and cylinders the interpolated error stays within half
a voxel in the band, except within a few voxels of a medial axis (a sphere's
centre, a tube's axis), where the distance has a kink that trilinear
interpolation rounds off (up to about one voxel). The distance transform of a
voxelised oblique surface is stair-stepped, so the normal (the gradient
direction) wobbles by up to about 20 degrees.

Narrow band: only ``|phi| <= band`` is meaningful; values are clamped to
``[-band, band]`` and each field is stored (float32) cropped to its
structure's voxel bounding box grown by ``band`` (plus one voxel), so memory
scales with the structures, not the whole volume. A query point outside a
field's box returns the largest band (it is at least ``band`` from the
structure, or outside the volume). The default band is the largest margin
gamma of the table plus the burr radius plus 0.5 mm, so every distance the
classifier compares is exact.

Queries interpolate trilinearly in continuous voxel coordinates
``u = A^-1 (p - o)`` (``anatomy.world_to_voxel``, so rotated affines work);
every query is one call of the compiled kernels of
:mod:`forcectl.twin.field_kernels`, which also documents the kernel state
(:attr:`SignedDistanceField.kernel_state`) that the digital twin's tick reads.
After drilling, :meth:`SignedDistanceField.recompute_region` recomputes a
sub-box in place (the band-limited refresh of
:mod:`forcectl.twin.distance_transform` on isotropic grids).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_array, check_positive
from .._records import record_bytes, records
from ..errors import AnatomyError, ConfigError, InputError
from .anatomy import Anatomy
from .distance_transform import (
    MAX_WINDOW,
    check_geometry,
    region_signed_distance,
    signed_distance,
    voxel_bbox,
    window,
)
from .field_kernels import FIELD_DTYPE, field_distance_gradient, field_values, query_batch, query_fields
from .field_kernels import voxel_coordinates as _voxel_coordinates

__all__ = [
    "DEFAULT_BAND_MARGIN",
    "FieldsKernelState",
    "SignedDistanceField",
    "as_point",
    "default_band",
    "structure_bands",
]

#: Margin [m] added to (largest gamma + burr radius) to give the default band.
DEFAULT_BAND_MARGIN = 0.5e-3


def as_point(signal: str, p: Any) -> tuple[float, float, float]:
    """Return ``p`` (a 3-sequence or (3,) array) as three finite floats, else raise InputError naming ``signal``.

    Text is refused (``"123"`` would unpack as the point (1, 2, 3)).
    """
    if type(p) is np.ndarray:
        p = p.tolist()
    elif isinstance(p, (str, bytes)):
        raise InputError(signal, "expected a point of 3 coordinates [m], not text", value=p)
    try:
        x, y, z = p
        x = float(x)
        y = float(y)
        z = float(z)
    except (TypeError, ValueError):
        raise InputError(signal, "expected a point of 3 coordinates [m]", value=np.shape(p)) from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise InputError(signal, "non-finite coordinate", value=(x, y, z))
    return x, y, z


class FieldsKernelState(NamedTuple):
    """The arrays the field kernels read (:func:`~forcectl.twin.field_kernels.query_fields`).

    Attributes:
        values: Every field's cropped values [m], float32, one flat array.
        layout: One :data:`~forcectl.twin.field_kernels.FIELD_DTYPE` record per field, table order,
            stored as bytes (:func:`forcectl._records.records` views them).
        voxel_from_patient: The volume's inverse affine, first three rows (3, 4) [voxel / m].
    """

    values: NDArray[np.float32]
    layout: NDArray[np.uint8]
    voxel_from_patient: NDArray[np.float64]


class SignedDistanceField:
    """Narrow-band signed distance fields [m] of every structure of an anatomy (table order).

    Build with :meth:`build`. Distances are to the structure surfaces from the
    query point itself (the digital twin subtracts the burr radius).

    Attributes:
        anatomy: The anatomy the fields were built from.
        names: Structure names in table order.
        bands: Narrow-band half-width of each field [m], table order; field n is
            clamped to ``[-bands[n], bands[n]]``.
        band: The largest of ``bands`` [m].
    """

    def __init__(
        self,
        anatomy: Anatomy,
        fields: Sequence[NDArray[np.float32]],
        boxes: Sequence[tuple[int, int, int]],
        band: float | Sequence[float],
    ):
        """Use :meth:`build`; this wraps already computed cropped fields."""
        self.anatomy = anatomy
        self.names = anatomy.structures.names
        if len(fields) != len(self.names) or len(boxes) != len(self.names):
            raise AnatomyError(anatomy.source, "fields", f"expected {len(self.names)} fields, got {len(fields)}")
        if isinstance(band, (int, float, np.floating, np.integer)):
            bands = [float(band)] * len(self.names)
        else:
            bands = [float(b) for b in band]
        if len(bands) != len(self.names):
            raise ConfigError("bands", bands, f"expected {len(self.names)} values, one per structure")
        self.bands: tuple[float, ...] = tuple(bands)
        self.band = max(self.bands)
        arrays = [np.asarray(f, dtype=np.float32) for f in fields]
        # every field in one float32 array, so that one kernel call queries them all
        self._values = np.empty(int(sum(a.size for a in arrays)), dtype=np.float32)
        self._layout_bytes = record_bytes(FIELD_DTYPE, len(arrays))
        layout = records(self._layout_bytes, FIELD_DTYPE)
        off = 0
        for n, (a, b, bd) in enumerate(zip(arrays, boxes, bands, strict=True)):
            if a.ndim != 3:
                raise AnatomyError(anatomy.source, "fields", f"field {n} is not 3-D: shape {a.shape}")
            self._values[off : off + a.size] = a.reshape(-1)
            sh = a.shape
            rec = layout[n]
            rec["offset"] = off
            rec["lo"] = (int(b[0]), int(b[1]), int(b[2]))
            rec["top"] = (sh[0] - 2, sh[1] - 2, sh[2] - 2)
            rec["strides"] = (sh[1] * sh[2], sh[2])
            rec["band"] = bd
            # values at (or interpolated to) this field's clamp mean "at least band": reported as the
            # largest band of all fields, so that distances of fields with different bands compare right
            rec["clamp"] = float(np.float32(bd)) * (1.0 - 1e-6)
            rec["far"] = self.band
            off += a.size
        self._voxel_from_patient = np.ascontiguousarray(np.linalg.inv(anatomy.affine)[:3])
        self._spacing = anatomy.spacing
        self._isotropic = bool(np.ptp(self._spacing) <= 1e-9 * self._spacing.max())

    # -- construction ---------------------------------------------------
    @classmethod
    def build(
        cls,
        anatomy: Anatomy,
        band: float | Sequence[float] | None = None,
        *,
        burr_radius: float = 1e-3,
        occupancies: Sequence[NDArray[np.bool_] | None] | None = None,
    ) -> SignedDistanceField:
        """Compute every structure's field with ``edt``.

        Args:
            anatomy: The labelled volume; its affine must have orthogonal columns.
            band: Narrow-band half-width [m], one value for every field or one per
                structure (table order; see :func:`structure_bands`); default
                ``max(gamma_n) + burr_radius + 0.5 mm`` for every field.
            burr_radius: Burr radius [m] used for the default band.
            occupancies: Optional per-structure occupancy volumes (table order,
                full volume shape) replacing ``anatomy.mask(name)``; None entries
                use the mask. The drilling model passes the current bone here.

        Raises:
            AnatomyError: a volume axis shorter than 2 voxels, a skewed affine, or
                a wrong occupancy shape.
            ConfigError: a non-positive band or burr radius.
        """
        r = check_positive("burr_radius", burr_radius)
        n_s = len(anatomy.structures)
        if band is None:
            bands = [default_band(anatomy, r)] * n_s
        elif isinstance(band, (int, float, np.floating, np.integer)):
            bands = [check_positive("band", band)] * n_s
        else:
            bands = [check_positive(f"band[{i}]", b) for i, b in enumerate(band)]
            if len(bands) != n_s:
                raise ConfigError("band", band, f"expected {n_s} values, one per structure")
        check_geometry(anatomy)
        sp = anatomy.spacing
        shape = np.array(anatomy.shape)
        fields = []
        boxes = []
        iso = bool(np.ptp(sp) <= 1e-9 * sp.max())
        for n, name in enumerate(anatomy.structures.names):
            b = bands[n]
            pad = np.ceil(b / sp).astype(int) + 1
            occ = occupancies[n] if occupancies is not None else None
            if occ is None:
                occ = anatomy.mask(name)
            elif occ.shape != anatomy.shape:
                raise AnatomyError(anatomy.source, f"occupancies[{name}]", f"shape {occ.shape} != {anatomy.shape}")
            lo, hi = voxel_bbox(occ)
            if lo is None:  # empty (for example all bone drilled away): a minimal box, all +band
                lo_b = np.zeros(3, dtype=int)
                hi_b = np.minimum(shape, 2)
            else:
                lo_b = np.maximum(np.asarray(lo) - pad, 0)
                hi_b = np.minimum(np.asarray(hi) + pad, shape)
            sl = tuple(slice(int(a), int(c)) for a, c in zip(lo_b, hi_b, strict=True))
            fields.append(signed_distance(occ[sl], sp, b, isotropic=iso))
            boxes.append((int(lo_b[0]), int(lo_b[1]), int(lo_b[2])))
        return cls(anatomy, fields, boxes, bands)

    # -- introspection --------------------------------------------------
    @property
    def kernel_state(self) -> FieldsKernelState:
        """The arrays of the compiled queries (:mod:`forcectl.twin.field_kernels`), shared, not copied.

        For compiled callers such as the digital twin's tick: they read them
        and never resize them; only :meth:`recompute_region` writes ``values``.
        """
        return FieldsKernelState(self._values, self._layout_bytes, self._voxel_from_patient)

    @property
    def n_structures(self) -> int:
        """Number of structures (fields)."""
        return len(self.bands)

    @property
    def isotropic(self) -> bool:
        """Whether the volume's spacing is isotropic (the band-limited refresh applies)."""
        return self._isotropic

    def box(self, index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """Voxel index box ``(lo, hi)`` (hi exclusive) of field ``index`` in the volume."""
        rec = records(self._layout_bytes, FIELD_DTYPE)[self._check_index(index)]
        lo = rec["lo"].tolist()
        hi = (rec["top"] + 2 + rec["lo"]).tolist()
        return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])

    def _data(self, index: int) -> NDArray[np.float32]:
        """Field ``index``'s values as a 3-D view of its box (made on demand, never stored)."""
        rec = records(self._layout_bytes, FIELD_DTYPE)[index]
        shape = tuple((rec["top"] + 2).tolist())
        off = int(rec["offset"])
        return self._values[off : off + shape[0] * shape[1] * shape[2]].reshape(shape)

    def field(self, index: int) -> NDArray[np.float32]:
        """Read-only view of the stored (cropped, clamped) field ``index`` [m]."""
        v = self._data(self._check_index(index))
        v.setflags(write=False)
        return v

    @property
    def nbytes(self) -> int:
        """Memory held by the fields [bytes]."""
        return int(self._values.nbytes)

    def _check_index(self, index: int) -> int:
        if not isinstance(index, (int, np.integer)) or not 0 <= index < self.n_structures:
            raise InputError("index", f"expected a structure index in [0, {self.n_structures})", value=index)
        return int(index)

    # -- single-point queries -------------------------------------------
    def distances(self, p: ArrayLike) -> NDArray[np.float64]:
        """Signed distance [m] from patient point ``p`` to every structure, table order.

        Trilinear interpolation of each clamped field; where a field reaches its own
        band (or outside its box) the value is the largest band, :attr:`band`, so that
        fields with different bands compare correctly ("at least that far").
        """
        x, y, z = as_point("p", p)
        out = np.empty(self.n_structures)
        u, v, w = _voxel_coordinates(self._voxel_from_patient, x, y, z)
        field_values(self._values, self._layout_bytes, u, v, w, out)
        return out

    def distance_and_gradient(
        self, p: ArrayLike, index: int, *, normalize: bool = True
    ) -> tuple[float, NDArray[np.float64]]:
        """Signed distance [m] to structure ``index`` and its gradient at ``p``.

        Args:
            p: Patient point [m].
            index: Table index of the structure.
            normalize: Return the unit outward normal ``grad / |grad|`` (default);
                False returns the raw gradient of the interpolant (|grad| ~ 1 in
                the band, 0 where the field is clamped or outside its box).
        """
        idx = self._check_index(index)
        x, y, z = as_point("p", p)
        g = np.empty(3)
        d = field_distance_gradient(
            self._values, self._layout_bytes, self._voxel_from_patient, x, y, z, idx, bool(normalize), g
        )
        return float(d), g

    def distances_and_closest_normal(self, p: ArrayLike) -> tuple[list[float], int, tuple[float, float, float]]:
        """Distances to every structure (a list, table order), the closest index and its unit normal.

        One voxel transform, one trilinear pass over the fields, one gradient (one
        kernel call, :func:`~forcectl.twin.field_kernels.query_fields`). The normal
        is (0, 0, 0) where the closest field is flat (clamped).
        """
        x, y, z = as_point("p", p)
        d = np.empty(self.n_structures)
        g = np.empty(3)
        n = query_fields(self._values, self._layout_bytes, self._voxel_from_patient, x, y, z, d, g)
        return d.tolist(), int(n), (float(g[0]), float(g[1]), float(g[2]))

    # -- batch queries ---------------------------------------------------
    def distances_batch(self, P: ArrayLike) -> NDArray[np.float64]:
        """Signed distances [m] at ``m`` patient points ``P`` (m, 3) to every structure: (m, n).

        The single-point kernel in a compiled loop: agrees with :meth:`distances`.
        """
        pts = np.ascontiguousarray(as_finite_array("P", P, (None, 3)), dtype=np.float64)
        out = np.empty((pts.shape[0], self.n_structures))
        query_batch(self._values, self._layout_bytes, self._voxel_from_patient, pts, out)
        return out

    # -- updates (drilling) ----------------------------------------------
    def recompute_region(
        self,
        index: int,
        occupancy: NDArray[np.generic],
        occupancy_lo: Sequence[int],
        region_lo: Sequence[int],
        region_hi: Sequence[int],
        *,
        label: int | None = None,
    ) -> None:
        """Recompute field ``index`` on a sub-box and write back the region ``[region_lo, region_hi)``.

        The caller passes the structure's current occupancy over a compute box
        that contains the region grown by ``band`` (so every distance within the
        band is exact); values are written only where the region overlaps the
        field's own box. Used by the drilling model for dirty-region refreshes.

        Args:
            index: Table index of the structure.
            occupancy: Current occupancy over the compute box (nonzero inside),
                or with ``label`` a volume of labels (uint8, any strides).
            occupancy_lo: Volume voxel index of the compute box's first voxel.
            region_lo: First voxel (inclusive) of the region to write back.
            region_hi: Last voxel (exclusive) of the region to write back.
            label: When given (isotropic grids only), the structure is
                ``occupancy == label`` and only the occupancy within the band of
                the region is read (the drilling model passes its whole
                structure-id volume).
        """
        idx = self._check_index(index)
        if label is not None and not self._isotropic:
            raise ConfigError("label", label, "a label volume is only read on isotropic grids; pass the occupancy")
        (f_lo, f_hi) = self.box(idx)
        lo = [max(int(region_lo[a]), f_lo[a], int(occupancy_lo[a])) for a in range(3)]
        hi = [min(int(region_hi[a]), f_hi[a], int(occupancy_lo[a]) + occupancy.shape[a]) for a in range(3)]
        if any(h <= low for low, h in zip(lo, hi, strict=True)):
            return
        if label is not None or self._isotropic:
            if label is None:
                occupancy = np.ascontiguousarray(occupancy != 0).view(np.uint8)
            self._region_iso(idx, occupancy, 1 if label is None else int(label), occupancy_lo, lo, hi)
            return
        data = self._data(idx)
        dst = tuple(slice(lo[a] - f_lo[a], hi[a] - f_lo[a]) for a in range(3))
        src = tuple(slice(lo[a] - int(occupancy_lo[a]), hi[a] - int(occupancy_lo[a])) for a in range(3))
        phi = signed_distance(occupancy, self._spacing, self.bands[idx], isotropic=self._isotropic)
        data[dst] = phi[src]

    def _region_iso(
        self,
        index: int,
        occ: NDArray[np.generic],
        label: int,
        occ_lo: Sequence[int],
        lo: list[int],
        hi: list[int],
    ) -> None:
        """Isotropic grids: recompute field ``index`` on ``[lo, hi)`` (inside its box and ``occ``) from ``occ == label``.

        Only ``occ`` within the band of the region is read (see
        :func:`~forcectl.twin.distance_transform.region_signed_distance` for why
        the result equals a full rebuild).
        """
        (f_lo, _) = self.box(index)
        data = self._data(index)
        band = self.bands[index]
        h = float(self._spacing[0])
        o0, o1, o2 = int(occ_lo[0]), int(occ_lo[1]), int(occ_lo[2])
        p = window(band, h)
        if p > MAX_WINDOW:  # the kernel's int16 sums would overflow: edt over the region grown by p
            c_lo = [max(lo[a] - p, int(occ_lo[a])) for a in range(3)]
            c_hi = [min(hi[a] + p, int(occ_lo[a]) + occ.shape[a]) for a in range(3)]
            sub = occ[tuple(slice(c_lo[a] - int(occ_lo[a]), c_hi[a] - int(occ_lo[a])) for a in range(3))] == label
            phi = signed_distance(sub, self._spacing, band, isotropic=True)
            data[tuple(slice(lo[a] - f_lo[a], hi[a] - f_lo[a]) for a in range(3))] = phi[
                tuple(slice(lo[a] - c_lo[a], hi[a] - c_lo[a]) for a in range(3))
            ]
            return
        region_signed_distance(
            np.asarray(occ, dtype=np.uint8),
            int(label),
            lo[0] - o0,
            lo[1] - o1,
            lo[2] - o2,
            hi[0] - o0,
            hi[1] - o1,
            hi[2] - o2,
            p,
            h,
            band,
            data,
            lo[0] - f_lo[0],
            lo[1] - f_lo[1],
            lo[2] - f_lo[2],
        )


def default_band(anatomy: Anatomy, burr_radius: float) -> float:
    """Default narrow band [m]: the largest gamma of the table + burr radius + 0.5 mm."""
    return float(anatomy.structures.margins.max()) + float(burr_radius) + DEFAULT_BAND_MARGIN


def structure_bands(anatomy: Anatomy, burr_radius: float) -> list[float]:
    """Per-structure narrow bands [m]: ``gamma_n + burr radius + 0.5 mm`` (table order).

    A field only has to be exact where its structure can be decided on: within
    its own margin gamma_n of the burr surface. Bone (gamma = 0) thus needs a
    band of 1.5 mm for a 1 mm burr where a critical structure (gamma = 1.5 mm)
    needs 3 mm; the bone fields are the ones refreshed while drilling, and the
    refresh cost grows with the cube of the band.
    """
    r = float(burr_radius)
    return [float(m) + r + DEFAULT_BAND_MARGIN for m in anatomy.structures.margins]
