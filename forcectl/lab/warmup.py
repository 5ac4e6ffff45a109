"""Load every compiled kernel of the tick before the first paced tick, on a copy of the controller.

Numba loads (or compiles) a kernel the first time it is called. The kernels of
the engaged tick (the twin's distance queries, the classifier, the safety
layer's finish, the recovery's least squares) would otherwise load at the
first engaged tick, the first contact or the first fault of the run: a pause of
tens of milliseconds at exactly the moment the tool touches tissue.
:func:`warm_up_controller` runs a scripted sequence on a deep copy of the
controller (its own twin, gains and safety state; the kernels are shared,
the run's controller is untouched and the robot never commanded): engage, free
motion with a hand push, contact, the decay regime, a sustained force above the
hard limit (the fault and the recovery's withdrawal), the force released, a
reset and free motion again; the twin near and inside every structure; the QP
with a virtual fixture's rows. The samples it passes are synthetic (zero wrenches with fresh time stamps).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..errors import ForceCtlError
from ..hal.base import ForceSensor, WrenchSample

__all__ = ["warm_up_controller"]


def _phases(force_limit: float, sustain_s: float, dt: float) -> list[tuple[int, float]]:
    """(ticks, |F_T| [N]) of each phase: free, contact, decay, above the hard limit, released."""
    over = int(np.ceil(sustain_s / dt)) + 5
    return [(5, 0.0), (5, 0.5), (10, 1.6), (over, force_limit + 1.0), (10, force_limit + 0.5), (10, 0.0), (5, 0.0)]


def _structure_points(anatomy: Any) -> list[tuple[int, NDArray[np.float64]]]:
    """(index, point): two voxels of every structure (its first in raster order, on its surface, and its middle one).

    Points in metres, patient frame.
    """
    out: list[tuple[int, NDArray[np.float64]]] = []
    for index, name in enumerate(anatomy.structures.names):
        ijk = np.argwhere(anatomy.mask(name))
        for i in (0, len(ijk) // 2) if len(ijk) else ():
            out.append((index, np.asarray(anatomy.voxel_to_world(ijk[i]), dtype=np.float64)))
    return out


def _warm_twin(twin: Any, anatomy: Any, t: float) -> float:
    """The twin's kernels near and inside every structure: queries, drilling updates, a field refresh."""
    T_bp = np.linalg.inv(twin.registration)
    for index, p in _structure_points(anatomy):
        try:
            twin.query(p, 1.0)
            twin.surface_normal(index, p)  # the recovery's check of a critical structure
            t += 1e-3
            twin.update(T_bp[:3, :3] @ p + T_bp[:3, 3], 1.0, t, drill_on=True)
        except ForceCtlError:  # a point outside the twin's volume
            pass
    twin.refresh(t)
    return t


def _distance_cases(names: tuple[str, ...]) -> list[NDArray[np.float64]]:
    """Distances [m] far from everything, then each structure in turn at 0.5 mm, then inside it.

    Each case twice: writable, and read-only like a twin's (a distinct signature of the kernels).
    """
    far = np.full(len(names), 0.02)
    cases = [far]
    for i in range(len(names)):
        for d in (5e-4, -5e-4):
            c = far.copy()
            c[i] = d
            cases.append(c)
    frozen = [c.copy() for c in cases]
    for c in frozen:
        c.setflags(write=False)
    return cases + frozen


