"""What a drilling plan covers: where it can take the burr (before a session) and where a session took it.

:func:`plan_reach` checks a plan against its anatomy: the closest the planned burr
centre path comes to each structure (burr surface to the nearest voxel of the
structure); a critical structure the plan cannot bring within its margin is named,
so a study on a new anatomy says which structures its sessions never approach.

:func:`session_coverage` reads a session's recording: time spent in each plan
region, time with the burr within each structure's margin (critical structures:
``d <= margin``; bone: in contact, ``d <= 0``), the closest approach, the injured
voxels, the structures a session never came near (with the reason when the
plan's region for it was never reached in the session's time), the time drilling
with each structure as the operating structure, and the critical structures a
session came near but never drilled there (the burr in air within the margin).

:func:`structure_bands` and :func:`removed_near` measure the bone a session removed
near each critical structure (the skeletonising): the volume [mm^3] taken from the
bone voxels whose centre lies within the structure's margin of its nearest voxel,
from the world's remaining fraction per voxel before and after the session.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..config import StructureTable
from ..errors import ConfigError
from ..twin.anatomy import Anatomy
from .plan import DrillingPlan

__all__ = ["PlanReach", "SessionCoverage", "plan_reach", "removed_near", "session_coverage", "structure_bands"]


@dataclass(frozen=True)
class PlanReach:
    """How close a plan takes the burr to each structure.

    Attributes:
        closest_m: Structure -> smallest distance [m] from the burr surface on the planned
            path (waypoints) to the structure's nearest voxel centre (0 when the path drills into it).
        unreachable: Critical structures the plan never brings within their margin
            (or that have no region), with the reason.
    """

    closest_m: Mapping[str, float]
    unreachable: Mapping[str, str]


def plan_reach(plan: DrillingPlan, anatomy: Anatomy, burr_radius: float = 1e-3) -> PlanReach:
    """Closest planned approach to each structure of ``anatomy`` (module docstring)."""
    from scipy.spatial import cKDTree

    path = np.concatenate([np.vstack([r.entry[None, :], r.waypoints]) for r in plan.regions])
    # densify the straight moves between waypoints (the burr sweeps the segments)
    step = 0.25e-3
    dense = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        dense.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    pts = np.concatenate(dense)
    closest: dict[str, float] = {}
    unreachable: dict[str, str] = {}
    half = 0.5 * float(anatomy.spacing.min())
    regions = set(plan.names)
    for s in anatomy.structures:
        vox = np.argwhere(anatomy.mask(s.name))
        if vox.shape[0] == 0:
            closest[s.name] = float("inf")
            if s.is_critical:
                unreachable[s.name] = "no voxels in the anatomy"
            continue
        d, _ = cKDTree(anatomy.voxel_to_world(vox.astype(np.float64))).query(pts)
        closest[s.name] = max(0.0, float(d.min()) - burr_radius - half)
        if s.is_critical and s.name not in regions:
            unreachable[s.name] = "the plan has no region for it"
        elif s.is_critical and closest[s.name] > s.margin:
            unreachable[s.name] = (
                f"the planned path comes no closer than {closest[s.name] * 1e3:.2f} mm (margin {s.margin * 1e3:.2f} mm)"
            )
    return PlanReach(closest, unreachable)


@dataclass(frozen=True)
class SessionCoverage:
    """Where one session took the burr (module docstring).

    Attributes:
        duration_s: Recorded time [s].
        region_time_s: Plan region (structure name) -> time spent in it [s].
        near_time_s: Structure -> time with the burr within its margin [s] (bone: in contact).
        closest_m: Structure -> closest distance of the burr [m] (negative: inside).
        injury_voxels: Critical structure -> injured voxels at the end.
        not_approached: Critical structure -> why the session never came within its margin.
        drilled_time_s: Structure -> time in contact with it as the operating structure [s]
            (the ticks its share above the limit is measured over; empty without the
            ``operating`` and ``contact`` columns).
        not_drilled: Critical structure -> why a session that came within its margin
            never drilled with it as the operating structure (the burr only in air there,
            e.g. a region over a structure under less bone than it leaves).
    """

    duration_s: float
    region_time_s: Mapping[str, float]
    near_time_s: Mapping[str, float]
    closest_m: Mapping[str, float]
    injury_voxels: Mapping[str, int]
    not_approached: Mapping[str, str]
    drilled_time_s: Mapping[str, float] = dataclasses.field(default_factory=dict)
    not_drilled: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "duration_s": self.duration_s,
            "region_time_s": dict(self.region_time_s),
            "near_time_s": dict(self.near_time_s),
            "closest_mm": {k: v * 1e3 for k, v in self.closest_m.items()},
            "injury_voxels": dict(self.injury_voxels),
            "not_approached": dict(self.not_approached),
            "drilled_time_s": dict(self.drilled_time_s),
            "not_drilled": dict(self.not_drilled),
        }


def session_coverage(recording: Any, table: StructureTable) -> SessionCoverage:
    """Coverage of a session from its recording (``Recording`` of :func:`forcectl.io.recording.read_recording`)."""
    ticks = recording.ticks
    t = np.asarray(ticks["t"], dtype=np.float64)
    dt = np.diff(t, append=t[-1]) if t.size else t
    duration = float(t[-1] - t[0]) if t.size > 1 else 0.0
    regions = np.asarray(ticks["region"]).astype(str) if "region" in ticks else np.array([""] * t.size)
    plan_names = list((recording.metadata or {}).get("plan", []))
    region_time = {name: float(dt[regions == name].sum()) for name in dict.fromkeys([*plan_names, *regions])}
    near: dict[str, float] = {}
    closest: dict[str, float] = {}
    injury: dict[str, int] = {}
    missing: dict[str, str] = {}
    for s in table:
        col = f"d_{s.name}"
        if col not in ticks:
            continue
        d = np.asarray(ticks[col], dtype=np.float64)
        within = d <= (s.margin if s.is_critical else 0.0)
        near[s.name] = float(dt[within].sum())
        closest[s.name] = float(np.nanmin(d)) if d.size else float("nan")
        if not s.is_critical:
            continue
        inj = f"injury_{s.name}"
        injury[s.name] = int(np.asarray(ticks[inj])[-1]) if inj in ticks and len(ticks) else 0
        if near[s.name] == 0.0:
            if s.name not in region_time:
                missing[s.name] = "the plan has no region for it"
            elif region_time.get(s.name, 0.0) == 0.0:
                missing[s.name] = f"its plan region was not reached in {duration:.0f} s"
            else:
                missing[s.name] = (
                    f"{region_time[s.name]:.1f} s in its region, closest {closest[s.name] * 1e3:.2f} mm "
                    f"(margin {s.margin * 1e3:.2f} mm)"
                )
    drilled, not_drilled = _drilled(ticks, table, dt, near)
    return SessionCoverage(duration, region_time, near, closest, injury, missing, drilled, not_drilled)


def _drilled(
    ticks: Any, table: StructureTable, dt: NDArray[np.float64], near: Mapping[str, float]
) -> tuple[dict[str, float], dict[str, str]]:
    """Time drilling with each structure as the operating structure [s]; why a structure approached was not drilled."""
    if "operating" not in ticks or "contact" not in ticks:
        return {}, {}
    ops = np.asarray(ticks["operating"]).astype(str)
    contact = np.asarray(ticks["contact"]).astype(bool)
    drilled = {s.name: float(dt[contact & (ops == s.name)].sum()) for s in table}
    not_drilled = {
        s.name: f"{near[s.name]:.1f} s within its margin, never in contact there as the operating structure"
        for s in table
        if s.is_critical and near.get(s.name, 0.0) > 0.0 and drilled[s.name] == 0.0
    }
    return drilled, not_drilled


def structure_bands(anatomy: Anatomy) -> dict[str, NDArray[np.int64]]:
    """Critical structure -> flat indices (C order) of the bone voxels within its margin.

    A bone voxel (a structure that is not critical) is in the band of critical
    structure ``s`` when the distance from its centre to the centre of the nearest
    voxel of ``s`` is at most ``s.margin`` (anisotropic spacing honoured). Computed
    once per anatomy (one distance transform per critical structure).
    """
    import edt

    table = anatomy.structures
    bone = np.zeros(anatomy.shape, dtype=bool)
    for s in table:
        if not s.is_critical:
            bone |= anatomy.mask(s.name)
    out: dict[str, NDArray[np.int64]] = {}
    spacing = tuple(float(x) for x in anatomy.spacing)
    for s in table:
        if not s.is_critical:
            continue
        m = np.asarray(anatomy.mask(s.name))
        if not m.any():
            out[s.name] = np.zeros(0, dtype=np.int64)
            continue
        d = edt.edt(np.ascontiguousarray(~m), anisotropy=spacing, black_border=False)
        out[s.name] = np.flatnonzero(bone & (d <= s.margin + 1e-9)).astype(np.int64)
    return out


def removed_near(
    initial: NDArray[np.float64], final: NDArray[np.float64], bands: Mapping[str, NDArray[np.int64]], voxel_m3: float
) -> dict[str, float]:
    """Bone volume [mm^3] removed within each band: ``sum(initial - final) * voxel volume`` over its voxels.

    Args:
        initial: Remaining material fraction per voxel before the session (the anatomy's shape).
        final: The same after the session.
        bands: :func:`structure_bands` of the anatomy.
        voxel_m3: Volume of one voxel [m^3].
    """
    if initial.shape != final.shape:
        raise ConfigError("final", final.shape, f"expected the shape of the initial fractions {initial.shape}")
    a, b = initial.ravel(), final.ravel()
    return {name: float(np.sum(a[idx] - b[idx]) * voxel_m3 * 1e9) for name, idx in bands.items()}
