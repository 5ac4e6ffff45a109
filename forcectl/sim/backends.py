"""The simulated backends of a session: robot, sensors, world physics and the surgeon, around a ControlLoop.

:class:`SimulatedSetup` builds everything a simulated session needs and
advances the physics at 1 kHz; the control tick itself is the
:class:`~forcectl.loop.ControlLoop`'s (see :mod:`forcectl.sim.runner` for the
rates, the frames and the placement of the anatomy). It is also the loop's
drill switch (the simulated burr stops when the safety layer disables the
drill) and its :class:`~forcectl.loop.TickExtras`: the ground-truth columns
``injury_<structure>``, ``operating_true``, ``F_T_true_0..2`` and ``region``.
"""

from __future__ import annotations

import functools
import time
import weakref
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, InputError
from ..twin.anatomy import Anatomy
from ..twin.sdf import SignedDistanceField
from .physics import (
    PHYSICS_BAD_Q,
    PHYSICS_FRAMES,
    PHYSICS_HAND,
    physics_kernel,
    physics_steps,
    sensor_truth_frames,
    tip_kinematics,
    to_base,
    world_step_base,
)
from .plan import DrillingPlan
from .surgeons import SimulatedSurgeon, SurgeonProfile
from .truth import TrueOperating
from .world import Contact, DrillingWorld, Material, default_materials
from .world_state import CONTACT_OUT, STEP_OK

if TYPE_CHECKING:
    from ..controller import TickResult

__all__ = [
    "CONTROL_RATE_HZ",
    "PHYSICS_RATE_HZ",
    "SENSOR_RATE_HZ",
    "SimulatedSetup",
    "placement",
    "tip_kinematics",
    "to_base",
]

PHYSICS_RATE_HZ = 1000.0
CONTROL_RATE_HZ = 500.0
SENSOR_RATE_HZ = 200.0


# -- placement --------------------------------------------------------------------------------------


