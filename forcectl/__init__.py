"""forcectl: situational-aware force control for robot-assisted skull base surgery.

A cooperatively controlled drilling robot feels the tool-to-tissue force,
knows from a digital twin which anatomical structure the burr touches, and
lowers its admittance gain when the force on that structure grows past a safe
level. See the README for the concepts and an API tour.
"""

from __future__ import annotations

from .admittance import AdmittanceSolver, RobotModel, SolveResult
from .classifier import ClassifierResult, StructureClassifier
from .config import AdmittanceParams, GainParams, Structure, StructureTable
from .controller import SituationalAwareController, TickResult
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
from .hal import ForceEstimator, SimClock, SimulatedDrillSensor, SimulatedREMS, SimulatedWristSensor
from .io import SessionRecorder, read_recording
from .metrics import SessionMetrics, ThresholdEstimate, compute_metrics, derive_thresholds, pool_metrics
from .safety import SafetyParams, SafetySupervisor
from .sim import SessionResult, run_session
from .study import AnatomySource, StudyResult, run_study
from .twin import Anatomy, DigitalTwin, SignedDistanceField, TwinState, temporal_bone_phantom

__version__ = "0.1.0"

__all__ = [
    "AdmittanceParams",
    "AdmittanceSolver",
    "Anatomy",
    "AnatomyError",
    "AnatomySource",
    "ClassifierResult",
    "ConfigError",
    "DigitalTwin",
    "ForceCtlError",
    "ForceEstimator",
    "GainParams",
    "GainSchedule",
    "GainState",
    "InputError",
    "ModelError",
    "RecordingError",
    "RegistrationError",
    "RobotModel",
    "SafetyFault",
    "SafetyParams",
    "SafetySupervisor",
    "SensorFault",
    "SessionMetrics",
    "SessionRecorder",
    "SessionResult",
    "SignedDistanceField",
    "SimClock",
    "SimulatedDrillSensor",
    "SimulatedREMS",
    "SimulatedWristSensor",
    "SituationalAwareController",
    "SolveResult",
    "SolverError",
    "Structure",
    "StructureClassifier",
    "StructureTable",
    "StudyResult",
    "ThresholdEstimate",
    "TickResult",
    "TwinState",
    "__version__",
    "compute_metrics",
    "derive_thresholds",
    "pool_metrics",
    "read_recording",
    "run_session",
    "run_study",
    "temporal_bone_phantom",
]
