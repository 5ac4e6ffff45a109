"""The compiled step of the drilling world: its state layout and kernels (the physics: :mod:`forcectl.sim.world`).

:class:`~forcectl.sim.world.DrillingWorld` builds one float64 buffer ``W`` per
world and every step is one call of :func:`world_step` on it. ``W`` holds three
parts, split by :func:`split_state`: ``I`` (int64 words: sizes, offsets, counters),
``F`` (float64 words: constants, the step's outputs, per-structure and per-voxel
arrays) and ``B`` (int8: structure index and flags per voxel, the occupancy
grid); the ``F_*`` and ``I_*`` constants below name each word or the offset of
each array. The contact model and the removal law are described in
:mod:`forcectl.sim.world`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["cap_depth", "cap_volume", "split_state", "world_step"]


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


# -- state layout ---------------------------------------------------------------------------------------
# The whole mutable state of a world lives in three flat arrays (so one kernel call per step passes four
# arrays): F (float64), I (int64), B (int8). Fixed header slots are the constants below; the sections that
# depend on the sizes (n structures, S stencil offsets = cache capacity, V padded voxels) start at offsets
# that __init__ stores in I's header.
F_T = 0  # time of the last step [s]
F_DELTA_PREV = 1  # equivalent depth of the previous step [m]
F_AREA = 2  # projected contact area [m^2] (refreshed every I_AREA_EVERY eroding steps)
F_CENTRE = 3  # 3: the cache centre (patient frame) [m]
F_R = 6  # burr radius [m]
F_H = 7  # voxel edge [m]
F_VVOX = 8  # voxel volume [m^3]
F_REACH = 9  # r + h/2 [m]
F_MARGIN = 10  # cache margin [m]
F_KREM = 11  # removal coefficient k [m/(N*s)]
F_THR = 12  # removal threshold
F_MINUS_INV_H = 13  # -1/h
F_RMH = 14  # (reach - h)/h
F_SKIP2 = 15  # squared distance beyond which a voxel certainly has no overlap [m^2]
F_INV_LIN = 16  # 9: patient -> index map, row-major
F_INV_ORG = 25  # 3
F_LIN = 28  # 9: index -> patient map, row-major
F_AREA_MIN = 37  # pi h^2: the smallest projected area [m^2]
F_OUT = 38  # the step's output: t, F_n, depth, rate, force (3), normal (3), removed volume
F_HEADER = F_OUT + 11
# offsets of F's sections (in I's header)
I_F_MAT = 0  # 4 n: stiffness, damping, hardness, drillable (1.0 / 0.0) per structure
I_F_REMOVED = 1  # n: removed volume per structure [m^3]
I_F_SFORCE = 2  # n: output share of F_n per structure [N]
I_F_VS = 3  # n: scratch, overlapped material per structure
I_F_REST = 4  # n: scratch, volume of removed voxels per structure
I_F_SPHYS = 5  # 3 S: stencil offsets in metres, row-major
I_F_CP = 6  # 3 S: cached voxel positions relative to the cache centre, x block, y block, z block
I_F_ACT = 7  # 3 S: overlap o, distance d and d^2 of the active (overlapping) cached voxels
I_F_FRAC = 8  # V: remaining fraction per padded voxel
# int scalars
I_AREA_AGE = 9
I_AREA_EVERY = 10
I_STEP_COUNT = 11  # eroding steps (the removal check runs on every 4th)
I_CACHE_N = 12  # cached voxels, -1 without a cache
I_SINGLE = 13  # the one structure in the cache, -1 when several
I_ANY_CRIT = 14
I_ANY_BONE = 15
I_OUT_NEW_INJ = 16  # output: critical voxels newly overlapped this step
I_OUT_MATERIAL = 17  # output: structure with the largest overlap, -1 in free space
I_N = 18
I_S = 19
I_V = 20
I_PAD = 21
I_SHAPE = 22  # 3: padded volume shape
I_STRIDE = 25  # 2: flat strides of axes 0 and 1 (axis 2 has stride 1)
I_BLOCK = 27  # edge of an occupancy block [voxels]
I_OCC_SHAPE = 28  # 3
I_I_INJURY = 31  # offset: n injured voxels per structure
I_I_RVOX = 32  # offset: n fully removed voxels per structure
I_I_SFLAT = 33  # offset: S stencil offsets in the flat padded volume
I_I_CIDX = 34  # offset: S flat volume index of each cached voxel
I_I_CS = 35  # offset: S structure of each cached voxel
I_I_ACT = 36  # offset: S cache slot of each active voxel
I_B_INJURED = 37  # offset in B: V, 1 once a critical voxel was overlapped
I_B_CCRIT = 38  # offset in B: S, 1 for a cached critical voxel
I_B_OCC = 39  # offset in B: dilated coarse occupancy of the initial material (C order)
I_SIZE = 40  # length of I (words)
I_F_SIZE = 41  # length of F (words)
I_HEADER = 42
# B starts with the structure index per padded voxel (V, -1 none).
# The three live in one float64 buffer W = [I | F | B] (I and B as int64 and int8 views of their words):
# numba's dispatch costs about 0.1 us per array argument, so the step kernel takes W alone.


@njit
def split_state(W: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.int8]]:
    """The float, int and byte views (F, I, B) of the state buffer ``W``."""
    ni = W[:I_HEADER].view(np.int64)[I_SIZE]
    nf = W[:I_HEADER].view(np.int64)[I_F_SIZE]
    return W[ni : ni + nf], W[:ni].view(np.int64), W[ni + nf :].view(np.int8)


@njit
def _in_free_space(I: NDArray[np.int64], B: NDArray[np.int8], i: float, j: float, k: float) -> bool:
    """True when the rounded voxel index (i, j, k) lies outside the dilated occupancy of the initial material."""
    pad = I[I_PAD]
    if not (pad <= i < I[I_SHAPE] - pad and pad <= j < I[I_SHAPE + 1] - pad and pad <= k < I[I_SHAPE + 2] - pad):
        return True
    b = I[I_BLOCK]
    ob = (int(i) // b * I[I_OCC_SHAPE + 1] + int(j) // b) * I[I_OCC_SHAPE + 2] + int(k) // b
    return B[I[I_B_OCC] + ob] == 0


@njit
def _refresh_cache(F: NDArray[np.float64], I: NDArray[np.int64], B: NDArray[np.int8], c: NDArray[np.float64]) -> int:
    """Gather the material voxels near ``c`` into the cache (centre ``c``); return their count, -1 in free space.

    A voxel can overlap the burr (o > 0) only while its distance is below r + h/2 - (1 - f) h and f only
    decreases: the cache keeps the voxels within the cache margin of that reach.
    """
    c0, c1, c2 = c[0], c[1], c[2]
    L = F_INV_LIN
    f0 = (F[L] * c0 + F[L + 1] * c1 + F[L + 2] * c2) + F[F_INV_ORG]
    f1 = (F[L + 3] * c0 + F[L + 4] * c1 + F[L + 5] * c2) + F[F_INV_ORG + 1]
    f2 = (F[L + 6] * c0 + F[L + 7] * c1 + F[L + 8] * c2) + F[F_INV_ORG + 2]
    r0, r1, r2 = np.rint(f0), np.rint(f1), np.rint(f2)
    pad = I[I_PAD]
    if _in_free_space(I, B, r0 + pad, r1 + pad, r2 + pad):
        I[I_CACHE_N] = -1
        return -1
    base = (int(r0) + pad) * I[I_STRIDE] + (int(r1) + pad) * I[I_STRIDE + 1] + int(r2) + pad
    # position of each voxel relative to c: stencil offset + (rounded - continuous) index
    e0, e1, e2 = r0 - f0, r1 - f1, r2 - f2
    sx = F[F_LIN] * e0 + F[F_LIN + 1] * e1 + F[F_LIN + 2] * e2
    sy = F[F_LIN + 3] * e0 + F[F_LIN + 4] * e1 + F[F_LIN + 5] * e2
    sz = F[F_LIN + 6] * e0 + F[F_LIN + 7] * e1 + F[F_LIN + 8] * e2
    S = I[I_S]
    n = I[I_N]
    sflat = I[I[I_I_SFLAT] : I[I_I_SFLAT] + S]
    cidx = I[I[I_I_CIDX] : I[I_I_CIDX] + S]
    cs = I[I[I_I_CS] : I[I_I_CS] + S]
    sphys = F[I[I_F_SPHYS] : I[I_F_SPHYS] + 3 * S]
    cp = F[I[I_F_CP] : I[I_F_CP] + 3 * S]
    frac = F[I[I_F_FRAC] : I[I_F_FRAC] + I[I_V]]
    ccrit = B[I[I_B_CCRIT] : I[I_B_CCRIT] + S]
    mat = F[I[I_F_MAT] : I[I_F_MAT] + 4 * n]
    h = F[F_H]
    rm = F[F_REACH] + F[F_MARGIN]
    m = 0
    single = -2
    any_crit = 0
    any_bone = 0
    for q in range(S):
        v = base + sflat[q]
        s = B[v]
        if s < 0:
            continue
        f = frac[v]
        if f <= 0.0:
            continue
        px = sphys[3 * q] + sx
        py = sphys[3 * q + 1] + sy
        pz = sphys[3 * q + 2] + sz
        rv = rm - (1.0 - f) * h
        if px * px + py * py + pz * pz > rv * rv:
            continue
        cidx[m] = v
        cs[m] = s
        cp[m] = px
        cp[S + m] = py
        cp[2 * S + m] = pz
        if mat[4 * s + 3] > 0.0:
            ccrit[m] = 0
            any_bone = 1
        else:
            ccrit[m] = 1
            any_crit = 1
        if single == -2:
            single = s
        elif single != s:
            single = -1
        m += 1
    F[F_CENTRE] = c0
    F[F_CENTRE + 1] = c1
    F[F_CENTRE + 2] = c2
    I[I_CACHE_N] = m
    I[I_SINGLE] = single if single >= 0 else -1
    I[I_ANY_CRIT] = any_crit
    I[I_ANY_BONE] = any_bone
    return m


@njit
def _free_output(F: NDArray[np.float64], I: NDArray[np.int64], t: float) -> float:
    """Write the free-space output of a step (no contact) and reset the depth history."""
    F[F_DELTA_PREV] = 0.0
    I[I_AREA_AGE] = 0
    F[F_OUT] = t
    for a in range(1, 11):
        F[F_OUT + a] = 0.0
    sf = I[I_F_SFORCE]
    for i in range(I[I_N]):
        F[sf + i] = 0.0
    I[I_OUT_NEW_INJ] = 0
    I[I_OUT_MATERIAL] = -1
    return 0.0


@njit
def _projected_area(
    F: NDArray[np.float64],
    I: NDArray[np.int64],
    na: int,
    dx: float,
    dy: float,
    dz: float,
    nx: float,
    ny: float,
    nz: float,
) -> float:
    """Area [m^2] of the overlapped material projected on the plane normal to the contact normal.

    A = 2 pi <rho^2>, the mean squared lateral distance rho of the overlapped
    voxels from the contact axis, each weighted by cos(theta) = -(p . n) / |p|
    (p from the burr centre to the voxel): exact for a flat disc (a cap on a
    flat surface) and for a hemispherical shell (the bottom of a drilled hole).
    """
    S = I[I_S]
    cp = I[I_F_CP]
    act_f = I[I_F_ACT]
    act = I[I_I_ACT]
    dn = dx * nx + dy * ny + dz * nz
    wsum = 0.0
    wd2 = 0.0
    wpn2 = 0.0
    for a in range(na):
        j = I[act + a]
        pn = (F[cp + j] * nx + F[cp + S + j] * ny + F[cp + 2 * S + j] * nz) - dn
        d = F[act_f + S + a]
        cosw = -pn / max(d, 1e-12)
        if cosw > 0.0:
            wsum += cosw
            wd2 += cosw * F[act_f + 2 * S + a]
            wpn2 += cosw * (pn * pn)
    amin = F[F_AREA_MIN]
    if wsum <= 0.0:
        return amin
    return max(2.0 * math.pi * (wd2 - wpn2) / wsum, amin)


@njit
def world_step(W: NDArray[np.float64], c: NDArray[np.float64], t: float, dt: float, drill_on: bool) -> float:
    """One physics step of the world (state buffer ``W``) with the burr centre at ``c``; returns F_n [N].

    The full output (force, depth, normal, shares, removal, injury) is written to the output slots of
    F and I (see :func:`split_state`). See the module docstring for the model.
    """
    F, I, B = split_state(W)
    F[F_T] = t
    m = I[I_CACHE_N]
    dx = c[0] - F[F_CENTRE]
    dy = c[1] - F[F_CENTRE + 1]
    dz = c[2] - F[F_CENTRE + 2]
    if m < 0 or dx * dx + dy * dy + dz * dz > F[F_MARGIN] * F[F_MARGIN]:
        m = _refresh_cache(F, I, B, c)
        if m < 0:
            return _free_output(F, I, t)
        dx = dy = dz = 0.0
    if m == 0:
        return _free_output(F, I, t)
    n = I[I_N]
    S = I[I_S]
    single = I[I_SINGLE]
    any_crit = I[I_ANY_CRIT] != 0
    r = F[F_R]
    minus_inv_h = F[F_MINUS_INV_H]
    rmh = F[F_RMH]
    skip2 = F[F_SKIP2]
    frac = F[I[I_F_FRAC] : I[I_F_FRAC] + I[I_V]]
    cp = F[I[I_F_CP] : I[I_F_CP] + 3 * S]
    act_f = F[I[I_F_ACT] : I[I_F_ACT] + 3 * S]
    vs = F[I[I_F_VS] : I[I_F_VS] + n]
    mat = F[I[I_F_MAT] : I[I_F_MAT] + 4 * n]
    cidx = I[I[I_I_CIDX] : I[I_I_CIDX] + S]
    cs = I[I[I_I_CS] : I[I_I_CS] + S]
    act = I[I[I_I_ACT] : I[I_I_ACT] + S]
    injury = I[I[I_I_INJURY] : I[I_I_INJURY] + n]
    ccrit = B[I[I_B_CCRIT] : I[I_B_CCRIT] + S]
    injured_off = I[I_B_INJURED]
    # overlap o = max(0, min(w, 1) + f - 1), w = (r + h/2 - d) / h: the partial-volume weight of the voxel,
    # its remaining material taken to sit on the side away from the burr (eroded from the burr side);
    # d^2 + 1e-18 m^2 as in the product form |P|^2 - 2 P.dc + |dc|^2 it replaces (rounding kept >= 0)
    for i in range(n):
        vs[i] = 0.0
    msum = 0.0
    mx = 0.0
    my = 0.0
    mz = 0.0
    na = 0
    new_inj = 0
    for j in range(m):
        px = cp[j]
        py = cp[S + j]
        pz = cp[2 * S + j]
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
        o += frac[cidx[j]]
        if o <= 0.0:
            continue
        msum += o
        mx += o * px
        my += o * py
        mz += o * pz
        vs[cs[j]] += o
        act[na] = j
        act_f[na] = o
        act_f[S + na] = d
        act_f[2 * S + na] = d2
        na += 1
        if any_crit and ccrit[j] != 0 and d < r:  # every critical voxel inside the burr counts once
            v = injured_off + cidx[j]
            if B[v] == 0:
                B[v] = 1
                new_inj += 1
                injury[cs[j]] += 1
    if msum <= 0.0:
        return _free_output(F, I, t)
    inv = 1.0 / msum
    if single >= 0:
        K = mat[4 * single]
        D = mat[4 * single + 1]
    else:
        K = 0.0
        D = 0.0
        for i in range(n):
            share = vs[i] * inv
            K += share * mat[4 * i]
            D += share * mat[4 * i + 1]
    delta = cap_depth(msum * F[F_VVOX], r)
    rate = (delta - F[F_DELTA_PREV]) / dt
    F[F_DELTA_PREV] = delta
    Fn = K * delta + D * rate
    if Fn < 0.0:
        Fn = 0.0
    # normal: from the overlapped material's centroid towards the burr centre
    nx = dx - mx * inv
    ny = dy - my * inv
    nz = dz - mz * inv
    nn = math.sqrt(nx * nx + ny * ny + nz * nz)
    if nn > 1e-12:
        nx, ny, nz = nx / nn, ny / nn, nz / nn
    else:  # degenerate (burr centred on its overlap): the normal is undefined, push along +z
        nx, ny, nz = 0.0, 0.0, 1.0
    removed = 0.0
    if drill_on and I[I_ANY_BONE] != 0 and Fn > 0.0:
        vvox = F[F_VVOX]
        rem = I[I_F_REMOVED]
        if single >= 0:
            ob_sum = msum  # a single structure present: it is bone, as any_bone holds
            H = mat[4 * single + 2]
        else:
            ob_sum = 0.0
            hs = 0.0
            for i in range(n):
                vb = vs[i] * mat[4 * i + 3]
                ob_sum += vb
                hs += vb * mat[4 * i + 2]
            H = hs / ob_sum if ob_sum > 0.0 else 1.0
        if ob_sum > 0.0:
            if I[I_AREA_AGE] <= 0:
                F[F_AREA] = _projected_area(F, I, na, dx, dy, dz, nx, ny, nz)
                I[I_AREA_AGE] = I[I_AREA_EVERY]
            I[I_AREA_AGE] -= 1
            u = F[F_KREM] * Fn * (ob_sum * inv) / H  # surface recession speed [m/s]
            dV = u * F[F_AREA] * dt  # removed volume this step [m^3]
            ratio = min(dV / (ob_sum * vvox), 1.0)
            for a in range(na):
                j = act[a]
                if single >= 0 or ccrit[j] == 0:
                    frac[cidx[j]] -= act_f[a] * ratio
            if single >= 0:
                F[rem + single] += ratio * ob_sum * vvox
            else:
                for i in range(n):
                    F[rem + i] += vs[i] * mat[4 * i + 3] * (ratio * vvox)
            removed = ratio * ob_sum * vvox
            # a voxel below the removal threshold is gone (critical voxels stay at 1); checked on every 4th
            # eroding step (a removal is late by at most 3 ms, for < 2 % of a voxel)
            I[I_STEP_COUNT] += 1
            if I[I_STEP_COUNT] & 3 == 0:
                removed += _remove_low(F, I, m)
    F[F_OUT] = t
    F[F_OUT + 1] = Fn
    F[F_OUT + 2] = delta
    F[F_OUT + 3] = rate
    F[F_OUT + 4] = Fn * nx
    F[F_OUT + 5] = Fn * ny
    F[F_OUT + 6] = Fn * nz
    F[F_OUT + 7] = nx
    F[F_OUT + 8] = ny
    F[F_OUT + 9] = nz
    F[F_OUT + 10] = removed
    sf = I[I_F_SFORCE]
    if single >= 0:
        for i in range(n):
            F[sf + i] = 0.0
        F[sf + single] = Fn
        I[I_OUT_MATERIAL] = single
    else:
        best = 0
        for i in range(n):
            F[sf + i] = vs[i] * (Fn * inv)
            if vs[i] > vs[best]:
                best = i
        I[I_OUT_MATERIAL] = best
    I[I_OUT_NEW_INJ] = new_inj
    return Fn


@njit
def _remove_low(F: NDArray[np.float64], I: NDArray[np.int64], m: int) -> float:
    """Remove the cached voxels whose fraction fell below the threshold; return their volume [m^3]."""
    n = I[I_N]
    frac_off = I[I_F_FRAC]
    cidx = I[I_I_CIDX]
    cs = I[I_I_CS]
    rest = I[I_F_REST]
    rvox = I[I_I_RVOX]
    rem = I[I_F_REMOVED]
    thr = F[F_THR]
    for i in range(n):
        F[rest + i] = 0.0
    hit = False
    for j in range(m):
        v = frac_off + I[cidx + j]
        f = F[v]
        if f < thr and f > 0.0:
            s = I[cs + j]
            F[rest + s] += f
            I[rvox + s] += 1
            F[v] = 0.0
            hit = True
    if not hit:
        return 0.0
    total = 0.0
    vvox = F[F_VVOX]
    for i in range(n):
        vol = F[rest + i] * vvox
        F[rem + i] += vol
        total += vol
    return total
