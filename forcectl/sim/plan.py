"""Drilling plans generated from an anatomy: a mastoidectomy, where a simulated surgeon drills and in what order.

A plan is a sequence of regions, one per structure, built in steps that read as
the operation (:meth:`DrillingPlan.from_anatomy`):

1. *Relief* (:class:`Relief`): the anatomy seen along the approach direction ``a``
   (unit, from the bone towards the surgeon; given, or from the material's centroid
   towards the air's): a surface height map on about 1 mm lateral bins and the
   *floor*, the lowest burr-centre height allowed over the critical structures
   (``burr_radius + max(residual, 0.3 mm)`` above the shallowest critical voxel
   within a burr radius and one bin).
2. *Skeletonise* each critical structure: sweeps at depth levels 0.5 mm apart go
   down until the burr centre is ``burr_radius + residual`` above the structure's
   shallowest point, and, where the structure curves or slopes away under the
   region (a sheet's flanks), further down along it on the floor, leaving
   ``residual`` bone over it: towards the structure until its margin, not into it.
   Sweeps run along the structure's main lateral direction (along a tube, along a
   sheet's shallow ridge), with parallel lines widening the exposure at the deepest
   level.
3. *Remove bone* (cortical, then trabecular) where the region's footprint stays out
   of every critical structure's margin, as deep as that allows up to the wanted
   depth.
4. *Lift* every straight move of a region that would dip below the floor (a chord
   over a dome-shaped structure) until it does not.

The geometry is read from the label volume only (no phantom-specific knowledge),
so a plan can be built for any loaded anatomy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._checks import check_positive
from ..errors import ConfigError
from ..twin.anatomy import Anatomy
from .crop import DEFAULT_AIR_PAD, DEFAULT_CROP_PAD, crop_to_plan
from .relief import Relief, unit

__all__ = [
    "CONTOUR_DEPTH",
    "DEEP_LINES",
    "DEEP_RISE",
    "DEFAULT_AIR_PAD",
    "DEFAULT_CROP_PAD",
    "THINNING_COVER",
    "DrillingPlan",
    "PlanRegion",
    "crop_to_plan",
]

#: How far [m] a region over a critical structure follows the structure down below the level over its top.
CONTOUR_DEPTH = 2e-3

#: Parallel skeletonising lines on each side of a critical region's deep centre line (:func:`_deep_path`).
DEEP_LINES = 2

#: Rise of each parallel deep line per ``widen_step`` out from the centre line, in level steps: 0.5 puts the
#: lines 0.7 mm apart 0.25 mm higher each, a wall sloping at about 20 degrees (saucerised), the outermost
#: 0.5 mm above the deepest level and so still within the critical margin over a flat structure.
DEEP_RISE = 0.5

#: Bone cover [m] over a critical structure that a skeletonising region looks for: the bone within 1.5 mm
#: (the paper's critical margin) of the structure, which the burr thins down to ``residual``; where a
#: structure lies under less (a sheet's apex under a few tenths of a millimetre), the region moves to
#: where the structure lies under this much bone (:func:`_thinning_bin`).
THINNING_COVER = 1.5e-3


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
        deep_path: (k, 3) burr-centre targets of the skeletonising line at the deepest
            level, which a surgeon short of time in a critical region sweeps to and fro
            (:class:`~forcectl.sim.surgeons.SimulatedSurgeon`, ``deep_share``); None
            (default): the ``final`` cycle.
    """

    structure: str
    critical: bool
    entry: NDArray[np.float64]
    waypoints: NDArray[np.float64]
    final: int
    target_depth: float
    deep_path: NDArray[np.float64] | None = None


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


