"""The multi-rate closed loop: a whole simulated drilling session, in simulated time.

Rates (all on one simulated clock, ``t_k = k / 1000`` s):

* physics, 1 kHz: ``SimulatedREMS.advance`` (actuator lag, hardware limits),
  then tool-tip pose, the surgeon's hand wrench and :class:`~forcectl.sim.world.DrillingWorld`
  (true contact force, erosion, injury) in one compiled call (:mod:`forcectl.sim.physics`);
* sensors, 200 Hz: the true wrist wrench (hand + drill weight + tissue reaction,
  :class:`~forcectl.hal.wrench.WrenchModel`) and drill force are fed to the simulated
  sensors (noise, bias, quantisation, 1 ms latency);
* control, 500 Hz: the :class:`~forcectl.loop.ControlLoop`'s tick (encoders ->
  :class:`~forcectl.hal.estimation.ForceEstimator` ->
  :class:`~forcectl.controller.SituationalAwareController`: digital twin, gains,
  admittance QP, safety -> ``robot.command_velocity``), the same tick as on
  hardware; one recorded row per tick.

The simulated backends around the loop are :class:`~forcectl.sim.backends.SimulatedSetup`.
The drill is interlocked: in the fault state the burr stops. After a force
fault the simulated surgeon withdraws the tool (the recovery mode of
:mod:`forcectl.safety.recovery` admits only that) and then resets.

Frames: the world and the surgeon work in the patient frame (the anatomy's);
the robot, the estimator and the controller in the robot base frame. The
anatomy is placed under the REMS tool tip: the rotation maps the plan's
approach direction onto the base +z axis (the tool points down, -z) and the
translation puts the first region's entry point (``burr_radius + 2 mm`` above
the bone surface) at the neutral tool-tip position; for the phantom (approach
+z) this is a pure translation. The twin sees the anatomy through
``registration_error_rms`` of registration error (a rigid perturbation of the
true transform, drawn from the seed); ``operating_true`` in the recording is
the operating structure from the true geometry: static fields of the true
anatomy for the critical structures (never drilled) and the world's contact
for the bone structures, classified with the controller's rule.

Determinism: every random stream (surgeon, sensors, encoders, registration,
bone porosity) is spawned from ``seed``; the two conditions of a pair consume
them identically, so they differ only by the controller.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..hal.base import Clock
from ..twin.anatomy import Anatomy
from .backends import (
    CONTROL_RATE_HZ,
    PHYSICS_RATE_HZ,
    SENSOR_RATE_HZ,
    SimulatedSetup,
    derived_data,
    placement,
)
from .coverage import removed_near, structure_bands
from .operator import FaultTally, SessionOperator
from .pacing import RateLimiter, SessionClock, TickStats
from .plan import DrillingPlan
from .session_setup import (
    anatomy_and_plan,
    checked_inputs,
    session_metadata,
    session_recorder,
    simulated_setup,
)
from .session_setup import session_anatomy as session_anatomy  # importable from here, as before
from .surgeons import SurgeonProfile
from .world import Material

if TYPE_CHECKING:
    from ..loop import ControlLoop

__all__ = ["RateLimiter", "SessionResult", "TickStats", "placement", "run_session"]

TARE_TIME_S = 0.1  # robot still, nobody holding the tool: sensor biases are taken


@dataclass(frozen=True)
class SessionResult:
    """Summary of one simulated session (the recording holds every tick).

    Attributes:
        surgeon: Profile name.
        assist: True when the situational-aware controller ran (else sigma = 1).
        seed: Session seed.
        duration_s: Simulated duration [s] (after the tare).
        n_ticks: Control ticks run (= recorded rows when recording).
        recording: Path of the recording, or None.
        wall_time_s: Wall-clock time of the loop [s].
        realtime_factor: duration_s / wall_time_s.
        injury_voxels: True injured voxels per critical structure (the world's count).
        removed_volume_mm3: True removed bone per structure [mm^3].
        faults: Latched safety faults (episodes) during the session.
        fault_ticks: Control ticks spent stopped by a latched fault.
        T_base_from_patient: True placement of the anatomy (4 x 4).
        registration: ``T_patient_from_base`` the twin used (with error).
        registration_error_rms_m: Requested RMS registration error [m].
        mean_sigma: Mean gain over the ticks.
        timings_s: Wall-clock seconds per part ("physics": the robot's steps, the tool tip,
            the surgeon's hand and the world, one compiled call per control period or sensor
            sample; "sensors"; "loop": the ControlLoop's ticks with estimation, controller,
            ground truth and recording).
        controller_timings_s: Controller time per part ("safety", "twin", "gains", "solver", "total").
        tick_stats: Rate-limiter statistics in real-time mode, else None.
        recovery_ticks: Control ticks spent in the recovery mode (withdrawal admitted).
        removed_near_mm3: True bone removed within each critical structure's margin [mm^3]
            (:func:`forcectl.sim.coverage.removed_near`).
    """

    surgeon: str
    assist: bool
    seed: int
    duration_s: float
    n_ticks: int
    recording: Path | None
    wall_time_s: float
    realtime_factor: float
    injury_voxels: dict[str, int]
    removed_volume_mm3: dict[str, float]
    faults: int
    fault_ticks: int
    T_base_from_patient: NDArray[np.float64]
    registration: NDArray[np.float64]
    registration_error_rms_m: float
    mean_sigma: float
    timings_s: dict[str, float] = field(default_factory=dict)
    controller_timings_s: dict[str, float] = field(default_factory=dict)
    tick_stats: TickStats | None = None
    recovery_ticks: int = 0
    removed_near_mm3: dict[str, float] = field(default_factory=dict)


def _progress_enabled(progress: bool | None, duration: float) -> bool:
    if progress is not None:
        return bool(progress)
    try:
        return duration >= 10.0 and sys.stderr.isatty()
    except (AttributeError, ValueError):
        return False


def run_session(
    anatomy: Anatomy | None = None,
    surgeon: str | SurgeonProfile = "novice",
    assist: bool = True,
    seed: int = 0,
    duration: float = 60.0,
    *,
    recording: str | os.PathLike[str] | None = None,
    registration_error_rms: float = 0.5e-3,
    burr_radius: float = 1e-3,
    materials: dict[str, Material] | None = None,
    removal_coefficient: float = 1.5e-3,
    hardness_scale: float = 1.0,
    force_bound_scale: float = 1.0,
    plan: DrillingPlan | None = None,
    region_time: float = 12.0,
    deep_share: float = 0.0,
    backend: str | None = None,
    twin_refresh_hz: float = 10.0,
    realtime: bool = False,
    clock: Clock | None = None,
    progress: bool | None = None,
    fault_reset_s: float | None = 0.5,
    metadata: dict[str, Any] | None = None,
    recovery: bool = True,
    scene: bool = False,
    fixtures: bool | None = None,
    subscribers: Sequence[Any] = (),
) -> SessionResult:
    """Run one simulated drilling session and (optionally) record every control tick.

    Args:
        anatomy: The true anatomy; None builds ``temporal_bone_phantom()`` (seed 0).
        surgeon: A profile name of :data:`~forcectl.sim.surgeons.PROFILES` or a :class:`SurgeonProfile`.
        assist: True runs the situational-aware controller; False holds sigma at 1.
        seed: Seed of every random stream of the session.
        duration: Simulated time [s] after the 0.1 s tare.
        recording: MCAP path for the recording (one row per control tick), or None.
        registration_error_rms: RMS registration error of the twin [m] (0: exact).
        burr_radius: Burr radius [m] (world, twin and plan).
        materials: World materials per structure (default :func:`default_materials`).
        removal_coefficient: Preston coefficient k of the world [m/(N*s)].
        hardness_scale: Multiplies every bone hardness of the default materials
            (sensitivity studies; ignored when ``materials`` is given).
        force_bound_scale: Multiplies the surgeon's hand-force bound (sensitivity studies).
        plan: Drilling plan (default :meth:`DrillingPlan.from_anatomy`).
        region_time: Time the surgeon spends on each plan region [s].
        deep_share: Share of a critical region's time the surgeon keeps for its deepest level
            (skeletonising; :class:`~forcectl.sim.surgeons.SimulatedSurgeon`). Default 0: the
            plan's order whatever the time; the study over anatomies uses
            :data:`~forcectl.study.anatomies.DEEP_SHARE`.
        backend: QP backend of the admittance solver (None: its default).
        twin_refresh_hz: Bone-field refresh rate of the controller's digital twin [Hz].
            Default 10 (the DigitalTwin's own default is 50; the published JHU twin
            ran at 28). Bone contact is decided from the burr footprint exactly on
            every tick and the critical-structure fields never change, so the
            operating structure does not depend on this rate; only the reported
            distance to bone away from contact lags the removal by at most one
            period. Each refresh runs the band-limited kernel over the drilled region,
            so a session's refresh cost grows with this rate (figures: the benchmarks
            page of the documentation).
        realtime: Pace the control ticks on ``clock`` with a :class:`RateLimiter`
            (hardware-in-the-loop style); default False (as fast as possible). Each tick
            is also timed for the safety layer's deadline monitor (longer than 2 periods:
            a miss; 5 in a row latch a "deadline" fault).
        clock: Clock for the real-time mode (default ``WallClock``).
        progress: Show progress on stderr: a bar with the time left on a terminal, a
            line per 10 % otherwise (None: the bar only, on a terminal, for runs >= 10 s).
        fault_reset_s: After a latched safety fault the simulated operator resets the
            controller this long after the stop [s] (retrying each tick while the
            cause persists); None leaves the robot stopped for the rest of the session.
            After a force fault with ``recovery`` the surgeon first withdraws the tool
            and resets once the tissue force is below the contact threshold (or after
            :data:`~forcectl.sim.operator.WITHDRAW_MAX_S` of withdrawing).
        metadata: Extra metadata stored in the recording.
        recovery: Enable the fault-recovery mode (withdrawal only after a force fault);
            False keeps the robot stopped until the reset.
        scene: Also write the anatomy surfaces to the recording (Foxglove 3D panel; needs scikit-image).
        fixtures: Virtual fixtures of the controller (None: its default, on with the
            twin; False off; see :mod:`forcectl.admittance.fixtures`).
        subscribers: Loop subscribers (:class:`~forcectl.subscribers.Subscriber`, e.g. the live view's
            :class:`~forcectl.view.app.ViewSubscriber`), each on its own bounded queue; one with an
            ``on_metadata(dict)`` method gets the session metadata (registration, burr) first.
    """
    duration, fault_reset_s, registration_error_rms, profile, hardness_scale = checked_inputs(
        duration, fault_reset_s, registration_error_rms, surgeon, force_bound_scale, hardness_scale
    )
    anatomy, plan = anatomy_and_plan(anatomy, plan, burr_radius)
    settings = dict(  # the run's own settings, by metadata key
        assist=bool(assist),
        seed=int(seed),
        duration_s=duration,
        registration_error_rms_m=registration_error_rms,
        burr_radius_m=burr_radius,
        removal_coefficient=removal_coefficient,
        hardness_scale=hardness_scale,
        force_bound_scale=force_bound_scale,
        region_time_s=region_time,
        deep_share=deep_share,
        twin_refresh_hz=twin_refresh_hz,
        fault_reset_s=fault_reset_s,
        recovery=bool(recovery),
    )
    setup = simulated_setup(anatomy, profile, plan, settings, materials, backend, fixtures)
    initial_fraction = setup.world.remaining_fraction()  # for the bone removed near each structure
    recorder = None
    if recording is not None:
        meta = session_metadata(setup, anatomy, plan, profile, settings) | (metadata or {})
        recorder = session_recorder(recording, meta, setup, anatomy, burr_radius, scene, realtime)
    stats = _run_loop(setup, recorder, subscribers, realtime, clock, progress, profile, settings)
    return _result(
        setup, anatomy, profile, stats, initial_fraction, recording, registration_error_rms, assist, seed, duration
    )


def _run_loop(
    setup: SimulatedSetup,
    recorder: Any,
    subscribers: Sequence[Any],
    realtime: bool,
    clock: Clock | None,
    progress: bool | None,
    profile: SurgeonProfile,
    settings: Mapping[str, Any],
) -> _DriveStats:
    """The session's loop: built, tared and engaged, driven for the duration, then closed with the recorder.

    Args:
        setup: The simulated backends.
        recorder: The session's recorder, or None; closed at the end (also on an error).
        subscribers: Loop subscribers.
        realtime: Pace the ticks on ``clock`` (default ``WallClock``).
        clock: Clock for the real-time mode, or None.
        progress: Show progress on stderr (see :func:`run_session`).
        profile: The surgeon's profile (the progress label).
        settings: The run's own settings by metadata key (``assist``, ``seed``, ``duration_s``,
            ``fault_reset_s`` [s], ``burr_radius_m`` [m] are read).

    Returns:
        The loop's statistics.
    """
    from ..hal import WallClock

    sim_clock = SessionClock()
    rt_clock = (clock if clock is not None else WallClock()) if realtime else None
    loop = _session_loop(setup, sim_clock, rt_clock, recorder, subscribers, settings["burr_radius_m"])
    try:
        t_start = _tare_and_engage(setup, loop, sim_clock)
        return _drive(
            setup,
            loop,
            sim_clock,
            rt_clock,
            t_start,
            settings["duration_s"],
            settings["fault_reset_s"],
            progress,
            profile,
            settings["assist"],
            settings["seed"],
        )
    finally:
        loop.close()
        if recorder is not None:
            recorder.close()


def _session_loop(
    setup: SimulatedSetup,
    sim_clock: SessionClock,
    rt_clock: Clock | None,
    recorder: Any,
    subscribers: Sequence[Any],
    burr_radius: float,
) -> ControlLoop:
    """The session's :class:`~forcectl.loop.ControlLoop` around the simulated backends, its subscribers attached."""
    from ..loop import ControlLoop

    loop = ControlLoop(
        setup.controller,
        setup.robot,
        setup.wrist,
        setup.drill,
        estimator=setup.estimator,
        clock=sim_clock,
        timer=rt_clock,
        recorder=recorder,
        extras=setup,
        drill_switch=setup,
        time_ticks=rt_clock is not None,  # on the SimClock alone a tick takes no time: nothing to time
    )
    for sub in subscribers:
        on_metadata = getattr(sub, "on_metadata", None)
        if on_metadata is not None:
            on_metadata({"T_base_from_patient": setup.T_bp.tolist(), "burr_radius_m": burr_radius})
        loop.subscribe(sub, queue_size=1024)
    return loop


