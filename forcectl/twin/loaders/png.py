"""RGBA PNG slice stacks: each colour of a colour table is a label, alpha 0 is empty."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..._checks import check_positive
from ...config import StructureTable, load_yaml
from ...errors import AnatomyError, ConfigError
from ..anatomy import DEFAULT_CORTICAL_THICKNESS, Anatomy
from ._base import (
    DEFAULT_MAX_VOXELS,
    Segment,
    Target,
    check_target,
    check_volume_size,
    default_by_name,
    finite_triple,
    resolve_mapping,
)
from .ambf import AmbfVolume, find_ambf_volume, natural_key, read_ambf_volume
from .assembly import assemble
from .colors import DEFAULT_COLOR_TOLERANCE, ColorTable, color_key, color_table

__all__ = ["load_png_stack"]

_SPACING_FILES = ("spacing.yaml", "spacing.yml", "volume.yaml", "volume.yml")


def _read_rgba(f: Path) -> NDArray[np.uint8]:
    from PIL import Image

    try:
        with Image.open(f) as im:
            return np.asarray(im.convert("RGBA"))
    except Exception as exc:  # PIL raises UnidentifiedImageError, OSError, ... for broken files
        raise AnatomyError(str(f), "file", f"not a readable PNG ({exc})") from None


def _spacing_from_yaml(folder: Path) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, str | None, str] | None:
    for name in _SPACING_FILES:
        f = folder / name
        if not f.is_file():
            continue
        data = load_yaml(f)
        src = str(f)
        if "volumes" in data:  # an AMBF description (read by find_ambf_volume)
            continue
        if "spacing_mm" in data:
            raw, scale, key = data["spacing_mm"], 1e-3, "spacing_mm"
        elif "spacing_m" in data:
            raw, scale, key = data["spacing_m"], 1.0, "spacing_m"
        else:
            raise AnatomyError(src, "spacing_mm", "missing (give spacing_mm: [sx, sy, sz] or spacing_m)")
        sp = finite_triple(raw, src, key, positive=True) * scale
        origin = None
        for okey, oscale in (("origin_mm", 1e-3), ("origin_m", 1.0)):
            if okey in data:
                origin = finite_triple(data[okey], src, okey, positive=False) * oscale
        conv = data.get("convention")
        return sp, origin, None if conv is None else str(conv), src
    return None


@dataclass(frozen=True)
class _Stack:
    """The slice files of a stack and its geometry."""

    src: str
    files: tuple[Path, ...]
    spacing: NDArray[np.float64]
    origin: NDArray[np.float64]
    convention: str
    notes: tuple[str, ...]


def _stack(
    path: Path,
    spacing: ArrayLike | None,
    origin: ArrayLike | None,
    convention: str | None,
    ambf_unit_m: float,
) -> _Stack:
    """Files and geometry: explicit arguments first, then a spacing YAML, then an AMBF description."""
    src = str(path)
    notes: list[str] = []
    ambf: AmbfVolume | None = None
    if path.is_file() and path.suffix.lower() in (".yaml", ".yml"):
        ambf = read_ambf_volume(path, ambf_unit_m)
        folder = ambf.folder
    elif path.is_dir():
        folder = path
    else:
        raise AnatomyError(src, "folder", "does not exist or is not a folder (or an AMBF volume YAML)")
    yaml_geo = _spacing_from_yaml(folder)
    if ambf is None and yaml_geo is None:
        ambf = find_ambf_volume(folder, ambf_unit_m)
    if ambf is not None:
        files = ambf.files
        notes += ambf.notes
    else:
        files = tuple(sorted((f for f in folder.iterdir() if f.suffix.lower() == ".png"), key=natural_key))
    if not files:
        raise AnatomyError(src, "folder", "no .png files")
    n_px = None
    if ambf is not None:
        rgba = _read_rgba(files[0])
        n_px = np.array([rgba.shape[1], rgba.shape[0], len(files)], dtype=np.float64)
    if spacing is not None:
        sp = finite_triple(spacing, src, "spacing", positive=True)
    elif yaml_geo is not None:
        sp = yaml_geo[0]
        notes.append(f"spacing from {yaml_geo[3]}")
    elif ambf is not None and n_px is not None:
        sp = ambf.extent_m / n_px
    else:
        raise AnatomyError(
            src,
            "spacing",
            f"missing: pass spacing=(sx, sy, sz) [m], put one of {_SPACING_FILES} beside the images, "
            "or the simulator's AMBF volume YAML",
        )
    org = np.zeros(3)
    if origin is not None:
        org = finite_triple(origin, src, "origin", positive=False)
    elif yaml_geo is not None and yaml_geo[1] is not None:
        org = yaml_geo[1]
    elif ambf is not None and n_px is not None:
        org = ambf.centre_m - n_px * sp / 2 + sp / 2  # the stack centred on the AMBF position
    conv = convention or (yaml_geo[2] if yaml_geo is not None and yaml_geo[2] else "LPS")
    if conv not in ("LPS", "RAS"):
        raise ConfigError("convention", conv, "must be 'LPS' or 'RAS'", src)
    return _Stack(src, files, sp, org, conv, tuple(notes))


class _Decoder:
    """RGBA pixels -> colour labels.

    Exact table colours, the nearest one within the tolerance, and (beyond it) a
    label of its own per unknown colour (or emptied with ``allow_drop``).
    """

    def __init__(self, ct: ColorTable, tol: float, allow_drop: bool, strict: bool):
        self.names = list(ct.colors)
        self.palette = np.array([ct.colors[n] for n in self.names], dtype=np.float64)
        packed = np.array([(r << 16) | (g << 8) | b for r, g, b in (ct.colors[n] for n in self.names)], dtype=np.uint32)
        order = np.argsort(packed)
        self.sorted, self.label = packed[order], (order + 1).astype(np.int64)
        self.tol, self.allow_drop, self.strict = tol, allow_drop, strict
        self.near_counts = np.zeros(len(self.names) + 1, dtype=np.int64)
        self.dropped = 0
        self.max_dist = 0.0
        self.unknown: dict[int, tuple[int, int, float]] = {}  # packed colour -> (label, nearest index, distance)
        self.unknown_counts: dict[int, int] = {}

    def decode(self, rgba: NDArray[np.uint8], f: Path) -> NDArray[np.int64]:
        """Labels (rows, columns) of one slice (0 = empty)."""
        rgb = rgba[..., :3].astype(np.uint32)
        packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
        opaque = rgba[..., 3] > 0
        px = packed[opaque]
        pos = np.minimum(np.searchsorted(self.sorted, px), len(self.sorted) - 1)
        exact = self.sorted[pos] == px
        lab_px = np.where(exact, self.label[pos], 0)
        rest = np.flatnonzero(~exact)
        if rest.size:
            uniq, inv = np.unique(px[rest], return_inverse=True)
            lab_u = self._inexact(uniq, np.bincount(inv.reshape(-1), minlength=len(uniq)), packed, opaque, f)
            lab_px[rest] = lab_u[inv.reshape(-1)]
        out = np.zeros(packed.shape, dtype=np.int64)
        out[opaque] = lab_px
        return out

    def _inexact(
        self,
        uniq: NDArray[np.uint32],
        n_u: NDArray[np.int64],
        packed: NDArray[Any],
        opaque: NDArray[np.bool_],
        f: Path,
    ) -> NDArray[np.int64]:
        """Labels of the distinct colours that match no table colour exactly."""
        rgb_u = np.stack([(uniq >> 16) & 255, (uniq >> 8) & 255, uniq & 255], axis=1).astype(np.float64)
        dist = np.linalg.norm(rgb_u[:, None, :] - self.palette[None, :, :], axis=2)  # (distinct colours, table)
        best = np.argmin(dist, axis=1)
        d_best = dist[np.arange(len(uniq)), best]
        lab_u = (best + 1).astype(np.int64)
        near = d_best <= self.tol
        if near.any():
            self.near_counts += np.bincount(best[near] + 1, weights=n_u[near], minlength=len(self.names) + 1).astype(
                np.int64
            )
            self.max_dist = max(self.max_dist, float(d_best[near].max()))
        for ui in np.flatnonzero(~near):
            u = int(uniq[ui])
            if self.strict:
                where = np.argwhere(opaque & (packed == u))[0]
                raise AnatomyError(
                    str(f),
                    "color",
                    f"unknown colour {tuple(int(x) for x in rgb_u[ui])} at row {int(where[0])}, column {int(where[1])} "
                    f"({int(n_u[ui])} pixels): nearest is {self.names[int(best[ui])]!r} at distance {d_best[ui]:.1f} > "
                    f"tolerance {self.tol}; add it to the colour table, raise the tolerance, or load without strict",
                )
            if self.allow_drop:
                self.dropped += int(n_u[ui])
                lab_u[ui] = 0
                continue
            if u not in self.unknown:
                self.unknown[u] = (len(self.names) + 1 + len(self.unknown), int(best[ui]), float(d_best[ui]))
            self.unknown_counts[u] = self.unknown_counts.get(u, 0) + int(n_u[ui])
            lab_u[ui] = self.unknown[u][0]
        return lab_u

    def unknown_segments(self) -> list[Segment]:
        """One segment per unknown colour, named "#rrggbb", with its nearest table colour."""
        return [
            Segment(
                f"#{u:06x}",
                lab,
                0,
                known=False,
                nearest=self.names[near],
                nearest_distance=dist,
            )
            for u, (lab, near, dist) in self.unknown.items()
        ]


def _read_volume(stack: _Stack, dec: _Decoder, max_voxels: int) -> NDArray[np.integer[Any]]:
    """The label volume (columns, rows, slices) of the stack."""
    first = _read_rgba(stack.files[0])
    size0 = (first.shape[1], first.shape[0])  # (columns, rows)
    check_volume_size(stack.src, "slices", (size0[0], size0[1], len(stack.files)), max_voxels)
    vol = np.zeros((size0[0], size0[1], len(stack.files)), dtype=np.uint16)
    for k, f in enumerate(stack.files):
        rgba = first if k == 0 else _read_rgba(f)
        rows, cols = rgba.shape[:2]
        if (cols, rows) != size0:
            raise AnatomyError(
                str(f),
                "size",
                f"slice is {cols} x {rows} pixels, the first slice {stack.files[0].name} is {size0[0]} x {size0[1]}",
            )
        labels = dec.decode(rgba, f)
        if labels.max(initial=0) >= 65535:
            raise AnatomyError(str(f), "color", "more than 65534 distinct colours: not a label stack")
        vol[:, :, k] = labels.T  # i = column, j = row
    return vol if vol.max(initial=0) >= 255 else vol.astype(np.uint8)


def _table_segments(
    src: str,
    ct: ColorTable,
    dec: _Decoder,
    mapping: Mapping[Any, Target] | None,
    table: StructureTable,
) -> list[Segment]:
    """The segments of the stack: one per table colour (label i + 1), then the unknown colours.

    Args:
        src: Name of the stack in error messages.
        ct: The colour table the slices were decoded with.
        dec: The decoder after reading every slice (its unknown colours).
        mapping: Colour name, RGB triple or "#rrggbb" -> target, or None for the
            table's ``default_mapping`` (else names equal to structure names).
        table: The control table the targets name.

    Returns:
        The table colours' segments with their targets, followed by one unknown
        segment per colour outside the table.
    """
    segments = [Segment(n, i + 1, 0) for i, n in enumerate(dec.names)]

    def key_of(key: Any) -> list[Segment]:
        nm = color_key(key, ct)
        return [s for s in segments if s.name == nm]

    if mapping is None and ct.default_mapping:
        for seg in segments:
            seg.target = check_target(src, seg.name, ct.default_mapping.get(seg.name), table)
    else:
        resolve_mapping(src, segments, mapping, table, key_of, default_by_name(table))
        for seg in segments:
            seg.known = True  # every colour of the table is known; only colours outside it are unknown
    return segments + dec.unknown_segments()


def _color_report(dec: _Decoder) -> dict[str, Any]:
    """The colour matching's entries of the load report.

    Args:
        dec: The decoder after reading every slice.

    Returns:
        ``nearest_color_voxels`` and ``nearest_color_counts`` (voxels assigned to
        a table colour by nearest match, in total and per colour name),
        ``dropped_voxels`` (unknown colours emptied by ``allow_drop``) and
        ``max_color_distance`` (largest RGB distance, 0..255 units, of a nearest match).
    """
    names = dec.names
    return {
        "nearest_color_voxels": int(dec.near_counts.sum()),
        "nearest_color_counts": {
            names[i - 1]: int(dec.near_counts[i]) for i in range(1, len(names) + 1) if dec.near_counts[i]
        },
        "dropped_voxels": dec.dropped,
        "max_color_distance": dec.max_dist,
    }


def _stack_anatomy(
    stack: _Stack,
    vol: NDArray[np.integer[Any]],
    ct: ColorTable,
    dec: _Decoder,
    mapping: Mapping[Any, Target] | None,
    table: StructureTable,
    cortical_thickness: float,
    missing_structures: str,
    masks: Mapping[str, ArrayLike] | None,
    strict: bool,
) -> Anatomy:
    """The Anatomy of a decoded stack: its segments' targets, its geometry and the colour report.

    Args:
        stack: The stack's files and geometry (spacing and origin [m], convention).
        vol: The label volume (columns, rows, slices) read by :func:`_read_volume`.
        ct: The colour table the slices were decoded with.
        dec: The decoder after reading every slice.
        mapping: Colour name, RGB triple or "#rrggbb" -> target (see :func:`load_png_stack`).
        table: The control table.
        cortical_thickness: Depth [m] of the cortical split of "bone".
        missing_structures: "error" or "drop".
        masks: Structures supplied separately.
        strict: Make unknown colours fatal.

    Returns:
        The assembled anatomy.
    """
    affine = np.eye(4)
    affine[:3, :3] = np.diag(stack.spacing)
    affine[:3, 3] = stack.origin
    segments = _table_segments(stack.src, ct, dec, mapping, table)
    extra = _color_report(dec)
    return assemble(
        src=stack.src,
        fmt="png",
        layers=[vol],
        segments=segments,
        affine=affine,
        convention=stack.convention,
        table=table,
        cortical_thickness=cortical_thickness,
        missing_structures=missing_structures,
        masks=masks,
        extra_report=extra,
        notes=list(stack.notes),
        strict=strict,
    )


def load_png_stack(
    folder: str | Path,
    colors: str | Path | Mapping[str, Sequence[int]] | ColorTable = "jhu-temporal-bone",
    spacing: ArrayLike | None = None,
    mapping: Mapping[Any, Target] | None = None,
    *,
    tolerance: float = DEFAULT_COLOR_TOLERANCE,
    allow_drop: bool = False,
    strict: bool = False,
    origin: ArrayLike | None = None,
    convention: str | None = None,
    structures: StructureTable | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
    ambf_unit_m: float = 1.0,
    max_voxels: int = DEFAULT_MAX_VOXELS,
) -> Anatomy:
    """Load a stack of RGBA PNG slices where each colour is a label and alpha 0 is empty.

    One slice per ``*.png`` file, in natural order of the file names (``2.png``
    before ``10.png``); voxel ``(i, j, k)`` is column i, row j of file k. A pixel
    with alpha > 0 whose RGB matches no colour exactly is assigned to the nearest
    colour (Euclidean RGB distance) if that is within ``tolerance`` and counted
    in the report (anti-aliased edges). A colour beyond the tolerance is an
    *unknown* colour: it loads under a label of its own, named ``"#rrggbb"``, and
    is reported with its voxels and nearest table colour (``LoadReport.unknown``);
    ``strict`` makes it fatal, ``allow_drop`` empties it (counted).

    Geometry, first found: the arguments; a ``spacing.yaml`` beside the images
    (``spacing_mm: [...]`` or ``spacing_m``, optional ``origin_mm`` and ``convention``);
    the JHU drilling simulator's AMBF volume YAML (``folder`` may be that YAML,
    or it is found beside the images: see :mod:`forcectl.twin.loaders.ambf`).

    Args:
        folder: Folder of PNG files, or an AMBF volume YAML naming them.
        colors: Preset name (default "jhu-temporal-bone"), YAML file or mapping name -> RGB.
        spacing: (sx, sy, sz) [m] along column, row, slice (see above when None).
        mapping: Colour name, RGB triple or "#rrggbb" -> target; default the colour
            table's ``default_mapping`` (else names equal to structure names).
        tolerance: Largest RGB distance (0..255 units) for nearest-colour assignment.
        allow_drop: Empty, rather than keep, pixels of unknown colours.
        strict: Make unknown colours fatal.
        origin: Patient position [m] of voxel (0, 0, 0); default 0 or the YAML's.
        convention: "LPS" (default) or "RAS" tag of the axis-aligned frame.
        structures: Control table (default :meth:`StructureTable.default`).
        cortical_thickness: Depth [m] of the cortical split of "bone".
        missing_structures: "error" or "drop" (see :func:`load_slicer_segmentation`).
        masks: Structures supplied separately (see :func:`load_slicer_segmentation`).
        ambf_unit_m: Metres per AMBF unit of an AMBF description (default 1).
        max_voxels: Largest volume accepted (columns x rows x slices).
    """
    path = Path(folder)
    table = structures or StructureTable.default()
    ct_depth = check_positive("cortical_thickness", cortical_thickness)
    tol = check_positive("tolerance", tolerance, str(path), allow_zero=True)
    unit = check_positive("ambf_unit_m", ambf_unit_m)
    ct = color_table(colors)
    stack = _stack(path, spacing, origin, convention, unit)
    dec = _Decoder(ct, tol, allow_drop, strict)
    vol = _read_volume(stack, dec, max_voxels)
    return _stack_anatomy(stack, vol, ct, dec, mapping, table, ct_depth, missing_structures, masks, strict)
