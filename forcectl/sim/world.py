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

Cost: one compiled kernel call per step (:func:`world_step`, numba) over state
arrays allocated once. A coarse block-occupancy grid of the initial material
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
from ..errors import ConfigError
from ..twin.anatomy import Anatomy
from .materials import CORTICAL, CRITICAL, TRABECULAR, Material, default_materials
from .world_kernel import (
    F_AREA_MIN,
    F_H,
    F_HEADER,
    F_INV_LIN,
    F_INV_ORG,
    F_KREM,
    F_LIN,
    F_MARGIN,
    F_MINUS_INV_H,
    F_OUT,
    F_R,
    F_REACH,
    F_RMH,
    F_SKIP2,
    F_T,
    F_THR,
    F_VVOX,
    I_AREA_EVERY,
    I_B_CCRIT,
    I_B_INJURED,
    I_B_OCC,
    I_BLOCK,
    I_CACHE_N,
    I_F_FRAC,
    I_F_MAT,
    I_F_REMOVED,
    I_F_SFORCE,
    I_F_SIZE,
    I_F_SPHYS,
    I_HEADER,
    I_I_ACT,
    I_I_INJURY,
    I_I_RVOX,
    I_I_SFLAT,
    I_N,
    I_OCC_SHAPE,
    I_OUT_MATERIAL,
    I_OUT_NEW_INJ,
    I_PAD,
    I_S,
    I_SHAPE,
    I_SIZE,
    I_STRIDE,
    I_V,
    cap_depth,
    cap_volume,
    world_step,
)

__all__ = [
    "CORTICAL",
    "CRITICAL",
    "TRABECULAR",
    "Contact",
    "DrillingWorld",
    "LiveContact",
    "Material",
    "WorldState",
    "cap_depth",
    "cap_volume",
    "default_materials",
]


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


class LiveContact:
    """The latest step's contact of one :class:`DrillingWorld`, read in place (what :meth:`~DrillingWorld.step_unchecked` returns).

    One object per world, overwritten by every step: it has the attributes of
    :class:`Contact`, but ``force``, ``normal`` and ``structure_forces`` are
    read-only views of the world's output slots, so their values change with the
    next step. Keep :meth:`snapshot` (a :class:`Contact` of copies) to hold on
    to a step.
    """

    __slots__ = ("_F", "_I", "_names", "force", "normal", "normal_force", "structure_forces")

    def __init__(self, F: NDArray[np.float64], I: NDArray[np.int64], names: tuple[str, ...]):
        self._F = F
        self._I = I
        self._names = names
        n = len(names)
        sf = int(I[I_F_SFORCE])
        self.force = _readonly(F[F_OUT + 4 : F_OUT + 7])
        self.normal = _readonly(F[F_OUT + 7 : F_OUT + 10])
        self.structure_forces = _readonly(F[sf : sf + n])
        #: F_n [N] of the latest step (set by the world after each step).
        self.normal_force = 0.0

    @property
    def t(self) -> float:
        """Time of the step [s]."""
        return float(self._F[F_OUT])

    @property
    def depth(self) -> float:
        """Equivalent cap depth delta [m] (0 in free space)."""
        return float(self._F[F_OUT + 2])

    @property
    def depth_rate(self) -> float:
        """Rate of the equivalent depth, d delta / dt [m/s]."""
        return float(self._F[F_OUT + 3])

    @property
    def material(self) -> str | None:
        """Name of the structure with the largest overlap, or None."""
        i = int(self._I[I_OUT_MATERIAL])
        return self._names[i] if i >= 0 else None

    @property
    def removed_volume_m3(self) -> float:
        """Bone volume eroded during the step [m^3]."""
        return float(self._F[F_OUT + 10])

    @property
    def new_injury_voxels(self) -> int:
        """Critical voxels newly overlapped during the step."""
        return int(self._I[I_OUT_NEW_INJ])

    @property
    def in_contact(self) -> bool:
        """True when the burr overlaps any material."""
        return float(self._F[F_OUT + 2]) > 0.0

    def snapshot(self) -> Contact:
        """The step as an immutable :class:`Contact` (arrays copied)."""
        return Contact(
            self.t,
            self.force.copy(),
            float(self.normal_force),
            self.depth,
            self.depth_rate,
            self.normal.copy(),
            self.material,
            self.structure_forces.copy(),
            self.removed_volume_m3,
            self.new_injury_voxels,
        )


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


def _readonly(a: NDArray[Any]) -> NDArray[Any]:
    v = a.view()
    v.setflags(write=False)
    return v


