"""Compiled kernels of the safety layer (one implementation each; the classes call them).

Every numeric check and limit of the layer is here, as module-level functions
on floats, ints and NumPy arrays (see :mod:`forcectl._jit`). They live in one
module on purpose: numba's disk cache tracks the file of a kernel, not the files
of the kernels it calls, so kernels that call each other must share a file.

The public classes (:class:`~forcectl.safety.FreshnessWatchdog`,
:class:`~forcectl.safety.ForceLimitMonitor`,
:class:`~forcectl.safety.CommandLimiter`, :class:`~forcectl.safety.FaultLatch`,
:class:`~forcectl.safety.SafetySupervisor`) keep their state in small
preallocated arrays laid out as below and validate at their boundary; the
supervisor's tick (:func:`check_tick`, :func:`finish_tick`) fuses the per-tick
steps into one call each and reports anything unusual back as bit flags, which
the Python side turns into the fault reports (the rare path).

State layouts (indices are the constants below):

- watchdog ``w`` (float64[W_SIZE = 16]): sequence number and sample counts, state, sample, newest and start times, age, and the stale / fault ages (``W_*``);
- force monitor ``fm`` (float64[4]): active, since, limit, sustain + eps;
- limiter ``C`` (float64[8, nv]): velocity cap, a_max * dt, 2 * braking,
  stop deceleration * dt, q_lower, q_upper, and the braking-free zone
  [free_lo, free_hi]; ``K`` (float64[3]): 1 / dt, cap^2, cap;
- supervisor ``JS`` (float64[5, nv]): window lower, window upper, previous
  command, q_lower - tol, q_upper + tol; ``PS`` (float64[PS_SIZE = 22]) below;
- tick ring buffer ``ring`` (float64[H, 12 + 3 nv]): t, q, F_H, F_T, dq_des,
  dq, sigma, flags (which of q, F_H, F_T, dq_des are present; stopped);
- the supervisor's one buffer ``S``: PS | fm | K | C | JS | ring | one
  ``SENSOR_SIZE`` row per registered sensor (its watchdog state included),
  split by :func:`unpack`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

# -- freshness watchdog ---------------------------------------------------------
(
    W_HAS_SEQ,
    W_SEQ,
    W_RECEIVED,
    W_LOST,
    W_DUP,
    W_OOO,
    W_REPEATS,
    W_STATE,
    W_HAS_TNEW,
    W_HAS_TSTART,
    W_SAMPLE_T,
    W_T_NEW,
    W_T_START,
    W_AGE,
    W_STALE,
    W_FAULT,
) = range(16)
W_SIZE = 16
#: a sensor's buffer in the supervisor: saturation levels (6), then its watchdog state
SENSOR_SIZE = 6 + W_SIZE
ST_WAITING, ST_FRESH, ST_STALE, ST_LOST = 0, 1, 2, 3

# -- force monitor ----------------------------------------------------------------
FM_ACTIVE, FM_SINCE, FM_LIMIT, FM_SUSTAIN = range(4)

# -- limiter ------------------------------------------------------------------------
C_V, C_ADT, C_TWO_B, C_DDT, C_LO_Q, C_HI_Q, C_FREE_LO, C_FREE_HI = range(8)
K_INV_DT, K_C2, K_C = range(3)
#: Scale applied to a Cartesian-capped command so rounding never leaves it above the cap.
CAP_SHRINK = 1.0 - 1e-12
#: limit flags (the fields of ``LimitReport``)
LIM_CLIPPED, LIM_CARTESIAN, LIM_RELAXED, LIM_BRAKING = 1, 2, 4, 8
#: window flags
WIN_DISJOINT, WIN_BRAKING = 1, 2

# -- supervisor -----------------------------------------------------------------------
JS_LO, JS_HI, JS_PREV, JS_Q_LO_TOL, JS_Q_HI_TOL = range(5)
(
    PS_HAND_FORCE,
    PS_HAND_TORQUE,
    PS_TISSUE,
    PS_DEBOUNCE,
    PS_DEB_Q,
    PS_DEB_FHF,
    PS_DEB_FHM,
    PS_DEB_FT,
    PS_Q_BAD,
    PS_FH_BAD,
    PS_FT_BAD,
    PS_Q_OUT,
    PS_FH_F,
    PS_FH_M,
    PS_WIN,
    PS_ERR_MASK,
    PS_SAT_MASK,
    PS_SCODE0,
    PS_SCODE1,
    PS_HEAD,
    PS_COUNT,
    PS_NROWS,
) = range(22)
PS_SIZE = 22
# the supervisor's one state buffer S: PS | force monitor | limiter K | limiter C | JS | ring
S_FM = PS_SIZE
S_K = S_FM + 4
S_C = S_K + 3


def state_size(nv: int, history_length: int, n_sensors: int) -> int:
    """Length of the supervisor's state buffer: nv joints, the ring (history_length + 1 rows), the sensors."""
    return S_C + 13 * nv + (history_length + 1) * ring_width(nv) + n_sensors * SENSOR_SIZE


