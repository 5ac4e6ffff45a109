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
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..admittance._chain import frame_pose_kernel
from .surgeon_kernel import HandStatus, surgeon_step
from .world_kernel import world_step
from .world_state import STEP_OK

__all__ = [
    "PHYSICS_BAD_Q",
    "PHYSICS_HAND",
    "PHYSICS_OK",
    "PHYSICS_WORLD",
    "physics_kernel",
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
