"""The burr footprint kernel and the records of the drilling state it reads and writes.

The burr is a sphere of radius ``r`` [m] centred at the tool tip ``c``
(patient frame). Its *footprint* is the set of voxels whose centres ``x_v``
satisfy ``|x_v - c| <= r``; it is found from a precomputed stencil of integer
voxel offsets ``o`` (every offset with ``|A o| <= r + half the voxel
diagonal``, ``A`` the affine's linear part) around the voxel nearest to ``c``,
tested exactly with ``|A (b + o - u)|^2 = |A o|^2 + 2 (A o) . e + |e|^2 <= r^2``
where ``u`` is the continuous voxel coordinate of ``c``, ``b = round(u)`` and
``e = A (b - u)``. One compiled kernel (:func:`burr_footprint`) loops over the
few hundred stencil voxels and does the removal, injury and dirty-box
bookkeeping in the same pass; the digital twin's per-tick kernel calls it too.

State (owned by :class:`~forcectl.twin.drilling.BurrDrilling`, handed out as
its ``kernel_state``; records stored as their bytes, :mod:`forcectl._records`):
one :data:`BURR_DTYPE` record (the volume's geometry and
change counters), one :data:`BURR_STRUCTURE_DTYPE` record per structure (table
order), one :data:`STENCIL_DTYPE` record per stencil voxel, and three volumes of
the anatomy's shape: the structure id of every voxel (``uint8``,
:data:`NO_STRUCTURE` where none remains), the removed and the injured masks.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = [
    "BURR_DTYPE",
    "BURR_STRUCTURE_DTYPE",
    "NO_STRUCTURE",
    "STENCIL_DTYPE",
    "any_dirty",
    "burr_footprint",
    "stencil",
    "structure_counts",
]

#: Structure id of voxels that belong to no (remaining) structure.
NO_STRUCTURE = 255

#: The drilling model's geometry and change counters (one record).
#:
#: ``shape`` (3): the volume's shape [voxels]; ``strides`` (2): flat strides of
#: volume axes 0 and 1 (axis 2 is 1); ``reach`` (3): the stencil's half-extent
#: per axis [voxels]; ``voxel_from_patient`` (3, 4): the inverse affine's first
#: three rows [voxel / m]; ``linear`` (3, 3): the affine's linear part ``A``
#: [m / voxel]; ``version``: incremented by every step that removed bone or
#: injured; ``removal_changes`` / ``injury_changes``: incremented by every step
#: that removed bone / injured (so callers re-read counts only when they changed).
BURR_DTYPE = np.dtype(
    [
        ("shape", np.int64, (3,)),
        ("strides", np.int64, (2,)),
        ("reach", np.int64, (3,)),
        ("voxel_from_patient", np.float64, (3, 4)),
        ("linear", np.float64, (3, 3)),
        ("version", np.int64),
        ("removal_changes", np.int64),
        ("injury_changes", np.int64),
    ]
)

#: One structure's drilling state (one record per structure, table order).
#:
#: ``critical``: never removed, counted as injury; ``removed``: bone voxels
#: removed; ``injured``: unique critical voxels covered; ``dirty``: removal not
#: yet refreshed in its field, over the voxel box ``[dirty_lo, dirty_hi)``;
#: ``covered``: voxels the last footprint covered (before its removal).
BURR_STRUCTURE_DTYPE = np.dtype(
    [
        ("critical", np.bool_),
        ("removed", np.int64),
        ("injured", np.int64),
        ("dirty", np.bool_),
        ("dirty_lo", np.int64, (3,)),
        ("dirty_hi", np.int64, (3,)),
        ("covered", np.int64),
    ]
)

#: One stencil voxel (one record per voxel offset the footprint may cover).
#:
#: ``offset`` (3): voxel offset ``o`` from the voxel nearest the burr centre;
#: ``flat``: the same offset in the flat volume; ``ao`` (3): ``A o`` [m];
#: ``q``: ``(r^2 - |A o|^2) / 2`` [m^2] (the voxel is in the footprint when
#: ``(A o) . e + |e|^2 / 2 <= q``; lattice ties count as inside).
STENCIL_DTYPE = np.dtype([("offset", np.int64, (3,)), ("flat", np.int64), ("ao", np.float64, (3,)), ("q", np.float64)])


def stencil(
    linear: NDArray[np.float64], spacing: NDArray[np.float64], shape: tuple[int, ...], r: float
) -> NDArray[np.void]:
    """The :data:`STENCIL_DTYPE` records of a burr of radius ``r`` [m] on a grid with linear part ``linear``.

    Every voxel offset ``o`` with ``|A o| <= r + half the voxel diagonal`` (``spacing`` [m] per axis),
    flat offsets for a volume of ``shape``.
    """
    half_diag = 0.5 * float(np.linalg.norm(spacing))
    ext = np.ceil((r + half_diag) / spacing).astype(int) + 1
    grid = np.indices(tuple(2 * ext + 1)).reshape(3, -1).T - ext
    world = grid @ linear.T
    keep = np.einsum("ij,ij->i", world, world) <= (r + half_diag) ** 2
    offsets = grid[keep]
    P = world[keep]
    out = np.zeros(len(offsets), dtype=STENCIL_DTYPE)
    out["offset"] = offsets
    out["flat"] = offsets[:, 0] * (shape[1] * shape[2]) + offsets[:, 1] * shape[2] + offsets[:, 2]
    out["ao"] = P
    # voxel centres exactly on the sphere (lattice ties) count as inside despite rounding:
    # |P + e|^2 <= r^2  <=>  P.e + |e|^2 / 2 <= (r^2 - |P|^2) / 2 = Q
    out["q"] = 0.5 * (r * r * (1.0 + 1e-9) - np.einsum("ij,ij->i", P, P))
    return out


@njit
def any_dirty(structures_bytes: NDArray[np.uint8]) -> bool:
    """Whether any structure has removal not yet refreshed in its field (the records as stored)."""
    structures = structures_bytes.view(BURR_STRUCTURE_DTYPE)
    for i in range(structures.shape[0]):
        if structures[i]["dirty"]:
            return True
    return False


@njit
def structure_counts(structures_bytes: NDArray[np.uint8], injured: bool) -> NDArray[np.int64]:
    """Per structure, table order, the ``injured`` (True) or ``removed`` voxel counts of the records as stored (a new array).

    One call where viewing the records from Python (a structured view, then its
    field) would cost more than the counts: the twin reads them on every tick that removed bone.
    """
    structures = structures_bytes.view(BURR_STRUCTURE_DTYPE)
    n = structures.shape[0]
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = structures[i]["injured"] if injured else structures[i]["removed"]
    return out


@njit
def _grow_dirty(rec: NDArray[np.void], lo0: int, lo1: int, lo2: int, hi0: int, hi1: int, hi2: int) -> None:
    """Grow a structure's dirty box (``rec``: its BURR_STRUCTURE_DTYPE record) by ``[lo, hi)``."""
    dlo = rec["dirty_lo"]
    dhi = rec["dirty_hi"]
    if not rec["dirty"]:
        dlo[0], dlo[1], dlo[2] = lo0, lo1, lo2
        dhi[0], dhi[1], dhi[2] = hi0, hi1, hi2
    else:
        dlo[0], dlo[1], dlo[2] = min(dlo[0], lo0), min(dlo[1], lo1), min(dlo[2], lo2)
        dhi[0], dhi[1], dhi[2] = max(dhi[0], hi0), max(dhi[1], hi1), max(dhi[2], hi2)
    rec["dirty"] = True


