"""What the view draws, one record per control tick: the fields of a recording row.

The view is fed records (mappings with a recording row's flattened fields:
``t``, ``tip_patient_0..2``, ``F_T_0..2``, ``F_H_0..5``, ``force_norm``,
``sigma``, ``regime``, ``operating``, ``U``, ``fault``, ``drill_on``;
``safety_limit`` when known; ``q_0..`` for the tool's axis). Replay reads them from a recording
(:class:`Timeline`); the live view gets them from the control loop through
:func:`record_from_loop_tick`, so both take the same path through the view.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from ..errors import RecordingError

__all__ = ["Timeline", "record_from_loop_tick"]

#: Added to U when a record has no ``safety_limit`` (the metrics' default safety margin) [N].
DEFAULT_SAFETY_MARGIN_N = 0.2


def _vec(value: Any, n: int) -> list[float]:
    if value is None:
        return [math.nan] * n
    arr = np.asarray(value, dtype=np.float64).ravel()
    return arr[:n].tolist() if arr.size >= n else arr.tolist() + [math.nan] * (n - arr.size)


def record_from_loop_tick(tick: Any) -> dict[str, Any]:
    """The view record of a ``forcectl.loop.LoopTick`` (the recording row's field names).

    Reads the LoopTick fields ``t``, ``tip_patient`` (or ``tip_base`` when
    there is no twin), ``F_T``, ``F_H``, ``force_norm``, ``sigma``, ``regime``,
    ``operating``, ``U``, ``safety_limit``, ``fault`` and ``drill_enabled``.
    """
    rec: dict[str, Any] = {"t": float(tick.t)}
    tip = getattr(tick, "tip_patient", None)
    for i, v in enumerate(_vec(tip if tip is not None else getattr(tick, "tip_base", None), 3)):
        rec[f"tip_patient_{i}"] = v
    for i, v in enumerate(_vec(tick.F_T, 3)):
        rec[f"F_T_{i}"] = v
    for i, v in enumerate(_vec(tick.F_H, 6)):
        rec[f"F_H_{i}"] = v
    q = getattr(tick, "q", None)
    if q is not None:
        for i, v in enumerate(np.asarray(q, dtype=np.float64).ravel().tolist()):
            rec[f"q_{i}"] = v
    fault = getattr(tick, "fault", None)
    rec.update(
        force_norm=float(tick.force_norm),
        sigma=float(tick.sigma),
        regime=str(tick.regime),
        operating=tick.operating or "",
        U=float(tick.U),
        safety_limit=float(getattr(tick, "safety_limit", math.nan)),
        fault="" if fault is None else f"{getattr(fault, 'signal', 'fault')}: {getattr(fault, 'reason', fault)}",
        drill_on=bool(getattr(tick, "drill_enabled", True)),
    )
    return rec


class Timeline:
    """The records of a recording, column by column, for replay.

    Args:
        ticks: The recording's tick table (``t`` required; missing fields are NaN / "").
        source: Name for error messages (the file).

    Raises:
        RecordingError: No ticks, no ``t`` column, or ``t`` decreasing.
    """

    def __init__(self, ticks: pd.DataFrame, source: str = "<recording>"):
        if "t" not in ticks or len(ticks) == 0:
            raise RecordingError(source, "no ticks to show")
        t = ticks["t"].to_numpy(dtype=np.float64)
        if np.any(np.diff(t) < 0):
            raise RecordingError(source, "tick times decrease: not a session recording")
        self.t = t
        n = len(t)

        def num(col: str, default: float = math.nan) -> NDArray[np.float64]:
            return ticks[col].to_numpy(dtype=np.float64) if col in ticks else np.full(n, default)

        def text(col: str) -> list[str]:
            return ticks[col].fillna("").astype(str).tolist() if col in ticks else [""] * n

        tip_cols = next((p for p in ("tip_patient", "tip") if all(f"{p}_{i}" in ticks for i in range(3))), None)
        self.has_tip = tip_cols is not None
        self.tip = np.stack([num(f"{tip_cols}_{i}") for i in range(3)], axis=1) if tip_cols else np.full((n, 3), np.nan)
        self.F_T = np.stack([num(f"F_T_{i}") for i in range(3)], axis=1)
        self.F_H = np.stack([num(f"F_H_{i}") for i in range(6)], axis=1)
        self.force_norm = num("force_norm")
        self.sigma = num("sigma")
        self.U = num("U")
        limit = num("safety_limit")
        self.safety_limit = np.where(np.isfinite(limit), limit, self.U + DEFAULT_SAFETY_MARGIN_N)
        self.drill_on = ticks["drill_on"].to_numpy(dtype=bool) if "drill_on" in ticks else np.ones(n, dtype=bool)
        self.regime = text("regime")
        self.operating = text("operating")
        self.fault = text("fault")
        nq = 0
        while f"q_{nq}" in ticks:
            nq += 1
        self.q = np.stack([num(f"q_{i}") for i in range(nq)], axis=1) if nq else np.zeros((n, 0))

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration_s(self) -> float:
        """Time spanned by the ticks [s]."""
        return float(self.t[-1] - self.t[0])

    def index_at(self, t: float) -> int:
        """Index of the last tick at or before ``t`` [s] (0 before the first)."""
        return max(0, int(np.searchsorted(self.t, t, side="right")) - 1)

    def record(self, i: int) -> dict[str, Any]:
        """The record of tick ``i``."""
        rec: dict[str, Any] = {"t": float(self.t[i])}
        for k in range(3):
            rec[f"tip_patient_{k}"] = float(self.tip[i, k])
            rec[f"F_T_{k}"] = float(self.F_T[i, k])
        for k in range(6):
            rec[f"F_H_{k}"] = float(self.F_H[i, k])
        rec.update(
            force_norm=float(self.force_norm[i]),
            sigma=float(self.sigma[i]),
            regime=self.regime[i],
            operating=self.operating[i],
            U=float(self.U[i]),
            safety_limit=float(self.safety_limit[i]),
            fault=self.fault[i],
            drill_on=bool(self.drill_on[i]),
        )
        for k, v in enumerate(self.q[i].tolist()):
            rec[f"q_{k}"] = v
        return rec


def vector(record: Mapping[str, Any], name: str, n: int = 3) -> NDArray[np.float64]:
    """``name_0 .. name_{n-1}`` of a record as an array (NaN where missing)."""
    return np.array([float(record.get(f"{name}_{i}", math.nan)) for i in range(n)])
