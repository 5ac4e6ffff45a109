"""The simulated surgeon's hand as a compiled kernel: its records and :func:`surgeon_step` (the model: :mod:`forcectl.sim.surgeons`).

The hand's state and constants are one :data:`SURGEON_DTYPE` record, the plan
one :data:`REGION_DTYPE` record per region plus the waypoints; records travel
as their bytes (:mod:`forcectl._records`). :func:`surgeon_step` is the one
entry point, built from named stages (:func:`advance_plan`,
:func:`intended_speed`, :func:`spring_force`, :func:`tremor_and_drift`).
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = [
    "HandStatus",
    "REGION_DTYPE",
    "SURGEON_DTYPE",
    "advance_plan",
    "intended_speed",
    "resistance",
    "spring_force",
    "surgeon_step",
    "tremor_and_drift",
]

#: The hand's state and its constants (one record).
#:
#: State: ``reference`` (3, x_ref, patient frame) [m], ``target`` (3, the current
#: waypoint or region entry) [m], ``felt`` (the perceived tool-tissue force) [N],
#: ``drift`` (3, the drift force) [N], ``region_start`` and ``waypoint_start`` [s],
#: ``region`` (index), ``waypoint`` (index in the region, -1 while going to its
#: entry), ``retracting`` (0 / 1) and ``started`` (0 before the first step).
#: Constants, from the :class:`SurgeonProfile` (same names and units):
#: ``feed_speed``, ``free_speed``, ``critical_speed_factor``, ``force_bound``,
#: ``stiffness``, ``damping``, ``comfort_force``, ``comfort_force_critical``,
#: ``backoff``, ``reaction_time``, ``tremor_amplitude``, ``drift_amplitude``,
#: ``drift_time_constant``, ``erratic_speed``, ``contact_force``; and
#: ``tremor_gain`` (per sinusoid) [N], ``lead_max`` (largest lead of the
#: reference point, force_bound / stiffness) [m], ``tremor_w`` (3 x 3, axis x
#: sinusoid) [rad/s], ``tremor_phase`` (3 x 3) [rad], ``region_time`` [s],
#: ``reach_tolerance`` [m], ``waypoint_timeout`` [s], ``n_regions``, ``deep_share``
#: (share of a critical region's time kept for its deepest level) and ``deep``
#: (state: the direction of the deep sweep, +1 / -1, or 0 outside it).
#: The clock of the steps: ``t_last`` (time of the last step) [s]; the erratic
#: moves (drawn by the caller, :attr:`HandStatus.DRAW_ERRATIC`): ``erratic_end``
#: (end of the current or last one; -1 before the first) [s] and ``erratic_next``
#: (start of the next one; inf without erratic moves) [s]. The robot's resistance
#: (:func:`resistance`): ``resistance_weight`` and ``familiar_admittance`` [m/(s*N)]
#: from the profile, ``push`` (the hand force of the last step) [N] and ``resisted``
#: (the perceived resistance) [N].
SURGEON_DTYPE = np.dtype(
    [
        ("reference", np.float64, (3,)),
        ("target", np.float64, (3,)),
        ("felt", np.float64),
        ("drift", np.float64, (3,)),
        ("region_start", np.float64),
        ("waypoint_start", np.float64),
        ("region", np.int64),
        ("waypoint", np.int64),
        ("retracting", np.int64),
        ("started", np.int64),
        ("feed_speed", np.float64),
        ("free_speed", np.float64),
        ("critical_speed_factor", np.float64),
        ("force_bound", np.float64),
        ("stiffness", np.float64),
        ("damping", np.float64),
        ("comfort_force", np.float64),
        ("comfort_force_critical", np.float64),
        ("backoff", np.float64),
        ("reaction_time", np.float64),
        ("tremor_amplitude", np.float64),
        ("drift_amplitude", np.float64),
        ("drift_time_constant", np.float64),
        ("erratic_speed", np.float64),
        ("contact_force", np.float64),
        ("tremor_gain", np.float64),
        ("lead_max", np.float64),
        ("tremor_w", np.float64, (3, 3)),
        ("tremor_phase", np.float64, (3, 3)),
        ("region_time", np.float64),
        ("reach_tolerance", np.float64),
        ("waypoint_timeout", np.float64),
        ("n_regions", np.int64),
        ("deep_share", np.float64),
        ("deep", np.int64),
        ("t_last", np.float64),
        ("erratic_end", np.float64),
        ("erratic_next", np.float64),
        ("resistance_weight", np.float64),
        ("familiar_admittance", np.float64),
        ("push", np.float64),
        ("resisted", np.float64),
    ],
    align=True,
)


class HandStatus(IntEnum):
    """What :func:`surgeon_step` did: stepped, refused a value (nothing changed), or needs a draw first."""

    OK = 0  # stepped: the wrench is in ``out``
    BAD_TIP = 1  # a non-finite tip position
    BAD_VELOCITY = 2  # a non-finite tip velocity
    BAD_FELT = 3  # a non-finite felt force
    BAD_TIME = 4  # a non-finite time
    BACKWARDS = 5  # time before the last step's
    DRAW_ERRATIC = 6  # an erratic move starts now: the caller draws its schedule (erratic_*), then calls again
    DRAW_NOISE = 7  # the drift's noise triples are used up: the caller draws new ones, then calls again


# the statuses as plain ints for the kernel (numba returns an IntEnum member as its enum type)
_OK, _BAD_TIP, _BAD_VELOCITY, _BAD_FELT = (
    int(HandStatus.OK),
    int(HandStatus.BAD_TIP),
    int(HandStatus.BAD_VELOCITY),
    int(HandStatus.BAD_FELT),
)
_BAD_TIME, _BACKWARDS = int(HandStatus.BAD_TIME), int(HandStatus.BACKWARDS)
_DRAW_ERRATIC, _DRAW_NOISE = int(HandStatus.DRAW_ERRATIC), int(HandStatus.DRAW_NOISE)


#: One region of the plan: its ``entry`` (3) [m, patient frame], its waypoints
#: (``first``, the row of its first waypoint in the waypoint array, and
#: ``count``), ``final`` (the waypoints of the deepest level's sweep, repeated
#: until the region's time is over), ``critical`` (1 over a critical structure), and
#: the deep sweep's waypoints (``deep_first``, as a waypoint index of the region, and
#: ``deep_count``: the region's ``deep_path`` stored after every region's waypoints,
#: or its final cycle).
REGION_DTYPE = np.dtype(
    [
        ("entry", np.float64, (3,)),
        ("first", np.int64),
        ("count", np.int64),
        ("final", np.int64),
        ("critical", np.int64),
        ("deep_first", np.int64),
        ("deep_count", np.int64),
    ],
    align=True,
)


@njit
def _set_target(h: Any, regions: Any, waypoints: NDArray[np.float64]) -> None:
    """Target = the region's entry (waypoint -1) or its current waypoint."""
    reg = regions[h["region"]]
    wp = h["waypoint"]
    tgt = h["target"]
    if wp < 0:
        e = reg["entry"]
        tgt[0], tgt[1], tgt[2] = e[0], e[1], e[2]
    else:
        row = reg["first"] + wp
        tgt[0], tgt[1], tgt[2] = waypoints[row, 0], waypoints[row, 1], waypoints[row, 2]


