"""Loaders: 3D Slicer segmentations, label-map NRRD / NIfTI and RGBA PNG slice stacks.

Every loader returns an :class:`~forcectl.twin.anatomy.Anatomy` whose structure
table is the *control* table (default :meth:`StructureTable.default`) and puts a
:class:`LoadReport` in ``anatomy.metadata["load_report"]``.

Output labels: structure number ``s`` of the table (0-based) gets the label
value ``s + 1``; a source segment that is mapped to no control structure keeps
its voxels under a label of its own (``n_structures + 1``, ``+ 2``, ...) and is
listed in :attr:`LoadReport.unmapped`, so nothing is lost silently.

Mapping from source segments to control structures (``mapping``): keys are
segment names (``.seg.nrrd``), label values (label maps) or colour names / RGB
triples (PNG stacks); values are

* a structure name of the table (``"facial_nerve"``);
* ``"bone"``: a single bone label, split into cortical and trabecular bone by
  depth below the outer surface of the tissue
  (:func:`~forcectl.twin.anatomy.split_bone_by_depth`, default 1.5 mm);
* a :class:`PlaneSplit`: the part above a plane goes to one structure, the rest
  to another (the JHU "sinus + dura" label: tegmen above, sigmoid sinus below);
* ``None``: deliberately not a control structure (kept and reported).

Source segments that overlap (layers of a ``.seg.nrrd``) are resolved with
critical structures first, then plane splits, then unmapped segments (a
specific segment such as an ossicle drawn over the bulk bone keeps its voxels),
then bone; the number of overlapping voxels is in the report.

Coordinates: patient frame in metres; NRRD files state their ``space``
(LPS or RAS), NIfTI is RAS; ``convention=`` converts (LPS <-> RAS negates the
first two rows of the affine). PNG stacks: ``i`` = column, ``j`` = row,
``k`` = slice file (natural sort), axis-aligned with the given spacing and origin.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from ..config import StructureTable, load_yaml
from ..errors import AnatomyError, ConfigError
from .anatomy import DEFAULT_CORTICAL_THICKNESS, Anatomy, split_bone_by_depth

__all__ = [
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
]

#: Mapping target meaning "one bone label: split into cortical and trabecular bone by depth".
BONE = "bone"
_CORTICAL, _TRABECULAR = "cortical_bone", "trabecular_bone"
#: Default colour tolerance (Euclidean distance in 0..255 RGB) for anti-aliased pixels.
DEFAULT_COLOR_TOLERANCE = 40.0


@dataclass(frozen=True)
class PlaneSplit:
    """Split one source segment by a plane: ``(p - point) . normal > 0`` goes to ``above``.

    Attributes:
        above: Structure name for the part on the side of ``normal`` (e.g. "tegmen").
        below: Structure name for the rest (e.g. "sigmoid_sinus"), or None to keep
            the rest as an unmapped segment.
        point: A point of the plane in patient coordinates [m], in the convention of
            the returned anatomy.
        normal: Plane normal (need not be unit length).
    """

    above: str
    below: str | None
    point: tuple[float, float, float]
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        p = np.asarray(self.point, dtype=float)
        n = np.asarray(self.normal, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ConfigError("PlaneSplit.point", self.point, "expected 3 finite coordinates [m]")
        if n.shape != (3,) or not np.all(np.isfinite(n)) or np.linalg.norm(n) == 0:
            raise ConfigError("PlaneSplit.normal", self.normal, "expected a finite non-zero 3-vector")
        object.__setattr__(self, "point", tuple(float(x) for x in p))
        object.__setattr__(self, "normal", tuple(float(x) for x in n))


Target = str | PlaneSplit | None


@dataclass(frozen=True)
class SegmentRecord:
    """One source segment (segment, label value or colour) and where it went.

    Attributes:
        name: Segment name (for label maps ``"label <v>"``, for PNG the colour name).
        label_value: Its value in the source volume (PNG: 1-based colour index).
        layer: Source layer (0 for a 3-D volume).
        n_voxels: Voxels of the segment in the source.
        target: Structure name, ``"bone"`` (split), ``"above|below"`` (plane split), or "" (unmapped).
        output_label: Label value of an unmapped segment in ``Anatomy.labels``, else 0.
    """

    name: str
    label_value: int
    layer: int
    n_voxels: int
    target: str
    output_label: int = 0


@dataclass(frozen=True)
class LoadReport:
    """What a loader read and how each source segment was mapped.

    Attributes:
        source: File or folder.
        format: "seg.nrrd", "nrrd", "nifti" or "png".
        convention: "LPS" or "RAS" of the returned anatomy.
        shape: Volume shape (ni, nj, nk).
        spacing: Voxel size [m].
        segments: One record per source segment.
        unmapped: Names of source segments mapped to no control structure (kept under their own label).
        structure_voxels: Voxels per control structure in the result.
        overlap_voxels: Voxels claimed by more than one source segment (layered files).
        nearest_color_voxels: PNG: pixels whose colour matched no entry exactly and
            was assigned to the nearest colour within the tolerance.
        nearest_color_counts: PNG: the same per colour name.
        dropped_voxels: PNG: pixels beyond the tolerance, emptied (only with ``allow_drop``).
        max_color_distance: PNG: largest distance of an assigned pixel to its colour.
        cortical_thickness: Depth [m] of the cortical split, or None when no split was made.
        dropped_structures: Table structures removed because nothing mapped to them
            (only with ``missing_structures="drop"``).
        supplied_voxels: Voxels of each structure given separately through ``masks``.
        notes: Other remarks (assumed units, orientation defaults).
    """

    source: str
    format: str
    convention: str
    shape: tuple[int, int, int]
    spacing: tuple[float, float, float]
    segments: tuple[SegmentRecord, ...]
    unmapped: tuple[str, ...]
    structure_voxels: Mapping[str, int]
    overlap_voxels: int = 0
    nearest_color_voxels: int = 0
    nearest_color_counts: Mapping[str, int] = field(default_factory=dict)
    dropped_voxels: int = 0
    max_color_distance: float = 0.0
    cortical_thickness: float | None = None
    dropped_structures: tuple[str, ...] = ()
    supplied_voxels: Mapping[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def summary(self) -> str:
        """A human-readable multi-line summary."""
        lines = [
            f"{self.format} {self.source}: shape {self.shape}, spacing {[round(s * 1e3, 4) for s in self.spacing]} mm, {self.convention}"
        ]
        for s in self.segments:
            tgt = s.target or f"UNMAPPED (label {s.output_label})"
            lines.append(f"  {s.name!r} (value {s.label_value}, layer {s.layer}, {s.n_voxels} voxels) -> {tgt}")
        for name, n in self.structure_voxels.items():
            lines.append(f"  structure {name}: {n} voxels")
        if self.nearest_color_voxels or self.dropped_voxels:
            lines.append(
                f"  nearest-colour pixels {self.nearest_color_voxels} (max distance {self.max_color_distance:.1f}), dropped {self.dropped_voxels}"
            )
        if self.overlap_voxels:
            lines.append(f"  overlapping voxels resolved by precedence: {self.overlap_voxels}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)


@dataclass(frozen=True)
class ColorTable:
    """Named RGB colours (0..255) of a PNG label stack, with a default mapping.

    Attributes:
        name: Table name (preset name or file).
        colors: Colour name -> (r, g, b).
        default_mapping: Colour name -> mapping target used when the caller gives none.
    """

    name: str
    colors: Mapping[str, tuple[int, int, int]]
    default_mapping: Mapping[str, Target] = field(default_factory=dict)


def _parse_color_table(data: Mapping[str, Any], name: str, source: str) -> ColorTable:
    raw = data.get("colors")
    if not isinstance(raw, Mapping) or not raw:
        raise ConfigError("colors", raw, "expected a mapping of colour names to [r, g, b]", source)
    colors: dict[str, tuple[int, int, int]] = {}
    for key, rgb in raw.items():
        try:
            arr = np.asarray(rgb, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"colors.{key}", rgb, "expected [r, g, b] in 0..255", source) from None
        if arr.shape != (3,) or not np.all((arr >= 0) & (arr <= 255)) or not np.all(arr == np.round(arr)):
            raise ConfigError(f"colors.{key}", rgb, "expected [r, g, b] integers in 0..255", source)
        colors[str(key)] = (int(arr[0]), int(arr[1]), int(arr[2]))
    seen: dict[tuple[int, int, int], str] = {}
    for key, rgb in colors.items():
        if rgb in seen:
            raise ConfigError(f"colors.{key}", list(rgb), f"same colour as {seen[rgb]!r}", source)
        seen[rgb] = key
    dm = data.get("default_mapping") or {}
    if not isinstance(dm, Mapping):
        raise ConfigError("default_mapping", dm, "expected a mapping", source)
    for key in dm:
        if key not in colors:
            raise ConfigError(
                f"default_mapping.{key}", dm[key], f"unknown colour; the table has {list(colors)}", source
            )
    return ColorTable(str(data.get("name", name)), colors, {str(k): v for k, v in dm.items()})


def color_table(colors: str | Path | Mapping[str, Sequence[int]] | ColorTable) -> ColorTable:
    """Resolve a colour table: a preset name ("jhu-temporal-bone"), a YAML file, or a mapping.

    A YAML file (and a preset) has ``colors: {name: [r, g, b]}`` and optionally
    ``default_mapping: {name: target}``.
    """
    if isinstance(colors, ColorTable):
        return colors
    if isinstance(colors, Mapping):
        return _parse_color_table({"colors": colors}, "<mapping>", "<mapping>")
    text = str(colors)
    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return _parse_color_table(load_yaml(path), path.stem, str(path))
    preset = resources.files("forcectl.twin").joinpath("presets", f"{text}.yaml")
    if not preset.is_file():
        available = sorted(
            p.name[: -len(".yaml")]
            for p in resources.files("forcectl.twin").joinpath("presets").iterdir()
            if p.name.endswith(".yaml")
        )
        raise ConfigError("colors", text, f"unknown colour preset or file; presets: {available}")
    import yaml

    return _parse_color_table(yaml.safe_load(preset.read_text(encoding="utf-8")), text, f"preset {text}")


# -- the shared assembly ----------------------------------------------------------------


@dataclass
class _Segment:
    name: str
    value: int
    layer: int
    target: Target = None
    n_voxels: int = 0


def _canonical(name: str) -> str:
    return re.sub(r"[^0-9a-z]+", "_", name.strip().lower()).strip("_")


def _check_target(src: str, key: str, target: Any, table: StructureTable) -> Target:
    if target is None or isinstance(target, PlaneSplit):
        names = [] if target is None else [target.above] + ([target.below] if target.below else [])
    elif isinstance(target, str):
        names = [] if target == BONE else [target]
    else:
        raise AnatomyError(
            src, f"mapping[{key}]", f"expected a structure name, 'bone', a PlaneSplit or None, got {target!r}"
        )
    for n in names:
        if n not in table:
            raise AnatomyError(src, f"mapping[{key}]", f"structure {n!r} is not in the table {table.names}")
    if target == BONE:
        for n in (_CORTICAL, _TRABECULAR):
            if n not in table:
                raise AnatomyError(
                    src, f"mapping[{key}]", f"'bone' is split into {_CORTICAL} and {_TRABECULAR}; the table lacks {n!r}"
                )
    return target


def _convert_convention(
    affine: NDArray[np.float64], native: str, convention: str | None, src: str
) -> tuple[NDArray[np.float64], str]:
    if convention is None or convention == native:
        return affine, native
    if convention not in ("LPS", "RAS"):
        raise ConfigError("convention", convention, "must be 'LPS', 'RAS' or None", src)
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    return flip @ affine, convention


def _voxel_counts(layer: NDArray[Any], src: str, where: str) -> dict[int, int]:
    if layer.size == 0:
        return {}
    lo, hi = int(layer.min()), int(layer.max())
    if lo < 0:
        raise AnatomyError(src, where, f"negative label value {lo}")
    if hi < 1 << 20:
        counts = np.bincount(layer.ravel(), minlength=hi + 1)
        nz = np.flatnonzero(counts)
        return {int(v): int(counts[v]) for v in nz}
    vals, counts = np.unique(layer, return_counts=True)
    return {int(v): int(c) for v, c in zip(vals, counts, strict=True)}


def _assemble(
    *,
    src: str,
    fmt: str,
    layers: Sequence[NDArray[Any]],
    segments: list[_Segment],
    affine: NDArray[np.float64],
    convention: str,
    table: StructureTable,
    cortical_thickness: float,
    missing_structures: str,
    masks: Mapping[str, ArrayLike] | None,
    extra_report: Mapping[str, Any],
    notes: list[str],
) -> Anatomy:
    """Merge source layers into the control label volume and build the Anatomy."""
    if missing_structures not in ("error", "drop"):
        raise ConfigError("missing_structures", missing_structures, "must be 'error' or 'drop'", src)
    shape = layers[0].shape
    n_struct = len(table)
    # precedence (highest first): critical structures, plane splits, unmapped segments, bone, bone to split
    by_layer: dict[int, dict[int, _Segment]] = {}
    for seg in segments:
        by_layer.setdefault(seg.layer, {})[seg.value] = seg
    for li, layer in enumerate(layers):
        counts = _voxel_counts(layer, src, f"layer {li}")
        declared = by_layer.get(li, {})
        unknown = sorted(v for v in counts if v != 0 and v not in declared)
        if unknown:
            raise AnatomyError(
                src, f"layer {li}", f"label value(s) {unknown[:10]} are not declared by any segment (unknown label)"
            )
        for v, seg in declared.items():
            seg.n_voxels = counts.get(v, 0)
    critical = [s.name for s in table if s.is_critical]
    bone = [s.name for s in table if not s.is_critical]
    splits = [seg for seg in segments if isinstance(seg.target, PlaneSplit)]
    ranks: list[tuple[str, Any]] = [("s", n) for n in critical] + [("split", i) for i in range(len(splits))]
    unmapped = [seg for seg in segments if seg.target is None]
    # a specific segment drawn over the bulk bone (ossicle, labyrinth) keeps its voxels
    ranks += [("u", i) for i in range(len(unmapped))]
    ranks += [("s", n) for n in bone] + [("bone", None)]
    rank_of = {r: len(ranks) - i for i, r in enumerate(ranks)}  # earlier in the list = higher = wins

    def seg_rank(seg: _Segment) -> int:
        t = seg.target
        if isinstance(t, PlaneSplit):
            return rank_of[("split", splits.index(seg))]
        if t is None:
            return rank_of[("u", unmapped.index(seg))]
        if t == BONE:
            return rank_of[("bone", None)]
        return rank_of[("s", t)]

    rank_dtype = np.uint8 if len(ranks) < 256 else np.int32
    acc = np.zeros(shape, dtype=rank_dtype)
    n_claims = np.zeros(shape, dtype=np.uint8) if len(layers) > 1 else None
    for li, layer in enumerate(layers):
        declared = by_layer.get(li, {})
        if not declared:
            continue
        lut = np.zeros(max(declared) + 1, dtype=rank_dtype)
        for v, seg in declared.items():
            lut[v] = seg_rank(seg)
        r = lut[layer]  # every value of the layer is declared (checked above)
        if n_claims is not None:
            n_claims += r > 0
        np.maximum(acc, r, out=acc)
    overlap = int(np.count_nonzero(n_claims > 1)) if n_claims is not None else 0

    label_of = {s.name: i + 1 for i, s in enumerate(table)}
    extra_labels: dict[str, int] = {seg.name: n_struct + 1 + i for i, seg in enumerate(unmapped)}
    out_of_rank = np.zeros(
        len(ranks) + 1, dtype=np.uint16 if n_struct + len(unmapped) + len(splits) > 254 else np.uint8
    )
    for name in critical + bone:
        out_of_rank[rank_of[("s", name)]] = label_of[name]
    for i, seg in enumerate(unmapped):
        out_of_rank[rank_of[("u", i)]] = extra_labels[seg.name]
    labels = np.asarray(out_of_rank[acc], dtype=out_of_rank.dtype)  # plane splits, bone to split: 0 until below

    def world(mask: NDArray[np.bool_]) -> NDArray[np.float64]:
        ijk = np.argwhere(mask).astype(np.float64)
        return ijk @ affine[:3, :3].T + affine[:3, 3]

    for i, seg in enumerate(splits):
        ps = seg.target
        if not isinstance(ps, PlaneSplit):
            continue
        m = acc == rank_of[("split", i)]
        if not m.any():
            continue
        side = (world(m) - np.asarray(ps.point)) @ np.asarray(ps.normal) > 0
        idx = np.nonzero(m)
        up = tuple(a[side] for a in idx)
        down = tuple(a[~side] for a in idx)
        labels[up] = label_of[ps.above]
        if ps.below is not None:
            labels[down] = label_of[ps.below]
        else:
            value = max([n_struct, *extra_labels.values()]) + 1
            labels[down] = value
            extra_labels[f"{seg.name} (below plane)"] = value
    split_done = None
    bone_mask = acc == rank_of[("bone", None)]
    if bone_mask.any():
        tissue = acc > 0
        cortical, trabecular = split_bone_by_depth(
            bone_mask, tissue, np.linalg.norm(affine[:3, :3], axis=0), cortical_thickness
        )
        labels[cortical] = label_of[_CORTICAL]
        labels[trabecular] = label_of[_TRABECULAR]
        split_done = cortical_thickness
    supplied: dict[str, int] = {}
    for name, raw_mask in (masks or {}).items():
        if name not in table:
            raise AnatomyError(src, f"masks[{name}]", f"structure not in the table {table.names}")
        mk = np.asarray(raw_mask)
        if mk.shape != tuple(shape) or mk.dtype != bool:
            raise AnatomyError(
                src, f"masks[{name}]", f"expected a boolean volume of shape {tuple(shape)}, got {mk.dtype} {mk.shape}"
            )
        labels[mk] = label_of[name]  # a structure supplied separately overrides the mapped source
        supplied[name] = int(np.count_nonzero(mk))

    counts_out = np.bincount(labels.ravel(), minlength=max(int(labels.max()), n_struct) + 1)
    structure_voxels = {name: int(counts_out[label_of[name]]) for name in table.names}
    empty = [n for n, c in structure_voxels.items() if c == 0]
    dropped: tuple[str, ...] = ()
    if empty:
        if missing_structures == "error":
            hint = (
                "map a source segment to it (mapping=...; for one 'sinus + dura' label use a PlaneSplit), "
                "pass a structure table without it, or missing_structures='drop'"
            )
            raise AnatomyError(src, empty[0], f"empty structure: no voxel of the source maps to it ({hint})")
        dropped = tuple(empty)
        notes.append(f"structures without voxels removed from the table: {list(dropped)}")
        keep = [s for s in table if s.name not in dropped]
        if not keep:
            raise AnatomyError(src, "structures", "no structure of the table has voxels")
        new_table = StructureTable(tuple(keep), table.safety_margin)
        remap = np.zeros(max([int(labels.max()), n_struct, *extra_labels.values()]) + 1, dtype=labels.dtype)
        for j, s in enumerate(new_table):
            remap[label_of[s.name]] = j + 1
        base = len(new_table) + 1
        for k, (nm, old) in enumerate(sorted(extra_labels.items(), key=lambda kv: kv[1])):
            remap[old] = base + k
            extra_labels[nm] = base + k
        labels = remap[labels]
        table = new_table
        label_of = {s.name: i + 1 for i, s in enumerate(table)}
        structure_voxels = {n: structure_voxels[n] for n in table.names}

    def target_str(t: Target) -> str:
        if t is None:
            return ""
        if isinstance(t, PlaneSplit):
            return f"{t.above}|{t.below or ''}"
        return t

    records = tuple(
        SegmentRecord(
            s.name,
            s.value,
            s.layer,
            s.n_voxels,
            target_str(s.target),
            extra_labels.get(s.name, 0),
        )
        for s in segments
    )
    empty_segs = [s.name for s in segments if s.n_voxels == 0]
    if empty_segs:
        notes.append(f"source segments without voxels: {empty_segs}")
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    report = LoadReport(
        source=src,
        format=fmt,
        convention=convention,
        shape=(int(shape[0]), int(shape[1]), int(shape[2])),
        spacing=(float(spacing[0]), float(spacing[1]), float(spacing[2])),
        segments=records,
        unmapped=tuple(s.name for s in unmapped),
        structure_voxels=structure_voxels,
        overlap_voxels=overlap,
        cortical_thickness=split_done,
        dropped_structures=dropped,
        supplied_voxels=supplied,
        notes=tuple(notes),
        **extra_report,
    )
    return Anatomy(
        labels,
        affine,
        table,
        {name: (v,) for name, v in label_of.items()},
        convention,
        src,
        {"load_report": report, "extra_labels": dict(extra_labels)},
    )


def _resolve_mapping(
    src: str,
    segments: list[_Segment],
    mapping: Mapping[Any, Target] | None,
    table: StructureTable,
    key_of: Callable[[Any], list[_Segment]],
    default: Callable[[_Segment], Target],
) -> None:
    """Set each segment's target from ``mapping`` (keys resolved by ``key_of``) or ``default``."""
    if mapping is None:
        for seg in segments:
            seg.target = _check_target(src, seg.name, default(seg), table)
        return
    for key, target in mapping.items():
        matched = key_of(key)
        if not matched:
            names = [s.name for s in segments]
            raise AnatomyError(
                src, f"mapping[{key!r}]", f"names a segment/label that is not in the volume; it has {names}"
            )
        checked = _check_target(src, str(key), target, table)
        for seg in matched:
            seg.target = checked


