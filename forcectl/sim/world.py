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

Cost: a coarse block-occupancy grid of the initial material (material only
disappears) makes a free-space step a few dictionary-free integer look-ups; in
contact, the material voxels within ``r + h/2 + margin`` of a cache centre are
gathered once and reused until the burr has moved more than ``margin``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive, finite_float
from ..config import StructureTable
from ..errors import ConfigError
from ..twin.anatomy import Anatomy

__all__ = [
    "Contact",
    "DrillingWorld",
    "Material",
    "WorldState",
    "cap_depth",
    "cap_volume",
    "default_materials",
]


@dataclass(frozen=True)
class Material:
    """Mechanical parameters of one structure's tissue.

    Attributes:
        stiffness: Contact spring constant K [N/m] on the equivalent cap depth.
        damping: Contact damper D [N*s/m] on the depth rate.
        hardness: Relative hardness H in the removal law u = k F_n / H
            (dimensionless, cortical bone = 1). Ignored when not drillable.
        drillable: True for bone (eroded by the burr); False for critical
            structures (stiff, never eroded, overlap counts as injury).
        porosity: Initial remaining fraction of each voxel is drawn uniformly in
            [1 - porosity, 1] from the world's seed (trabecular bone is porous).
    """

    stiffness: float
    damping: float
    hardness: float
    drillable: bool
    porosity: float = 0.0

    def __post_init__(self) -> None:
        check_positive("material.stiffness", self.stiffness)
        check_positive("material.damping", self.damping, allow_zero=True)
        check_positive("material.hardness", self.hardness)
        p = finite_float("material.porosity", self.porosity)
        if not 0.0 <= p < 1.0:
            raise ConfigError("material.porosity", self.porosity, "must be in [0, 1)")


#: Cortical bone: stiff and hard (1.3 N at 0.11 mm equivalent depth).
CORTICAL = Material(stiffness=12000.0, damping=5.0, hardness=1.0, drillable=True)
#: Trabecular bone: softer, 40 % of the cortical hardness, porous (30 %).
TRABECULAR = Material(stiffness=9000.0, damping=3.0, hardness=0.4, drillable=True, porosity=0.3)
#: Critical structure (nerve, sinus wall, dura): a stiff surface that is never drilled.
CRITICAL = Material(stiffness=50000.0, damping=10.0, hardness=1.0, drillable=False)


def default_materials(table: StructureTable | None = None, *, hardness_scale: float = 1.0) -> dict[str, Material]:
    """Default material per structure of ``table``.

    Critical structures get :data:`CRITICAL`; bone structures whose name
    contains "trabecular" get :data:`TRABECULAR`, other bone :data:`CORTICAL`.

    Args:
        table: Structure table (the paper's five structures when omitted).
        hardness_scale: Multiplies every bone hardness (sensitivity studies).
    """
    table = table if table is not None else StructureTable.default()
    scale = check_positive("hardness_scale", hardness_scale)
    out: dict[str, Material] = {}
    for s in table:
        if s.is_critical:
            out[s.name] = CRITICAL
        else:
            base = TRABECULAR if "trabecular" in s.name else CORTICAL
            out[s.name] = replace(base, hardness=base.hardness * scale)
    return out


def cap_volume(depth: float, radius: float) -> float:
    r"""Volume [m^3] of a spherical cap of height ``depth`` on a sphere of ``radius``: :math:`\pi d^2 (3r - d)/3`."""
    d = min(max(depth, 0.0), 2.0 * radius)
    return math.pi * d * d * (3.0 * radius - d) / 3.0


def cap_depth(volume: float, radius: float) -> float:
    r"""Height [m] of the spherical cap of ``volume`` [m^3] (inverse of :func:`cap_volume`).

    With x = d / r and s = 3 V / (pi r^3) in [0, 4], x solves x^3 - 3 x^2 + s = 0;
    the root in [0, 2] is x = 1 + 2 cos((2 pi - arccos(1 - s / 2)) / 3).
    """
    if volume <= 0.0:
        return 0.0
    s = 3.0 * volume / (math.pi * radius**3)
    if s >= 4.0:
        return 2.0 * radius
    return radius * (1.0 + 2.0 * math.cos((2.0 * math.pi - math.acos(1.0 - 0.5 * s)) / 3.0))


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


