"""The session as it was composed before the ControlLoop: the reference the loop is tested and benchmarked against.

:func:`reference_session` runs the same simulated backends
(:class:`~forcectl.sim.backends.SimulatedSetup`) with the tick composed inline,
as ``run_session`` did before :class:`~forcectl.loop.ControlLoop` existed:
``sample -> ForceEstimator.update -> controller.step -> command_velocity ->
one flat recorded row``, the operator resetting ``fault_reset_s`` after a fault,
the twin not updated on stopped ticks, no recovery and no drill interlock. On a
session without stopped ticks the loop's recording must equal this one column
for column (``tests/sim/test_sim_loop_equivalence.py``); the session benchmark
times both in one run. Not part of the public API.
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

from ..errors import SafetyFault
from ..twin.anatomy import Anatomy
from .backends import CONTROL_RATE_HZ, PHYSICS_RATE_HZ, SENSOR_RATE_HZ, SimulatedSetup
from .plan import DrillingPlan
from .surgeons import surgeon_profile

__all__ = ["reference_session"]


def _vec(name: str, n: int) -> list[str]:
    return [f"{name}_{i}" for i in range(n)]


def _reference_setup(anatomy: Anatomy, surgeon: str, plan: DrillingPlan, seed: int) -> SimulatedSetup:
    """The simulated backends with ``run_session``'s defaults (no recovery)."""
    return SimulatedSetup(
        anatomy,
        surgeon_profile(surgeon),
        plan,
        assist=True,
        seed=seed,
        registration_error_rms=0.5e-3,
        burr_radius=1e-3,
        materials=None,
        removal_coefficient=1.5e-3,
        hardness_scale=1.0,
        region_time=12.0,
        backend=None,
        twin_refresh_hz=10.0,
        recovery=False,
    )


def _tare(s: SimulatedSetup) -> tuple[float, float]:
    """The 0.1 s tare (robot still, sensors sampled), then the engage; returns (start time, next sensor time) [s]."""
    robot, wrist, drill = s.robot, s.wrist, s.drill
    dt = 1.0 / PHYSICS_RATE_HZ
    sensor_period = 1.0 / SENSOR_RATE_HZ
    t = 0.0
    next_sensor = 0.0
    wrist_samples: list[Any] = []
    drill_samples: list[Any] = []
    for _ in range(100):
        t += dt
        robot.advance(dt)
        if t >= next_sensor - 1e-9:
            s.tip_step()
            s.sense(t)
            next_sensor += sensor_period
            ws, ds = wrist.latest(), drill.latest()
            if ws is not None and (not wrist_samples or ws is not wrist_samples[-1]):
                wrist_samples.append(ws)
            if ds is not None and (not drill_samples or ds is not drill_samples[-1]):
                drill_samples.append(ds)
    st = robot.true_state
    s.estimator.tare(st.q, wrist_samples[-8:], drill_samples[-8:], dq=st.dq)
    s.supervisor.mark_tared(wrist.name, st.dq)
    s.supervisor.mark_tared(drill.name, st.dq)
    s.controller.engage(t, robot.read_state().q)
    s.tip_step()
    return t, next_sensor


def _columns(nq: int, names: tuple[str, ...]) -> list[str]:
    """The recorded columns of the pre-loop session."""
    return (
        ["t", *_vec("q", nq), *_vec("dq", nq), *_vec("F_W", 6), *_vec("F_D", 6), *_vec("F_H", 6)]
        + [*_vec("F_T", 3), "force_norm", "sigma", "regime", "operating", "U", *(f"d_{n}" for n in names)]
        + ["contact", "drill_on", *(f"injury_{n}" for n in names), "fault", "operating_true", *_vec("F_T_true", 3)]
        + ["region"]
    )


def _operator(
    controller: Any, tick: Any, t: float, fault_since: float | None, fault_reset_s: float | None
) -> float | None:
    """The operator's reset ``fault_reset_s`` after a fault (retried while refused); returns the fault's start [s]."""
    if tick.fault is None:
        return None
    if fault_since is None:
        return t
    if fault_reset_s is not None and t - fault_since >= fault_reset_s - 1e-9:
        try:
            controller.reset()
            return None
        except SafetyFault:
            pass
    return fault_since


def reference_session(
    anatomy: Anatomy,
    surgeon: str,
    plan: DrillingPlan,
    *,
    seed: int = 0,
    duration: float = 1.0,
    recording: str | os.PathLike[str] | None = None,
    fault_reset_s: float | None = 0.5,
) -> tuple[int, float]:
    """Run the pre-loop composition of a session (defaults of ``run_session``); returns (ticks, wall seconds)."""
    from ..io.recording import SessionRecorder
    from .runner import session_anatomy

    anatomy = session_anatomy(anatomy, plan)  # the same cropped anatomy as run_session
    s = _reference_setup(anatomy, surgeon, plan, seed)
    robot, wrist, drill, hand, world = s.robot, s.wrist, s.drill, s.hand, s.world
    controller, estimator = s.controller, s.estimator
    names = anatomy.structures.names
    C = controller.gain_params.contact_threshold
    recorder = SessionRecorder(recording, {"reference": True}) if recording else None
    dt = 1.0 / PHYSICS_RATE_HZ
    per_control = int(round(PHYSICS_RATE_HZ / CONTROL_RATE_HZ))
    sensor_period = 1.0 / SENSOR_RATE_HZ
    t_start, next_sensor = _tare(s)
    cols = _columns(s.model.nq, names)
    zeros6 = [0.0] * 6
    fault_since: float | None = None
    n_ticks = 0
    wall0 = time.perf_counter()
    try:
        for k in range(1, int(round(duration * PHYSICS_RATE_HZ)) + 1):
            t = t_start + k * dt
            s.physics_step(t, dt)
            if t >= next_sensor - 1e-9:
                s.sense(t)
                next_sensor += sensor_period
            if k % per_control:
                continue
            js = robot.read_state()
            ws = wrist.sample(t)
            ds = drill.sample(t)
            est = estimator.update(t, js.q, ws, ds)
            tick = controller.step(t, js.q, est.F_H, est.F_T, samples={wrist.name: ws, drill.name: ds})
            robot.command_velocity(tick.dq, t)
            op_true = s.operating_true(tick.force_norm)
            n_ticks += 1
            fault_since = _operator(controller, tick, t, fault_since, fault_reset_s)
            if recorder is None:
                continue
            row: list[Any] = [t, *js.q.tolist(), *tick.dq.tolist()]
            row += ws.wrench.tolist() if ws is not None else zeros6
            row += ds.wrench.tolist() if ds is not None else zeros6
            row += [*est.F_H.tolist(), *est.F_T.tolist()]
            row += [tick.force_norm, tick.sigma, tick.regime, tick.operating or "", tick.U, *tick.distances.tolist()]
            row += [bool(tick.force_norm > C), hand.drill_on, *world.injury_counts.tolist()]
            row.append("" if tick.fault is None else f"{tick.fault.signal}: {tick.fault.reason}")
            row += [op_true, *s.F_T_b.tolist(), hand.region]
            if recorder.n_ticks:
                recorder.write_flat(row)
            else:
                recorder.write_tick(dict(zip(cols, row, strict=True)))
    finally:
        if recorder is not None:
            recorder.close()
    return n_ticks, (time.perf_counter() - wall0) if n_ticks else math.nan
