"""The study as strict JSON: every number of the tables, NaN as null."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .result import StudyResult
    from .session import SessionOutcome

__all__ = ["json_safe", "study_json"]


def json_safe(x: Any) -> Any:
    """Convert nested mappings/sequences of numpy or Python scalars to strict-JSON values (NaN -> None)."""
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def study_json(result: StudyResult) -> dict[str, Any]:
    """Every number of a study's tables, JSON-ready (NaN becomes None).

    Layout: ``{"profiles": {P: {"without": {...}, "with": {...}, ["with+fixtures": {...}],
    "p_value": {S: p}, "relative_change": {S: r}, "tests": {...}, "comparisons": {...}}},
    "structures": [...], "conditions": [...], ...}``; sensitivity variants under ``"sensitivity"``.

    Args:
        result: The study.
    """
    out: dict[str, Any] = {
        "variant": result.variant,
        "structures": list(result.structures),
        "conditions": list(result.conditions),
        "safety_limits_N": {s.name: s.force_threshold + result.table.safety_margin for s in result.table},
        "seeds": list(result.seeds),
        "duration_s": result.duration,
        "profiles": {p: _profile_json(result, p) for p in result.profiles},
        "notes": list(result.notes),
        "wall_time_s": result.wall_time_s,
        "workers": result.workers,
        "sessions": [_session_json(o) for o in result.outcomes],
    }
    if result.sensitivity:
        out["sensitivity"] = [r.to_json_dict() for r in result.sensitivity]
    return json_safe(out)


def _profile_json(result: StudyResult, p: str) -> dict[str, Any]:
    """One profile: each condition's summary, the tests against the reference and the comparisons."""
    entry: dict[str, Any] = {c: _condition_json(result, p, c) for c in result.conditions}
    entry["p_value"] = {n: t.p_value for n, t in result.tests[p].items()}
    entry["relative_change"] = result.relative_change(p)
    entry["tests"] = {n: _test_dict(t) for n, t in result.tests[p].items()}
    entry["comparisons"] = {
        f"{a} -> {b}": {
            n: {m: _test_dict(t) for m, t in per.items()} for n, per in result.comparisons[(a, b)][p].items()
        }
        for a, b in result.comparisons
    }
    if "with+fixtures" in result.conditions:
        entry["relative_change_fixtures"] = result.relative_change(p, "with", "with+fixtures")
    return entry


def _condition_json(result: StudyResult, p: str, c: str) -> dict[str, Any]:
    """The summary of profile ``p`` under condition ``c`` (and each seed's share above the limit)."""
    s = result.summary(p, c)
    return {
        "n_sessions": s.n_sessions,
        "time_above_limit": s.time_above_limit,
        "time_above_limit_std": s.time_above_limit_std,
        "time_share": s.time_share,
        "mean_force_N": s.mean_force,
        "mean_force_std_N": s.mean_force_std,
        "max_force_N": s.max_force,
        "drilling_time_s": s.drilling_time_s,
        "sessions_drilled": s.sessions_drilled,
        "injury_voxels": s.injury_voxels,
        "injury_voxels_max": s.injury_voxels_max,
        "pooled_time_above_limit": s.pooled.time_above_limit,
        "per_seed_time_above_limit": {
            n: [result.outcome(p, c, seed).metrics[n].time_above_limit for seed in result.seeds]
            for n in result.structures
        },
        "margin_penetration_mm": s.margin_penetration_mm,
        "margin_penetration_max_mm": s.margin_penetration_max_mm,
        "chatter": s.chatter,
        "removed_volume_mm3": s.removed_volume_mm3,
    }


def _session_json(o: SessionOutcome) -> dict[str, Any]:
    """One session's outcome: its spec, recording, faults, wall time, share above the limit, injury and removed volumes."""
    return {
        "key": o.spec.key,
        "profile": o.spec.profile,
        "condition": o.spec.condition,
        "seed": o.spec.seed,
        "recording": o.recording,
        "fault_ticks": o.fault_ticks,
        "fault_episodes": o.fault_episodes,
        "wall_time_s": o.wall_time_s,
        "time_above_limit": {n: o.metrics[n].time_above_limit for n in o.metrics.names},
        "injury_voxels": dict(o.injury_voxels),
        "removed_volume_mm3": dict(o.removed_volume_mm3),
        "removed_near_mm3": dict(o.removed_near_mm3),
    }


def _test_dict(t: Any) -> dict[str, Any]:
    return {
        "n_pairs": t.n_pairs,
        "n_nonzero": t.n_nonzero,
        "median_difference": t.median_difference,
        "statistic": t.statistic,
        "p_value": t.p_value,
        "note": t.note,
    }
