"""Digital twin: the patient anatomy, its signed distance fields, drilling and registration.

The concepts a user composes are exported here; helpers (bone-depth splits,
phantom geometry, colour tables, mapping records, the kernels and their state
records) stay importable from their modules: :mod:`forcectl.twin.anatomy`,
:mod:`forcectl.twin.phantom`, :mod:`forcectl.twin.family`,
:mod:`forcectl.twin.loaders`, :mod:`forcectl.twin.registration`,
:mod:`forcectl.twin.sdf`, :mod:`forcectl.twin.drilling`, :mod:`forcectl.twin.twin`.
"""

from __future__ import annotations

from .anatomy import Anatomy
from .drilling import BurrContact, BurrDrilling
from .family import drawn_anatomy
from .loaders import load_anatomy, load_mapping
from .phantom import PhantomParams, temporal_bone_phantom
from .registration import RigidRegistration, load_slicer_markups, pivot_calibration, register_points
from .sdf import SignedDistanceField
from .twin import DigitalTwin, TwinState

__all__ = [
    "Anatomy",
    "BurrContact",
    "BurrDrilling",
    "DigitalTwin",
    "PhantomParams",
    "RigidRegistration",
    "SignedDistanceField",
    "TwinState",
    "drawn_anatomy",
    "load_anatomy",
    "load_mapping",
    "load_slicer_markups",
    "pivot_calibration",
    "register_points",
    "temporal_bone_phantom",
]
