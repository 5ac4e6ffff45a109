"""Integer label maps: NRRD (``.nrrd``, ``.nhdr``) and NIfTI (``.nii``, ``.nii.gz``)."""

from __future__ import annotations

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
    check_volume_size,
    convert_convention,
    integer_volume,
    resolve_mapping,
    voxel_counts,
)
from ._nrrd import nrrd_geometry, read_nrrd
from .assembly import assemble

__all__ = ["load_label_map"]


def load_label_map(
    path: str | Path,
    mapping: Mapping[Any, Target],
    *,
    structures: StructureTable | None = None,
    convention: str | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
    strict: bool = False,
    max_voxels: int = DEFAULT_MAX_VOXELS,
) -> Anatomy:
    """Load an integer label map from NRRD (``.nrrd``, ``.nhdr``) or NIfTI (``.nii``, ``.nii.gz``).

    A non-zero label value that ``mapping`` does not name loads under a label of
    its own and is reported (``LoadReport.unknown``: name ``"label <v>"`` and
    voxels); with ``strict`` it is an error. A mapping key that does not occur in
    the volume is an error.

    NRRD geometry comes from ``space`` / ``space directions`` / ``space origin``;
    NIfTI geometry from the sform (or qform) affine, which is RAS by definition,
    with the spatial unit from ``xyzt_units`` (mm when unknown, noted in the report).

    Args:
        path: The file.
        mapping: Label value -> target (structure name, "bone", "sinus_and_dura",
            PlaneSplit, DerivedTegmen, None; or their YAML forms).
        structures: Control table (default :meth:`StructureTable.default`).
        convention: "LPS" / "RAS" to convert to, or None to keep the file's.
        cortical_thickness: Depth [m] of the cortical split for a "bone" label.
        missing_structures: "error" or "drop" (see :func:`load_slicer_segmentation`).
        masks: Structures supplied separately (see :func:`load_slicer_segmentation`).
        strict: Make label values the mapping does not name fatal.
        max_voxels: Largest volume accepted (checked from the header, before any data is read).
    """
    table = structures or StructureTable.default()
    ct = check_positive("cortical_thickness", cortical_thickness)
    p = Path(path)
    data, affine, native, notes, src, fmt = _read_labels(p, max_voxels)
    affine, conv = convert_convention(affine, native, convention, src)
    if not isinstance(mapping, Mapping):
        raise AnatomyError(src, "mapping", "a label map needs a mapping {label value: structure}")
    counts = voxel_counts(data, src, "labels")
    segments = [Segment(f"label {v}", v, 0) for v in sorted(counts) if v != 0]

    def key_of(key: Any) -> list[Segment]:
        try:
            v = int(key)
        except (TypeError, ValueError):
            return []
        return [s for s in segments if s.value == v]

    resolve_mapping(src, segments, mapping, table, key_of, None)
    return assemble(
        src=src,
        fmt=fmt,
        layers=[data],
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


def _read_labels(
    p: Path, max_voxels: int
) -> tuple[NDArray[np.integer[Any]], NDArray[np.float64], str, list[str], str, str]:
    """The label volume of a NRRD or NIfTI file, by its extension, with its geometry.

    Args:
        p: The file (``.nrrd``, ``.nhdr``, ``.nii`` or ``.nii.gz``).
        max_voxels: Largest volume accepted (checked from the header, before any data is read).

    Returns:
        ``(data, affine, native, notes, src, fmt)``: the 3-D integer labels, the
        voxel-to-patient affine [m], the file's convention ("LPS" / "RAS"), notes
        for the report, the file's name in messages and the format ("nifti", "nrrd").

    Raises:
        AnatomyError: Unknown extension, unreadable file, or not a 3-D integer volume.
    """
    name = p.name.lower()
    notes: list[str] = []
    if name.endswith((".nii", ".nii.gz")):
        src = str(p)
        data, affine, native = _read_nifti(p, notes, max_voxels)
        fmt = "nifti"
    elif name.endswith((".nrrd", ".nhdr")):
        raw, header, src = read_nrrd(p, max_voxels)
        data = integer_volume(raw, src, "type")
        if data.ndim != 3:
            raise AnatomyError(src, "dimension", f"expected a 3-D label map, got {data.ndim}-D")
        affine, native, notes = nrrd_geometry(header, src, [0, 1, 2])
        fmt = "nrrd"
    else:
        raise AnatomyError(str(p), "file", "unknown extension; expected .nrrd, .nhdr, .nii or .nii.gz")
    return data, affine, native, notes, src, fmt


def _nifti_image(p: Path, max_voxels: int) -> Any:
    """The lazily loaded image after its header was checked (shape, size limit, data present)."""
    import nibabel as nib

    src = str(p)
    if not p.is_file():
        raise AnatomyError(src, "file", "does not exist or is not a file")
    _check_raw_pixdim(p)
    try:
        img: Any = nib.load(src)
    except Exception as exc:  # nibabel raises ImageFileError, HeaderDataError, ... for broken files
        raise AnatomyError(src, "file", f"not a readable NIfTI file ({type(exc).__name__}: {exc})") from None
    shape = tuple(int(n) for n in img.shape)
    spatial = shape[:3] if len(shape) == 4 and shape[3] == 1 else shape
    if len(spatial) != 3:
        raise AnatomyError(src, "dim", f"expected a 3-D label map, got shape {shape}")
    check_volume_size(src, "dim", spatial, max_voxels)
    if not name_is_gz(p):
        need = int(img.header.get_data_offset()) + int(np.prod(spatial)) * img.header.get_data_dtype().itemsize
        have = p.stat().st_size
        if have < need:
            raise AnatomyError(
                src,
                "dim",
                f"the header declares {spatial} voxels ({need} bytes with its offset), the file has {have} bytes",
            )
    return img


def _check_raw_pixdim(p: Path) -> None:
    """Zero or non-finite ``pixdim[1:4]`` as written in the file (nibabel silently replaces zeros by 1)."""
    import gzip

    import nibabel as nib

    try:
        with gzip.open(p, "rb") if name_is_gz(p) else open(p, "rb") as f:
            block = f.read(348)
        hdr = nib.Nifti1Header(binaryblock=block, check=False)
        pixdim = np.asarray(hdr["pixdim"][1:4], dtype=float)
    except Exception:  # not a NIfTI-1 header: nib.load says what it is
        return
    if not np.all(np.isfinite(pixdim)) or np.any(pixdim == 0):
        raise AnatomyError(str(p), "pixdim", f"zero or non-finite voxel spacing {pixdim.tolist()} (pixdim[1:4])")


def name_is_gz(p: Path) -> bool:
    """True for a gzip-compressed file name (``.gz``)."""
    return p.name.lower().endswith(".gz")


def _read_nifti(p: Path, notes: list[str], max_voxels: int) -> tuple[NDArray[Any], NDArray[np.float64], str]:
    src = str(p)
    img = _nifti_image(p, max_voxels)
    try:
        raw = np.asanyarray(img.dataobj)
    except Exception as exc:  # truncated or corrupt data
        raise AnatomyError(src, "file", f"cannot read the voxel data ({type(exc).__name__}: {exc})") from None
    if raw.ndim == 4:
        raw = raw[..., 0]
    data = integer_volume(raw, src, "datatype")
    return data, _nifti_affine(img, src, notes), "RAS"


def _nifti_affine(img: Any, src: str, notes: list[str]) -> NDArray[np.float64]:
    """The sform (else qform, else pixdim) affine in metres."""
    hdr = img.header
    sform_code = int(hdr["sform_code"])
    qform_code = int(hdr["qform_code"])
    if sform_code > 0:
        aff = np.asarray(hdr.get_sform(), dtype=float)
    elif qform_code > 0:
        aff = np.asarray(hdr.get_qform(), dtype=float)
    else:
        aff = np.asarray(img.affine, dtype=float)
        notes.append("sform_code and qform_code are 0: orientation unknown, axis-aligned pixdim affine used")
    if not np.all(np.isfinite(aff)) or abs(np.linalg.det(aff[:3, :3])) < 1e-12:
        raise AnatomyError(src, "sform/qform", f"non-finite or singular affine {aff.tolist()}")
    unit = hdr.get_xyzt_units()[0]
    scale = {"mm": 1e-3, "meter": 1.0, "micron": 1e-6}.get(unit)
    if scale is None:
        notes.append(f"xyzt_units spatial unit {unit!r}: millimetres assumed")
        scale = 1e-3
    affine = aff.copy()
    affine[:3, :] *= scale
    return affine