@njit
def _centre_voxel(g: NDArray[np.void], x: float, y: float, z: float) -> tuple[int, int, int, float, float, float, int]:
    """Voxel ``b`` nearest patient point (x, y, z), ``e = A (b - u)`` [m] and where the stencil lies.

    ``g``: the BURR_DTYPE record. The last value is 0 (stencil out of the
    volume), 1 (partly in: clip each voxel) or 2 (wholly in).
    """
    vfp = g["voxel_from_patient"]
    u0 = vfp[0, 0] * x + vfp[0, 1] * y + vfp[0, 2] * z + vfp[0, 3]
    u1 = vfp[1, 0] * x + vfp[1, 1] * y + vfp[1, 2] * z + vfp[1, 3]
    u2 = vfp[2, 0] * x + vfp[2, 1] * y + vfp[2, 2] * z + vfp[2, 3]
    b0 = round(u0)
    b1 = round(u1)
    b2 = round(u2)
    sh = g["shape"]
    ex = g["reach"]
    if b0 + ex[0] < 0 or b0 - ex[0] >= sh[0] or b1 + ex[1] < 0 or b1 - ex[1] >= sh[1]:
        return 0, 0, 0, 0.0, 0.0, 0.0, 0
    if b2 + ex[2] < 0 or b2 - ex[2] >= sh[2]:
        return 0, 0, 0, 0.0, 0.0, 0.0, 0
    a0 = b0 - u0
    a1 = b1 - u1
    a2 = b2 - u2
    A = g["linear"]
    e0 = A[0, 0] * a0 + A[0, 1] * a1 + A[0, 2] * a2
    e1 = A[1, 0] * a0 + A[1, 1] * a1 + A[1, 2] * a2
    e2 = A[2, 0] * a0 + A[2, 1] * a1 + A[2, 2] * a2
    inside = (
        b0 - ex[0] >= 0
        and b0 + ex[0] < sh[0]
        and b1 - ex[1] >= 0
        and b1 + ex[1] < sh[1]
        and b2 - ex[2] >= 0
        and b2 + ex[2] < sh[2]
    )
    return b0, b1, b2, e0, e1, e2, 2 if inside else 1