@njit
def advance_plan(
    h: Any, regions: Any, waypoints: NDArray[np.float64], t: float, px: float, py: float, pz: float
) -> None:
    """Stage 1: plan progress (waypoint reached or given up, the region's time over, retraction done)."""
    tgt = h["target"]
    dist = math.sqrt((px - tgt[0]) ** 2 + (py - tgt[1]) ** 2 + (pz - tgt[2]) ** 2)
    tol0 = h["reach_tolerance"]
    if h["retracting"]:
        if dist < 4 * tol0 or t - h["waypoint_start"] > h["waypoint_timeout"]:
            h["retracting"] = 0
            h["deep"] = 0
            h["region"] = (h["region"] + 1) % h["n_regions"]
            h["region_start"] = t
            h["waypoint"] = -1
            h["waypoint_start"] = t
            _set_target(h, regions, waypoints)
        return
    if t - h["region_start"] >= h["region_time"] and h["n_regions"] > 1:
        h["retracting"] = 1
        h["waypoint"] = -1
        h["waypoint_start"] = t
        _set_target(h, regions, waypoints)
        return
    tol = 4 * tol0 if h["waypoint"] < 0 else tol0
    if dist < tol or t - h["waypoint_start"] > h["waypoint_timeout"]:
        reg = regions[h["region"]]
        if h["deep"] == 0 and _deep_due(h, reg, t):
            _enter_deep(h, reg, waypoints, tgt)
        elif h["deep"] != 0:
            _step_deep(h, reg)
        else:
            nxt = h["waypoint"] + 1
            if nxt >= reg["count"]:
                nxt = reg["count"] - reg["final"]
            h["waypoint"] = nxt
        h["waypoint_start"] = t
        _set_target(h, regions, waypoints)


