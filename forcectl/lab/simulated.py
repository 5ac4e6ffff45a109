"""Simulated backends of ``forcectl run`` on the wall clock: REMS, a surgeon's hand, the drilling world, sensors.

``robot: {kind: simulated}`` builds a :class:`SimulatedLab`: the simulated
REMS, the drilling world on the anatomy and a simulated surgeon following the
anatomy's plan, advanced at 1 kHz by a physics thread on the wall clock. It
gives each sensor role its ``truth(t)`` (the true wrench at the sensor), the
registration it placed the anatomy with, the drill interlock and a deadman the
simulated surgeon presses (taking the tool) ``grab_s`` after the run's first tick.

``sensors.<role>: {kind: simulated}`` builds a :class:`ThreadedSimulatedSensor`:
a simulated wrist or drill sensor (noise, bias, quantisation, latency) sampled by
its own thread at its rate, with its own timestamps, fed by ``truth``.

Options (all optional): robot ``surgeon`` ("novice"), ``seed`` (0),
``grab_s`` (0.3), ``region_time_s`` (12); sensor ``seed``, ``rate_hz`` (200),
``latency_s`` (0.001).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..errors import ConfigError, InputError
from ..hal.base import Clock, ForceSensor, JointState, Robot, WrenchSample
from ..hal.wrench import sensor_truth_q
from ..twin.anatomy import Anatomy
from .hand import SimulatedOperator
from .registry import RobotBackend

__all__ = ["SimulatedLab", "ThreadedSimulatedSensor", "robot_from_config", "sensor_from_config", "sensor_options"]

_PHYSICS_DT = 1e-3


def _opt(config: Mapping[str, Any], key: str, default: Any, where: str) -> Any:
    value = config.get(key, default)
    if isinstance(default, float) and not isinstance(value, bool):
        return check_positive(f"{where}.{key}", value)
    return value


class _LockedRobot(Robot):
    """The simulated REMS seen from the control loop: every call under the physics lock."""

    def __init__(self, inner: Any, lock: threading.Lock):
        self.inner = inner
        self.lock = lock
        self._model = inner.model
        self._control_rate_hz = inner.control_rate_hz

    def read_state(self) -> JointState:
        with self.lock:
            st: JointState = self.inner.read_state()
            return st

    def _apply_velocity(self, dq: NDArray[np.float64], t: float) -> None:
        with self.lock:
            self.inner.command_velocity(dq, t)


class SimulatedLab:
    """The simulated robot, hand and world advanced on the wall clock by a physics thread.

    Args:
        anatomy: The true anatomy (the world drills it; the twin gets its own copy).
        clock: The wall clock.
        surgeon: Surgeon profile name.
        seed: Seed of every random stream.
        grab_s: The simulated surgeon takes the tool and presses the deadman this long after
            the first deadman query (the run's first tick) [s].
        region_time_s: Time per plan region [s].
        fault_reset_s: The simulated surgeon's wait after a fault before the reset (and between
            refused resets) [s]; see :class:`~forcectl.lab.hand.SimulatedOperator`.
    """

    def __init__(
        self,
        anatomy: Anatomy,
        clock: Clock,
        *,
        surgeon: str = "novice",
        seed: int = 0,
        grab_s: float = 0.3,
        region_time_s: float = 12.0,
        fault_reset_s: float = 0.5,
    ):
        from ..admittance import RobotModel
        from ..hal import SimulatedREMS
        from ..hal.wrench import WrenchModel
        from ..sim.backends import placement
        from ..sim.plan import DrillingPlan
        from ..sim.surgeons import SimulatedSurgeon, surgeon_profile
        from ..sim.world import DrillingWorld

        ss = np.random.SeedSequence(int(seed))
        s_surgeon, s_world, s_robot = ss.spawn(3)
        self.clock = clock
        self.model = model = RobotModel.rems()
        self.sim = SimulatedREMS(model, seed=int(s_robot.generate_state(1)[0]))
        self.lock = threading.Lock()
        self.robot = _LockedRobot(self.sim, self.lock)
        plan = DrillingPlan.from_anatomy(anatomy)
        tip0, _ = model.tool_pose(np.array(model.q_neutral, dtype=np.float64))
        T_bp = placement(plan, np.asarray(tip0))
        self.R_bp = T_bp[:3, :3].copy()
        self.R_pb = self.R_bp.T.copy()
        self.t_pb = -self.R_pb @ T_bp[:3, 3]
        self.T_pb = np.eye(4)
        self.T_pb[:3, :3] = self.R_pb
        self.T_pb[:3, 3] = self.t_pb
        self.aligned = bool(np.allclose(self.R_bp, np.eye(3), atol=0.0, rtol=0.0))
        self.world = DrillingWorld(anatomy, seed=int(s_world.generate_state(1)[0]))
        self.hand = SimulatedSurgeon(
            surgeon_profile(surgeon), plan, np.random.default_rng(s_surgeon), region_time=region_time_s
        )
        self.wmodel = WrenchModel(model)
        tab, G, row_T = model.kernel_tables()  # type: ignore[misc]
        self._k = (tab, G, row_T, model.kernel_tables(self.wmodel.sensor_frame)[2])  # type: ignore[index]
        self._mg = np.ascontiguousarray(self.wmodel.tool.mass * self.wmodel.tool.gravity, dtype=np.float64)
        self._com = np.ascontiguousarray(self.wmodel.tool.com, dtype=np.float64)
        self.p_b, self.R_b = np.empty(3), np.empty((3, 3))
        self.p_pat, self.v_pat = np.zeros(3), np.zeros(3)
        self.F_T_b, self.F_H_b = np.zeros(3), np.zeros(6)
        self._S = np.empty((4, 3))
        self.W_true, self.D_true = np.zeros(6), np.zeros(6)
        self.operator = SimulatedOperator(grab_s, fault_reset_s)
        self.drill_enabled = True
        self.felt = 0.0
        self.felt_force = np.zeros(3)  # the last step's tissue force on the tool, patient axes [N]
        self._t0 = 0.0
        self._t = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.steps = 0

    # -- the backend's parts ----------------------------------------------------------------------
    def set_enabled(self, on: bool) -> None:
        """The drill interlock (the burr stops in the fault state)."""
        self.drill_enabled = bool(on)

    def deadman(self) -> bool:
        """The simulated surgeon takes the tool and holds the deadman ``grab_s`` after the first query.

        The runner reads the deadman on every tick from its first tick on (after
        the tare): the hand pushes only from then on, so the tare sees nobody
        holding the tool.
        """
        return self.operator.deadman(self.clock.now())

    def truth(self, role: str) -> Callable[[float], NDArray[np.float64]]:
        """The true wrench of the "wrist" or "drill" sensor at the current physics state."""
        src = self.W_true if role == "wrist" else self.D_true

        def value(t: float) -> NDArray[np.float64]:
            with self.lock:
                return src.copy()

        return value

    def start(self) -> None:
        """Start the physics thread (1 kHz on the wall clock)."""
        self._t0 = self._t = self.clock.now()
        with self.lock:  # the first step here: kernels loaded and the truth set before the thread runs
            self.step(self._t)
        self._thread = threading.Thread(target=self._run, name="forcectl-sim-physics", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the physics thread."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)

    # -- physics ----------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = self.clock.now()
                n = 0
                while self._t + _PHYSICS_DT <= now and n < 20:  # catch up, at most 20 ms at once
                    self._t += _PHYSICS_DT
                    with self.lock:
                        self.step(self._t)
                    n += 1
                if n == 20:
                    self._t = now  # fell behind (machine busy): the world time jumps instead of bursting
                time.sleep(max(self._t + _PHYSICS_DT - self.clock.now(), 0.0))
        except BaseException as exc:  # the loop sees the stale sensors and faults; the error is kept
            self.error = exc

    def step(self, t: float) -> None:
        """One physics step to wall time ``t`` [s]: robot, tip, hand (or its withdrawal), world, sensor truths.

        The caller owns the state (the physics thread under :attr:`lock`, or the simulator process).
        """
        from ..sim.backends import tip_kinematics, to_base

        tab, G, row_T, row_S = self._k
        self.sim.advance(_PHYSICS_DT)
        q = self.sim.true_q
        if not tip_kinematics(
            q,
            tab,
            G,
            row_T,
            self.R_pb,
            self.t_pb,
            self.aligned,
            1.0 / _PHYSICS_DT,
            self.p_b,
            self.R_b,
            self.p_pat,
            self.v_pat,
        ):
            raise InputError("robot.true_q", "non-finite true joint state of the simulated robot", value=q.tolist())
        hand = self.hand
        F_H_p = hand.hand_wrench(t, self.p_pat, self.v_pat, self.felt)
        op = self.operator
        if not op.grabbed:
            F_H_p = np.zeros(6)  # nobody holds the tool yet (tare)
        elif op.withdrawing:
            F_H_p = hand.withdrawal_wrench(self.felt_force)  # after a force fault: pulling back, away from the load
        contact = self.world.step(t, _PHYSICS_DT, self.p_pat, self.v_pat, self.drill_enabled and hand.drill_on)
        self.felt = contact.normal_force
        self.felt_force = contact.force
        to_base(self.R_bp, self.aligned, contact.force, F_H_p, self.F_T_b, self.F_H_b)
        sensor_truth_q(
            q,
            tab,
            G,
            row_S,
            self.p_b,
            self.R_b,
            self.F_H_b,
            self.F_T_b,
            self._mg,
            self._com,
            self._S,
            self.W_true,
            self.D_true,
        )
        self.steps += 1


def robot_from_config(config: Mapping[str, Any], *, where: str, clock: Clock, anatomy: Anatomy) -> RobotBackend:
    """``robot: {kind: simulated, surgeon, seed, grab_s, region_time_s, fault_reset_s, process}``.

    ``process: true`` (the default) runs the simulation in its own process
    (:mod:`forcectl.lab.simprocess`); ``false`` on threads of this process
    (:class:`SimulatedLab`'s physics thread, :class:`ThreadedSimulatedSensor`).
    """
    known = {"kind", "surgeon", "seed", "grab_s", "region_time_s", "fault_reset_s", "process"}
    extra = sorted(set(config) - known)
    if extra:
        raise ConfigError(f"{where}.{extra[0]}", config[extra[0]], f"unknown option; expected {sorted(known)}")
    seed = config.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{where}.seed", seed, "expected an integer")
    process = config.get("process", True)
    if not isinstance(process, bool):
        raise ConfigError(f"{where}.process", process, "expected true or false")
    grab_s = check_positive(f"{where}.grab_s", config.get("grab_s", 0.3), allow_zero=True)
    reset_s = _opt(config, "fault_reset_s", 0.5, where)
    options = {
        "surgeon": str(config.get("surgeon", "novice")),
        "seed": seed,
        "region_time_s": _opt(config, "region_time_s", 12.0, where),
    }
    if process:
        return _process_backend(anatomy, options, grab_s, reset_s)
    lab = SimulatedLab(anatomy, clock, grab_s=grab_s, fault_reset_s=reset_s, **options)
    return RobotBackend(
        robot=lab.robot,
        tool_mass=lab.wmodel.tool.mass,
        tool_com=np.asarray(lab.wmodel.tool.com, dtype=np.float64),
        truth={"wrist": lab.truth("wrist"), "drill": lab.truth("drill")},
        registration=lab.T_pb,
        drill=lab,
        deadman=lab.deadman,
        start=lab.start,
        close=lab.close,
        after_tick=lab.operator.after_tick,
    )


def _process_backend(anatomy: Anatomy, options: dict[str, Any], grab_s: float, reset_s: float) -> RobotBackend:
    from ..admittance import RobotModel
    from .simprocess import SimulatorProcess

    sp = SimulatorProcess(anatomy, RobotModel.rems(), options, grab_s=grab_s, fault_reset_s=reset_s)

    def sensor(role: str) -> Callable[[Mapping[str, Any], str], ForceSensor]:
        return lambda cfg, where: sp.sensor(role, sensor_options(cfg, role, where))

    return RobotBackend(
        robot=sp.robot,
        tool_mass=sp.tool_mass,
        tool_com=sp.tool_com,
        truth={"wrist": sp.truth("wrist"), "drill": sp.truth("drill")},
        registration=sp.T_pb,
        drill=sp,
        deadman=sp.deadman,
        start=sp.start,
        close=sp.close,
        after_tick=sp.after_tick,
        before_tick=sp.before_tick,
        sensors={"wrist": sensor("wrist"), "drill": sensor("drill")},
    )


class ThreadedSimulatedSensor(ForceSensor):
    """A simulated force sensor sampled by its own thread on the wall clock, fed by ``truth(t)``.

    Args:
        inner: The simulated sensor model (its time grid starts at the clock's now).
        truth: The true wrench at time t (sensor frame).
        clock: The wall clock.
    """

    def __init__(self, inner: Any, truth: Callable[[float], NDArray[np.float64]], clock: Clock):
        self.inner = inner
        self._truth = truth
        self.clock = clock
        self._name = inner.name
        self._rate_hz = inner.rate_hz
        self._frame = inner.frame
        self._range = inner.calibrated_range
        self._lock = threading.Lock()
        self._latest: WrenchSample | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"forcectl-sensor-{self._name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self._rate_hz
        nxt = self.clock.now()
        try:
            while not self._stop.is_set():
                t = self.clock.now()
                w = self._truth(t)
                with self._lock:
                    self.inner.set_truth(t, w)
                    self._latest = self.inner.sample(t)
                nxt += period
                delay = nxt - self.clock.now()
                if delay < -period:  # fell behind: resynchronise rather than burst
                    nxt = self.clock.now()
                time.sleep(max(delay, 0.0))
        except BaseException as exc:  # the loop's freshness watchdog stops the robot; the error is kept
            self.error = exc

    def latest(self) -> WrenchSample | None:
        """The newest delivered sample (its own timestamp), or None before the first."""
        return self._latest

    def tare(self) -> None:
        """Zero the sensor model at its current load (the runner tares through the estimator instead)."""
        with self._lock:
            self.inner.tare()

    @property
    def is_tared(self) -> bool:
        """True once the sensor model was tared."""
        return bool(self.inner.is_tared)

    def close(self) -> None:
        """Stop the sampling thread."""
        self._stop.set()
        self._thread.join(1.0)


def sensor_options(config: Mapping[str, Any], name: str, where: str) -> dict[str, Any]:
    """The validated keyword arguments of a simulated sensor model (``seed``, ``rate_hz``, ``latency_s``).

    Raises:
        ConfigError: an unknown option, a role other than "wrist" / "drill", or a bad value.
    """
    known = {"kind", "seed", "rate_hz", "latency_s"}
    extra = sorted(set(config) - known)
    if extra:
        raise ConfigError(f"{where}.{extra[0]}", config[extra[0]], f"unknown option; expected {sorted(known)}")
    if name not in ("wrist", "drill"):
        raise ConfigError(where, name, "a simulated sensor is a 'wrist' or a 'drill' sensor")
    seed = config.get("seed", 0 if name == "wrist" else 1)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(f"{where}.seed", seed, "expected an integer")
    kw: dict[str, Any] = {"seed": seed}
    for key in ("rate_hz", "latency_s"):
        if key in config:
            kw[key] = check_positive(f"{where}.{key}", config[key], allow_zero=key == "latency_s")
    return kw


def sensor_from_config(
    config: Mapping[str, Any],
    *,
    name: str,
    where: str,
    clock: Clock,
    truth: Callable[[float], NDArray[np.float64]] | None,
) -> ForceSensor:
    """``sensors.<role>: {kind: simulated, seed, rate_hz, latency_s}`` (role "wrist" or "drill") on its own thread.

    The simulated robot in its own process samples its sensors itself (the
    runner takes them from ``RobotBackend.sensors``); this factory serves a
    robot backend that gives only ``truth``.
    """
    from ..hal import SimulatedDrillSensor, SimulatedWristSensor

    if truth is None:
        raise ConfigError(
            f"{where}.kind", "simulated", "a simulated sensor needs a simulated robot (no truth to sense)"
        )
    kw = sensor_options(config, name, where)
    cls = SimulatedWristSensor if name == "wrist" else SimulatedDrillSensor
    return ThreadedSimulatedSensor(cls(t0=clock.now(), **kw), truth, clock)
