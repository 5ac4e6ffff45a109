"""The drilling world's named state: its record dtypes and the layout of its state bytes.

:class:`~forcectl.sim.world.DrillingWorld` keeps its whole mutable state in one
``uint8`` array, the bytes of nine named *sections* laid end to end (each
starting on an 8-byte boundary). :func:`world_sections` views them; every
kernel starts with it and Python code uses the same function, so the layout is
defined once:

====================  ==========================  ==========================================
section               records / dtype             what
====================  ==========================  ==========================================
``world``             1 :data:`WORLD_DTYPE`       constants, grid sizes, the step's history
``structures``        n :data:`STRUCTURE_DTYPE`   material and cumulative removal / injury
``stencil``           S :data:`STENCIL_DTYPE`     the voxel offsets around the burr
``cache``             S :data:`CACHE_DTYPE`       the material voxels near the cache centre
``active``            S :data:`ACTIVE_DTYPE`      the cached voxels the burr overlaps now
``fraction``          V float64                   remaining material per padded voxel
``labels``            V int8                      structure per padded voxel (-1 none)
``injured``           V int8                      1 once a critical voxel was overlapped
``occupancy``         O int8                      dilated coarse occupancy of the initial material
====================  ==========================  ==========================================

n structures, S stencil offsets (the cache capacity), V padded voxels and O
occupancy blocks are the counts in the ``world`` record. The state travels as
one plain array (numba types a plain array argument on its fast path, see
:mod:`forcectl._records`), so a step is one kernel call with one state argument
and a copy or a pickle of a world carries its whole state.

The kernels are in :mod:`forcectl.sim.world_kernel`; why one array of
sections and not one argument per record: ``docs/design/world-state.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = [
    "ACTIVE_DTYPE",
    "BAD_DT",
    "BAD_TIP",
    "BAD_VELOCITY",
    "CACHE_DTYPE",
    "CONTACT_OUT",
    "STENCIL_DTYPE",
    "STEP_OK",
    "STRUCTURE_DTYPE",
    "WORLD_DTYPE",
    "state_size",
    "structure_totals",
    "world_sections",
]

#: The world's constants, grid and step history (one record).
#:
#: Constants: ``burr_radius`` r [m], ``voxel_edge`` h [m], ``voxel_volume`` [m^3],
#: ``reach`` (r + h/2: closer voxels overlap the burr) [m], ``cache_margin`` [m],
#: ``removal_coefficient`` k [m/(N*s)], ``removal_threshold`` (fraction),
#: ``minus_inv_edge`` (-1/h) [1/m], ``overlap_offset`` ((reach - h)/h),
#: ``skip_distance2`` [m^2] (beyond it a voxel certainly has no overlap),
#: ``index_from_patient`` (3 x 3) and ``index_origin`` (3): the patient -> voxel
#: index map, ``patient_from_index`` (3 x 3) [m/voxel], ``min_area`` (pi h^2, the
#: smallest projected contact area) [m^2].
#: Grid: ``n_structures``, ``n_stencil``, ``n_voxels`` (padded), ``n_occupancy``
#: (blocks), ``pad`` [voxels], ``shape`` (3, padded), ``strides`` (flat strides of
#: axes 0 and 1; axis 2 has stride 1), ``block`` (edge of an occupancy block
#: [voxels]), ``occupancy_shape`` (3), ``area_every`` (eroding steps between
#: refreshes of the projected area).
#: History: ``t`` (time of the last step) [s], ``depth_prev`` (the previous step's
#: equivalent depth) [m], ``area`` (projected contact area) [m^2], ``area_age``
#: (eroding steps until the next refresh), ``eroding_steps`` (the removal check
#: runs on every 4th), ``cache_centre`` (3, patient frame) [m], ``cache_count``
#: (cached voxels, -1 without a cache), ``cache_single`` (the one structure in the
#: cache, -1 when several), ``cache_any_critical`` and ``cache_any_bone`` (0 / 1).
WORLD_DTYPE = np.dtype(
    [
        ("burr_radius", np.float64),
        ("voxel_edge", np.float64),
        ("voxel_volume", np.float64),
        ("reach", np.float64),
        ("cache_margin", np.float64),
        ("removal_coefficient", np.float64),
        ("removal_threshold", np.float64),
        ("minus_inv_edge", np.float64),
        ("overlap_offset", np.float64),
        ("skip_distance2", np.float64),
        ("index_from_patient", np.float64, (3, 3)),
        ("index_origin", np.float64, (3,)),
        ("patient_from_index", np.float64, (3, 3)),
        ("min_area", np.float64),
        ("n_structures", np.int64),
        ("n_stencil", np.int64),
        ("n_voxels", np.int64),
        ("n_occupancy", np.int64),
        ("pad", np.int64),
        ("shape", np.int64, (3,)),
        ("strides", np.int64, (2,)),
        ("block", np.int64),
        ("occupancy_shape", np.int64, (3,)),
        ("area_every", np.int64),
        ("t", np.float64),
        ("depth_prev", np.float64),
        ("area", np.float64),
        ("area_age", np.int64),
        ("eroding_steps", np.int64),
        ("cache_centre", np.float64, (3,)),
        ("cache_count", np.int64),
        ("cache_single", np.int64),
        ("cache_any_critical", np.int64),
        ("cache_any_bone", np.int64),
    ],
    align=True,
)

#: One structure of the world (table order): its material (``stiffness`` K [N/m],
#: ``damping`` D [N*s/m], ``hardness`` H, ``drillable`` 1 for bone, 0 for a critical
#: structure), the cumulative ``removed_m3`` [m^3], ``injury_voxels`` (unique
#: critical voxels overlapped) and ``removed_voxels`` (fully removed), and two
#: per-step scratch sums: ``overlap`` (overlapped material, voxel units) and
#: ``rest`` (fractions of the voxels removed this step).
STRUCTURE_DTYPE = np.dtype(
    [
        ("stiffness", np.float64),
        ("damping", np.float64),
        ("hardness", np.float64),
        ("drillable", np.int64),
        ("removed_m3", np.float64),
        ("injury_voxels", np.int64),
        ("removed_voxels", np.int64),
        ("overlap", np.float64),
        ("rest", np.float64),
    ],
    align=True,
)

#: One voxel offset around the burr: ``x``, ``y``, ``z`` [m] (patient axes) and
#: ``flat``, the offset in the flat padded volume.
STENCIL_DTYPE = np.dtype([("x", np.float64), ("y", np.float64), ("z", np.float64), ("flat", np.int64)], align=True)

#: One cached material voxel: its position ``x``, ``y``, ``z`` relative to the
#: cache centre [m], ``f``, its remaining material (a copy of ``fraction[voxel]``
#: that every write of the voxel's fraction writes too, so both always agree),
#: its flat ``voxel`` index, its ``structure`` and ``critical`` (1 for a critical
#: structure's voxel). Every step scans the cache: with ``f`` in the record the
#: scan reads one contiguous array instead of the cached voxels' entries
#: scattered over the 13 MB ``fraction`` section, and the integers are as narrow
#: as their values (a padded volume has fewer than 2**31 voxels, the labels are
#: int8), 40 bytes a record.
CACHE_DTYPE = np.dtype(
    [
        ("x", np.float64),
        ("y", np.float64),
        ("z", np.float64),
        ("f", np.float64),
        ("voxel", np.int32),
        ("structure", np.int16),
        ("critical", np.int8),
    ],
    align=True,
)

#: One cached voxel the burr overlaps this step: its cache ``slot``, its
#: ``overlap`` o (voxel units), its ``distance`` d from the burr centre [m] and
#: ``distance2`` d^2 [m^2].
ACTIVE_DTYPE = np.dtype(
    [("slot", np.int64), ("overlap", np.float64), ("distance", np.float64), ("distance2", np.float64)], align=True
)

#: :func:`world_step`'s array output, ``out`` (6 + n float64): the force of the
#: tissue on the tool (3) [N], the unit contact normal (3) and each structure's
#: share of F_n (n) [N]; these are the names of its parts.
CONTACT_OUT = {"force": slice(0, 3), "normal": slice(3, 6), "structure_forces": slice(6, None)}

#: :func:`world_step`'s status: the step was taken.
STEP_OK = 0
#: :func:`world_step`'s status: a non-finite burr centre (the state is untouched).
BAD_TIP = 1
#: :func:`world_step`'s status: a non-finite burr velocity (the state is untouched).
BAD_VELOCITY = 2
#: :func:`world_step`'s status: a step length that is not a finite positive number (the state is untouched).
BAD_DT = 3

_WORLD_SIZE = WORLD_DTYPE.itemsize
_STRUCTURE_SIZE = STRUCTURE_DTYPE.itemsize
_STENCIL_SIZE = STENCIL_DTYPE.itemsize
_CACHE_SIZE = CACHE_DTYPE.itemsize
_ACTIVE_SIZE = ACTIVE_DTYPE.itemsize


@njit
def _up8(nbytes: int) -> int:
    """``nbytes`` rounded up to a multiple of 8 (every section starts on an 8-byte boundary)."""
    return (nbytes + 7) // 8 * 8


@njit
def state_size(n: int, S: int, V: int, O: int) -> int:  # noqa: E741
    """Bytes of a world's state with ``n`` structures, ``S`` stencil offsets, ``V`` padded voxels, ``O`` blocks."""
    return (
        _up8(_WORLD_SIZE)
        + _up8(n * _STRUCTURE_SIZE)
        + _up8(S * _STENCIL_SIZE)
        + _up8(S * _CACHE_SIZE)
        + _up8(S * _ACTIVE_SIZE)
        + 8 * V
        + _up8(V)
        + _up8(V)
        + _up8(O)
    )


