"""Push the REMS-like robot's drill with a constant hand force and watch the joint limits take over."""

from __future__ import annotations

import numpy as np

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.config import AdmittanceParams

DT = 0.002  # control period [s] (500 Hz)
DURATION = 4.0  # simulated time [s]
SIGMA = 1.0  # admittance gain of the schedule (dimensionless; 1.0 = plain admittance)
HAND_WRENCH = np.array([3.0, 0.0, -1.0, 0.0, 0.0, 0.0])  # F_H at the tip, world axes [N, N, N, N*m, N*m, N*m]
TRANSLATIONAL_GAIN = 0.005  # G for forces [m/(s*N)]: 3 N -> 15 mm/s
ROTATIONAL_GAIN = 0.1  # G for torques [rad/(s*N*m)]
PRINT_EVERY = 0.25  # table row period [s]


def main() -> None:
    model = RobotModel.rems()
    solver = AdmittanceSolver(model, AdmittanceParams(TRANSLATIONAL_GAIN, ROTATIONAL_GAIN))
    q = np.array(model.q_neutral)
    print(f"{'t [s]':>6} {'tip x [mm]':>11} {'tip z [mm]':>11} {'v_x [mm/s]':>11} {'x_stage [mm]':>13} {'active':>8}")
    steps = round(DURATION / DT)
    every = round(PRINT_EVERY / DT)
    for k in range(steps + 1):
        res = solver.solve_result(q, HAND_WRENCH, SIGMA, DT)
        if k % every == 0:
            p, _R, J = model.tip_and_jacobian(q)
            v = J @ res.dq
            active = np.isclose(res.dq, res.upper) | np.isclose(res.dq, res.lower)
            names = ",".join(n for n, a in zip(model.joint_names, active, strict=True) if a and res.dq.any()) or "-"
            print(
                f"{k * DT:6.2f} {p[0] * 1e3:11.2f} {p[2] * 1e3:11.2f} {v[0] * 1e3:11.2f} {q[0] * 1e3:13.2f} {names:>8}"
            )
        q = model.integrate(q, res.dq, DT)
    print(f"x stage stopped at {q[0] * 1e3:.3f} mm (limit {model.q_upper[0] * 1e3:.1f} mm)")


if __name__ == "__main__":
    main()