def _default_by_name(table: StructureTable) -> Callable[[_Segment], Target]:
    aliases = {_canonical(n): n for n in table.names}
    aliases.update({_canonical(n.replace("_", " ")): n for n in table.names})
    if _CORTICAL in table and _TRABECULAR in table:
        aliases.setdefault("bone", BONE)
    extra = {"cortical": _CORTICAL, "trabecular": _TRABECULAR, "sinus": "sigmoid_sinus", "sigmoid": "sigmoid_sinus"}
    for k, v in extra.items():
        if v in table:
            aliases.setdefault(k, v)

    def default(seg: _Segment) -> Target:
        return aliases.get(_canonical(seg.name))

    return default


# -- NRRD ----------------------------------------------------------------------------------

_SPACES = {
    "left-posterior-superior": "LPS",
    "lps": "LPS",
    "right-anterior-superior": "RAS",
    "ras": "RAS",
}
_UNITS = {"mm": 1e-3, "millimeter": 1e-3, "millimeters": 1e-3, "m": 1.0, "meter": 1.0, "um": 1e-6, "micron": 1e-6}


def _read_nrrd(path: str | Path) -> tuple[NDArray[Any], dict[str, Any], str]:
    import nrrd

    p = Path(path)
    src = str(p)
    if not p.is_file():
        raise AnatomyError(src, "file", "does not exist or is not a file")
    try:
        data, header = nrrd.read(src)
    except Exception as exc:  # pynrrd raises NRRDError, ValueError, OSError, ... for broken files
        raise AnatomyError(src, "file", f"not a readable NRRD file ({exc})") from None
    return data, dict(header), src


