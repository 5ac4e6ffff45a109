"""The anatomy seen along the approach direction: heights, a surface height map and floors over the critical structures.

A drilling plan (:mod:`forcectl.sim.plan`) is laid out on this *relief*: heights
``h = p . a`` along the approach ``a`` (unit, from the bone towards the surgeon;
given, or from the material's centroid towards the air's), lateral positions
``(p . u, p . v)`` binned on a grid of about 1 mm, the bone surface height per bin,
and two floors, the lowest burr-centre heights allowed:

* the *floor* over the critical structures: ``r + max(residual, 0.3 mm)`` above the
  shallowest critical voxel within ``r`` (+ one bin) laterally (skeletonising);
* the *margin floor*: the burr centre at least ``r + margin + 0.2 mm`` from every
  critical voxel (a dome over each, :class:`DomeFloor`), for bone regions.
"""

from __future__ import annotations

from collections.abc import Callable

import edt
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import as_finite_vector
from ..errors import AnatomyError, ConfigError
from ..twin.anatomy import Anatomy

__all__ = ["DomeFloor", "Relief"]


def unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    n = float(np.linalg.norm(v))
    return v / n


def lateral_basis(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = unit(np.cross(a, helper))
    return u, np.cross(a, u)


def approach_direction(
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
        a = unit(d) if np.linalg.norm(d) > 1e-9 else np.array([0.0, 0.0, 1.0])
    else:
        a = as_finite_vector("approach", approach, 3)
        if np.linalg.norm(a) < 1e-9:
            raise ConfigError("approach", approach, "must be a non-zero direction")
        a = unit(a)
    return a


class DomeFloor:
    """The lowest burr-centre height [m] keeping the centre at least ``rho`` from every given point, on lateral bins.

    Over a point at lateral distance ``d < rho`` the centre must be ``sqrt(rho^2 - d^2)``
    above it; ``d`` is taken between the nearest corners of two bins, so the floor is
    conservative by at most a bin. Heights are along the approach.
    """

    def __init__(self, lat: NDArray[np.float64], h: NDArray[np.float64], rho: float, cell: float):
        self.cell = cell
        k = int(np.ceil(rho / cell)) + 1
        if lat.shape[0] == 0:
            self.lo = np.zeros(2)
            self.grid = np.full((1, 1), -np.inf)
            return
        self.lo = lat.min(axis=0) - (k + 1) * cell
        bins = np.floor((lat - self.lo) / cell).astype(np.int64)
        nb = bins.max(axis=0) + k + 2
        top = np.full((int(nb[0]), int(nb[1])), -np.inf)
        np.maximum.at(top, (bins[:, 0], bins[:, 1]), h)
        out = top.copy()
        n0, n1 = top.shape
        for di in range(-k, k + 1):
            for dj in range(-k, k + 1):
                d = max(0.0, float(np.hypot(di, dj)) * cell - cell * np.sqrt(2.0))
                if d >= rho or (di == 0 and dj == 0):
                    continue
                add = float(np.sqrt(rho * rho - d * d))
                # out[i, j] = max(out[i, j], top[i + di, j + dj] + add)
                src = top[max(di, 0) : n0 + min(di, 0), max(dj, 0) : n1 + min(dj, 0)]
                dst = out[max(-di, 0) : n0 + min(-di, 0), max(-dj, 0) : n1 + min(-dj, 0)]
                np.maximum(dst, src + add, out=dst)
        out[np.isfinite(top)] = np.maximum(out[np.isfinite(top)], top[np.isfinite(top)] + rho)
        self.grid = out

    def at(self, lat: NDArray[np.float64]) -> NDArray[np.float64]:
        """Floor [m] at lateral positions ``lat`` (m, 2); -inf away from every point."""
        b = np.floor((np.atleast_2d(lat) - self.lo) / self.cell).astype(np.int64)
        n = np.array(self.grid.shape)
        inside = np.all((b >= 0) & (b < n), axis=1)
        out = np.full(b.shape[0], -np.inf)
        out[inside] = self.grid[b[inside, 0], b[inside, 1]]
        return out


class Relief:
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
        self.a = approach_direction(anatomy, approach, mat, ijk_mat)
        self.u, self.v = lateral_basis(self.a)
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
        # lowest burr-centre height that keeps the burr out of every critical structure's margin (bone regions)
        margin = max((s.margin for s in table if s.is_critical), default=0.0)
        fine = max(0.5e-3, float(anatomy.spacing.max()))
        self._margin = DomeFloor(lat[self.crit_pts], self.h[self.crit_pts], r + margin + 0.2e-3, fine)
        self.centre = lat.mean(axis=0)
        self.span = float(np.ptp(lat, axis=0).max()) or 1.0
        # lateral distance [m] of each bin from the edge of the bone's top face (bins within 3 mm of the top)
        top_face = (self.surf >= self.surf.max() - 3e-3).reshape(int(self.nb[0]), int(self.nb[1]))
        self.inner = edt.edt(np.pad(top_face, 1), black_border=True)[1:-1, 1:-1].ravel() * self.cell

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

    def inner_at(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lateral distance [m] of ``pts`` (m, 3) from the edge of the bone's top face (0 outside it)."""
        p = np.atleast_2d(pts)
        b = np.floor((np.stack([p @ self.u, p @ self.v], axis=1) - self.lo) / self.cell).astype(np.int64)
        inside = np.all((b >= 0) & (b < self.nb), axis=1)
        out = np.zeros(p.shape[0])
        out[inside] = self.inner[b[inside, 0] * self.nb[1] + b[inside, 1]]
        return out

    def margin_floor(self, pts: NDArray[np.float64]) -> NDArray[np.float64]:
        """Lowest burr-centre heights [m] out of every critical margin at the lateral positions of ``pts`` (m, 3)."""
        p = np.atleast_2d(pts)
        return self._margin.at(np.stack([p @ self.u, p @ self.v], axis=1))

    def bone_floor(self, p: NDArray[np.float64]) -> float:
        """Lowest burr-centre height [m] for a bone region at ``p``: the floor, and out of every margin."""
        return max(self.floor(p), float(self.margin_floor(p)[0]))

    def deficit(
        self, p: NDArray[np.float64], q: NDArray[np.float64], floor: Callable[[NDArray[np.float64]], float]
    ) -> float:
        """How far [m] the straight move ``p -> q`` dips below the floor at most (0 when it never does).

        The move is sampled every quarter bin: over a structure that curves away (a
        dome under the bone), the chord between two points above the floor can cut
        below it in between.
        """
        n = max(2, int(np.ceil(np.linalg.norm(q - p) / (0.25 * self.cell))) + 1)
        worst = 0.0
        for t in np.linspace(0.0, 1.0, n):
            x = p + t * (q - p)
            worst = max(worst, floor(x) - float(x @ self.a))
        return worst