@dataclass
class _Cache:
    """Material voxels near the burr, gathered once and reused while the burr stays within the margin.

    ``f`` is the cache's working copy of the remaining fractions (eroded in place,
    written back to the volume when the cache is rebuilt or flushed).
    """

    centre: NDArray[np.float64]
    centre_xyz: tuple[float, float, float]
    idx: NDArray[np.int64]  # flat indices into the padded volume
    P: NDArray[np.float64]  # (m, 3) positions relative to the centre [m]
    A: NDArray[np.float64]  # (m, 5) rows [-2 P, |P|^2, 1]: A @ [dc, 1, |dc|^2] = |P - dc|^2
    P2: NDArray[np.float64]  # |P|^2 [m^2]
    s: NDArray[np.int64]  # structure index
    f: NDArray[np.float64]  # remaining fraction (critical voxels: 1)
    bone: NDArray[np.float64]  # 1.0 for drillable voxels, 0.0 for critical ones
    crit: NDArray[np.bool_]
    n: int
    single: int  # the one structure present, or -1 when several
    any_crit: bool
    any_bone: bool


def _readonly(a: NDArray[np.float64]) -> NDArray[np.float64]:
    a.setflags(write=False)
    return a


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
            Default 1.5 voxels.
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
        self._names = self.table.names
        self._stiff = np.array([mats[s].stiffness for s in self._names])
        self._damp = np.array([mats[s].damping for s in self._names])
        self._hard = np.array([mats[s].hardness for s in self._names])
        self._drillable = np.array([mats[s].drillable for s in self._names])

        # geometry
        self._lin = np.array(anatomy.affine[:3, :3], dtype=np.float64)
        self._org = np.array(anatomy.affine[:3, 3], dtype=np.float64)
        inv = np.linalg.inv(anatomy.affine)
        self._inv_lin = inv[:3, :3].copy()
        self._inv_org = inv[:3, 3].copy()
        vvox = float(abs(np.linalg.det(self._lin)))
        self._vvox = vvox
        self._h = vvox ** (1.0 / 3.0)
        self._inv_h = 1.0 / self._h
        r = self.burr_radius
        self._reach = r + 0.5 * self._h  # voxels closer than this overlap the burr
        self.cache_margin = check_positive("cache_margin", cache_margin) if cache_margin is not None else 1.5 * self._h
        rc = self._reach + self.cache_margin
        # index half-widths that cover a physical ball of radius rc (+ half a voxel diagonal for rounding)
        half = np.ceil(
            (rc + 0.5 * np.linalg.norm(self._lin, axis=0).max() * math.sqrt(3)) * np.linalg.norm(self._inv_lin, axis=1)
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
        self._sidx = sidx.ravel()
        self._frac = frac.ravel()
        self._initial_volume = (
            np.bincount(self._sidx[self._sidx >= 0], weights=self._frac[self._sidx >= 0], minlength=n) * vvox
        )
        self._strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)

        # stencil of padded-flat offsets within the half-widths box (filtered by distance at cache time)
        gi, gj, gk = np.meshgrid(*(np.arange(-h, h + 1) for h in half), indexing="ij")
        offs = np.stack([gi.ravel(), gj.ravel(), gk.ravel()], axis=1)
        phys = offs @ self._lin.T
        keep = (
            np.einsum("ij,ij->i", phys, phys)
            <= (rc + 0.5 * math.sqrt(3) * np.linalg.norm(self._lin, axis=0).max()) ** 2
        )
        offs = offs[keep]
        self._stencil_flat = offs @ self._strides
        self._stencil_phys = offs @ self._lin.T

        # coarse occupancy of the initial material, dilated: outside it the burr is in free space
        self._block = max(4, int(math.ceil(rc / self._h)))
        b = self._block
        occ_shape = tuple(int(math.ceil(s / b)) for s in shape)
        full = np.zeros(tuple(o * b for o in occ_shape), dtype=bool)
        full[: shape[0], : shape[1], : shape[2]] = sidx >= 0
        occ = full.reshape(occ_shape[0], b, occ_shape[1], b, occ_shape[2], b).any(axis=(1, 3, 5))
        dil: NDArray[np.bool_] = np.array(occ, dtype=bool)
        reach_blocks = int(math.ceil(rc * float(np.linalg.norm(self._inv_lin, axis=1).max()) / b)) + 1
        for ax in range(3):
            acc = dil.copy()
            for s in range(1, reach_blocks + 1):
                acc[(slice(None),) * ax + (slice(s, None),)] |= dil[(slice(None),) * ax + (slice(None, -s),)]
                acc[(slice(None),) * ax + (slice(None, -s),)] |= dil[(slice(None),) * ax + (slice(s, None),)]
            dil = acc
        self._occ: NDArray[np.bool_] = dil
        self._occ_shape = occ_shape

        self._injured = np.zeros(self._frac.shape[0], dtype=bool)
        self._injury = np.zeros(n, dtype=np.int64)
        self._removed = np.zeros(n)  # m^3
        self._removed_voxels = np.zeros(n, dtype=np.int64)
        self._zero3 = _readonly(np.zeros(3))
        self._zero_n = _readonly(np.zeros(n))
        self._t = 0.0
        self._delta_prev = 0.0
        self._margin2 = self.cache_margin**2
        self._stride0 = int(self._strides[0])
        self._stride1 = int(self._strides[1])
        self._minus_inv_h = -1.0 / self._h
        self._reach_minus_h_over_h = (self._reach - self._h) / self._h
        self._onehot = np.eye(n)
        self._stiff_l = self._stiff.tolist()
        self._damp_l = self._damp.tolist()
        self._hard_l = self._hard.tolist()
        self._drillable_f = self._drillable.astype(np.float64)
        self._cache: _Cache | None = None
        self._area = 0.0  # projected contact area [m^2], refreshed every _area_every contact steps
        self._area_every = 8
        self._area_age = 0
        self._step_count = 0  # physics steps with erosion (the removal check runs on every 4th)

    # -- cache ------------------------------------------------------------
    def _flush(self) -> None:
        """Write the cache's fractions back to the volume, removing voxels below the threshold."""
        ca = self._cache
        if ca is None or not ca.any_bone:
            return
        self._frac[ca.idx] = ca.f

    def _remove_low(self, ca: _Cache, low: NDArray[np.bool_]) -> float:
        """Remove the cached voxels flagged ``low`` that still hold material; return their volume [m^3]."""
        n = self._n
        rest = np.bincount(ca.s[low], weights=ca.f[low], minlength=n) * self._vvox
        self._removed += rest
        self._removed_voxels += np.bincount(ca.s[low], minlength=n)
        ca.f[low] = 0.0
        return float(rest.sum())

    def _invalidate_cache(self) -> None:
        self._flush()
        self._cache = None

    def _refresh_cache(self, c: NDArray[np.float64]) -> _Cache:
        self._flush()
        ijk = self._inv_lin @ c + self._inv_org
        pad = self._pad
        base = (
            (round(float(ijk[0])) + pad) * self._stride0
            + (round(float(ijk[1])) + pad) * self._stride1
            + round(float(ijk[2]))
            + pad
        )
        idx = base + self._stencil_flat
        s = self._sidx[idx]
        f = self._frac[idx]
        mat = (s >= 0) & (f > 0.0)
        # physical position of each voxel relative to c: stencil offset + (rounded - continuous) index
        P = self._stencil_phys[mat] + (np.rint(ijk) - ijk) @ self._lin.T
        P2 = np.einsum("ij,ij->i", P, P)
        # a voxel can overlap (o > 0) only if its distance is below r + h/2 - (1 - f) h: keep those
        # within the cache margin of that reach
        f = f[mat]
        reach_v = self._reach - (1.0 - f) * self._h + self.cache_margin
        near = P2 <= reach_v * reach_v
        idx, P, P2, s, f = idx[mat][near], P[near], P2[near], s[mat][near].astype(np.int64), f[near]
        bone = self._drillable[s]
        u = np.unique(s)
        P = np.ascontiguousarray(P)
        ca = _Cache(
            c.copy(),
            (float(c[0]), float(c[1]), float(c[2])),
            idx,
            P,
            np.ascontiguousarray(np.column_stack((-2.0 * P, P2, np.ones_like(P2)))),
            P2,
            s,
            f.copy(),
            bone.astype(np.float64),
            ~bone,
            int(idx.shape[0]),
            int(u[0]) if u.shape[0] == 1 else -1,
            bool((~bone).any()),
            bool(bone.any()),
        )
        self._cache = ca
        return ca

    # -- stepping ---------------------------------------------------------
    def _free(self, t: float) -> Contact:
        self._delta_prev = 0.0
        self._area_age = 0
        return Contact(t, self._zero3, 0.0, 0.0, 0.0, self._zero3, None, self._zero_n, 0.0, 0)

    def _projected_area(
        self,
        ca: _Cache,
        o: NDArray[np.float64],
        d: NDArray[np.float64],
        d2: NDArray[np.float64],
        dc: tuple[float, float, float],
        normal: tuple[float, float, float],
    ) -> float:
        """Area [m^2] of the overlapped material projected on the plane normal to the contact normal.

        A = 2 pi <rho^2>, the mean squared lateral distance rho of the overlapped
        voxels from the contact axis, each weighted by cos(theta) = -(p . n) / |p|
        (p from the burr centre to the voxel): exact for a flat disc (a cap on a
        flat surface) and for a hemispherical shell (the bottom of a drilled hole).
        """
        n = np.asarray(normal)
        pn = ca.P @ n
        pn -= dc[0] * normal[0] + dc[1] * normal[1] + dc[2] * normal[2]
        cosw = -pn / np.maximum(d, 1e-12)
        np.maximum(cosw, 0.0, out=cosw)
        cosw *= o > 0.0
        wsum = float(cosw.sum())
        if wsum <= 0.0:
            return math.pi * self._h * self._h
        rho2 = float(cosw @ d2) - float(cosw @ (pn * pn))
        return max(2.0 * math.pi * rho2 / wsum, math.pi * self._h * self._h)

    def _in_free_space(self, c: NDArray[np.float64]) -> bool:
        ijk = self._inv_lin @ c + self._inv_org
        pad = self._pad
        i = round(float(ijk[0])) + pad
        j = round(float(ijk[1])) + pad
        k = round(float(ijk[2])) + pad
        sh = self._shape
        b = self._block
        return not (
            pad <= i < sh[0] - pad
            and pad <= j < sh[1] - pad
            and pad <= k < sh[2] - pad
            and self._occ[i // b, j // b, k // b]
        )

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
            The :class:`Contact` of this step.
        """
        dt = check_positive("dt", dt)
        c = as_finite_vector("tip_position", tip_position, 3)
        as_finite_vector("tip_velocity", tip_velocity, 3)
        return self.step_unchecked(float(t), dt, c, bool(drill_on))

    def step_unchecked(self, t: float, dt: float, c: NDArray[np.float64], drill_on: bool) -> Contact:
        """:meth:`step` without input validation (the runner's hot path; ``c`` a float64 (3,) array)."""
        self._t = t
        ca = self._cache
        cx, cy, cz = c.tolist()
        if ca is not None:
            ox, oy, oz = ca.centre_xyz
            dx, dy, dz = cx - ox, cy - oy, cz - oz
            dd = dx * dx + dy * dy + dz * dz
            if dd > self._margin2:
                ca = None
        if ca is None:
            if self._in_free_space(c):
                if self._cache is not None:
                    self._invalidate_cache()
                return self._free(t)
            ca = self._refresh_cache(c)
            dx = dy = dz = dd = 0.0
        if ca.n == 0:
            return self._free(t)
        r = self.burr_radius
        # overlap o = max(0, min(w, 1) + f - 1), w = (r + h/2 - d) / h: the partial-volume weight of the
        # voxel, its remaining material taken to sit on the side away from the burr (eroded from the burr side)
        # |x_v - c|^2 = |P|^2 - 2 P.dc + |dc|^2 in one product (+1e-18 m^2 keeps rounding >= 0)
        d2 = ca.A @ np.array((dx, dy, dz, 1.0, dd + 1e-18))
        d = np.sqrt(d2)
        o = d * self._minus_inv_h
        o += self._reach_minus_h_over_h
        np.minimum(o, 0.0, out=o)
        o += ca.f
        np.maximum(o, 0.0, out=o)
        msum = float(np.add.reduce(o))
        if msum <= 0.0:
            return self._free(t)
        n = self._n
        single = ca.single
        if single >= 0:
            vs = self._onehot[single]  # shares (one structure present)
            K = self._stiff_l[single]
            D = self._damp_l[single]
        else:
            vs = np.bincount(ca.s, weights=o, minlength=n)
            share = vs * (1.0 / msum)
            K = float(share @ self._stiff)
            D = float(share @ self._damp)
        delta = cap_depth(msum * self._vvox, r)
        rate = (delta - self._delta_prev) / dt
        self._delta_prev = delta
        Fn = K * delta + D * rate
        if Fn < 0.0:
            Fn = 0.0
        # normal: from the overlapped material's centroid towards the burr centre
        mx, my, mz = (o @ ca.P).tolist()
        inv = 1.0 / msum
        nx, ny, nz = dx - mx * inv, dy - my * inv, dz - mz * inv
        nn = math.sqrt(nx * nx + ny * ny + nz * nz)
        if nn > 1e-12:
            nx, ny, nz = nx / nn, ny / nn, nz / nn
        else:  # degenerate (burr centred on its overlap): the normal is undefined, push along +z
            nx, ny, nz = 0.0, 0.0, 1.0
        new_inj = 0
        if ca.any_crit:
            hit = ca.crit & (d < r)
            if hit.any():
                hidx = ca.idx[hit]
                fresh = ~self._injured[hidx]
                if fresh.any():
                    self._injured[hidx[fresh]] = True
                    new_inj = int(np.count_nonzero(fresh))
                    self._injury += np.bincount(ca.s[hit][fresh], minlength=n)
        removed = 0.0
        if drill_on and ca.any_bone and Fn > 0.0:
            if single >= 0:
                ob_sum = msum  # a single structure present: it is bone, as any_bone holds
                H = self._hard_l[single]
            else:
                vsb = vs * self._drillable_f
                ob_sum = float(vsb.sum())
                H = float(vsb @ self._hard) / ob_sum if ob_sum > 0.0 else 1.0
            if ob_sum > 0.0:
                if self._area_age <= 0:
                    self._area = self._projected_area(ca, o, d, d2, (dx, dy, dz), (nx, ny, nz))
                    self._area_age = self._area_every
                self._area_age -= 1
                u = self.removal_coefficient * Fn * (ob_sum * inv) / H  # surface recession speed [m/s]
                dV = u * self._area * dt  # removed volume this step [m^3]
                ratio = min(dV / (ob_sum * self._vvox), 1.0)
                if single >= 0:
                    ca.f -= o * ratio
                    self._removed[single] += ratio * ob_sum * self._vvox
                else:
                    ob = o * ca.bone
                    ca.f -= ob * ratio
                    self._removed += vsb * (ratio * self._vvox)
                removed = ratio * ob_sum * self._vvox
                # a voxel below the removal threshold is gone (critical voxels stay at 1); checked on
                # every 4th physics step (a removal is late by at most 3 ms, for < 2 % of a voxel)
                self._step_count += 1
                if self._step_count & 3 == 0:
                    low = ca.f < self.removal_threshold
                    low &= ca.f > 0.0
                    if low.any():
                        removed += self._remove_low(ca, low)
        if single >= 0:
            material = self._names[single]
            sforces = vs * Fn
        else:
            material = self._names[int(vs.argmax())]
            sforces = vs * (Fn * inv)
        return Contact(
            t,
            np.array((Fn * nx, Fn * ny, Fn * nz)),
            Fn,
            delta,
            rate,
            np.array((nx, ny, nz)),
            material,
            sforces,
            removed,
            new_inj,
        )

    # -- queries ----------------------------------------------------------
    @property
    def injury_counts(self) -> NDArray[np.int64]:
        """Unique injured voxels per structure, table order (read-only view)."""
        v = self._injury.view()
        v.setflags(write=False)
        return v

    @property
    def removed_volume_m3(self) -> NDArray[np.float64]:
        """Removed volume per structure [m^3], table order (read-only view)."""
        self._flush()
        v = self._removed.view()
        v.setflags(write=False)
        return v

    def state(self) -> WorldState:
        """Cumulative injury and removal (a snapshot)."""
        self._flush()
        return WorldState(
            self._t,
            {n: int(v) for n, v in zip(self._names, self._injury, strict=True)},
            {n: float(v * 1e9) for n, v in zip(self._names, self._removed, strict=True)},
            {n: int(v) for n, v in zip(self._names, self._removed_voxels, strict=True)},
        )

    def remaining_fraction(self) -> NDArray[np.float64]:
        """Remaining-material fraction per voxel, shape of the anatomy (a new array)."""
        self._flush()
        p = self._pad
        full = self._frac.reshape(self._shape)
        return full[p:-p, p:-p, p:-p].copy()

    def remaining_volume_m3(self) -> NDArray[np.float64]:
        """Remaining volume per structure [m^3], table order."""
        self._flush()
        s = self._sidx
        m = s >= 0
        return np.asarray(np.bincount(s[m], weights=self._frac[m], minlength=self._n) * self._vvox, dtype=np.float64)

    @property
    def initial_volume_m3(self) -> NDArray[np.float64]:
        """Initial volume per structure [m^3], table order (porosity included)."""
        return np.array(self._initial_volume, dtype=np.float64)
