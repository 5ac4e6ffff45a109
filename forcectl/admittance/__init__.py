"""Kinematics and the admittance QP: RobotModel, joint limits, AdmittanceSolver.

>>> from forcectl.admittance import AdmittanceSolver, RobotModel
>>> model = RobotModel.rems()
>>> dq = AdmittanceSolver(model).solve(model.q_neutral, [2.0, 0, 0, 0, 0, 0], sigma=1.0, dt=0.002)
"""

from __future__ import annotations

from .backends import DEFAULT_BACKEND, QPBackend, available_backends, make_backend
from .kinematics import RobotModel
from .limits import JointLimits
from .robots import EXAMPLE_ROBOTS
from .solver import AdmittanceSolver, SolveResult

__all__ = [
    "DEFAULT_BACKEND",
    "EXAMPLE_ROBOTS",
    "AdmittanceSolver",
    "JointLimits",
    "QPBackend",
    "RobotModel",
    "SolveResult",
    "available_backends",
    "make_backend",
]
