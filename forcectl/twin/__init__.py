"""Digital twin: the patient anatomy, its signed distance fields, drilling and registration.

The concepts a user composes: the patient's :class:`Anatomy` (the
:func:`temporal_bone_phantom` with its :class:`PhantomParams`, a
:func:`drawn_anatomy` of the family, or your own from :func:`load_anatomy` with
a mapping, :func:`load_mapping`), its :class:`SignedDistanceField` s, the
:class:`DigitalTwin` (anatomy, fields, registration and drilling, updated once
per control tick; its view of one instant: :class:`TwinState`), the twin's
drilling of the bone, :class:`BurrDrilling` (a :class:`BurrContact` per step),
and the registration to the robot: :func:`load_slicer_markups`,
:func:`register_points` (a :class:`RigidRegistration`) and
:func:`pivot_calibration` of the tool.

Helpers (bone-depth splits, phantom geometry, colour tables, mapping records,
the kernels and their state records) stay importable from their modules:
:mod:`forcectl.twin.anatomy`, :mod:`forcectl.twin.phantom`,
:mod:`forcectl.twin.family`, :mod:`forcectl.twin.loaders`,
:mod:`forcectl.twin.registration`, :mod:`forcectl.twin.sdf`,
:mod:`forcectl.twin.drilling`, :mod:`forcectl.twin.twin`.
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
