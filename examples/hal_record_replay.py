"""Record a short simulated session to MCAP, then replay it through a low-pass estimator."""

import math
import tempfile
from pathlib import Path

import numpy as np

from forcectl.admittance import RobotModel
from forcectl.hal import (
    ForceEstimator,
    ReplayForceSensor,
    ReplayRobot,
    SimClock,
    SimulatedDrillSensor,
    SimulatedREMS,
    SimulatedWristSensor,
)
from forcectl.hal.replay import sample_columns
from forcectl.hal.wrench import WrenchModel
from forcectl.io import SessionRecorder, read_recording

PHYSICS_DT = 1e-3  # s
DURATION = 2.0  # s
TARE_TICK = 50  # control tick at which the estimator is tared (0.1 s)


def record(path: Path) -> None:
    model = RobotModel.rems()
    robot = SimulatedREMS(model, seed=0)
    wrist, drill = SimulatedWristSensor(seed=1, drop_rate=0.02), SimulatedDrillSensor(seed=2)
    truth = WrenchModel(model)
    est = ForceEstimator(model)
    with SessionRecorder(path, {"example": "hal_record_replay", "seed": 0}) as rec:
        for i in range(int(DURATION / PHYSICS_DT)):
            t = i * PHYSICS_DT
            q = robot.true_state.q
            F_T = np.array([0.0, 0.0, 0.8 * max(0.0, math.sin(3.0 * t))]) if t > 0.2 else np.zeros(3)  # N
            F_H = np.array([0.5, 0.0, -1.0, 0.0, 0.0, 0.0]) if t > 0.2 else np.zeros(6)  # N, N*m
            wrist.set_truth(t, truth.wrist(q, F_H, F_T))
            drill.set_truth(t, truth.drill(q, F_T))
            if i % 2 == 0:
                state = robot.read_state()
                tick = {"t": t, **sample_columns(state, wrist.latest(), drill.latest())}
                if i // 2 == TARE_TICK:
                    est.tare(state.q, wrist.latest(), drill.latest())
                if est.is_tared:
                    e = est.update(t, state.q, wrist.latest(), drill.latest())
                    tick.update(F_H=e.F_H, F_T=e.F_T, force_norm=e.force_norm)
                rec.write_tick(tick)
            robot.advance(PHYSICS_DT)


def replay(path: Path) -> None:
    recording = read_recording(path)
    clock = SimClock()
    robot = ReplayRobot(recording, clock=clock)
    wrist = ReplayForceSensor(recording, "wrist", clock=clock)
    drill = ReplayForceSensor(recording, "drill", clock=clock)
    est = ForceEstimator(robot.model, filter="lowpass", cutoff_hz=10.0)  # the "modified" pipeline
    diffs = []
    for i, t in enumerate(robot.recorded_times):
        clock.set(float(t))
        q = robot.read_state().q
        if i == TARE_TICK:
            est.tare(q, wrist.latest(), drill.latest())
        if est.is_tared:
            e = est.update(float(t), q, wrist.latest(), drill.latest())
            diffs.append(e.force_norm - recording.ticks["force_norm"].iloc[i])
    print(f"{len(recording.ticks)} ticks, metadata {recording.metadata}")
    print(f"low-pass 10 Hz vs recorded Kalman |F_T|: max difference {np.nanmax(np.abs(diffs)) * 1e3:.1f} mN")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "session.mcap"
        record(path)
        replay(path)


if __name__ == "__main__":
    main()
