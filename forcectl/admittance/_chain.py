"""Compiled forward kinematics and frame Jacobian of a chain of 1-DOF joints (one implementation).

:class:`~forcectl.admittance.RobotModel` builds a :class:`ChainTables` once from its
Pinocchio model when every joint is a revolute or prismatic joint with one
position coordinate (``JointModelR{X,Y,Z}``, ``P{X,Y,Z}``, ``RevoluteUnaligned``,
``PrismaticUnaligned``; tree-shaped models are fine, every joint only needs its
parent). Its ``tool_pose``, ``frame_pose``, ``jacobian`` and ``tip_and_jacobian``
then call the kernels below; other models keep using Pinocchio.

Tables (all float64 so that one array carries them, one argument less per call; the
integers are stored exactly):

``geo`` (njoints + nframes, 19), one row per joint (row 0 is Pinocchio's
"universe") followed by one row per frame:

* joint row: ``R`` of the joint placement in its parent (9, row-major), its
  translation (3), the joint axis in the joint frame (3), and the kind code
  (0: universe, 1: revolute, 2: prismatic);
* frame row: ``R`` of the frame placement in its parent joint (9), translation
  (3), then 0, 0, 0, 0.

Columns 16-18 (the topology): for a joint row ``[parent joint, idx_q, idx_v]``;
for a frame row ``[parent joint, -1, -1]``.

Both live in one array ``tab`` (one argument per kernel call, which is what a
call costs): rows ``0 .. njoints`` are the workspace (the world placement of each
joint, R row-major then p, in columns 0-11, and a scratch row), rows
``G + i`` with ``G = njoints + 1`` are the table rows above.

Joint motion (Pinocchio's conventions): ``oMi = oMparent * placement * M_j(q)``
with ``M_j`` a rotation by q about the axis (revolute) or a translation by q
along it (prismatic); ``oMf = oMi[parent] * frame placement``. The Jacobian is
the frame Jacobian in LOCAL_WORLD_ALIGNED (origin at the frame, world axes,
linear rows first): for a joint on the frame's support with world axis
``w`` and origin ``o``, the column is ``[w x (p_f - o); w]`` (revolute) or
``[w; 0]`` (prismatic); other columns are zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit

__all__ = ["ChainTables", "chain_tables", "frame_pose_kernel", "frame_jacobian_kernel"]

_KIND_UNIVERSE = 0.0
_KIND_REVOLUTE = 1.0
_KIND_PRISMATIC = 2.0
_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True, eq=False)
class ChainTables:
    """The kinematic tables of one model (see the module docstring).

    Attributes:
        tab: Workspace rows then table rows.
        G: Index of the first table row (njoints + 1).
        njoints: Number of joints including Pinocchio's universe.
    """

    tab: NDArray[np.float64]
    G: int
    njoints: int

    def frame_row(self, frame_id: int) -> int:
        """Row of ``tab`` holding the frame with this Pinocchio id."""
        return self.G + self.njoints + frame_id


def _joint_kind_axis(joint: Any) -> tuple[float, tuple[float, float, float]] | None:
    """(kind, axis) of a supported 1-DOF joint, None for any other joint type."""
    if joint.nq != 1 or joint.nv != 1:
        return None
    name = joint.shortname()
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return _KIND_REVOLUTE, _AXES[name[-1]]
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return _KIND_PRISMATIC, _AXES[name[-1]]
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(joint.extract().axis, dtype=np.float64).reshape(3)
        kind = _KIND_REVOLUTE if "Revolute" in name else _KIND_PRISMATIC
        return kind, (float(axis[0]), float(axis[1]), float(axis[2]))
    return None


def chain_tables(model: Any) -> ChainTables | None:
    """Tables for the compiled kernels of a Pinocchio model, or None when a joint is not supported."""
    nj = int(model.njoints)
    nf = int(model.nframes)
    geo = np.zeros((nj + nf, 19))
    topo = geo[:, 16:]
    topo[:] = -1.0
    topo[0, 0] = 0.0
    for j in range(1, nj):
        ka = _joint_kind_axis(model.joints[j])
        if ka is None:
            return None
        M = model.jointPlacements[j]
        geo[j, :9] = np.asarray(M.rotation).reshape(9)
        geo[j, 9:12] = np.asarray(M.translation)
        geo[j, 12:15] = ka[1]
        geo[j, 15] = ka[0]
        parent = int(model.parents[j])
        if not 0 <= parent < j:
            return None
        topo[j] = (parent, int(model.joints[j].idx_q), int(model.joints[j].idx_v))
    for k in range(nf):
        fr = model.frames[k]
        M = fr.placement
        geo[nj + k, :9] = np.asarray(M.rotation).reshape(9)
        geo[nj + k, 9:12] = np.asarray(M.translation)
        topo[nj + k, 0] = int(fr.parentJoint)
    tab = np.concatenate([np.zeros((nj + 1, 19)), geo])
    return ChainTables(tab, nj + 1, nj)


@njit
def _forward(q: Any, tab: Any, G: int, last: int) -> None:
    """World placements of joints 1..last into the workspace rows (a parent comes before its child)."""
    ws = tab
    ws[0, :12] = 0.0
    ws[0, 0] = 1.0
    ws[0, 4] = 1.0
    ws[0, 8] = 1.0
    for j in range(1, last + 1):
        g = G + j
        par = int(tab[g, 16])
        qj = q[int(tab[g, 17])]
        ax = tab[g, 12]
        ay = tab[g, 13]
        az = tab[g, 14]
        # local placement L = placement * M_j(q): Lr = Pr @ Rj, Lp = Pp (+ Pr @ axis q if prismatic)
        lr = ws[G - 1, :9]  # scratch row: the local placement
        lp = ws[G - 1, 9:12]
        if tab[g, 15] == 1.0:
            c = math.cos(qj)
            s = math.sin(qj)
            t = 1.0 - c
            # Rodrigues for a unit axis; exact zeros and ones for the axis-aligned joints
            r00 = c + t * ax * ax if ax != 0.0 else c
            r11 = c + t * ay * ay if ay != 0.0 else c
            r22 = c + t * az * az if az != 0.0 else c
            if ax == 1.0:
                r00 = 1.0
            if ay == 1.0:
                r11 = 1.0
            if az == 1.0:
                r22 = 1.0
            r01 = t * ax * ay - s * az
            r02 = t * ax * az + s * ay
            r10 = t * ax * ay + s * az
            r12 = t * ay * az - s * ax
            r20 = t * ax * az - s * ay
            r21 = t * ay * az + s * ax
            for i in range(3):
                p0 = tab[g, 3 * i]
                p1 = tab[g, 3 * i + 1]
                p2 = tab[g, 3 * i + 2]
                lr[3 * i] = p0 * r00 + p1 * r10 + p2 * r20
                lr[3 * i + 1] = p0 * r01 + p1 * r11 + p2 * r21
                lr[3 * i + 2] = p0 * r02 + p1 * r12 + p2 * r22
                lp[i] = tab[g, 9 + i]
        else:
            for i in range(3):
                lr[3 * i] = tab[g, 3 * i]
                lr[3 * i + 1] = tab[g, 3 * i + 1]
                lr[3 * i + 2] = tab[g, 3 * i + 2]
                lp[i] = tab[g, 9 + i] + (tab[g, 3 * i] * ax + tab[g, 3 * i + 1] * ay + tab[g, 3 * i + 2] * az) * qj
        # world placement: oR = oR_par @ Lr, op = op_par + oR_par @ Lp
        for i in range(3):
            a0 = ws[par, 3 * i]
            a1 = ws[par, 3 * i + 1]
            a2 = ws[par, 3 * i + 2]
            for k in range(3):
                ws[j, 3 * i + k] = a0 * lr[k] + a1 * lr[3 + k] + a2 * lr[6 + k]
            ws[j, 9 + i] = ws[par, 9 + i] + (a0 * lp[0] + a1 * lp[1] + a2 * lp[2])


@njit
def _frame_into(tab: Any, row: int, p: Any, R: Any) -> None:
    """p, R of the frame in ``row`` from the joint placements in the workspace rows."""
    par = int(tab[row, 16])
    for i in range(3):
        a0 = tab[par, 3 * i]
        a1 = tab[par, 3 * i + 1]
        a2 = tab[par, 3 * i + 2]
        for k in range(3):
            R[i, k] = a0 * tab[row, k] + a1 * tab[row, 3 + k] + a2 * tab[row, 6 + k]
        p[i] = tab[par, 9 + i] + (a0 * tab[row, 9] + a1 * tab[row, 10] + a2 * tab[row, 11])


@njit
def _finite(q: Any) -> bool:
    for i in range(q.shape[0]):
        if not math.isfinite(q[i]):
            return False
    return True


@njit
def frame_pose_kernel(q: Any, tab: Any, G: int, row: int, p: Any, R: Any) -> bool:
    """World position ``p`` (3,) and rotation ``R`` (3, 3) of one frame at q, written in place.

    ``row`` is the frame's row of ``tab`` (:meth:`ChainTables.frame_row`). Returns False (and writes nothing) when q has a non-finite element.
    """
    if not _finite(q):
        return False
    _forward(q, tab, G, int(tab[row, 16]))
    _frame_into(tab, row, p, R)
    return True


@njit
def frame_jacobian_kernel(q: Any, tab: Any, G: int, row: int, p: Any, R: Any, J: Any) -> bool:
    """Pose (p, R) of one frame and its 6 x nv LOCAL_WORLD_ALIGNED Jacobian J at q, written in place.

    ``row`` is the frame's row of ``tab`` (:meth:`ChainTables.frame_row`). Returns False (and writes nothing) when q has a non-finite element.
    """
    if not _finite(q):
        return False
    _forward(q, tab, G, int(tab[row, 16]))
    _frame_into(tab, row, p, R)
    J[:, :] = 0.0
    ws = tab
    j = int(tab[row, 16])
    while j > 0:
        g = G + j
        iv = int(tab[g, 18])
        ax = tab[g, 12]
        ay = tab[g, 13]
        az = tab[g, 14]
        w0 = ws[j, 0] * ax + ws[j, 1] * ay + ws[j, 2] * az
        w1 = ws[j, 3] * ax + ws[j, 4] * ay + ws[j, 5] * az
        w2 = ws[j, 6] * ax + ws[j, 7] * ay + ws[j, 8] * az
        if tab[g, 15] == 1.0:
            d0 = p[0] - ws[j, 9]
            d1 = p[1] - ws[j, 10]
            d2 = p[2] - ws[j, 11]
            J[0, iv] = w1 * d2 - w2 * d1
            J[1, iv] = w2 * d0 - w0 * d2
            J[2, iv] = w0 * d1 - w1 * d0
            J[3, iv] = w0
            J[4, iv] = w1
            J[5, iv] = w2
        else:
            J[0, iv] = w0
            J[1, iv] = w1
            J[2, iv] = w2
        j = int(tab[g, 16])
    return True
