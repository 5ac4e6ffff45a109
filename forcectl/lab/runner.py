"""The wall-clock runner: a lab set-up from its YAML, tared, engaged by the operator, at 500 Hz until stopped.

Sequence (:class:`Lab`):

1. :meth:`Lab.start`: build the robot backend, check its joints are finite,
   load the anatomy, build the two sensors (their own threads and timestamps),
   wait for a first sample of each within ``control.startup_timeout_s``, then tare
   with the robot commanded still (``control.tare_s`` of samples), the twin, the
   controller (with the fault-recovery mode) and the :class:`~forcectl.loop.ControlLoop`.
2. :meth:`Lab.run`: ask for real-time priority / a CPU (granted or not, said in
   one line), then pace the loop at ``control.rate_hz`` on the wall clock
   (``control.pacing``, see :mod:`forcectl.lab.pacing`: sleep, then spin the last
   ``control.spin_s``; spin the whole period; or sleep with every CPU kept awake). Nothing moves before the operator
   engages: :meth:`Lab.engage` (API), Enter on the terminal (``engage: key``;
   ``r`` + Enter resets a fault, ``d`` + Enter disengages, ``t`` + Enter
   re-tares, ``s`` [role] + Enter resets the sensors: :meth:`Lab.retare`,
   :meth:`Lab.reset_sensor`, only while disengaged and still) or the backend's
   deadman (``engage: deadman``: pressed engages, released disengages, pressed
   again while faulted resets; a fault reset while it is held re-engages).
3. :meth:`Lab.request_stop` (SIGINT / SIGTERM in the CLI), ``control.duration_s``
   or an error: zero velocity, drill off, robot stopped, recording closed,
   backends closed (:meth:`Lab.shutdown`, also after an error).

Every failure before engaging (unknown backend, missing anatomy, a silent
sensor, non-finite joints) is one ForceCtlError naming the field; the robot is
never engaged then.
"""

from __future__ import annotations

import gc
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError, ForceCtlError, InputError, SensorFault
from ..hal.base import Clock, ForceSensor, WallClock, WrenchSample
from ..loop import ControlLoop
from .actions import MaintenanceActions
from .config import LabConfig
from .pacing import KeepAwake, Pacer, SavedPriority, helper_thread_policy, request_priority
from .registry import ROBOT_BACKENDS, SENSOR_BACKENDS, RobotBackend, resolve_factory
from .warmup import warm_up_controller
from .writer import BackgroundRecorder

__all__ = ["Lab", "LabResult", "Stopped"]

_SWITCH_S = 2e-4  # interpreter lock switch interval while running [s] (Python's default: 5 ms)


@dataclass(frozen=True)
class LabResult:
    """Summary of one wall-clock run.

    Attributes:
        ticks: Control ticks run.
        engaged_s: Time spent engaged [s].
        overruns: Ticks whose period or compute time exceeded twice the period.
        faults: Faults latched.
        priority: What the priority request got (one line).
        recording: The recording's path, or None.
        stopped_by: "signal", "duration", "api" or the error's text.
        pacing: The pacing mode and, for ``guard``, what the keep-awake processes got (one line).
    """

    ticks: int
    engaged_s: float
    overruns: int
    faults: int
    priority: str
    recording: str | None
    stopped_by: str
    pacing: str = ""


def _interactive() -> bool:
    """True when stdin is a terminal (the keys r, d, t, s, q work in every engage mode then)."""
    try:
        return sys.stdin is not None and sys.stdin.isatty()
    except (AttributeError, ValueError):
        return False


class Stopped(Exception):
    """A stop request arrived during the start-up (nothing was engaged)."""


