"""Kinematics and the admittance QP: RobotModel, joint limits, AdmittanceSolver.

The concepts: the robot's kinematics, :class:`RobotModel` (its
:class:`JointLimits`), and the :class:`AdmittanceSolver` that turns a hand
wrench into a joint velocity within the limits (a :class:`SolveResult` with
its diagnostics), on a :class:`QPBackend` (the exact box QP by default).

>>> from forcectl.admittance import AdmittanceSolver, RobotModel
>>> model = RobotModel.rems()
>>> dq = AdmittanceSolver(model).solve(model.q_neutral, [2.0, 0, 0, 0, 0, 0], sigma=1.0, dt=0.002)

Helpers stay importable from their modules: the backend choice
(``DEFAULT_BACKEND``, ``available_backends``, ``make_backend``) in
:mod:`forcectl.admittance.backends`, the bundled and example robots
(``EXAMPLE_ROBOTS``) in :mod:`forcectl.admittance.robots`, the virtual
fixtures in :mod:`forcectl.admittance.fixtures`.
"""

from __future__ import annotations

from .backends import QPBackend
from .kinematics import RobotModel
from .limits import JointLimits
from .solver import AdmittanceSolver, SolveResult

__all__ = [
    "AdmittanceSolver",
    "JointLimits",
    "QPBackend",
    "RobotModel",
    "SolveResult",
]
