"""A procedural temporal-bone phantom: the default anatomy for tests and the demo.

Frame and units (the *phantom frame*, used as the patient frame, metres):

* ``z`` is up, out of the bone towards the robot; the surgeon drills from
  ``+z`` downwards. The flat top surface of the bone is the plane
  ``z = PHANTOM_SURFACE_Z`` (0 m); there is air above it.
* ``x`` and ``y`` lie in the surface plane with the origin at the centre of the
  bone block: ``-x`` is the side of the sigmoid sinus (posterior in a lateral
  view), ``+y`` the side of the tegmen (superior).
* The volume's convention tag is "RAS" (the axes are right-handed); the phantom
  is not a particular patient.

Geometry (defaults; every length parameter is in metres):

* a bone block spanning the volume minus ``side_air`` on each side, from the
  surface ``z = 0`` down to ``-bone_height``;
* cortical bone: the bone within ``cortical_thickness`` (1.5 mm) of the outer
  surface of the block (:func:`~forcectl.twin.anatomy.split_bone_by_depth`);
  trabecular bone inside it;
* the sigmoid sinus: a tube of radius 2.2 mm along ``y`` on the ``-x`` side, its
  top about 3.8 mm under the surface;
* the tegmen (dura): a 1 mm plate under the ``+y`` strip, tilted 15 degrees,
  its top about 3.5 mm under the surface;
* the facial nerve: a curved tube of radius 0.7 mm, from (1.5, 3, -6.5) mm down to
  (5.5, -7, -9.5) mm, its top about 5.8 mm under the surface.

Every critical structure lies deeper than the cortical shell (it is clipped to
bone depth >= ``min_cover``), so a burr coming from above reaches it only
through bone. The seed jitters the control points of the centre lines, the
tegmen depth and the tube radii (default standard deviation 0.3 mm), so the
phantom is deterministic from ``seed`` and its parameters.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from math import comb

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive, finite_float
from ..config import StructureTable
from ..errors import AnatomyError, ConfigError
from .anatomy import DEFAULT_CORTICAL_THICKNESS, Anatomy, bone_depth

__all__ = [
    "PHANTOM_LABELS",
    "PHANTOM_SURFACE_Z",
    "PhantomGeometry",
    "PhantomParams",
    "phantom_geometry",
    "temporal_bone_phantom",
]

#: z [m] of the flat top bone surface of the phantom in its patient frame.
PHANTOM_SURFACE_Z = 0.0

#: Label value of each structure of the default table in the phantom volume (0 = air).
PHANTOM_LABELS: Mapping[str, int] = {
    "facial_nerve": 1,
    "tegmen": 2,
    "sigmoid_sinus": 3,
    "cortical_bone": 4,
    "trabecular_bone": 5,
}

_CRITICAL = ("facial_nerve", "tegmen", "sigmoid_sinus")
_MM = 1e-3


@dataclass(frozen=True)
class PhantomParams:
    """Parameters of the phantom (all lengths in metres, angles in degrees).

    Attributes:
        voxel_size: Isotropic voxel edge [m]. Default 0.2 mm.
        size: Volume extent (x, y, z) [m]. Default (24, 24, 16) mm -> 120 x 120 x 80 voxels.
        air_above: Air between the bone surface and the top of the volume [m]. Default 2 mm.
        side_air: Air around the bone block on the x and y sides [m]. Default 1 mm.
        bone_height: Height of the bone block below the surface [m]. Default 13 mm.
        cortical_thickness: Depth of the cortical shell [m]. Default 1.5 mm.
        min_cover: Critical structures are clipped to bone depth >= this [m]. Default 1.5 mm.
        sinus_radius: Radius of the sigmoid sinus tube [m]. Default 2.2 mm.
        sinus_depth: Depth of the sinus centre line below the surface at its upper end [m]. Default 6 mm.
        nerve_radius: Radius of the facial nerve tube [m]. Default 0.7 mm.
        nerve_depth: Depth of the nerve centre line at its upper end [m]. Default 6.5 mm.
        tegmen_thickness: Thickness of the tegmen plate [m]. Default 1 mm.
        tegmen_depth: Depth of the tegmen mid-plane at the plate's centre [m]. Default 4 mm.
        tegmen_tilt_deg: Tilt of the plate about the x axis [deg], deeper towards +y. Default 15.
        jitter: Standard deviation of the seeded perturbations [m]. Default 0.3 mm (0 disables).
    """

    voxel_size: float = 0.2 * _MM
    size: tuple[float, float, float] = (24 * _MM, 24 * _MM, 16 * _MM)
    air_above: float = 2 * _MM
    side_air: float = 1 * _MM
    bone_height: float = 13 * _MM
    cortical_thickness: float = DEFAULT_CORTICAL_THICKNESS
    min_cover: float = 1.5 * _MM
    sinus_radius: float = 2.2 * _MM
    sinus_depth: float = 6.0 * _MM
    nerve_radius: float = 0.7 * _MM
    nerve_depth: float = 6.5 * _MM
    tegmen_thickness: float = 1.0 * _MM
    tegmen_depth: float = 4.0 * _MM
    tegmen_tilt_deg: float = 15.0
    jitter: float = 0.3 * _MM

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name in ("size", "tegmen_tilt_deg"):
                continue
            allow_zero = f.name in ("jitter", "side_air", "min_cover")
            object.__setattr__(
                self, f.name, check_positive(f"phantom.{f.name}", getattr(self, f.name), allow_zero=allow_zero)
            )
        size = tuple(float(x) for x in np.atleast_1d(np.asarray(self.size, dtype=float)))
        if len(size) != 3 or any(not np.isfinite(x) or x <= 0 for x in size):
            raise ConfigError("phantom.size", self.size, "expected 3 finite positive lengths [m]")
        object.__setattr__(self, "size", size)
        tilt = finite_float("phantom.tegmen_tilt_deg", self.tegmen_tilt_deg)
        if abs(tilt) >= 60:
            raise ConfigError("phantom.tegmen_tilt_deg", tilt, "must be within (-60, 60) degrees")
        object.__setattr__(self, "tegmen_tilt_deg", tilt)
        if self.air_above + self.bone_height > size[2]:
            raise ConfigError(
                "phantom.bone_height", self.bone_height, f"air_above + bone_height exceeds the volume height {size[2]}"
            )
        if 2 * self.side_air >= min(size[0], size[1]):
            raise ConfigError("phantom.side_air", self.side_air, "leaves no room for the bone block")
        if min(size) < 4 * self.voxel_size:
            raise ConfigError("phantom.voxel_size", self.voxel_size, f"too coarse for the volume size {size}")

    @property
    def shape(self) -> tuple[int, int, int]:
        """Volume shape (ni, nj, nk) = round(size / voxel_size)."""
        n = np.rint(np.asarray(self.size) / self.voxel_size).astype(int)
        return (int(n[0]), int(n[1]), int(n[2]))


@dataclass(frozen=True)
class PhantomGeometry:
    """The analytic geometry behind a phantom (patient frame, metres), for planning.

    Attributes:
        surface_z: z of the flat top bone surface [m] (:data:`PHANTOM_SURFACE_Z`).
        bone_min: Lower corner (x, y, z) of the bone block [m].
        bone_max: Upper corner (x, y, z) of the bone block [m] (``bone_max[2] == surface_z``).
        cortical_thickness: Depth of the cortical shell [m].
        centerlines: Centre lines (m, 3) [m] of the tubes ("facial_nerve", "sigmoid_sinus").
        radii: Tube radius [m] per tube.
        tegmen_point: A point on the tegmen mid-plane [m].
        tegmen_normal: Unit normal of the tegmen plane (pointing up, +z component).
        tegmen_thickness: Plate thickness [m].
        tegmen_extent: ((x_min, x_max), (y_min, y_max)) of the plate [m].
        targets: One point [m] per structure for a drilling plan: for a critical
            structure, the point 1 mm (in bone) above its shallowest point; for
            cortical bone, 0.75 mm under the surface at the block centre; for
            trabecular bone, 3 mm under the surface away from the critical structures.
        top_points: Shallowest point [m] of each critical structure (its top surface).
    """

    surface_z: float
    bone_min: NDArray[np.float64]
    bone_max: NDArray[np.float64]
    cortical_thickness: float
    centerlines: Mapping[str, NDArray[np.float64]]
    radii: Mapping[str, float]
    tegmen_point: NDArray[np.float64]
    tegmen_normal: NDArray[np.float64]
    tegmen_thickness: float
    tegmen_extent: tuple[tuple[float, float], tuple[float, float]]
    targets: Mapping[str, NDArray[np.float64]]
    top_points: Mapping[str, NDArray[np.float64]]

    def cover_depth(self, name: str) -> float:
        """Bone thickness [m] above the shallowest point of critical structure ``name``."""
        if name not in self.top_points:
            raise ConfigError("structure", name, f"not a phantom critical structure; one of {sorted(self.top_points)}")
        return float(self.surface_z - self.top_points[name][2])


def _bezier(control: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """Sample n points of the Bezier curve B(t) = sum_i C(k, i) t^i (1 - t)^(k - i) P_i, t in [0, 1]."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    k = len(control) - 1
    out = np.zeros((n, 3))
    for i, c in enumerate(control):
        out += comb(k, i) * (t**i) * ((1 - t) ** (k - i)) * c
    return out


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / np.linalg.norm(v)


