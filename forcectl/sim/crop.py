"""Cropping an anatomy to the part a drilling plan can reach (a session's fields and state need only that box)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import AnatomyError
from ..twin.anatomy import Anatomy

if TYPE_CHECKING:
    from .plan import DrillingPlan

__all__ = ["DEFAULT_AIR_PAD", "DEFAULT_CROP_PAD", "crop_to_plan"]

#: Air and bone kept around the plan's path when a session crops its anatomy [m]: the surgeon's
#: lead (force bound / stiffness), erratic overshoot and the fields' bands all stay well inside it.
DEFAULT_CROP_PAD = 8e-3

#: Air kept around the material when a session crops its anatomy [m]: more than the twin's field band
#: (largest margin + burr radius + 0.5 mm = 3 mm with the defaults) and the plan's entries (3 mm above the bone).
DEFAULT_AIR_PAD = 4e-3


def _material_box(anatomy: Anatomy) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Voxel index box ``[lo, hi)`` of every voxel of a table structure."""
    values = np.concatenate([np.asarray(v, dtype=np.int64) for v in anatomy.label_values.values()])
    mat = np.isin(anatomy.labels, values)
    lo, hi = np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int64)
    for ax in range(3):
        occupied = np.flatnonzero(mat.any(axis=tuple(a for a in range(3) if a != ax)))
        if occupied.size == 0:
            raise AnatomyError(anatomy.source, "labels", "no material to crop to")
        lo[ax], hi[ax] = occupied[0], occupied[-1] + 1
    return lo, hi


def crop_to_plan(
    anatomy: Anatomy, plan: DrillingPlan, pad: float = DEFAULT_CROP_PAD, air_pad: float = DEFAULT_AIR_PAD
) -> Anatomy:
    """The part of ``anatomy`` near the plan's path and its material, same patient frame.

    The box holds what is within ``pad`` of the plan's path (entries and waypoints)
    and within ``air_pad`` of the material (the voxels of the table's structures). A
    session only ever touches and senses the anatomy near the burr, and its fields
    need the air only within their band of the material (beyond it, and outside the
    volume, a field reads its band), so on a large volume (a real 256^3 or 512^3 scan)
    its fields and drilling state need only this box: the session's cost then no
    longer grows with the field of view. The anatomy itself is returned when the box
    would not make it smaller.

    Args:
        anatomy: The anatomy.
        plan: The drilling plan.
        pad: Margin around the plan's path [m].
        air_pad: Margin around the material [m]; at least the twin's field band
            (largest margin + burr radius + 0.5 mm) for the fields to be exact.
    """
    pad = check_positive("pad", pad)
    air_pad = check_positive("air_pad", air_pad)
    pts = np.concatenate([np.vstack([r.entry[None, :], r.waypoints]) for r in plan.regions])
    ijk = anatomy.world_to_voxel(pts)
    n_pad = pad / anatomy.spacing
    lo = np.floor(ijk.min(axis=0) - n_pad).astype(int)
    hi = np.ceil(ijk.max(axis=0) + n_pad).astype(int) + 1
    m_lo, m_hi = _material_box(anatomy)
    n_air = np.ceil(air_pad / anatomy.spacing).astype(int)
    lo = np.maximum(np.maximum(lo, m_lo - n_air), 0)
    hi = np.minimum(np.minimum(hi, m_hi + n_air), np.array(anatomy.shape))
    if np.all(lo == 0) and np.all(hi == np.array(anatomy.shape)):
        return anatomy
    return anatomy.cropped(lo, hi)