def _rotation_between(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix turning unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:  # opposite: half turn about any axis perpendicular to a
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


def placement(plan: DrillingPlan, tip_neutral_base: NDArray[np.float64]) -> NDArray[np.float64]:
    """``T_base_from_patient`` (4 x 4): approach direction onto base +z, first entry point at the neutral tip."""
    R = _rotation_between(plan.approach, np.array([0.0, 0.0, 1.0]))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(tip_neutral_base, dtype=np.float64) - R @ plan.regions[0].entry
    return T


# -- the session ------------------------------------------------------------------------------------


_DERIVED: dict[int, tuple[weakref.ref[Anatomy], dict[Any, Any]]] = {}
_DERIVED_ANATOMIES = 8  # anatomies whose derived data are kept (the oldest go first): 4 and their crops


def _forget(aid: int, _ref: object) -> None:
    cache = _DERIVED  # None while the interpreter shuts down
    if cache is not None:
        cache.pop(aid, None)


def derived_data(anatomy: Anatomy, key: Any, build: Callable[[], Any]) -> Any:
    """``build()`` once per (anatomy object, key) in this process: plans and static fields reused across sessions.

    Keyed by the anatomy's identity (anatomies are never modified by a session:
    the world and the twin drill their own copies). Derived data may refer to
    their anatomy (a field keeps it), so the cache is bounded: the last
    ``_DERIVED_ANATOMIES`` anatomies are kept, older entries are dropped; an
    entry also goes when its anatomy is collected. A session's anatomy takes two
    entries (the anatomy, whose plan and crop are kept, and the crop, whose
    fields are kept), so the bound keeps four anatomies' data: sessions that
    alternate between a few anatomies do not rebuild their plans.
    """
    aid = id(anatomy)
    entry = _DERIVED.pop(aid, None)  # re-inserted last: the most recently used
    if entry is None or entry[0]() is not anatomy:
        entry = (weakref.ref(anatomy, functools.partial(_forget, aid)), {})
    _DERIVED[aid] = entry
    while len(_DERIVED) > _DERIVED_ANATOMIES:
        _DERIVED.pop(next(iter(_DERIVED)))
    cache = entry[1]
    if key not in cache:
        cache[key] = build()
    return cache[key]


class SimulatedSetup:
    """Simulated REMS, wrist and drill sensors, drilling world, surgeon and the controller for one session.

    Args:
        anatomy: The true anatomy.
        profile: The surgeon's profile.
        plan: The drilling plan (patient frame).
        assist: Situational-aware gains (False: sigma held at 1).
        seed: Seed of every random stream.
        registration_error_rms: RMS registration error of the twin [m].
        burr_radius: Burr radius [m].
        materials: World materials (None: defaults, scaled by ``hardness_scale``).
        removal_coefficient: Preston coefficient of the world [m/(N*s)].
        hardness_scale: Multiplies the default bone hardness.
        region_time: Time per plan region [s].
        backend: QP backend (None: the solver's default).
        twin_refresh_hz: Bone-field refresh rate of the twin [Hz].
        recovery: Enable the fault-recovery mode (withdrawal after a force fault).
        fixtures: Virtual fixtures of the controller (None: its default, on with the twin; False off).
        deep_share: Share of a critical region's time the surgeon keeps for its deepest level
            (:class:`~forcectl.sim.surgeons.SimulatedSurgeon`; 0: the plan's order).
    """

    def __init__(
        self,
        anatomy: Anatomy,
        profile: SurgeonProfile,
        plan: DrillingPlan,
        *,
        assist: bool,
        seed: int,
        registration_error_rms: float,
        burr_radius: float,
        materials: dict[str, Material] | None,
        removal_coefficient: float,
        hardness_scale: float,
        region_time: float,
        backend: str | None,
        twin_refresh_hz: float,
        recovery: bool = True,
        fixtures: bool | None = None,
        deep_share: float = 0.0,
    ):
        from ..admittance import RobotModel
        from ..hal import SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
        from ..hal.estimation import ForceEstimator
        from ..hal.wrench import WrenchModel
        from ..twin import DigitalTwin

        ss = np.random.SeedSequence(int(seed))
        s_surgeon, s_reg, s_world, s_wrist, s_drill, s_robot = ss.spawn(6)
        self.plan = plan
        self.model = model = RobotModel.rems()
        self.robot = SimulatedREMS(model, seed=int(s_robot.generate_state(1)[0]))
        self._place(plan, registration_error_rms, s_reg)
        if materials is None and hardness_scale != 1.0:
            materials = default_materials(anatomy.structures, hardness_scale=hardness_scale)
        self.world = DrillingWorld(
            anatomy,
            burr_radius=burr_radius,
            materials=materials,
            seed=int(s_world.generate_state(1)[0]),
            removal_coefficient=removal_coefficient,
        )
        self.hand = SimulatedSurgeon(
            profile, plan, np.random.default_rng(s_surgeon), region_time=region_time, deep_share=deep_share
        )
        self.wrist = SimulatedWristSensor(seed=int(s_wrist.generate_state(1)[0]))
        self.drill = SimulatedDrillSensor(seed=int(s_drill.generate_state(1)[0]))
        wmodel = WrenchModel(model)
        self.estimator = ForceEstimator(model, tool_mass=wmodel.tool.mass, tool_com=wmodel.tool.com)
        self.twin = DigitalTwin(
            anatomy, registration=self.T_twin, burr_radius=burr_radius, refresh_rate_hz=twin_refresh_hz
        )
        self._control(len(anatomy.structures), assist, backend, recovery, fixtures)
        # ground truth for `operating_true`: static fields of the true anatomy (exact for the critical
        # structures, which are never drilled) and the world's contact for the bone structures
        band = TrueOperating.band(anatomy, burr_radius)
        fields = derived_data(anatomy, ("true_fields", band), lambda: SignedDistanceField.build(anatomy, band))
        self.truth = TrueOperating(anatomy, fields, burr_radius, self.controller.gain_params.contact_threshold)
        names = anatomy.structures.names
        self.columns: tuple[str, ...] = (
            *(f"injury_{n}" for n in names),
            "operating_true",
            "F_T_true_0",
            "F_T_true_1",
            "F_T_true_2",
            "region",
        )
        self._kinematics(wmodel)
        self.drill_enabled = True  # the interlock: the loop switches it off in the fault state
        self.withdrawing = False  # the simulated surgeon pulls the tool back (recovery)
        self.felt = 0.0  # F_n of the last world step [N]: what the surgeon feels
        self.next_sensor = 0.0  # the next sensor-truth time after the tare [s]
        self.timings = [0.0, 0.0]  # wall seconds in physics_step: the robot's step, the rest (tip, hand, world)

    def _place(self, plan: DrillingPlan, registration_error_rms: float, seed: np.random.SeedSequence) -> None:
        """The anatomy under the neutral tool tip (:func:`placement`), both directions, and the twin's registration."""
        from ..twin.registration import perturbed_registration

        model = self.model
        q0 = np.array(model.q_neutral, dtype=np.float64)
        tip0, _ = model.tool_pose(q0)
        self.T_bp = T_bp = placement(plan, np.asarray(tip0))
        self.R_bp = T_bp[:3, :3].copy()
        t_bp = T_bp[:3, 3].copy()
        self.R_pb = self.R_bp.T.copy()
        self.t_pb = -self.R_pb @ t_bp
        T_pb = np.eye(4)
        T_pb[:3, :3] = self.R_pb
        T_pb[:3, 3] = self.t_pb
        self.aligned = bool(np.allclose(self.R_bp, np.eye(3), atol=0.0, rtol=0.0))
        reg_centre = np.mean([r.waypoints.mean(axis=0) for r in plan.regions], axis=0)
        if registration_error_rms > 0:
            self.T_twin = perturbed_registration(
                np.random.default_rng(seed), registration_error_rms, base=T_pb, centre=reg_centre, radius=10e-3
            )
        else:
            self.T_twin = T_pb.copy()

    def _control(
        self, n_structures: int, assist: bool, backend: str | None, recovery: bool, fixtures: bool | None
    ) -> None:
        """The safety supervisor (watching both sensors) and the controller with the twin."""
        from ..controller import SituationalAwareController
        from ..safety import SafetySupervisor
        from ..safety.recovery import RecoveryMode

        kwargs: dict[str, Any] = {} if backend is None else {"backend": backend}
        # the safety layer watches both sensors (freshness by sequence number, status words, saturation)
        self.supervisor = SafetySupervisor.for_model(
            self.model,
            None,
            1.0 / CONTROL_RATE_HZ,
            sensors=(self.wrist.name, self.drill.name),
            calibrated_ranges={
                self.wrist.name: self.wrist.calibrated_range,
                self.drill.name: self.drill.calibrated_range,
            },
            n_structures=n_structures,
        )
        self.controller = SituationalAwareController(
            self.model,
            twin=self.twin,
            dt=1.0 / CONTROL_RATE_HZ,
            assist=assist,
            safety=self.supervisor,
            recovery=RecoveryMode() if recovery else None,
            fixtures=fixtures,
            **kwargs,
        )

    def _kinematics(self, wmodel: Any) -> None:
        """The compiled kinematics of the tool tip and the wrist sensor (the REMS model is a serial chain)."""
        model = self.model
        tables = model.kernel_tables()
        tables_S = model.kernel_tables(wmodel.sensor_frame)
        if tables is None or tables_S is None:
            raise ConfigError("robot_model", model.source, "the simulator needs the compiled serial-chain kinematics")
        self._tab, self._G, self._row_T = tables
        if tables_S[0] is not self._tab or tables_S[1] != self._G:
            raise ConfigError("robot_model", model.source, "the tool and the wrist sensor need one kinematics table")
        # the physics step's frames and forces: one record (physics_steps reads it whole), its fields viewed
        # once here by name (the record is never replaced, and nothing copies a setup)
        self.frames = frames = np.zeros(1, dtype=PHYSICS_FRAMES)
        fr = frames[0]
        for name, value in (("R_pb", self.R_pb), ("t_pb", self.t_pb), ("R_bp", self.R_bp), ("aligned", self.aligned)):
            fr[name] = value
        fr["rate_hz"], fr["tip_groups"], fr["tip_row"] = PHYSICS_RATE_HZ, self._G, self._row_T
        fr["sensor_row"] = tables_S[2]
        fr["tool_weight"] = np.ascontiguousarray(wmodel.tool.mass * wmodel.tool.gravity, dtype=np.float64)
        fr["tool_com"] = np.ascontiguousarray(wmodel.tool.com, dtype=np.float64)
        self.p_b = frames["p_b"][0]  # tool tip, base frame (written in place each physics step)
        self.R_b = frames["R_b"][0]
        self.p_pat = frames["p_pat"][0]  # tool tip, patient frame, and its finite-difference velocity
        self.v_pat = frames["v_pat"][0]
        self.F_T_b = frames["F_T_b"][0]  # true tissue force and hand wrench, base axes
        self.F_H_b = frames["F_H_b"][0]
        # the tip kernel's arguments after q, bound once (one call per physics step)
        self._tip_args = (
            self._tab,
            self._G,
            self._row_T,
            self.R_pb,
            self.t_pb,
            self.aligned,
            PHYSICS_RATE_HZ,
            self.p_b,
            self.R_b,
            self.p_pat,
            self.v_pat,
        )
        self._q = np.zeros(model.nq)  # the true joints after the last physics step (see _true_q)
        self._q_t = float("nan")  # the robot's time when physics_step wrote them [s]
        self._W_true = frames["W_true"][0]  # both sensors' truth of the last sensor sample (sense, physics_steps)
        self._D_true = frames["D_true"][0]
        # the world's step: its state bytes, its array output and scalar result (a Contact only on request)
        self._world_state = self.world.kernel_state
        self._out = np.zeros(6 + len(self.world.table))
        self._shares = self._out[CONTACT_OUT["structure_forces"]]
        self._step: tuple[int, float, float, float, float, int, int] = (STEP_OK, 0.0, 0.0, 0.0, 0.0, 0, -1)
        self._t_step: float | None = None
        self._withdrawal = frames["withdrawal"][0]
        self._withdrawal[:] = self.hand.withdrawal_wrench()
        self._hand_state = self.hand.kernel_state  # the hand's records (the physics kernel steps it)
        self._h_pat = frames["h_pat"][0]  # the plan's hand wrench of the last physics step, patient axes
        # injured voxels per structure: they change only on a step that reports new injury (read then, once)
        self._injuries: list[int] | None = None

    # -- the drill switch (ControlLoop's DrillSwitch) ---------------------------------------------
    def set_enabled(self, on: bool) -> None:
        """The safety interlock of the simulated drill motor."""
        self.drill_enabled = bool(on)

    # -- the surgeon's withdrawal (the operator's fault handling) ---------------------------------------
    def steer_withdrawal(self) -> None:
        """Aim the withdrawal pull at the tissue force the surgeon feels now.

        The pull (:meth:`~forcectl.sim.surgeons.SimulatedSurgeon.withdrawal_wrench`)
        goes between the plan's approach and the direction of the true tissue
        force of the last physics step (patient axes), so a burr wedged sideways is
        pulled out of the wall and not only along the approach. The operator calls
        this on every control tick while :attr:`withdrawing`; the physics steps use
        the pull in place.
        """
        self._withdrawal[:] = self.hand.withdrawal_wrench(self.R_pb @ self.F_T_b)

    # -- physics -------------------------------------------------------------------------------------
    def _true_q(self) -> NDArray[np.float64]:
        """The robot's true joints: the copy :meth:`physics_step` took when it made the robot's last step, else ``true_q``.

        The copy is a writable array: compiled code takes one faster than the
        robot's read-only :attr:`~forcectl.hal.SimulatedREMS.true_q` (the values are the same).
        """
        return self._q if self._q_t == self.robot.t else self.robot.true_q

    def tip_step(self) -> bool:
        """Tool-tip pose and its patient-frame position and velocity at the true joints (False: non-finite q)."""
        return bool(tip_kinematics(self._true_q(), *self._tip_args))

    def sense(self, t: float) -> None:
        """Feed the true wrist and drill wrenches at the true joints to the simulated sensors (at time ``t`` [s])."""
        q = self._true_q()
        if not sensor_truth_frames(self.frames, q, self._tab):
            raise InputError("robot.true_q", "non-finite true joint state of the simulated robot", value=q.tolist())
        self.feed_sensors(t)

    def feed_sensors(self, t: float) -> None:
        """Feed the sensors the true wrenches of the last sensor sample (:meth:`physics_steps`' or :meth:`sense`'s)."""
        self.wrist.set_truth(t, self._W_true)
        self.drill.set_truth(t, self._D_true)

    def physics_step(self, t: float, dt: float) -> None:
        """One 1 kHz step: robot, tip kinematics, hand, world (true contact), forces into base axes.

        The hand is the plan's, or the withdrawal pull while :attr:`withdrawing`
        (the surgeon's state advances either way); the burr removes bone only
        while the surgeon runs it and the safety interlock allows it. After the
        robot's step, one compiled call (:func:`~forcectl.sim.physics.physics_kernel`)
        takes the rest; a stage it did not take goes through its validated method
        (:meth:`_untaken`).
        """
        pc = time.perf_counter
        c0 = pc()
        robot = self.robot
        q = self._q
        robot.advance(dt, q)  # the new true joints into q, in the step's kernel call
        self._q_t = robot.t
        c1 = pc()
        hand = self.hand
        noise, ni = hand.kernel_noise
        on = self.drill_enabled and hand.drill_on
        stage, _status, ni, region, res = physics_kernel(
            q,
            *self._tip_args,
            *self._hand_state,
            noise,
            ni,
            t,
            dt,
            self.felt,
            self._h_pat,
            self.withdrawing,
            self._withdrawal,
            self._world_state,
            on,
            self._out,
            self.R_bp,
            self.F_T_b,
            self.F_H_b,
        )
        if stage:
            res = self._untaken(stage, res, t, dt, on, ni, region)
        else:
            hand.kernel_stepped(ni, region)
        self._step = res
        self._t_step = t
        if res[5]:  # new injured voxels: the counts are read again when a row asks for them
            self._injuries = None
        self.felt = res[1]
        tm = self.timings
        tm[0] += c1 - c0
        tm[1] += pc() - c1

    def physics_steps(
        self, t_start: float, k: int, k_end: int, dt: float, next_sensor: float, sensor_period: float
    ) -> tuple[int, float, float | None]:
        """The physics steps ``k + 1 ... k_end`` (step ``m`` at ``t_start + m * dt`` [s]) in one compiled call.

        The same steps as one :meth:`physics_step` each
        (:func:`~forcectl.sim.physics.physics_steps`: the robot's step, the tip,
        the hand, the world), bit for bit. At a step at which a sensor sample is
        due (``t >= next_sensor - 1e-9``) the call also takes both sensors' true
        wrenches of that step (what :meth:`sense` would take there), for
        :meth:`feed_sensors` after the call; it stops after that step when
        another sample could fall due before ``k_end``. A stage the kernel did not
        take goes through the validated methods (:meth:`_untaken`), as in
        :meth:`physics_step`.

        Returns:
            ``(k, next_sensor, sensor_t)``: the last step made, the next sensor
            time [s] (advanced by ``sensor_period`` when a sample was due), and
            the time [s] of the step whose sample was due (``t_start + m * dt``;
            its truth taken, to be fed with :meth:`feed_sensors`), or None.
        """
        c0 = time.perf_counter()
        robot, hand = self.robot, self.hand
        noise, ni = hand.kernel_noise
        on = self.drill_enabled and hand.drill_on
        k0 = k
        k, stage, _status, ni, region, res, injured, felt, next_sensor, sensor_k = physics_steps(
            self.frames, self._tab, *robot.kernel_steps(dt, k_end - k), self._q, *self._hand_state, noise, ni,
            t_start, k, k_end, dt, self.felt, self.withdrawing, self._world_state, on, self._out, next_sensor,
            sensor_period,
        )  # fmt: skip
        robot.kernel_stepped(dt, k - k0)
        self._q_t = robot.t
        if region >= 0:
            hand.kernel_stepped(ni, region)
        self.felt = felt
        if injured:  # new injured voxels: the counts are read again when a row asks for them
            self._injuries = None
        t = t_start + k * dt
        if stage:  # step k through the validated methods, then its sensor check
            res = self._untaken(stage, res, t, dt, on, ni, region)
            if res[5]:
                self._injuries = None
            self.felt = res[1]
            if t >= next_sensor - 1e-9:  # the kernel stopped before this step's truth: take it here
                next_sensor += sensor_period
                if not sensor_truth_frames(self.frames, self._q, self._tab):
                    raise InputError("robot.true_q", "non-finite true joint state", value=self._q.tolist())
                sensor_k = k
        self._step = res
        self._t_step = t
        self.timings[1] += time.perf_counter() - c0
        return k, next_sensor, (t_start + sensor_k * dt if sensor_k >= 0 else None)

    def _untaken(
        self,
        stage: int,
        res: tuple[int, float, float, float, float, int, int],
        t: float,
        dt: float,
        on: bool,
        ni: int,
        region: int,
    ) -> tuple[int, float, float, float, float, int, int]:
        """The stages of a physics step the kernel did not take, through the validated methods.

        ``stage`` is the kernel's ``PHYSICS_*`` code: non-finite joints raise; a
        hand that did not step (a random draw due, or a refused value) steps
        through :meth:`~forcectl.sim.surgeons.SimulatedSurgeon.hand_wrench` (which
        draws, or raises naming the value), then the world; a refused world step
        (its state untouched, ``res`` the kernel's world result) raises through
        :meth:`~forcectl.sim.world.DrillingWorld.step`. Returns the world step's result.
        """
        p_pat, v_pat = self.p_pat, self.v_pat
        if stage == PHYSICS_BAD_Q:
            q = self._q
            raise InputError("robot.true_q", "non-finite true joint state of the simulated robot", value=q.tolist())
        if stage == PHYSICS_HAND:
            F_H_p = self.hand.hand_wrench(t, p_pat, v_pat, self.felt)
            if self.withdrawing:
                F_H_p = self._withdrawal
            res = world_step_base(
                self._world_state,
                p_pat,
                v_pat,
                t,
                dt,
                on,
                self._out,
                self.R_bp,
                self.aligned,
                F_H_p,
                self.F_T_b,
                self.F_H_b,
            )
        else:  # PHYSICS_WORLD: the hand stepped in the kernel, the world refused
            self.hand.kernel_stepped(ni, region)
        if res[0] != STEP_OK:  # refused, the state untouched: the world's validated step raises its error
            self.world.step(t, dt, p_pat, v_pat, on)
        return res

    @property
    def contact(self) -> Contact | None:
        """The :class:`~forcectl.sim.world.Contact` of the last physics step (built on request), None before the first."""
        if self._t_step is None:
            return None
        _status, Fn, depth, rate, removed, new_inj, material = self._step
        out = self._out
        name = self.world.table.names[material] if material >= 0 else None
        f, n = out[CONTACT_OUT["force"]].copy(), out[CONTACT_OUT["normal"]].copy()
        return Contact(self._t_step, f, Fn, depth, rate, n, name, self._shares.copy(), removed, new_inj)

    def operating_true(self, force_norm: float) -> str:
        """The true operating structure at the tip after the last physics step ("" for none; ``operating_true``)."""
        return self.truth.operating(self.p_pat, force_norm, self._shares, self._step[2])

    # -- TickExtras ------------------------------------------------------------------------------------
    def values(self, tick: TickResult) -> list[Any]:
        """The ground-truth columns of this tick (:attr:`columns` order)."""
        injuries = self._injuries
        if injuries is None:
            injuries = self._injuries = self.world.injury_counts.tolist()
        return [*injuries, self.operating_true(tick.force_norm), *self.F_T_b.tolist(), self.hand.region]
