"""The compiled step of the drilling world: its named state and its kernel (the physics: :mod:`forcectl.sim.world`).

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

The one entry point of a step is :func:`world_step`; it is built from named
stages (:func:`locate_cache`, :func:`overlap`, :func:`contact_force`,
:func:`contact_normal`, :func:`erode`, :func:`write_contact`). The contact model
and the removal law are described in :mod:`forcectl.sim.world`.
"""

from __future__ import annotations

import math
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
    "cap_depth",
    "cap_volume",
    "state_size",
    "world_sections",
    "world_step",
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
#: cache centre [m], its flat ``voxel`` index, its ``structure`` and ``critical``
#: (1 for a critical structure's voxel).
CACHE_DTYPE = np.dtype(
    [
        ("x", np.float64),
        ("y", np.float64),
        ("z", np.float64),
        ("voxel", np.int64),
        ("structure", np.int64),
        ("critical", np.int64),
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
def cap_volume(depth: float, radius: float) -> float:
    r"""Volume [m^3] of a spherical cap of height ``depth`` on a sphere of ``radius``: :math:`\pi d^2 (3r - d)/3`."""
    d = min(max(depth, 0.0), 2.0 * radius)
    return math.pi * d * d * (3.0 * radius - d) / 3.0


@njit
def cap_depth(volume: float, radius: float) -> float:
    """Height [m] of the spherical cap of ``volume`` [m^3] (inverse of :func:`cap_volume`).

    With x = d / r and s = 3 V / (pi r^3) in [0, 4], x solves x^3 - 3 x^2 + s = 0;
    the root in [0, 2] is x = 1 + 2 cos((2 pi - arccos(1 - s / 2)) / 3).
    """
    if volume <= 0.0:
        return 0.0
    s = 3.0 * volume / (math.pi * radius**3)
    if s >= 4.0:
        return 2.0 * radius
    return radius * (1.0 + 2.0 * math.cos((2.0 * math.pi - math.acos(1.0 - 0.5 * s)) / 3.0))


# -- stage 1: the cache of material voxels near the burr --------------------------------------------------


@njit
def _in_free_space(w: Any, occupancy: NDArray[np.int8], i: float, j: float, k: float) -> bool:
    """True when the rounded voxel index (i, j, k) lies outside the dilated occupancy of the initial material."""
    pad = w["pad"]
    shape = w["shape"]
    if not (pad <= i < shape[0] - pad and pad <= j < shape[1] - pad and pad <= k < shape[2] - pad):
        return True
    b = w["block"]
    oshape = w["occupancy_shape"]
    ob = (int(i) // b * oshape[1] + int(j) // b) * oshape[2] + int(k) // b
    return occupancy[ob] == 0


@njit
def _refresh_cache(
    w: Any,
    structures: Any,
    stencil: Any,
    cache: Any,
    fraction: NDArray[np.float64],
    labels: NDArray[np.int8],
    occupancy: NDArray[np.int8],
    c0: float,
    c1: float,
    c2: float,
) -> int:
    """Gather the material voxels near ``c`` into the cache (centre ``c``); return their count, -1 in free space.

    A voxel can overlap the burr (o > 0) only while its distance is below r + h/2 - (1 - f) h and f only
    decreases: the cache keeps the voxels within the cache margin of that reach.
    """
    L = w["index_from_patient"]
    org = w["index_origin"]
    f0 = (L[0, 0] * c0 + L[0, 1] * c1 + L[0, 2] * c2) + org[0]
    f1 = (L[1, 0] * c0 + L[1, 1] * c1 + L[1, 2] * c2) + org[1]
    f2 = (L[2, 0] * c0 + L[2, 1] * c1 + L[2, 2] * c2) + org[2]
    r0, r1, r2 = np.rint(f0), np.rint(f1), np.rint(f2)
    pad = w["pad"]
    if _in_free_space(w, occupancy, r0 + pad, r1 + pad, r2 + pad):
        w["cache_count"] = -1
        return -1
    strides = w["strides"]
    base = (int(r0) + pad) * strides[0] + (int(r1) + pad) * strides[1] + int(r2) + pad
    # position of each voxel relative to c: stencil offset + (rounded - continuous) index
    e0, e1, e2 = r0 - f0, r1 - f1, r2 - f2
    P = w["patient_from_index"]
    sx = P[0, 0] * e0 + P[0, 1] * e1 + P[0, 2] * e2
    sy = P[1, 0] * e0 + P[1, 1] * e1 + P[1, 2] * e2
    sz = P[2, 0] * e0 + P[2, 1] * e1 + P[2, 2] * e2
    h = w["voxel_edge"]
    rm = w["reach"] + w["cache_margin"]
    m = 0
    single = -2
    any_crit = 0
    any_bone = 0
    for q in range(w["n_stencil"]):
        st = stencil[q]
        v = base + st["flat"]
        s = labels[v]
        if s < 0:
            continue
        f = fraction[v]
        if f <= 0.0:
            continue
        px = st["x"] + sx
        py = st["y"] + sy
        pz = st["z"] + sz
        rv = rm - (1.0 - f) * h
        if px * px + py * py + pz * pz > rv * rv:
            continue
        cv = cache[m]
        cv["voxel"] = v
        cv["structure"] = s
        cv["x"] = px
        cv["y"] = py
        cv["z"] = pz
        if structures[s]["drillable"] != 0:
            cv["critical"] = 0
            any_bone = 1
        else:
            cv["critical"] = 1
            any_crit = 1
        if single == -2:
            single = s
        elif single != s:
            single = -1
        m += 1
    centre = w["cache_centre"]
    centre[0] = c0
    centre[1] = c1
    centre[2] = c2
    w["cache_count"] = m
    w["cache_single"] = single if single >= 0 else -1
    w["cache_any_critical"] = any_crit
    w["cache_any_bone"] = any_bone
    return m


@njit
def locate_cache(
    w: Any,
    structures: Any,
    stencil: Any,
    cache: Any,
    fraction: NDArray[np.float64],
    labels: NDArray[np.int8],
    occupancy: NDArray[np.int8],
    c: NDArray[np.float64],
) -> tuple[int, float, float, float]:
    """Stage 1: the cached voxels for the burr at ``c`` (rebuilt once the burr left the margin).

    Returns:
        ``(m, dx, dy, dz)``: the number of cached voxels (-1 in free space) and
        the burr centre relative to the cache centre [m].
    """
    m = w["cache_count"]
    centre = w["cache_centre"]
    dx = c[0] - centre[0]
    dy = c[1] - centre[1]
    dz = c[2] - centre[2]
    margin = w["cache_margin"]
    if m < 0 or dx * dx + dy * dy + dz * dz > margin * margin:
        m = _refresh_cache(w, structures, stencil, cache, fraction, labels, occupancy, c[0], c[1], c[2])
        dx = dy = dz = 0.0
    return m, dx, dy, dz


# -- stage 2: the overlapped material ---------------------------------------------------------------------


@njit
def overlap(
    w: Any,
    structures: Any,
    cache: Any,
    active: Any,
    fraction: NDArray[np.float64],
    injured: NDArray[np.int8],
    m: int,
    dx: float,
    dy: float,
    dz: float,
) -> tuple[int, float, float, float, float, int]:
    """Stage 2: the overlap of each cached voxel with the burr at (dx, dy, dz) from the cache centre.

    o = max(0, min(w, 1) + f - 1), w = (r + h/2 - d) / h: the partial-volume
    weight of the voxel, its remaining material taken to sit on the side away
    from the burr (eroded from the burr side); d^2 + 1e-18 m^2 as in the product
    form |P|^2 - 2 P.dc + |dc|^2 it replaces (rounding kept >= 0). Writes the
    overlapping voxels to ``active``, each structure's overlapped material to
    its ``overlap`` and counts every critical voxel inside the burr once as
    injury.

    Returns:
        ``(na, msum, mx, my, mz, new_injury)``: the overlapping voxels, their
        total overlap (voxel units), its first moment (about the cache centre)
        [m] and the critical voxels newly injured.
    """
    n = w["n_structures"]
    r = w["burr_radius"]
    minus_inv_h = w["minus_inv_edge"]
    rmh = w["overlap_offset"]
    skip2 = w["skip_distance2"]
    any_crit = w["cache_any_critical"] != 0
    for i in range(n):
        structures[i]["overlap"] = 0.0
    msum = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    na = 0
    new_inj = 0
    for j in range(m):
        cv = cache[j]
        px = cv["x"]
        py = cv["y"]
        pz = cv["z"]
        ex = px - dx
        ey = py - dy
        ez = pz - dz
        d2 = ex * ex + ey * ey + ez * ez + 1e-18
        if d2 > skip2:  # o = 0 for certain
            continue
        d = math.sqrt(d2)
        o = d * minus_inv_h + rmh
        if o > 0.0:
            o = 0.0
        v = cv["voxel"]
        o += fraction[v]
        if o <= 0.0:
            continue
        msum += o
        mx += o * px
        my += o * py
        mz += o * pz
        s = cv["structure"]
        structures[s]["overlap"] += o
        a = active[na]
        a["slot"] = j
        a["overlap"] = o
        a["distance"] = d
        a["distance2"] = d2
        na += 1
        if any_crit and cv["critical"] != 0 and d < r:  # every critical voxel inside the burr counts once
            if injured[v] == 0:
                injured[v] = 1
                new_inj += 1
                structures[s]["injury_voxels"] += 1
    return na, msum, mx, my, mz, new_inj


# -- stage 3: the contact force and normal ----------------------------------------------------------------


@njit
def contact_force(w: Any, structures: Any, msum: float, inv: float, dt: float) -> tuple[float, float, float]:
    """Stage 3: F_n = max(0, K delta + D d(delta)/dt) with the overlap-weighted K and D; updates the depth history.

    Returns:
        ``(Fn, delta, rate)``: the normal force [N], the equivalent cap depth [m] and its rate [m/s].
    """
    single = w["cache_single"]
    if single >= 0:
        K = structures[single]["stiffness"]
        D = structures[single]["damping"]
    else:
        K = 0.0
        D = 0.0
        for i in range(w["n_structures"]):
            s = structures[i]
            share = s["overlap"] * inv
            K += share * s["stiffness"]
            D += share * s["damping"]
    delta = cap_depth(msum * w["voxel_volume"], w["burr_radius"])
    rate = (delta - w["depth_prev"]) / dt
    w["depth_prev"] = delta
    Fn = K * delta + D * rate
    if Fn < 0.0:
        Fn = 0.0
    return Fn, delta, rate


@njit
def contact_normal(
    dx: float, dy: float, dz: float, mx: float, my: float, mz: float, inv: float
) -> tuple[float, float, float]:
    """Stage 3: the unit normal from the overlapped material's centroid towards the burr centre (+z if undefined)."""
    nx = dx - mx * inv
    ny = dy - my * inv
    nz = dz - mz * inv
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn > 1e-12:
        return nx / nn, ny / nn, nz / nn
    return 0.0, 0.0, 1.0  # degenerate (burr centred on its overlap): push along +z


# -- stage 4: erosion ---------------------------------------------------------------------------------------


@njit
def _projected_area(
    w: Any, cache: Any, active: Any, na: int, dx: float, dy: float, dz: float, nx: float, ny: float, nz: float
) -> float:
    """Area [m^2] of the overlapped material projected on the plane normal to the contact normal.

    A = 2 pi <rho^2>, the mean squared lateral distance rho of the overlapped
    voxels from the contact axis, each weighted by cos(theta) = -(p . n) / |p|
    (p from the burr centre to the voxel): exact for a flat disc (a cap on a
    flat surface) and for a hemispherical shell (the bottom of a drilled hole).
    """
    dn = dx * nx + dy * ny + dz * nz
    wsum = 0.0
    wd2 = 0.0
    wpn2 = 0.0
    for a in range(na):
        act = active[a]
        cv = cache[act["slot"]]
        pn = (cv["x"] * nx + cv["y"] * ny + cv["z"] * nz) - dn
        d = act["distance"]
        cosw = -pn / max(d, 1e-12)
        if cosw > 0.0:
            wsum += cosw
            wd2 += cosw * act["distance2"]
            wpn2 += cosw * (pn * pn)
    amin = w["min_area"]
    if wsum <= 0.0:
        return amin
    return max(2.0 * math.pi * (wd2 - wpn2) / wsum, amin)


@njit
def _remove_low(w: Any, structures: Any, cache: Any, fraction: NDArray[np.float64], m: int) -> float:
    """Remove the cached voxels whose fraction fell below the threshold; return their volume [m^3]."""
    n = w["n_structures"]
    thr = w["removal_threshold"]
    for i in range(n):
        structures[i]["rest"] = 0.0
    hit = False
    for j in range(m):
        cv = cache[j]
        v = cv["voxel"]
        f = fraction[v]
        if f < thr and f > 0.0:
            s = structures[cv["structure"]]
            s["rest"] += f
            s["removed_voxels"] += 1
            fraction[v] = 0.0
            hit = True
    if not hit:
        return 0.0
    total = 0.0
    vvox = w["voxel_volume"]
    for i in range(n):
        s = structures[i]
        vol = s["rest"] * vvox
        s["removed_m3"] += vol
        total += vol
    return total


@njit
def erode(
    w: Any,
    structures: Any,
    cache: Any,
    active: Any,
    fraction: NDArray[np.float64],
    m: int,
    na: int,
    msum: float,
    inv: float,
    Fn: float,
    dt: float,
    normal: tuple[float, float, float, float, float, float],
) -> float:
    """Stage 4: remove bone (Preston: the surface recedes at u = k F_n (bone share) / H); return the volume [m^3].

    ``normal`` is ``(dx, dy, dz, nx, ny, nz)``: the burr centre from the cache
    centre [m] and the contact normal. The volume u A dt is taken from the
    overlapped bone voxels in proportion to their overlap; a voxel below the
    removal threshold is gone (critical voxels stay at 1), checked on every 4th
    eroding step (a removal is late by at most 3 ms, for < 2 % of a voxel).
    """
    n = w["n_structures"]
    single = w["cache_single"]
    vvox = w["voxel_volume"]
    if single >= 0:
        ob_sum = msum  # a single structure present: it is bone, as cache_any_bone holds
        H = structures[single]["hardness"]
    else:
        ob_sum = 0.0
        hs = 0.0
        for i in range(n):
            s = structures[i]
            vb = s["overlap"] * s["drillable"]
            ob_sum += vb
            hs += vb * s["hardness"]
        H = hs / ob_sum if ob_sum > 0.0 else 1.0
    if ob_sum <= 0.0:
        return 0.0
    if w["area_age"] <= 0:
        dx, dy, dz, nx, ny, nz = normal
        w["area"] = _projected_area(w, cache, active, na, dx, dy, dz, nx, ny, nz)
        w["area_age"] = w["area_every"]
    w["area_age"] -= 1
    u = w["removal_coefficient"] * Fn * (ob_sum * inv) / H  # surface recession speed [m/s]
    dV = u * w["area"] * dt  # removed volume this step [m^3]
    ratio = min(dV / (ob_sum * vvox), 1.0)
    for a in range(na):
        act = active[a]
        cv = cache[act["slot"]]
        if single >= 0 or cv["critical"] == 0:
            fraction[cv["voxel"]] -= act["overlap"] * ratio
    if single >= 0:
        structures[single]["removed_m3"] += ratio * ob_sum * vvox
    else:
        for i in range(n):
            s = structures[i]
            s["removed_m3"] += s["overlap"] * s["drillable"] * (ratio * vvox)
    removed = ratio * ob_sum * vvox
    w["eroding_steps"] += 1
    if w["eroding_steps"] & 3 == 0:
        removed += _remove_low(w, structures, cache, fraction, m)
    return removed


# -- stage 5: the output ------------------------------------------------------------------------------------


@njit
def write_contact(
    w: Any, structures: Any, out: NDArray[np.float64], Fn: float, inv: float, nx: float, ny: float, nz: float
) -> int:
    """Stage 5: force, normal and the structures' shares of F_n into ``out`` (:data:`CONTACT_OUT`).

    Returns:
        The structure with the largest overlap.
    """
    n = w["n_structures"]
    single = w["cache_single"]
    out[0] = Fn * nx
    out[1] = Fn * ny
    out[2] = Fn * nz
    out[3] = nx
    out[4] = ny
    out[5] = nz
    if single >= 0:
        for i in range(n):
            out[6 + i] = 0.0
        out[6 + single] = Fn
        return int(single)
    best = 0
    for i in range(n):
        ov = structures[i]["overlap"]
        out[6 + i] = ov * (Fn * inv)
        if ov > structures[best]["overlap"]:
            best = i
    return best


@njit
def _free_space(w: Any, out: NDArray[np.float64]) -> tuple[int, float, float, float, float, int, int]:
    """The result of a step without contact (zero output); resets the depth history."""
    w["depth_prev"] = 0.0
    w["area_age"] = 0
    for i in range(out.size):
        out[i] = 0.0
    return STEP_OK, 0.0, 0.0, 0.0, 0.0, 0, -1


@njit
def _finite3(v: NDArray[np.float64]) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@njit
def world_step(
    state: NDArray[np.uint8],
    c: NDArray[np.float64],
    v: NDArray[np.float64],
    t: float,
    dt: float,
    drill_on: bool,
    out: NDArray[np.float64],
) -> tuple[int, float, float, float, float, int, int]:
    """One physics step of the world (its state bytes ``state``) with the burr centre at ``c`` [m].

    The one entry point of the world's physics; :meth:`DrillingWorld.step` calls it.

    Args:
        state: The world's state bytes (see the module docstring).
        c: Burr centre (3,) [m], patient frame.
        v: Burr velocity (3,) [m/s], patient frame (checked only: the depth
            rate comes from the depth history, which also contains erosion).
        t: Time at the end of the step [s].
        dt: Step length [s].
        drill_on: True while the burr spins (bone is removed only then).
        out: (6 + n,) output: force (3) [N], normal (3), structure shares (n) [N]
            (:data:`CONTACT_OUT`).

    Returns:
        ``(status, F_n [N], depth [m], depth rate [m/s], removed volume [m^3],
        new injury voxels, material)``: ``status`` is :data:`STEP_OK`, else
        :data:`BAD_TIP`, :data:`BAD_VELOCITY` or :data:`BAD_DT` with the state
        untouched; ``material`` the structure with the largest overlap, -1 in free space.
    """
    if not _finite3(c):
        return BAD_TIP, 0.0, 0.0, 0.0, 0.0, 0, -1
    if not _finite3(v):
        return BAD_VELOCITY, 0.0, 0.0, 0.0, 0.0, 0, -1
    if not (dt > 0.0 and math.isfinite(dt)):
        return BAD_DT, 0.0, 0.0, 0.0, 0.0, 0, -1
    world, structures, stencil, cache, active, fraction, labels, injured, occupancy = world_sections(state)
    w = world[0]
    w["t"] = t
    m, dx, dy, dz = locate_cache(w, structures, stencil, cache, fraction, labels, occupancy, c)
    if m <= 0:
        return _free_space(w, out)
    na, msum, mx, my, mz, new_inj = overlap(w, structures, cache, active, fraction, injured, m, dx, dy, dz)
    if msum <= 0.0:
        return _free_space(w, out)
    inv = 1.0 / msum
    Fn, delta, rate = contact_force(w, structures, msum, inv, dt)
    nx, ny, nz = contact_normal(dx, dy, dz, mx, my, mz, inv)
    removed = 0.0
    if drill_on and w["cache_any_bone"] != 0 and Fn > 0.0:
        removed = erode(w, structures, cache, active, fraction, m, na, msum, inv, Fn, dt, (dx, dy, dz, nx, ny, nz))
    material = write_contact(w, structures, out, Fn, inv, nx, ny, nz)
    return STEP_OK, Fn, delta, rate, removed, new_inj, material
