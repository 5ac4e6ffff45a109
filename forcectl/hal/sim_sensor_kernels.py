"""The compiled kernels of the simulated force sensors and the record they share (:mod:`forcectl.hal.sim_sensors`).

A measurement is :func:`sensor_measure` (bias walk, noise, saturation,
quantisation, tare offset, tare history), or its two halves
:func:`sensor_measure_raw` and :func:`sensor_measure_finish` with the fault
effects applied between them; :func:`sensor_truth_measure` sets the truth and
measures in one call (a sample without faults). The record is owned by the
sensor that built it (:class:`~forcectl.hal.sim_sensors.SimulatedForceSensor`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = [
    "SENSOR_STATE",
    "sensor_measure",
    "sensor_measure_finish",
    "sensor_measure_raw",
    "sensor_set_truth",
    "sensor_truth_measure",
]

#: The record a simulated sensor's kernels share (one per sensor, a 1-element array; SI units, sensor frame).
SENSOR_STATE = np.dtype(
    [
        ("truth", np.float64, (6,)),  # the true wrench at the newest truth time [N, N*m]
        ("bias", np.float64, (6,)),  # the current bias (a random walk) [N, N*m]
        ("raw", np.float64, (6,)),  # the measurement being built (faults are applied to it) [N, N*m]
        ("noise_std", np.float64, (6,)),  # white noise standard deviation [N, N*m]
        ("bias_drift", np.float64, (6,)),  # random-walk intensity of the bias [unit/sqrt(s)]
        ("saturation", np.float64, (6,)),  # saturation level: saturation_fraction * calibrated range [N, N*m]
        ("resolution", np.float64, (6,)),  # quantisation step (0: none) [N, N*m]
        ("tare_offset", np.float64, (6,)),  # subtracted from every output since the last tare [N, N*m]
        ("history_next", np.int64),  # the row of the tare history written next
        ("history_filled", np.int64),  # rows of the tare history filled so far
        ("drifts", np.bool_),  # some bias_drift > 0: the bias walk draws 6 normals
        ("noisy", np.bool_),  # some noise_std > 0: the noise draws 6 normals
    ]
)


@njit
def sensor_measure_raw(S: NDArray[Any], z: NDArray[np.float64], zi: int, dt: float) -> int:
    """Unclipped measurement ``raw = truth + b + n``; the bias ``b`` walks over ``dt`` first, in the record ``S[0]``.

    ``S`` is the sensor's 1-element :data:`SENSOR_STATE` array. ``z[zi:]`` are
    the next standard normal draws: 6 for the bias walk (when ``dt > 0`` and
    the sensor ``drifts``), then 6 for the noise (when it is ``noisy``).
    Returns the index after the draws used.
    """
    s = S[0]
    bias, raw = s["bias"], s["raw"]
    if dt > 0.0 and s["drifts"]:
        sq = math.sqrt(dt)
        drift = s["bias_drift"]
        for i in range(6):
            bias[i] += drift[i] * sq * z[zi + i]
        zi += 6
    truth = s["truth"]
    for i in range(6):
        raw[i] = truth[i] + bias[i]
    if s["noisy"]:
        noise = s["noise_std"]
        for i in range(6):
            raw[i] = raw[i] + noise[i] * z[zi + i]
        zi += 6
    return zi


@njit
def sensor_measure_finish(S: NDArray[Any], history: NDArray[np.float64], out: NDArray[np.float64]) -> bool:
    """Saturate, quantise, store in the tare history, subtract the tare offset.

    The record's ``raw`` is clipped to +- the saturation level and rounded to
    multiples of the resolution (half to even, where > 0), in place; it is
    stored in ``history`` (the tare history, a ring of (n, 6) rows);
    ``out = raw - tare_offset``. Returns True when a channel exceeded the
    saturation level.
    """
    s = S[0]
    raw, sat, res = s["raw"], s["saturation"], s["resolution"]
    saturated = False
    for i in range(6):
        if abs(raw[i]) > sat[i]:
            saturated = True
    if saturated:
        for i in range(6):
            lim = sat[i]
            x = raw[i]
            raw[i] = -lim if x < -lim else (lim if x > lim else x)
    for i in range(6):
        r = res[i]
        if r > 0.0:
            raw[i] = np.rint(raw[i] / r) * r
    cap = history.shape[0]
    k = s["history_next"]
    for i in range(6):
        history[k, i] = raw[i]
    s["history_next"] = (k + 1) % cap
    if s["history_filled"] < cap:
        s["history_filled"] += 1
    tare = s["tare_offset"]
    for i in range(6):
        out[i] = raw[i] - tare[i]
    return saturated


@njit
def sensor_measure(
    S: NDArray[Any],
    history: NDArray[np.float64],
    z: NDArray[np.float64],
    zi: int,
    dt: float,
    out: NDArray[np.float64],
) -> tuple[int, bool]:
    """A whole measurement without faults: :func:`sensor_measure_raw` then :func:`sensor_measure_finish`.

    Returns ``(index after the draws used, saturated)``.
    """
    zi = sensor_measure_raw(S, z, zi, dt)
    return zi, sensor_measure_finish(S, history, out)


@njit
def sensor_set_truth(S: NDArray[Any], wrench: NDArray[np.float64]) -> bool:
    """Copy a finite (6,) ``wrench`` into the record's ``truth``; False (nothing written) when a value is not finite."""
    for i in range(6):
        if not math.isfinite(wrench[i]):
            return False
    truth = S[0]["truth"]
    for i in range(6):
        truth[i] = wrench[i]
    return True


@njit
def sensor_truth_measure(
    S: NDArray[Any],
    history: NDArray[np.float64],
    wrench: NDArray[np.float64],
    z: NDArray[np.float64],
    zi: int,
    dt: float,
    out: NDArray[np.float64],
) -> tuple[int, bool]:
    """:func:`sensor_set_truth` then :func:`sensor_measure` in one call (a sample without faults).

    Returns ``(index after the draws used, saturated)``, or ``(-1, False)``
    with nothing written when ``wrench`` is not finite.
    """
    if not sensor_set_truth(S, wrench):
        return -1, False
    return sensor_measure(S, history, z, zi, dt, out)
