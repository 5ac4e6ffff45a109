"""The force sets of one structure and the results built on them.

For structure n the drilling ticks D_n (n operating, drill on) are split into
three nested sets by the force F = |F_T| [N]: contact (F > C), high
(F > lambda_n) and undesired (F > lambda_n + m, above the *safety limit*).
:class:`SetMetrics` holds one set's sufficient statistics (ticks, time,
force-time integral, maximum), from which its mean force and its share of the
drilling time follow; :class:`StructureMetrics` the three sets of one
structure; :class:`SessionMetrics` every structure of a session or a pool of
sessions. Computed by :mod:`forcectl.metrics.compute`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import pandas as pd

from ..errors import ConfigError

__all__ = ["SET_NAMES", "SessionMetrics", "SetMetrics", "SetName", "StructureMetrics"]

SetName = Literal["contact", "high", "undesired"]
"""The name of a force set."""
SET_NAMES: tuple[SetName, ...] = ("contact", "high", "undesired")
"""The three nested force sets, from the widest (contact) to the narrowest (undesired)."""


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
