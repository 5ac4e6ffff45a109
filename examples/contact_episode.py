"""A scripted contact episode on the REMS model: free motion, contact, and the gain decay past U."""

from __future__ import annotations

import numpy as np

from forcectl import RobotModel, SituationalAwareController

DT = 1.0 / 500.0  # control period [s]
DURATION = 3.0  # episode length [s]
HAND_FORCE = np.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0])  # surgeon pushes down with 2 N [N, N*m]
NERVE_DISTANCE = 1.0e-3  # drill tip 1 mm from the facial nerve (inside its 1.5 mm margin) [m]


def tissue_force(t: float) -> float:
    """Scripted |F_T| [N]: free until 0.2 s, ramps through C = 0.3 N and U = 0.8 N, holds 1.8 N."""
    return float(np.clip((t - 0.2) * 2.0, 0.0, 1.8))


def main() -> None:
    model = RobotModel.rems()
    ctl = SituationalAwareController(model, dt=DT)
    q = model.q_neutral.copy()
    ctl.engage(0.0, q)
    distances = np.array([NERVE_DISTANCE, 5e-3, 6e-3, 2e-3, 3e-3])  # table order [m]
    print(f"{'t [s]':>6} {'|F_T| [N]':>9} {'regime':>8} {'sigma':>6} {'tip speed [mm/s]':>16}")
    for k in range(int(DURATION / DT) + 1):
        t = k * DT
        F_T = np.array([0.0, 0.0, tissue_force(t)])
        res = ctl.step(t, q, HAND_FORCE, F_T, distances)
        v = model.jacobian(q)[:3] @ res.dq
        if k % 50 == 0:
            print(f"{t:6.3f} {res.force_norm:9.3f} {res.regime:>8} {res.sigma:6.3f} {np.linalg.norm(v) * 1e3:16.2f}")
        q = model.integrate(q, res.dq, DT)


if __name__ == "__main__":
    main()
