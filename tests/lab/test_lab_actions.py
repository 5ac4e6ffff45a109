"""forcectl run on a SimClock: the simulated surgeon's withdrawal and reset after a force fault; re-tare, sensor reset."""

import time

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.hal import SimClock, SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
from forcectl.lab.actions import MaintenanceActions
from forcectl.lab.hand import SimulatedOperator
from forcectl.loop import ControlLoop
from forcectl.safety import SafetySupervisor
from forcectl.safety.injection import _SampleForces
from forcectl.safety.recovery import RecoveryMode

DT = 1 / 500
DIST = np.array([3e-3, 4e-3, 5e-3, -1e-4, 1e-3])
STIFFNESS = 6e3  # tissue force per penetration [N/m]: 1 mm gives 6 N, above the 5 N hard limit


class ResettableDrill(SimulatedDrillSensor):
    """A drill sensor with a reset() (like a Net F/T box), counting its calls."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.resets = 0

    def reset(self):
        time.sleep(0.01)  # the box answering
        self.resets += 1


class Bench:
    """A twin-less loop with the recovery mode; the burr 1 mm deep in tissue along -z (the force pushes it out, +z)."""

    def __init__(self, drill_cls=SimulatedDrillSensor, depth=1e-3):
        self.model = model = RobotModel.rems()
        self.wrist = SimulatedWristSensor(seed=0)
        self.drill = drill_cls(seed=1)
        self.robot = SimulatedREMS(model, seed=0)
        sup = SafetySupervisor.for_model(
            model,
            None,
            DT,
            sensors=("wrist", "drill"),
            calibrated_ranges={"wrist": self.wrist.calibrated_range, "drill": self.drill.calibrated_range},
            n_structures=5,
        )
        ctl = SituationalAwareController(model, safety=sup, dt=DT, recovery=RecoveryMode())
        self.clock = SimClock(0.0)
        self.loop = ControlLoop(
            ctl,
            self.robot,
            self.wrist,
            self.drill,
            estimator=_SampleForces(self.wrist, self.drill),
            clock=self.clock,
            distances=DIST,
        )
        self.operator = SimulatedOperator(grab_s=0.0, fault_reset_s=0.5)
        self.actions = MaintenanceActions(
            self.loop, {"wrist": self.wrist, "drill": self.drill}, tare_s=0.05, timeout_s=1
        )
        self.depth0 = depth
        self.z0 = None
        self.t_phys = 0.0
        self.ticks = []

    def tip_z(self):
        tip, _ = self.model.tool_pose(self.robot.true_q)
        return float(np.asarray(tip)[2])

    def physics_to(self, t, contact=True):
        while self.t_phys < t - 1e-12:
            self.t_phys = min(self.t_phys + 1e-3, t)
            self.robot.advance(1e-3)
            depth = self.depth0 - (self.tip_z() - self.z0)  # moving +z pulls the burr out
            fz = STIFFNESS * max(depth, 0.0) if contact else 0.0
            pull = 2.0 if self.operator.withdrawing else 0.0  # the hand pulls along +z while withdrawing
            self.wrist.set_truth(self.t_phys, np.r_[0, 0, pull, 0, 0, 0])
            self.drill.set_truth(self.t_phys, np.r_[0, 0, fz, 0, 0, 0])

    def start(self, contact=True):
        self.z0 = self.tip_z()
        self.physics_to(0.05, contact=False)
        self.clock.set(0.05)
        self.loop.tare([], [], state=self.robot.true_state)
        self.operator.deadman(0.05)
        self.loop.engage()

    def run(self, seconds, contact=True, until=None):
        t_end = self.clock.now() + seconds
        while self.clock.now() < t_end - 1e-12:
            t = self.clock.now() + DT
            self.clock.set(t)
            self.physics_to(t, contact)
            tick = self.loop.tick()
            self.operator.after_tick(self.loop, tick)
            self.actions.step(tick)
            self.ticks.append(tick)
            if until is not None and until(tick):
                return tick
        return None


def test_the_simulated_surgeon_withdraws_after_a_force_fault_and_resets():
    b = Bench()
    b.start()
    b.run(4.0)
    faults = [k for k in b.ticks if k.fault is not None]
    assert faults and faults[0].fault.signal == "F_T"  # latched by the hard limit, the burr loaded in tissue
    assert b.operator.faults >= 1 and b.operator.resets >= 1
    recovering = [k for k in b.ticks if k.recovery]
    assert recovering and max(float(np.abs(k.dq).max()) for k in recovering) > 0  # withdrawal admitted
    assert b.tip_z() > b.z0 + 0.5e-3  # pulled out along the tissue force
    last = b.ticks[-1]
    assert last.fault is None and last.engaged and not b.operator.withdrawing  # reset; assistance resumed
    first_fault = b.ticks.index(faults[0])
    cleared = next(k for k in b.ticks[first_fault:] if k.fault is None)
    assert cleared.t - faults[0].t >= 0.5 - 1e-9  # the surgeon's wait before the reset
    assert cleared.force_norm < b.loop.safety.force_limit


def test_without_recovery_applying_the_surgeon_only_resets():
    b = Bench()
    b.start()
    b.loop.controller.safety.trip("wrist", "an outside fault", t=b.clock.now())
    b.run(1.0, contact=False)
    assert b.operator.faults == 1 and not any(k.recovery for k in b.ticks)
    assert b.ticks[-1].fault is None  # reset after the wait, no withdrawal (a fault recovery does not handle)


class Events:
    """A subscriber keeping the events (read after ``unsubscribe``: every queued item delivered)."""

    def __init__(self):
        self.items = []

    def on_tick(self, tick):
        pass

    def on_event(self, event):
        self.items.append(event)


def test_retare_is_refused_while_engaged_and_done_when_still():
    b = Bench(depth=-1e-3)  # out of contact
    ev = Events()
    sub = b.loop.subscribe(ev)
    b.start(contact=False)
    b.run(0.1, contact=False)
    b.actions.request_tare()
    b.run(0.05, contact=False)
    assert not b.actions.busy  # refused at once
    b.loop.disengage()
    b.run(0.5, contact=False)  # the robot comes to rest
    b.actions.request_tare()
    b.run(0.01, contact=False)
    assert b.actions.busy  # collecting samples
    assert b.run(1.0, contact=False, until=lambda k: not b.actions.busy) is not None
    b.loop.unsubscribe(sub)
    kinds = [e.kind for e in ev.items]
    refused = [e for e in ev.items if e.kind == "tare_refused"]
    assert len(refused) == 1 and "engaged" in refused[0].detail
    assert kinds.count("tare") == 2 and kinds.index("tare_refused") < len(kinds) - 1 - kinds[::-1].index("tare")
    b.loop.engage()  # the new tare allows the engage


def test_sensor_reset_needs_a_reset_and_stillness_and_is_followed_by_a_tare():
    b = Bench(drill_cls=ResettableDrill, depth=-1e-3)
    ev = Events()
    sub = b.loop.subscribe(ev)
    b.start(contact=False)
    b.actions.request_sensor_reset("drill")
    b.run(0.02, contact=False)
    b.actions.request_sensor_reset("wrist")  # a simulated wrist sensor has no reset()
    b.run(0.02, contact=False)
    b.loop.disengage()
    b.run(0.5, contact=False)
    b.actions.request_sensor_reset()  # every sensor that has a reset: the drill
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end:
        b.run(0.02, contact=False)
        if b.drill.resets == 1 and not b.actions.busy:
            break
    b.run(0.2, contact=False)
    b.loop.unsubscribe(sub)
    details = [(e.kind, e.detail) for e in ev.items if e.kind.startswith("sensor_reset")]
    assert details[0][0] == "sensor_reset_refused" and "engaged" in details[0][1]
    assert details[1][0] == "sensor_reset_refused" and "no reset()" in details[1][1]
    assert details[2][0] == "sensor_reset" and b.drill.resets == 1
    kinds = [e.kind for e in ev.items]
    assert kinds.count("tare") == 2 and kinds.index("sensor_reset") < len(kinds) - 1 - kinds[::-1].index("tare")


@pytest.mark.parametrize("role", ["elbow"])
def test_sensor_reset_of_an_unknown_role_is_refused(role):
    b = Bench(drill_cls=ResettableDrill, depth=-1e-3)
    ev = Events()
    sub = b.loop.subscribe(ev)
    b.start(contact=False)
    b.loop.disengage()
    b.actions.request_sensor_reset(role)
    b.run(0.02, contact=False)
    b.loop.unsubscribe(sub)
    assert any(e.kind == "sensor_reset_refused" and role in e.detail for e in ev.items)
