"""Signed distance of a voxel occupancy: the exact transform and the band-limited region refresh.

For a structure's voxel occupancy the signed distance ``phi`` [m] is positive
outside, negative inside and zero on the surface. It is computed with the
``edt`` package (exact Euclidean distance transform, anisotropic spacing
honoured):

    raw(x)  = D_out(x) - D_in(x)
    phi(x)  = raw(x) - sign(raw(x)) * h_n(x) / 2

where ``D_out`` is the distance from an outside voxel centre to the nearest
inside voxel centre, ``D_in`` the distance from an inside voxel centre to the
nearest outside voxel centre, and ``h_n / 2`` moves the zero level from the
voxel centres to the voxel faces half-way between them. ``h_n`` is the voxel
size along the surface normal: the spacing ``h`` for isotropic voxels, and
``sqrt(sum_k (n_k h_k)^2)`` with ``n = grad(raw) / |grad(raw)|`` for
anisotropic voxels. For a voxelised slab this makes the error lie in
``[-h_n/2, h_n/2)``. Values are clamped to ``[-band, band]``.

Refresh after drilling (isotropic grids): :func:`region_signed_distance` is a
band-limited exact distance transform over a region only: squared distances in
voxel units are integers, capped above ``p^2`` with ``p = window(band, h)``
(every larger value clamps), so each separable pass looks only ``p`` voxels
along its axis. Isotropic builds take ``edt``'s squared distances in voxel
units through the same scalar map (``_phi_iso``), so a refreshed region equals
a full rebuild bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import edt
import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..errors import AnatomyError
from .anatomy import Anatomy

__all__ = ["MAX_WINDOW", "check_geometry", "region_signed_distance", "signed_distance", "voxel_bbox", "window"]

#: Largest window (voxels) of the band-limited refresh kernel: its int16 sums reach 2 p^2 + 1.
MAX_WINDOW = 127


def signed_distance(
    occupancy: NDArray[np.generic],
    spacing: Sequence[float] | NDArray[np.float64],
    band: float,
    *,
    isotropic: bool | None = None,
) -> NDArray[np.float32]:
    """Signed distance [m] of a voxel occupancy, positive outside, clamped to ``[-band, band]``.

    Args:
        occupancy: 3-D array, nonzero inside the structure.
        spacing: Voxel size along each axis [m].
        band: Clamp value [m] (> 0).
        isotropic: Whether the spacing is isotropic (computed when None); selects
            the constant half-voxel correction instead of the normal-dependent one.

    Returns:
        A new C-contiguous float32 array of the occupancy's shape (see the module
        docstring for the formula).
    """
    occ = np.ascontiguousarray(occupancy != 0).view(np.uint8)
    sp = tuple(float(s) for s in spacing)
    if isotropic is None:
        isotropic = max(sp) - min(sp) <= 1e-9 * max(sp)
    if not occ.any():
        return np.full(occ.shape, band, dtype=np.float32)
    if occ.all():
        return np.full(occ.shape, -band, dtype=np.float32)
    # one multi-label transform (labels 1 = outside, 2 = inside): every voxel gets the distance to the
    # nearest centre of the other label, |raw|; identical to two binary transforms, about a third faster
    if isotropic and max(sp) - min(sp) <= 1e-9 * max(sp):
        # squared distances in voxel units are exact integers (float32 holds them up to 2^24): the
        # values then depend on the voxel alone, not on the box, and the band-limited refresh kernel
        # (region_signed_distance) reproduces them bit for bit
        sq = np.ascontiguousarray(edt.edtsq(occ + np.uint8(1), anisotropy=(1.0, 1.0, 1.0)), dtype=np.float32)
        _signed_from_squared_iso(sq.reshape(-1), occ.reshape(-1), sp[0], float(band), window(float(band), sp[0]))
        return np.ascontiguousarray(sq, dtype=np.float32)
    inside = occ.view(np.bool_)
    raw = edt.edt(occ + np.uint8(1), anisotropy=sp)
    if isotropic:  # declared isotropic by the caller (nearly equal spacings): the constant correction
        raw -= np.float32(0.5 * sp[0])
        np.negative(raw, out=raw, where=inside)
        np.clip(raw, -band, band, out=raw)
        return np.ascontiguousarray(raw, dtype=np.float32)
    np.negative(raw, out=raw, where=inside)
    g = np.gradient(raw, *sp)
    gn = np.sqrt(g[0] ** 2 + g[1] ** 2 + g[2] ** 2)
    hn2 = (g[0] * sp[0]) ** 2 + (g[1] * sp[1]) ** 2 + (g[2] * sp[2]) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        hn = np.where(gn > 1e-6, np.sqrt(hn2) / np.maximum(gn, 1e-30), np.float32(np.mean(sp)))
    raw -= np.copysign(0.5 * hn, raw).astype(np.float32)
    np.clip(raw, -band, band, out=raw)
    return np.ascontiguousarray(raw, dtype=np.float32)


# -- compiled kernels (isotropic grids) -------------------------------------------------------
@njit
def _phi_iso(k: float, inside: bool, h: float, band: float) -> float:
    """Clamped signed distance from the squared voxel distance ``k`` to the nearest voxel of the other label."""
    r = math.sqrt(np.float64(k)) * h - 0.5 * h  # float64 even for a float32 k
    if inside:
        r = -r
    if r > band:
        return band
    if r < -band:
        return -band
    return r


@njit
def _signed_from_squared_iso(sq: NDArray[np.float32], occ: NDArray[np.uint8], h: float, band: float, p: int) -> None:
    """In place: squared voxel distances (flat, exact integers) -> the clamped signed field.

    Through a table of :func:`_phi_iso` over ``k = 0 .. p^2 + 1`` (``p = window(band, h)``):
    every larger ``k`` clamps exactly like ``p^2 + 1``, so this is :func:`_phi_iso` per voxel.
    """
    cap = p * p + 1
    stride = cap + 1
    lut = np.empty(2 * stride, dtype=np.float32)  # outside, then inside
    for k in range(stride):
        lut[k] = _phi_iso(float(k), False, h, band)
        lut[stride + k] = _phi_iso(float(k), True, h, band)
    fcap = np.float32(cap)
    for i in range(sq.size):
        v = sq[i]
        k = int(v) if v < fcap else cap  # inf included
        sq[i] = lut[k + stride * (occ[i] != 0)]


@njit
def _minplus(dst: NDArray[np.int16], src: NDArray[np.int16], w: np.int16) -> None:
    """``dst = min(dst, src + w)`` elementwise on int16 (same lengths; no overflow: vectorised 16 wide)."""
    for j in range(dst.size):
        v = np.int16(src[j] + w)
        d = dst[j]
        dst[j] = v if v < d else d


@njit
def region_signed_distance(
    occ: NDArray[np.uint8],
    label: int,
    a0: int,
    a1: int,
    a2: int,
    b0: int,
    b1: int,
    b2: int,
    p: int,
    h: float,
    band: float,
    dst: NDArray[np.float32],
    d0: int,
    d1: int,
    d2: int,
) -> None:
    """Signed field of ``occ == label`` on the sub-box ``[a, b)`` of ``occ``, written to ``dst[d:d + b - a]``.

    A band-limited separable exact Euclidean distance transform in voxel units:
    squared distances are exact integers (int16: ``p <= MAX_WINDOW``), and those
    above ``p^2`` are capped at ``p^2 + 1``, where
    ``p = window(band, h)`` makes every such value clamp to the band anyway. So
    each pass only needs ``p`` voxels on either side: pass 1 (axis 0, the 1-D
    distance by a forward and a backward sweep) runs on the sub-box's planes
    grown by ``p`` in axes 1 and 2, pass 2 (axis 1) and pass 3 (axis 2) take
    the minimum of ``g + d^2`` over the ``2p + 1`` offsets ``d`` on the sub-box's
    rows. Every squared distance up to ``p^2`` is the exact minimum over the
    whole ``occ`` box, so the result equals :func:`signed_distance` of ``occ``
    on the sub-box, bit for bit (both map the squared distance through
    :func:`_phi_iso`). Voxels outside ``occ`` are no seeds, as in ``edt``. The
    work arrays hold both labels: [0] the distance to ``label`` voxels (used
    by the others), [1] to the other voxels (used by ``label`` voxels).
    """
    mx = b0 - a0
    lz = b2 - a2 + 2 * p
    g = _axis0_pass(occ, label, a0, a1, a2, b0, b1, b2, p)
    g3 = _rows_pass(g, mx, b1 - a1, lz, p)
    # signed values through a table of the p^2 + 2 possible squared distances
    lut = np.empty((2, p * p + 2), dtype=np.float32)
    for k in range(p * p + 2):
        lut[0, k] = _phi_iso(float(k), False, h, band)
        lut[1, k] = _phi_iso(float(k), True, h, band)
    for x in range(mx):
        src_in = g3[0, x]
        src_out = g3[1, x]
        for y in range(b1 - a1):
            line = occ[a0 + x, a1 + y]
            out = dst[d0 + x, d1 + y]
            base = y * lz
            for z in range(b2 - a2):
                if line[a2 + z] == label:
                    out[d2 + z] = lut[1, int(src_out[base + z])]
                else:
                    out[d2 + z] = lut[0, int(src_in[base + z])]


@njit
def _axis0_pass(
    occ: NDArray[np.uint8], label: int, a0: int, a1: int, a2: int, b0: int, b1: int, b2: int, p: int
) -> NDArray[np.int16]:
    """Pass 1 of :func:`region_signed_distance` (axis 0): capped squared 1-D distances to each label.

    On the sub-box's planes grown by ``p`` along axes 1 and 2 (flattened), by a
    forward sweep from ``p`` planes before the sub-box to its last plane and a
    backward sweep from ``p`` planes after it to its first; positions outside
    ``occ`` are never seeds and keep the value ``p + 1`` (capped). Returns
    (2, b0 - a0, planes).
    """
    n0, n1, n2 = occ.shape
    cap = np.int16(p * p + 1)
    zero = np.int16(0)
    lz = b2 - a2 + 2 * p
    plane = (b1 - a1 + 2 * p) * lz
    x_lo = max(a0 - p, 0)
    x_hi = min(b0 + p, n0)
    y_lo = max(a1 - p, 0)
    y_hi = min(b1 + p, n1)
    z_lo = max(a2 - p, 0)
    z_hi = min(b2 + p, n2)
    far = np.int16(p + 1)
    g = np.empty((2, b0 - a0, plane), dtype=np.int16)
    run_in = np.empty(plane, dtype=np.int16)
    run_out = np.empty(plane, dtype=np.int16)
    for sweep in range(2):
        run_in[:] = far
        run_out[:] = far
        # forward up to the sub-box's last plane, backward down to its first: beyond, nothing is stored
        for step in range(b0 - x_lo if sweep == 0 else x_hi - a0):
            x = x_lo + step if sweep == 0 else x_hi - 1 - step
            for y in range(y_lo, y_hi):
                line = occ[x, y, z_lo:z_hi]
                j0 = (y - a1 + p) * lz + z_lo - a2 + p
                ri = run_in[j0 : j0 + z_hi - z_lo]
                ro = run_out[j0 : j0 + z_hi - z_lo]
                for z in range(z_hi - z_lo):
                    e = line[z] == label
                    vi = np.int16(min(ri[z] + 1, far))
                    vo = np.int16(min(ro[z] + 1, far))
                    ri[z] = zero if e else vi
                    ro[z] = vo if e else zero
            if a0 <= x < b0:
                gi = g[0, x - a0]
                go = g[1, x - a0]
                if sweep == 0:
                    gi[:] = run_in
                    go[:] = run_out
                else:
                    for j in range(plane):
                        v = gi[j]
                        v = run_in[j] if run_in[j] < v else v
                        gi[j] = np.int16(v * v) if v <= p else cap
                        v = go[j]
                        v = run_out[j] if run_out[j] < v else v
                        go[j] = np.int16(v * v) if v <= p else cap
    return g


@njit
def _rows_pass(g: NDArray[np.int16], mx: int, my: int, lz: int, p: int) -> NDArray[np.int16]:
    """Passes 2 (axis 1) and 3 (axis 2) of :func:`region_signed_distance`: min over the 2p + 1 offsets."""
    cap = np.int16(p * p + 1)
    rows = my * lz
    g2 = np.full((2, mx, rows), cap, dtype=np.int16)
    for c in range(2):
        for x in range(mx):
            for d in range(-p, p + 1):
                _minplus(g2[c, x], g[c, x, (p + d) * lz : (p + d) * lz + rows], np.int16(d * d))
    # pass 3: shifts within each padded row (the pad columns hold don't-care values)
    n3 = rows - 2 * p
    g3 = np.full((2, mx, n3), cap, dtype=np.int16)
    for c in range(2):
        for x in range(mx):
            for d in range(-p, p + 1):
                _minplus(g3[c, x], g2[c, x, p + d : p + d + n3], np.int16(d * d))
    return g3


def window(band: float, h: float) -> int:
    """Voxels ``p`` beyond which a squared distance is clamped: ``ceil((band + h/2) / h)``."""
    return int(math.ceil((band + 0.5 * h) / h - 1e-9))


def check_geometry(anatomy: Anatomy) -> None:
    """Raise AnatomyError unless every axis has >= 2 voxels and the affine's columns are orthogonal."""
    if min(anatomy.shape) < 2:
        raise AnatomyError(
            anatomy.source, "labels", f"every axis needs >= 2 voxels for interpolation, got {anatomy.shape}"
        )
    cols = anatomy.affine[:3, :3] / anatomy.spacing
    if not np.allclose(cols.T @ cols, np.eye(3), atol=1e-6):
        raise AnatomyError(
            anatomy.source, "affine", "direction cosines are not orthogonal (skewed grids are not supported)"
        )


def voxel_bbox(mask: NDArray[np.generic]) -> tuple[tuple[int, int, int] | None, tuple[int, int, int] | None]:
    """Voxel bounding box (lo inclusive, hi exclusive) of the nonzero voxels, or (None, None)."""
    lo = []
    hi = []
    for axis in range(3):
        other = tuple(a for a in range(3) if a != axis)
        nz = np.flatnonzero(np.any(mask, axis=other))
        if nz.size == 0:
            return None, None
        lo.append(int(nz[0]))
        hi.append(int(nz[-1]) + 1)
    return (lo[0], lo[1], lo[2]), (hi[0], hi[1], hi[2])
