"""The bone fields' dirty-region refresh in one compiled call, and the record that plans it.

After drilling, :meth:`~forcectl.twin.drilling.BurrDrilling.refresh` recomputes
each bone field over its dirty box ``B`` (the voxels removed since the last
refresh, kept in the structure's
:data:`~forcectl.twin.burr_kernel.BURR_STRUCTURE_DTYPE` record): the region
``R = B`` grown by the field's pad is written back, computed by the
band-limited kernel
:func:`~forcectl.twin.distance_transform.region_signed_distance`, which reads
the structure ids within the window of ``R``. :func:`refresh_fields` does this
for every dirty structure that the plan marks ``compiled`` in one call, with
the same kernel on the same arguments as the Python path it replaces
(:meth:`~forcectl.twin.sdf.SignedDistanceField.recompute_region` with a
label), so the refreshed values are the same, bit for bit.

The plan is one :data:`REFRESH_DTYPE` record per structure (table order),
written once by the drilling model from the fields' bands and the grid, and
stored as its bytes (:mod:`forcectl._records`). A structure is ``compiled``
when the Python path would call the band-limited kernel on the structure ids
in place: its voxels all carry its own id (no overlap with another
structure), the grid is isotropic and the field's window fits the kernel
(``window <= MAX_WINDOW``). Every other dirty structure stays dirty for the
Python path (the occupancy copy, or ``edt`` for a wide window); the call
says how many it left.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from .burr_kernel import BURR_STRUCTURE_DTYPE
from .distance_transform import region_signed_distance
from .field_kernels import FIELD_DTYPE

__all__ = ["REFRESH_DTYPE", "refresh_fields"]

#: How one structure's field is refreshed (one record per structure, table order).
#:
#: ``pad`` (3): voxels the dirty box is grown by per axis to give the region
#: written back (the field's band plus half a voxel, in voxels); ``window``: the
#: band-limited kernel's window ``p`` of the field's band
#: (:func:`~forcectl.twin.distance_transform.window`); ``compiled``: refreshed by
#: :func:`refresh_fields` (else by the Python path).
REFRESH_DTYPE = np.dtype([("pad", np.int64, (3,)), ("window", np.int64), ("compiled", np.bool_)])


@njit
def _refresh_field(
    rec: Any,
    plan: Any,
    field: Any,
    label: int,
    sid: NDArray[np.uint8],
    values: NDArray[np.float32],
    h: float,
) -> None:
    """Refresh one field over its dirty region (``rec``, ``plan``, ``field``: its three records)."""
    n = sid.shape
    pad = plan["pad"]
    dlo = rec["dirty_lo"]
    dhi = rec["dirty_hi"]
    f_lo = field["lo"]
    top = field["top"]
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for a in range(3):
        # the region (dirty box grown by the pad, inside the volume) within the field's box
        lo[a] = max(max(dlo[a] - pad[a], 0), f_lo[a])
        hi[a] = min(min(dhi[a] + pad[a], n[a]), f_lo[a] + top[a] + 2)
        if hi[a] <= lo[a]:
            return
    s0, s1, s2 = top[0] + 2, top[1] + 2, top[2] + 2
    off = field["offset"]
    data = values[off : off + s0 * s1 * s2].reshape((s0, s1, s2))
    region_signed_distance(
        sid, label, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2], plan["window"], h, field["band"], data,
        lo[0] - f_lo[0], lo[1] - f_lo[1], lo[2] - f_lo[2],
    )  # fmt: skip


@njit
def refresh_fields(
    structures_bytes: NDArray[np.uint8],
    plan_bytes: NDArray[np.uint8],
    sid: NDArray[np.uint8],
    values: NDArray[np.float32],
    layout_bytes: NDArray[np.uint8],
    h: float,
) -> tuple[int, int]:
    """Refresh every dirty ``compiled`` structure's field in place.

    Args:
        structures_bytes: The drilling model's structure records
            (:data:`~forcectl.twin.burr_kernel.BURR_STRUCTURE_DTYPE`, as stored);
            the refreshed ones are marked clean.
        plan_bytes: One :data:`REFRESH_DTYPE` record per structure (as stored).
        sid: The structure id of every voxel (uint8, the volume's shape).
        values: The fields' values (float32, flat; written over the regions).
        layout_bytes: The fields' :data:`~forcectl.twin.field_kernels.FIELD_DTYPE` records (as stored).
        h: The voxel edge [m] (isotropic grid).

    Returns:
        ``(done, pending)``: the fields refreshed, and the dirty structures left
        for the Python path (not ``compiled``).
    """
    structures = structures_bytes.view(BURR_STRUCTURE_DTYPE)
    plans = plan_bytes.view(REFRESH_DTYPE)
    layout = layout_bytes.view(FIELD_DTYPE)
    done = 0
    pending = 0
    for idx in range(structures.shape[0]):
        rec = structures[idx]
        if not rec["dirty"]:
            continue
        if not plans[idx]["compiled"]:
            pending += 1
            continue
        rec["dirty"] = False
        done += 1
        _refresh_field(rec, plans[idx], layout[idx], idx, sid, values, h)
    return done, pending