def _critical_anchor(
    relief: Relief, m: NDArray[np.bool_], cfg: _Settings
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Where to skeletonise a critical structure: its anchor point, main lateral direction and top height [m].

    The anchor lies where no other critical structure covers the structure: over each
    lateral bin holding it, the floor the *other* critical structures set there
    (:func:`_others_floor`) is at most 0.2 mm above ``r + max(residual, 0.3 mm)`` over
    the structure's top. Among those bins (or, if none, the least covered)
    :func:`_thinning_bin` picks the one with bone to thin. The direction is the main
    lateral direction of the structure's top face within 0.4 mm of the anchor's height
    and 3 mm laterally: along a tube, along a sheet's shallow ridge, along the contour
    of a sheet's flank. ``m``: the structure's material points.
    """
    rl, a = relief, relief.a
    own = np.full(rl.surf.shape, -np.inf)
    np.maximum.at(own, rl.flat[m], rl.h[m])
    bins = np.flatnonzero(np.isfinite(own))
    covered = _others_floor(rl, m, cfg)[bins] - (own[bins] + cfg.r + max(cfg.residual, 0.3e-3))
    free = covered <= 0.2e-3 + 1e-12
    pick = bins[free] if free.any() else bins[covered <= covered.min() + 0.2e-3]
    best = _thinning_bin(relief, own, pick, cfg)
    in_bin = m & (rl.flat == best)
    top_h = float(own[best])
    top = rl.pts[in_bin][int(np.argmax(rl.h[in_bin]))]
    lat = rl.pts - np.outer(rl.pts @ a, a)
    # the structure's top face (the shallowest of its points in each bin) within 0.4 mm of the anchor's height:
    # around an apex the top band, on a flank the contour line along the slope (not up it)
    face = m & (rl.h >= own[rl.flat] - 0.5 * rl.cell)
    near = face & (np.linalg.norm(lat - (top - (top @ a) * a), axis=1) <= 3e-3) & (np.abs(rl.h - top_h) <= 0.4e-3)
    lb = rl.pts[near] - rl.pts[near].mean(axis=0)
    lb = lb - np.outer(lb @ a, a)
    if lb.shape[0] > 2 and np.linalg.norm(lb) > 1e-9:
        _, _, vt = np.linalg.svd(lb, full_matrices=False)
        along = unit(vt[0] - (vt[0] @ a) * a)
    else:
        along = relief.u
    return top, along, top_h


def _others_floor(relief: Relief, m: NDArray[np.bool_], cfg: _Settings) -> NDArray[np.float64]:
    """The floor (flat per bin) [m] that the critical structures other than ``m`` set, as the relief's floor does.

    The relief's own floor takes the shallowest critical voxel within a burr radius and
    one bin, so over a sloping sheet it is set by the sheet's own higher part next to a
    bin; whether *another* structure covers the bin needs the floor of the others alone.
    """
    from scipy.ndimage import maximum_filter

    rl = relief
    others = rl.crit_pts & ~m
    top = np.full(rl.surf.shape, -np.inf)
    if others.any():
        np.maximum.at(top, rl.flat[others], rl.h[others])
    reach_bins = int(np.ceil(cfg.r / rl.cell)) + 1
    grid = maximum_filter(top.reshape(int(rl.nb[0]), int(rl.nb[1])), size=2 * reach_bins + 1, mode="nearest")
    return np.asarray(grid.ravel() + cfg.r + max(cfg.residual, 0.3e-3), dtype=np.float64)


def _thinning_bin(relief: Relief, own: NDArray[np.float64], pick: NDArray[np.int64], cfg: _Settings) -> int:
    """The bin of ``pick`` to skeletonise at: the shallowest whose cover holds the whole thinning band.

    ``own`` is the structure's top height per bin. The *cover* of a bin is the bone
    surface height there less the structure's top. Skeletonising drills the bone
    between ``residual`` and :data:`THINNING_COVER` over the structure (within the
    critical margins of the paper's table, 1.5 mm), so a bin whose cover is thinner has
    little or no bone left to thin: at a sheet's apex under 0.4 mm of bone the burr
    would only skim the surface. Among the bins of ``pick`` whose cover is at least
    :data:`THINNING_COVER` and whose footprint stays a burr radius and one sweep
    half-length inside the bone's top face (so the region lies on the block, not over
    its side), the one of least cover wins (the structure nearest the surface there;
    the shallowest structure on a tie; failing the footprint, any bin of that cover);
    without one, the shallowest of those within 0.2 mm of the most cover.
    """
    cover = relief.surf[pick] - own[pick]
    thick = cover >= THINNING_COVER - 1e-9
    for ok in (thick & (relief.inner[pick] >= cfg.r + cfg.sweep), thick):
        if ok.any():
            c = cover[ok]
            near = pick[ok][c <= c.min() + 1e-9]
            return int(near[np.argmax(own[near])])
    near = pick[cover >= cover.max() - 0.2e-3]
    return int(near[np.argmax(own[near])])


def _footprint(
    base: NDArray[np.float64], along: NDArray[np.float64], across: NDArray[np.float64], cfg: _Settings
) -> NDArray[np.float64]:
    """Lateral offsets (m, 3) of a region's sweep lines around ``base``: line ends and middles, every parallel line."""
    return np.array(
        [
            base + s * cfg.sweep * along + w * cfg.widen_step * across
            for s in (-1.0, 0.0, 1.0)
            for w in range(-cfg.widen, cfg.widen + 1)
        ]
    )


def _bone_site(
    relief: Relief, m: NDArray[np.bool_], trabecular: bool, cfg: _Settings
) -> tuple[NDArray[np.float64], float, float]:
    """Where a bone region drills: its lateral centre (3,), surface height and final burr-centre height [m].

    Bone is drilled out of every critical structure's margin, so the surgeon and the
    metrics see bone there: the region's waypoints keep above the margin floor. The
    wanted depth is ``bone_depth`` (trabecular bone: 1.5 mm more, and at least into
    the structure, which lies under the cortical shell); among the surface bins whose
    footprint stays a burr radius and 2 mm (1 mm bins: 1-2 mm) inside the bone's top face, the one whose
    footprint allows most of it on average wins, nearer the centre on a tie. ``m``: the structure's material points.
    """
    rl = relief
    nb1 = int(rl.nb[1])
    idx = np.flatnonzero(np.isfinite(rl.surf))
    bxy = np.stack([idx // nb1, idx % nb1], axis=1) * rl.cell + rl.lo + rl.cell / 2
    surface = rl.surf[idx]
    want = np.full(idx.shape[0], cfg.bone_depth + (1.5e-3 if trabecular else 0.0))
    if trabecular:  # reach the trabecular layer under the cortical shell
        top = np.full(rl.surf.shape, -np.inf)
        np.maximum.at(top, rl.flat[m], rl.h[m])
        reach = surface - top[idx] + 0.5 * cfg.r
        want = np.where(np.isfinite(reach), np.maximum(want, reach), np.inf)
    offsets = _footprint(np.zeros(3), rl.u, rl.v, cfg)  # a bone region sweeps along u, its lines across (v)
    lateral = bxy[:, None, 0, None] * rl.u + bxy[:, None, 1, None] * rl.v + offsets[None, :, :]
    floor = rl.margin_floor(lateral.reshape(-1, 3)).reshape(lateral.shape[:2])
    allowed = np.minimum(surface[:, None] - floor, want[:, None])  # per footprint point
    with np.errstate(invalid="ignore"):  # inf / inf where the structure is absent from a bin: scored 0
        share = np.where(np.isfinite(want), np.clip(allowed, 0.0, None).mean(axis=1) / want, 0.0)
    # the footprint stays a burr radius and 1-2 mm (bins) inside the top face: no sweep into the block's side
    edge = rl.inner_at(lateral.reshape(-1, 3)).reshape(lateral.shape[:2]).min(axis=1)
    dcen = np.linalg.norm(bxy - rl.centre, axis=1)
    score = share - 0.5 * dcen / rl.span + np.where(edge >= cfg.r + 2e-3, 0.0, -1.0)
    best = int(np.argmax(score))
    depth = float(want[best]) if np.isfinite(want[best]) else cfg.bone_depth
    xy = bxy[best]
    return xy[0] * rl.u + xy[1] * rl.v, float(surface[best]), float(surface[best]) - max(depth, cfg.level_step)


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
    relief: Relief,
    cfg: _Settings,
    floor: Callable[[NDArray[np.float64]], float],
    points: int = 2,
) -> tuple[list[NDArray[np.float64]], int]:
    """Sweep lines along ``along`` at each level, then ``widen`` parallel lines each side, each level by level.

    A line has ``points`` waypoints (its ends, and evenly spaced ones between them),
    each at its level or, where the level would be lower, at the floor: over a
    critical structure that curves away, the deeper levels follow its contour at
    ``residual`` from it. Returns the waypoints and the number of trailing ones
    (the deepest level's lines, centre and parallel) the surgeon cycles through.
    """
    a = relief.a
    across = np.cross(a, along)
    ts = np.linspace(1.0, -1.0, max(2, int(points)))

    def line(centre: NDArray[np.float64], sgn: float, level: float) -> list[NDArray[np.float64]]:
        lateral = [centre + sgn * t * cfg.sweep * along for t in ts]
        return [p + max(level, floor(p)) * a for p in lateral]

    wps: list[NDArray[np.float64]] = []
    for k, lev in enumerate(levels):
        wps += line(base, 1.0 if k % 2 == 0 else -1.0, lev)
    # each parallel line is taken down level by level from the top, as the centre line was: the exposure
    # widens without undercutting (a line drilled only at the deepest level leaves bone over it, which
    # traps the burr when the surgeon retracts); then the deepest lines are the cycle
    offsets = [base + side * j * cfg.widen_step * across for j in range(1, cfg.widen + 1) for side in (1.0, -1.0)]
    for off in offsets:
        for lev in levels[:-1]:
            wps += line(off, 1.0 if (len(wps) // len(ts)) % 2 == 0 else -1.0, lev)
        if len(levels) > 1:
            wps += line(off, 1.0 if (len(wps) // len(ts)) % 2 == 0 else -1.0, levels[-1])
    cycle: list[NDArray[np.float64]] = []
    for off in [base, *offsets]:
        cycle += line(off, 1.0 if (len(cycle) // len(ts)) % 2 == 0 else -1.0, levels[-1])
    return wps + cycle, len(cycle)


def _deep_path(
    base: NDArray[np.float64],
    along: NDArray[np.float64],
    level: float,
    relief: Relief,
    cfg: _Settings,
    points: int,
    distance: Callable[[NDArray[np.float64]], NDArray[np.float64]],
) -> NDArray[np.float64]:
    """The skeletonising lines at the deepest level through ``base``, one path: each point at its level or the floor.

    The centre line at ``level``, then :data:`DEEP_LINES` parallel lines on each side
    (``widen_step`` apart, alternating sides, one after the other as a snake): line
    ``j`` lies :data:`DEEP_RISE` x ``level_step`` x ``|j|`` above ``level``, so the
    exposure is widened along the structure with a sloping wall (saucerised, not
    undercut), every line within the thinning band over the structure. A surgeon
    sweeping the centre line alone clears it in one or two passes and then only grazes
    the cleared channel; the lines beside it hold fresh bone near the structure. A
    parallel line, or else one half of it, is kept only where the burr surface stays
    within :data:`THINNING_COVER` of the structure along it (``distance``: from
    burr-centre points (m, 3) to the structure's nearest voxel [m]): beside a tube, or
    down a sheet's flank, the line would leave the band. Every move is lifted over the floor.
    """
    a = relief.a
    across = np.cross(a, along)
    ts = np.linspace(1, -1, points)
    out = np.zeros((0, 3))
    kept = 0
    half = (points + 1) // 2
    for j in [0] + [j * side for j in range(1, DEEP_LINES + 1) for side in (1, -1)]:
        centre = base + j * cfg.widen_step * across
        lev = level + DEEP_RISE * cfg.level_step * abs(j)
        sgn = 1.0 if kept % 2 == 0 else -1.0
        # the whole line, else the half of it that stays in the band (on a flank the other half leaves it);
        # the centre line, if no span stays in the band, the one that leaves it least
        tried = []
        for span in (ts, ts[:half], ts[points - half :]):
            line = [p + max(lev, relief.floor(p)) * a for p in (centre + sgn * t * cfg.sweep * along for t in span)]
            path = _lifted(np.vstack([out, *line]), relief)
            new = path[max(out.shape[0] - 1, 0) :]  # the line and the move onto it
            dense = np.concatenate(
                [p + (q - p) * np.linspace(0, 1, 11)[:, None] for p, q in zip(new[:-1], new[1:], strict=True)]
            )
            tried.append((float(np.max(distance(dense))) - cfg.r, path))
            if tried[-1][0] <= THINNING_COVER:
                break
        best = min(tried, key=lambda x: x[0])
        if best[0] <= THINNING_COVER or j == 0:
            out, kept = best[1], kept + 1  # a parallel line off a narrow structure (a tube's side) is left out
    return out


def _lifted(path: NDArray[np.float64], relief: Relief) -> NDArray[np.float64]:
    """``path`` with every straight move raised (both ends) until it stays above the floor."""
    out = np.array(path, dtype=np.float64)
    for i in range(out.shape[0] - 1):
        lift = relief.deficit(out[i], out[i + 1], relief.floor)
        if lift > 0.0:
            out[i] += lift * relief.a
            out[i + 1] += lift * relief.a
    return out


def _lift_moves(
    path: NDArray[np.float64], final: int, relief: Relief, floor: Callable[[NDArray[np.float64]], float]
) -> NDArray[np.float64]:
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
        lift = relief.deficit(out[i], out[j], floor)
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
    relief: Relief,
    cfg: _Settings,
    points: int = 2,
    deep_anchor: NDArray[np.float64] | None = None,
    distance: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
) -> PlanRegion:
    """One region: entry above the anchor, sweep levels down to ``final_h``, every move above the floor.

    With ``deep_anchor`` and ``distance`` (critical regions) the region's ``deep_path``
    is the skeletonising lines at the deepest level through it (:func:`_deep_path`).
    """
    a = relief.a
    base = anchor - (anchor @ a) * a  # lateral position
    entry = base + (surface_h + cfg.r + 2e-3) * a
    floor = relief.floor if critical else relief.bone_floor
    wps, n_final = _sweeps(base, along, _levels(surface_h, final_h, cfg), relief, cfg, floor, points)
    path = _lift_moves(np.vstack([entry[None, :], *wps]), n_final, relief, floor)
    deep = None
    if deep_anchor is not None and distance is not None:
        base_deep = deep_anchor - (deep_anchor @ a) * a
        deep = _deep_path(base_deep, along, final_h, relief, cfg, max(2, int(points)), distance)
    return PlanRegion(name, critical, path[0], path[1:], n_final, float(surface_h + cfg.r - final_h), deep)


def _skeletonise(relief: Relief, m: NDArray[np.bool_], name: str, cfg: _Settings) -> PlanRegion:
    """Thin the bone over critical structure ``name`` layer by layer until ``residual`` is left over it.

    The levels go down to ``residual`` over the structure's top and, where it curves
    or slopes away under the region (a sheet's flanks, a tube's sides), further down
    along it: to the lowest floor under the region's footprint, at most
    :data:`CONTOUR_DEPTH` below the top's level. Every waypoint stays on or above the
    floor, so the bone is thinned to ``residual`` along the structure, never into it.
    """
    top, along, top_h = _critical_anchor(relief, m, cfg)
    final_h = top_h + cfg.r + cfg.residual
    base = top - (top @ relief.a) * relief.a
    floors = [relief.floor(p) for p in _footprint(base, along, np.cross(relief.a, along), cfg)]
    deepest = max(min(min(floors), final_h), final_h - CONTOUR_DEPTH)
    from scipy.spatial import cKDTree

    exposed = _along_exposed(relief, top, along, final_h, cfg)
    tree = cKDTree(relief.pts[m])

    def distance(pts: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(tree.query(pts)[0], dtype=np.float64)

    return _region(name, True, top, along, relief.surface_at(top), deepest, relief, cfg, 3, exposed, distance)


def _along_exposed(
    relief: Relief, top: NDArray[np.float64], along: NDArray[np.float64], final_h: float, cfg: _Settings
) -> NDArray[np.float64]:
    """The anchor of the deep path: shifted along the sweep so that it lies where the structure is skeletonised.

    A point of the deepest centre line is *exposed* when the floor there lies between
    :data:`CONTOUR_DEPTH` below and one ``level_step`` above the deepest level over the
    structure's top (nothing shallower covers it, and a structure is there). When the
    line through the anchor is not exposed everywhere (it runs under another critical
    structure, e.g. a nerve passing under the tegmen, and the moves over it are lifted),
    the anchor moves along the line, by at most ``sweep`` so that the top stays on it, to
    where most of the line is exposed (the smallest shift on a tie); otherwise it stays.
    """

    def exposed(shift: float) -> int:
        ts = np.linspace(-1.0, 1.0, 11)
        fl = np.array([relief.floor(top + (shift + t * cfg.sweep) * along) for t in ts])
        return int(np.sum((fl <= final_h + cfg.level_step + 1e-12) & (fl >= final_h - CONTOUR_DEPTH - 1e-12)))

    if exposed(0.0) == 11:
        return top
    shifts = sorted(np.linspace(-cfg.sweep, cfg.sweep, 11), key=abs)
    best = max(shifts, key=exposed)  # max keeps the first (smallest shift) of equal scores
    return top + best * along


def _remove_bone(relief: Relief, m: NDArray[np.bool_], name: str, cfg: _Settings) -> PlanRegion:
    """Remove bone of structure ``name`` where its footprint stays out of the critical structures' margins."""
    site, surface, final_h = _bone_site(relief, m, "trabecular" in name, cfg)
    return _region(name, False, site, relief.u, surface, final_h, relief, cfg)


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
            widen: Parallel sweep lines added on each side, each taken down level by level (widening the
                exposure without undercutting); their deepest level is in the final cycle.
            widen_step: Spacing of those lines [m].
            order: Structure names in drilling order; default: the first bone
                structure, then the critical structures interleaved with the
                remaining bone structures, as in the table.
        """
        cfg = _settings(burr_radius, residual, sweep, level_step, bone_depth, widen, widen_step)
        relief = Relief(anatomy, approach, cfg.r, cfg.residual)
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
