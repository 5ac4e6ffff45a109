"""What the metrics read: a recording's tick table, validated, and the tick durations.

A source is a :class:`forcectl.io.Recording` (anything with ``.ticks`` and
``.metadata``), a DataFrame with the recording columns, or a path read with
:func:`forcectl.io.read_recording`. The columns used are ``t``, ``force_norm``
(or ``F_T_0..2``), the operating column and ``drill_on``; each is checked and
a bad one raises :class:`~forcectl.errors.RecordingError` naming it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol, TypeAlias

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from .._checks import check_positive
from ..config import StructureTable
from ..errors import ConfigError, RecordingError

__all__ = ["MetricsSource", "OperatingColumn", "tick_durations"]

OperatingColumn = Literal["operating", "operating_true"]
"""The column that defines the operating structure: what the controller believed, or the simulator's truth."""

DATAFRAME_SOURCE = "<DataFrame>"
"""The source name errors and results give a tick table passed as a DataFrame (it has no file name)."""


class _RecordingLike(Protocol):
    """What the metrics need of a recording: a tick table and its metadata."""

    @property
    def ticks(self) -> pd.DataFrame: ...

    @property
    def metadata(self) -> Mapping[str, Any]: ...


MetricsSource: TypeAlias = _RecordingLike | pd.DataFrame | str | Path
"""Anything the metrics read: a Recording, a tick DataFrame, or a recording path."""


def _unpack(source: Any) -> tuple[pd.DataFrame, Mapping[str, Any], str]:
    """Return (ticks, metadata, source name) from a Recording, a DataFrame or a path."""
    if isinstance(source, pd.DataFrame):
        return source, {}, DATAFRAME_SOURCE
    if isinstance(source, (str, Path)):
        from ..io.recording import read_recording  # the recording API; imported lazily (io imports heavy backends)

        rec = read_recording(source)
        return rec.ticks, dict(rec.metadata), str(source)
    ticks = getattr(source, "ticks", None)
    if not isinstance(ticks, pd.DataFrame):
        raise RecordingError(repr(source)[:80], "expected a Recording, a pandas DataFrame of ticks, or a path")
    meta = getattr(source, "metadata", None) or {}
    name = str(getattr(source, "path", None) or meta.get("path", "<recording>"))
    return ticks, dict(meta), name


def tick_durations(t: Any, source: str = DATAFRAME_SOURCE, nominal_dt: float | None = None) -> NDArray[np.float64]:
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


@dataclass(frozen=True)
class PreparedTicks:
    """Validated arrays of one recording, the input of :func:`forcectl.metrics.compute.metrics_of`.

    Attributes:
        name: Source name (file name, or :data:`DATAFRAME_SOURCE`).
        meta: The recording's metadata.
        dt: Per-tick duration [s] (:func:`tick_durations`).
        force: |F_T| per tick [N].
        ops: Operating structure name per tick (object array).
        drilling: True where the tick counts as drilling.
    """

    name: str
    meta: Mapping[str, Any]
    dt: NDArray[np.float64]
    force: NDArray[np.float64]
    ops: NDArray[np.object_]
    drilling: NDArray[np.bool_]


def prepare_ticks(
    source: Any, table: StructureTable, operating_column: str, drilling_only: bool, nominal_dt: float | None
) -> PreparedTicks:
    """Read and validate the columns the metrics need from ``source``.

    Args:
        source: A Recording, a tick DataFrame or the path of a recording.
        table: Structure table naming the operating structures.
        operating_column: ``"operating"`` or ``"operating_true"``.
        drilling_only: Count only ticks with ``drill_on`` (when the column exists).
        nominal_dt: Tick duration [s] for a single-tick source; None takes it
            from the metadata's ``control_rate_hz`` when present.

    Raises:
        ConfigError: ``operating_column`` is neither column.
        RecordingError: a column is missing or malformed (naming the source).
    """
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
    return PreparedTicks(name, meta, dt, force, ops, drilling)