def _top_points(
    centerlines: dict[str, NDArray[np.float64]],
    radii: dict[str, float],
    tegmen_point: NDArray[np.float64],
    tegmen_normal: NDArray[np.float64],
    tegmen_extent: tuple[tuple[float, float], tuple[float, float]],
    tegmen_thickness: float,
) -> dict[str, NDArray[np.float64]]:
    """The shallowest point [m] of each critical structure, read-only.

    Args:
        centerlines: Tube name -> sampled centre line (n, 3) [m].
        radii: Tube name -> radius [m].
        tegmen_point: A point [m] of the tegmen plate's mid-plane.
        tegmen_normal: Unit normal of the plate (deeper towards +y).
        tegmen_extent: ((x_min, x_max), (y_min, y_max)) [m] of the plate.
        tegmen_thickness: Thickness [m] of the plate.

    Returns:
        Structure name -> its highest point: the top of each tube above its highest
        centre-line point, and the plate's upper face at its low-y edge.
    """
    top: dict[str, NDArray[np.float64]] = {}
    for name, cl in centerlines.items():
        c = cl[int(np.argmax(cl[:, 2]))]
        top[name] = c + np.array([0.0, 0.0, radii[name]])
    # the highest point of the tilted plate: its upper face at the low-y edge
    y_hi_face = tegmen_extent[1][0]
    n = tegmen_normal
    # plane n.(q - p0) = +t/2 -> z at (x=0, y)
    z_face = tegmen_point[2] + (0.5 * tegmen_thickness - n[1] * (y_hi_face - tegmen_point[1])) / n[2]
    top["tegmen"] = np.array([0.0, y_hi_face, z_face])
    for v in top.values():
        v.setflags(write=False)
    return top


