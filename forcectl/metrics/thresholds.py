"""Thresholds from surgeon sessions: lambda_n as the mean contact force on each structure.

The published thresholds are the mean contact forces of two attending
surgeons' mastoidectomies; :func:`derive_thresholds` does the same over any
set of recordings and returns the estimates with their spread and the
structure table that uses them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pandas as pd

from .._checks import check_positive
from ..config import StructureTable
from ..errors import ConfigError
from .compute import metrics_of
from .source import DATAFRAME_SOURCE, MetricsSource, OperatingColumn, prepare_ticks

__all__ = ["StructureThreshold", "ThresholdEstimate", "derive_thresholds"]


@dataclass(frozen=True)
class StructureThreshold:
    """The threshold estimate of one structure.

    Attributes:
        structure: Structure name.
        previous_N: lambda_n of the input table [N].
        threshold_N: The estimate (mean of the per-session mean contact forces)
            [N], or ``previous_N`` when no session touched the structure.
        derived: True when at least one session contributed.
        n_sessions: Sessions with contact on the structure.
        n_ticks: Contact ticks over all sessions.
        contact_time_s: Contact time over all sessions [s].
        session_std_N: Standard deviation of the per-session means [N] (ddof=1;
            NaN with fewer than two sessions).
        force_std_N: Time-weighted standard deviation of |F_T| over all contact
            ticks [N] (NaN without contact).
        session_means_N: The per-session mean contact forces [N].
    """

    structure: str
    previous_N: float
    threshold_N: float
    derived: bool
    n_sessions: int
    n_ticks: int
    contact_time_s: float
    session_std_N: float
    force_std_N: float
    session_means_N: tuple[float, ...]


@dataclass(frozen=True)
class ThresholdEstimate:
    """Thresholds derived from sessions, and the structure table that uses them.

    Attributes:
        structures: One estimate per structure, in table order.
        table: The input table with lambda_n replaced where derived.
        sessions: Labels of the sessions used.
    """

    structures: tuple[StructureThreshold, ...]
    table: StructureTable
    sessions: tuple[str, ...]

    @property
    def thresholds(self) -> dict[str, float]:
        """lambda_n [N] per structure of the new table."""
        return {s.structure: s.threshold_N for s in self.structures}

    def to_dataframe(self) -> pd.DataFrame:
        """One row per structure with the estimate, counts and spread."""
        return pd.DataFrame(
            [
                {
                    "structure": s.structure,
                    "threshold_N": s.threshold_N,
                    "previous_N": s.previous_N,
                    "derived": s.derived,
                    "n_sessions": s.n_sessions,
                    "n_ticks": s.n_ticks,
                    "contact_time_s": s.contact_time_s,
                    "session_std_N": s.session_std_N,
                    "force_std_N": s.force_std_N,
                }
                for s in self.structures
            ]
        )


def derive_thresholds(
    recordings: Iterable[MetricsSource],
    table: StructureTable | None = None,
    *,
    contact_threshold: float = 0.3,
    operating_column: OperatingColumn = "operating",
    drilling_only: bool = True,
) -> ThresholdEstimate:
    r"""Estimate lambda_n as the mean contact force on each structure over sessions.

    For each session k with contact on structure n, the time-weighted mean
    contact force is :math:`\bar F_{n,k}` (ticks with n operating and
    |F_T| > C); the estimate is :math:`\lambda_n = \frac{1}{K_n} \sum_k \bar F_{n,k}`,
    each session weighing the same (as the published thresholds average two
    surgeons). A structure no session touched keeps its previous threshold.

    Args:
        recordings: Recordings, tick DataFrames or paths (see :func:`compute_metrics`).
        table: The table to update (margins, kinds, safety margin are kept);
            the paper's when omitted.
        contact_threshold: C [N]; every derived lambda_n must exceed it.
        operating_column: Column that defines the operating structure.
        drilling_only: Count only ticks with the drill on.

    Raises:
        ConfigError: No recordings, or a derived threshold not above C.
        RecordingError: A recording is unreadable or lacks a column.
    """
    table = table if table is not None else StructureTable.default()
    c = check_positive("contact_threshold", contact_threshold)
    labels: list[str] = []
    per_structure: dict[str, list[_ContactSums]] = {n: [] for n in table.names}
    for rec in recordings:
        label, sums = _session_contact(rec, table, c, operating_column, drilling_only)
        labels.append(label)
        for name, row in sums.items():
            per_structure[name].append(row)
    if not labels:
        raise ConfigError("recordings", [], "need at least one recording to derive thresholds")
    out = [_estimate(s.name, s.force_threshold, per_structure[s.name], c) for s in table]
    new = {e.structure: e.threshold_N for e in out if e.derived}
    return ThresholdEstimate(tuple(out), table.with_thresholds(new), tuple(labels))


class _ContactSums(NamedTuple):
    """One session's contact ticks on one structure: the sums the estimate needs."""

    time_s: float  # contact time [s]
    force_time_Ns: float  # integral of |F_T| over it [N*s]
    force2_time: float  # integral of |F_T|^2 over it [N^2*s]
    n_ticks: int


def _session_contact(
    rec: MetricsSource, table: StructureTable, c: float, operating_column: OperatingColumn, drilling_only: bool
) -> tuple[str, dict[str, _ContactSums]]:
    """The label of one recording and its contact sums per structure with contact."""
    p = prepare_ticks(rec, table, operating_column, drilling_only, None)
    m = metrics_of(p, table, c, operating_column, None)
    sums: dict[str, _ContactSums] = {}
    for sm in m.structures:
        if sm.contact.n_ticks == 0:
            continue
        sel = (p.ops == sm.structure) & p.drilling & (p.force > c)
        f2t = float((p.force[sel] ** 2 * p.dt[sel]).sum())
        sums[sm.structure] = _ContactSums(sm.contact.time_s, sm.contact.force_time_Ns, f2t, sm.contact.n_ticks)
    return (m.label if p.name == DATAFRAME_SOURCE else p.name), sums


def _estimate(name: str, previous: float, rows: list[_ContactSums], c: float) -> StructureThreshold:
    """The threshold of one structure from its sessions' contact sums (the previous one without any).

    Raises:
        ConfigError: The estimate is not above the contact threshold ``c``.
    """
    if not rows:
        return StructureThreshold(name, previous, previous, False, 0, 0, 0.0, math.nan, math.nan, ())
    means = np.array([r.force_time_Ns / r.time_s for r in rows])
    time = float(sum(r.time_s for r in rows))
    mean_all = sum(r.force_time_Ns for r in rows) / time
    var = max(sum(r.force2_time for r in rows) / time - mean_all**2, 0.0)
    est = float(means.mean())
    if not est > c:
        raise ConfigError(f"thresholds.{name}", est, f"derived threshold must exceed the contact threshold C={c} N")
    return StructureThreshold(
        structure=name,
        previous_N=previous,
        threshold_N=est,
        derived=True,
        n_sessions=len(rows),
        n_ticks=int(sum(r.n_ticks for r in rows)),
        contact_time_s=time,
        session_std_N=float(means.std(ddof=1)) if len(rows) > 1 else math.nan,
        force_std_N=math.sqrt(var),
        session_means_N=tuple(float(x) for x in means),
    )