def _nrrd_geometry(
    header: Mapping[str, Any], src: str, spatial_axes: list[int]
) -> tuple[NDArray[np.float64], str, list[str]]:
    notes: list[str] = []
    space = header.get("space")
    if space is None:
        raise AnatomyError(src, "space", "missing; the patient convention (LPS or RAS) must be stated")
    conv = _SPACES.get(str(space).lower())
    if conv is None:
        raise AnatomyError(
            src, "space", f"unsupported space {space!r}; expected left-posterior-superior or right-anterior-superior"
        )
    dirs = header.get("space directions")
    if dirs is None:
        raise AnatomyError(src, "space directions", "missing (voxel spacing and orientation)")
    D = np.asarray(dirs, dtype=np.float64)
    if D.ndim != 2 or D.shape[1] != 3 or D.shape[0] <= max(spatial_axes):
        raise AnatomyError(src, "space directions", f"expected one 3-vector per axis, got shape {D.shape}")
    D = D[spatial_axes]
    if not np.all(np.isfinite(D)):
        raise AnatomyError(src, "space directions", f"non-finite spacing/direction {D.tolist()}")
    if abs(np.linalg.det(D)) < 1e-12:
        raise AnatomyError(src, "space directions", f"zero spacing or degenerate directions {D.tolist()}")
    units = header.get("space units")
    scale = 1e-3
    if units is None:
        notes.append("no 'space units': millimetres assumed")
    else:
        us = {str(u).lower() for u in units}
        if len(us) != 1 or next(iter(us)) not in _UNITS:
            raise AnatomyError(src, "space units", f"expected one of {sorted(_UNITS)}, got {list(units)}")
        scale = _UNITS[next(iter(us))]
    origin = header.get("space origin")
    if origin is None:
        notes.append("no 'space origin': origin (0, 0, 0) assumed")
        o = np.zeros(3)
    else:
        o = np.asarray(origin, dtype=np.float64)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise AnatomyError(src, "space origin", f"expected 3 finite numbers, got {origin!r}")
    affine = np.eye(4)
    affine[:3, :3] = D.T * scale  # column c = direction (and spacing) of voxel axis c
    affine[:3, 3] = o * scale
    return affine, conv, notes


