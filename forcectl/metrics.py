r"""Per-structure force metrics of drilling sessions, and thresholds derived from them.

The metrics are those of the situational-aware force control evaluation. For
structure n, take the ticks where n is the operating structure (the recording's
``operating`` column, or ``operating_true`` for the simulator's ground truth)
and the drill is on. With F = |F_T| (the ``force_norm`` column) [N], C the
contact threshold, lambda_n the structure's force threshold and m the table's
safety margin, three nested sets are formed:

- contact: F > C,
- high: F > lambda_n,
- undesired: F > lambda_n + m (above the *safety limit*).

For each set S the metrics are the time-weighted mean force, the maximum
force and the share of drilling time spent in it,

.. math::

    \bar F_S = \frac{\sum_{i \in S} F_i \Delta t_i}{\sum_{i \in S} \Delta t_i}, \qquad
    F^{max}_S = \max_{i \in S} F_i, \qquad
    s_S = \frac{\sum_{i \in S} \Delta t_i}{\sum_{i \in D_n} \Delta t_i},

where D_n is the set of drilling ticks on structure n and Delta t_i the tick's
duration (zero-order hold: ``t[i+1] - t[i]``; the last tick lasts as long as
the one before it), so the shares stay correct when the tick rate varies. The
headline number is s_undesired, the share of drilling time above the safety
limit. An empty set has NaN mean and maximum and a share of 0; a structure
that was never the operating structure has NaN everywhere.

Results carry the sufficient statistics (time and force-time integral per
set), so sessions pool exactly (:func:`pool_metrics`): the pooled share is
total time in the set over total drilling time.

:func:`derive_thresholds` estimates lambda_n as the mean contact force on
each structure over a set of sessions (the published thresholds are the mean
contact forces of two attending surgeons' mastoidectomies).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ._checks import check_positive
from .config import StructureTable
from .errors import ConfigError, RecordingError

__all__ = [
    "SET_NAMES",
    "MetricsSource",
    "SessionMetrics",
    "SetMetrics",
    "StructureMetrics",
    "StructureThreshold",
    "ThresholdEstimate",
    "compute_metrics",
    "derive_thresholds",
    "pool_metrics",
    "tick_durations",
]

SetName = Literal["contact", "high", "undesired"]
SET_NAMES: tuple[SetName, ...] = ("contact", "high", "undesired")
OperatingColumn = Literal["operating", "operating_true"]

_DATAFRAME_SOURCE = "<DataFrame>"


class _RecordingLike(Protocol):
    """What the metrics need of a recording: a tick table and its metadata."""

    @property
    def ticks(self) -> pd.DataFrame: ...

    @property
    def metadata(self) -> Mapping[str, Any]: ...


MetricsSource: TypeAlias = _RecordingLike | pd.DataFrame | str | Path
"""Anything the metrics read: a Recording, a tick DataFrame, or a recording path."""


@dataclass(frozen=True)
class SetMetrics:
    """Metrics of one force set (contact, high or undesired) on one structure.

    Attributes:
        name: "contact", "high" or "undesired".
        threshold: The set's strict lower bound on |F_T| [N].
        n_ticks: Number of ticks in the set.
        time_s: Time spent in the set [s].
        force_time_Ns: Integral of |F_T| over that time [N*s].
        max_force_N: Largest |F_T| in the set [N], NaN when empty.
        drilling_time_s: Drilling time on the structure (the share's denominator) [s].
    """

    name: SetName
    threshold: float
    n_ticks: int
    time_s: float
    force_time_Ns: float
    max_force_N: float
    drilling_time_s: float

    @property
    def mean_force_N(self) -> float:
        """Time-weighted mean |F_T| in the set [N]; NaN when the set is empty."""
        return self.force_time_Ns / self.time_s if self.time_s > 0 else math.nan

    @property
    def time_share(self) -> float:
        """Share of the structure's drilling time spent in the set, in [0, 1]; NaN without drilling time."""
        return self.time_s / self.drilling_time_s if self.drilling_time_s > 0 else math.nan


@dataclass(frozen=True)
class StructureMetrics:
    """Metrics of one structure in one session (or a pool of sessions).

    Attributes:
        structure: Structure name.
        kind: "critical" or "bone".
        force_threshold: lambda_n [N].
        safety_limit: lambda_n + safety margin [N].
        n_ticks: Drilling ticks on the structure.
        drilling_time_s: Drilling time on the structure [s].
        contact: Metrics of F > C.
        high: Metrics of F > lambda_n.
        undesired: Metrics of F > safety limit.
    """

    structure: str
    kind: str
    force_threshold: float
    safety_limit: float
    n_ticks: int
    drilling_time_s: float
    contact: SetMetrics
    high: SetMetrics
    undesired: SetMetrics

    @property
    def time_above_limit(self) -> float:
        """Share of drilling time above the safety limit (the headline metric); NaN when never drilled."""
        return self.undesired.time_share

    @property
    def touched(self) -> bool:
        """True when the structure was the operating structure at least once."""
        return self.n_ticks > 0

    def set(self, name: str) -> SetMetrics:
        """The metrics of set ``name`` ("contact", "high" or "undesired")."""
        if name not in SET_NAMES:
            raise ConfigError("set", name, f"expected one of {list(SET_NAMES)}")
        out: SetMetrics = getattr(self, name)
        return out


@dataclass(frozen=True)
class SessionMetrics:
    """Per-structure metrics of one session, participant or pool.

    Attributes:
        label: Who or what the metrics describe (session, participant, "pooled").
        structures: One entry per structure, in table order.
        contact_threshold: C [N] used.
        operating_column: Column that defined the operating structure.
        sessions: Number of sessions pooled in (1 for a single recording).
        total_time_s: Duration covered by the ticks [s].
        drilling_time_s: Time with the drill on, any structure or none [s].
    """

    label: str
    structures: tuple[StructureMetrics, ...]
    contact_threshold: float
    operating_column: str
    sessions: int = 1
    total_time_s: float = 0.0
    drilling_time_s: float = 0.0
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {s.structure: i for i, s in enumerate(self.structures)})

    @property
    def names(self) -> tuple[str, ...]:
        """Structure names in table order."""
        return tuple(s.structure for s in self.structures)

    def __getitem__(self, name: str) -> StructureMetrics:
        try:
            return self.structures[self._index[name]]
        except KeyError:
            raise ConfigError("structure", name, f"unknown structure; the metrics have {list(self.names)}") from None

    def __iter__(self) -> Any:
        return iter(self.structures)

    def __len__(self) -> int:
        return len(self.structures)

    @property
    def time_above_limit(self) -> dict[str, float]:
        """Share of drilling time above the safety limit, per structure (NaN when never drilled)."""
        return {s.structure: s.time_above_limit for s in self.structures}

    def to_dataframe(self) -> pd.DataFrame:
        """One row per structure and set: mean/max force [N], time [s] and share of drilling time."""
        rows = []
        for s in self.structures:
            for name in SET_NAMES:
                m = s.set(name)
                rows.append(
                    {
                        "label": self.label,
                        "structure": s.structure,
                        "kind": s.kind,
                        "set": name,
                        "threshold_N": m.threshold,
                        "n_ticks": m.n_ticks,
                        "time_s": m.time_s,
                        "drilling_time_s": s.drilling_time_s,
                        "time_share": m.time_share,
                        "mean_force_N": m.mean_force_N,
                        "max_force_N": m.max_force_N,
                    }
                )
        return pd.DataFrame(rows)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested mapping (JSON-friendly apart from NaN): structure -> set -> metric."""
        return {
            "label": self.label,
            "sessions": self.sessions,
            "contact_threshold_N": self.contact_threshold,
            "operating_column": self.operating_column,
            "total_time_s": self.total_time_s,
            "drilling_time_s": self.drilling_time_s,
            "structures": {
                s.structure: {
                    "kind": s.kind,
                    "force_threshold_N": s.force_threshold,
                    "safety_limit_N": s.safety_limit,
                    "n_ticks": s.n_ticks,
                    "drilling_time_s": s.drilling_time_s,
                    "time_above_limit": s.time_above_limit,
                    **{
                        name: {
                            "threshold_N": s.set(name).threshold,
                            "n_ticks": s.set(name).n_ticks,
                            "time_s": s.set(name).time_s,
                            "time_share": s.set(name).time_share,
                            "mean_force_N": s.set(name).mean_force_N,
                            "max_force_N": s.set(name).max_force_N,
                        }
                        for name in SET_NAMES
                    },
                }
                for s in self.structures
            },
        }


# -- input -------------------------------------------------------------------------------------


def _unpack(source: Any) -> tuple[pd.DataFrame, Mapping[str, Any], str]:
    """Return (ticks, metadata, source name) from a Recording, a DataFrame or a path."""
    if isinstance(source, pd.DataFrame):
        return source, {}, _DATAFRAME_SOURCE
    if isinstance(source, (str, Path)):
        from .io.recording import read_recording  # the recording API; imported lazily (io imports heavy backends)

        rec = read_recording(source)
        return rec.ticks, dict(rec.metadata), str(source)
    ticks = getattr(source, "ticks", None)
    if not isinstance(ticks, pd.DataFrame):
        raise RecordingError(repr(source)[:80], "expected a Recording, a pandas DataFrame of ticks, or a path")
    meta = getattr(source, "metadata", None) or {}
    name = str(getattr(source, "path", None) or meta.get("path", "<recording>"))
    return ticks, dict(meta), name


def tick_durations(t: Any, source: str = _DATAFRAME_SOURCE, nominal_dt: float | None = None) -> NDArray[np.float64]:
    """Per-tick durations [s] of the time column ``t`` (zero-order hold).

    ``dt[i] = t[i+1] - t[i]``; the last tick lasts as long as the one before it
    (``nominal_dt`` when there is a single tick). A repeated time stamp gives
    a tick of zero duration (it carries no weight).

    Raises:
        RecordingError: ``t`` is not finite or decreases, or a
            single tick is given without ``nominal_dt``.
    """
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim != 1:
        raise RecordingError(source, f"column t must be 1-D, got shape {arr.shape}")
    n = arr.shape[0]
    if n == 0:
        return np.zeros(0)
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise RecordingError(source, f"column t has a non-finite value at row {bad} ({arr[bad]!r})")
    if n == 1:
        if nominal_dt is None:
            raise RecordingError(source, "a single tick has no duration; pass nominal_dt")
        return np.array([check_positive("nominal_dt", nominal_dt)])
    diff = np.diff(arr)
    if np.any(diff < 0):
        bad = int(np.flatnonzero(diff < 0)[0])
        raise RecordingError(source, f"column t decreases at row {bad + 1} ({arr[bad]!r} -> {arr[bad + 1]!r})")
    return np.append(diff, diff[-1])


def _force_column(ticks: pd.DataFrame, source: str) -> NDArray[np.float64]:
    if "force_norm" in ticks.columns:
        f = ticks["force_norm"].to_numpy(dtype=np.float64)
    elif all(f"F_T_{i}" in ticks.columns for i in range(3)):
        f = np.linalg.norm(ticks[[f"F_T_{i}" for i in range(3)]].to_numpy(dtype=np.float64), axis=1)
    else:
        raise RecordingError(source, "missing column force_norm (and F_T_0..2 to compute it)")
    if not np.all(np.isfinite(f)):
        bad = int(np.flatnonzero(~np.isfinite(f))[0])
        raise RecordingError(source, f"column force_norm has a non-finite value at row {bad} ({f[bad]!r})")
    return f


def _operating_names(ticks: pd.DataFrame, column: str, table: StructureTable, source: str) -> NDArray[np.object_]:
    if column not in ticks.columns:
        raise RecordingError(source, f"missing column {column}")
    ops = ticks[column].fillna("").astype(str).to_numpy(dtype=object)
    unknown = sorted(set(ops.tolist()) - set(table.names) - {""})
    if unknown:
        raise RecordingError(
            source, f"column {column} names structure {unknown[0]!r}, which is not in the table {list(table.names)}"
        )
    return ops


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


@dataclass(frozen=True)
class _Prepared:
    """Validated arrays of one recording (internal)."""

    name: str
    meta: Mapping[str, Any]
    dt: NDArray[np.float64]
    force: NDArray[np.float64]
    ops: NDArray[np.object_]
    drilling: NDArray[np.bool_]


def _prepare(
    source: Any, table: StructureTable, operating_column: str, drilling_only: bool, nominal_dt: float | None
) -> _Prepared:
    if operating_column not in ("operating", "operating_true"):
        raise ConfigError("operating_column", operating_column, "expected 'operating' or 'operating_true'")
    ticks, meta, name = _unpack(source)
    if "t" not in ticks.columns:
        raise RecordingError(name, "missing column t")
    if nominal_dt is None and "control_rate_hz" in meta:
        try:
            nominal_dt = 1.0 / float(meta["control_rate_hz"])
        except (TypeError, ValueError, ZeroDivisionError):
            nominal_dt = None
    dt = tick_durations(ticks["t"].to_numpy(), name, nominal_dt)
    force = _force_column(ticks, name)
    ops = _operating_names(ticks, operating_column, table, name)
    if drilling_only and "drill_on" in ticks.columns:
        drilling = ticks["drill_on"].fillna(False).astype(bool).to_numpy()
    else:
        drilling = np.ones(len(ticks), dtype=bool)
    return _Prepared(name, meta, dt, force, ops, drilling)


def _metrics_of(
    p: _Prepared, table: StructureTable, c: float, operating_column: str, label: str | None
) -> SessionMetrics:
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
    p = _prepare(source, table, operating_column, drilling_only, nominal_dt)
    return _metrics_of(p, table, c, operating_column, label)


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


# -- thresholds from surgeon sessions ---------------------------------------------------------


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
    per_structure: dict[str, list[tuple[float, float, float, int]]] = {n: [] for n in table.names}
    # (time, force-time, force^2-time, ticks) per session with contact
    for rec in recordings:
        p = _prepare(rec, table, operating_column, drilling_only, None)
        m = _metrics_of(p, table, c, operating_column, None)
        labels.append(m.label if p.name == _DATAFRAME_SOURCE else p.name)
        for sm in m.structures:
            if sm.contact.n_ticks == 0:
                continue
            sel = (p.ops == sm.structure) & p.drilling & (p.force > c)
            f2t = float((p.force[sel] ** 2 * p.dt[sel]).sum())
            per_structure[sm.structure].append((sm.contact.time_s, sm.contact.force_time_Ns, f2t, sm.contact.n_ticks))
    if not labels:
        raise ConfigError("recordings", [], "need at least one recording to derive thresholds")
    out = []
    new: dict[str, float] = {}
    for s in table:
        rows = per_structure[s.name]
        if not rows:
            out.append(
                StructureThreshold(
                    s.name, s.force_threshold, s.force_threshold, False, 0, 0, 0.0, math.nan, math.nan, ()
                )
            )
            continue
        means = np.array([ft / t for t, ft, _, _ in rows])
        time = float(sum(r[0] for r in rows))
        mean_all = sum(r[1] for r in rows) / time
        var = max(sum(r[2] for r in rows) / time - mean_all**2, 0.0)
        est = float(means.mean())
        if not est > c:
            raise ConfigError(
                f"thresholds.{s.name}", est, f"derived threshold must exceed the contact threshold C={c} N"
            )
        new[s.name] = est
        out.append(
            StructureThreshold(
                structure=s.name,
                previous_N=s.force_threshold,
                threshold_N=est,
                derived=True,
                n_sessions=len(rows),
                n_ticks=int(sum(r[3] for r in rows)),
                contact_time_s=time,
                session_std_N=float(means.std(ddof=1)) if len(rows) > 1 else math.nan,
                force_std_N=math.sqrt(var),
                session_means_N=tuple(float(x) for x in means),
            )
        )
    return ThresholdEstimate(tuple(out), table.with_thresholds(new), tuple(labels))