def _result(
    setup: SimulatedSetup,
    anatomy: Anatomy,
    profile: SurgeonProfile,
    stats: _DriveStats,
    initial_fraction: NDArray[np.float64],
    recording: str | os.PathLike[str] | None,
    registration_error_rms: float,
    assist: bool,
    seed: int,
    duration: float,
) -> SessionResult:
    """The :class:`SessionResult` of a finished session."""
    ws_state = setup.world.state()
    bands = derived_data(anatomy, ("bands",), lambda: structure_bands(anatomy))
    near = removed_near(
        initial_fraction, setup.world.remaining_fraction(), bands, float(abs(np.linalg.det(anatomy.affine[:3, :3])))
    )
    crit = [st.name for st in anatomy.structures if st.is_critical]
    return SessionResult(
        surgeon=profile.name,
        assist=bool(assist),
        seed=int(seed),
        duration_s=duration,
        n_ticks=stats.n_ticks,
        recording=Path(recording) if recording is not None else None,
        wall_time_s=stats.wall_s,
        realtime_factor=duration / stats.wall_s if stats.wall_s > 0 else math.inf,
        injury_voxels={n: ws_state.injury_voxels[n] for n in crit},
        removed_volume_mm3=dict(ws_state.removed_volume_mm3),
        faults=stats.faults.faults,
        fault_ticks=stats.faults.fault_ticks,
        T_base_from_patient=setup.T_bp,
        registration=np.asarray(setup.T_twin),
        registration_error_rms_m=registration_error_rms,
        mean_sigma=stats.sigma_sum / stats.n_ticks if stats.n_ticks else math.nan,
        timings_s=stats.timings,
        controller_timings_s=stats.controller_timings,
        tick_stats=stats.limiter.stats() if stats.limiter is not None else None,
        recovery_ticks=stats.faults.recovery_ticks,
        removed_near_mm3=near,
    )