@njit
def _walk_stencil(
    g: NDArray[np.void],
    structures: NDArray[np.void],
    stencil: NDArray[np.void],
    sid: NDArray[np.uint8],
    removed: NDArray[np.bool_],
    injured: NDArray[np.bool_],
    b0: int,
    b1: int,
    b2: int,
    e0: float,
    e1: float,
    e2: float,
    clip: bool,
    drill: bool,
) -> tuple[int, int, int, int, int, int, int, int]:
    """The stencil voxels in the footprint around voxel ``b``: counts, removal, injury (flat volumes).

    Returns (removed voxels, new injured voxels, then the removed voxels' box
    as offsets from ``b``: lo (3), hi (3) inclusive; empty when nothing was removed).
    """
    n = structures.shape[0]
    half = 0.5 * (e0 * e0 + e1 * e1 + e2 * e2)
    sh = g["shape"]
    st = g["strides"]
    base = b0 * st[0] + b1 * st[1] + b2
    n_removed = 0
    n_injured = 0
    r0 = r1 = r2 = 1 << 40
    q0 = q1 = q2 = -(1 << 40)
    for m in range(stencil.shape[0]):
        s = stencil[m]
        ao = s["ao"]
        if ao[0] * e0 + ao[1] * e1 + ao[2] * e2 + half > s["q"]:
            continue
        o = s["offset"]
        if clip:
            i = b0 + o[0]
            j = b1 + o[1]
            k = b2 + o[2]
            if i < 0 or j < 0 or k < 0 or i >= sh[0] or j >= sh[1] or k >= sh[2]:
                continue
        f = base + s["flat"]
        sv = np.int64(sid[f])
        if sv >= n:
            continue  # no (remaining) structure
        rec = structures[sv]
        rec["covered"] += 1
        if not drill:
            continue
        if not rec["critical"]:
            sid[f] = NO_STRUCTURE
            removed[f] = True
            n_removed += 1
            r0 = min(r0, o[0])
            r1 = min(r1, o[1])
            r2 = min(r2, o[2])
            q0 = max(q0, o[0])
            q1 = max(q1, o[1])
            q2 = max(q2, o[2])
        elif not injured[f]:
            injured[f] = True
            rec["injured"] += 1
            n_injured += 1
    return n_removed, n_injured, int(r0), int(r1), int(r2), int(q0), int(q1), int(q2)


@njit
def burr_footprint(
    x: float,
    y: float,
    z: float,
    burr_bytes: NDArray[np.uint8],
    structures_bytes: NDArray[np.uint8],
    stencil_bytes: NDArray[np.uint8],
    sid: NDArray[np.uint8],
    removed: NDArray[np.bool_],
    injured: NDArray[np.bool_],
    drill: bool,
) -> tuple[int, int, int, int]:
    """One footprint of the burr centred at patient point (x, y, z) [m]; with ``drill`` also removal and injury.

    ``burr_bytes, structures_bytes, stencil_bytes, sid, removed, injured``: the
    drilling model's kernel state (module docstring; the records as stored, as
    bytes; the volumes C-contiguous). Writes every structure's ``covered``
    count; with ``drill`` removes the bone voxels (``sid`` to
    :data:`NO_STRUCTURE`, ``removed`` set), marks newly covered critical voxels
    ``injured``, and updates the counts, dirty boxes (grown by the box of the
    removed voxels) and change counters.

    Returns (structures touched, bone voxels removed, new injured voxels,
    bit mask of the touched structures below 62).
    """
    structures = structures_bytes.view(BURR_STRUCTURE_DTYPE)
    n = structures.shape[0]
    for i in range(n):
        structures[i]["covered"] = 0
    g = burr_bytes.view(BURR_DTYPE)[0]
    b0, b1, b2, e0, e1, e2, where = _centre_voxel(g, x, y, z)
    if where == 0:
        return 0, 0, 0, 0
    n_removed, n_injured, r0, r1, r2, q0, q1, q2 = _walk_stencil(
        g,
        structures,
        stencil_bytes.view(STENCIL_DTYPE),
        sid.reshape(-1),
        removed.reshape(-1),
        injured.reshape(-1),
        b0,
        b1,
        b2,
        e0,
        e1,
        e2,
        where == 1,
        drill,
    )
    touched = 0
    mask = 0
    for sidx in range(n):
        rec = structures[sidx]
        c = rec["covered"]
        if c == 0:
            continue
        touched += 1
        if sidx < 62:
            mask |= 1 << sidx
        if drill and not rec["critical"]:
            rec["removed"] += c
            # the box of this step's removed voxels (of every bone structure; they are within the
            # sphere's box): every voxel whose stored value the removal can change is within the band of it
            _grow_dirty(rec, b0 + r0, b1 + r1, b2 + r2, b0 + q0 + 1, b1 + q1 + 1, b2 + q2 + 1)
    if n_removed > 0:
        g["version"] += 1
        g["removal_changes"] += 1
    if n_injured > 0:
        g["version"] += 1
        g["injury_changes"] += 1
    return touched, n_removed, n_injured, mask
