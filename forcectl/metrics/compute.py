"""The metrics of one session (:func:`compute_metrics`) and of a pool of sessions (:func:`pool_metrics`).

See :mod:`forcectl.metrics` for the definitions. The shares are time-weighted
(each tick weighs its duration, :func:`~forcectl.metrics.source.tick_durations`),
and the results carry their sufficient statistics, so pooling is exact: the
pooled share is the total time in the set over the total drilling time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._checks import check_positive
from ..config import StructureTable
from ..errors import ConfigError
from .sets import SessionMetrics, SetMetrics, SetName, StructureMetrics
from .source import MetricsSource, OperatingColumn, PreparedTicks, prepare_ticks

__all__ = ["compute_metrics", "pool_metrics"]


def _set_metrics(
    name: SetName, threshold: float, force: NDArray[np.float64], dt: NDArray[np.float64], drilling_time: float
) -> SetMetrics:
    inside = force > threshold
    n = int(np.count_nonzero(inside))
    return SetMetrics(
        name=name,
        threshold=float(threshold),
        n_ticks=n,
        time_s=float(dt[inside].sum()),
        force_time_Ns=float((force[inside] * dt[inside]).sum()),
        max_force_N=float(force[inside].max()) if n else math.nan,
        drilling_time_s=drilling_time,
    )


def metrics_of(
    p: PreparedTicks, table: StructureTable, c: float, operating_column: str, label: str | None
) -> SessionMetrics:
    """The per-structure metrics of validated ticks (:func:`compute_metrics` after reading its source).

    Args:
        p: The validated ticks (:func:`forcectl.metrics.source.prepare_ticks`).
        table: Structure table (thresholds [N], safety margin [N]).
        c: Contact threshold C [N], > 0.
        operating_column: The column the operating structure came from.
        label: Label of the result (None: the source name).
    """
    results = []
    for s in table:
        on = (p.ops == s.name) & p.drilling
        f, d = p.force[on], p.dt[on]
        drill_time = float(d.sum())
        limit = s.force_threshold + table.safety_margin
        results.append(
            StructureMetrics(
                structure=s.name,
                kind=s.kind,
                force_threshold=s.force_threshold,
                safety_limit=limit,
                n_ticks=int(np.count_nonzero(on)),
                drilling_time_s=drill_time,
                contact=_set_metrics("contact", c, f, d, drill_time),
                high=_set_metrics("high", s.force_threshold, f, d, drill_time),
                undesired=_set_metrics("undesired", limit, f, d, drill_time),
            )
        )
    if label is None:
        label = str(p.meta.get("label") or p.meta.get("surgeon") or Path(p.name).stem)
    return SessionMetrics(
        label=label,
        structures=tuple(results),
        contact_threshold=c,
        operating_column=operating_column,
        sessions=1,
        total_time_s=float(p.dt.sum()),
        drilling_time_s=float(p.dt[p.drilling].sum()),
    )


def compute_metrics(
    source: MetricsSource,
    table: StructureTable | None = None,
    *,
    contact_threshold: float = 0.3,
    operating_column: OperatingColumn = "operating",
    drilling_only: bool = True,
    label: str | None = None,
    nominal_dt: float | None = None,
) -> SessionMetrics:
    """Per-structure force metrics of one session.

    Args:
        source: A :class:`forcectl.io.Recording` (anything with ``.ticks`` and
            ``.metadata``), a DataFrame with the recording columns, or a path
            read with :func:`forcectl.io.read_recording`.
        table: Structures and thresholds (lambda_n, safety margin); the
            paper's table when omitted.
        contact_threshold: C [N]. Default 0.3.
        operating_column: "operating" (what the controller believed) or
            "operating_true" (the simulator's ground truth).
        drilling_only: Count only ticks with ``drill_on`` true (when the column
            exists). Default True.
        label: Name of the session; defaults to the metadata's ``label``,
            ``surgeon`` or the source name.
        nominal_dt: Duration of a lone tick [s] (only used for a one-tick
            recording; defaults to 1 / metadata ``control_rate_hz``).

    Returns:
        The metrics, one :class:`StructureMetrics` per structure of the table.

    Raises:
        RecordingError: A required column is missing, non-finite, names a
            structure outside the table, or ``t`` decreases.
        ConfigError: ``contact_threshold`` is not positive.
    """
    table = table if table is not None else StructureTable.default()
    c = check_positive("contact_threshold", contact_threshold)
    p = prepare_ticks(source, table, operating_column, drilling_only, nominal_dt)
    return metrics_of(p, table, c, operating_column, label)


def _pool_set(sets: Sequence[SetMetrics], drilling_time: float) -> SetMetrics:
    maxima = [m.max_force_N for m in sets if m.n_ticks > 0]
    return SetMetrics(
        name=sets[0].name,
        threshold=sets[0].threshold,
        n_ticks=sum(m.n_ticks for m in sets),
        time_s=float(sum(m.time_s for m in sets)),
        force_time_Ns=float(sum(m.force_time_Ns for m in sets)),
        max_force_N=float(max(maxima)) if maxima else math.nan,
        drilling_time_s=drilling_time,
    )


def pool_metrics(metrics: Iterable[SessionMetrics], label: str = "pooled") -> SessionMetrics:
    """Pool sessions exactly: times and force-time integrals add, maxima take the max.

    The pooled share of a set is its total time over the total drilling time
    on the structure, i.e. the share a single concatenated session would have.

    Raises:
        ConfigError: No sessions, or sessions computed with different tables,
            thresholds or operating columns.
    """
    items = list(metrics)
    if not items:
        raise ConfigError("metrics", [], "nothing to pool")
    first = items[0]
    for m in items[1:]:
        same = m.names == first.names and all(
            a.force_threshold == b.force_threshold and a.safety_limit == b.safety_limit
            for a, b in zip(m.structures, first.structures, strict=True)
        )
        if not same or m.contact_threshold != first.contact_threshold or m.operating_column != first.operating_column:
            raise ConfigError("metrics", m.label, f"computed with a different table or settings than {first.label!r}")
    pooled = []
    for i, s in enumerate(first.structures):
        group = [m.structures[i] for m in items]
        drill = float(sum(g.drilling_time_s for g in group))
        pooled.append(
            StructureMetrics(
                structure=s.structure,
                kind=s.kind,
                force_threshold=s.force_threshold,
                safety_limit=s.safety_limit,
                n_ticks=sum(g.n_ticks for g in group),
                drilling_time_s=drill,
                contact=_pool_set([g.contact for g in group], drill),
                high=_pool_set([g.high for g in group], drill),
                undesired=_pool_set([g.undesired for g in group], drill),
            )
        )
    return SessionMetrics(
        label=label,
        structures=tuple(pooled),
        contact_threshold=first.contact_threshold,
        operating_column=first.operating_column,
        sessions=sum(m.sessions for m in items),
        total_time_s=float(sum(m.total_time_s for m in items)),
        drilling_time_s=float(sum(m.drilling_time_s for m in items)),
    )
