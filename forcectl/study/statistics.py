"""The study's statistics: the paired Wilcoxon test and the per-condition summaries over seeds."""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from ..metrics import SessionMetrics, pool_metrics
from ..metrics.sets import SET_NAMES
from .session import SessionOutcome
from .spec import Condition

__all__ = ["ConditionSummary", "PairedTest", "paired_wilcoxon", "summarise"]


@dataclass(frozen=True)
class PairedTest:
    """Wilcoxon signed-rank test of one structure's paired shares.

    Attributes:
        structure: Structure name.
        n_pairs: Seeds where the structure was drilled in both conditions.
        n_nonzero: Pairs with a non-zero difference (those the test uses).
        median_difference: Median of with - without over the pairs (NaN when none).
        statistic: The test statistic (NaN when not computed).
        p_value: Two-sided p-value, NaN when not computable.
        note: Why p is NaN, or "".
    """

    structure: str
    n_pairs: int
    n_nonzero: int
    median_difference: float
    statistic: float
    p_value: float
    note: str = ""


def paired_wilcoxon(
    structure: str, without: Sequence[float], with_: Sequence[float], *, min_pairs: int = 3
) -> PairedTest:
    """Wilcoxon signed-rank test of ``with_ - without`` over the pairs where both are finite.

    Args:
        structure: Structure name (carried in the result).
        without: Per-seed values without assistance.
        with_: Per-seed values with assistance, same seeds in the same order.
        min_pairs: Fewest non-zero differences for which a p-value is reported.

    Raises:
        ConfigError: The sequences differ in length.
    """
    a = np.asarray(without, dtype=np.float64)
    b = np.asarray(with_, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ConfigError("pairs", (a.shape, b.shape), "without and with must be 1-D and of equal length")
    ok = np.isfinite(a) & np.isfinite(b)
    d = b[ok] - a[ok]
    n_pairs = int(d.size)
    nonzero = int(np.count_nonzero(d))
    med = float(np.median(d)) if n_pairs else math.nan
    if n_pairs == 0:
        return PairedTest(structure, 0, 0, med, math.nan, math.nan, "never drilled in both conditions of a pair")
    if nonzero == 0:
        return PairedTest(structure, n_pairs, 0, med, math.nan, math.nan, "all paired differences are zero")
    if nonzero < min_pairs:
        return PairedTest(
            structure, n_pairs, nonzero, med, math.nan, math.nan, f"too few non-zero pairs ({nonzero} < {min_pairs})"
        )
    from scipy.stats import wilcoxon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    return PairedTest(structure, n_pairs, nonzero, med, float(res.statistic), float(res.pvalue))


def _nanmean(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else math.nan


def _nanmax(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.max()) if arr.size else math.nan


def _nanstd(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.std(ddof=1)) if arr.size > 1 else math.nan


@dataclass(frozen=True)
class ConditionSummary:
    """One profile under one condition, summarised over its seeds.

    The per-structure numbers are means over the sessions that drilled the
    structure (the paper's "average proportion of time"), maxima over all
    sessions, and the exact pool of all sessions.

    Attributes:
        profile: Surgeon profile.
        condition: "without" or "with".
        n_sessions: Sessions summarised.
        time_above_limit: Mean share of drilling time above the safety limit.
        time_above_limit_std: Its standard deviation across sessions (ddof=1).
        time_share: set -> structure -> mean share of drilling time in the set.
        mean_force: set -> structure -> mean over sessions of the set's mean force [N].
        mean_force_std: set -> structure -> its standard deviation across sessions [N].
        max_force: set -> structure -> maximum force over all sessions [N].
        drilling_time_s: structure -> mean drilling time on it per session [s].
        sessions_drilled: structure -> number of sessions that drilled it.
        injury_voxels: critical structure -> mean injured voxels per session.
        injury_voxels_max: critical structure -> most injured voxels in a session.
        pooled: Exact pool of the sessions' metrics.
        margin_penetration_mm: critical structure -> mean over sessions of the deepest
            entry into its margin [mm] (twin's view; 0 when never inside).
        margin_penetration_max_mm: critical structure -> the deepest over sessions [mm].
        chatter: "switches_per_s", "hf_share", "hf_rms_mm_s" -> mean over sessions
            (NaN without chatter metrics).
        removed_volume_mm3: mean bone removed per session [mm^3] (NaN when not reported).
    """

    profile: str
    condition: Condition
    n_sessions: int
    time_above_limit: dict[str, float]
    time_above_limit_std: dict[str, float]
    time_share: dict[str, dict[str, float]]
    mean_force: dict[str, dict[str, float]]
    mean_force_std: dict[str, dict[str, float]]
    max_force: dict[str, dict[str, float]]
    drilling_time_s: dict[str, float]
    sessions_drilled: dict[str, int]
    injury_voxels: dict[str, float]
    injury_voxels_max: dict[str, int]
    pooled: SessionMetrics
    margin_penetration_mm: dict[str, float] = field(default_factory=dict)
    margin_penetration_max_mm: dict[str, float] = field(default_factory=dict)
    chatter: dict[str, float] = field(default_factory=dict)
    removed_volume_mm3: float = math.nan


def summarise(outcomes: Sequence[SessionOutcome]) -> ConditionSummary:
    """Summarise the sessions of one profile and condition.

    Raises:
        ConfigError: No outcomes, or outcomes of different profiles/conditions.
    """
    if not outcomes:
        raise ConfigError("outcomes", [], "nothing to summarise")
    first = outcomes[0].spec
    for o in outcomes:
        if (o.spec.profile, o.spec.condition) != (first.profile, first.condition):
            raise ConfigError("outcomes", o.spec.key, f"mixes profile/condition with {first.key}")
    names = outcomes[0].metrics.names
    ms = [o.metrics for o in outcomes]
    share = {n: [m[n].time_above_limit for m in ms] for n in names}
    critical = sorted({k for o in outcomes for k in o.injury_voxels}, key=lambda k: names.index(k) if k in names else 0)
    return ConditionSummary(
        profile=first.profile,
        condition=first.condition,
        n_sessions=len(outcomes),
        time_above_limit={n: _nanmean(share[n]) for n in names},
        time_above_limit_std={n: _nanstd(share[n]) for n in names},
        time_share={s: {n: _nanmean([m[n].set(s).time_share for m in ms]) for n in names} for s in SET_NAMES},
        mean_force={s: {n: _nanmean([m[n].set(s).mean_force_N for m in ms]) for n in names} for s in SET_NAMES},
        mean_force_std={s: {n: _nanstd([m[n].set(s).mean_force_N for m in ms]) for n in names} for s in SET_NAMES},
        max_force={s: {n: _nanmax([m[n].set(s).max_force_N for m in ms]) for n in names} for s in SET_NAMES},
        drilling_time_s={n: float(np.mean([m[n].drilling_time_s for m in ms])) for n in names},
        sessions_drilled={n: sum(1 for m in ms if m[n].touched) for n in names},
        injury_voxels={k: float(np.mean([o.injury_voxels.get(k, 0) for o in outcomes])) for k in critical},
        injury_voxels_max={k: int(max(o.injury_voxels.get(k, 0) for o in outcomes)) for k in critical},
        pooled=pool_metrics(ms, label=f"{first.profile}-{first.condition}"),
        **_fixture_summary(outcomes),
    )


def _fixture_summary(outcomes: Sequence[SessionOutcome]) -> dict[str, Any]:
    """Margin penetration, chatter and removed volume over the sessions (the fixture condition's measures)."""
    pen = sorted({k for o in outcomes for k in o.margin_penetration_m})
    ch = [o.chatter for o in outcomes if o.chatter is not None]
    removed = [sum(o.removed_volume_mm3.values()) for o in outcomes if o.removed_volume_mm3]
    return {
        "margin_penetration_mm": {
            k: _nanmean([o.margin_penetration_m.get(k, math.nan) * 1e3 for o in outcomes]) for k in pen
        },
        "margin_penetration_max_mm": {
            k: _nanmax([o.margin_penetration_m.get(k, math.nan) * 1e3 for o in outcomes]) for k in pen
        },
        "chatter": {
            "switches_per_s": _nanmean([c.switches_per_s for c in ch]),
            "hf_share": _nanmean([c.hf_share for c in ch]),
            "hf_rms_mm_s": _nanmean([c.hf_rms_m_s * 1e3 for c in ch]),
        },
        "removed_volume_mm3": _nanmean(removed) if len(removed) == len(outcomes) else math.nan,
    }