@njit
def _deep_due(h: Any, reg: Any, t: float) -> bool:
    """A critical region's deepest-level share of its time has begun and the surgeon is not in the final cycle."""
    share = h["deep_share"]
    if share <= 0.0 or reg["critical"] == 0 or h["waypoint"] >= reg["count"] - reg["final"]:
        return False
    return t - h["region_start"] >= (1.0 - share) * h["region_time"]


@njit
def _enter_deep(h: Any, reg: Any, waypoints: NDArray[np.float64], tgt: NDArray[np.float64]) -> None:
    """Go to the end of the deep sweep nearer the waypoint just left (``tgt``), to sweep it from there."""
    first = reg["deep_first"]
    last = first + reg["deep_count"] - 1
    a, b = waypoints[reg["first"] + first], waypoints[reg["first"] + last]
    da = (a[0] - tgt[0]) ** 2 + (a[1] - tgt[1]) ** 2 + (a[2] - tgt[2]) ** 2
    db = (b[0] - tgt[0]) ** 2 + (b[1] - tgt[1]) ** 2 + (b[2] - tgt[2]) ** 2
    if da <= db:
        h["waypoint"], h["deep"] = first, 1
    else:
        h["waypoint"], h["deep"] = last, -1


@njit
def _step_deep(h: Any, reg: Any) -> None:
    """The next waypoint of the to-and-fro deep sweep."""
    first, count = reg["deep_first"], reg["deep_count"]
    nxt = h["waypoint"] + h["deep"]
    if nxt < first or nxt >= first + count:
        h["deep"] = -h["deep"]
        nxt = min(max(h["waypoint"] + h["deep"], first), first + count - 1)
    h["waypoint"] = nxt


@njit
def intended_speed(h: Any, critical: bool, erratic: bool) -> float:
    """Stage 2: the intended speed [m/s]: free in air, the feed in contact slowed by the back-off, erratic moves.

    The back-off acts on the larger of the felt tool-tissue force and the perceived
    resistance of the robot (:func:`resistance`).
    """
    felt_now = h["felt"]
    if erratic:
        return h["erratic_speed"]
    if felt_now < h["contact_force"] or h["waypoint"] < 0 or h["retracting"] != 0:
        return h["free_speed"]
    speed = h["feed_speed"] * (h["critical_speed_factor"] if critical else 1.0)
    cue = max(felt_now, h["resisted"])  # the tool's force or the robot's resistance, whichever is felt more
    excess = cue - (h["comfort_force_critical"] if critical else h["comfort_force"])
    if excess > 0.0:
        speed /= 1.0 + h["backoff"] * excess
    return speed


@njit
def resistance(h: Any, dt: float, v: NDArray[np.float64]) -> None:
    """Stage 1b: the robot's resistance as the surgeon perceives it [N] (first-order lag of ``reaction_time``).

    The resistance is the part of the last step's hand force that did not turn into
    motion at the admittance the surgeon is used to (``familiar_admittance``, the
    robot's unscaled gain G): ``max(0, push - |v| / G)``, times ``resistance_weight``.
    With sigma = 1 the robot moves at ``G * push`` and the resistance is about zero;
    when the assistance lowers sigma, the same push moves the tool less and the
    surgeon feels the robot stiffen.
    """
    w = h["resistance_weight"]
    if w <= 0.0 or dt <= 0.0:
        return
    speed = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    res = w * max(0.0, h["push"] - speed / h["familiar_admittance"])
    h["resisted"] += (res - h["resisted"]) * min(1.0, dt / h["reaction_time"])


