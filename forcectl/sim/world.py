r"""Ground-truth drilling physics: a spherical burr against the remaining bone.

The world holds its own copy of the true anatomy, in the patient frame, as a
per-voxel *remaining-material fraction* (1 = intact, 0 = drilled away) and a
per-voxel structure index. It steps at the physics rate (1 kHz in the runner).

Contact model (smooth, no global distance-field refresh):

* Each material voxel ``v`` overlaps the burr (sphere of radius ``r`` centred
  at the tool tip ``c``) with a partial-volume weight
  ``w_v = clip((r + h/2 - |x_v - c|) / h, 0, 1)`` (``h`` the voxel edge length),
  so the overlapped material volume

  .. math:: V = V_{vox} \sum_v f_v w_v

  (``f_v`` the remaining fraction) is a continuous function of ``c``.
* ``V`` is converted into an equivalent spherical-cap depth ``delta`` by
  inverting :math:`V = \pi \delta^2 (3r - \delta) / 3` in closed form
  (:func:`cap_depth`); the contact normal is the unit vector from the
  overlapped material's centroid to ``c``.
* The normal force is a spring-damper per material,
  :math:`F_n = \max(0, K \delta + D \dot\delta)`, ``K`` and ``D`` the overlap-weighted
  means of the overlapped materials' stiffness and damping; the force on the
  tool is :math:`F_n n`.

Removal (Preston-like): while the drill spins and touches bone, the bone
surface recedes at :math:`u = k F_{n,bone} / H` (``k`` the removal coefficient,
``H`` the overlap-weighted hardness); the volume :math:`u A \Delta t`, with
:math:`A = \pi \delta (2r - \delta)` the cap's base area, is taken from the
overlapped bone voxels in proportion to their overlapped material, and a voxel
whose fraction falls below ``removal_threshold`` is removed. In steady drilling
at feed speed ``v`` the surface recedes as fast as the tool advances, so
:math:`F_T \approx v H / k`.

Critical structures are not drilled: they are stiff and never eroded; every
critical voxel whose centre lies inside the burr counts once as injury.

Cost: one compiled kernel call per step
(:func:`~forcectl.sim.world_kernel.world_step`, numba) over the world's state
bytes, allocated once (their named sections: :mod:`forcectl.sim.world_kernel`). A coarse block-occupancy grid of the initial material
(material only disappears) makes a free-space step a few integer look-ups; in
contact, the material voxels within ``r + h/2 + margin`` of a cache centre are
gathered once and reused until the burr has moved more than ``margin``, and only
the cached voxels within ``r + h/2`` of the burr are evaluated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from .._records import records
from ..errors import ConfigError, InputError
from ..twin.anatomy import Anatomy
from ._inputs import vector3
from .materials import CORTICAL, CRITICAL, TRABECULAR, Material, default_materials
from .world_kernel import cap_depth, cap_volume, world_step
from .world_state import (
    BAD_DT,
    BAD_TIP,
    BAD_VELOCITY,
    CONTACT_OUT,
    STEP_OK,
    WORLD_DTYPE,
    state_size,
    structure_totals,
    world_sections,
)

__all__ = [
    "CORTICAL",
    "CRITICAL",
    "TRABECULAR",
    "Contact",
    "DrillingWorld",
    "Material",
    "WorldState",
    "cap_depth",
    "cap_volume",
    "default_materials",
]

_FORCE, _NORMAL, _SHARES = CONTACT_OUT["force"], CONTACT_OUT["normal"], CONTACT_OUT["structure_forces"]


class Contact(NamedTuple):
    """The burr-tissue interaction of one physics step (patient frame).

    Attributes:
        t: Time of the step [s].
        force: Force of the tissue on the tool (3,) [N], patient axes.
        normal_force: Its magnitude F_n [N].
        depth: Equivalent cap depth delta [m] (0 in free space).
        depth_rate: d delta / dt [m/s].
        normal: Unit contact normal (3,), from the material towards the burr
            centre (zero in free space).
        material: Name of the structure with the largest overlap, or None.
        structure_forces: Share of F_n carried by each structure (table order) [N].
        removed_volume_m3: Bone volume eroded during this step [m^3].
        new_injury_voxels: Critical voxels newly overlapped during this step.
    """

    t: float
    force: NDArray[np.float64]
    normal_force: float
    depth: float
    depth_rate: float
    normal: NDArray[np.float64]
    material: str | None
    structure_forces: NDArray[np.float64]
    removed_volume_m3: float
    new_injury_voxels: int

    @property
    def in_contact(self) -> bool:
        """True when the burr overlaps any material."""
        return self.depth > 0.0


@dataclass(frozen=True)
class WorldState:
    """Cumulative state of the world.

    Attributes:
        t: Time of the last step [s].
        injury_voxels: Unique injured voxels per critical structure.
        removed_volume_mm3: Removed volume per bone structure [mm^3].
        removed_voxels: Number of fully removed voxels per structure.
    """

    t: float
    injury_voxels: dict[str, int]
    removed_volume_mm3: dict[str, float]
    removed_voxels: dict[str, int]


# -- builders of a world's state ------------------------------------------------------------------------


def _checked_materials(table: Any, materials: Mapping[str, Material] | None) -> dict[str, Material]:
    """One :class:`Material` per structure of ``table`` (the defaults when ``materials`` is None)."""
    mats = dict(materials) if materials is not None else default_materials(table)
    for name in table.names:
        if name not in mats:
            raise ConfigError(f"materials[{name}]", None, f"missing; need one per structure {table.names}")
        if not isinstance(mats[name], Material):
            raise ConfigError(f"materials[{name}]", mats[name], "expected a forcectl.sim.Material")
    for name in mats:
        if name not in table:
            raise ConfigError(f"materials[{name}]", mats[name], f"not a structure of the table {table.names}")
    return mats


class _Geometry(NamedTuple):
    """The voxel grid as the burr sees it (everything :func:`_stencil` and the world record need)."""

    lin: NDArray[np.float64]  # index -> patient map (3 x 3) [m/voxel]
    inv_lin: NDArray[np.float64]  # patient -> index map (3 x 3) [voxel/m]
    inv_org: NDArray[np.float64]  # (3,) [voxel]
    voxel_volume: float  # [m^3]
    h: float  # voxel edge [m]
    reach: float  # r + h/2: voxels closer than this overlap the burr [m]
    cache_reach: float  # reach + cache margin [m]
    half: NDArray[np.int_]  # index half-widths covering a ball of cache_reach (+ half a voxel diagonal)
    pad: int  # padding of the volume [voxels]: stencils never leave the array


def _geometry(affine: NDArray[np.float64], burr_radius: float, cache_margin: float | None) -> tuple[_Geometry, float]:
    """The grid geometry and the cache margin [m] (default half a voxel)."""
    lin = np.array(affine[:3, :3], dtype=np.float64)
    inv = np.asarray(np.linalg.inv(affine), dtype=np.float64)
    inv_lin = inv[:3, :3].copy()
    vvox = float(abs(np.linalg.det(lin)))
    h = vvox ** (1.0 / 3.0)
    reach = burr_radius + 0.5 * h
    margin = check_positive("cache_margin", cache_margin) if cache_margin is not None else 0.5 * h
    rc = reach + margin
    half = np.ceil(
        (rc + 0.5 * np.linalg.norm(lin, axis=0).max() * math.sqrt(3)) * np.linalg.norm(inv_lin, axis=1)
    ).astype(int)
    pad = int(half.max()) + 1
    return _Geometry(lin, inv_lin, inv[:3, 3].copy(), vvox, h, reach, rc, half, pad), margin


def _voxels(
    anatomy: Anatomy, names: tuple[str, ...], mats: Mapping[str, Material], pad: int, seed: int
) -> tuple[NDArray[np.int8], NDArray[np.float64]]:
    """The padded structure index (-1 none) and remaining fraction per voxel (the trabecular porosity drawn)."""
    labels = anatomy.labels
    shape = tuple(int(s) + 2 * pad for s in labels.shape)
    sidx = np.full(shape, -1, dtype=np.int8)
    inner = tuple(slice(pad, pad + s) for s in labels.shape)
    core = sidx[inner]
    for i, name in enumerate(names):
        core[np.isin(labels, anatomy.label_values[name])] = i
    frac = np.zeros(shape, dtype=np.float64)
    rng = np.random.default_rng(seed)
    fcore = frac[inner]
    for i, name in enumerate(names):
        m = core == i
        p = mats[name].porosity
        cnt = int(m.sum())
        if p > 0 and cnt:
            fcore[m] = 1.0 - p * rng.random(cnt)
        else:
            fcore[m] = 1.0
    return sidx, frac


def _stencil(g: _Geometry) -> NDArray[np.int_]:
    """Voxel offsets (k, 3) within the half-widths box that a ball of the cache reach can touch."""
    gi, gj, gk = np.meshgrid(*(np.arange(-h_, h_ + 1) for h_ in g.half), indexing="ij")
    offs = np.stack([gi.ravel(), gj.ravel(), gk.ravel()], axis=1)
    phys = offs @ g.lin.T
    bound = g.cache_reach + 0.5 * math.sqrt(3) * np.linalg.norm(g.lin, axis=0).max()
    keep = np.einsum("ij,ij->i", phys, phys) <= bound**2
    return np.asarray(offs[keep])


def _occupancy(sidx: NDArray[np.int8], g: _Geometry) -> tuple[int, tuple[int, ...], NDArray[np.bool_]]:
    """Coarse occupancy of the initial material in blocks, dilated by the cache reach: outside it is free space.

    Returns:
        ``(block, shape, occupancy)``: the block edge [voxels], the grid of blocks and its occupancy.
    """
    shape = sidx.shape
    b = max(4, int(math.ceil(g.cache_reach / g.h)))
    occ_shape = tuple(int(math.ceil(s / b)) for s in shape)
    full = np.zeros(tuple(o * b for o in occ_shape), dtype=bool)
    full[: shape[0], : shape[1], : shape[2]] = sidx >= 0
    occ = full.reshape(occ_shape[0], b, occ_shape[1], b, occ_shape[2], b).any(axis=(1, 3, 5))
    dil: NDArray[np.bool_] = np.array(occ, dtype=bool)
    reach_blocks = int(math.ceil(g.cache_reach * float(np.linalg.norm(g.inv_lin, axis=1).max()) / b)) + 1
    for ax in range(3):
        acc = dil.copy()
        for s in range(1, reach_blocks + 1):
            acc[(slice(None),) * ax + (slice(s, None),)] |= dil[(slice(None),) * ax + (slice(None, -s),)]
            acc[(slice(None),) * ax + (slice(None, -s),)] |= dil[(slice(None),) * ax + (slice(s, None),)]
        dil = acc
    return b, occ_shape, dil


def _sections(state: NDArray[np.uint8]) -> tuple[NDArray[Any], ...]:
    """The named sections of ``state`` as NumPy views (the layout of :func:`world_sections`, run as Python)."""
    fn = getattr(world_sections, "py_func", world_sections)
    return tuple(fn(state))


def _world_state(
    g: _Geometry,
    constants: Mapping[str, float],
    mats: list[Material],
    sidx: NDArray[np.int8],
    frac: NDArray[np.float64],
    offs: NDArray[np.int_],
    occupancy: tuple[int, tuple[int, ...], NDArray[np.bool_]],
) -> NDArray[np.uint8]:
    """The state bytes of a new world (sections: :mod:`forcectl.sim.world_kernel`)."""
    block, occ_shape, dil = occupancy
    n, S, V, O = len(mats), int(offs.shape[0]), int(sidx.size), int(dil.size)  # noqa: E741
    if V >= 2**31:  # the cache records index voxels with int32 (CACHE_DTYPE)
        raise ConfigError("anatomy", f"{V} padded voxels", "the drilling world holds fewer than 2**31 voxels")
    state = np.zeros(int(state_size(n, S, V, O)), dtype=np.uint8)
    head = records(state[: WORLD_DTYPE.itemsize], WORLD_DTYPE)
    w = head[0]
    w["n_structures"], w["n_stencil"], w["n_voxels"], w["n_occupancy"] = n, S, V, O
    _, structures, stencil, _, _, fraction, labels, _, occ = _sections(state)
    h = g.h
    for key, value in constants.items():
        w[key] = value
    w["voxel_edge"], w["voxel_volume"], w["reach"] = h, g.voxel_volume, g.reach
    w["minus_inv_edge"] = -1.0 / h
    w["overlap_offset"] = (g.reach - h) / h
    w["skip_distance2"] = (g.reach + 1e-6 * h) ** 2  # beyond reach (+ a millionth of a voxel) the overlap is 0
    w["index_from_patient"], w["index_origin"], w["patient_from_index"] = g.inv_lin, g.inv_org, g.lin
    w["min_area"] = math.pi * h * h
    w["pad"], w["shape"], w["block"], w["occupancy_shape"] = g.pad, sidx.shape, block, occ_shape
    w["strides"] = (sidx.shape[1] * sidx.shape[2], sidx.shape[2])
    w["area_every"] = 8  # eroding steps between refreshes of the projected contact area
    w["cache_count"] = -1
    for i, mt in enumerate(mats):
        structures[i] = (mt.stiffness, mt.damping, mt.hardness, 1 if mt.drillable else 0, 0.0, 0, 0, 0.0, 0.0)
    phys = offs @ g.lin.T
    stencil["x"], stencil["y"], stencil["z"] = phys[:, 0], phys[:, 1], phys[:, 2]
    stencil["flat"] = offs @ np.array([sidx.shape[1] * sidx.shape[2], sidx.shape[2], 1], dtype=np.int64)
    fraction[:] = frac.ravel()
    labels[:] = sidx.ravel()
    occ[:] = dil.ravel()
    return state


class DrillingWorld:
    """The true anatomy being drilled: contact force, erosion and injury.

    Its state is one byte array of named records (:mod:`forcectl.sim.world_kernel`),
    so a copy or a pickle of a world carries all of it.

    Args:
        anatomy: The true anatomy (copied; the caller's object is untouched).
        burr_radius: Burr radius r [m]. Default 1 mm.
        materials: Material per structure name (every structure of the anatomy's
            table needs one); :func:`default_materials` when omitted.
        seed: Seed of the trabecular porosity draw (the only randomness).
        removal_coefficient: k in u = k F_n / H [m/(N*s)]. Default 1.5e-3, so
            cortical bone fed at 2 mm/s resists with about 1.3 N.
        removal_threshold: A voxel is removed once its remaining fraction falls
            below this value. Default 0.02.
        cache_margin: Burr travel [m] before the local voxel cache is rebuilt (cost only; the physics does not depend on it).
            Default half a voxel (the cheapest for the compiled step on a session replay; see docs/benchmarks.md).
    """

    def __init__(
        self,
        anatomy: Anatomy,
        *,
        burr_radius: float = 1e-3,
        materials: Mapping[str, Material] | None = None,
        seed: int = 0,
        removal_coefficient: float = 1.5e-3,
        removal_threshold: float = 0.02,
        cache_margin: float | None = None,
    ):
        if not isinstance(anatomy, Anatomy):
            raise ConfigError("anatomy", type(anatomy).__name__, "expected a forcectl.twin.Anatomy")
        self.anatomy = anatomy.copy()
        self.table = anatomy.structures
        self.burr_radius = check_positive("burr_radius", burr_radius)
        self.removal_coefficient = check_positive("removal_coefficient", removal_coefficient)
        self.removal_threshold = check_positive("removal_threshold", removal_threshold)
        if self.removal_threshold >= 1.0:
            raise ConfigError("removal_threshold", removal_threshold, "must be < 1")
        self.materials = _checked_materials(self.table, materials)
        self._names = tuple(self.table.names)
        g, self.cache_margin = _geometry(anatomy.affine, self.burr_radius, cache_margin)
        self._pad = g.pad
        self._vvox = g.voxel_volume
        sidx, frac = _voxels(anatomy, self._names, self.materials, g.pad, seed)
        self._shape = sidx.shape
        constants = {
            "burr_radius": self.burr_radius,
            "cache_margin": self.cache_margin,
            "removal_coefficient": self.removal_coefficient,
            "removal_threshold": self.removal_threshold,
        }
        mats = [self.materials[name] for name in self._names]
        self._state = _world_state(g, constants, mats, sidx, frac, _stencil(g), _occupancy(sidx, g))
        self._initial_volume = self.remaining_volume_m3()
        # a first step far outside the volume (free space) leaves the state as it is: it loads the compiled
        # kernel (about 0.3 s once per process, from numba's disk cache) here rather than in the first step
        self.step(0.0, 1.0, np.full(3, 1e30), np.zeros(3), False)

    # -- stepping ---------------------------------------------------------
    def step(self, t: float, dt: float, tip_position: ArrayLike, tip_velocity: ArrayLike, drill_on: bool) -> Contact:
        """Advance the world by ``dt`` [s] with the burr centre at ``tip_position`` [m] (patient frame).

        One compiled kernel call (:func:`~forcectl.sim.world_kernel.world_step`),
        which also checks the values (finite vectors, ``dt`` > 0) before it
        touches the state.

        Args:
            t: Time at the end of the step [s].
            dt: Step length [s] (> 0).
            tip_position: Burr centre (3,) [m], patient frame.
            tip_velocity: Burr velocity (3,) [m/s], patient frame (validated; the
                depth rate is taken from the depth history, which also contains erosion).
            drill_on: True while the burr spins (bone is removed only then).

        Returns:
            The :class:`Contact` of this step (its own arrays).

        Raises:
            InputError: ``tip_position`` or ``tip_velocity`` is not a finite (3,) vector.
            ConfigError: ``dt`` is not a finite positive number.
        """
        c = vector3("tip_position", tip_position)
        v = vector3("tip_velocity", tip_velocity)
        t = float(t)
        dt = _step_length(dt)
        out = np.empty(6 + len(self._names))
        status, Fn, depth, rate, removed, new_inj, material = world_step(self._state, c, v, t, dt, bool(drill_on), out)
        if status != STEP_OK:
            _refuse(status, c, v, dt)
        return Contact(
            t,
            out[_FORCE],
            Fn,
            depth,
            rate,
            out[_NORMAL],
            self._names[material] if material >= 0 else None,
            out[_SHARES],
            removed,
            new_inj,
        )

    @property
    def kernel_state(self) -> NDArray[np.uint8]:
        """The world's state bytes, shared, not copied: the ``state`` of :func:`~forcectl.sim.world_kernel.world_step`.

        For compiled callers that step the world in their own kernel (the
        simulated backends, :class:`~forcectl.sim.backends.SimulatedSetup`):
        ``world_step`` is the one entry point of the physics and checks its
        values itself (a status, the state untouched when refused); they build a
        :class:`Contact` only where a Python caller needs one. Never resized.
        """
        return self._state

    # -- queries ----------------------------------------------------------
    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (a new array; one kernel call)."""
        return structure_totals(self._state)[0]

    @property
    def removed_volume_m3(self) -> NDArray[np.float64]:
        """Removed volume per structure [m^3], table order (a new array; one kernel call)."""
        return structure_totals(self._state)[1]

    def state(self) -> WorldState:
        """Cumulative injury and removal (a snapshot)."""
        world = _sections(self._state)[0]
        injury, removed, voxels = structure_totals(self._state)
        names = self._names
        return WorldState(
            float(world[0]["t"]),
            {n: int(x) for n, x in zip(names, injury, strict=True)},
            {n: float(x * 1e9) for n, x in zip(names, removed, strict=True)},
            {n: int(x) for n, x in zip(names, voxels, strict=True)},
        )

    def remaining_fraction(self) -> NDArray[np.float64]:
        """Remaining-material fraction per voxel, shape of the anatomy (a new array)."""
        p = self._pad
        full = _sections(self._state)[5].reshape(self._shape)
        return full[p:-p, p:-p, p:-p].copy()

    def remaining_volume_m3(self) -> NDArray[np.float64]:
        """Remaining volume per structure [m^3], table order."""
        sections = _sections(self._state)
        frac, sidx = sections[5], sections[6]
        m = sidx >= 0
        n = len(self._names)
        return np.asarray(np.bincount(sidx[m], weights=frac[m], minlength=n) * self._vvox, dtype=np.float64)

    @property
    def initial_volume_m3(self) -> NDArray[np.float64]:
        """Initial volume per structure [m^3], table order (porosity included)."""
        return np.array(self._initial_volume, dtype=np.float64)


def _step_length(dt: float) -> float:
    """``dt`` as a float for the kernel (which checks that it is finite and > 0); the config error otherwise."""
    try:
        return float(dt)
    except (TypeError, ValueError):
        return check_positive("dt", dt)  # raises the error that names the parameter and the value


def _refuse(status: int, c: NDArray[np.float64], v: NDArray[np.float64], dt: float) -> None:
    """Raise the error of a refused step (the kernel's ``status``), naming the parameter and its value."""
    if status == BAD_TIP:
        as_finite_vector("tip_position", c, 3)
    elif status == BAD_VELOCITY:
        as_finite_vector("tip_velocity", v, 3)
    elif status == BAD_DT:
        check_positive("dt", dt)
    raise InputError("world_step", "unknown status of a refused step", value=status)