@njit
def world_sections(state: NDArray[np.uint8]) -> tuple[Any, ...]:
    """The nine named sections of a world's state bytes (views; see the module docstring for their order).

    Returns:
        ``(world, structures, stencil, cache, active, fraction, labels, injured,
        occupancy)``: ``world`` is a one-record array (its record is ``world[0]``).
    """
    world = state[:_WORLD_SIZE].view(WORLD_DTYPE)
    w = world[0]
    n, S, V, O = w["n_structures"], w["n_stencil"], w["n_voxels"], w["n_occupancy"]  # noqa: E741
    a = _up8(_WORLD_SIZE)
    b = a + n * _STRUCTURE_SIZE
    structures = state[a:b].view(STRUCTURE_DTYPE)
    a = _up8(b)
    b = a + S * _STENCIL_SIZE
    stencil = state[a:b].view(STENCIL_DTYPE)
    a = _up8(b)
    b = a + S * _CACHE_SIZE
    cache = state[a:b].view(CACHE_DTYPE)
    a = _up8(b)
    b = a + S * _ACTIVE_SIZE
    active = state[a:b].view(ACTIVE_DTYPE)
    a = _up8(b)
    b = a + 8 * V
    fraction = state[a:b].view(np.float64)
    a = _up8(b)
    labels = state[a : a + V].view(np.int8)
    a = _up8(a + V)
    injured = state[a : a + V].view(np.int8)
    a = _up8(a + V)
    occupancy = state[a : a + O].view(np.int8)
    return world, structures, stencil, cache, active, fraction, labels, injured, occupancy


@njit
def structure_totals(state: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]:
    """The cumulative totals per structure (new arrays): injured voxels, removed volume [m^3], removed voxels."""
    structures = world_sections(state)[1]
    n = structures.size
    injury = np.empty(n, dtype=np.int64)
    removed = np.empty(n, dtype=np.float64)
    voxels = np.empty(n, dtype=np.int64)
    for i in range(n):
        s = structures[i]
        injury[i] = s["injury_voxels"]
        removed[i] = s["removed_m3"]
        voxels[i] = s["removed_voxels"]
    return injury, removed, voxels
