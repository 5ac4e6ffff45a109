"""Force estimation: raw wrist and drill samples + joint positions -> F_H and F_T.

Model (see :mod:`forcectl.hal.wrench`): the drill reports ``D = [R_T^T F_T, 0]
+ b_D`` and the wrist sensor the hand wrench, the tissue reaction and the
tool's weight, transported to its own frame, plus its bias:
``W = M^-1 blockdiag(R_T^T, R_T^T) (F_H + [F_T, 0]) + G_S(R_S) + b_W``.
The wrist sensor and the tool tip sit on the same rigid body, so the
map from a sensor-frame wrench about the sensor origin to a tool-frame wrench
about the tip is a constant 6x6 matrix

    M = [[R_TS, 0], [[s]x R_TS, R_TS]],   R_TS = R_T^T R_S,  s = R_T^T (p_S - p_T)

and the estimates are (world axes, at the tip)

    F_T = R_T (D - b_D)[:3]
    F_H = blockdiag(R_T, R_T) M (W - b_W) - [m g, (R_T c_T) x m g] - [F_T, 0]

with ``c_T`` the tool's centre of mass relative to the tip in tool axes. (The
tissue force acts at the tip, so it has no moment about it.) The biases are
found by :meth:`ForceEstimator.tare`, while the robot is still and nobody holds
the tool: ``b_D = mean(D)``, ``b_W = mean(W) - G_S(R_S(q))``. Without a tare,
:meth:`ForceEstimator.update` raises :class:`~forcectl.errors.SensorFault`.

Filtering, per axis, on the sensor's sample grid (200 Hz), by one of the
filters of :mod:`forcectl.hal.filters`: ``"kalman"`` (default, a steady-state
constant-velocity Kalman filter that tracks ramps without lag), ``"lowpass"``
or ``"none"``. A lost sample (a gap of k periods in the timestamps) is bridged
by k predictions; a gap longer than ``max_gap_s`` restarts the filter.

Kernel state: what the compiled kernels share is one record of
:data:`~forcectl.hal.estimator_kernels.ESTIMATOR_STATE`, owned by the
:class:`ForceEstimator` that built it; the record and the kernels on it
(:func:`estimator_measure`, :func:`estimator_step`, :func:`estimator_tick`) live in
:mod:`forcectl.hal.estimator_kernels` and are re-exported here. Without ``R_T``
the tool rotation comes from the model's compiled kinematics
(``RobotModel.kernel_tables``): with the Kalman filters, a control tick's update
is then one :func:`estimator_tick` call (tool pose, wrench algebra, filter steps
and extrapolation); the samples' bookkeeping (sequence numbers, gaps, status)
stays in Python, where it costs a few comparisons per tick.

The controller calls :meth:`ForceEstimator.update` at 500 Hz; between samples
the Kalman output is extrapolated with its velocity estimate to the call time
(at most ``max_extrapolation_s``). Each :class:`ForceEstimate` carries, per
sensor, the sequence number and the age ``t - t_sample`` of the newest *valid*
sample it used (status OK and finite; None / inf before the first one) and the
status word of the newest sample received, so the safety layer can act on
stale, lost or flagged data.

Accuracy with the default sensors and filters (tests in
``tests/hal/test_hal_estimation.py``): noise-free samples give the true forces
to 1e-11 N at any tool orientation; with the default drill noise (5 mN per
axis) the RMS of ``|F_T error|`` is about 6.3 mN (bound 7 mN; raw 8.7 mN);
with the default wrist noise (20 mN) the RMS of the force part of ``F_H`` is
about 26 mN (bound 30 mN). The Kalman filters have a -3 dB bandwidth of about
29 Hz and a phase delay of 3 ms at 10 Hz; the 20 Hz low-pass delays ramps by
5.7 ms.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from ..admittance._chain import frame_pose_kernel
from ..errors import InputError, ModelError, SensorFault
from .base import STATUS_OK, WrenchSample
from .estimator_kernels import (
    ESTIMATOR_STATE,
    NO_SAMPLE,
    all_finite_3x3,
    estimator_measure,
    estimator_step,
    estimator_tick,
)
from .filters import Filter, FilterKind, SteadyStateKalman, make_filter
from .sample_track import SampleTrack
from .sim_sensors import DRILL_DEFAULTS, WRIST_DEFAULTS
from .wrench import STANDARD_GRAVITY, ToolLoad

__all__ = [
    "ESTIMATOR_STATE",
    "FilterKind",
    "ForceEstimate",
    "ForceEstimator",
    "estimator_measure",
    "estimator_step",
    "estimator_tick",
]


class ForceEstimate(NamedTuple):
    """One estimate of the hand wrench and the tissue force (immutable; built every control tick).

    A named tuple: its constructor is cheap enough for the 500 Hz hot path.

    Attributes:
        t: Estimation time [s].
        F_H: Hand wrench at the tool tip, world axes (6,) [N, N*m].
        F_T: Tissue force on the tool at the tip, world axes (3,) [N].
        wrist_age_s: ``t`` minus the timestamp of the newest valid wrist sample
            used [s] (inf before the first).
        drill_age_s: The same for the drill.
        wrist_seq: Sequence number of that wrist sample (None before the first).
        drill_seq: The same for the drill.
        wrist_status: Status word of the newest wrist sample received (valid or not).
        drill_status: The same for the drill.
    """

    t: float
    F_H: NDArray[np.float64]
    F_T: NDArray[np.float64]
    wrist_age_s: float
    drill_age_s: float
    wrist_seq: int | None
    drill_seq: int | None
    wrist_status: int
    drill_status: int

    @property
    def force_norm(self) -> float:
        """``|F_T|`` [N], the quantity the gain schedule acts on."""
        return math.sqrt(float(self.F_T @ self.F_T))


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _checked_rotation(R_T: Any) -> NDArray[np.float64]:
    """A caller-supplied tool rotation as float64, or InputError("R_T") unless finite (3, 3)."""
    try:
        R = np.asarray(R_T, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError("R_T", "expected a finite (3, 3) tool rotation", value=type(R_T).__name__) from None
    if R.shape != (3, 3):
        raise InputError("R_T", "expected a finite (3, 3) tool rotation", value=R.shape)
    if not all_finite_3x3(R):
        i = int(np.flatnonzero(~np.isfinite(R.ravel()))[0])
        raise InputError("R_T", "tool rotation must be finite", element=i, value=float(R.ravel()[i]))
    return R


class ForceEstimator:
    """Estimate F_T and F_H from the raw wrist and drill samples (see the module docstring).

    Args:
        model: Robot model (``tool_pose``, ``frame_pose``, ``sensor_frame``).
        tool_mass: Mass carried by the wrist sensor [kg].
        tool_com: Its centre of mass in the wrist-sensor frame [m].
        filter: ``"kalman"`` (steady-state constant-velocity), ``"lowpass"`` or ``"none"``.
        sample_rate_hz: Sensor sample rate [Hz] (the filters run on its grid).
        gravity: Gravity in world axes [m/s^2].
        sensor_frame: Wrist-sensor frame; default ``model.sensor_frame``.
        wrist_noise_std: Wrist noise per channel for the Kalman design [N, N*m].
        drill_noise_std: Drill force noise per axis for the Kalman design [N].
        hand_process_std: Kalman white acceleration noise of F_H [N/s^2, N*m/s^2]
            (defaults give about 29 Hz bandwidth on forces and torques).
        tissue_process_std: Kalman white acceleration noise of F_T [N/s^2]
            (default 50: about 29 Hz bandwidth, 3.6 mN steady-state std per axis).
        cutoff_hz: Low-pass cutoff [Hz].
        max_extrapolation_s: Longest Kalman extrapolation after the newest sample [s].
        max_gap_s: A gap between valid samples longer than this restarts the filter [s].

    Raises:
        ModelError: No wrist-sensor frame, or one not rigidly attached to the tool.
        ConfigError: An invalid rate, filter or filter parameter.
    """

    def __init__(
        self,
        model: Any,
        *,
        tool_mass: float = 0.35,
        tool_com: ArrayLike = (0.0, 0.0, -0.06),
        filter: FilterKind = "kalman",
        sample_rate_hz: float = 200.0,
        gravity: ArrayLike = STANDARD_GRAVITY,
        sensor_frame: str | None = None,
        wrist_noise_std: ArrayLike = WRIST_DEFAULTS["noise_std"],
        drill_noise_std: ArrayLike = DRILL_DEFAULTS["noise_std"][:3],  # type: ignore[index]
        hand_process_std: ArrayLike = (200.0, 200.0, 200.0, 25.0, 25.0, 25.0),
        tissue_process_std: ArrayLike = 50.0,
        cutoff_hz: float = 20.0,
        max_extrapolation_s: float = 0.01,
        max_gap_s: float = 0.05,
    ):
        self.model = model
        self.tool = ToolLoad(tool_mass, np.asarray(tool_com, dtype=np.float64), np.asarray(gravity, dtype=np.float64))
        frame = sensor_frame if sensor_frame is not None else getattr(model, "sensor_frame", None)
        if not frame:
            raise ModelError(
                str(getattr(model, "source", type(model).__name__)), "no wrist sensor frame: pass sensor_frame="
            )
        self.sensor_frame: str = frame
        self.tool_frame: str = str(getattr(model, "tool_frame", "tool_tip"))
        self.nq = int(model.nq)
        self.period_s = 1.0 / check_positive("sample_rate_hz", sample_rate_hz)
        self.max_extrapolation_s = check_positive("max_extrapolation_s", max_extrapolation_s, allow_zero=True)
        self.max_gap_s = check_positive("max_gap_s", max_gap_s)
        self.filter_kind = filter
        self._state = np.zeros(1, dtype=ESTIMATOR_STATE)
        s = self._state[0]
        M, R_TS, offset = _rigid_offset(model, self.sensor_frame)
        self._R_TS = R_TS  # sensor axes -> tool axes (for the tare's gravity wrench)
        s["M"] = M
        s["tool_weight_N"] = self.tool.mass * self.tool.gravity
        s["com_tip_m"] = R_TS @ self.tool.com + offset
        s["period_s"] = self.period_s
        self._fT: Filter = make_filter(filter, self.period_s, drill_noise_std, tissue_process_std, cutoff_hz, 3)
        self._fH: Filter = make_filter(
            filter, self.period_s, _hand_noise(M, wrist_noise_std), hand_process_std, cutoff_hz, 6
        )
        # with two Kalman filters, their states [x, x'] are the record's X_T and X_H (updated in place by the kernels)
        self._in_record = False
        if isinstance(self._fT, SteadyStateKalman) and isinstance(self._fH, SteadyStateKalman):
            s["gain_T"] = self._fT.gains
            s["gain_H"] = self._fH.gains
            self._keep_filter_states_in_record()
        self._kalman = filter == "kalman"
        self._tared = False
        self._wrist = SampleTrack("wrist", self.sensor_frame)
        self._drill = SampleTrack("drill", self.tool_frame)
        # the model's compiled kinematics, called directly for R_T (RobotModel.kernel_tables), or None
        tables = getattr(model, "kernel_tables", None)
        self._kin = tables() if callable(tables) else None
        self._p_T = np.empty(3)  # scratch of the kinematics kernel
        self._R_T = np.empty((3, 3))

    def _keep_filter_states_in_record(self) -> None:
        """The Kalman filters keep their states in the record's ``X_T`` and ``X_H`` (their values kept).

        :func:`estimator_tick` then steps them without taking them as arguments, and the
        filters' own methods (:meth:`SteadyStateKalman.update`, ``reset``, ``value``) see
        the same numbers (:meth:`SteadyStateKalman.keep_state_in`).
        """
        fT, fH = cast(SteadyStateKalman, self._fT), cast(SteadyStateKalman, self._fH)
        fT.keep_state_in(self._state, "X_T")
        fH.keep_state_in(self._state, "X_H")
        self._in_record = True

    # ------------------------------------------------------------------ properties
    @property
    def state(self) -> NDArray[Any]:
        """The kernels' record: a live 1-element :data:`ESTIMATOR_STATE` array.

        :meth:`tare` and :meth:`update` write it; compiled callers of
        :func:`estimator_step` pass it on; everyone else only reads it.
        """
        return self._state

    @property
    def is_tared(self) -> bool:
        """True after a successful :meth:`tare`."""
        return self._tared

    @property
    def wrist_bias(self) -> NDArray[np.float64] | None:
        """Wrist bias ``b_W`` (sensor frame) from the last tare (a copy), None before."""
        return self._state["wrist_bias"][0].copy() if self._tared else None

    @property
    def drill_bias(self) -> NDArray[np.float64] | None:
        """Drill bias ``b_D`` (tool frame) from the last tare (a copy), None before."""
        return self._state["drill_bias"][0].copy() if self._tared else None

    @property
    def n_lost(self) -> dict[str, int]:
        """Samples lost so far per sensor (gaps in the sequence numbers)."""
        return {"wrist": self._wrist.n_lost, "drill": self._drill.n_lost}

    @property
    def n_rejected(self) -> dict[str, int]:
        """Samples rejected so far per sensor (status flag or non-finite)."""
        return {"wrist": self._wrist.n_rejected, "drill": self._drill.n_rejected}

    @property
    def filters(self) -> tuple[Filter, Filter]:
        """``(tissue filter (3 axes), hand filter (6 axes))``."""
        return self._fT, self._fH

    # ------------------------------------------------------------------ tare
    def tare(
        self,
        q: ArrayLike,
        wrist: WrenchSample | Sequence[WrenchSample],
        drill: WrenchSample | Sequence[WrenchSample],
        *,
        dq: ArrayLike | None = None,
        still_tol: float = 1e-3,
        max_std: float = 0.05,
    ) -> None:
        """Record the sensor biases with the robot still and the tool unloaded.

        Args:
            q: Joint configuration during the tare.
            wrist: Wrist sample(s) taken at ``q`` (averaged).
            drill: Drill sample(s) taken at ``q`` (averaged).
            dq: Joint velocities, checked against ``still_tol`` when given.
            still_tol: Largest |dq| accepted [rad/s or m/s].
            max_std: Largest standard deviation of a force channel across the
                samples [N] (default 0.05 N, 2.5x the wrist noise; a larger one
                means the tool is being handled).

        Raises:
            SensorFault: A sample is flagged or non-finite, the robot moves,
                or the readings are not steady; the previous tare is kept.
            InputError: ``q`` or ``dq`` is malformed.
        """
        qq = as_finite_vector("q", q, self.nq)
        if dq is not None:
            v = as_finite_vector("dq", dq)
            if np.max(np.abs(v)) > still_tol:
                raise SensorFault("wrist", f"tare refused: robot not still (max |dq| = {np.max(np.abs(v)):.3g})")
        W = _stack("wrist", wrist, max_std)
        D = _stack("drill", drill, max_std)
        _, R_T = self.model.tool_pose(qq)
        R_S = np.asarray(R_T) @ self._R_TS
        s = self._state[0]
        s["wrist_bias"] = W - self.tool.gravity_wrench(R_S)
        s["drill_bias"] = D
        self._tared = True
        self._fT.reset()
        self._fH.reset()
        self._wrist = SampleTrack("wrist", self.sensor_frame)
        self._drill = SampleTrack("drill", self.tool_frame)

    # ------------------------------------------------------------------ hot path
    def update(
        self,
        t: float,
        q: ArrayLike,
        wrist: WrenchSample | None,
        drill: WrenchSample | None,
        *,
        R_T: ArrayLike | None = None,
    ) -> ForceEstimate:
        """Estimate at time ``t`` [s] from the newest samples and the configuration ``q``.

        Args:
            t: Controller time [s].
            q: Joint configuration (nq,).
            wrist: Newest wrist sample (or None); a sample seen before is not re-used.
            drill: Newest drill sample (or None).
            R_T: Tool rotation at ``q`` if the caller already has it (skips one
                forward-kinematics pass): a finite (3, 3) array (not checked for
                orthonormality).

        Raises:
            SensorFault: No valid tare.
            InputError: ``q`` is malformed or non-finite, ``R_T`` is given but not a
                finite (3, 3) array (``"R_T"``), or a sample is in another frame than
                the wrist-sensor / tool frame (``"wrist.frame"``).
        """
        if not self._tared:
            raise SensorFault("wrist", "no valid tare: call ForceEstimator.tare() with the robot still and unloaded")
        if R_T is None and self._kin is not None and self._in_record:
            return self._update_compiled(float(t), q, wrist, drill, self._kin)
        R = self._tool_rotation(q) if R_T is None else _checked_rotation(R_T)
        dtrack, wtrack = self._drill, self._wrist
        # a sample seen before is skipped here (the common case at 500 Hz over 200 Hz samples)
        kd = 0 if drill is None or drill is dtrack.received else dtrack.accept(drill, self.period_s)
        try:
            kw = 0 if wrist is None or wrist is wtrack.received else wtrack.accept(wrist, self.period_s)
        except InputError:  # a wrist sample in the wrong frame: the new drill sample still counts
            if kd and drill is not None:
                self._filter_raw(R, drill, None, kd, 0)
            raise
        tt = float(t)
        age_w = tt - wtrack.t
        age_d = tt - dtrack.t
        if self._kalman:
            fT = cast(SteadyStateKalman, self._fT)  # filter == "kalman"
            fH = cast(SteadyStateKalman, self._fH)
            sd = self._steps(fT, kd) if kd else 0
            sw = self._steps(fH, kw) if kw else 0
            xmax = self.max_extrapolation_s
            F_H = np.empty(6)
            F_T = np.empty(3)
            estimator_step(
                self._state,
                fT.X,
                fH.X,
                R,
                drill.wrench if kd and drill is not None else NO_SAMPLE,
                wrist.wrench if kw and wrist is not None else NO_SAMPLE,
                sd,
                sw,
                ((age_d if age_d < xmax else xmax) if age_d > 0.0 else 0.0) if fT.initialised else -1.0,
                ((age_w if age_w < xmax else xmax) if age_w > 0.0 else 0.0) if fH.initialised else -1.0,
                F_H,
                F_T,
            )
        else:
            self._filter_raw(R, drill, wrist, kd, kw)
            F_H = self._output(self._fH, age_w)
            F_T = self._output(self._fT, age_d)
        return ForceEstimate(tt, F_H, F_T, age_w, age_d, wtrack.seq, dtrack.seq, wtrack.status, dtrack.status)

    def _update_compiled(
        self,
        tt: float,
        q: ArrayLike,
        wrist: WrenchSample | None,
        drill: WrenchSample | None,
        kin: tuple[NDArray[np.float64], int, int],
    ) -> ForceEstimate:
        """:meth:`update` with the Kalman filters and the model's compiled kinematics: one :func:`estimator_tick` call.

        The same estimate, errors and bookkeeping as the general path: the samples are
        checked first and taken (:meth:`SampleTrack.commit`) only once the kernel accepted ``q``.
        """
        dtrack, wtrack = self._drill, self._wrist
        period = self.period_s
        # a sample seen before is skipped here (the common case at 500 Hz over 200 Hz samples)
        new_d = drill is not None and drill is not dtrack.received
        new_w = wrist is not None and wrist is not wtrack.received
        try:
            kd = dtrack.check(drill, period) if new_d and drill is not None else 0
        except InputError:
            self._tool_rotation(q)  # a malformed q is reported first, as on the general path
            raise
        try:
            kw = wtrack.check(wrist, period) if new_w and wrist is not None else 0
        except InputError:  # a wrist sample in the wrong frame: the new drill sample still counts
            R = self._tool_rotation(q)
            if new_d and drill is not None:
                dtrack.commit(drill, kd)
                if kd > 0:
                    self._filter_raw(R, drill, None, kd, 0)
            raise
        fT, fH = self._fT, self._fH
        gap = self.max_gap_s
        if kd > 0 and drill is not None:
            sd = -1 if kd * period > gap or not fT.initialised else kd
            age_d = tt - float(drill.t)
        else:
            sd, age_d = 0, tt - dtrack.t
        if kw > 0 and wrist is not None:
            sw = -1 if kw * period > gap or not fH.initialised else kw
            age_w = tt - float(wrist.t)
        else:
            sw, age_w = 0, tt - wtrack.t
        xmax = self.max_extrapolation_s
        F = np.empty(9)  # [F_H, F_T]: one output array, so one argument fewer to unbox
        qq = np.asarray(q, dtype=np.float64)
        tab, G, row = kin
        if qq.shape != (self.nq,) or not estimator_tick(
            self._state,
            qq,
            tab,
            G,
            row,
            drill.wrench if sd and drill is not None else NO_SAMPLE,
            wrist.wrench if sw and wrist is not None else NO_SAMPLE,
            sd,
            sw,
            ((age_d if age_d < xmax else xmax) if age_d > 0.0 else 0.0) if sd or fT.initialised else -1.0,
            ((age_w if age_w < xmax else xmax) if age_w > 0.0 else 0.0) if sw or fH.initialised else -1.0,
            F,
        ):
            self._tool_rotation(q)  # raises the InputError that names q's element
        if new_d and drill is not None:
            dtrack.commit(drill, kd)
            if sd:
                fT.initialised = True
        if new_w and wrist is not None:
            wtrack.commit(wrist, kw)
            if sw:
                fH.initialised = True
        return ForceEstimate(tt, F[:6], F[6:], age_w, age_d, wtrack.seq, dtrack.seq, wtrack.status, dtrack.status)

    def _tool_rotation(self, q: ArrayLike) -> NDArray[np.float64]:
        """The tool rotation at ``q``: the compiled kinematics, else the model; InputError naming ``q``."""
        if self._kin is None:
            qq = as_finite_vector("q", q, self.nq)
            return np.asarray(self.model.tool_pose(qq)[1], dtype=np.float64)
        qq = np.asarray(q, dtype=np.float64)
        tab, G, row = self._kin
        if qq.shape != (self.nq,) or not frame_pose_kernel(qq, tab, G, row, self._p_T, self._R_T):
            as_finite_vector("q", q, self.nq)  # raises the InputError that names the element
            raise InputError("q", "no tool pose for this configuration", value=qq.tolist())
        return self._R_T  # scratch, used within this call only

    def _steps(self, filt: Filter, k: int) -> int:
        """Kernel step code of a new sample k periods after the previous (0: none, -1: restart the filter)."""
        if not k:
            return 0
        if k * self.period_s > self.max_gap_s or not filt.initialised:
            filt.initialised = True  # estimator_step restarts it at the sample
            return -1
        return k

    def _filter_raw(
        self, R_T: NDArray[np.float64], drill: WrenchSample | None, wrist: WrenchSample | None, kd: int, kw: int
    ) -> None:
        """Raw estimates of the new samples (:func:`estimator_measure`) into the filters, one at a time."""
        if kd and drill is not None:
            estimator_measure(self._state, R_T, drill.wrench, NO_SAMPLE, True, False)
            self._feed(self._fT, self._state["F_T_raw_N"][0], kd)
        if kw and wrist is not None:
            estimator_measure(self._state, R_T, NO_SAMPLE, wrist.wrench, False, True)
            self._feed(self._fH, self._state["F_H_raw"][0], kw)

    def _feed(self, filt: Filter, z: NDArray[np.float64], steps: int) -> None:
        if steps * self.period_s > self.max_gap_s:
            filt.reset(z)
        else:
            filt.update(z, steps)

    def _output(self, filt: Filter, age: float) -> NDArray[np.float64]:
        if not filt.initialised:
            return np.zeros(filt.value.shape[0])
        return filt.extrapolate(min(max(age, 0.0), self.max_extrapolation_s))


def _rigid_offset(
    model: Any, sensor_frame: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(M, R_TS, s)``: the constant sensor-to-tip wrench map, rotation and offset (tool axes).

    Raises:
        ModelError: The sensor frame moves relative to the tool frame (checked at
            three seeded random configurations).
    """
    q0 = np.asarray(model.q_neutral, dtype=np.float64)
    p_S, R_S = (np.asarray(a) for a in model.frame_pose(q0, sensor_frame))
    p_T, R_T = (np.asarray(a) for a in model.tool_pose(q0))
    R_TS = R_T.T @ R_S
    s = R_T.T @ (p_S - p_T)
    lo, hi = np.asarray(model.q_lower), np.asarray(model.q_upper)
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = lo + (hi - lo) * rng.random(lo.shape)
        pS, RS = (np.asarray(a) for a in model.frame_pose(q, sensor_frame))
        pT, RT = (np.asarray(a) for a in model.tool_pose(q))
        if not (np.allclose(RT.T @ RS, R_TS, atol=1e-9) and np.allclose(RT.T @ (pS - pT), s, atol=1e-9)):
            raise ModelError(
                str(getattr(model, "source", type(model).__name__)),
                f"wrist sensor frame {sensor_frame!r} is not rigidly attached to the tool frame",
            )
    M = np.zeros((6, 6))
    M[:3, :3] = R_TS
    M[3:, 3:] = R_TS
    M[3:, :3] = _skew(s) @ R_TS
    return M, R_TS, s


