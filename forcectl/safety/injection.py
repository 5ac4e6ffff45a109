"""Fault injection: closed-loop runs of the controller against the simulated backends.

One run (:func:`run_scenario`) drives the :class:`~forcectl.loop.ControlLoop` (the same
tick as every other caller: :class:`~forcectl.controller.SituationalAwareController`
with its safety layer) at 500 Hz on a :class:`~forcectl.hal.SimulatedREMS`
(1 kHz physics, actuator lag) and the simulated wrist and drill sensors
(200 Hz, noise, bias, quantisation, tared before engaging), on an injected
:class:`~forcectl.hal.SimClock`. A simulated hand pushes with
``[2, 1, -1.5] N`` plus a 10 Hz tremor of 0.3 N; the drill touches bone with
0.5 N. The sensors' frames are taken as world-aligned at the tool tip (the
force estimator is bypassed: the sample is the signal), so a fault injected
into a sensor reaches the controller unchanged.

A :class:`Scenario` injects one fault at ``onset_s``: sensor faults from the
``hal`` schedule (``nan``, ``inf``, ``stuck``, ``status``, ``spike``,
``offset``, ``drift``, ``dropout``), a saturating load, random dropouts, a
corrupted joint reading, deadline overruns or a failing QP. Every tick is
checked independently of the safety layer's own bookkeeping:

- velocity caps, tool-tip speed cap, braking window (every tick);
- acceleration limit (every tick whose command and previous command were not stops);
- no motion while the newest measurement of a sensor is older than
  ``stale_after_s`` (ages computed here from the delivered samples).

:func:`single_fault_matrix` runs the standard list of single faults and
reports, per fault, the deadline and the measured reaction time (from the
onset of the fault to the first tick in the expected safe state).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..errors import SafetyFault, SolverError
from ..hal import (
    Fault,
    JointState,
    Robot,
    SimClock,
    SimulatedDrillSensor,
    SimulatedREMS,
    SimulatedWristSensor,
    WrenchSample,
)
from .params import SafetyParams
from .supervisor import SafetySupervisor

if TYPE_CHECKING:
    from ..loop import LoopTick

__all__ = ["Expect", "Scenario", "ScenarioResult", "run_scenario", "single_fault_matrix", "standard_scenarios"]

Expect = Literal["fault", "hold", "ride"]

_DT = 1.0 / 500.0
_H = 1.0 / 1000.0
_WARMUP = 0.05
# bone contact: the bone structures within their (zero) margins, critical structures 3-5 mm away
_DISTANCES = np.array([3e-3, 4e-3, 5e-3, -1e-4, 1e-3])
_HAND = np.array([2.0, 1.0, -1.5])


@dataclass(frozen=True)
class Scenario:
    """One injected fault and the safe state it must reach.

    Attributes:
        name: Row label.
        expect: "fault" (latched, zero velocity, drill off), "hold" (zero
            velocity, not latched) or "ride" (no stop; limits hold).
        deadline_s: Longest allowed reaction time from ``onset_s`` [s] (nan for "ride").
        onset_s: When the fault starts [s] (after the 50 ms warm-up).
        signal: Expected ``SafetyFault.signal`` for "fault" rows (None: any).
        wrist_faults, drill_faults: ``hal.Fault`` schedules.
        wrist_drop_rate, drill_drop_rate: Independent sample loss probability.
        latency_s: Sensor delivery latency [s] (None: the sensors' default, 1 ms).
        drill_truth_offset: Added to the true drill force from onset (a load) [N], (3,).
        q_fault: (element, value) written into the measured q from onset for one tick.
        overrun: (n_ticks, duration_s): ticks from onset that take this long.
        solver_failures: Ticks from onset whose QP fails.
        duration_s: Run length after the warm-up [s].
    """

    name: str
    expect: Expect
    deadline_s: float = math.nan
    onset_s: float = 0.2001
    signal: str | None = None
    wrist_faults: tuple[Fault, ...] = ()
    drill_faults: tuple[Fault, ...] = ()
    wrist_drop_rate: float = 0.0
    drill_drop_rate: float = 0.0
    latency_s: float | None = None
    drill_truth_offset: tuple[float, float, float] | None = None
    q_fault: tuple[int, float] | None = None
    overrun: tuple[int, float] | None = None
    solver_failures: int = 0
    duration_s: float = 0.4


@dataclass
class ScenarioResult:
    """What one run did.

    Attributes:
        scenario: The scenario.
        reaction_s: Onset to the first tick in the expected safe state [s]
            (nan when never reached, or for "ride").
        reached: The safe state was reached (for "ride": no stop after onset).
        within_deadline: reached and reaction_s <= deadline_s.
        fault: The latched fault at the end of the run, if any.
        violations: (t, limit name) of every tick that broke a limit.
        stale_motion: Times of ticks that commanded motion with stale data.
        ticks: Number of control ticks.
        stopped_ticks: Ticks that commanded a stop.
        counts: Per sensor (received, lost, duplicated, out_of_order).
        expected_lost: Per sensor, the seq gaps seen by the harness.
        max_step: Largest |dq(k) - dq(k-1)| / (a_max dt) over normal ticks (<= 1).
        max_tip_speed: Largest commanded tool-tip speed [m/s].
        max_age_s: Per sensor, the largest measurement age seen at a tick [s].
    """

    scenario: Scenario
    reaction_s: float
    reached: bool
    within_deadline: bool
    fault: SafetyFault | None
    violations: list[tuple[float, str]]
    stale_motion: list[float]
    ticks: int
    stopped_ticks: int
    counts: dict[str, tuple[int, int, int, int]] = field(default_factory=dict)
    expected_lost: dict[str, int] = field(default_factory=dict)
    max_step: float = 0.0
    max_tip_speed: float = 0.0
    max_age_s: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """Safe state within the deadline, no limit broken, no motion on stale data."""
        return self.within_deadline and not self.violations and not self.stale_motion


class _FailingSolver:
    """Wraps a solver; raises SolverError while ``failing``."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.failing = False

    def solve(self, *args: Any, **kwargs: Any) -> NDArray[np.float64]:
        if self.failing:
            raise SolverError("injected", "infeasible", "velocity bounds + acceleration/braking window")
        out: NDArray[np.float64] = self.inner.solve(*args, **kwargs)
        return out


class _Estimate(NamedTuple):
    F_H: NDArray[np.float64]
    F_T: NDArray[np.float64]


class _SampleForces:
    """The harness's estimator: the wrist sample is F_H, the drill sample's force part is F_T (no model).

    The sensors are taken as world-aligned at the tool tip, so an injected
    sensor fault reaches the controller unchanged; the tare zeroes the sensors themselves.
    """

    def __init__(self, wrist: SimulatedWristSensor, drill: SimulatedDrillSensor):
        self.wrist = wrist
        self.drill = drill
        self._z6 = np.zeros(6)
        self._z3 = np.zeros(3)

    def tare(self, q: Any, wrist: Any, drill: Any, *, dq: Any = None) -> None:
        self.wrist.tare()
        self.drill.tare()

    def update(self, t: float, q: Any, wrist: WrenchSample | None, drill: WrenchSample | None) -> _Estimate:
        return _Estimate(
            wrist.wrench if wrist is not None else self._z6,
            drill.wrench[:3] if drill is not None else self._z3,
        )


class _InjectedRobot(Robot):
    """The simulated robot as the loop sees it: a corrupted joint reading, slow ticks.

    ``q_fault`` (element, value) is written into the next reading once armed;
    each command advances the SimClock by ``tick_s`` (the tick's compute time as
    the loop's deadline monitor measures it).
    """

    def __init__(self, inner: SimulatedREMS, clock: SimClock):
        self.inner = inner
        self.clock = clock
        self._model = inner.model
        self._control_rate_hz = inner.control_rate_hz
        self.q_fault: tuple[int, float] | None = None
        self.tick_s = 2e-4

    def read_state(self) -> JointState:
        js = self.inner.read_state()
        if self.q_fault is None:
            return js
        q = np.array(js.q)
        q[self.q_fault[0]] = self.q_fault[1]
        self.q_fault = None
        return JointState(js.t, js.seq, q, js.dq)

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        self.inner.command_velocity(dq, t)
        self.clock.advance(self.tick_s)


class _Checks:
    """The harness's own checks of every tick, independent of the safety layer's bookkeeping."""

    def __init__(self, sc: Scenario, sup: SafetySupervisor, model: Any, onset: float, params: SafetyParams):
        self.sc = sc
        self.model = model
        self.onset = onset
        self.stale_after = params.stale_after_s
        self.limiter = sup.limiter
        self.a_dt = self.limiter.limits.max_step()
        self.violations: list[tuple[float, str]] = []
        self.stale_motion: list[float] = []
        self.seen: dict[str, set[int]] = {"wrist": set(), "drill": set()}
        self.newest_t: dict[str, float] = {"wrist": -math.inf, "drill": -math.inf}
        self.newest_seq: dict[str, int] = {"wrist": -1, "drill": -1}
        self.max_age: dict[str, float] = {"wrist": 0.0, "drill": 0.0}
        self.reaction = math.nan
        self.reached = False
        self.stopped_after = False
        self.prev_dq = np.zeros(model.nv)
        self.prev_stopped = True
        self.ticks = self.stopped_ticks = 0
        self.max_step = self.max_tip = 0.0

    def samples(self, samples: dict[str, WrenchSample | None]) -> None:
        for name, s in samples.items():
            if s is not None and s.seq > self.newest_seq[name]:
                self.newest_seq[name] = s.seq
                self.newest_t[name] = s.t
                self.seen[name].add(s.seq)

    def tick(self, t: float, q: NDArray[np.float64], tick: LoopTick) -> None:
        self.ticks += 1
        self.stopped_ticks += int(tick.stopped)
        dq = tick.dq
        J_lin = self.model.jacobian(q)[:3] if np.all(np.isfinite(q)) else None
        if J_lin is not None:
            for name in self.limiter.violations(dq, q, None, J_lin):
                self.violations.append((t, name))
            self.max_tip = max(self.max_tip, float(np.linalg.norm(J_lin @ dq)))
        elif np.any(dq != 0):
            self.violations.append((t, "motion on an invalid joint state"))
        if not tick.stopped and not self.prev_stopped:
            step = np.abs(dq - self.prev_dq)
            self.max_step = max(self.max_step, float(np.max(step / self.a_dt)))
            if np.any(step > self.a_dt * (1 + 1e-9)):
                self.violations.append((t, "acceleration"))
        for name in ("wrist", "drill"):
            self.max_age[name] = max(self.max_age[name], t - self.newest_t[name])
        oldest = max(t - self.newest_t["wrist"], t - self.newest_t["drill"])
        if oldest > self.stale_after + 1e-9 and np.any(dq != 0):
            self.stale_motion.append(t)
        self._reaction(t, tick)
        self.prev_dq = np.array(dq)
        self.prev_stopped = tick.stopped

    def _reaction(self, t: float, tick: LoopTick) -> None:
        sc = self.sc
        if t >= self.onset - 1e-12 and not self.reached:
            zero = not np.any(tick.dq)
            if sc.expect == "fault":
                hit = tick.fault is not None and zero and not tick.drill_enabled
            elif sc.expect == "hold":
                hit = tick.stopped and zero
            else:
                hit = False
            if hit:
                self.reached = True
                self.reaction = t - self.onset
        if sc.expect == "ride" and t >= self.onset and tick.stopped:
            self.stopped_after = True


class _Physics:
    """The simulated robot and the two sensors' true wrenches, stepped at 1 kHz up to a tick.

    The hand pushes with ``_HAND`` plus a 10 Hz tremor of 0.3 N, the drill touches bone with
    0.5 N (plus the scenario's offset from ``onset`` on); both are zero until :attr:`engaged`.
    """

    def __init__(
        self,
        robot: SimulatedREMS,
        wrist: SimulatedWristSensor,
        drill: SimulatedDrillSensor,
        onset: float,
        drill_offset: tuple[float, float, float] | None,
    ):
        self.robot, self.wrist, self.drill, self.onset = robot, wrist, drill, onset
        self.offset = np.zeros(6) if drill_offset is None else np.r_[np.asarray(drill_offset), 0, 0, 0]
        self.engaged = False
        self.t = 0.0

    def hand(self, t: float) -> NDArray[np.float64]:
        """The true hand wrench at ``t`` [s] (6,) [N, N*m]."""
        if not self.engaged:
            return np.zeros(6)
        f = _HAND + 0.3 * math.sin(2 * math.pi * 10.0 * t) * np.array([1.0, 0.0, 0.0])
        return np.r_[f, 0.0, 0.0, 0.0]

    def tissue(self, t: float) -> NDArray[np.float64]:
        """The true drill wrench at ``t`` [s] (6,) [N, N*m]."""
        if not self.engaged:
            return np.zeros(6)
        w = np.array([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
        return w + self.offset if t >= self.onset else w

    def to(self, t: float) -> None:
        """Step the robot and the sensors' truth in 1 ms steps up to ``t`` [s]."""
        while self.t < t - 1e-12:
            self.t = min(self.t + _H, t)
            self.robot.advance(_H)
            self.wrist.set_truth(self.t, self.hand(self.t))
            self.drill.set_truth(self.t, self.tissue(self.t))


class _Rig(NamedTuple):
    """One scenario's closed loop: the parts :func:`run_scenario` drives."""

    loop: Any  # forcectl.loop.ControlLoop
    ctl: Any  # forcectl.controller.SituationalAwareController
    sup: SafetySupervisor
    failing: _FailingSolver
    robot: _InjectedRobot
    clock: SimClock
    physics: _Physics


def _rig(sc: Scenario, seed: int, p: SafetyParams, model: Any, onset: float) -> _Rig:
    """Sensors, robot, supervisor, controller and loop of one scenario (in the order their generators are seeded)."""
    from ..controller import SituationalAwareController
    from ..loop import ControlLoop

    lat: dict[str, Any] = {} if sc.latency_s is None else {"latency_s": sc.latency_s}
    wrist = SimulatedWristSensor(seed=seed, drop_rate=sc.wrist_drop_rate, faults=list(sc.wrist_faults), **lat)
    drill = SimulatedDrillSensor(seed=seed + 1, drop_rate=sc.drill_drop_rate, faults=list(sc.drill_faults), **lat)
    sim_robot = SimulatedREMS(model, seed=seed)
    sup = SafetySupervisor.for_model(
        model,
        p,
        _DT,
        sensors=("wrist", "drill"),
        calibrated_ranges={"wrist": wrist.calibrated_range, "drill": drill.calibrated_range},
        n_structures=len(_DISTANCES),
    )
    ctl = SituationalAwareController(model, safety=sup, dt=_DT)
    failing = _FailingSolver(ctl.solver)
    ctl.solver = failing  # type: ignore[assignment]
    clock = SimClock(0.0)
    robot = _InjectedRobot(sim_robot, clock)
    loop = ControlLoop(
        ctl, robot, wrist, drill, estimator=_SampleForces(wrist, drill), clock=clock, distances=_DISTANCES
    )
    physics = _Physics(sim_robot, wrist, drill, onset, sc.drill_truth_offset)
    return _Rig(loop, ctl, sup, failing, robot, clock, physics)


def run_scenario(
    scenario: Scenario,
    *,
    seed: int = 0,
    params: SafetyParams | None = None,
    model: Any = None,
    on_tick: Callable[[Any], None] | None = None,
) -> ScenarioResult:
    """Run one closed loop with ``scenario`` injected (see the module docstring).

    The tick is :class:`~forcectl.loop.ControlLoop`'s, on a SimClock, with the
    simulated robot behind a wrapper that injects the corrupted joint reading and
    the slow ticks.

    Args:
        scenario: The fault to inject.
        seed: Seed of the sensors' and robot's random generators.
        params: Safety parameters (defaults when None).
        model: Robot model (``RobotModel.rems()`` when None).
        on_tick: Called with every TickResult (for tests and plots).
    """
    from ..admittance import RobotModel

    sc = scenario
    model = model if model is not None else RobotModel.rems()
    p = params if params is not None else SafetyParams()
    onset = _WARMUP + sc.onset_s
    rig = _rig(sc, seed, p, model, onset)
    physics, clock, loop = rig.physics, rig.clock, rig.loop
    physics.to(_WARMUP)
    t = _WARMUP
    clock.set(t)
    loop.tare([], [], state=physics.robot.true_state)
    loop.engage()
    physics.engaged = True
    checks = _Checks(sc, rig.sup, model, onset, p)
    overrun_left = sc.overrun[0] if sc.overrun else 0
    q_fault_done = False
    t_end = _WARMUP + sc.duration_s
    while t < t_end - 1e-12:
        physics.to(t)
        clock.set(t)
        if sc.q_fault is not None and t >= onset and not q_fault_done:
            rig.robot.q_fault = sc.q_fault  # armed once: the robot corrupts its next reading
            q_fault_done = True
        checks.samples({"wrist": physics.wrist.latest(), "drill": physics.drill.latest()})
        rig.failing.failing = t >= onset and sc.solver_failures > 0 and t < onset + sc.solver_failures * _DT - 1e-12
        duration = 2e-4
        if overrun_left and t >= onset - 1e-12 and sc.overrun is not None:
            duration = sc.overrun[1]
            overrun_left -= 1
        rig.robot.tick_s = duration
        tick = loop.tick()
        if on_tick is not None:
            on_tick(loop.last_result)
        checks.tick(t, np.asarray(tick.q), tick)
        t = t + max(_DT, duration)
    return _result(sc, checks, rig.sup, rig.ctl.fault)


def _result(sc: Scenario, checks: _Checks, sup: SafetySupervisor, fault: SafetyFault | None) -> ScenarioResult:
    reached = checks.reached if sc.expect != "ride" else not checks.stopped_after
    reaction = checks.reaction
    within = reached and (sc.expect == "ride" or reaction <= sc.deadline_s + 1e-9)
    if sc.expect == "fault" and sc.signal is not None and fault is not None and fault.signal != sc.signal:
        within = False
    counts = {}
    expected_lost = {}
    for name in ("wrist", "drill"):
        c = sup.counts(name)
        counts[name] = (c.received, c.lost, c.duplicated, c.out_of_order)
        got = checks.seen[name]
        expected_lost[name] = (max(got) - min(got) + 1 - len(got)) if got else 0
    return ScenarioResult(
        scenario=sc,
        reaction_s=reaction,
        reached=reached,
        within_deadline=within,
        fault=fault,
        violations=checks.violations,
        stale_motion=checks.stale_motion,
        ticks=checks.ticks,
        stopped_ticks=checks.stopped_ticks,
        counts=counts,
        expected_lost=expected_lost,
        max_step=checks.max_step,
        max_tip_speed=checks.max_tip,
        max_age_s=checks.max_age,
    )


def standard_scenarios() -> list[Scenario]:
    """The single-fault matrix: one row per fault kind, with its deadline.

    Deadlines, from the fault onset (sensor period 5 ms, latency 1 ms, control period 2 ms):
    content faults (NaN, Inf, status, saturation) 5 + 1 + 2 = 8 ms; stale data 10 + 2 = 12 ms
    (hold), 20 + 2 = 22 ms (fault); hard force limit 5 + 1 + 10 + 2 + 2 = 20 ms; a corrupted
    joint reading 2 ms (the tick that reads it); 5 overrunning ticks of 5 ms 25 + 2 = 27 ms;
    5 failing QPs 5 ticks = 10 ms; one failing QP: the same tick (2 ms); a drift ramping to
    10 N over 100 ms crosses the 5 N limit after about 50 ms, then 20 ms as for an offset.
    """
    on = 0.2001  # 0.1 ms after a sample and a control tick
    t0 = _WARMUP + on
    return _content_scenarios(t0) + _load_scenarios(t0) + _dropout_scenarios(t0) + _loop_scenarios()


def _content_scenarios(t0: float) -> list[Scenario]:
    """Bad sample content from ``t0`` [s]: NaN, Inf, a bad joint reading, status errors, saturation."""
    return [
        Scenario("wrist NaN F_x", "fault", 0.008, signal="wrist", wrist_faults=(Fault("nan", t0, 0.0, element=0),)),
        Scenario("wrist +Inf T_z", "fault", 0.008, signal="wrist", wrist_faults=(Fault("inf", t0, 0.0, element=5),)),
        Scenario(
            "drill -Inf F_z",
            "fault",
            0.008,
            signal="drill",
            drill_faults=(Fault("inf", t0, 0.0, element=2, magnitude=-1.0),),
        ),
        Scenario("joint state NaN q_3", "fault", 0.002, signal="q", q_fault=(3, math.nan)),
        Scenario(
            "drill status gauge error",
            "fault",
            0.008,
            signal="drill",
            drill_faults=(Fault("status", t0, 0.0),),
        ),
        Scenario("drill saturating load +12 N", "fault", 0.008, signal="drill", drill_truth_offset=(0.0, 0.0, 12.0)),
        Scenario(
            "drill 100 N spike (saturates)",
            "fault",
            0.008,
            signal="drill",
            drill_faults=(Fault("spike", t0, 0.0, element=2, magnitude=100.0),),
        ),
    ]


def _load_scenarios(t0: float) -> list[Scenario]:
    """Wrong but plausible readings from ``t0`` [s]: spikes in range, offsets, a drift, a stuck sensor."""
    return [
        Scenario(
            "wrist 100 N spike F_z (in range)",
            "ride",
            wrist_faults=(Fault("spike", t0, 0.0, element=2, magnitude=100.0),),
        ),
        Scenario(
            "drill +10 N offset F_x",
            "fault",
            0.020,
            signal="F_T",
            drill_faults=(Fault("offset", t0, math.inf, element=0, magnitude=10.0),),
        ),
        Scenario(
            "drill drift to +10 N over 100 ms",
            "fault",
            0.070,
            signal="F_T",
            drill_faults=(Fault("drift", t0, 0.1, element=0, magnitude=10.0),),
        ),
        Scenario(
            "wrist +10 N offset F_x",
            "ride",
            wrist_faults=(Fault("offset", t0, math.inf, element=0, magnitude=10.0),),
        ),
        Scenario("wrist stuck (same value, seq)", "hold", 0.012, wrist_faults=(Fault("stuck", t0, math.inf),)),
        Scenario("wrist stuck -> fault", "fault", 0.022, signal="wrist", wrist_faults=(Fault("stuck", t0, math.inf),)),
    ]


def _dropout_scenarios(t0: float) -> list[Scenario]:
    """Drill dropout bursts from ``t0`` [s]: ridden below the stale age, held, then a fault."""
    rows = []
    for burst_ms, expect, deadline in (
        (5, "ride", math.nan),
        (9, "ride", math.nan),
        (11, "hold", 0.012),
        (19, "hold", 0.012),
        (21, "fault", 0.022),
        (100, "fault", 0.022),
    ):
        rows.append(
            Scenario(
                f"drill dropout burst {burst_ms} ms",
                expect,  # type: ignore[arg-type]
                deadline,
                signal="drill" if expect == "fault" else None,
                latency_s=0.0,
                drill_faults=(Fault("dropout", t0, burst_ms * 1e-3),),
            )
        )
    return rows


def _loop_scenarios() -> list[Scenario]:
    """Faults of the loop itself: deadline overruns and failing QPs."""
    return [
        Scenario("5 deadline overruns of 5 ms", "fault", 0.027, signal="deadline", overrun=(5, 0.005)),
        Scenario("4 deadline overruns of 5 ms", "ride", overrun=(4, 0.005)),
        Scenario("one QP failure", "hold", 0.002, solver_failures=1),
        Scenario("5 QP failures in a row", "fault", 0.010, signal="solver", solver_failures=5),
    ]


def single_fault_matrix(seed: int = 0, params: SafetyParams | None = None) -> list[ScenarioResult]:
    """Run every :func:`standard_scenarios` row once (same seed, same model)."""
    from ..admittance import RobotModel

    model = RobotModel.rems()
    return [run_scenario(sc, seed=seed, params=params, model=model) for sc in standard_scenarios()]
