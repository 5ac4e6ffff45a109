"""Narrow-band signed distance fields, one per structure, with trilinear value and gradient.

For each structure ``n`` of the anatomy's table the field ``phi_n`` [m] is
positive outside the structure, negative inside and zero on its surface. It is
computed with the ``edt`` package (exact Euclidean distance transform,
anisotropic spacing honoured) from the structure's voxel occupancy:

    raw(x)  = D_out(x) - D_in(x)
    phi(x)  = raw(x) - sign(raw(x)) * h_n(x) / 2

where ``D_out`` is the distance from an outside voxel centre to the nearest
inside voxel centre, ``D_in`` the distance from an inside voxel centre to the
nearest outside voxel centre, and ``h_n / 2`` moves the zero level from the
voxel centres to the voxel faces half-way between them. ``h_n`` is the voxel
size along the surface normal: the spacing ``h`` for isotropic voxels, and
``sqrt(sum_k (n_k h_k)^2)`` with ``n = grad(raw) / |grad(raw)|`` for
anisotropic voxels. For a voxelised slab this makes the error lie in
``[-h_n/2, h_n/2)``; against analytic spheres, slabs and cylinders the
interpolated error stays within half a voxel in the band, except within a few
voxels of a medial axis (a sphere's centre, a tube's axis), where the distance
has a kink that trilinear interpolation rounds off (up to about one voxel). The
distance transform of a voxelised oblique surface is stair-stepped, so the
normal (the gradient direction) wobbles by up to about 20 degrees.

Narrow band: only ``|phi| <= band`` is meaningful; values are clamped to
``[-band, band]`` and each field is stored (float32) cropped to its structure's
voxel bounding box grown by ``band`` (plus one voxel), so memory scales with the
structures, not the whole volume. A query point outside a field's box returns
``+band`` (it is at least ``band`` from the structure, or outside the volume). The default band is the
largest margin gamma of the table plus the burr radius plus 0.5 mm, so every
distance the classifier compares is exact.

Queries interpolate trilinearly in continuous voxel coordinates
``u = A^-1 (p - o)`` (``anatomy.world_to_voxel``, so rotated affines work);
the gradient is that of the trilinear interpolant, mapped to patient axes by
``grad_p = A^-T grad_u``. All fields live in one float32 buffer, and every
query (single point, fused closest-normal, batch) is one call of the compiled
kernels below (``_query_k`` and friends, :mod:`forcectl._jit`); the digital
twin's per-tick kernel calls the same ones.

Refresh after drilling (isotropic grids): :meth:`SignedDistanceField.recompute_region`
runs a band-limited exact distance transform over the region only
(``_region_iso``): squared distances in voxel units are integers, capped above
``p^2`` with ``p = ceil((band + h/2) / h)`` (every larger value clamps), so each
separable pass looks only ``p`` voxels along its axis. Isotropic builds take
``edt``'s squared distances in voxel units through the same scalar map
(``_phi_iso``), so a refreshed region equals a full rebuild bit for bit.
Anisotropic grids refresh with ``edt`` over the region grown by the band.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import edt
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_array, check_positive
from .._jit import njit
from ..errors import AnatomyError, ConfigError, InputError
from .anatomy import Anatomy

__all__ = [
    "DEFAULT_BAND_MARGIN",
    "SignedDistanceField",
    "as_point",
    "default_band",
    "signed_distance",
    "structure_bands",
]

#: Margin [m] added to (largest gamma + burr radius) to give the default band.
DEFAULT_BAND_MARGIN = 0.5e-3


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
        # (_region_iso) reproduces them bit for bit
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
def _region_iso(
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
    n0, n1, n2 = occ.shape
    cap = np.int16(p * p + 1)
    zero = np.int16(0)
    mx = b0 - a0
    my = b1 - a1
    mz = b2 - a2
    ny = my + 2 * p
    lz = mz + 2 * p
    plane = ny * lz
    # pass 1 (axis 0): linear 1-D distance to the nearest voxel of each label, on the sub-box's planes
    # grown by p along axes 1 and 2 (flattened); positions outside occ are never seeds and keep
    # the value p + 1 (capped below)
    x_lo = max(a0 - p, 0)
    x_hi = min(b0 + p, n0)
    y_lo = max(a1 - p, 0)
    y_hi = min(b1 + p, n1)
    z_lo = max(a2 - p, 0)
    z_hi = min(b2 + p, n2)
    far = np.int16(p + 1)
    g = np.empty((2, mx, plane), dtype=np.int16)
    run_in = np.empty(plane, dtype=np.int16)
    run_out = np.empty(plane, dtype=np.int16)
    for sweep in range(2):
        run_in[:] = far
        run_out[:] = far
        for step in range(x_hi - x_lo):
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
    # pass 2 (axis 1): rows of the sub-box, min over the 2p + 1 row offsets
    rows = my * lz
    g2 = np.full((2, mx, rows), cap, dtype=np.int16)
    for c in range(2):
        for x in range(mx):
            for d in range(-p, p + 1):
                _minplus(g2[c, x], g[c, x, (p + d) * lz : (p + d) * lz + rows], np.int16(d * d))
    # pass 3 (axis 2): shifts within each padded row (the pad columns hold don't-care values)
    n3 = rows - 2 * p
    g3 = np.full((2, mx, n3), cap, dtype=np.int16)
    for c in range(2):
        for x in range(mx):
            for d in range(-p, p + 1):
                _minplus(g3[c, x], g2[c, x, p + d : p + d + n3], np.int16(d * d))
    # signed values through a table of the p^2 + 2 possible squared distances
    lut = np.empty((2, p * p + 2), dtype=np.float32)
    for k in range(p * p + 2):
        lut[0, k] = _phi_iso(float(k), False, h, band)
        lut[1, k] = _phi_iso(float(k), True, h, band)
    for x in range(mx):
        src_in = g3[0, x]
        src_out = g3[1, x]
        for y in range(my):
            line = occ[a0 + x, a1 + y]
            out = dst[d0 + x, d1 + y]
            base = y * lz
            for z in range(mz):
                if line[a2 + z] == label:
                    out[d2 + z] = lut[1, int(src_out[base + z])]
                else:
                    out[d2 + z] = lut[0, int(src_in[base + z])]


# -- compiled kernels: trilinear queries ------------------------------------------------------
# The fields live in one float32 buffer. ``meta`` (n, 9) int64 holds per field: offset into the
# buffer, box origin (3, volume voxel indices), largest base index per axis (3; the cell [i, i + 1]
# must exist) and the strides of axes 0 and 1. ``fp`` float64 holds the volume's inverse affine
# (3 x 4, row-major, 12 values), then the clamp of every field (n), then the largest band.


@njit
def _voxel_k(fp: NDArray[np.float64], x: float, y: float, z: float) -> tuple[float, float, float]:
    """Continuous voxel coordinates of patient point (x, y, z)."""
    return (
        fp[0] * x + fp[1] * y + fp[2] * z + fp[3],
        fp[4] * x + fp[5] * y + fp[6] * z + fp[7],
        fp[8] * x + fp[9] * y + fp[10] * z + fp[11],
    )


@njit
def _edge_k(
    buf: NDArray[np.float32], meta: NDArray[np.int64], f: int, u: float, v: float, w: float, far: float
) -> float:
    """Trilinear value of field ``f`` anywhere in its box (last cell layer included), ``far`` outside."""
    a = u - meta[f, 1]
    b = v - meta[f, 2]
    c = w - meta[f, 3]
    n0 = meta[f, 4]
    n1 = meta[f, 5]
    n2 = meta[f, 6]
    if not (0.0 <= a <= n0 + 1 and 0.0 <= b <= n1 + 1 and 0.0 <= c <= n2 + 1):
        return far
    i = min(int(a), n0)
    j = min(int(b), n1)
    k = min(int(c), n2)
    fx = a - i
    fy = b - j
    fz = c - k
    s0 = meta[f, 7]
    s1 = meta[f, 8]
    p = meta[f, 0] + i * s0 + j * s1 + k
    q = p + s1
    r = p + s0
    s = r + s1
    return (1 - fx) * (
        (1 - fy) * ((1 - fz) * buf[p] + fz * buf[p + 1]) + fy * ((1 - fz) * buf[q] + fz * buf[q + 1])
    ) + fx * ((1 - fy) * ((1 - fz) * buf[r] + fz * buf[r + 1]) + fy * ((1 - fz) * buf[s] + fz * buf[s + 1]))


@njit
def _values_k(
    buf: NDArray[np.float32],
    meta: NDArray[np.int64],
    fp: NDArray[np.float64],
    u: float,
    v: float,
    w: float,
    out: NDArray[np.float64],
) -> None:
    """Trilinear values of every field at continuous voxel coordinates (u, v, w) into ``out``.

    A value at or above its field's clamp (or outside its box) is the largest band.
    """
    n = meta.shape[0]
    far = fp[12 + n]
    i = math.floor(u)
    j = math.floor(v)
    k = math.floor(w)
    fx = u - i
    fy = v - j
    fz = w - k
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    w00 = gx * gy
    w01 = gx * fy
    w10 = fx * gy
    w11 = fx * fy
    for f in range(n):
        a = i - meta[f, 1]
        b = j - meta[f, 2]
        c = k - meta[f, 3]
        n0 = meta[f, 4]
        n1 = meta[f, 5]
        n2 = meta[f, 6]
        if 0 <= a <= n0 and 0 <= b <= n1 and 0 <= c <= n2:
            s0 = meta[f, 7]
            s1 = meta[f, 8]
            p = meta[f, 0] + a * s0 + b * s1 + c
            q = p + s1
            r = p + s0
            s = r + s1
            val = (
                w00 * (gz * buf[p] + fz * buf[p + 1])
                + w01 * (gz * buf[q] + fz * buf[q + 1])
                + w10 * (gz * buf[r] + fz * buf[r + 1])
                + w11 * (gz * buf[s] + fz * buf[s + 1])
            )
        elif a < -1 or b < -1 or c < -1 or a > n0 + 1 or b > n1 + 1 or c > n2 + 1:
            out[f] = far  # well outside the box
            continue
        else:
            val = _edge_k(buf, meta, f, u, v, w, far)
        out[f] = far if val >= fp[12 + f] else val


@njit
def _gradient_k(
    buf: NDArray[np.float32],
    meta: NDArray[np.int64],
    fp: NDArray[np.float64],
    f: int,
    u: float,
    v: float,
    w: float,
    g: NDArray[np.float64],
    normalize: bool,
) -> None:
    """Gradient of field ``f``'s trilinear interpolant in patient axes into ``g`` (3,); zero outside its box.

    ``grad_p = A^-T grad_u``; with ``normalize`` the unit vector (zero stays zero).
    """
    a = u - meta[f, 1]
    b = v - meta[f, 2]
    c = w - meta[f, 3]
    n0 = meta[f, 4]
    n1 = meta[f, 5]
    n2 = meta[f, 6]
    if not (0.0 <= a <= n0 + 1 and 0.0 <= b <= n1 + 1 and 0.0 <= c <= n2 + 1):
        g[0] = 0.0
        g[1] = 0.0
        g[2] = 0.0
        return
    i = min(int(a), n0)
    j = min(int(b), n1)
    k = min(int(c), n2)
    fx = a - i
    fy = b - j
    fz = c - k
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    s0 = meta[f, 7]
    s1 = meta[f, 8]
    p = meta[f, 0] + i * s0 + j * s1 + k
    q = p + s1
    r = p + s0
    s = r + s1
    c000 = np.float64(buf[p])
    c001 = np.float64(buf[p + 1])
    c010 = np.float64(buf[q])
    c011 = np.float64(buf[q + 1])
    c100 = np.float64(buf[r])
    c101 = np.float64(buf[r + 1])
    c110 = np.float64(buf[s])
    c111 = np.float64(buf[s + 1])
    du = gy * (gz * (c100 - c000) + fz * (c101 - c001)) + fy * (gz * (c110 - c010) + fz * (c111 - c011))
    dv = gx * (gz * (c010 - c000) + fz * (c011 - c001)) + fx * (gz * (c110 - c100) + fz * (c111 - c101))
    dw = gx * (gy * (c001 - c000) + fy * (c011 - c010)) + fx * (gy * (c101 - c100) + fy * (c111 - c110))
    g0 = fp[0] * du + fp[4] * dv + fp[8] * dw
    g1 = fp[1] * du + fp[5] * dv + fp[9] * dw
    g2 = fp[2] * du + fp[6] * dv + fp[10] * dw
    if normalize:
        nrm = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if nrm > 0.0:
            g0 = g0 / nrm
            g1 = g1 / nrm
            g2 = g2 / nrm
    g[0] = g0
    g[1] = g1
    g[2] = g2


@njit
def _query_k(
    buf: NDArray[np.float32],
    meta: NDArray[np.int64],
    fp: NDArray[np.float64],
    x: float,
    y: float,
    z: float,
    d: NDArray[np.float64],
    g: NDArray[np.float64],
) -> int:
    """Distances of patient point (x, y, z) to every field into ``d``, the closest's unit normal into ``g``.

    Returns the closest index (the first of equal minima).
    """
    u, v, w = _voxel_k(fp, x, y, z)
    _values_k(buf, meta, fp, u, v, w, d)
    n = 0
    best = d[0]
    for idx in range(1, d.size):
        if d[idx] < best:
            best = d[idx]
            n = idx
    _gradient_k(buf, meta, fp, n, u, v, w, g, True)
    return n


@njit
def _distance_gradient_k(
    buf: NDArray[np.float32],
    meta: NDArray[np.int64],
    fp: NDArray[np.float64],
    x: float,
    y: float,
    z: float,
    f: int,
    normalize: bool,
    g: NDArray[np.float64],
) -> float:
    """Distance to field ``f`` (the largest band where clamped) and its gradient into ``g``."""
    u, v, w = _voxel_k(fp, x, y, z)
    far = fp[12 + meta.shape[0]]
    dist = _edge_k(buf, meta, f, u, v, w, far)
    if dist >= fp[12 + f]:
        dist = far
    _gradient_k(buf, meta, fp, f, u, v, w, g, normalize)
    return dist


@njit
def _batch_k(
    buf: NDArray[np.float32],
    meta: NDArray[np.int64],
    fp: NDArray[np.float64],
    P: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """:func:`_values_k` at every row of ``P`` (m, 3) into ``out`` (m, n)."""
    for r in range(P.shape[0]):
        u, v, w = _voxel_k(fp, P[r, 0], P[r, 1], P[r, 2])
        _values_k(buf, meta, fp, u, v, w, out[r])


#: Largest window (voxels) of the band-limited refresh kernel: its int16 sums reach 2 p^2 + 1.
MAX_WINDOW = 127


def window(band: float, h: float) -> int:
    """Voxels ``p`` beyond which a squared distance is clamped: ``ceil((band + h/2) / h)``."""
    return int(math.ceil((band + 0.5 * h) / h - 1e-9))


def as_point(signal: str, p: Any) -> tuple[float, float, float]:
    """Return ``p`` (a 3-sequence or (3,) array) as three finite floats, else raise InputError naming ``signal``.

    The scalar fast path of the per-tick queries (no numpy conversion).
    """
    if type(p) is np.ndarray:
        p = p.tolist()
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


class _Field:
    """One cropped field: its box in volume voxel indices and float32 data (a view into the shared buffer)."""

    __slots__ = ("band", "clamp", "data", "hi", "lo")

    def __init__(self, data: NDArray[np.float32], lo: tuple[int, int, int], band: float):
        self.band = float(band)
        # values at (or interpolated to) this field's clamp mean "at least band": reported as the
        # largest band of all fields, so that distances of fields with different bands compare right
        self.clamp = float(np.float32(band)) * (1.0 - 1e-6)
        self.data = data
        self.lo: tuple[int, int, int] = lo
        self.hi: tuple[int, int, int] = (lo[0] + data.shape[0], lo[1] + data.shape[1], lo[2] + data.shape[2])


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
        # every field in one float32 buffer, so that one kernel call queries them all
        arrays = [np.asarray(f, dtype=np.float32) for f in fields]
        sizes = [a.size for a in arrays]
        self._buf = np.empty(int(sum(sizes)), dtype=np.float32)
        self._meta = np.zeros((len(arrays), 9), dtype=np.int64)
        self._fields = []
        off = 0
        for n, (a, b, bd) in enumerate(zip(arrays, boxes, bands, strict=True)):
            if a.ndim != 3:
                raise AnatomyError(anatomy.source, "fields", f"field {n} is not 3-D: shape {a.shape}")
            view = self._buf[off : off + a.size].reshape(a.shape)
            view[...] = a
            lo = (int(b[0]), int(b[1]), int(b[2]))
            self._fields.append(_Field(view, lo, bd))
            sh = a.shape
            self._meta[n] = (off, lo[0], lo[1], lo[2], sh[0] - 2, sh[1] - 2, sh[2] - 2, sh[1] * sh[2], sh[2])
            off += a.size
        inv = np.linalg.inv(anatomy.affine)
        self._fp = np.concatenate([inv[:3].reshape(-1), [f.clamp for f in self._fields], [self.band]])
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
            lo, hi = _bbox(occ)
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
    def n_structures(self) -> int:
        """Number of structures (fields)."""
        return len(self._fields)

    def box(self, index: int) -> tuple[tuple[int, int, int], tuple[int, int, int]]:
        """Voxel index box ``(lo, hi)`` (hi exclusive) of field ``index`` in the volume."""
        f = self._fields[self._check_index(index)]
        return f.lo, f.hi

    def field(self, index: int) -> NDArray[np.float32]:
        """Read-only view of the stored (cropped, clamped) field ``index`` [m]."""
        v = self._fields[self._check_index(index)].data.view()
        v.setflags(write=False)
        return v

    @property
    def nbytes(self) -> int:
        """Memory held by the fields [bytes]."""
        return int(sum(f.data.nbytes for f in self._fields))

    def _check_index(self, index: int) -> int:
        if not isinstance(index, (int, np.integer)) or not 0 <= index < len(self._fields):
            raise InputError("index", f"expected a structure index in [0, {len(self._fields)})", value=index)
        return int(index)

    def __reduce__(self) -> tuple[Any, ...]:
        # the field views share one buffer: rebuild it (pickle, copy.deepcopy, Dask)
        return (
            SignedDistanceField,
            (self.anatomy, [f.data for f in self._fields], [f.lo for f in self._fields], list(self.bands)),
        )

    # -- single-point queries (hot path) --------------------------------
    def distances(self, p: ArrayLike) -> NDArray[np.float64]:
        """Signed distance [m] from patient point ``p`` to every structure, table order.

        Trilinear interpolation of each clamped field; where a field reaches its own
        band (or outside its box) the value is the largest band, :attr:`band`, so that
        fields with different bands compare correctly ("at least that far").
        """
        x, y, z = as_point("p", p)
        out = np.empty(len(self._fields))
        u, v, w = _voxel_k(self._fp, x, y, z)
        _values_k(self._buf, self._meta, self._fp, u, v, w, out)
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
        d = _distance_gradient_k(self._buf, self._meta, self._fp, x, y, z, idx, bool(normalize), g)
        return d, g

    def distances_and_closest_normal(self, p: ArrayLike) -> tuple[list[float], int, tuple[float, float, float]]:
        """Distances to every structure (a list, table order), the closest index and its unit normal.

        One voxel transform, one trilinear pass over the fields, one gradient (one
        kernel call). The normal is (0, 0, 0) where the closest field is flat (clamped).
        """
        x, y, z = as_point("p", p)
        d = np.empty(len(self._fields))
        g = np.empty(3)
        n = self.query_unchecked(x, y, z, d, g)
        return d.tolist(), n, (float(g[0]), float(g[1]), float(g[2]))

    def query_unchecked(self, x: float, y: float, z: float, d: NDArray[np.float64], g: NDArray[np.float64]) -> int:
        """Hot path, no validation: distances at patient point (x, y, z) into ``d`` (n,), the closest's normal into ``g`` (3,).

        ``x, y, z`` must be finite floats [m]; ``d`` and ``g`` float64 arrays of the
        right sizes (written in place). Returns the closest index. Same values as
        :meth:`distances_and_closest_normal`.
        """
        return int(_query_k(self._buf, self._meta, self._fp, x, y, z, d, g))

    # -- batch queries ---------------------------------------------------
    def distances_batch(self, P: ArrayLike) -> NDArray[np.float64]:
        """Signed distances [m] at ``m`` patient points ``P`` (m, 3) to every structure: (m, n).

        The single-point kernel in a compiled loop: agrees with :meth:`distances`.
        """
        pts = np.ascontiguousarray(as_finite_array("P", P, (None, 3)), dtype=np.float64)
        out = np.empty((pts.shape[0], len(self._fields)))
        _batch_k(self._buf, self._meta, self._fp, pts, out)
        return out

    # -- updates (drilling) ----------------------------------------------
    def recompute_region(
        self,
        index: int,
        occupancy: NDArray[np.generic],
        occupancy_lo: Sequence[int],
        region_lo: Sequence[int],
        region_hi: Sequence[int],
    ) -> None:
        """Recompute field ``index`` on a sub-box and write back the region ``[region_lo, region_hi)``.

        The caller passes the structure's current occupancy over a compute box
        that contains the region grown by ``band`` (so every distance within the
        band is exact); values are written only where the region overlaps the
        field's own box. Used by the drilling model for dirty-region refreshes.

        Args:
            index: Table index of the structure.
            occupancy: Current occupancy over the compute box (nonzero inside).
            occupancy_lo: Volume voxel index of the compute box's first voxel.
            region_lo: First voxel (inclusive) of the region to write back.
            region_hi: Last voxel (exclusive) of the region to write back.
        """
        f = self._fields[index]
        lo = [max(int(region_lo[a]), f.lo[a], int(occupancy_lo[a])) for a in range(3)]
        hi = [min(int(region_hi[a]), f.hi[a], int(occupancy_lo[a]) + occupancy.shape[a]) for a in range(3)]
        if any(h <= low for low, h in zip(lo, hi, strict=True)):
            return
        if self._isotropic:
            self._region_iso(index, np.ascontiguousarray(occupancy != 0).view(np.uint8), 1, occupancy_lo, lo, hi)
            return
        dst = tuple(slice(lo[a] - f.lo[a], hi[a] - f.lo[a]) for a in range(3))
        src = tuple(slice(lo[a] - int(occupancy_lo[a]), hi[a] - int(occupancy_lo[a])) for a in range(3))
        phi = signed_distance(occupancy, self._spacing, f.band, isotropic=self._isotropic)
        f.data[dst] = phi[src]

    def _region_iso(
        self,
        index: int,
        occ: NDArray[np.uint8],
        label: int,
        occ_lo: Sequence[int],
        region_lo: Sequence[int],
        region_hi: Sequence[int],
    ) -> None:
        """Isotropic grids: recompute field ``index`` on ``[region_lo, region_hi)`` from ``occ == label``.

        ``occ`` (uint8, any strides) covers the volume box starting at ``occ_lo``;
        only the part of the region inside the field's box and ``occ`` is written,
        and only ``occ`` within the band of that part is read (see the kernel,
        :func:`_region_iso`, for why the result equals a full rebuild). The
        drilling model passes its whole structure-id volume here.
        """
        f = self._fields[index]
        lo = [max(int(region_lo[a]), f.lo[a], int(occ_lo[a])) for a in range(3)]
        hi = [min(int(region_hi[a]), f.hi[a], int(occ_lo[a]) + occ.shape[a]) for a in range(3)]
        if lo[0] >= hi[0] or lo[1] >= hi[1] or lo[2] >= hi[2]:
            return
        h = float(self._spacing[0])
        o0, o1, o2 = int(occ_lo[0]), int(occ_lo[1]), int(occ_lo[2])
        p = window(f.band, h)
        if p > MAX_WINDOW:  # the kernel's int16 sums would overflow: edt over the region grown by p
            c_lo = [max(lo[a] - p, int(occ_lo[a])) for a in range(3)]
            c_hi = [min(hi[a] + p, int(occ_lo[a]) + occ.shape[a]) for a in range(3)]
            sub = occ[tuple(slice(c_lo[a] - int(occ_lo[a]), c_hi[a] - int(occ_lo[a])) for a in range(3))] == label
            phi = signed_distance(sub, self._spacing, f.band, isotropic=True)
            f.data[tuple(slice(lo[a] - f.lo[a], hi[a] - f.lo[a]) for a in range(3))] = phi[
                tuple(slice(lo[a] - c_lo[a], hi[a] - c_lo[a]) for a in range(3))
            ]
            return
        _region_iso(
            occ,
            int(label),
            lo[0] - o0,
            lo[1] - o1,
            lo[2] - o2,
            hi[0] - o0,
            hi[1] - o1,
            hi[2] - o2,
            p,
            h,
            f.band,
            f.data,
            lo[0] - f.lo[0],
            lo[1] - f.lo[1],
            lo[2] - f.lo[2],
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


def _bbox(mask: NDArray[np.generic]) -> tuple[tuple[int, int, int] | None, tuple[int, int, int] | None]:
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