def _hand_noise(M: NDArray[np.float64], wrist_noise_std: ArrayLike) -> NDArray[np.float64]:
    """Noise of F_H per axis for the Kalman design.

    ``sqrt(diag(M diag(r^2) M^T))`` at the tip in tool axes; the largest force
    and the largest torque value are used for all three axes of each, since the
    world axes rotate with the tool.
    """
    r = np.broadcast_to(np.asarray(wrist_noise_std, dtype=np.float64), (6,))
    std = np.sqrt(np.diag(M @ np.diag(r**2) @ M.T))
    return np.r_[np.full(3, std[:3].max()), np.full(3, std[3:].max())]


def _stack(name: str, samples: WrenchSample | Sequence[WrenchSample], max_std: float) -> NDArray[np.float64]:
    """The mean of the tare samples of one sensor; SensorFault for a missing, flagged or unsteady one."""
    seq = [samples] if isinstance(samples, WrenchSample) else list(samples)
    if not seq:
        raise SensorFault(name, "tare refused: no samples")
    for s in seq:
        if s is None or not isinstance(s, WrenchSample):
            raise SensorFault(name, "tare refused: missing sample")
        if s.status != STATUS_OK:
            raise SensorFault(name, "tare refused: sample flagged", s.status)
        if not np.isfinite(s.wrench).all():
            raise SensorFault(name, "tare refused: non-finite sample")
    arr = np.array([s.wrench for s in seq])
    spread = float(np.max(np.std(arr[:, :3], axis=0)))
    if spread > max_std:
        raise SensorFault(name, f"tare refused: load not steady (force std {spread:.3g} N > {max_std} N)")
    return np.asarray(arr.mean(axis=0))
