"""3D Slicer segmentations (``.seg.nrrd``, 3-D or 4-D layered)."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._checks import check_positive
from ...config import StructureTable
from ...errors import AnatomyError
from ..anatomy import DEFAULT_CORTICAL_THICKNESS, Anatomy
from ._base import (
    DEFAULT_MAX_VOXELS,
    Segment,
    Target,
    convert_convention,
    default_by_name,
    integer_volume,
    resolve_mapping,
)
from ._nrrd import nrrd_geometry, read_nrrd
from .assembly import assemble

__all__ = ["load_slicer_segmentation"]


def load_slicer_segmentation(
    path: str | Path,
    mapping: Mapping[str, Target] | None = None,
    *,
    structures: StructureTable | None = None,
    convention: str | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
    strict: bool = False,
    max_voxels: int = DEFAULT_MAX_VOXELS,
) -> Anatomy:
    """Load a 3D Slicer segmentation (``.seg.nrrd``, 3-D or 4-D layered).

    Segments are read from the ``Segment<i>_Name``, ``Segment<i>_LabelValue`` and
    ``Segment<i>_Layer`` header fields (a file without ``LabelValue`` / ``Layer``,
    from Slicer before 4.11, holds one binary layer per segment: value 1 in layer i
    for a 4-D file, value i + 1 for a 3-D one). A 4-D file has the layers on its
    first (``list``) axis. Geometry from ``space``, ``space directions`` and
    ``space origin`` (mm -> m).

    Args:
        path: The ``.seg.nrrd`` file.
        mapping: Segment name (or ``Segment<i>_ID``) -> target (see the module
            docstring). Default: segments whose canonical name equals a structure
            name (``"Facial Nerve"`` -> facial_nerve), ``"bone"`` -> split; other
            segments are kept unmapped and reported.
        structures: The control table (default :meth:`StructureTable.default`).
        convention: "LPS" / "RAS" to convert to, or None to keep the file's ``space``.
        cortical_thickness: Depth [m] of the cortical split of a ``"bone"`` segment.
        missing_structures: "error" (default) when a table structure gets no voxel,
            or "drop" to remove it from the table (recorded in the report).
        masks: Structures supplied separately: name -> boolean volume of the same
            shape, assigned after the mapping (overriding it), e.g. a tegmen drawn
            apart from a combined "sinus + dura" label.
        strict: Make segments the mapping does not name fatal (by default they
            load under labels of their own and are reported with their voxels and
            the known segment of nearest ``Segment<i>_Color``).
        max_voxels: Largest volume accepted, checked from the header before any data is read.

    Raises:
        AnatomyError: Missing or invalid header field, unknown label, mapping
            naming a segment not in the file, empty structure (naming file and field).
    """
    table = structures or StructureTable.default()
    ct = check_positive("cortical_thickness", cortical_thickness)
    data, header, src = read_nrrd(path, max_voxels)
    data = integer_volume(data, src, "type")
    layers, spatial = _layers(data, header, src)
    affine, native, notes = nrrd_geometry(header, src, spatial)
    affine, conv = convert_convention(affine, native, convention, src)

    segments, ids = _segments_of(header, len(layers), src, notes)
    _map_segments(src, segments, ids, mapping, table)
    return assemble(
        src=src,
        fmt="seg.nrrd",
        layers=layers,
        segments=segments,
        affine=affine,
        convention=conv,
        table=table,
        cortical_thickness=ct,
        missing_structures=missing_structures,
        masks=masks,
        extra_report={},
        notes=notes,
        strict=strict,
    )


def _layers(data: NDArray[Any], header: Mapping[str, Any], src: str) -> tuple[list[NDArray[Any]], list[int]]:
    """The label layers of a 3-D or 4-D segmentation and its spatial axes.

    Args:
        data: The file's integer data.
        header: The NRRD header (its ``kinds`` place the layers of a 4-D file).
        src: Name of the file in error messages.

    Returns:
        ``(layers, spatial)``: one 3-D label volume per layer and the indices of
        the data's spatial axes.

    Raises:
        AnatomyError: A 4-D file whose first axis is not a list of layers, or data
            neither 3-D nor 4-D.
    """
    if data.ndim == 4:
        kinds = [str(k).lower() for k in header.get("kinds", [])]
        if kinds and kinds[0] not in ("list", "none", "???", "vector"):
            raise AnatomyError(
                src, "kinds", f"4-D segmentation must have its layers on the first axis, got kinds {kinds}"
            )
        layers = [data[i] for i in range(data.shape[0])]
        spatial = [1, 2, 3]
    elif data.ndim == 3:
        layers = [data]
        spatial = [0, 1, 2]
    else:
        raise AnatomyError(src, "dimension", f"expected a 3-D or 4-D segmentation, got {data.ndim}-D")
    return layers, spatial


def _map_segments(
    src: str,
    segments: list[Segment],
    ids: Mapping[str, Segment],
    mapping: Mapping[str, Target] | None,
    table: StructureTable,
) -> None:
    """Give each segment its target from the mapping, and each unknown one its nearest known segment.

    Args:
        src: Name of the file in error messages.
        segments: The file's segments (updated in place).
        ids: ``Segment<i>_ID`` -> segment.
        mapping: Segment name or ID -> target, or None for names equal to structure names.
        table: The control table the targets name.

    Raises:
        AnatomyError: The mapping names a segment not in the file, or an invalid target.
    """

    def key_of(key: Any) -> list[Segment]:
        named = [s for s in segments if s.name == key]
        return named or ([ids[key]] if key in ids else [])

    resolve_mapping(src, segments, mapping, table, key_of, default_by_name(table))
    _nearest_known(segments)


def _segment_color(raw: Any) -> tuple[float, float, float] | None:
    """``Segment<i>_Color`` ("r g b" in 0..1) in 0..255, None when absent or malformed."""
    try:
        rgb = np.asarray(str(raw).split(), dtype=float) * 255.0
    except (TypeError, ValueError):
        return None
    if raw is None or rgb.shape != (3,) or not np.all(np.isfinite(rgb)):
        return None
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))


def _nearest_known(segments: list[Segment]) -> None:
    """For each unknown segment, the known segment of nearest colour (both need ``Segment<i>_Color``)."""
    known = [s for s in segments if s.known and s.color is not None]
    for seg in segments:
        if seg.known or seg.color is None or not known:
            continue
        d = [float(np.linalg.norm(np.subtract(seg.color, k.color))) for k in known if k.color is not None]
        best = int(np.argmin(d))
        seg.nearest, seg.nearest_distance = known[best].name, d[best]


def _segments_of(
    header: Mapping[str, Any], n_layers: int, src: str, notes: list[str]
) -> tuple[list[Segment], dict[str, Segment]]:
    """The segments of the ``Segment<i>_*`` header fields, and their ``Segment<i>_ID``s."""
    indices = sorted({int(m.group(1)) for k in header if (m := re.match(r"Segment(\d+)_Name$", k))})
    if not indices:
        raise AnatomyError(src, "Segment0_Name", "no Segment<i>_Name header field: not a Slicer segmentation")
    segments: list[Segment] = []
    ids: dict[str, Segment] = {}
    for i in indices:
        name = str(header[f"Segment{i}_Name"])
        has_value = f"Segment{i}_LabelValue" in header
        has_layer = f"Segment{i}_Layer" in header
        try:
            value = int(header[f"Segment{i}_LabelValue"]) if has_value else (1 if n_layers > 1 else i + 1)
            layer = int(header[f"Segment{i}_Layer"]) if has_layer else (i if n_layers > 1 else 0)
        except (TypeError, ValueError):
            raise AnatomyError(src, f"Segment{i}_LabelValue/Layer", "not an integer") from None
        if not (has_value and has_layer):
            notes.append(f"Segment{i} has no LabelValue/Layer: legacy layout assumed (value {value}, layer {layer})")
        if not 0 <= layer < n_layers:
            raise AnatomyError(src, f"Segment{i}_Layer", f"layer {layer} outside the {n_layers} layer(s) of the file")
        if value <= 0:
            raise AnatomyError(src, f"Segment{i}_LabelValue", f"must be > 0, got {value}")
        if any(s.layer == layer and s.value == value for s in segments):
            raise AnatomyError(src, f"Segment{i}_LabelValue", f"value {value} in layer {layer} is used by two segments")
        seg = Segment(name, value, layer, color=_segment_color(header.get(f"Segment{i}_Color")))
        segments.append(seg)
        sid = header.get(f"Segment{i}_ID")
        if sid is not None:
            ids[str(sid)] = seg
    return segments, ids