# check_tick result bits
CK_Q_BAD = 1
CK_FH_BAD = 2
CK_FT_BAD = 4
CK_Q_OVER = 8
CK_Q_TRIP = 16
CK_FHF_OVER = 32
CK_FHF_TRIP = 64
CK_FHM_OVER = 128
CK_FHM_TRIP = 256
CK_FT_OVER = 512
CK_FT_TRIP = 1024
CK_FTLIM_TRIP = 2048
CK_FT_ABOVE = 4096
#: any of these: the Python side reports (the rare path)
CK_SAMPLE = 32768  # a sample had a problem (its code in PS_SCODE0 / PS_SCODE1)
CK_PROBLEMS = 8191 | CK_SAMPLE
CK_DISJOINT = 8192
CK_BRAKING = 16384
CK_NOT_FRESH = 65536  # a sample's stream is not fresh
CK_WINDOW = 131072  # the command window was computed
# per-sample codes of the tick kernel (besides the state and the indices of check_sample)
SC_TS_BAD = 256
SC_STATUS_ERR = 512
SC_STATUS_SAT = 1024
# kinds of a sample handed to the tick kernel
KIND_NONE, KIND_WRENCH, KIND_NO_WRENCH = 0, 1, 2
# valid-input bits of check_tick
IN_Q, IN_FH, IN_FT = 1, 2, 4
# ring row flags; a row without R_EVENT has the description of its limiter flags (bits 6-9) as event
R_Q, R_FH, R_FT, R_DQDES, R_STOPPED, R_EVENT = 1, 2, 4, 8, 16, 32
R_LIM_SHIFT = 6


@njit
def ring_width(nv: int) -> int:
    """Columns of one ring-buffer row for nv joints."""
    return 12 + 3 * nv


# ================================================================================
# generic
# ================================================================================
@njit
def first_nonfinite(x: NDArray[np.float64]) -> int:
    """Index of the first NaN / +-Inf element of a 1-D array, or -1."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return i
    return -1


@njit
def first_nonfinite_2d(x: NDArray[np.float64]) -> int:
    """Row-major (C order) flat index of the first NaN / +-Inf element of a 2-D array, or -1."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        for c in range(n):
            if not math.isfinite(x[r, c]):
                return r * n + c
    return -1


@njit
def _dl_mul(x: float, y: float) -> tuple[float, float]:
    # Dekker's exact product as (hi, lo), as CPython's math.hypot does it
    t = x * 134217729.0  # Veltkamp constant 2**27 + 1
    xh = t - (t - x)
    xl = x - xh
    t = y * 134217729.0
    yh = t - (t - y)
    yl = y - yh
    p = xh * yh
    q = xh * yl + xl * yh
    z = p + q
    zz = p - z + q + xl * yl
    return z, zz