def warm_up_controller(
    controller: Any, q: NDArray[np.float64], sensors: tuple[ForceSensor, ForceSensor], t0: float, anatomy: Any = None
) -> int:
    """Run the scripted sequence (module docstring) on a deep copy of ``controller``; returns the ticks run.

    With a twin, the sequence runs with the copy's twin (the tip where the robot
    is), then with given distances (each structure near and touched in turn: the
    classifier's and the safety window's kernels); the copy's twin is also
    queried and drilled at voxels of every structure of ``anatomy``.

    Args:
        controller: The run's :class:`~forcectl.controller.SituationalAwareController` (tared, disengaged).
        q: The robot's measured joints (nq,).
        sensors: The wrist and drill sensors (names, frames) of the safety layer.
        t0: The time of the first warm-up tick [s] (the copy's own time line).
        anatomy: The twin's anatomy (its structures' voxels), or None.
    """
    script = _Script(_copy(controller), np.asarray(q, dtype=np.float64), sensors, float(t0))
    script.sequence(None)
    twin = script.ctl.twin
    if twin is not None:
        if anatomy is not None:
            script.t = _warm_twin(twin, anatomy, script.t)
        # a twin's distances are writable (their own signature); on the run's classifier (pure), since a deep
        # copy loses the read-only flag of the classifier's table
        controller.twin.classifier.classify(np.full(len(controller.table), 0.01), 1.0)
        script.ctl.twin = None  # the copy's own attribute: distances given per tick from here on
        for d in _distance_cases(tuple(script.ctl.table.names)):
            script.sequence(d)
    _warm_rows(script.ctl, script.q)
    return script.ticks


def _copy(controller: Any) -> Any:
    """A deep copy whose arrays keep the originals' read-only flags (a read-only array is its own kernel signature)."""
    memo: dict[int, Any] = {}
    twin = copy.deepcopy(controller, memo)
    for orig in memo.get(id(memo), []):  # deepcopy keeps every copied original alive in this list
        if isinstance(orig, np.ndarray) and not orig.flags.writeable:
            dup = memo.get(id(orig))
            if isinstance(dup, np.ndarray):
                dup.setflags(write=False)
    return twin


def _warm_rows(ctl: Any, q: NDArray[np.float64]) -> None:
    """The admittance QP with inequality rows (a virtual fixture's), binding and contradictory, on the copy's solver.

    The fixtures add rows only with a twin and the tool near a structure; the
    scripted ticks keep the tool where it is, so the row kernels are loaded here.
    """
    nv = int(ctl.model.nv)
    F_H = np.zeros(6)
    F_H[0] = -5.0  # a push the first row resists
    one = np.zeros((1, nv))
    one[0, 0] = 1.0
    both = np.vstack([one, -one])
    for A, b in ((one, np.array([1e-3])), (both, np.array([1.0, 1.0]))):  # binding; contradictory (relaxed)
        try:
            ctl.solver.solve(q, F_H, 1.0, float(ctl.dt), A_ineq=A, b_ineq=b)
        except ForceCtlError:
            pass


class _Script:
    """The copy's time line and synthetic samples."""

    def __init__(self, ctl: Any, q: NDArray[np.float64], sensors: tuple[ForceSensor, ForceSensor], t0: float):
        self.ctl = ctl
        self.q = q
        self.sensors = sensors
        self.t = t0
        self.seq = 1 << 40  # far from the sensors' own numbers
        self.ticks = 0
        self.F_H = np.zeros(6)
        self.F_H[2] = 1.0  # a hand pushing along +z [N]

    def sequence(self, distances: NDArray[np.float64] | None) -> None:
        """The phases of :func:`_phases`: engage, push, contact, decay, the fault and its recovery, reset."""
        ctl = self.ctl
        sup = ctl.safety
        dt = float(ctl.dt)
        if ctl.fault is not None:
            ctl.reset()
        ctl.engage(self.t, self.q)
        for ticks, fn in _phases(float(sup.force_limit), float(sup.params.force_sustain_s), dt):
            if fn == 0.0 and ctl.fault is not None:  # the force released: the operator's reset
                try:
                    ctl.reset()
                except ForceCtlError:
                    pass
            F_T = np.array([0.0, 0.0, fn])
            for _ in range(ticks):
                self.t += dt
                self.seq += 1
                samples = {s.name: WrenchSample(s.name, self.t, self.seq, np.zeros(6), s.frame) for s in self.sensors}
                ctl.step(self.t, self.q, self.F_H, F_T, distances, samples=samples, drill_on=True)
                self.ticks += 1