def _targets(
    top: dict[str, NDArray[np.float64]], p: PhantomParams, fx: float, fy: float
) -> dict[str, NDArray[np.float64]]:
    """A drilling target [m] per structure, read-only.

    Args:
        top: Critical structure name -> its shallowest point [m].
        p: The phantom's parameters.
        fx: Half-width of the bone block along x over the default 11 mm.
        fy: Half-width of the bone block along y over the default 11 mm.

    Returns:
        Structure name -> target: 1 mm above each critical structure's top, the middle
        of the cortical shell under the surface centre, and a point in trabecular bone.
    """
    z0 = PHANTOM_SURFACE_Z
    targets: dict[str, NDArray[np.float64]] = {name: top[name] + np.array([0.0, 0.0, 1.0 * _MM]) for name in _CRITICAL}
    targets["cortical_bone"] = np.array([0.0, 0.0, z0 - 0.5 * p.cortical_thickness])
    targets["trabecular_bone"] = np.array([-1.0 * fx * _MM, -5.0 * fy * _MM, z0 - p.cortical_thickness - 1.5 * _MM])
    for v in targets.values():
        v.setflags(write=False)
    return targets


def phantom_geometry(seed: int = 0, params: PhantomParams | None = None) -> PhantomGeometry:
    """The analytic geometry of :func:`temporal_bone_phantom` for ``seed`` and ``params``.

    Cheap (no volume is built); the same seed and parameters give the same
    geometry as the volume built by :func:`temporal_bone_phantom`.
    """
    p = params or PhantomParams()
    rng = np.random.default_rng(seed)

    def jit(shape: tuple[int, ...]) -> NDArray[np.float64]:
        return np.clip(rng.normal(0.0, 1.0, shape), -2.0, 2.0) * p.jitter

    sx, sy, _ = p.size
    z0 = PHANTOM_SURFACE_Z
    bone_min = np.array([-sx / 2 + p.side_air, -sy / 2 + p.side_air, z0 - p.bone_height])
    bone_max = np.array([sx / 2 - p.side_air, sy / 2 - p.side_air, z0])
    half_x, half_y = bone_max[0], bone_max[1]
    # layout in units of the default 22 mm block half-width, so other sizes scale
    fx, fy = half_x / (11 * _MM), half_y / (11 * _MM)

    sinus_ctrl = np.array(
        [
            [-6.5 * fx * _MM, 2.0 * fy * _MM, z0 - p.sinus_depth],
            [-5.0 * fx * _MM, -2.5 * fy * _MM, z0 - p.sinus_depth - 1.0 * _MM],
            [-6.5 * fx * _MM, -6.5 * fy * _MM, z0 - p.sinus_depth - 2.0 * _MM],
        ]
    ) + jit((3, 3))
    nerve_ctrl = np.array(
        [
            [1.5 * fx * _MM, 3.0 * fy * _MM, z0 - p.nerve_depth],
            [3.5 * fx * _MM, -2.0 * fy * _MM, z0 - p.nerve_depth - 1.0 * _MM],
            [5.5 * fx * _MM, -7.0 * fy * _MM, z0 - p.nerve_depth - 3.0 * _MM],
        ]
    ) + jit((3, 3))
    sinus_r = p.sinus_radius + float(jit((1,))[0]) * 0.5
    nerve_r = max(p.nerve_radius + float(jit((1,))[0]) * 0.2, p.voxel_size)
    tilt = np.deg2rad(p.tegmen_tilt_deg)
    tegmen_extent = ((-9.0 * fx * _MM, 9.0 * fx * _MM), (6.0 * fy * _MM, 9.5 * fy * _MM))
    yc = 0.5 * (tegmen_extent[1][0] + tegmen_extent[1][1])
    tegmen_point = np.array([0.0, yc, z0 - p.tegmen_depth + float(jit((1,))[0])])
    tegmen_normal = _unit(np.array([0.0, np.sin(tilt), np.cos(tilt)]))  # deeper towards +y

    centerlines = {"facial_nerve": _bezier(nerve_ctrl, 48), "sigmoid_sinus": _bezier(sinus_ctrl, 48)}
    radii = {"facial_nerve": float(nerve_r), "sigmoid_sinus": float(sinus_r)}
    for arr in centerlines.values():
        arr.setflags(write=False)

    top = _top_points(centerlines, radii, tegmen_point, tegmen_normal, tegmen_extent, p.tegmen_thickness)
    targets = _targets(top, p, fx, fy)
    bone_min.setflags(write=False)
    bone_max.setflags(write=False)
    tegmen_point.setflags(write=False)
    tegmen_normal.setflags(write=False)
    return PhantomGeometry(
        surface_z=z0,
        bone_min=bone_min,
        bone_max=bone_max,
        cortical_thickness=p.cortical_thickness,
        centerlines=centerlines,
        radii=radii,
        tegmen_point=tegmen_point,
        tegmen_normal=tegmen_normal,
        tegmen_thickness=p.tegmen_thickness,
        tegmen_extent=tegmen_extent,
        targets=targets,
        top_points=top,
    )


