"""Estimate the tissue and hand forces from simulated wrist and drill sensors on the REMS."""

import math

import numpy as np

from forcectl.admittance import RobotModel
from forcectl.hal import ForceEstimator, SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
from forcectl.hal.wrench import WrenchModel

PHYSICS_DT = 1e-3  # s, the simulator's step (1 kHz)
CONTROL_EVERY = 2  # physics steps per control tick (500 Hz)
DURATION = 3.0  # s
TISSUE_FORCE = 1.0  # N, peak tool-tissue force along -z (world)
HAND_FORCE = np.array([0.8, 0.0, -1.5, 0.0, 0.0, 0.0])  # N, N*m: the surgeon's push at the tip


def main() -> None:
    model = RobotModel.rems()
    robot = SimulatedREMS(model, seed=0)
    wrist, drill = SimulatedWristSensor(seed=1), SimulatedDrillSensor(seed=2)
    truth = WrenchModel(model)  # what the sensors measure, from the true forces
    est = ForceEstimator(model, tool_mass=truth.tool.mass, tool_com=truth.tool.com)

    # tare: robot still, nobody holding the tool, 0.2 s of samples
    tare_w, tare_d = [], []
    for i in range(200):
        t = i * PHYSICS_DT
        q = robot.true_state.q
        w = wrist.set_truth(t, truth.wrist(q, np.zeros(6), np.zeros(3)))
        d = drill.set_truth(t, truth.drill(q, np.zeros(3)))
        if w is not None and (not tare_w or w is not tare_w[-1]):
            tare_w.append(w)
        if d is not None and (not tare_d or d is not tare_d[-1]):
            tare_d.append(d)
    est.tare(robot.true_state.q, tare_w[-20:], tare_d[-20:], dq=robot.true_state.dq)

    err_T, err_H = [], []
    for i in range(200, int(DURATION / PHYSICS_DT)):
        t = i * PHYSICS_DT
        robot.advance(PHYSICS_DT)
        q = robot.true_state.q
        F_T = np.array([0.0, 0.0, TISSUE_FORCE * math.sin(2 * math.pi * 1.0 * t) ** 2])
        wrist.set_truth(t, truth.wrist(q, HAND_FORCE, F_T))
        drill.set_truth(t, truth.drill(q, F_T))
        if i % CONTROL_EVERY == 0:
            state = robot.read_state()
            e = est.update(t, state.q, wrist.latest(), drill.latest())
            robot.command_velocity(np.r_[0.0, 0.0, 0.0, 0.2 * math.sin(t), 0.1], t)  # rotate the tool
            err_T.append(e.F_T - F_T)
            err_H.append(e.F_H - HAND_FORCE)
    rms_T = math.sqrt(np.mean(np.sum(np.square(err_T[100:]), axis=1)))
    rms_H = math.sqrt(np.mean(np.sum(np.square(np.asarray(err_H)[100:, :3]), axis=1)))
    f_T, f_H = est.filters
    freqs = np.linspace(0.5, 99.0, 2000)
    bw = freqs[np.argmax(np.abs(f_T.frequency_response(freqs)) < 1 / math.sqrt(2))]
    print(f"RMS |F_T error| {rms_T * 1e3:.1f} mN, RMS |F_H force error| {rms_H * 1e3:.1f} mN")
    print(f"F_T filter: steady-state gain {f_T.K[:, 0].round(3)}, -3 dB bandwidth {bw:.1f} Hz")
    print(f"sample ages: wrist {e.wrist_age_s * 1e3:.1f} ms, drill {e.drill_age_s * 1e3:.1f} ms; lost {est.n_lost}")


if __name__ == "__main__":
    main()
