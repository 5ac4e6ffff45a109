"""Report tables of sessions and studies (pandas tables, rich output), and the figures.

Tables are pandas DataFrames (so they can be saved or compared) with a
:func:`render` helper that prints them with rich. The figures live in
:mod:`forcectl.figures` and are re-exported here: :func:`plot_tip_trajectory`,
:func:`plot_force_sets`, :func:`plot_gain_decay` (PNG, SVG and PDF).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from .figures import find_excursion, plot_force_sets, plot_gain_decay, plot_tip_trajectory, tip_positions
from .metrics import SessionMetrics
from .metrics.sets import SET_NAMES
from .study import StudyResult
from .study.spec import CONDITIONS

__all__ = [
    "find_excursion",
    "force_table",
    "injury_table",
    "plot_force_sets",
    "plot_gain_decay",
    "plot_tip_trajectory",
    "render",
    "session_table",
    "time_above_limit_table",
    "tip_positions",
]


# -- tables ---------------------------------------------------------------------------------------


def time_above_limit_table(result: StudyResult) -> pd.DataFrame:
    """The paper-style table: share of drilling time above the safety limit, without vs with.

    One row per profile and structure with the mean shares over seeds, the
    relative change (with - without) / without, the Wilcoxon p-value and the
    number of pairs.
    """
    rows = []
    for p in result.profiles:
        a = result.summary(p, "without")
        b = result.summary(p, "with")
        rel = result.relative_change(p)
        for n in result.structures:
            t = result.tests[p][n]
            rows.append(
                {
                    "profile": p,
                    "structure": n,
                    "without": a.time_above_limit[n],
                    "with": b.time_above_limit[n],
                    "relative_change": rel[n],
                    "p_value": t.p_value,
                    "n_pairs": t.n_pairs,
                    "note": t.note,
                }
            )
    return pd.DataFrame(rows)


def force_table(result: StudyResult) -> pd.DataFrame:
    """Mean (over sessions) and max force [N] and time share per profile, condition, set and structure."""
    rows = []
    for p in result.profiles:
        for c in CONDITIONS:
            s = result.summary(p, c)
            for set_name in SET_NAMES:
                for n in result.structures:
                    rows.append(
                        {
                            "profile": p,
                            "condition": c,
                            "set": set_name,
                            "structure": n,
                            "mean_force_N": s.mean_force[set_name][n],
                            "mean_force_std_N": s.mean_force_std[set_name][n],
                            "max_force_N": s.max_force[set_name][n],
                            "time_share": s.time_share[set_name][n],
                        }
                    )
    return pd.DataFrame(rows)


def injury_table(result: StudyResult) -> pd.DataFrame:
    """Injured voxels per critical structure: mean and max per session, per profile and condition."""
    rows = []
    for p in result.profiles:
        for c in CONDITIONS:
            s = result.summary(p, c)
            for n, v in s.injury_voxels.items():
                rows.append(
                    {
                        "profile": p,
                        "condition": c,
                        "structure": n,
                        "mean_voxels": v,
                        "max_voxels": s.injury_voxels_max[n],
                    }
                )
    return pd.DataFrame(rows, columns=["profile", "condition", "structure", "mean_voxels", "max_voxels"])


def session_table(metrics: Sequence[SessionMetrics]) -> pd.DataFrame:
    """One row per session and structure: drilling time, share above the limit, mean/max forces."""
    rows = []
    for m in metrics:
        for s in m.structures:
            rows.append(
                {
                    "session": m.label,
                    "structure": s.structure,
                    "drilling_time_s": s.drilling_time_s,
                    "time_above_limit": s.time_above_limit,
                    "contact_mean_N": s.contact.mean_force_N,
                    "high_mean_N": s.high.mean_force_N,
                    "undesired_mean_N": s.undesired.mean_force_N,
                    "max_force_N": s.contact.max_force_N,
                }
            )
    return pd.DataFrame(rows)


def _fmt(v: Any, column: str) -> str:
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return "-"
        if column == "relative_change":
            return f"{v:+.0%}"
        if column.startswith("p_value"):
            return f"{v:.3g}"
        return f"{v:.3f}"
    return str(v)


def render(df: pd.DataFrame, title: str, console: Any = None) -> None:
    """Print ``df`` as a rich table on ``console`` (stdout when omitted); NaN shows as '-'."""
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    console = console if console is not None else Console()
    table = Table(title=escape(title), title_justify="left")
    for col in df.columns:
        table.add_column(escape(str(col)), justify="left" if df[col].dtype == object else "right")
    for row in df.itertuples(index=False):
        table.add_row(*(escape(_fmt(v, str(c))) for v, c in zip(row, df.columns, strict=True)))
    console.print(table)