@njit
def spring_force(
    h: Any, speed: float, dt: float, erratic: bool, p: NDArray[np.float64], v: NDArray[np.float64]
) -> tuple[float, float, float]:
    """Stage 3: the reference point moves towards the target (within its lead bound); the spring-damper force [N]."""
    px, py, pz = p[0], p[1], p[2]
    xr = h["reference"]
    tgt = h["target"]
    tx, ty, tz = tgt[0], tgt[1], tgt[2]
    ox, oy, oz = tx - xr[0], ty - xr[1], tz - xr[2]
    dist = math.sqrt(ox * ox + oy * oy + oz * oz)
    step = speed * dt
    if dist <= step or dist < 1e-12:
        xr[0], xr[1], xr[2] = tx, ty, tz
        ux = uy = uz = 0.0
    else:
        k = step / dist
        xr[0] += k * ox
        xr[1] += k * oy
        xr[2] += k * oz
        k = speed / dist
        ux, uy, uz = k * ox, k * oy, k * oz
    lx, ly, lz = xr[0] - px, xr[1] - py, xr[2] - pz
    ln = math.sqrt(lx * lx + ly * ly + lz * lz)
    lead_max = h["lead_max"] if not erratic else 2.0 * h["lead_max"]
    if ln > lead_max:
        k = lead_max / ln
        lx, ly, lz = lx * k, ly * k, lz * k
        xr[0], xr[1], xr[2] = px + lx, py + ly, pz + lz
    K, D = h["stiffness"], h["damping"]
    fx = K * lx + D * (ux - v[0])
    fy = K * ly + D * (uy - v[1])
    fz = K * lz + D * (uz - v[2])
    return _bounded(fx, fy, fz, h["force_bound"])


@njit
def _bounded(fx: float, fy: float, fz: float, bound: float) -> tuple[float, float, float]:
    """The force (fx, fy, fz) [N] clipped to the magnitude ``bound``."""
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fn > bound:
        k = bound / fn
        return fx * k, fy * k, fz * k
    return fx, fy, fz


@njit
def tremor_and_drift(
    h: Any, t: float, dt: float, noise: NDArray[np.float64], ni: int, fx: float, fy: float, fz: float
) -> tuple[float, float, float, int]:
    """Stage 4: add the tremor (three sinusoids per axis in 8-12 Hz) and the drift (Ornstein-Uhlenbeck).

    Returns:
        The force [N] and the index of the next unused noise triple.
    """
    if h["tremor_amplitude"] > 0.0:
        g = h["tremor_gain"]
        w = h["tremor_w"]
        ph = h["tremor_phase"]
        fx += g * (
            math.sin(w[0, 0] * t + ph[0, 0]) + math.sin(w[0, 1] * t + ph[0, 1]) + math.sin(w[0, 2] * t + ph[0, 2])
        )
        fy += g * (
            math.sin(w[1, 0] * t + ph[1, 0]) + math.sin(w[1, 1] * t + ph[1, 1]) + math.sin(w[1, 2] * t + ph[1, 2])
        )
        fz += g * (
            math.sin(w[2, 0] * t + ph[2, 0]) + math.sin(w[2, 1] * t + ph[2, 1]) + math.sin(w[2, 2] * t + ph[2, 2])
        )
    if h["drift_amplitude"] > 0.0 and dt > 0.0:
        a = math.exp(-dt / h["drift_time_constant"])
        b = h["drift_amplitude"] * math.sqrt(1.0 - a * a)
        d = h["drift"]
        d[0] = a * d[0] + b * noise[ni, 0]
        d[1] = a * d[1] + b * noise[ni, 1]
        d[2] = a * d[2] + b * noise[ni, 2]
        ni += 1
        fx += d[0]
        fy += d[1]
        fz += d[2]
    return fx, fy, fz, ni


