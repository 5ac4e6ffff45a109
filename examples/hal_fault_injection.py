"""Inject sensor faults into a simulated drill sensor and watch what the estimator reports."""

import math

import numpy as np

from forcectl.admittance import RobotModel
from forcectl.hal import Fault, FaultInjection, ForceEstimator, SimulatedDrillSensor, SimulatedWristSensor
from forcectl.hal.base import STATUS_GAUGE_ERROR, status_names
from forcectl.hal.wrench import WrenchModel

PHYSICS_DT = 1e-3  # s
FAULTS = FaultInjection(
    [
        Fault("dropout", start_s=0.100, duration_s=0.021),  # 21 ms burst of lost samples
        Fault("nan", start_s=0.200, element=2),  # one sample with a NaN in fz
        Fault("stuck", start_s=0.300, duration_s=0.015),  # frozen: same value and sequence number
        Fault("status", start_s=0.400, duration_s=0.010, status=STATUS_GAUGE_ERROR),
        Fault("spike", start_s=0.500, element=2, magnitude=100.0),  # N, saturates (range 10 N)
    ]
)


def main() -> None:
    model = RobotModel.rems()
    truth = WrenchModel(model)
    q = model.q_neutral
    wrist = SimulatedWristSensor(seed=1)
    drill = SimulatedDrillSensor(seed=2, faults=FAULTS)
    est = ForceEstimator(model)
    wrist.set_truth(0.0, truth.wrist(q, np.zeros(6), np.zeros(3)))
    drill.set_truth(0.0, np.zeros(6))
    wrist.set_truth(0.001, truth.wrist(q, np.zeros(6), np.zeros(3)))
    drill.set_truth(0.001, np.zeros(6))
    est.tare(q, wrist.latest(), drill.latest())
    last = None
    for i in range(2, 560):
        t = i * PHYSICS_DT
        F_T = np.array([0.0, 0.0, 0.5 + 0.2 * math.sin(10 * t)])  # N
        wrist.set_truth(t, truth.wrist(q, np.zeros(6), F_T))
        d = drill.set_truth(t, truth.drill(q, F_T))
        if i % 2:
            continue
        e = est.update(t, q, wrist.latest(), d)
        stale = e.drill_age_s > 2 * drill.period_s  # the safety layer's "hold" criterion (docs/guide/safety.md)
        state = (d.ok, d.status, stale)
        if state != last:  # print only the transitions
            print(
                f"t={t * 1e3:5.0f} ms  sample seq {d.seq:4d} ok={d.ok!s:5} status {status_names(d.status)!s:16}"
                f" estimator: seq {e.drill_seq:4d} age {e.drill_age_s * 1e3:4.1f} ms stale={stale!s:5}"
                f" |F_T| {e.force_norm:.3f} N"
            )
            last = state
    print(f"lost {est.n_lost}, rejected {est.n_rejected}; saturation latched: {drill.is_saturated}")
    drill.tare()
    print(f"after re-tare: saturation latched: {drill.is_saturated}")


if __name__ == "__main__":
    main()
