"""Digital twin: anatomy, signed distance fields, drilling and registration."""

from __future__ import annotations

from .anatomy import DEFAULT_CORTICAL_THICKNESS, Anatomy, bone_depth, split_bone_by_depth
from .drilling import BurrContact, BurrDrilling, ReadOnlyMapping
from .loaders import (
    BONE,
    DEFAULT_COLOR_TOLERANCE,
    ColorTable,
    LoadReport,
    PlaneSplit,
    SegmentRecord,
    color_table,
    load_label_map,
    load_png_stack,
    load_slicer_segmentation,
)
from .phantom import (
    PHANTOM_LABELS,
    PHANTOM_SURFACE_Z,
    PhantomGeometry,
    PhantomParams,
    phantom_geometry,
    temporal_bone_phantom,
)
from .registration import (
    Markups,
    PivotResult,
    RigidRegistration,
    invert_transform,
    load_slicer_markups,
    perturbed_registration,
    pivot_calibration,
    register_points,
    rms_displacement,
)
from .sdf import SignedDistanceField, signed_distance
from .twin import DigitalTwin, TwinState

__all__ = [
    "BurrContact",
    "BurrDrilling",
    "DigitalTwin",
    "ReadOnlyMapping",
    "SignedDistanceField",
    "TwinState",
    "signed_distance",
    "DEFAULT_CORTICAL_THICKNESS",
    "PHANTOM_LABELS",
    "PHANTOM_SURFACE_Z",
    "PhantomGeometry",
    "PhantomParams",
    "bone_depth",
    "phantom_geometry",
    "split_bone_by_depth",
    "temporal_bone_phantom",
    "Markups",
    "PivotResult",
    "RigidRegistration",
    "invert_transform",
    "load_slicer_markups",
    "perturbed_registration",
    "pivot_calibration",
    "register_points",
    "rms_displacement",
    "BONE",
    "DEFAULT_COLOR_TOLERANCE",
    "ColorTable",
    "LoadReport",
    "PlaneSplit",
    "SegmentRecord",
    "color_table",
    "load_label_map",
    "load_png_stack",
    "load_slicer_segmentation",
    "Anatomy",
]