def axis_coords(
    p: PhantomParams,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Voxel-centre coordinates along x, y, z [m] and the origin (centre of voxel 0)."""
    ni, nj, nk = p.shape
    h = p.voxel_size
    x = ((np.arange(ni) - (ni - 1) / 2) * h).astype(np.float64)
    y = ((np.arange(nj) - (nj - 1) / 2) * h).astype(np.float64)
    z = (PHANTOM_SURFACE_Z + p.air_above - (nk - np.arange(nk) - 0.5) * h).astype(np.float64)
    return x, y, z, np.array([x[0], y[0], z[0]])


def tube_mask(
    x: NDArray[np.float64], y: NDArray[np.float64], z: NDArray[np.float64], cl: NDArray[np.float64], r: float
) -> NDArray[np.bool_]:
    """Voxels whose centre is within ``r`` of the polyline ``cl`` (each segment in its own bounding box).

    For a segment a -> b, ``t = clip((q - a).(b - a) / |b - a|^2, 0, 1)`` and the
    squared distance is ``|q - a - t (b - a)|^2``, evaluated on separable axes.
    """
    out = np.zeros((len(x), len(y), len(z)), dtype=bool)
    axes = (x, y, z)
    for a, b in zip(cl[:-1], cl[1:], strict=True):
        lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
        sl = []
        for ax, axis in enumerate(axes):
            i0, i1 = np.searchsorted(axis, lo[ax], "left"), np.searchsorted(axis, hi[ax], "right")
            sl.append(slice(int(i0), int(i1)))
        if any(s_.stop <= s_.start for s_ in sl):
            continue
        X = x[sl[0]][:, None, None] - a[0]
        Y = y[sl[1]][None, :, None] - a[1]
        Z = z[sl[2]][None, None, :] - a[2]
        ab = b - a
        t = np.clip((X * ab[0] + Y * ab[1] + Z * ab[2]) / float(ab @ ab), 0.0, 1.0)
        d2 = (X - t * ab[0]) ** 2 + (Y - t * ab[1]) ** 2 + (Z - t * ab[2]) ** 2
        out[sl[0], sl[1], sl[2]] |= d2 <= r * r
    return out


def bone_block(
    p: PhantomParams, geo: PhantomGeometry, x: NDArray[np.float64], y: NDArray[np.float64], z: NDArray[np.float64]
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """The labels of the bone block (cortical shell, trabecular core) and the mask of bone deeper than ``min_cover``.

    ``x``, ``y``, ``z`` are the voxel-centre axes of :func:`axis_coords`; the block spans
    ``geo.bone_min`` to ``geo.bone_max``.
    """
    inx = (x >= geo.bone_min[0]) & (x <= geo.bone_max[0])
    iny = (y >= geo.bone_min[1]) & (y <= geo.bone_max[1])
    inz = (z >= geo.bone_min[2]) & (z < geo.bone_max[2])
    tissue = inx[:, None, None] & iny[None, :, None] & inz[None, None, :]
    h = p.voxel_size
    depth = bone_depth(tissue, (h, h, h))
    labels = np.zeros(p.shape, dtype=np.uint8)
    labels[tissue & (depth <= p.cortical_thickness + 1e-6 * h)] = PHANTOM_LABELS["cortical_bone"]
    labels[tissue & (depth > p.cortical_thickness + 1e-6 * h)] = PHANTOM_LABELS["trabecular_bone"]
    return labels, tissue & (depth >= p.min_cover)


def temporal_bone_phantom(
    seed: int = 0,
    voxel_size: float = 0.2e-3,
    size: tuple[float, float, float] = (24e-3, 24e-3, 16e-3),
    *,
    structures: StructureTable | None = None,
    params: PhantomParams | None = None,
) -> Anatomy:
    """Build the procedural temporal-bone phantom (see the module docstring for the frame).

    Args:
        seed: Seed of the geometric jitter; the same seed and parameters give a
            bit-identical label volume.
        voxel_size: Isotropic voxel edge [m] (default 0.2 mm). Overrides ``params.voxel_size``.
        size: Volume extent (x, y, z) [m] (default 24 x 24 x 16 mm). Overrides ``params.size``.
        structures: Control table; must contain the five default structure
            names (default :meth:`StructureTable.default`, whose thresholds and
            margins are used as given).
        params: Further geometry (:class:`PhantomParams`).

    Returns:
        An :class:`Anatomy` with labels :data:`PHANTOM_LABELS`, axis-aligned
        affine, convention "RAS", source ``"phantom(seed=...)"`` and its
        :class:`PhantomGeometry` in ``metadata["phantom"]``.

    Raises:
        ConfigError: A parameter is invalid.
        AnatomyError: The parameters leave a structure empty (e.g. a tube clipped
            away entirely by ``min_cover``).
    """
    base = params or PhantomParams()
    p = dataclasses.replace(base, voxel_size=voxel_size, size=size)
    table = structures or StructureTable.default()
    missing = [n for n in PHANTOM_LABELS if n not in table]
    if missing:
        raise ConfigError("structures", table.names, f"the phantom needs the structures {missing}")
    extra = [n for n in table.names if n not in PHANTOM_LABELS]
    if extra:
        raise ConfigError("structures", table.names, f"the phantom has no voxels for {extra}")
    geo = phantom_geometry(seed, p)
    x, y, z, origin = axis_coords(p)
    src = f"phantom(seed={seed})"
    labels, deep = bone_block(p, geo, x, y, z)
    h = p.voxel_size

    # tegmen plate: |n.(q - p0)| <= t/2 within its x/y extent
    n, p0 = geo.tegmen_normal, geo.tegmen_point
    (x0, x1), (y0, y1) = geo.tegmen_extent
    sx_ = (x >= x0) & (x <= x1)
    sy_ = (y >= y0) & (y <= y1)
    iy = np.flatnonzero(sy_)
    plate = np.zeros(p.shape, dtype=bool)
    if iy.size:
        ys = y[iy][None, :, None]
        s = n[0] * (x[:, None, None] - p0[0]) + n[1] * (ys - p0[1]) + n[2] * (z[None, None, :] - p0[2])
        plate[:, iy, :] = (np.abs(s) <= 0.5 * geo.tegmen_thickness) & sx_[:, None, None]
    labels[plate & deep] = PHANTOM_LABELS["tegmen"]
    for name in ("sigmoid_sinus", "facial_nerve"):  # the nerve wins where the two would meet
        m = tube_mask(x, y, z, np.asarray(geo.centerlines[name]), geo.radii[name]) & deep
        labels[m] = PHANTOM_LABELS[name]

    present = np.bincount(labels.ravel(), minlength=len(PHANTOM_LABELS) + 1)
    for name, v in PHANTOM_LABELS.items():
        if present[v] == 0:
            raise AnatomyError(src, name, f"the phantom parameters leave this structure empty ({p})")
    return Anatomy.from_spacing(
        labels,
        (h, h, h),
        table,
        {k: (v,) for k, v in PHANTOM_LABELS.items()},
        origin=origin,
        convention="RAS",
        source=src,
        metadata={"phantom": geo, "params": p, "seed": seed},
    )
