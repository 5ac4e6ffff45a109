"""The compiled step of the drilling world (the physics: :mod:`forcectl.sim.world`).

The world's state is one byte array of named sections
(:mod:`forcectl.sim.world_state`); every kernel starts by viewing them with
:func:`~forcectl.sim.world_state.world_sections`. The one entry point of a
step is :func:`world_step`; it is built from named stages
(:func:`locate_cache`, :func:`overlap`, :func:`contact_force`,
:func:`contact_normal`, :func:`erode`, :func:`write_contact`). The contact model
and the removal law are described in :mod:`forcectl.sim.world`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from .world_state import BAD_DT, BAD_TIP, BAD_VELOCITY, STEP_OK, world_sections

__all__ = [
    "cap_depth",
    "cap_volume",
    "contact_force",
    "contact_normal",
    "erode",
    "locate_cache",
    "overlap",
    "world_step",
    "write_contact",
]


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
        cv["f"] = f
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
        o += cv["f"]  # fraction[voxel], kept in the record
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
            v = cv["voxel"]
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
        f = cv["f"]  # fraction[voxel], kept in the record
        if f < thr and f > 0.0:
            s = structures[cv["structure"]]
            s["rest"] += f
            s["removed_voxels"] += 1
            cv["f"] = 0.0
            fraction[cv["voxel"]] = 0.0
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
        if single >= 0 or cv["critical"] == 0:  # the record's copy and the section, the same value
            f = cv["f"] - act["overlap"] * ratio
            cv["f"] = f
            fraction[cv["voxel"]] = f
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
    na, msum, mx, my, mz, new_inj = overlap(w, structures, cache, active, injured, m, dx, dy, dz)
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