@njit
def _finite3(x: NDArray[np.float64]) -> bool:
    return math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(x[2])


@njit
def surgeon_step(
    surgeon: NDArray[np.uint8],
    regions_bytes: NDArray[np.uint8],
    waypoints: NDArray[np.float64],
    noise: NDArray[np.float64],
    ni: int,
    t: float,
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    felt: float,
    out: NDArray[np.float64],
) -> tuple[int, int, int]:
    """One step of the hand model (module docstring): hand wrench into ``out`` (6,), patient axes.

    The one entry point of the hand model; :meth:`SimulatedSurgeon.hand_wrench`
    converts the values and calls it. Every value is checked before anything
    changes: a refused step (a :class:`HandStatus` other than ``OK``) leaves
    the record as it was. The random draws stay with the caller (one stream,
    in the order of the model): when an erratic move starts or the noise is
    used up the kernel returns :attr:`HandStatus.DRAW_ERRATIC` /
    :attr:`HandStatus.DRAW_NOISE` before it changes anything, and the caller
    draws and calls again.

    Args:
        surgeon: The hand's :data:`SURGEON_DTYPE` record (bytes).
        regions_bytes: The plan's :data:`REGION_DTYPE` records (bytes).
        waypoints: Every region's waypoints (k, 3) [m], region after region.
        noise: Standard normal triples for the drift; ``noise[ni]`` is the next
            (used when the drift amplitude and the time step are > 0).
        ni: Index of the next unused triple.
        t: Time [s], not before the last step's.
        p: Tip position (3,) [m], patient frame.
        v: Tip velocity (3,) [m/s], patient frame.
        felt: Magnitude of the felt tool-tissue force [N].
        out: The hand wrench (6,) [N, N*m].

    Returns:
        ``(status, index of the next unused noise triple, region index)``: the
        region the hand works on after the step.
    """
    h = surgeon.view(SURGEON_DTYPE)[0]
    if not _finite3(p):
        return _BAD_TIP, ni, int(h["region"])
    if not _finite3(v):
        return _BAD_VELOCITY, ni, int(h["region"])
    if not math.isfinite(felt):
        return _BAD_FELT, ni, int(h["region"])
    if not math.isfinite(t):
        return _BAD_TIME, ni, int(h["region"])
    started = h["started"] != 0
    if started and t < h["t_last"]:
        return _BACKWARDS, ni, int(h["region"])
    dt = t - h["t_last"] if started else 0.0
    erratic = t < h["erratic_end"]
    if not erratic and t >= h["erratic_next"]:
        return _DRAW_ERRATIC, ni, int(h["region"])
    if ni >= noise.shape[0] and dt > 0.0 and h["drift_amplitude"] > 0.0:
        return _DRAW_NOISE, ni, int(h["region"])
    h["t_last"] = t
    regions = regions_bytes.view(REGION_DTYPE)
    if h["started"] == 0:  # the first step: the reference point at the tool, the clocks start
        h["started"] = 1
        xr = h["reference"]
        xr[0], xr[1], xr[2] = p[0], p[1], p[2]
        h["region_start"] = t
        h["waypoint_start"] = t
        _set_target(h, regions, waypoints)
    if dt > 0.0:  # perception of the tool-tissue force (first-order lag)
        h["felt"] += (felt - h["felt"]) * min(1.0, dt / h["reaction_time"])
    resistance(h, dt, v)
    advance_plan(h, regions, waypoints, t, p[0], p[1], p[2])
    critical = regions[h["region"]]["critical"] != 0
    speed = intended_speed(h, critical, erratic)
    fx, fy, fz = spring_force(h, speed, dt, erratic, p, v)
    fx, fy, fz, ni = tremor_and_drift(h, t, dt, noise, ni, fx, fy, fz)
    fx, fy, fz = _bounded(fx, fy, fz, h["force_bound"])
    h["push"] = math.sqrt(fx * fx + fy * fy + fz * fz)
    out[0] = fx
    out[1] = fy
    out[2] = fz
    out[3] = 0.0
    out[4] = 0.0
    out[5] = 0.0
    return _OK, ni, int(h["region"])