class Lab:
    """A lab set-up built from a :class:`~forcectl.lab.config.LabConfig`.

    Args:
        config: The validated configuration.
        clock: The wall clock (``WallClock`` by default).
        key_input: Line source of the operator's keys (default: stdin, on its own thread,
            in ``engage: key`` mode or when stdin is a terminal).
    """

    def __init__(self, config: LabConfig, *, clock: Clock | None = None, key_input: Any = None):
        self.config = config
        self.clock: Clock = clock if clock is not None else WallClock()
        self.loop: ControlLoop | None = None
        self.backend: RobotBackend | None = None
        self.sensors: list[ForceSensor] = []
        self.recorder: Any = None
        self.actions: MaintenanceActions | None = None
        self._stop = threading.Event()
        self._stopped_by = ""
        self._engage = threading.Event()
        self._reset = threading.Event()
        self._disengage = threading.Event()
        self._key_input = key_input
        self._deadman_prev = False
        self._fault_prev = False
        self._faults = 0
        self._closed = False
        self._saved: SavedPriority | None = None
        self._T = np.eye(4)
        self._anatomy_obj: Any = None
        self._twin_obj: Any = None
        #: What the priority request got (one line; "" before :meth:`start`).
        self.priority = ""
        self._guard: KeepAwake | None = None
        #: The pacing mode, and what its keep-awake processes got (one line; "" before :meth:`start`).
        self.pacing = ""

    # -- operator actions (thread-safe) ------------------------------------------------------
    def engage(self) -> None:
        """Engage at the next tick (the explicit operator action)."""
        self._engage.set()

    def disengage(self) -> None:
        """Disengage at the next tick."""
        self._disengage.set()

    def reset(self) -> None:
        """Try a fault reset at the next tick."""
        self._reset.set()

    def retare(self) -> None:
        """Re-tare both sensors (disengaged, robot still, nobody holding the tool; see :mod:`forcectl.lab.actions`)."""
        self._actions_or_raise().request_tare()

    def reset_sensor(self, role: str | None = None) -> None:
        """Reset ``role``'s sensor (None: each that has ``reset()``), then re-tare; same rule as :meth:`retare`."""
        self._actions_or_raise().request_sensor_reset(role)

    def _actions_or_raise(self) -> MaintenanceActions:
        if self.actions is None:
            raise ConfigError("lab", None, "retare() / reset_sensor() before start()")
        return self.actions

    def request_stop(self, why: str = "api") -> None:
        """Stop the run (safe from a signal handler or another thread)."""
        if not self._stopped_by:
            self._stopped_by = why
        self._stop.set()

    # -- start-up ----------------------------------------------------------------------------
    def _anatomy(self) -> Any:
        from ..config import StructureTable, load_yaml
        from ..study import AnatomySource

        c = self.config
        table = StructureTable.from_yaml(c.structures) if c.structures else None
        mapping = load_yaml(c.anatomy_mapping) if c.anatomy_mapping else None
        return AnatomySource.parse(c.anatomy, c.anatomy_seed, table, mapping).load()

    def _sensor(self, cfg: Any, role: str) -> ForceSensor:
        backend = self.backend
        assert backend is not None
        own = backend.sensors.get(role) if cfg.kind == "simulated" else None
        if own is not None:  # a simulator that samples its sensors itself
            sensor = own(cfg.options, cfg.where)
        else:
            factory = resolve_factory(cfg.kind, SENSOR_BACKENDS, cfg.where, self.config.source)
            sensor = factory(cfg.options, name=role, where=cfg.where, clock=self.clock, truth=backend.truth.get(role))
        if not isinstance(sensor, ForceSensor):
            raise ConfigError(f"{cfg.where}.kind", cfg.kind, "the backend did not return a forcectl.hal.ForceSensor")
        self.sensors.append(sensor)
        return sensor

    def _wait(self, seconds: float) -> None:
        if self._stop.wait(seconds):
            raise Stopped

    def start(self) -> None:
        """Build, check and tare everything (see the module docstring); the robot stays disengaged.

        Raises:
            ForceCtlError: naming the field or signal (unknown backend, missing anatomy,
                silent sensor, non-finite joints, a refused tare).
        """
        c = self.config
        anatomy = self._anatomy()
        factory = resolve_factory(c.robot.kind, ROBOT_BACKENDS, "robot", c.source)
        self.backend = backend = factory(c.robot.options, where="robot", clock=self.clock, anatomy=anatomy)
        robot = backend.robot
        st = robot.read_state()
        bad = np.flatnonzero(~np.isfinite(np.asarray(st.q, dtype=np.float64)))
        if bad.size:
            i = int(bad[0])
            raise InputError(
                "robot.q", "non-finite joint state at start; not engaging", element=i, value=float(st.q[i])
            )
        self._anatomy_obj = anatomy
        twin = self._twin(anatomy)  # the slow part (the twin's fields) before any real-time thread
        self._saved = SavedPriority()
        self.pacing = self._start_pacing()  # before the priority: the processes it starts never run real-time
        # the priority before the threads start: the sensor and simulator threads inherit it
        self.priority = request_priority(c.run.priority, c.run.cpu)
        wrist = self._sensor(c.wrist, "wrist")
        drill = self._sensor(c.drill, "drill")
        self.loop = self._build_loop(anatomy, twin, robot, wrist, drill)
        self.actions = MaintenanceActions(
            self.loop, {"wrist": wrist, "drill": drill}, tare_s=c.run.tare_s, timeout_s=c.run.startup_timeout_s
        )
        self.loop.event("priority", self.priority)
        self.loop.event("pacing", self.pacing)
        if backend.start is not None:
            backend.start()
        self._first_samples(wrist, drill)
        self._tare(wrist, drill)
        self._warm_up()

    def _start_pacing(self) -> str:
        """``control.pacing`` in one line; for ``guard`` the keep-awake processes are started here."""
        mode = self.config.run.pacing
        if mode == "spin":
            return "spin: the control thread busy-waits the whole period (one core at 100 %)"
        if mode == "sleep":
            return f"sleep: sleep, then spin the last {self.config.run.spin_s * 1e3:g} ms of each period"
        cpus = self._saved.cpus if self._saved is not None and self._saved.policy >= 0 else None
        self._guard = KeepAwake(set(cpus) if cpus is not None else None)
        return f"guard: sleep + spin {self.config.run.spin_s * 1e3:g} ms; {self._guard.start()}"

    def _warm_up(self) -> None:
        """Load every kernel before the first paced tick (the robot is never commanded to move).

        A solve, the engaged paths on a copy of the controller
        (:func:`~forcectl.lab.warmup.warm_up_controller`), the force estimation on
        the newest samples. No tick is run (the first recorded tick is the first paced one).
        """
        loop = self.loop
        assert loop is not None
        q = np.asarray(loop.robot.read_state().q, dtype=np.float64)
        loop.controller.solver.solve(q, np.zeros(6), 1.0, loop.dt)
        warm_up_controller(loop.controller, q, (loop.wrist, loop.drill), self.clock.now(), self._anatomy_obj)
        for _ in range(2):
            loop.estimator.update(self.clock.now(), q, loop.wrist.latest(), loop.drill.latest())

    def _first_samples(self, wrist: ForceSensor, drill: ForceSensor) -> None:
        timeout = self.config.run.startup_timeout_s
        t_end = time.monotonic() + timeout
        for where, s in (("sensors.wrist", wrist), ("sensors.drill", drill)):
            while s.latest() is None:
                if time.monotonic() > t_end:
                    raise SensorFault(
                        where, f"no sample within the start-up timeout of {timeout:g} s (control.startup_timeout_s)"
                    )
                self._wait(0.005)

    def scene_metadata(self) -> dict[str, Any]:
        """What a 3D scene of the run needs (after :meth:`start`): ``T_base_from_patient``, ``burr_radius_m``, ``robot_model``.

        The recording's metadata carries it; ``forcectl run --view`` hands it to the live view.
        """
        from ..io.recording import robot_name

        if self._twin_obj is None or self.backend is None:
            raise RuntimeError("Lab.scene_metadata() needs the twin: call start() first")
        model = getattr(self.backend.robot, "model", None)
        out: dict[str, Any] = {
            "T_base_from_patient": np.linalg.inv(self._T).tolist(),
            "burr_radius_m": float(self._twin_obj.burr_radius),
        }
        if model is not None:
            out["robot_model"] = robot_name(model)
        return out

    def _twin(self, anatomy: Any) -> Any:
        from ..twin import DigitalTwin

        assert self.backend is not None
        T = self.config.registration if self.config.registration is not None else self.backend.registration
        if T is None:
            raise ConfigError(
                "registration", "from_robot", "this robot backend knows no registration: give a 4 x 4 matrix"
            )
        self._T = np.asarray(T, dtype=np.float64)
        self._twin_obj = DigitalTwin(anatomy, registration=self._T)
        return self._twin_obj

    def _build_loop(self, anatomy: Any, twin: Any, robot: Any, wrist: ForceSensor, drill: ForceSensor) -> ControlLoop:
        from ..controller import SituationalAwareController
        from ..hal.estimation import ForceEstimator
        from ..safety import SafetySupervisor
        from ..safety.recovery import RecoveryMode

        c = self.config
        backend = self.backend
        assert backend is not None
        model = robot.model
        dt = 1.0 / c.run.rate_hz
        sup = SafetySupervisor.for_model(
            model,
            None,
            dt,
            sensors=(wrist.name, drill.name),
            calibrated_ranges={wrist.name: wrist.calibrated_range, drill.name: drill.calibrated_range},
            n_structures=len(anatomy.structures),
        )
        ctl = SituationalAwareController(
            model,
            twin=twin,
            dt=dt,
            assist=c.run.assist,
            safety=sup,
            recovery=RecoveryMode() if c.run.recovery else None,
        )
        estimator = ForceEstimator(model, tool_mass=backend.tool_mass, tool_com=backend.tool_com)
        for cfg, sensor, frame in ((c.wrist, wrist, estimator.sensor_frame), (c.drill, drill, estimator.tool_frame)):
            if sensor.frame != frame:  # a sample in another frame would latch a fault on the first tick
                raise ConfigError(
                    f"{cfg.where}.frame",
                    sensor.frame,
                    f"the {cfg.where[8:]} sensor must deliver in the model's '{frame}'",
                )
        if c.recording is not None:
            from ..io.recording import SessionRecorder

            meta = {
                "lab_config": c.source,
                "robot": c.robot.kind,
                "sensors": {"wrist": c.wrist.kind, "drill": c.drill.kind},
                "anatomy": anatomy.source,
                "structures": list(anatomy.structures.names),
                "T_patient_from_base_twin": self._T.tolist(),
                "rates_hz": {"control": c.run.rate_hz},
                "assist": c.run.assist,
                "recovery": c.run.recovery,
                "clock": "wall",
                **self.scene_metadata(),
            }
            scene = _scene_options(anatomy, twin.burr_radius, model)  # recorded like simulate's
            # the background recorder's thread writes the chunks itself: no second writer thread
            rec = SessionRecorder(c.recording, meta, writer_thread=False, **scene)
            self.recorder = BackgroundRecorder(rec)
        return ControlLoop(
            ctl,
            robot,
            wrist,
            drill,
            estimator=estimator,
            clock=self.clock,
            recorder=self.recorder,
            drill_switch=backend.drill,
        )

    def _tare(self, wrist: ForceSensor, drill: ForceSensor) -> None:
        """Robot commanded still; distinct samples of both sensors over ``control.tare_s``; then the tare.

        A tare refused because the load is not steady yet (the set-up settling) is
        retried with fresh samples until ``control.startup_timeout_s``; the last
        refusal is raised.
        """
        loop = self.loop
        assert loop is not None
        give_up = self.clock.now() + self.config.run.tare_s + self.config.run.startup_timeout_s
        while True:
            w, d = self._tare_samples(wrist, drill)
            try:
                loop.tare(w[-8:], d[-8:])
                return
            except SensorFault:
                if self.clock.now() > give_up:
                    raise

    def _tare_samples(self, wrist: ForceSensor, drill: ForceSensor) -> tuple[list[WrenchSample], list[WrenchSample]]:
        assert self.loop is not None
        robot = self.loop.robot
        w: list[WrenchSample] = []
        d: list[WrenchSample] = []
        t_end = self.clock.now() + self.config.run.tare_s
        while self.clock.now() < t_end or len(w) < 2 or len(d) < 2:
            robot.command_velocity(np.zeros(robot.nv), self.clock.now())
            for s, out in ((wrist, w), (drill, d)):
                smp = s.latest()
                if smp is not None and (not out or smp.seq != out[-1].seq):
                    out.append(smp)
            if self.clock.now() > t_end + self.config.run.startup_timeout_s:
                where, got = ("sensors.wrist", len(w)) if len(w) < 2 else ("sensors.drill", len(d))
                raise SensorFault(
                    where, f"tare: {got} new sample(s) in {self.config.run.tare_s:g} s + the start-up timeout"
                )
            self._wait(0.002)
        return w, d

    # -- the run -------------------------------------------------------------------------------
    def _operator(self, loop: ControlLoop) -> None:
        """Engage / disengage / reset requests and the deadman, between ticks."""
        if self._disengage.is_set():
            self._disengage.clear()
            loop.disengage()
        if self._reset.is_set():
            self._reset.clear()
            loop.reset()
        deadman = self.backend.deadman if self.backend is not None else None
        pressed = bool(deadman()) if deadman is not None else False  # read every tick, used in deadman mode
        if self.config.run.engage == "deadman" and deadman is not None:
            edge = pressed and not self._deadman_prev
            if edge and loop.fault is not None:
                loop.reset()
            cleared = pressed and self._fault_prev and loop.fault is None  # a reset (hand, key, API) while held
            if (edge or cleared) and loop.fault is None and not loop.engaged:  # held and nothing latched: engage
                self._engage.set()
            elif not pressed and self._deadman_prev and loop.engaged:
                loop.disengage("deadman released")
            self._deadman_prev = pressed
            self._fault_prev = loop.fault is not None
        if self._engage.is_set():
            self._engage.clear()
            if self.actions is not None and self.actions.busy:
                loop.event("engage_refused", "a re-tare or a sensor reset is running")
            elif not loop.engaged:
                try:
                    loop.engage()
                except ForceCtlError as exc:  # refused (fault latched, sensor not tared): said, not raised
                    loop.event("engage_refused", str(exc))

    def _keys(self) -> None:
        helper_thread_policy()
        src = self._key_input if self._key_input is not None else sys.stdin
        for line in src:
            key = line.strip().lower()
            if key == "" and self.config.run.engage == "key":
                self.engage()
            elif key == "r":
                self.reset()
            elif key == "d":
                self.disengage()
            elif key == "t":
                self.retare()
            elif key == "s" or key.startswith("s "):
                self.reset_sensor(key[2:].strip() or None)
            elif key == "q":
                self.request_stop("key")
            if self._stop.is_set():
                return

    def run(self, on_tick: Callable[[Any], None] | None = None) -> LabResult:
        """Pace the loop until stopped (:meth:`start` first); always ends in :meth:`shutdown`."""
        loop = self.loop
        if loop is None:
            raise ConfigError("lab", None, "run() before start()")
        c = self.config.run
        switch = sys.getswitchinterval()
        sys.setswitchinterval(_SWITCH_S)  # the sensor threads get the interpreter lock within 0.2 ms
        if c.engage == "key" or self._key_input is not None or _interactive():
            threading.Thread(target=self._keys, name="forcectl-keys", daemon=True).start()
        gc.collect()
        gc.freeze()  # the set-up's objects out of the collector's sight: a full collection scans only the run's
        pacer = Pacer(c.rate_hz, spin_s=c.spin_s, now=self.clock.now, spin_whole=c.pacing == "spin")
        before = self.backend.before_tick if self.backend is not None else None
        after = self.backend.after_tick if self.backend is not None else None
        kick = self.recorder.kick if self.recorder is not None else None
        actions = self.actions
        t0 = self.clock.now()
        engaged_s = 0.0
        try:
            while not self._stop.is_set():
                pacer.wait()
                if c.duration_s is not None and self.clock.now() - t0 >= c.duration_s:
                    self.request_stop("duration")
                    break
                self._operator(loop)
                if before is not None:
                    before(loop)
                tick = loop.tick(scheduled=pacer.deadline)
                if after is not None:
                    after(loop, tick)
                if actions is not None:
                    actions.step(tick)
                if kick is not None:
                    kick()  # the recording's writer works until the next deadline
                if tick.engaged:
                    engaged_s += loop.dt
                if on_tick is not None:
                    on_tick(tick)
        except Exception as exc:
            self.request_stop(f"error: {exc}")
            raise
        finally:
            sys.setswitchinterval(switch)
            gc.unfreeze()
            self.shutdown()
        return LabResult(
            loop.n_ticks,
            engaged_s,
            loop.n_overruns,
            loop.n_faults,
            self.priority,
            self.config.recording,
            self._stopped_by,
            self.pacing,
        )

    def shutdown(self) -> None:
        """Zero velocity, drill off, robot stopped, recording closed, sensors and backend closed (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        try:
            if self.loop is not None:
                self.loop.stop(self._stopped_by or "shutdown")
                self.loop.close()
            elif self.backend is not None:
                r = self.backend.robot
                r.command_velocity(np.zeros(r.nv), self.clock.now())
                r.stop()
                if self.backend.drill is not None:
                    self.backend.drill.set_enabled(False)
        finally:
            if self.recorder is not None:
                self.recorder.close()
            for s in self.sensors:
                close = getattr(s, "close", None)
                if callable(close):
                    close()
            if self.backend is not None and self.backend.close is not None:
                self.backend.close()
            if self._guard is not None:
                self._guard.stop()
            if self._saved is not None:
                self._saved.restore()


def _scene_options(anatomy: Any, burr_radius_m: float, model: Any) -> dict[str, Any]:
    """The recorder's scene: the anatomy, the drilled bone and the tool following the robot model's joints.

    Without the view extra (scikit-image) only the robot model: the tool frame still follows the joints.
    """
    robot = model if callable(getattr(model, "tool_pose", None)) else None
    try:
        from ..view.drilled import scene_options

        return scene_options(anatomy, burr_radius_m, robot=robot)
    except ImportError:
        return {"robot": robot}