def _integer_volume(data: NDArray[Any], src: str, where: str) -> NDArray[Any]:
    if np.issubdtype(data.dtype, np.integer) or data.dtype == bool:
        return np.asarray(data)
    if np.issubdtype(data.dtype, np.floating):
        if not np.all(np.isfinite(data)) or not np.all(data == np.round(data)):
            raise AnatomyError(src, where, f"label volume of dtype {data.dtype} holds non-integer values")
        return data.astype(np.int64)
    raise AnatomyError(src, where, f"unsupported voxel type {data.dtype}")


def load_slicer_segmentation(
    path: str | Path,
    mapping: Mapping[str, Target] | None = None,
    *,
    structures: StructureTable | None = None,
    convention: str | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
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

    Raises:
        AnatomyError: Missing or invalid header field, unknown label, mapping
            naming a segment not in the file, empty structure (naming file and field).
    """
    table = structures or StructureTable.default()
    ct = check_positive("cortical_thickness", cortical_thickness)
    data, header, src = _read_nrrd(path)
    data = _integer_volume(data, src, "type")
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
    affine, native, notes = _nrrd_geometry(header, src, spatial)
    affine, conv = _convert_convention(affine, native, convention, src)

    indices = sorted({int(m.group(1)) for k in header if (m := re.match(r"Segment(\d+)_Name$", k))})
    if not indices:
        raise AnatomyError(src, "Segment0_Name", "no Segment<i>_Name header field: not a Slicer segmentation")
    segments: list[_Segment] = []
    ids: dict[str, _Segment] = {}
    for i in indices:
        name = str(header[f"Segment{i}_Name"])
        has_value = f"Segment{i}_LabelValue" in header
        has_layer = f"Segment{i}_Layer" in header
        try:
            value = int(header[f"Segment{i}_LabelValue"]) if has_value else (1 if len(layers) > 1 else i + 1)
            layer = int(header[f"Segment{i}_Layer"]) if has_layer else (i if len(layers) > 1 else 0)
        except (TypeError, ValueError):
            raise AnatomyError(src, f"Segment{i}_LabelValue/Layer", "not an integer") from None
        if not (has_value and has_layer):
            notes.append(f"Segment{i} has no LabelValue/Layer: legacy layout assumed (value {value}, layer {layer})")
        if not 0 <= layer < len(layers):
            raise AnatomyError(
                src, f"Segment{i}_Layer", f"layer {layer} outside the {len(layers)} layer(s) of the file"
            )
        if value <= 0:
            raise AnatomyError(src, f"Segment{i}_LabelValue", f"must be > 0, got {value}")
        if any(s.layer == layer and s.value == value for s in segments):
            raise AnatomyError(src, f"Segment{i}_LabelValue", f"value {value} in layer {layer} is used by two segments")
        seg = _Segment(name, value, layer)
        segments.append(seg)
        sid = header.get(f"Segment{i}_ID")
        if sid is not None:
            ids[str(sid)] = seg

    def key_of(key: Any) -> list[_Segment]:
        named = [s for s in segments if s.name == key]
        return named or ([ids[key]] if key in ids else [])

    _resolve_mapping(src, segments, mapping, table, key_of, _default_by_name(table))
    return _assemble(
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
    )


def load_label_map(
    path: str | Path,
    mapping: Mapping[int, Target],
    *,
    structures: StructureTable | None = None,
    convention: str | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
) -> Anatomy:
    """Load an integer label map from NRRD (``.nrrd``, ``.nhdr``) or NIfTI (``.nii``, ``.nii.gz``).

    Every non-zero label value of the volume must appear in ``mapping`` (map it
    to None to keep it without a control structure); a label that does not is an
    error, and so is a mapping key that does not occur in the volume.

    NRRD geometry comes from ``space`` / ``space directions`` / ``space origin``;
    NIfTI geometry from the sform (or qform) affine, which is RAS by definition,
    with the spatial unit from ``xyzt_units`` (mm when unknown, noted in the report).

    Args:
        path: The file.
        mapping: Label value -> target (structure name, "bone", PlaneSplit, None).
        structures: Control table (default :meth:`StructureTable.default`).
        convention: "LPS" / "RAS" to convert to, or None to keep the file's.
        cortical_thickness: Depth [m] of the cortical split for a "bone" label.
        missing_structures: "error" or "drop" (see :func:`load_slicer_segmentation`).
        masks: Structures supplied separately (see :func:`load_slicer_segmentation`).
    """
    table = structures or StructureTable.default()
    ct = check_positive("cortical_thickness", cortical_thickness)
    p = Path(path)
    name = p.name.lower()
    notes: list[str] = []
    if name.endswith((".nii", ".nii.gz")):
        src = str(p)
        data, affine, native = _read_nifti(p, notes)
        fmt = "nifti"
    elif name.endswith((".nrrd", ".nhdr")):
        raw, header, src = _read_nrrd(p)
        data = _integer_volume(raw, src, "type")
        if data.ndim != 3:
            raise AnatomyError(src, "dimension", f"expected a 3-D label map, got {data.ndim}-D")
        affine, native, notes = _nrrd_geometry(header, src, [0, 1, 2])
        fmt = "nrrd"
    else:
        raise AnatomyError(str(p), "file", "unknown extension; expected .nrrd, .nhdr, .nii or .nii.gz")
    affine, conv = _convert_convention(affine, native, convention, src)
    if not isinstance(mapping, Mapping):
        raise AnatomyError(src, "mapping", "a label map needs a mapping {label value: structure}")
    counts = _voxel_counts(data, src, "labels")
    segments = [_Segment(f"label {v}", v, 0) for v in sorted(counts) if v != 0]

    def key_of(key: Any) -> list[_Segment]:
        try:
            v = int(key)
        except (TypeError, ValueError):
            return []
        return [s for s in segments if s.value == v]

    _resolve_mapping(src, segments, mapping, table, key_of, lambda s: None)
    mentioned = {s.value for k in mapping for s in key_of(k)}
    unmentioned = [s.value for s in segments if s.value not in mentioned]
    if unmentioned:
        raise AnatomyError(
            src,
            "labels",
            f"unknown label value(s) {unmentioned[:10]} (not in the mapping; map them to None to keep them)",
        )
    return _assemble(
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
    )


def _read_nifti(p: Path, notes: list[str]) -> tuple[NDArray[Any], NDArray[np.float64], str]:
    import nibabel as nib

    src = str(p)
    if not p.is_file():
        raise AnatomyError(src, "file", "does not exist or is not a file")
    try:
        img: Any = nib.load(src)
        raw = np.asanyarray(img.dataobj)
    except Exception as exc:  # nibabel raises ImageFileError, EOFError, ... for broken files
        raise AnatomyError(src, "file", f"not a readable NIfTI file ({exc})") from None
    if raw.ndim == 4 and raw.shape[3] == 1:
        raw = raw[..., 0]
    if raw.ndim != 3:
        raise AnatomyError(src, "dim", f"expected a 3-D label map, got shape {raw.shape}")
    data = _integer_volume(raw, src, "datatype")
    hdr = img.header
    zooms = np.asarray(hdr.get_zooms()[:3], dtype=float)
    if not np.all(np.isfinite(zooms)) or np.any(zooms <= 0):
        raise AnatomyError(src, "pixdim", f"missing or non-finite voxel spacing {zooms.tolist()}")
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
    return data, affine, "RAS"


# -- PNG stacks ----------------------------------------------------------------------------

_SPACING_FILES = ("spacing.yaml", "spacing.yml", "volume.yaml", "volume.yml")


def _read_rgba(f: Path) -> NDArray[np.uint8]:
    from PIL import Image

    try:
        with Image.open(f) as im:
            return np.asarray(im.convert("RGBA"))
    except Exception as exc:  # PIL raises UnidentifiedImageError, OSError, ... for broken files
        raise AnatomyError(str(f), "file", f"not a readable PNG ({exc})") from None


def _natural_key(p: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", p.name)]


def _spacing_from_yaml(folder: Path) -> tuple[NDArray[np.float64], NDArray[np.float64] | None, str | None, str] | None:
    for name in _SPACING_FILES:
        f = folder / name
        if f.is_file():
            data = load_yaml(f)
            src = str(f)
            if "spacing_mm" in data:
                raw, scale, key = data["spacing_mm"], 1e-3, "spacing_mm"
            elif "spacing_m" in data:
                raw, scale, key = data["spacing_m"], 1.0, "spacing_m"
            else:
                raise AnatomyError(src, "spacing_mm", "missing (give spacing_mm: [sx, sy, sz] or spacing_m)")
            sp = _finite_triple(raw, src, key, positive=True) * scale
            origin = None
            for okey, oscale in (("origin_mm", 1e-3), ("origin_m", 1.0)):
                if okey in data:
                    origin = _finite_triple(data[okey], src, okey, positive=False) * oscale
            conv = data.get("convention")
            return sp, origin, None if conv is None else str(conv), src
    return None


def _finite_triple(raw: Any, src: str, key: str, *, positive: bool) -> NDArray[np.float64]:
    try:
        arr = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise AnatomyError(src, key, f"expected 3 numbers, got {raw!r}") from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise AnatomyError(src, key, f"expected 3 finite {'positive ' if positive else ''}numbers, got {raw!r}")
    return arr


def _parse_color_key(key: Any, ct: ColorTable) -> str | None:
    if isinstance(key, str):
        if key in ct.colors:
            return key
        if re.fullmatch(r"#?[0-9a-fA-F]{6}", key):
            h = key.lstrip("#")
            rgb = (int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16))
        else:
            return None
    else:
        try:
            rgb_arr = np.asarray(key, dtype=int)
        except (TypeError, ValueError):
            return None
        if rgb_arr.shape != (3,):
            return None
        rgb = (int(rgb_arr[0]), int(rgb_arr[1]), int(rgb_arr[2]))
    for name, c in ct.colors.items():
        if c == rgb:
            return name
    return None


def load_png_stack(
    folder: str | Path,
    colors: str | Path | Mapping[str, Sequence[int]] | ColorTable = "jhu-temporal-bone",
    spacing: ArrayLike | None = None,
    mapping: Mapping[Any, Target] | None = None,
    *,
    tolerance: float = DEFAULT_COLOR_TOLERANCE,
    allow_drop: bool = False,
    origin: ArrayLike | None = None,
    convention: str | None = None,
    structures: StructureTable | None = None,
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS,
    missing_structures: str = "error",
    masks: Mapping[str, ArrayLike] | None = None,
) -> Anatomy:
    """Load a stack of RGBA PNG slices where each colour is a label and alpha 0 is empty.

    One slice per ``*.png`` file, in natural order of the file names (``2.png``
    before ``10.png``); voxel ``(i, j, k)`` is column i, row j of file k. A pixel
    with alpha > 0 whose RGB matches no colour exactly is assigned to the nearest
    colour (Euclidean RGB distance) if that is within ``tolerance`` and counted
    in the report (anti-aliased edges); beyond it the load fails, unless
    ``allow_drop`` empties such pixels (also counted).

    Args:
        folder: Folder of PNG files.
        colors: Preset name (default "jhu-temporal-bone"), YAML file or mapping name -> RGB.
        spacing: (sx, sy, sz) [m] along column, row, slice; when None, read from a
            ``spacing.yaml`` (``spacing_mm: [...]`` or ``spacing_m``, optional
            ``origin_mm`` and ``convention``) beside the images.
        mapping: Colour name, RGB triple or "#rrggbb" -> target; default the colour
            table's ``default_mapping`` (else names equal to structure names).
        tolerance: Largest RGB distance (0..255 units) for nearest-colour assignment.
        allow_drop: Empty, rather than reject, pixels beyond the tolerance.
        origin: Patient position [m] of voxel (0, 0, 0); default 0 or the YAML's.
        convention: "LPS" (default) or "RAS" tag of the axis-aligned frame.
        structures: Control table (default :meth:`StructureTable.default`).
        cortical_thickness: Depth [m] of the cortical split of "bone".
        missing_structures: "error" or "drop" (see :func:`load_slicer_segmentation`).
        masks: Structures supplied separately (see :func:`load_slicer_segmentation`).
    """
    dirpath = Path(folder)
    src = str(dirpath)
    table = structures or StructureTable.default()
    ct_depth = check_positive("cortical_thickness", cortical_thickness)
    tol = check_positive("tolerance", tolerance, src, allow_zero=True)
    ct = color_table(colors)
    if not dirpath.is_dir():
        raise AnatomyError(src, "folder", "does not exist or is not a folder")
    files = sorted((f for f in dirpath.iterdir() if f.suffix.lower() == ".png"), key=_natural_key)
    if not files:
        raise AnatomyError(src, "folder", "no .png files")
    notes: list[str] = []
    yaml_geo = _spacing_from_yaml(dirpath)
    if spacing is None:
        if yaml_geo is None:
            raise AnatomyError(
                src,
                "spacing",
                f"missing: pass spacing=(sx, sy, sz) [m] or put one of {_SPACING_FILES} beside the images",
            )
        sp = yaml_geo[0]
        notes.append(f"spacing from {yaml_geo[3]}")
    else:
        sp = _finite_triple(spacing, src, "spacing", positive=True)
    org = np.zeros(3)
    if origin is not None:
        org = _finite_triple(origin, src, "origin", positive=False)
    elif yaml_geo is not None and yaml_geo[1] is not None:
        org = yaml_geo[1]
    conv = convention or (yaml_geo[2] if yaml_geo is not None and yaml_geo[2] else "LPS")
    if conv not in ("LPS", "RAS"):
        raise ConfigError("convention", conv, "must be 'LPS' or 'RAS'", src)

    names = list(ct.colors)
    palette = np.array([ct.colors[n] for n in names], dtype=np.float64)
    pal_packed = np.array([(r << 16) | (g << 8) | b for r, g, b in (ct.colors[n] for n in names)], dtype=np.uint32)
    order = np.argsort(pal_packed)
    pal_sorted, pal_label = pal_packed[order], (order + 1).astype(np.int64)
    first = _read_rgba(files[0])
    size0 = (first.shape[1], first.shape[0])  # (columns, rows)
    vol = np.zeros((size0[0], size0[1], len(files)), dtype=np.uint8 if len(names) < 255 else np.uint16)
    near_counts = np.zeros(len(names) + 1, dtype=np.int64)
    dropped = 0
    max_dist = 0.0
    for k, f in enumerate(files):
        rgba = first if k == 0 else _read_rgba(f)
        rows, cols = rgba.shape[:2]
        if (cols, rows) != size0:
            raise AnatomyError(
                str(f),
                "size",
                f"slice is {cols} x {rows} pixels, the first slice {files[0].name} is {size0[0]} x {size0[1]}",
            )
        rgb = rgba[..., :3].astype(np.uint32)
        packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
        opaque = rgba[..., 3] > 0
        px = packed[opaque]
        pos = np.minimum(np.searchsorted(pal_sorted, px), len(pal_sorted) - 1)
        exact = pal_sorted[pos] == px
        lab_px = np.where(exact, pal_label[pos], 0)
        rest = np.flatnonzero(~exact)
        if rest.size:  # anti-aliased or unknown colours: nearest table colour per distinct colour
            uniq, inv = np.unique(px[rest], return_inverse=True)
            n_u = np.bincount(inv.reshape(-1), minlength=len(uniq))
            rgb_u = np.stack([(uniq >> 16) & 255, (uniq >> 8) & 255, uniq & 255], axis=1).astype(np.float64)
            dist = np.linalg.norm(rgb_u[:, None, :] - palette[None, :, :], axis=2)  # (distinct colours, table)
            best = np.argmin(dist, axis=1)
            d_best = dist[np.arange(len(uniq)), best]
            lab_u = (best + 1).astype(np.int64)
            near = d_best <= tol
            if near.any():
                near_counts += np.bincount(best[near] + 1, weights=n_u[near], minlength=len(names) + 1).astype(np.int64)
                max_dist = max(max_dist, float(d_best[near].max()))
            far = ~near
            if far.any():
                if not allow_drop:
                    ui = int(np.flatnonzero(far)[0])
                    u = int(uniq[ui])
                    where = np.argwhere(opaque & (packed == u))[0]
                    raise AnatomyError(
                        str(f),
                        "color",
                        f"unknown colour {tuple(int(x) for x in rgb_u[ui])} at row {int(where[0])}, column {int(where[1])} "
                        f"({int(n_u[ui])} pixels): nearest is {names[int(best[ui])]!r} at distance {d_best[ui]:.1f} > "
                        f"tolerance {tol}; add it to the colour table, raise the tolerance, or allow_drop=True",
                    )
                dropped += int(n_u[far].sum())
                lab_u[far] = 0
            lab_px[rest] = lab_u[inv.reshape(-1)]
        slice_labels = np.zeros((rows, cols), dtype=vol.dtype)
        slice_labels[opaque] = lab_px
        vol[:, :, k] = slice_labels.T  # i = column, j = row
    affine = np.eye(4)
    affine[:3, :3] = np.diag(sp)
    affine[:3, 3] = org
    segments = [_Segment(n, i + 1, 0) for i, n in enumerate(names)]

    def key_of(key: Any) -> list[_Segment]:
        nm = _parse_color_key(key, ct)
        return [s for s in segments if s.name == nm]

    if mapping is None and ct.default_mapping:
        for seg in segments:
            seg.target = _check_target(src, seg.name, ct.default_mapping.get(seg.name), table)
    else:
        _resolve_mapping(src, segments, mapping, table, key_of, _default_by_name(table))
    # colours of the table absent from the images are reported, not mapped to empty structures
    extra = {
        "nearest_color_voxels": int(near_counts.sum()),
        "nearest_color_counts": {names[i - 1]: int(near_counts[i]) for i in range(1, len(names) + 1) if near_counts[i]},
        "dropped_voxels": dropped,
        "max_color_distance": max_dist,
    }
    return _assemble(
        src=src,
        fmt="png",
        layers=[vol],
        segments=segments,
        affine=affine,
        convention=conv,
        table=table,
        cortical_thickness=ct_depth,
        missing_structures=missing_structures,
        masks=masks,
        extra_report=extra,
        notes=notes,
    )