def _tare_and_engage(setup: SimulatedSetup, loop: ControlLoop, sim_clock: SessionClock) -> float:
    """The tare (robot still, tool in air, nobody holding it), then engage; returns the start time [s]."""
    dt = 1.0 / PHYSICS_RATE_HZ
    sensor_period = 1.0 / SENSOR_RATE_HZ
    robot, wrist, drill = setup.robot, setup.wrist, setup.drill
    t = 0.0
    next_sensor = 0.0
    wrist_samples: list[Any] = []
    drill_samples: list[Any] = []
    for _ in range(int(round(TARE_TIME_S * PHYSICS_RATE_HZ))):
        t += dt
        robot.advance(dt)
        if t >= next_sensor - 1e-9:
            setup.tip_step()
            setup.sense(t)  # F_H_b and F_T_b are zero: nobody holds the tool, nothing touched
            next_sensor += sensor_period
            ws, ds = wrist.latest(), drill.latest()
            if ws is not None and (not wrist_samples or ws is not wrist_samples[-1]):
                wrist_samples.append(ws)
            if ds is not None and (not drill_samples or ds is not drill_samples[-1]):
                drill_samples.append(ds)
    sim_clock.set(t)
    loop.tare(wrist_samples[-8:], drill_samples[-8:], state=robot.true_state)
    loop.engage()
    setup.next_sensor = next_sensor
    return t