@njit
def hypot3(a: float, b: float, c: float) -> float:
    """|(a, b, c)| exactly as ``math.hypot(a, b, c)`` computes it (CPython's vector_norm), bit for bit."""
    a = abs(a)
    b = abs(b)
    c = abs(c)
    mx = 0.0  # as CPython: a NaN never becomes the maximum
    if a > mx:
        mx = a
    if b > mx:
        mx = b
    if c > mx:
        mx = c
    if math.isinf(mx):
        return mx
    if a != a or b != b or c != c:
        return math.nan
    if mx == 0.0:
        return mx
    _m, e = math.frexp(mx)
    if e < -1023:  # subnormal: CPython 3.11 divides by the largest element instead of scaling
        csum = 1.0
        frac = 0.0
        for x in (a, b, c):
            x /= mx
            x = x * x
            old = csum
            csum += x
            frac += (old - csum) + x
        return mx * math.sqrt(csum - 1.0 + frac)
    scale = math.ldexp(1.0, -e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a, b, c):
        x *= scale
        hi, lo = _dl_mul(x, x)
        s = csum + hi  # dl_fast_sum(csum, hi)
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _dl_mul(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit
def _norm3(a: float, b: float, c: float) -> float:
    return hypot3(a, b, c)


@njit
def _mn(a: float, b: float) -> float:
    """np.minimum of two floats (ties and NaN as NumPy: the first operand)."""
    return a if (a <= b or a != a) else b


@njit
def _mx(a: float, b: float) -> float:
    """np.maximum of two floats (ties and NaN as NumPy: the first operand)."""
    return a if (a >= b or a != a) else b


# ================================================================================
# freshness watchdog
# ================================================================================
@njit
def observe(w: NDArray[np.float64], t: float, has_seq: bool, seq: int, has_ts: bool, ts: float) -> int:
    """One tick of a freshness watchdog (see ``freshness``) on its state ``w``; returns the state ``ST_*``.

    Sequence numbers and counters are kept as float64 (exact below 2**53).
    """
    if has_seq:
        if w[W_HAS_SEQ] == 0.0 or seq > w[W_SEQ]:
            if w[W_HAS_SEQ] != 0.0:
                w[W_LOST] += seq - w[W_SEQ] - 1.0
            w[W_HAS_SEQ] = 1.0
            w[W_SEQ] = seq
            w[W_RECEIVED] += 1.0
            raw = ts if has_ts else math.nan
            w[W_SAMPLE_T] = raw
            w[W_T_NEW] = raw if math.isfinite(raw) and raw <= t else t
            w[W_HAS_TNEW] = 1.0
        elif seq == w[W_SEQ]:
            if has_ts and ts != w[W_SAMPLE_T] and math.isfinite(w[W_SAMPLE_T]):
                w[W_DUP] += 1.0
                w[W_SAMPLE_T] = ts
            else:
                w[W_REPEATS] += 1.0
        else:
            w[W_OOO] += 1.0
    else:
        w[W_REPEATS] += 1.0
    if w[W_HAS_TNEW] != 0.0:
        ref = w[W_T_NEW]
    elif w[W_HAS_TSTART] != 0.0:
        ref = w[W_T_START]
    else:
        w[W_AGE] = math.inf
        w[W_STATE] = ST_WAITING
        return ST_WAITING
    age = t - ref
    if 0.0 > age:  # max(age, 0.0), keeping a NaN as Python's max does
        age = 0.0
    w[W_AGE] = age
    if age > w[W_FAULT]:
        st = ST_LOST
    elif age > w[W_STALE]:
        st = ST_STALE
    else:
        st = ST_FRESH
    w[W_STATE] = st
    return st


@njit
def check_sample(
    wrench: NDArray[np.float64],
    sbuf: NDArray[np.float64],
    t: float,
    seq: int,
    has_ts: bool,
    ts: float,
    check_wrench: bool,
) -> int:
    """One sensor sample: finiteness and saturation of its wrench, then its watchdog.

    ``sbuf`` is the sensor's buffer (``SENSOR_SIZE``: saturation levels, inf
    without a calibrated range, then the watchdog state). Returns
    ``state + 4 * (i_nonfinite + 1) + 32 * (i_saturated + 1)`` (0 for "none" in
    each field); saturation is only checked on a finite wrench.
    """
    code = 0
    if check_wrench:
        bad = first_nonfinite(wrench)
        if bad >= 0:
            code = 4 * (bad + 1)
        else:
            for i in range(6):
                if abs(wrench[i]) >= sbuf[i]:
                    code = 32 * (i + 1)
                    break
    return code + observe(sbuf[6:], t, True, seq, has_ts, ts)


# ================================================================================
# force monitor
# ================================================================================
@njit
def force_update(fm: NDArray[np.float64], t: float, force_norm: float) -> bool:
    """Account |F_T| at tick time t; True when above the limit for longer than the sustain time."""
    if force_norm > fm[FM_LIMIT]:
        if fm[FM_ACTIVE] == 0.0:
            fm[FM_ACTIVE] = 1.0
            fm[FM_SINCE] = t
        return t - fm[FM_SINCE] > fm[FM_SUSTAIN]
    fm[FM_ACTIVE] = 0.0
    return False


# ================================================================================
# command limiter
# ================================================================================
@njit
def hard_window(
    q: NDArray[np.float64], C: NDArray[np.float64], inv_dt: float, lo: NDArray[np.float64], hi: NDArray[np.float64]
) -> bool:
    """Velocity caps with braking before the position limits into (lo, hi); True outside the braking zone."""
    nv = q.shape[0]
    free = True
    for i in range(nv):
        v = q[i]
        if not (C[C_FREE_LO, i] <= v <= C[C_FREE_HI, i]):
            free = False
            break
    if free:
        for i in range(nv):
            lo[i] = -C[C_V, i]
            hi[i] = C[C_V, i]
        return True
    for i in range(nv):
        v = C[C_V, i]
        d_up = C[C_HI_Q, i] - q[i]
        if d_up < 0.0:
            d_up = 0.0
        d_lo = q[i] - C[C_LO_Q, i]
        if d_lo < 0.0:
            d_lo = 0.0
        up = _mn(v, _mn(math.sqrt(C[C_TWO_B, i] * d_up), d_up * inv_dt))
        dn = _mn(v, _mn(math.sqrt(C[C_TWO_B, i] * d_lo), d_lo * inv_dt))
        lo[i] = -dn
        hi[i] = up
    return False


@njit
def window(
    q: NDArray[np.float64],
    dq_prev: NDArray[np.float64],
    C: NDArray[np.float64],
    inv_dt: float,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
) -> int:
    """The command window W = H intersect A into (lo, hi) (H wins when disjoint); flags ``WIN_*``."""
    free = hard_window(q, C, inv_dt, lo, hi)
    disjoint = False
    braking = False
    for i in range(q.shape[0]):
        lo_h = lo[i]
        hi_h = hi[i]
        v = C[C_V, i]
        lo_a = dq_prev[i] - C[C_ADT, i]
        hi_a = dq_prev[i] + C[C_ADT, i]
        lo[i] = _mx(lo_h, _mn(lo_a, hi_h))
        hi[i] = _mn(hi_h, _mx(hi_a, lo_h))
        if not free:
            if hi_h < lo_a or lo_h > hi_a:
                disjoint = True
            if hi_h < v or lo_h > -v:
                braking = True
    return (WIN_DISJOINT if disjoint else 0) | (WIN_BRAKING if braking else 0)


@njit
def _jv(J: NDArray[np.float64], x: NDArray[np.float64]) -> tuple[float, float, float]:
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    for j in range(x.shape[0]):
        v0 += J[0, j] * x[j]
        v1 += J[1, j] * x[j]
        v2 += J[2, j] * x[j]
    return v0, v1, v2


@njit
def limit(
    dq_des: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    J: NDArray[np.float64],
    c2: float,
    c: float,
    wflags: int,
    out: NDArray[np.float64],
) -> int:
    """Limit dq_des to the window (lo, hi) and the tool-tip cap into ``out``; flags ``LIM_*``.

    ``J`` is the Jacobian (its first three rows, the linear part, are used);
    ``wflags`` the ``WIN_*`` flags of the window. A command inside every limit
    comes out bit for bit (flags 0).
    """
    nv = dq_des.shape[0]
    clipped = False
    for i in range(nv):
        x = dq_des[i]
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        out[i] = x
        if x != dq_des[i]:
            clipped = True
    disjoint = (wflags & WIN_DISJOINT) != 0
    brk = LIM_BRAKING if (wflags & WIN_BRAKING) != 0 else 0
    base = (LIM_CLIPPED if clipped else 0) | (LIM_RELAXED if disjoint else 0)
    v0, v1, v2 = _jv(J, out)
    if v0 * v0 + v1 * v1 + v2 * v2 <= c2:
        return base | brk if base != 0 else 0
    a0 = 0.0
    a1 = 0.0
    a2_ = 0.0
    for j in range(nv):  # the anchor: the smallest command in the window, clip(0, lo, hi)
        a = 0.0
        if a < lo[j]:
            a = lo[j]
        if a > hi[j]:
            a = hi[j]
        a0 += J[0, j] * a
        a1 += J[1, j] * a
        a2_ += J[2, j] * a
    ca = a0 * a0 + a1 * a1 + a2_ * a2_
    if ca <= c2:
        w0 = v0 - a0
        w1 = v1 - a1
        w2 = v2 - a2_
        aa = w0 * w0 + w1 * w1 + w2 * w2
        b = a0 * w0 + a1 * w1 + a2_ * w2
        cc = ca - c2
        s = (-b + math.sqrt(max(b * b - aa * cc, 0.0))) / aa if aa > 0 else 0.0
        s = min(max(s, 0.0), 1.0) * CAP_SHRINK
        for j in range(nv):
            a = 0.0
            if a < lo[j]:
                a = lo[j]
            if a > hi[j]:
                a = hi[j]
            out[j] = a + s * (out[j] - a)
        return base | LIM_CARTESIAN | brk
    f = c / math.sqrt(ca) * CAP_SHRINK
    for j in range(nv):
        a = 0.0
        if a < lo[j]:
            a = lo[j]
        if a > hi[j]:
            a = hi[j]
        out[j] = a * f
    return base | LIM_CARTESIAN | LIM_RELAXED | brk


@njit
def stop(
    dq_prev: NDArray[np.float64],
    q: NDArray[np.float64],
    has_q: bool,
    J: NDArray[np.float64],
    has_J: bool,
    C: NDArray[np.float64],
    K: NDArray[np.float64],
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    out: NDArray[np.float64],
) -> None:
    """The command of a stopping tick into ``out`` (see ``CommandLimiter.stop``); lo, hi are scratch."""
    nv = dq_prev.shape[0]
    s = 0.0
    moving = False
    for i in range(nv):
        m = abs(dq_prev[i])
        if m > 0:
            moving = True
            r = 1.0 - C[C_DDT, i] / m  # an infinite deceleration gives 0
            if r < 0.0:
                r = 0.0
            if r > s:
                s = r
    if not has_q or not moving or s <= 0.0:
        for i in range(nv):
            out[i] = 0.0
        return
    hard_window(q, C, K[K_INV_DT], lo, hi)
    for i in range(nv):
        x = dq_prev[i] * s
        if x < lo[i]:
            x = lo[i]
        if x > hi[i]:
            x = hi[i]
        out[i] = x
    if has_J:
        v0, v1, v2 = _jv(J, out)
        s2 = v0 * v0 + v1 * v1 + v2 * v2
        if s2 > K[K_C2]:
            f = K[K_C] / math.sqrt(s2) * CAP_SHRINK
            for i in range(nv):
                out[i] = out[i] * f


# ================================================================================
# supervisor tick
# ================================================================================
@njit
def unpack(
    S: NDArray[np.float64], nv: int
) -> tuple[
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
    NDArray[np.float64],
]:
    """Views of the supervisor's state buffer: (PS, fm, K, C, JS, ring, sensors)."""
    c1 = S_C + 8 * nv
    c2 = c1 + 5 * nv
    nrows = int(S[PS_NROWS])  # history_length + 1, set at construction
    c3 = c2 + nrows * ring_width(nv)
    return (
        S[0:PS_SIZE],
        S[S_FM : S_FM + 4],
        S[S_K : S_K + 3],
        S[S_C:c1].reshape((8, nv)),
        S[c1:c2].reshape((5, nv)),
        S[c2:c3].reshape((nrows, ring_width(nv))),
        S[c3:].reshape((-1, SENSOR_SIZE)),
    )


@njit
def _copy_in(src: NDArray[np.float64], dst: NDArray[np.float64], row: NDArray[np.float64], col: int) -> None:
    for i in range(src.shape[0]):
        dst[i] = src[i]
        row[col + i] = src[i]


@njit
def _debounce(PS: NDArray[np.float64], k: int, over: bool, over_bit: int, trip_bit: int) -> int:
    if not over:
        PS[k] = 0.0
        return 0
    PS[k] += 1.0
    return over_bit | (trip_bit if PS[k] >= PS[PS_DEBOUNCE] else 0)


@njit
def _tick_sample(
    w: NDArray[np.float64],
    sb: NDArray[np.float64],
    t: float,
    kind: int,
    seq: int,
    has_ts: bool,
    ts: float,
    status: int,
    err_mask: int,
    sat_mask: int,
) -> int:
    """One sample inside the tick kernel: timestamp, status word, wrench, watchdog; its code."""
    if kind == KIND_NONE:
        return observe(sb[6:], t, False, 0, False, math.nan)
    if has_ts and not math.isfinite(ts):  # the sample is refused: the watchdog does not see it
        return SC_TS_BAD | int(sb[6 + W_STATE])
    code = 0
    if status & err_mask:
        code = SC_STATUS_SAT if status & sat_mask else SC_STATUS_ERR
    return code | check_sample(w, sb, t, seq, has_ts, ts, kind == KIND_WRENCH)


@njit
def check_tick(
    t: float,
    q: NDArray[np.float64],
    fh: NDArray[np.float64],
    ft: NDArray[np.float64],
    qc: NDArray[np.float64],
    fhc: NDArray[np.float64],
    ftc: NDArray[np.float64],
    valid: int,
    want_window: bool,
    S: NDArray[np.float64],
    ns: int,
    w0: NDArray[np.float64],
    k0: int,
    seq0: int,
    ts0: float,
    st0: int,
    w1: NDArray[np.float64],
    k1: int,
    seq1: int,
    ts1: float,
    st1: int,
    all_seen: bool,
) -> tuple[int, float]:
    """The numeric part of ``SafetySupervisor.check`` for q, F_H and F_T.

    First the ``ns`` (0 or 2) sensor samples handed over (wrench, sensor slot,
    seq, timestamp, status): timestamp, status word, finiteness, saturation,
    watchdog. Then, for each input present (``valid``
    bits ``IN_*``): finiteness (a finite one is copied into its private array
    and the current ring row), the debounced range checks (joint limits, hand
    force / torque, tissue force), the sustained hard force limit, and the
    command window into ``JS`` rows lo / hi when ``want_window``, q is valid,
    and the samples (``all_seen``: every sensor's) are clean and fresh.

    Returns:
        (flags ``CK_*``, |F_T| or nan). Indices and norms of what was found are
        in ``PS`` (``PS_Q_BAD`` ... ``PS_FH_M``).
    """
    nv = qc.shape[0]
    PS, fm, K, C, JS, ring, sens = unpack(S, nv)
    code = 0
    if ns > 0:
        em = int(PS[PS_ERR_MASK])
        sm = int(PS[PS_SAT_MASK])
        c0 = _tick_sample(w0, sens[k0], t, KIND_WRENCH, seq0, True, ts0, st0, em, sm)
        PS[PS_SCODE0] = c0
        if c0 & ~3:
            code |= CK_SAMPLE
        if c0 & 3 != ST_FRESH:
            code |= CK_NOT_FRESH
        if ns > 1:
            c1 = _tick_sample(w1, sens[k1], t, KIND_WRENCH, seq1, True, ts1, st1, em, sm)
            PS[PS_SCODE1] = c1
            if c1 & ~3:
                code |= CK_SAMPLE
            if c1 & 3 != ST_FRESH:
                code |= CK_NOT_FRESH
    if not all_seen or code & (CK_SAMPLE | CK_NOT_FRESH):
        want_window = False
    row = ring[int(PS[PS_HEAD])]
    row[0] = t
    rflags = 0
    q_ok = False
    fh_ok = False
    ft_ok = False
    if valid & IN_Q:
        i = first_nonfinite(q)
        if i >= 0:
            code |= CK_Q_BAD
            PS[PS_Q_BAD] = i
        else:
            q_ok = True
            _copy_in(q, qc, row, 1)
            rflags |= R_Q
    if valid & IN_FH:
        i = first_nonfinite(fh)
        if i >= 0:
            code |= CK_FH_BAD
            PS[PS_FH_BAD] = i
        else:
            fh_ok = True
            _copy_in(fh, fhc, row, 1 + nv)
            rflags |= R_FH
    if valid & IN_FT:
        i = first_nonfinite(ft)
        if i >= 0:
            code |= CK_FT_BAD
            PS[PS_FT_BAD] = i
        else:
            ft_ok = True
            _copy_in(ft, ftc, row, 7 + nv)
            rflags |= R_FT
    if q_ok:
        out = -1
        for j in range(nv):
            v = qc[j]
            if v < JS[JS_Q_LO_TOL, j] or v > JS[JS_Q_HI_TOL, j]:
                out = j
                break
        if out >= 0:
            PS[PS_Q_OUT] = out
        code |= _debounce(PS, PS_DEB_Q, out >= 0, CK_Q_OVER, CK_Q_TRIP)
    if fh_ok:
        f = _norm3(fhc[0], fhc[1], fhc[2])
        m = _norm3(fhc[3], fhc[4], fhc[5])
        PS[PS_FH_F] = f
        PS[PS_FH_M] = m
        code |= _debounce(PS, PS_DEB_FHF, f > PS[PS_HAND_FORCE], CK_FHF_OVER, CK_FHF_TRIP)
        code |= _debounce(PS, PS_DEB_FHM, m > PS[PS_HAND_TORQUE], CK_FHM_OVER, CK_FHM_TRIP)
    force_norm = math.nan
    if ft_ok:
        force_norm = _norm3(ftc[0], ftc[1], ftc[2])
        code |= _debounce(PS, PS_DEB_FT, force_norm > PS[PS_TISSUE], CK_FT_OVER, CK_FT_TRIP)
        if force_update(fm, t, force_norm):
            code |= CK_FTLIM_TRIP
        if fm[FM_ACTIVE] != 0.0:
            code |= CK_FT_ABOVE
    if want_window and q_ok:
        w = window(qc, JS[JS_PREV], C, K[K_INV_DT], JS[JS_LO], JS[JS_HI])
        PS[PS_WIN] = w
        code |= CK_WINDOW
        if w & WIN_DISJOINT:
            code |= CK_DISJOINT
        if w & WIN_BRAKING:
            code |= CK_BRAKING
    row[ring.shape[1] - 1] = rflags
    return code, float(force_norm)  # float(): a Python float also when run uncompiled


@njit
def finish_tick(
    dq_des: NDArray[np.float64],
    J: NDArray[np.float64],
    block: NDArray[np.float64],
    i_out: int,
    wflags: int,
    S: NDArray[np.float64],
    sigma: float,
) -> int:
    """The limiting part of ``SafetySupervisor.finish`` on a proceeding tick.

    Checks J and dq_des for NaN / Inf (returns -1 / -2 then, nothing changed),
    limits dq_des to the window in ``JS`` and the tool-tip cap into row
    ``i_out`` of ``block`` (the caller hands out a read-only view of that row),
    makes ``out`` the previous command, completes the current ring row and
    moves the ring on (its event: the description of the limiter flags).

    Returns:
        The ``LIM_*`` flags, or -1 (J not finite), -2 (dq_des not finite).
    """
    if first_nonfinite_2d(J) >= 0:
        return -1
    if first_nonfinite(dq_des) >= 0:
        return -2
    out = block[i_out]
    PS, _fm, K, _C, JS, ring, _s = unpack(S, out.shape[0])
    flags = limit(dq_des, JS[JS_LO], JS[JS_HI], J, K[K_C2], K[K_C], wflags, out)
    nv = out.shape[0]
    head = int(PS[PS_HEAD])
    row = ring[head]
    c = 10 + nv
    for i in range(nv):
        JS[JS_PREV, i] = out[i]
        row[c + i] = dq_des[i]
        row[c + nv + i] = out[i]
    row[10 + 3 * nv] = sigma
    last = ring.shape[1] - 1
    row[last] = ((int(row[last]) | R_DQDES) & (R_Q | R_FH | R_FT | R_DQDES)) | (flags << R_LIM_SHIFT)
    advance(PS[PS_HEAD : PS_HEAD + 2], ring.shape[0])
    return flags


@njit
def advance(ctr: NDArray[np.float64], nrows: int) -> None:
    """Close the current ring row: ``ctr`` = (head, count); the head moves on, count <= nrows - 1."""
    ctr[0] = (int(ctr[0]) + 1) % nrows
    if ctr[1] < nrows - 1:
        ctr[1] += 1.0
