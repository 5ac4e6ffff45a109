"""Compiled trilinear queries of the narrow-band fields, and the record that lays the fields out.

Every structure's cropped field is stored (float32) in one flat array
``values``; one :data:`FIELD_DTYPE` record per field says where its box lies
in the volume and in ``values``, and at which value it is clamped (the records
are stored as their bytes and viewed by each kernel: :mod:`forcectl._records`). The volume's
``voxel_from_patient`` (3 x 4: the inverse affine's first three rows) maps
patient points [m] to continuous voxel coordinates ``u = A^-1 (p - o)``.
:class:`~forcectl.twin.sdf.SignedDistanceField` owns the three arrays and
hands them out as :attr:`~forcectl.twin.sdf.SignedDistanceField.kernel_state`.

Queries interpolate trilinearly in continuous voxel coordinates; the gradient
is that of the trilinear interpolant, mapped to patient axes by
``grad_p = A^-T grad_u``. Where a field reaches its clamp, or outside its box,
it reports ``far`` (the largest band of all fields), so that fields with
different bands compare right ("at least that far").

Compiled callers (the digital twin's tick, the simulator's ground truth) call
:func:`query_fields`, the one entry point for "distances and the closest
normal at a point"; :func:`field_distance_gradient` and :func:`query_batch`
serve the other queries of the fields' class.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["FIELD_DTYPE", "field_distance_gradient", "field_values", "query_batch", "query_fields"]

#: One field's layout (one record per structure, table order).
#:
#: ``offset``: index in ``values`` of the box's first voxel; ``lo`` (3): the box's
#: first voxel in volume voxel indices; ``top`` (3): the largest cell base index
#: per box axis (box shape - 2: the cell ``[i, i + 1]`` must exist);
#: ``strides`` (2): strides of box axes 0 and 1 in ``values`` (axis 2 is 1);
#: ``band`` [m]: the field is clamped to ``[-band, band]``; ``clamp`` [m]: values
#: at or above it mean "at least the band" (the float32 band, less 1 ppm);
#: ``far`` [m]: what such a value reports (the largest band of all fields).
FIELD_DTYPE = np.dtype(
    [
        ("offset", np.int64),
        ("lo", np.int64, (3,)),
        ("top", np.int64, (3,)),
        ("strides", np.int64, (2,)),
        ("band", np.float64),
        ("clamp", np.float64),
        ("far", np.float64),
    ]
)


@njit
def voxel_coordinates(vfp: NDArray[np.float64], x: float, y: float, z: float) -> tuple[float, float, float]:
    """Continuous voxel coordinates of patient point (x, y, z) [m] (``vfp``: voxel_from_patient, 3 x 4)."""
    return (
        vfp[0, 0] * x + vfp[0, 1] * y + vfp[0, 2] * z + vfp[0, 3],
        vfp[1, 0] * x + vfp[1, 1] * y + vfp[1, 2] * z + vfp[1, 3],
        vfp[2, 0] * x + vfp[2, 1] * y + vfp[2, 2] * z + vfp[2, 3],
    )


@njit
def _edge_k(values: NDArray[np.float32], layout: NDArray[np.void], f: int, u: float, v: float, w: float) -> float:
    """Trilinear value of field ``f`` anywhere in its box (last cell layer included), ``far`` outside."""
    rec = layout[f]
    lo = rec["lo"]
    top = rec["top"]
    a = u - lo[0]
    b = v - lo[1]
    c = w - lo[2]
    if not (0.0 <= a <= top[0] + 1 and 0.0 <= b <= top[1] + 1 and 0.0 <= c <= top[2] + 1):
        return rec["far"]
    i = min(int(a), top[0])
    j = min(int(b), top[1])
    k = min(int(c), top[2])
    fx = a - i
    fy = b - j
    fz = c - k
    st = rec["strides"]
    p = rec["offset"] + i * st[0] + j * st[1] + k
    q = p + st[1]
    r = p + st[0]
    s = r + st[1]
    vv = values
    return (1 - fx) * (
        (1 - fy) * ((1 - fz) * vv[p] + fz * vv[p + 1]) + fy * ((1 - fz) * vv[q] + fz * vv[q + 1])
    ) + fx * ((1 - fy) * ((1 - fz) * vv[r] + fz * vv[r + 1]) + fy * ((1 - fz) * vv[s] + fz * vv[s + 1]))


@njit
def field_values(
    values: NDArray[np.float32], layout: NDArray[np.uint8], u: float, v: float, w: float, out: NDArray[np.float64]
) -> None:
    """Trilinear values [m] of every field at continuous voxel coordinates (u, v, w) into ``out`` (n,).

    ``layout``: the fields' records as stored (bytes). A value at or above its
    field's clamp (or outside its box) is the field's ``far``.
    """
    _values_k(values, layout.view(FIELD_DTYPE), u, v, w, out)


@njit
def _values_k(
    values: NDArray[np.float32], layout: NDArray[np.void], u: float, v: float, w: float, out: NDArray[np.float64]
) -> None:
    """:func:`field_values` on the viewed records."""
    n = layout.shape[0]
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
        rec = layout[f]
        lo = rec["lo"]
        top = rec["top"]
        a = i - lo[0]
        b = j - lo[1]
        c = k - lo[2]
        if 0 <= a <= top[0] and 0 <= b <= top[1] and 0 <= c <= top[2]:
            st = rec["strides"]
            p = rec["offset"] + a * st[0] + b * st[1] + c
            q = p + st[1]
            r = p + st[0]
            s = r + st[1]
            val = (
                w00 * (gz * values[p] + fz * values[p + 1])
                + w01 * (gz * values[q] + fz * values[q + 1])
                + w10 * (gz * values[r] + fz * values[r + 1])
                + w11 * (gz * values[s] + fz * values[s + 1])
            )
        elif a < -1 or b < -1 or c < -1 or a > top[0] + 1 or b > top[1] + 1 or c > top[2] + 1:
            out[f] = rec["far"]  # well outside the box
            continue
        else:
            val = _edge_k(values, layout, f, u, v, w)
        out[f] = rec["far"] if val >= rec["clamp"] else val


@njit
def _gradient_k(
    values: NDArray[np.float32],
    layout: NDArray[np.void],
    vfp: NDArray[np.float64],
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
    rec = layout[f]
    lo = rec["lo"]
    top = rec["top"]
    a = u - lo[0]
    b = v - lo[1]
    c = w - lo[2]
    if not (0.0 <= a <= top[0] + 1 and 0.0 <= b <= top[1] + 1 and 0.0 <= c <= top[2] + 1):
        g[0] = 0.0
        g[1] = 0.0
        g[2] = 0.0
        return
    i = min(int(a), top[0])
    j = min(int(b), top[1])
    k = min(int(c), top[2])
    fx = a - i
    fy = b - j
    fz = c - k
    gx = 1.0 - fx
    gy = 1.0 - fy
    gz = 1.0 - fz
    st = rec["strides"]
    p = rec["offset"] + i * st[0] + j * st[1] + k
    q = p + st[1]
    r = p + st[0]
    s = r + st[1]
    c000 = np.float64(values[p])
    c001 = np.float64(values[p + 1])
    c010 = np.float64(values[q])
    c011 = np.float64(values[q + 1])
    c100 = np.float64(values[r])
    c101 = np.float64(values[r + 1])
    c110 = np.float64(values[s])
    c111 = np.float64(values[s + 1])
    du = gy * (gz * (c100 - c000) + fz * (c101 - c001)) + fy * (gz * (c110 - c010) + fz * (c111 - c011))
    dv = gx * (gz * (c010 - c000) + fz * (c011 - c001)) + fx * (gz * (c110 - c100) + fz * (c111 - c101))
    dw = gx * (gy * (c001 - c000) + fy * (c011 - c010)) + fx * (gy * (c101 - c100) + fy * (c111 - c110))
    g0 = vfp[0, 0] * du + vfp[1, 0] * dv + vfp[2, 0] * dw
    g1 = vfp[0, 1] * du + vfp[1, 1] * dv + vfp[2, 1] * dw
    g2 = vfp[0, 2] * du + vfp[1, 2] * dv + vfp[2, 2] * dw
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
def query_fields(
    values: NDArray[np.float32],
    layout_bytes: NDArray[np.uint8],
    vfp: NDArray[np.float64],
    x: float,
    y: float,
    z: float,
    d: NDArray[np.float64],
    g: NDArray[np.float64],
) -> int:
    """Distances [m] of patient point (x, y, z) to every field into ``d`` (n,), the closest's unit normal into ``g``.

    ``values, layout_bytes, vfp``: the fields' kernel state
    (:attr:`~forcectl.twin.sdf.SignedDistanceField.kernel_state`). The caller
    passes finite coordinates and float64 ``d`` (n,) and ``g`` (3,), written in
    place. Returns the closest index (the first of equal minima); the normal is
    zero where the closest field is flat (clamped).
    """
    layout = layout_bytes.view(FIELD_DTYPE)
    u, v, w = voxel_coordinates(vfp, x, y, z)
    _values_k(values, layout, u, v, w, d)
    n = 0
    best = d[0]
    for idx in range(1, d.size):
        if d[idx] < best:
            best = d[idx]
            n = idx
    _gradient_k(values, layout, vfp, n, u, v, w, g, True)
    return n


@njit
def field_distance_gradient(
    values: NDArray[np.float32],
    layout_bytes: NDArray[np.uint8],
    vfp: NDArray[np.float64],
    x: float,
    y: float,
    z: float,
    f: int,
    normalize: bool,
    g: NDArray[np.float64],
) -> float:
    """Distance [m] of patient point (x, y, z) to field ``f`` (``far`` where clamped) and its gradient into ``g``."""
    layout = layout_bytes.view(FIELD_DTYPE)
    u, v, w = voxel_coordinates(vfp, x, y, z)
    dist = _edge_k(values, layout, f, u, v, w)
    if dist >= layout[f]["clamp"]:
        dist = layout[f]["far"]
    _gradient_k(values, layout, vfp, f, u, v, w, g, normalize)
    return dist


@njit
def query_batch(
    values: NDArray[np.float32],
    layout_bytes: NDArray[np.uint8],
    vfp: NDArray[np.float64],
    P: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """:func:`field_values` at every patient point row of ``P`` (m, 3) [m] into ``out`` (m, n)."""
    layout = layout_bytes.view(FIELD_DTYPE)
    for r in range(P.shape[0]):
        u, v, w = voxel_coordinates(vfp, P[r, 0], P[r, 1], P[r, 2])
        _values_k(values, layout, u, v, w, out[r])
