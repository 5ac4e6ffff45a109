"""The compiled physics step of a simulated session: tool tip, hand and world in one kernel call.

A session (:class:`~forcectl.sim.backends.SimulatedSetup`) advances the
physics at 1 kHz. After the robot's step (:meth:`~forcectl.hal.SimulatedREMS.advance`,
which writes the new true joints into the setup's array), one call of
:func:`physics_kernel` composes the concepts' own kernel entry points, in the
order the separate calls had:

1. :func:`tip_kinematics`: the tool-tip pose (base frame), its patient-frame
   position and finite-difference velocity;
2. :func:`~forcectl.sim.surgeon_kernel.surgeon_step`: the surgeon's hand wrench
   (patient axes) on the hand's records
   (:attr:`~forcectl.sim.surgeons.SimulatedSurgeon.kernel_state`);
3. :func:`~forcectl.sim.world_kernel.world_step`: the true contact, erosion and
   injury on the world's state bytes (:attr:`~forcectl.sim.world.DrillingWorld.kernel_state`);
4. :func:`to_base`: the tissue force and the hand wrench (the plan's, or the
   withdrawal pull while the surgeon withdraws) into base axes.

Every entry point checks its own values and changes nothing when it refuses,
so the kernel stops at the first stage that does not step and says which one
(:data:`PHYSICS_OK`, :data:`PHYSICS_BAD_Q`, :data:`PHYSICS_HAND`,
:data:`PHYSICS_WORLD`, with the stage's own status). A refused hand step is also
how the hand asks for its random draws, which stay in Python in the stream's
order: the setup then calls the hand's validated method
(:meth:`~forcectl.sim.surgeons.SimulatedSurgeon.hand_wrench`), which draws and
steps, and the world through :func:`world_step_base`. The values are the same
either way, bit for bit: the same kernels run on the same values in the same
order.

A session calls :func:`physics_steps` instead, once per control period: it makes
the robot's step (:func:`~forcectl.hal.sim_rems.rems_step`) and then
:func:`physics_kernel` for each physics step up to the next control tick; at
a step at which a sensor sample is due it also computes both sensors' true
wrenches of that step (:func:`sensor_truth_frames`), which the caller feeds to
the sensors after the call. The tip's frames, the forces it reads and writes
and the sensor truth are one :data:`PHYSICS_FRAMES` record.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..admittance._chain import frame_pose_kernel
from ..hal.sim_rems import rems_step
from ..hal.wrench import sensor_truth_q
from .surgeon_kernel import HandStatus, surgeon_step
from .world_kernel import world_step
from .world_state import STEP_OK

__all__ = [
    "PHYSICS_FRAMES",
    "PHYSICS_BAD_Q",
    "PHYSICS_HAND",
    "PHYSICS_OK",
    "PHYSICS_WORLD",
    "physics_kernel",
    "physics_steps",
    "sensor_truth_frames",
    "tip_kinematics",
    "to_base",
    "world_step_base",
]

#: The step was taken: the tip, the hand, the world and the base-frame forces are written.
PHYSICS_OK = 0
#: The true joints are not finite: nothing was written.
PHYSICS_BAD_Q = 1
#: The hand did not step (its :class:`~forcectl.sim.surgeon_kernel.HandStatus` is returned): the tip is written.
PHYSICS_HAND = 2
#: The world refused the step (its status is returned): the tip and the hand are written, the world is not.
PHYSICS_WORLD = 3

_HAND_OK = int(HandStatus.OK)

#: The frames and forces a session's physics step reads and writes (one record, owned by the simulated
#: backends, :class:`~forcectl.sim.backends.SimulatedSetup`; the arrays of :func:`physics_kernel` are its fields).
PHYSICS_FRAMES = np.dtype(
    [
        ("R_pb", np.float64, (3, 3)),  # rotation base -> patient (the true placement)
        ("t_pb", np.float64, (3,)),  # translation base -> patient [m]
        ("R_bp", np.float64, (3, 3)),  # rotation patient -> base
        ("aligned", np.bool_),  # R_pb is the identity (the rotations are skipped)
        ("rate_hz", np.float64),  # physics rate [Hz] (the tip velocity's finite difference)
        ("tip_groups", np.int64),  # the tool tip's compiled kinematics: the table's group count G ...
        ("tip_row", np.int64),  # ... and its frame row (RobotModel.kernel_tables)
        ("p_b", np.float64, (3,)),  # tool tip, base frame [m]
        ("R_b", np.float64, (3, 3)),  # tool rotation, base frame
        ("p_pat", np.float64, (3,)),  # tool tip, patient frame [m]
        ("v_pat", np.float64, (3,)),  # its finite-difference velocity [m/s]
        ("F_T_b", np.float64, (3,)),  # true tissue force on the tool, base axes [N]
        ("F_H_b", np.float64, (6,)),  # the hand wrench, base axes [N, N*m]
        ("h_pat", np.float64, (6,)),  # the plan's hand wrench of the last step, patient axes [N, N*m]
        ("withdrawal", np.float64, (6,)),  # the withdrawal pull, patient axes [N, N*m]
        ("sensor_row", np.int64),  # the wrist sensor frame's row of the kinematics table (tip_groups groups)
        ("tool_weight", np.float64, (3,)),  # m g of the tool below the wrist sensor, base axes [N]
        ("tool_com", np.float64, (3,)),  # its centre of mass, wrist-sensor frame [m]
        ("sensor_pose", np.float64, (4, 3)),  # scratch: the wrist sensor's position and rotation, base frame
        ("W_true", np.float64, (6,)),  # the true wrist wrench of the last sensor sample, sensor frame [N, N*m]
        ("D_true", np.float64, (6,)),  # the true drill wrench of the last sensor sample, tool frame [N, N*m]
    ],
    align=True,
)


@njit
def sensor_truth_frames(frames: NDArray[np.void], q: NDArray[np.float64], tab: NDArray[np.float64]) -> bool:
    """Both sensors' true wrenches at the joints ``q`` into the record's ``W_true`` and ``D_true``.

    :func:`~forcectl.hal.wrench.sensor_truth_q` on the record's tool-tip pose and
    forces (``p_b``, ``R_b``, ``F_H_b``, ``F_T_b``) of the physics step that made
    ``q``. Returns False, writing nothing, for a non-finite ``q``.
    """
    fr = frames[0]
    S = fr["sensor_pose"]
    return sensor_truth_q(
        q, tab, fr["tip_groups"], fr["sensor_row"], fr["p_b"], fr["R_b"], fr["F_H_b"], fr["F_T_b"],
        fr["tool_weight"], fr["tool_com"], S, fr["W_true"], fr["D_true"],
    )  # fmt: skip


@njit
def tip_kinematics(
    q: NDArray[np.float64],
    tab: NDArray[np.float64],
    G: int,
    row: int,
    R_pb: NDArray[np.float64],
    t_pb: NDArray[np.float64],
    aligned: bool,
    rate: float,
    p_b: NDArray[np.float64],
    R_b: NDArray[np.float64],
    p_pat: NDArray[np.float64],
    v_pat: NDArray[np.float64],
) -> bool:
    """Tool-tip pose (base, into ``p_b``, ``R_b``), its patient-frame position and finite-difference velocity.

    ``p_pat <- R_pb p_b + t_pb`` (``p_b + t_pb`` when ``aligned``), ``v_pat <-
    (p_pat_new - p_pat_old) * rate``: one physics step's kinematics in one call.
    Returns False for a non-finite ``q``.
    """
    ok: bool = frame_pose_kernel(q, tab, G, row, p_b, R_b)
    for i in range(3):
        if aligned:
            x = p_b[i] + t_pb[i]
        else:
            x = R_pb[i, 0] * p_b[0] + R_pb[i, 1] * p_b[1] + R_pb[i, 2] * p_b[2] + t_pb[i]
        v_pat[i] = (x - p_pat[i]) * rate
        p_pat[i] = x
    return ok


@njit
def to_base(
    R_bp: NDArray[np.float64],
    aligned: bool,
    f_pat: NDArray[np.float64],
    h_pat: NDArray[np.float64],
    F_T_b: NDArray[np.float64],
    F_H_b: NDArray[np.float64],
) -> None:
    """Tissue force (3,) and hand wrench (6,) from patient to base axes, into ``F_T_b``, ``F_H_b``."""
    for i in range(3):
        if aligned:
            F_T_b[i] = f_pat[i]
            F_H_b[i] = h_pat[i]
            F_H_b[3 + i] = h_pat[3 + i]
        else:
            F_T_b[i] = R_bp[i, 0] * f_pat[0] + R_bp[i, 1] * f_pat[1] + R_bp[i, 2] * f_pat[2]
            F_H_b[i] = R_bp[i, 0] * h_pat[0] + R_bp[i, 1] * h_pat[1] + R_bp[i, 2] * h_pat[2]
            F_H_b[3 + i] = R_bp[i, 0] * h_pat[3] + R_bp[i, 1] * h_pat[4] + R_bp[i, 2] * h_pat[5]


@njit
def world_step_base(
    state: NDArray[np.uint8],
    p_pat: NDArray[np.float64],
    v_pat: NDArray[np.float64],
    t: float,
    dt: float,
    drill_on: bool,
    out: NDArray[np.float64],
    R_bp: NDArray[np.float64],
    aligned: bool,
    h_pat: NDArray[np.float64],
    F_T_b: NDArray[np.float64],
    F_H_b: NDArray[np.float64],
) -> tuple[int, float, float, float, float, int, int]:
    """The world's physics step (:func:`~forcectl.sim.world_kernel.world_step`), then forces into base axes.

    ``world_step`` on the world's state bytes (its result, ``out`` its array
    output); when the step was taken, the tissue force ``out[:3]`` and the hand
    wrench ``h_pat`` into ``F_T_b``, ``F_H_b`` (:func:`to_base`).
    """
    res = world_step(state, p_pat, v_pat, t, dt, drill_on, out)
    if res[0] == STEP_OK:
        to_base(R_bp, aligned, out, h_pat, F_T_b, F_H_b)
    return res


@njit
def physics_kernel(
    q: NDArray[np.float64],
    tab: NDArray[np.float64],
    G: int,
    row: int,
    R_pb: NDArray[np.float64],
    t_pb: NDArray[np.float64],
    aligned: bool,
    rate: float,
    p_b: NDArray[np.float64],
    R_b: NDArray[np.float64],
    p_pat: NDArray[np.float64],
    v_pat: NDArray[np.float64],
    surgeon: NDArray[np.uint8],
    regions: NDArray[np.uint8],
    waypoints: NDArray[np.float64],
    noise: NDArray[np.float64],
    ni: int,
    t: float,
    dt: float,
    felt: float,
    h_pat: NDArray[np.float64],
    withdrawing: bool,
    withdrawal: NDArray[np.float64],
    state: NDArray[np.uint8],
    drill_on: bool,
    out: NDArray[np.float64],
    R_bp: NDArray[np.float64],
    F_T_b: NDArray[np.float64],
    F_H_b: NDArray[np.float64],
) -> tuple[int, int, int, int, tuple[int, float, float, float, float, int, int]]:
    """One physics step after the robot's: tip kinematics, the hand, the world, the forces in base axes.

    The arguments are the stages' own, flat (a tuple argument costs the
    dispatcher more than its elements one by one):

    * ``q`` to ``v_pat``: :func:`tip_kinematics` (``q`` the true joints after the
      robot's step; ``p_b``, ``R_b``, ``p_pat``, ``v_pat`` written in place);
    * ``surgeon`` to ``felt``, ``h_pat``: :func:`~forcectl.sim.surgeon_kernel.surgeon_step`
      on the hand's records (``noise[ni]`` the next drift triple, ``felt`` the
      last step's F_n [N], ``h_pat`` receives the plan's hand wrench, patient axes;
      ``dt`` [s] is the world's step);
    * ``withdrawing``, ``withdrawal``: while the surgeon pulls the tool back, the
      withdrawal wrench (6,) is the one passed on instead of ``h_pat``;
    * ``state``, ``drill_on``, ``out``: :func:`~forcectl.sim.world_kernel.world_step`
      on the world's state bytes;
    * ``R_bp``, ``F_T_b``, ``F_H_b``: :func:`to_base`, written when the step is taken.

    Returns:
        ``(stage, hand status, next noise index, region, world result)``: ``stage``
        one of the ``PHYSICS_*`` codes; the world result is ``world_step``'s
        (the status ``STEP_OK`` and zeros when the world did not run).
    """
    skipped = (STEP_OK, 0.0, 0.0, 0.0, 0.0, 0, -1)
    if not tip_kinematics(q, tab, G, row, R_pb, t_pb, aligned, rate, p_b, R_b, p_pat, v_pat):
        return PHYSICS_BAD_Q, _HAND_OK, ni, 0, skipped
    status, ni, region = surgeon_step(surgeon, regions, waypoints, noise, ni, t, p_pat, v_pat, felt, h_pat)
    if status != _HAND_OK:
        return PHYSICS_HAND, status, ni, region, skipped
    res = world_step_base(
        state, p_pat, v_pat, t, dt, drill_on, out, R_bp, aligned, withdrawal if withdrawing else h_pat, F_T_b, F_H_b
    )
    if res[0] != STEP_OK:
        return PHYSICS_WORLD, status, ni, region, res
    return PHYSICS_OK, status, ni, region, res


@njit
def physics_steps(
    frames: NDArray[np.void],
    tab: NDArray[np.float64],
    X: NDArray[np.float64],
    row: int,
    u: NDArray[np.float64],
    lim: NDArray[np.float64],
    tau: float,
    stopped: bool,
    t_robot: float,
    command_t: float,
    command_timeout_s: float,
    q: NDArray[np.float64],
    surgeon: NDArray[np.uint8],
    regions: NDArray[np.uint8],
    waypoints: NDArray[np.float64],
    noise: NDArray[np.float64],
    ni: int,
    t_start: float,
    k: int,
    k_end: int,
    dt: float,
    felt: float,
    withdrawing: bool,
    state: NDArray[np.uint8],
    drill_on: bool,
    out: NDArray[np.float64],
    next_sensor: float,
    sensor_period: float,
) -> tuple[int, int, int, int, int, tuple[int, float, float, float, float, int, int], bool, float, float, int]:
    """The physics steps ``k + 1 ... k_end`` of a session in one call: each the robot's step, then :func:`physics_kernel`.

    Step ``m`` is at ``t = t_start + m * dt`` [s]. The robot steps by
    :func:`~forcectl.hal.sim_rems.rems_step` on its :class:`~forcectl.hal.sim_rems.RemsSteps`
    (``X`` to ``command_timeout_s``; the new joints into ``q``), then the tip,
    the hand and the world step on ``frames`` (one :data:`PHYSICS_FRAMES`
    record) and the concepts' own state, exactly as one
    :meth:`~forcectl.sim.backends.SimulatedSetup.physics_step` per step does
    (``felt`` [N] the last step's F_n, passed on from step to step). At a step
    at which a sensor sample is due (``t >= next_sensor - 1e-9``; ``next_sensor``
    then advances by ``sensor_period``) both sensors' true wrenches of that
    step go into the record (:func:`sensor_truth_frames`), for the caller to
    feed the sensors after the call. The call stops after that step if another
    sample could fall due before ``k_end`` (one sample per call), and at a step
    a stage did not take.

    Returns:
        ``(k, stage, hand status, ni, region, world result, injured, felt,
        next_sensor, sensor_k)``: ``k`` the last step begun (the robot made
        ``k - k_in`` steps); ``stage`` the ``PHYSICS_*`` code of step ``k``
        (:data:`PHYSICS_OK` when every step was taken); ``ni`` and ``region`` the
        hand's after its last step (``region`` -1 when none was taken and the
        stage is :data:`PHYSICS_BAD_Q`); the last world result; ``injured``
        True when a step reported new injured voxels; ``felt`` the last taken
        step's F_n [N]; ``sensor_k`` the step whose sample was due (its truth in
        the record), -1 for none.
    """
    fr = frames[0]
    R_pb, t_pb, R_bp = fr["R_pb"], fr["t_pb"], fr["R_bp"]
    aligned, rate, G, tip_row = fr["aligned"], fr["rate_hz"], fr["tip_groups"], fr["tip_row"]
    p_b, R_b, p_pat, v_pat = fr["p_b"], fr["R_b"], fr["p_pat"], fr["v_pat"]
    F_T_b, F_H_b, h_pat, withdrawal = fr["F_T_b"], fr["F_H_b"], fr["h_pat"], fr["withdrawal"]
    res = (STEP_OK, 0.0, 0.0, 0.0, 0.0, 0, -1)
    injured = False
    region_done = -1
    ni_done = ni
    sensor_k = -1
    stage = PHYSICS_OK
    status = _HAND_OK
    while k < k_end:
        k += 1
        t = t_start + k * dt
        rems_step(X, row, u, lim, dt, tau, stopped, t_robot, command_t, command_timeout_s, q)
        row += 1
        t_robot += dt
        stage, status, ni, region, res = physics_kernel(
            q, tab, G, tip_row, R_pb, t_pb, aligned, rate, p_b, R_b, p_pat, v_pat, surgeon, regions, waypoints,
            noise, ni, t, dt, felt, h_pat, withdrawing, withdrawal, state, drill_on, out, R_bp, F_T_b, F_H_b,
        )  # fmt: skip
        if stage != PHYSICS_OK:
            if stage == PHYSICS_BAD_Q:
                ni, region = ni_done, region_done
            break
        ni_done, region_done = ni, region
        if res[5]:
            injured = True
        felt = res[1]
        if t >= next_sensor - 1e-9:
            next_sensor += sensor_period
            sensor_truth_frames(frames, q, tab)  # q is finite: the step was taken
            sensor_k = k
            if t_start + k_end * dt >= next_sensor - 1e-9:  # the next sample could fall in this call
                break
    return k, stage, status, ni, region, res, injured, felt, next_sensor, sensor_k
