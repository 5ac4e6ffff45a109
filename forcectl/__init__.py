"""forcectl: situational-aware force control for robot-assisted skull base surgery.

A cooperatively controlled drilling robot feels the tool-to-tissue force,
knows from a digital twin which anatomical structure the burr touches, and
lowers its admittance gain when the force on that structure grows past a safe
level. See the README for the concepts and an API tour.
"""

from __future__ import annotations

from .classifier import ClassifierResult, StructureClassifier
from .config import AdmittanceParams, GainParams, Structure, StructureTable
from .errors import (
    AnatomyError,
    ConfigError,
    ForceCtlError,
    InputError,
    ModelError,
    RecordingError,
    RegistrationError,
    SafetyFault,
    SensorFault,
    SolverError,
)
from .gains import GainSchedule, GainState

__version__ = "0.1.0"

__all__ = [
    "AdmittanceParams",
    "AnatomyError",
    "ClassifierResult",
    "ConfigError",
    "ForceCtlError",
    "GainParams",
    "GainSchedule",
    "GainState",
    "InputError",
    "ModelError",
    "RecordingError",
    "RegistrationError",
    "SafetyFault",
    "SensorFault",
    "SolverError",
    "Structure",
    "StructureClassifier",
    "StructureTable",
    "__version__",
]