class _Views(NamedTuple):
    """The named views of a world's state buffer ``W`` (layout: :mod:`forcectl.sim.world_kernel`)."""

    F: NDArray[np.float64]
    I: NDArray[np.int64]
    B: NDArray[np.int8]
    frac: NDArray[np.float64]  # remaining fraction per padded voxel
    removed: NDArray[np.float64]  # removed volume per structure [m^3]
    injury: NDArray[np.int64]  # injured voxels per structure
    removed_voxels: NDArray[np.int64]  # fully removed voxels per structure
    sidx: NDArray[np.int8]  # structure index per padded voxel (-1 none)
    injury_ro: NDArray[np.int64]
    removed_ro: NDArray[np.float64]
    contact: LiveContact


def _state_views(W: NDArray[np.float64], names: tuple[str, ...]) -> _Views:
    """The views of ``W`` (split as :func:`~forcectl.sim.world_kernel.split_state` does, in NumPy: their base is ``W``)."""
    head = W[:I_HEADER].view(np.int64)
    ni, nf = int(head[I_SIZE]), int(head[I_F_SIZE])
    F, I, B = W[ni : ni + nf], W[:ni].view(np.int64), W[ni + nf :].view(np.int8)
    n, V = int(I[I_N]), int(I[I_V])
    removed = F[I[I_F_REMOVED] : I[I_F_REMOVED] + n]
    injury = I[I[I_I_INJURY] : I[I_I_INJURY] + n]
    return _Views(
        F,
        I,
        B,
        F[I[I_F_FRAC] : I[I_F_FRAC] + V],
        removed,
        injury,
        I[I[I_I_RVOX] : I[I_I_RVOX] + n],
        B[:V],
        _readonly(injury),
        _readonly(removed),
        LiveContact(F, I, names),
    )


