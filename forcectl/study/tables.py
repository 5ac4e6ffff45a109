"""The per-condition tables of a study with more than the paper's two conditions (e.g. ``with+fixtures``).

:func:`condition_table` gives, per profile, critical structure and condition:
the mean share of drilling time above the safety limit, the maximum force,
the margin penetration, the injured voxels, and the paired Wilcoxon p-values
against the reference conditions (``with`` for ``with+fixtures``, ``without``
for ``with``). :func:`chatter_table` gives the chatter metrics and the bone
removed per session for each profile and condition, with the removed volume's
change against the reference and its paired test (the fixtures must not stop
the work: the goal is the attending's volume within 10 % of force control alone).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import pandas as pd

from .statistics import paired_wilcoxon

if TYPE_CHECKING:
    from .result import StudyResult

__all__ = ["chatter_table", "condition_table"]

_REFERENCE = {"with": "without", "with+fixtures": "with"}


def condition_table(result: StudyResult) -> pd.DataFrame:
    """One row per profile, critical structure and condition (columns in people's units: N, mm).

    Columns: ``profile``, ``structure``, ``condition``, ``share_above_limit``
    (mean over seeds), ``change_vs_ref`` ((condition - reference) / reference of
    that share), ``p_share`` (paired test of the share against the reference),
    ``max_force_N`` (over sessions), ``p_max_force``, ``margin_penetration_mm``
    (mean over sessions of the deepest entry into the margin, twin's view),
    ``margin_penetration_max_mm``, ``p_penetration``, ``injury_voxels`` (mean per session).
    """
    rows = []
    for p in result.profiles:
        for st in result.table:
            if not st.is_critical:
                continue
            n = st.name
            for c in result.conditions:
                s = result.summary(p, c)
                ref = _REFERENCE.get(c)
                tests = result.comparisons.get((ref, c), {}).get(p, {}).get(n, {}) if ref else {}
                change = result.relative_change(p, ref, c)[n] if ref else math.nan
                rows.append(
                    {
                        "profile": p,
                        "structure": n,
                        "condition": c,
                        "share_above_limit": s.time_above_limit[n],
                        "change_vs_ref": change,
                        "p_share": tests["share"].p_value if "share" in tests else math.nan,
                        "max_force_N": s.max_force["contact"][n],
                        "p_max_force": tests["max_force"].p_value if "max_force" in tests else math.nan,
                        "margin_penetration_mm": s.margin_penetration_mm.get(n, math.nan),
                        "margin_penetration_max_mm": s.margin_penetration_max_mm.get(n, math.nan),
                        "p_penetration": (
                            tests["margin_penetration"].p_value if "margin_penetration" in tests else math.nan
                        ),
                        "injury_voxels": s.injury_voxels.get(n, math.nan),
                    }
                )
    return pd.DataFrame(rows)


def chatter_table(result: StudyResult) -> pd.DataFrame:
    """One row per profile and condition: regime switches per second, high-frequency share and RMS, bone removed.

    Columns: ``profile``, ``condition``, ``switches_per_s``, ``hf_share``,
    ``hf_rms_mm_s``, ``removed_volume_mm3`` (mean per session), ``removed_change_vs_ref``
    ((condition - reference) / reference of that mean) and ``p_removed`` (paired
    Wilcoxon over the seeds of the per-session volume against the reference);
    NaN where the sessions did not report the volume or there is no reference.
    """
    rows = []
    for p in result.profiles:
        for c in result.conditions:
            s = result.summary(p, c)
            ref = _REFERENCE.get(c)
            change = p_removed = math.nan
            if ref is not None and ref in result.conditions:
                r = result.summary(p, ref).removed_volume_mm3
                change = (s.removed_volume_mm3 - r) / r if r > 0 else math.nan
                p_removed = paired_wilcoxon("bone", _volumes(result, p, ref), _volumes(result, p, c)).p_value
            rows.append(
                {
                    "profile": p,
                    "condition": c,
                    "switches_per_s": s.chatter.get("switches_per_s", math.nan),
                    "hf_share": s.chatter.get("hf_share", math.nan),
                    "hf_rms_mm_s": s.chatter.get("hf_rms_mm_s", math.nan),
                    "removed_volume_mm3": s.removed_volume_mm3,
                    "removed_change_vs_ref": change,
                    "p_removed": p_removed,
                }
            )
    return pd.DataFrame(rows)


def _volumes(result: StudyResult, profile: str, condition: str) -> list[float]:
    """Bone removed per session [mm^3] of one profile and condition, in seed order (NaN when not reported)."""
    out = []
    for seed in result.seeds:
        v = result.outcome(profile, condition, seed).removed_volume_mm3
        out.append(float(sum(v.values())) if v else math.nan)
    return out
