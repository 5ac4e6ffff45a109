"""Drilling plans generated from an anatomy: where a simulated surgeon drills, in what order.

A plan is a sequence of regions. Each region works on one structure: for a
critical structure it thins the bone over it (sweeps at depth levels that go
down until the burr centre is ``burr_radius + residual`` above the structure's
shallowest point, leaving ``residual`` bone), for a bone structure it removes
bone at a point of the surface far from every critical structure. Sweeps run
along the structure's main lateral direction (along a tube, across a plate),
as surgeons skeletonise the sinus or follow the nerve.

The geometry is read from the label volume only (no phantom-specific
knowledge), so a plan can be built for any loaded anatomy: the approach
direction ``a`` (unit, from the bone towards the surgeon) is given, or taken
as the direction from the material's centroid to the air's centroid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector, check_positive
from ..errors import AnatomyError, ConfigError
from ..twin.anatomy import Anatomy

__all__ = ["DEFAULT_CROP_PAD", "DrillingPlan", "PlanRegion", "crop_to_plan"]

#: Air and bone kept around the plan's path when a session crops its anatomy [m]: the surgeon's
#: lead (force bound / stiffness), erratic overshoot and the fields' bands all stay well inside it.
DEFAULT_CROP_PAD = 8e-3


@dataclass(frozen=True)
class PlanRegion:
    """One region of the plan (patient frame, metres).

    Attributes:
        structure: The structure the region works on.
        critical: True when thinning bone over a critical structure.
        entry: Point above the bone surface, in air, where the region starts.
        waypoints: (m, 3) burr-centre targets, in order, going down level by level.
        final: Number of trailing waypoints (the deepest level's sweep) the
            surgeon cycles through once reached.
        target_depth: Depth of the deepest level below the bone surface [m].
    """

    structure: str
    critical: bool
    entry: NDArray[np.float64]
    waypoints: NDArray[np.float64]
    final: int
    target_depth: float


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    n = float(np.linalg.norm(v))
    return v / n


def _lateral_basis(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = _unit(np.cross(a, helper))
    return u, np.cross(a, u)


def _approach_direction(
    anatomy: Anatomy, approach: ArrayLike | None, mat: NDArray[np.bool_], ijk_mat: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The given approach (unit), or the direction from the material's centroid to the air's."""
    labels = anatomy.labels
    if approach is None:
        n_all = float(mat.size)
        n_air = n_all - ijk_mat.shape[0]
        if n_air <= 0:
            raise AnatomyError(anatomy.source, "labels", "no air voxel: give the approach direction explicitly")
        ijk_sum_mat = ijk_mat.sum(axis=0)
        ijk_sum_all = n_all * (np.asarray(labels.shape, dtype=np.float64) - 1.0) / 2.0
        ijk_air = (ijk_sum_all - ijk_sum_mat) / n_air
        d = anatomy.voxel_to_world(ijk_air) - anatomy.voxel_to_world(ijk_sum_mat / ijk_mat.shape[0])
        a = _unit(d) if np.linalg.norm(d) > 1e-9 else np.array([0.0, 0.0, 1.0])
    else:
        a = as_finite_vector("approach", approach, 3)
        if np.linalg.norm(a) < 1e-9:
            raise ConfigError("approach", approach, "must be a non-zero direction")
        a = _unit(a)
    return a


@dataclass(frozen=True)
class _Settings:
    """The validated options of :meth:`DrillingPlan.from_anatomy` (lengths in metres)."""

    r: float
    residual: float
    sweep: float
    level_step: float
    bone_depth: float
    widen: int
    widen_step: float


class _Relief:
    """The anatomy seen along the approach: material heights, a surface height map and the floor over the critical structures.

    Heights ``h = p . a`` are along the approach ``a``; lateral positions are
    ``(p . u, p . v)``, binned on a grid of about 1 mm (``cell``). The *floor* of a
    bin is the lowest burr-centre height allowed there: ``r + max(residual, 0.3 mm)``
    above the shallowest critical voxel within ``r`` (+ one bin) laterally.
    """

    def __init__(self, anatomy: Anatomy, approach: ArrayLike | None, r: float, residual: float):
        from scipy.ndimage import maximum_filter

        table = anatomy.structures
        sidx = np.full(anatomy.labels.shape, -1, dtype=np.int16)
        for i, name in enumerate(table.names):
            sidx[np.isin(anatomy.labels, anatomy.label_values[name])] = i
        mat = sidx >= 0
        if not mat.any():
            raise AnatomyError(anatomy.source, "labels", "no material to plan on")
        ijk_mat = np.argwhere(mat).astype(np.float64)
        self.pts = ijk_mat @ np.asarray(anatomy.affine[:3, :3]).T + anatomy.affine[:3, 3]
        self.sid = sidx[mat]
        self.a = _approach_direction(anatomy, approach, mat, ijk_mat)
        self.u, self.v = _lateral_basis(self.a)
        self.h = self.pts @ self.a
        lat = np.stack([self.pts @ self.u, self.pts @ self.v], axis=1)
        self.cell = max(1e-3, float(anatomy.spacing.max()))
        self.lo = lat.min(axis=0)
        bins = np.floor((lat - self.lo) / self.cell).astype(np.int64)
        self.nb = bins.max(axis=0) + 1
        self.flat = bins[:, 0] * self.nb[1] + bins[:, 1]
        self.surf = np.full(int(self.nb[0] * self.nb[1]), -np.inf)  # surface height per bin
        np.maximum.at(self.surf, self.flat, self.h)
        self.crit_pts = np.isin(self.sid, np.flatnonzero(table.critical_mask))
        self.crit_top = np.full(self.surf.shape, -np.inf)  # shallowest critical height per bin
        if self.crit_pts.any():
            np.maximum.at(self.crit_top, self.flat[self.crit_pts], self.h[self.crit_pts])
        reach_bins = int(np.ceil(r / self.cell)) + 1
        grid = self.crit_top.reshape(int(self.nb[0]), int(self.nb[1]))
        self.floor_grid = maximum_filter(grid, size=2 * reach_bins + 1, mode="nearest") + r + max(residual, 0.3e-3)
        self.centre = lat.mean(axis=0)
        self.span = float(np.ptp(lat, axis=0).max()) or 1.0

    def _bin(self, p: NDArray[np.float64]) -> NDArray[np.int64]:
        b = np.floor((np.array([p @ self.u, p @ self.v]) - self.lo) / self.cell).astype(np.int64)
        return np.asarray(np.clip(b, 0, self.nb - 1), dtype=np.int64)

    def floor(self, p: NDArray[np.float64]) -> float:
        """Lowest allowed burr-centre height [m] at the lateral position of ``p``."""
        b = self._bin(p)
        return float(self.floor_grid[b[0], b[1]])

    def surface_at(self, p: NDArray[np.float64]) -> float:
        """Bone surface height [m] at the lateral position of ``p`` (-inf over air)."""
        b = self._bin(p)
        return float(self.surf[b[0] * self.nb[1] + b[1]])

    def deficit(self, p: NDArray[np.float64], q: NDArray[np.float64]) -> float:
        """How far [m] the straight move ``p -> q`` dips below the floor at most (0 when it never does).

        The move is sampled every quarter bin: over a structure that curves away (a
        dome under the bone), the chord between two points above the floor can cut
        below it in between.
        """
        n = max(2, int(np.ceil(np.linalg.norm(q - p) / (0.25 * self.cell))) + 1)
        worst = 0.0
        for t in np.linspace(0.0, 1.0, n):
            x = p + t * (q - p)
            worst = max(worst, self.floor(x) - float(x @ self.a))
        return worst


def _critical_anchor(
    pts_m: NDArray[np.float64], hs: NDArray[np.float64], a: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The centre of a critical structure's top band (within 0.4 mm of its top) and the band's main direction."""
    band = hs >= hs.max() - 0.4e-3
    bp = pts_m[band]
    top = bp[np.argmin(np.linalg.norm(bp - bp.mean(axis=0), axis=1))]
    # main lateral direction of the structure's top band (along a tube, along a sheet's apex ridge)
    lb = bp - bp.mean(axis=0)
    lb = lb - np.outer(lb @ a, a)
    if lb.shape[0] > 2 and np.linalg.norm(lb) > 1e-9:
        _, _, vt = np.linalg.svd(lb, full_matrices=False)
        along = _unit(vt[0] - (vt[0] @ a) * a)
    else:
        along = u
    return top, along


def _bone_site(relief: _Relief, m: NDArray[np.bool_], trabecular: bool, cfg: _Settings) -> NDArray[np.float64]:
    """Where a bone region drills to: the burr-centre point at the region's final depth.

    The surface bin farthest (laterally) from every critical structure, near the
    centre and away from the block's edges; the depth is ``bone_depth`` (+1.5 mm and
    at least into the structure for trabecular bone, which lies under the cortical
    shell), clipped to stay ``r + max(residual, 0.5 mm)`` above any critical structure
    in that bin. ``m``: the structure's material points.
    """
    rl = relief
    idx = np.flatnonzero(np.isfinite(rl.surf))
    bxy = np.stack([idx // rl.nb[1], idx % rl.nb[1]], axis=1) * rl.cell + rl.lo + rl.cell / 2
    clear = rl.surf[idx] - np.where(np.isfinite(rl.crit_top[idx]), rl.crit_top[idx], -np.inf)
    if rl.crit_pts.any():
        cb = np.unique(rl.flat[rl.crit_pts])  # lateral bins holding a critical structure
        ct = np.stack([cb // rl.nb[1], cb % rl.nb[1]], axis=1) * rl.cell + rl.lo + rl.cell / 2
        dmin = np.min(np.linalg.norm(bxy[:, None, :] - ct[None, :, :], axis=2), axis=1)
    else:
        dmin = np.full(idx.shape[0], 1.0)
    dcen = np.linalg.norm(bxy - rl.centre, axis=1)
    score = np.minimum(dmin, 6e-3) - 0.3 * dcen + np.where(dcen < 0.35 * rl.span, 0.0, -1.0)
    best = int(np.argmax(score))
    surface = float(rl.surf[idx[best]])
    limit = clear[best] - cfg.r - max(cfg.residual, 0.5e-3)
    depth = cfg.bone_depth + (1.5e-3 if trabecular else 0.0)
    depth = float(min(depth, limit)) if np.isfinite(limit) else depth
    depth = max(depth, cfg.level_step)
    if trabecular:  # the structure may lie only deeper (under the cortical shell): the depth reaches it
        lay = m & (rl.flat == idx[best])
        if lay.any():
            depth = max(depth, surface - float(rl.h[lay].max()) + cfg.r * 0.5)
            depth = float(min(depth, limit)) if np.isfinite(limit) else depth
    xy = bxy[best]
    return np.asarray(xy[0] * rl.u + xy[1] * rl.v + (surface - depth) * rl.a, dtype=np.float64)


def _levels(surface_h: float, final_h: float, cfg: _Settings) -> list[float]:
    """Burr-centre heights of the sweep levels: one ``level_step`` under the surface, down to ``final_h``."""
    levels = []
    hgt = surface_h + cfg.r - cfg.level_step
    while hgt > final_h + 1e-9:
        levels.append(hgt)
        hgt -= cfg.level_step
    levels.append(final_h)
    return levels


def _sweeps(
    base: NDArray[np.float64],
    along: NDArray[np.float64],
    levels: list[float],
    relief: _Relief,
    cfg: _Settings,
) -> tuple[list[NDArray[np.float64]], int]:
    """Sweep lines along ``along`` at each level, then ``widen`` parallel lines each side at the deepest level.

    Every waypoint is kept at or above the floor; returns the waypoints and the
    number of trailing ones (the deepest level's lines) the surgeon cycles through.
    """
    a = relief.a
    across = np.cross(a, along)

    def at(lateral: NDArray[np.float64], level: float) -> NDArray[np.float64]:
        return lateral + max(level, relief.floor(lateral)) * a

    wps = []
    for k, lev in enumerate(levels):
        sgn = 1.0 if k % 2 == 0 else -1.0
        wps.append(at(base + sgn * cfg.sweep * along, lev))
        wps.append(at(base - sgn * cfg.sweep * along, lev))
    n_final = 2
    for j in range(1, cfg.widen + 1):
        for side in (1.0, -1.0):
            off = base + side * j * cfg.widen_step * across
            sgn = 1.0 if len(wps) % 4 == 0 else -1.0
            wps.append(at(off + sgn * cfg.sweep * along, levels[-1]))
            wps.append(at(off - sgn * cfg.sweep * along, levels[-1]))
            n_final += 2
    return wps, n_final


def _lift_moves(path: NDArray[np.float64], final: int, relief: _Relief) -> NDArray[np.float64]:
    """``path`` (entry, then waypoints) with every straight move raised until it stays above the floor.

    A move that dips below the floor raises both its ends by the deficit; raising a
    point only raises the moves through it, so one pass in order suffices. The
    wrap-around move (last waypoint back to the first of the ``final`` cycle) is
    included.
    """
    out = np.array(path, dtype=np.float64)
    n = out.shape[0]
    moves = [(i, i + 1) for i in range(n - 1)] + [(n - 1, n - final)]
    for i, j in moves:
        lift = relief.deficit(out[i], out[j])
        if lift > 0.0:
            out[i] += lift * relief.a
            out[j] += lift * relief.a
    return out


def _region(
    name: str,
    critical: bool,
    anchor: NDArray[np.float64],
    along: NDArray[np.float64],
    surface_h: float,
    final_h: float,
    relief: _Relief,
    cfg: _Settings,
) -> PlanRegion:
    """One region: entry above the anchor, sweep levels down to ``final_h``, every move above the floor."""
    a = relief.a
    base = anchor - (anchor @ a) * a  # lateral position
    entry = base + (surface_h + cfg.r + 2e-3) * a
    wps, n_final = _sweeps(base, along, _levels(surface_h, final_h, cfg), relief, cfg)
    path = _lift_moves(np.vstack([entry[None, :], *wps]), n_final, relief)
    return PlanRegion(name, critical, path[0], path[1:], n_final, float(surface_h + cfg.r - final_h))


def _skeletonise(relief: _Relief, m: NDArray[np.bool_], name: str, cfg: _Settings) -> PlanRegion:
    """Thin the bone over critical structure ``name`` layer by layer until ``residual`` is left over its top."""
    hs = relief.h[m]
    top, along = _critical_anchor(relief.pts[m], hs, relief.a, relief.u)
    final_h = float(hs.max()) + cfg.r + cfg.residual
    return _region(name, True, top, along, relief.surface_at(top), final_h, relief, cfg)


def _remove_bone(relief: _Relief, m: NDArray[np.bool_], name: str, cfg: _Settings) -> PlanRegion:
    """Remove bone of structure ``name`` at the site farthest from the critical structures."""
    site = _bone_site(relief, m, "trabecular" in name, cfg)
    surface = relief.surface_at(site)
    return _region(name, False, site, relief.u, surface, float(site @ relief.a), relief, cfg)


def _default_order(
    names: tuple[str, ...], critical: NDArray[np.bool_], regions: dict[str, PlanRegion]
) -> tuple[str, ...]:
    """The first bone structure, then the critical structures with the other bone structures after the first one."""
    bone = [n for n, c in zip(names, critical, strict=True) if not c and n in regions]
    crit = [n for n, c in zip(names, critical, strict=True) if c and n in regions]
    out: list[str] = []
    if bone:
        out.append(bone.pop(0))
    for k, n in enumerate(crit):
        out.append(n)
        if k == 0 and bone:
            out.append(bone.pop(0))
    out.extend(bone)
    return tuple(out)


def _settings(
    burr_radius: float,
    residual: float,
    sweep: float,
    level_step: float,
    bone_depth: float,
    widen: int,
    widen_step: float,
) -> _Settings:
    if int(widen) < 0:
        raise ConfigError("widen", widen, "must be >= 0")
    return _Settings(
        check_positive("burr_radius", burr_radius),
        check_positive("residual", residual, allow_zero=True),
        check_positive("sweep", sweep),
        check_positive("level_step", level_step),
        check_positive("bone_depth", bone_depth),
        int(widen),
        check_positive("widen_step", widen_step),
    )


@dataclass(frozen=True)
class DrillingPlan:
    """The regions a simulated surgeon works through, with the approach direction.

    Attributes:
        regions: The regions, in order.
        approach: Unit vector (3,) from the bone towards the surgeon (patient frame).
    """

    regions: tuple[PlanRegion, ...]
    approach: NDArray[np.float64]

    def __post_init__(self) -> None:
        if not self.regions:
            raise ConfigError("plan.regions", (), "a plan needs at least one region")

    @property
    def names(self) -> tuple[str, ...]:
        """Structure of each region, in order."""
        return tuple(r.structure for r in self.regions)

    @classmethod
    def from_anatomy(
        cls,
        anatomy: Anatomy,
        *,
        burr_radius: float = 1e-3,
        residual: float = 0.6e-3,
        approach: ArrayLike | None = None,
        sweep: float = 2.5e-3,
        level_step: float = 0.5e-3,
        bone_depth: float = 2.5e-3,
        widen: int = 4,
        widen_step: float = 0.7e-3,
        order: tuple[str, ...] | None = None,
    ) -> DrillingPlan:
        """Build a mastoidectomy plan from the label volume (module docstring).

        Args:
            anatomy: The anatomy (the true one or the twin's; only labels and geometry are read).
            burr_radius: Burr radius r [m].
            residual: Bone left over a critical structure [m]: the deepest burr-centre
                level is ``r + residual`` above the structure's shallowest point.
            approach: Unit direction from the bone towards the surgeon; None estimates it.
            sweep: Half-length of the lateral sweeps [m].
            level_step: Depth between sweep levels [m].
            bone_depth: Depth of the burr centre below the surface at the end of a
                bone region [m] (clipped to stay clear of critical structures).
            widen: Parallel sweep lines added on each side at the final depth (widening the exposure).
            widen_step: Spacing of those lines [m].
            order: Structure names in drilling order; default: the first bone
                structure, then the critical structures interleaved with the
                remaining bone structures, as in the table.
        """
        cfg = _settings(burr_radius, residual, sweep, level_step, bone_depth, widen, widen_step)
        relief = _Relief(anatomy, approach, cfg.r, cfg.residual)
        table = anatomy.structures
        regions: dict[str, PlanRegion] = {}
        for i, s in enumerate(table):
            m = relief.sid == i
            if m.any():
                step = _skeletonise if s.is_critical else _remove_bone
                regions[s.name] = step(relief, m, s.name, cfg)
        names = order if order is not None else _default_order(table.names, table.critical_mask, regions)
        for n in names:
            if n not in regions:
                raise ConfigError("plan.order", n, f"no region for this structure; available {sorted(regions)}")
        return cls(tuple(regions[n] for n in names), relief.a)


def crop_to_plan(anatomy: Anatomy, plan: DrillingPlan, pad: float = DEFAULT_CROP_PAD) -> Anatomy:
    """The part of ``anatomy`` within ``pad`` of the plan's path (entries and waypoints), same patient frame.

    A session only ever touches and senses the anatomy near the burr, so on a large
    volume (a real 256^3 or 512^3 scan) its fields and drilling state need only this
    box: the session's cost then no longer grows with the volume. The anatomy itself
    is returned when the box would not make it smaller.
    """
    pad = check_positive("pad", pad)
    pts = np.concatenate([np.vstack([r.entry[None, :], r.waypoints]) for r in plan.regions])
    ijk = anatomy.world_to_voxel(pts)
    n_pad = pad / anatomy.spacing
    lo = np.floor(ijk.min(axis=0) - n_pad).astype(int)
    hi = np.ceil(ijk.max(axis=0) + n_pad).astype(int) + 1
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array(anatomy.shape))
    if np.all(lo == 0) and np.all(hi == np.array(anatomy.shape)):
        return anatomy
    return anatomy.cropped(lo, hi)