class DrillingWorld:
    """The true anatomy being drilled: contact force, erosion and injury.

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
        mats = dict(materials) if materials is not None else default_materials(self.table)
        for name in self.table.names:
            if name not in mats:
                raise ConfigError(f"materials[{name}]", None, f"missing; need one per structure {self.table.names}")
            if not isinstance(mats[name], Material):
                raise ConfigError(f"materials[{name}]", mats[name], "expected a forcectl.sim.Material")
        for name in mats:
            if name not in self.table:
                raise ConfigError(f"materials[{name}]", mats[name], f"not a structure of the table {self.table.names}")
        self.materials = mats
        n = len(self.table)
        self._n = n
        self._names = tuple(self.table.names)

        # geometry
        lin = np.array(anatomy.affine[:3, :3], dtype=np.float64)
        inv = np.linalg.inv(anatomy.affine)
        inv_lin = inv[:3, :3].copy()
        inv_org = inv[:3, 3].copy()
        vvox = float(abs(np.linalg.det(lin)))
        self._vvox = vvox
        h = vvox ** (1.0 / 3.0)
        self._h = h
        r = self.burr_radius
        reach = r + 0.5 * h  # voxels closer than this overlap the burr
        self.cache_margin = check_positive("cache_margin", cache_margin) if cache_margin is not None else 0.5 * h
        rc = reach + self.cache_margin
        # index half-widths that cover a physical ball of radius rc (+ half a voxel diagonal for rounding)
        half = np.ceil(
            (rc + 0.5 * np.linalg.norm(lin, axis=0).max() * math.sqrt(3)) * np.linalg.norm(inv_lin, axis=1)
        ).astype(int)
        pad = int(half.max()) + 1
        self._pad = pad

        # per-voxel structure index (-1 none) and remaining fraction, padded so stencils never leave the array
        labels = anatomy.labels
        shape = np.array(labels.shape) + 2 * pad
        sidx = np.full(tuple(shape), -1, dtype=np.int8)
        inner = tuple(slice(pad, pad + s) for s in labels.shape)
        core = sidx[inner]
        for i, name in enumerate(self._names):
            core[np.isin(labels, anatomy.label_values[name])] = i
        frac = np.zeros(tuple(shape), dtype=np.float64)
        rng = np.random.default_rng(seed)
        fcore = frac[inner]
        for i, name in enumerate(self._names):
            m = core == i
            p = mats[name].porosity
            cnt = int(m.sum())
            if p > 0 and cnt:
                fcore[m] = 1.0 - p * rng.random(cnt)
            else:
                fcore[m] = 1.0
        self._shape = tuple(int(s) for s in shape)
        strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)

        # stencil of padded-flat offsets within the half-widths box (filtered by distance at cache time)
        gi, gj, gk = np.meshgrid(*(np.arange(-h_, h_ + 1) for h_ in half), indexing="ij")
        offs = np.stack([gi.ravel(), gj.ravel(), gk.ravel()], axis=1)
        phys = offs @ lin.T
        keep = np.einsum("ij,ij->i", phys, phys) <= (rc + 0.5 * math.sqrt(3) * np.linalg.norm(lin, axis=0).max()) ** 2
        offs = offs[keep]

        # coarse occupancy of the initial material, dilated: outside it the burr is in free space
        b = max(4, int(math.ceil(rc / h)))
        occ_shape = tuple(int(math.ceil(s / b)) for s in shape)
        full = np.zeros(tuple(o * b for o in occ_shape), dtype=bool)
        full[: shape[0], : shape[1], : shape[2]] = sidx >= 0
        occ = full.reshape(occ_shape[0], b, occ_shape[1], b, occ_shape[2], b).any(axis=(1, 3, 5))
        dil: NDArray[np.bool_] = np.array(occ, dtype=bool)
        reach_blocks = int(math.ceil(rc * float(np.linalg.norm(inv_lin, axis=1).max()) / b)) + 1
        for ax in range(3):
            acc = dil.copy()
            for s in range(1, reach_blocks + 1):
                acc[(slice(None),) * ax + (slice(s, None),)] |= dil[(slice(None),) * ax + (slice(None, -s),)]
                acc[(slice(None),) * ax + (slice(None, -s),)] |= dil[(slice(None),) * ax + (slice(s, None),)]
            dil = acc

        # the state arrays of the step kernel (layout: the _F_* and _I_* constants)
        S = int(offs.shape[0])
        V = int(sidx.size)
        f_sizes = (4 * n, n, n, n, n, 3 * S, 3 * S, 3 * S, V)
        f_off = F_HEADER + np.concatenate(([0], np.cumsum(f_sizes)))
        i_sizes = (n, n, S, S, S, S)
        i_off = I_HEADER + np.concatenate(([0], np.cumsum(i_sizes)))
        b_sizes = (V, V, S, int(dil.size))
        b_off = np.concatenate(([0], np.cumsum(b_sizes)))
        nf, ni, nb = int(f_off[-1]), int(i_off[-1]), int(b_off[-1])
        W = np.zeros(ni + nf + (nb + 7) // 8)
        I = W[:ni].view(np.int64)
        F = W[ni : ni + nf]
        B = W[ni + nf :].view(np.int8)
        I[I_SIZE], I[I_F_SIZE] = ni, nf
        for slot, off in zip(range(I_F_MAT, I_F_FRAC + 1), f_off[:-1], strict=True):
            I[slot] = off
        for slot, off in zip(range(I_I_INJURY, I_I_ACT + 1), i_off[:-1], strict=True):
            I[slot] = off
        I[I_B_INJURED], I[I_B_CCRIT], I[I_B_OCC] = b_off[1], b_off[2], b_off[3]
        F[F_R] = r
        F[F_H] = h
        F[F_VVOX] = vvox
        F[F_REACH] = reach
        F[F_MARGIN] = self.cache_margin
        F[F_KREM] = self.removal_coefficient
        F[F_THR] = self.removal_threshold
        F[F_MINUS_INV_H] = -1.0 / h
        F[F_RMH] = (reach - h) / h
        # beyond reach (+ a millionth of a voxel against rounding) the overlap is exactly 0
        F[F_SKIP2] = (reach + 1e-6 * h) ** 2
        F[F_INV_LIN : F_INV_LIN + 9] = inv_lin.ravel()
        F[F_INV_ORG : F_INV_ORG + 3] = inv_org
        F[F_LIN : F_LIN + 9] = lin.ravel()
        F[F_AREA_MIN] = math.pi * h * h
        mat = F[I[I_F_MAT] : I[I_F_MAT] + 4 * n].reshape(n, 4)
        for i, name in enumerate(self._names):
            mt = mats[name]
            mat[i] = (mt.stiffness, mt.damping, mt.hardness, 1.0 if mt.drillable else 0.0)
        F[I[I_F_SPHYS] : I[I_F_SPHYS] + 3 * S] = (offs @ lin.T).ravel()
        F[I[I_F_FRAC] : I[I_F_FRAC] + V] = frac.ravel()
        I[I_AREA_EVERY] = 8  # contact steps between refreshes of the projected contact area
        I[I_CACHE_N] = -1
        I[I_N], I[I_S], I[I_V], I[I_PAD] = n, S, V, pad
        I[I_SHAPE : I_SHAPE + 3] = shape
        I[I_STRIDE : I_STRIDE + 2] = strides[:2]
        I[I_BLOCK] = b
        I[I_OCC_SHAPE : I_OCC_SHAPE + 3] = occ_shape
        I[I[I_I_SFLAT] : I[I_I_SFLAT] + S] = offs @ strides
        B[:V] = sidx.ravel()
        B[I[I_B_OCC] : I[I_B_OCC] + dil.size] = dil.ravel()
        self._W = W
        self._views = _state_views(W, self._names)
        v = self._views
        self._initial_volume = np.bincount(v.sidx[v.sidx >= 0], weights=v.frac[v.sidx >= 0], minlength=n) * vvox
        # a first step far outside the volume (free space) leaves the state as it is: it loads the compiled
        # kernel (about 0.3 s once per process, from numba's disk cache) here rather than in the first step
        world_step(W, np.full(3, 1e30), 0.0, 1.0, False)

    @property
    def _v(self) -> _Views:
        """The named views of the state buffer (made again when they are not views of this world's ``_W``).

        A copy or an unpickled world gets its buffer copied and its views as
        detached arrays: they are made anew for its own buffer on first use.
        """
        v = self._views
        if v.F.base is not self._W:
            v = self._views = _state_views(self._W, self._names)
        return v

    # -- stepping ---------------------------------------------------------
    def step(self, t: float, dt: float, tip_position: ArrayLike, tip_velocity: ArrayLike, drill_on: bool) -> Contact:
        """Advance the world by ``dt`` [s] with the burr centre at ``tip_position`` [m] (patient frame).

        Args:
            t: Time at the end of the step [s].
            dt: Step length [s] (> 0).
            tip_position: Burr centre (3,) [m], patient frame.
            tip_velocity: Burr velocity (3,) [m/s], patient frame (validated; the
                depth rate is taken from the depth history, which also contains erosion).
            drill_on: True while the burr spins (bone is removed only then).

        Returns:
            The :class:`Contact` of this step (its own arrays).
        """
        dt = check_positive("dt", dt)
        c = as_finite_vector("tip_position", tip_position, 3)
        as_finite_vector("tip_velocity", tip_velocity, 3)
        return self.step_unchecked(float(t), dt, c, bool(drill_on)).snapshot()

    def step_unchecked(self, t: float, dt: float, c: NDArray[np.float64], drill_on: bool) -> LiveContact:
        """:meth:`step` without input validation: the runner's hot path.

        Args:
            t: Time at the end of the step [s] (a float).
            dt: Step length [s] (a float > 0).
            c: Burr centre, a finite float64 (3,) array [m], patient frame.
            drill_on: True while the burr spins.

        Returns:
            The world's :class:`LiveContact`: the same object after every step,
            holding this step's values until the next step (its ``force``,
            ``normal`` and ``structure_forces`` are views that the next step
            overwrites; :meth:`LiveContact.snapshot` copies them). One compiled
            kernel call (:func:`world_step`) per step.
        """
        lc = self._v.contact
        lc.normal_force = world_step(self._W, c, t, dt, drill_on)
        return lc

    # -- queries ----------------------------------------------------------
    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (read-only view, updated in place by each step)."""
        return self._v.injury_ro

    @property
    def removed_volume_m3(self) -> NDArray[np.float64]:
        """Removed volume per structure [m^3], table order (read-only view, updated in place by each step)."""
        return self._v.removed_ro

    def state(self) -> WorldState:
        """Cumulative injury and removal (a snapshot)."""
        v = self._v
        return WorldState(
            float(v.F[F_T]),
            {n: int(x) for n, x in zip(self._names, v.injury, strict=True)},
            {n: float(x * 1e9) for n, x in zip(self._names, v.removed, strict=True)},
            {n: int(x) for n, x in zip(self._names, v.removed_voxels, strict=True)},
        )

    def remaining_fraction(self) -> NDArray[np.float64]:
        """Remaining-material fraction per voxel, shape of the anatomy (a new array)."""
        p = self._pad
        full = self._v.frac.reshape(self._shape)
        return full[p:-p, p:-p, p:-p].copy()

    def remaining_volume_m3(self) -> NDArray[np.float64]:
        """Remaining volume per structure [m^3], table order."""
        v = self._v
        m = v.sidx >= 0
        return np.asarray(np.bincount(v.sidx[m], weights=v.frac[m], minlength=self._n) * self._vvox, dtype=np.float64)

    @property
    def initial_volume_m3(self) -> NDArray[np.float64]:
        """Initial volume per structure [m^3], table order (porosity included)."""
        return np.array(self._initial_volume, dtype=np.float64)