@dataclass
class _DriveStats:
    n_ticks: int = 0
    faults: FaultTally = field(default_factory=FaultTally)
    sigma_sum: float = 0.0
    wall_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    controller_timings: dict[str, float] = field(default_factory=dict)
    limiter: RateLimiter | None = None


def _drive(
    setup: SimulatedSetup,
    loop: ControlLoop,
    sim_clock: SessionClock,
    rt_clock: Clock | None,
    t_start: float,
    duration: float,
    fault_reset_s: float | None,
    progress: bool | None,
    profile: SurgeonProfile,
    assist: bool,
    seed: int,
) -> _DriveStats:
    """The session: physics at 1 kHz, sensor truth at 200 Hz, the loop's tick at 500 Hz."""
    st = _DriveStats()
    op = SessionOperator(setup, loop, fault_reset_s, st.faults)
    dt = 1.0 / PHYSICS_RATE_HZ
    per_control = int(round(PHYSICS_RATE_HZ / CONTROL_RATE_HZ))
    sensor_period = 1.0 / SENSOR_RATE_HZ
    next_sensor = setup.next_sensor
    n_steps = int(round(duration * PHYSICS_RATE_HZ))
    limiter = st.limiter = RateLimiter(CONTROL_RATE_HZ, rt_clock) if rt_clock is not None else None
    bar = None
    if _progress_enabled(progress, duration):
        from .._progress import ProgressReport

        label = f"{profile.name} {'with' if assist else 'w/o'} s{seed}"
        bar = ProgressReport(label, n_steps, show=True, scale=1.0 / PHYSICS_RATE_HZ, unit="s").__enter__()
    pc = time.perf_counter
    wrist, drill = setup.wrist, setup.drill
    setup.tip_step()
    tm_sensors = tm_loop = 0.0
    ctl_timing = st.controller_timings
    tick_timings: list[Mapping[str, float]] = []
    wall0 = pc()
    k = 0
    try:
        while k < n_steps:
            # -- physics (1 kHz) up to the next control tick in one compiled call; the sensor truth (200 Hz) --
            k_tick = min(n_steps, k - k % per_control + per_control)
            while k < k_tick:
                k, next_sensor, sensor_t = setup.physics_steps(t_start, k, k_tick, dt, next_sensor, sensor_period)
                if sensor_t is not None:  # the sample's truth was taken at its step: the sensors measure it
                    c1 = pc()
                    setup.feed_sensors(sensor_t)
                    tm_sensors += pc() - c1
            if k % per_control:
                continue
            t = t_start + k * dt
            # -- control tick (500 Hz): the samples due by t are delivered, then the loop's tick --
            if limiter is not None:
                limiter.wait()
            c3 = pc()
            sim_clock.t = t
            wrist.sample(t)
            drill.sample(t)
            tick = loop.tick()
            tm_loop += pc() - c3
            res = tick.result
            tick_timings.append(res.timings)  # summed once at the end (SessionResult.controller_timings_s)
            st.n_ticks += 1
            st.sigma_sum += res.sigma
            if res.fault is not None or op.since is not None:  # a fault, or the tick after one
                op.after_tick(t, tick)
            if bar is not None and st.n_ticks % 500 == 0:
                bar.advance(k - bar.done)
    finally:
        if bar is not None:
            bar.__exit__()
    st.wall_s = pc() - wall0
    for timings in tick_timings:
        for key, val in timings.items():
            ctl_timing[key] = ctl_timing.get(key, 0.0) + val
    robot_s, physics_s = setup.timings
    st.timings = {"physics": robot_s + physics_s, "sensors": tm_sensors, "loop": tm_loop}
    return st
