"""A study's result: assembled from complete session outcomes, read by profile, condition and seed."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import StructureTable
from ..errors import ConfigError
from .serialise import study_json
from .session import SessionOutcome
from .spec import ALL_CONDITIONS, CONDITIONS, NOMINAL_VARIANT
from .statistics import ConditionSummary, PairedTest, paired_wilcoxon, summarise

__all__ = ["COMPARISONS", "StudyResult", "assemble_study"]

#: Condition pairs (reference, condition) compared with paired tests when both are in a study.
COMPARISONS: tuple[tuple[str, str], ...] = (
    ("without", "with"),
    ("with", "with+fixtures"),
    ("without", "with+fixtures"),
)


def _relative_change(without: float, with_: float) -> float:
    if not (math.isfinite(without) and math.isfinite(with_)) or without == 0:
        return math.nan
    return (with_ - without) / without


@dataclass(frozen=True)
class StudyResult:
    """Everything a study measured.

    Attributes:
        structures: Structure names of the table in use, in table order.
        table: The structure table of the metrics.
        profiles: Profiles in the order run.
        seeds: The seeds (shared by both conditions of a pair).
        duration: Simulated duration per session [s].
        outcomes: Every session's outcome, in spec order (profile, seed, condition).
        summaries: (profile, condition) -> summary.
        tests: profile -> structure -> paired test.
        variant: "nominal" (the published parameters) or the sensitivity variant's label.
        sensitivity: Results of the sensitivity variants (empty unless asked).
        notes: Things a reader must know (serial run, missing parameters, ...).
        wall_time_s: Wall-clock time of the study [s].
        workers: Number of Dask workers used (0 when serial).
        conditions: The conditions run, canonical order (the paper's two by default).
        comparisons: (reference, condition) -> profile -> structure -> measure ->
            paired test, for the pairs of :data:`COMPARISONS` in the study; measures
            "share" (above the safety limit), "max_force" (per session, N) and, for
            critical structures, "margin_penetration" (m).
    """

    structures: tuple[str, ...]
    table: StructureTable
    profiles: tuple[str, ...]
    seeds: tuple[int, ...]
    duration: float
    outcomes: tuple[SessionOutcome, ...]
    summaries: dict[tuple[str, str], ConditionSummary]
    tests: dict[str, dict[str, PairedTest]]
    variant: str = NOMINAL_VARIANT
    sensitivity: tuple[StudyResult, ...] = ()
    notes: tuple[str, ...] = ()
    wall_time_s: float = field(default=0.0, compare=False)
    workers: int = field(default=0, compare=False)
    conditions: tuple[str, ...] = CONDITIONS
    comparisons: dict[tuple[str, str], dict[str, dict[str, dict[str, PairedTest]]]] = field(default_factory=dict)

    def summary(self, profile: str, condition: str) -> ConditionSummary:
        """The summary of one profile under one condition ("without"/"with")."""
        try:
            return self.summaries[(profile, condition)]
        except KeyError:
            raise ConfigError(
                "profile/condition", (profile, condition), f"not in the study; profiles {list(self.profiles)}"
            ) from None

    def relative_change(self, profile: str, reference: str = "without", condition: str = "with") -> dict[str, float]:
        """(condition - reference) / reference of the mean share above the safety limit, per structure."""
        a = self.summary(profile, reference).time_above_limit
        b = self.summary(profile, condition).time_above_limit
        return {n: _relative_change(a[n], b[n]) for n in self.structures}

    def outcome(self, profile: str, condition: str, seed: int) -> SessionOutcome:
        """The outcome of one session."""
        for o in self.outcomes:
            if (o.spec.profile, o.spec.condition, o.spec.seed) == (profile, condition, seed):
                return o
        raise ConfigError("session", (profile, condition, seed), "not in the study")

    def to_json_dict(self) -> dict[str, Any]:
        """Every number of the tables, JSON-ready (NaN becomes None); the layout is :func:`study_json`'s."""
        return study_json(self)

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_json_dict` to ``path`` (strict JSON: NaN is null)."""
        Path(path).write_text(json.dumps(self.to_json_dict(), indent=2, allow_nan=False), encoding="utf-8")


def assemble_study(
    outcomes: Sequence[SessionOutcome],
    table: StructureTable | None = None,
    *,
    min_pairs: int = 3,
    notes: Sequence[str] = (),
    workers: int = 0,
    wall_time_s: float = 0.0,
) -> StudyResult:
    """Summaries and paired tests of a complete set of session outcomes.

    The profiles (in the order first seen), seeds (sorted) and duration are
    taken from the outcomes; every (profile, condition, seed) must be present exactly once.

    Raises:
        ConfigError: No outcomes, a missing or duplicated session, mixed
            variants or durations, or outcomes computed with another table.
    """
    if not outcomes:
        raise ConfigError("outcomes", [], "nothing to assemble")
    table = table if table is not None else StructureTable.default()
    profiles = tuple(dict.fromkeys(o.spec.profile for o in outcomes))
    seeds = tuple(sorted({o.spec.seed for o in outcomes}))
    variants = {o.spec.variant for o in outcomes}
    durations = {o.spec.duration for o in outcomes}
    if len(variants) != 1 or len(durations) != 1:
        raise ConfigError("outcomes", sorted(variants), "mix parameter variants or durations")
    by = _by_session(outcomes, table)
    present = {o.spec.condition for o in outcomes}
    conditions: tuple[str, ...] = tuple(c for c in ALL_CONDITIONS if c in present or c in CONDITIONS)
    _check_complete(by, profiles, conditions, seeds)
    summaries: dict[tuple[str, str], ConditionSummary] = {}
    tests: dict[str, dict[str, PairedTest]] = {}
    for p in profiles:
        for c in conditions:
            summaries[(p, c)] = summarise([by[(p, c, s)] for s in seeds])
        tests[p] = {
            n: paired_wilcoxon(
                n,
                [by[(p, "without", s)].metrics[n].time_above_limit for s in seeds],
                [by[(p, "with", s)].metrics[n].time_above_limit for s in seeds],
                min_pairs=min_pairs,
            )
            for n in table.names
        }
    notes = list(notes)
    faults = sum(o.fault_episodes > 0 for o in outcomes)
    variant = next(iter(variants))
    if faults:
        notes.append(f"{faults} of {len(outcomes)} sessions ({variant}) latched a safety fault")
    ordered = tuple(by[(p, c, s)] for p in profiles for s in seeds for c in conditions)
    comparisons: dict[tuple[str, str], dict[str, dict[str, dict[str, PairedTest]]]] = {
        (a, b): {
            p: _paired(table, [by[(p, a, s)] for s in seeds], [by[(p, b, s)] for s in seeds], min_pairs)
            for p in profiles
        }
        for a, b in COMPARISONS
        if a in conditions and b in conditions
    }
    return StudyResult(
        structures=table.names,
        table=table,
        profiles=profiles,
        seeds=seeds,
        duration=next(iter(durations)),
        outcomes=ordered,
        summaries=summaries,
        tests=tests,
        variant=variant,
        notes=tuple(notes),
        wall_time_s=wall_time_s,
        workers=workers,
        conditions=conditions,
        comparisons=comparisons,
    )


def _by_session(
    outcomes: Sequence[SessionOutcome], table: StructureTable
) -> dict[tuple[str, str, int], SessionOutcome]:
    """The outcomes by (profile, condition, seed); ConfigError for a duplicate or another table's metrics."""
    by: dict[tuple[str, str, int], SessionOutcome] = {}
    for o in outcomes:
        k = (o.spec.profile, o.spec.condition, o.spec.seed)
        if k in by:
            raise ConfigError("outcomes", o.spec.key, "duplicated session")
        if o.metrics.names != table.names:
            raise ConfigError(
                "outcomes", o.spec.key, f"metrics structures {list(o.metrics.names)} differ from the table"
            )
        by[k] = o
    return by


def _check_complete(
    by: Mapping[tuple[str, str, int], SessionOutcome],
    profiles: Sequence[str],
    conditions: Sequence[str],
    seeds: Sequence[int],
) -> None:
    """ConfigError naming the first (profile, condition, seed) without a session."""
    for p in profiles:
        for c in conditions:
            for s in seeds:
                if (p, c, s) not in by:
                    raise ConfigError("outcomes", (p, c, s), "missing session: every seed needs every condition")


def _paired(
    table: StructureTable, ref: Sequence[SessionOutcome], cond: Sequence[SessionOutcome], min_pairs: int
) -> dict[str, dict[str, PairedTest]]:
    """Paired tests per structure of two conditions' sessions (same seeds, same order)."""
    out: dict[str, dict[str, PairedTest]] = {}
    for st in table:
        n = st.name
        tests = {
            "share": paired_wilcoxon(
                n,
                [o.metrics[n].time_above_limit for o in ref],
                [o.metrics[n].time_above_limit for o in cond],
                min_pairs=min_pairs,
            ),
            "max_force": paired_wilcoxon(
                n,
                [o.metrics[n].set("contact").max_force_N for o in ref],
                [o.metrics[n].set("contact").max_force_N for o in cond],
                min_pairs=min_pairs,
            ),
        }
        if st.is_critical:
            tests["margin_penetration"] = paired_wilcoxon(
                n,
                [o.margin_penetration_m.get(n, math.nan) for o in ref],
                [o.margin_penetration_m.get(n, math.nan) for o in cond],
                min_pairs=min_pairs,
            )
        out[n] = tests
    return out
