"""Report tables and figures of sessions and studies (pandas tables, rich output, matplotlib).

Tables are pandas DataFrames (so they can be saved or compared) with a
:func:`render` helper that prints them with rich. Figures use matplotlib's
Agg backend (no display needed) and are written as PNG and SVG:

1. :func:`plot_tip_trajectory`: tool-tip x, y, z over time for one session,
   contact spans shaded and coloured by the operating structure;
2. :func:`plot_force_sets`: grouped bars of the contact / high / undesired
   mean forces and of the share of drilling time above the safety limit per
   structure, one bar per condition (without vs with assistance);
3. :func:`plot_gain_decay`: sigma and |F_T| over time around one excursion
   above U, showing the decay of the gain.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from .errors import ConfigError, RecordingError
from .metrics import SET_NAMES, SessionMetrics, pool_metrics
from .study import CONDITIONS, StudyResult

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

_CONDITION_COLOURS = {"without": "#d95f02", "with": "#1b9e77"}
_STRUCTURE_COLOURS = ("#e41a1c", "#984ea3", "#377eb8", "#a6761d", "#ff7f00", "#4daf4a", "#f781bf", "#999999")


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


# -- figures --------------------------------------------------------------------------------------


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, stem: str | Path) -> list[Path]:
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = [stem.with_suffix(".png"), stem.with_suffix(".svg")]
    fig.savefig(paths[0], dpi=150, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    _pyplot().close(fig)
    return paths


def _ticks(source: Any) -> pd.DataFrame:
    if isinstance(source, pd.DataFrame):
        return source
    ticks = getattr(source, "ticks", None)
    if not isinstance(ticks, pd.DataFrame):
        raise RecordingError(repr(source)[:80], "expected a Recording or a DataFrame of ticks")
    return ticks


def tip_positions(source: Any, model: Any = None) -> tuple[NDArray[np.float64], str]:
    """Tool-tip positions (n, 3) [m] of a recording, and the frame they are in.

    Uses recorded tip columns when present (``tip_0..2``, ``tip_x/y/z`` or
    ``p_tip_0..2``); otherwise forward kinematics of the recorded joint
    positions ``q_<i>`` with ``model`` (a :class:`forcectl.admittance.RobotModel`,
    the bundled REMS-like model when omitted), in the robot base frame, or in
    the patient frame when the recording's metadata has ``T_base_from_patient``
    (4 x 4, as the simulator writes it).

    Raises:
        RecordingError: Neither tip nor joint columns are present.
    """
    ticks = _ticks(source)
    for names, frame in (
        (["tip_0", "tip_1", "tip_2"], "patient"),
        (["tip_x", "tip_y", "tip_z"], "patient"),
        (["p_tip_0", "p_tip_1", "p_tip_2"], "patient"),
    ):
        if all(n in ticks.columns for n in names):
            return ticks[names].to_numpy(dtype=np.float64), frame
    qcols = sorted((c for c in ticks.columns if c.startswith("q_") and c[2:].isdigit()), key=lambda c: int(c[2:]))
    if not qcols:
        raise RecordingError("<recording>", "no tool-tip columns (tip_0..2) and no joint columns (q_<i>)")
    if model is None:
        from .admittance import RobotModel

        model = RobotModel.rems()
    q = ticks[qcols].to_numpy(dtype=np.float64)
    p_base = np.array([model.tool_pose(qi)[0] for qi in q]).reshape(-1, 3)
    meta = getattr(source, "metadata", None) or {}
    T = meta.get("T_base_from_patient") if isinstance(meta, Mapping) else None
    if T is not None:
        T = np.asarray(T, dtype=np.float64)
        if T.shape == (4, 4) and np.all(np.isfinite(T)):
            # p_base = R p_patient + t  =>  p_patient = R^T (p_base - t)
            return (p_base - T[:3, 3]) @ T[:3, :3], "patient"
    return p_base, "robot base"


def _runs(mask: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Half-open index ranges [a, b) where ``mask`` is true."""
    if mask.size == 0:
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def plot_tip_trajectory(
    source: Any,
    stem: str | Path,
    *,
    contact_threshold: float = 0.3,
    model: Any = None,
    title: str | None = None,
    structures: Sequence[str] | None = None,
) -> list[Path]:
    """Figure 1: tool-tip x, y, z [mm] over time, contact shaded by operating structure.

    Args:
        source: A Recording or its tick DataFrame.
        stem: Output path without suffix; ``.png`` and ``.svg`` are written.
        contact_threshold: C [N]; ticks with |F_T| > C are shaded.
        model: Robot model for forward kinematics when the recording has no tip columns.
        title: Figure title.
        structures: Names in colour order (the table order); default: as they appear.

    Returns:
        The PNG and SVG paths.
    """
    plt = _pyplot()
    ticks = _ticks(source)
    if len(ticks) == 0:
        raise RecordingError("<recording>", "no ticks to plot")
    t = ticks["t"].to_numpy(dtype=np.float64)
    p, frame = tip_positions(source, model)
    force = ticks["force_norm"].to_numpy(dtype=np.float64) if "force_norm" in ticks else np.zeros(len(t))
    ops = ticks["operating"].fillna("").astype(str).to_numpy() if "operating" in ticks else np.full(len(t), "")
    names = list(structures) if structures is not None else sorted({o for o in ops if o}, key=list(ops).index)
    colour = {n: _STRUCTURE_COLOURS[i % len(_STRUCTURE_COLOURS)] for i, n in enumerate(names)}
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 6.5))
    contact = force > contact_threshold
    t_end = np.append(t[1:], t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    used: set[str] = set()
    for a, b in _runs(contact):
        # split each contact run into segments of constant operating structure
        start = a
        for i in range(a + 1, b + 1):
            if i == b or ops[i] != ops[start]:
                name = ops[start] or "contact (no structure)"
                c = colour.get(ops[start], "#bbbbbb")
                for ax in axes:
                    ax.axvspan(t[start], t_end[i - 1], color=c, alpha=0.25, lw=0, label=None if name in used else name)
                used.add(name)
                start = i
    for ax, k, lab in zip(axes, range(3), "xyz", strict=True):
        ax.plot(t, p[:, k] * 1e3, color="black", lw=1.0)
        ax.set_ylabel(f"{lab} [mm]")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(handles, labels, loc="upper right", fontsize=7, title="contact on", title_fontsize=7)
    fig.suptitle(title or f"Tool-tip position ({frame} frame), contact shaded by operating structure")
    fig.tight_layout()
    return _save(fig, stem)


def plot_force_sets(
    groups: Mapping[str, Sequence[SessionMetrics]],
    stem: str | Path,
    *,
    title: str | None = None,
) -> list[Path]:
    """Figure 2: grouped bars per structure, one bar per condition.

    Four panels: mean force [N] in the contact, high and undesired sets (mean
    over sessions, error bar one standard deviation), and the share of drilling
    time above the safety limit (pooled over the sessions).

    Args:
        groups: Condition label ("without", "with", ...) -> sessions' metrics.
        stem: Output path without suffix.
        title: Figure title.

    Raises:
        ConfigError: No groups, or a group without sessions.
    """
    if not groups:
        raise ConfigError("groups", {}, "need at least one condition to plot")
    for k, v in groups.items():
        if not v:
            raise ConfigError(f"groups[{k}]", [], "no sessions")
    plt = _pyplot()
    first = next(iter(groups.values()))[0]
    names = list(first.names)
    x = np.arange(len(names))
    width = 0.8 / len(groups)
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.2))
    for j, set_name in enumerate(SET_NAMES):
        ax = axes[j]
        for g, (label, ms) in enumerate(groups.items()):
            vals = np.array([[m[n].set(set_name).mean_force_N for m in ms] for n in names])
            with np.errstate(all="ignore"):
                finite = np.isfinite(vals)
                mean = np.array([row[f].mean() if f.any() else np.nan for row, f in zip(vals, finite, strict=True)])
                std = np.array([row[f].std() if f.sum() > 1 else 0.0 for row, f in zip(vals, finite, strict=True)])
            ax.bar(
                x + (g - (len(groups) - 1) / 2) * width,
                np.nan_to_num(mean),
                width,
                yerr=std,
                capsize=2,
                color=_CONDITION_COLOURS.get(label),
                label=label,
            )
        ax.set_title(f"{set_name}: mean |F_T|")
        ax.set_ylabel("force [N]")
        ax.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=7)
        ax.grid(axis="y", alpha=0.3)
    limits = [first[n].safety_limit for n in names]
    axes[2].scatter(x, limits, marker="_", s=300, color="black", label="safety limit", zorder=3)
    ax = axes[3]
    for g, (label, ms) in enumerate(groups.items()):
        pooled = pool_metrics(ms)
        share = np.array([pooled[n].time_above_limit for n in names])
        ax.bar(
            x + (g - (len(groups) - 1) / 2) * width,
            np.nan_to_num(share),
            width,
            color=_CONDITION_COLOURS.get(label),
            label=label,
        )
    ax.set_title("share of drilling time above safety limit")
    top = max(
        (pool_metrics(ms)[n].time_above_limit for ms in groups.values() for n in names),
        key=lambda v: v if math.isfinite(v) else 0.0,
    )
    ax.set_ylim(0, min(1.0, max(0.05, 1.2 * top if math.isfinite(top) else 0.05)))
    ax.set_xticks(x, [n.replace("_", "\n") for n in names], fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    h0, l0 = axes[0].get_legend_handles_labels()
    h2, l2 = axes[2].get_legend_handles_labels()
    fig.legend(h0 + h2[:1], l0 + l2[:1], loc="upper right", ncol=len(groups) + 1, fontsize=8, frameon=False)
    fig.suptitle(title or "Force metrics per structure", x=0.02, ha="left")
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(fig, stem)


def find_excursion(source: Any, *, min_duration_s: float = 0.0) -> tuple[int, int] | None:
    """Index range [a, b) of the run of ticks with |F_T| >= U where the gain decays most.

    The decay exponent of the schedule inside a run starting at t0 is
    (|F_T| - U) * (t - t0) (times eta); the run with the largest exponent is
    the one whose decay is most visible. Needs the ``t``, ``force_norm`` and
    ``U`` columns. Returns None when the force never reached U for at least
    ``min_duration_s``.

    Raises:
        RecordingError: The columns are missing.
    """
    ticks = _ticks(source)
    for col in ("t", "force_norm", "U"):
        if col not in ticks.columns:
            raise RecordingError("<recording>", f"missing column {col}")
    f = ticks["force_norm"].to_numpy(dtype=np.float64)
    u = ticks["U"].to_numpy(dtype=np.float64)
    t = ticks["t"].to_numpy(dtype=np.float64)
    best: tuple[int, int] | None = None
    best_exponent = -1.0
    for a, b in _runs(f >= u):
        if t[b - 1] - t[a] < min_duration_s:
            continue
        exponent = float(np.max((f[a:b] - u[a:b]) * (t[a:b] - t[a])))
        if exponent > best_exponent:
            best, best_exponent = (a, b), exponent
    return best


def plot_gain_decay(
    source: Any,
    stem: str | Path,
    *,
    before_s: float = 0.3,
    after_s: float = 0.7,
    excursion: tuple[int, int] | None = None,
    contact_threshold: float = 0.3,
    title: str | None = None,
) -> list[Path]:
    """Figure 3: |F_T| with U and C, and sigma, around one excursion above U.

    Args:
        source: A Recording or its ticks (``t, force_norm, U, sigma``).
        stem: Output path without suffix.
        before_s: Time shown before the excursion starts [s].
        after_s: Time shown after it ends [s].
        excursion: Index range [a, b) to show; by default the excursion with
            the deepest decay (:func:`find_excursion`).
        contact_threshold: C [N], drawn as a reference line.
        title: Figure title.

    Raises:
        RecordingError: Missing columns, or no excursion above U in the recording.
    """
    ticks = _ticks(source)
    if "sigma" not in ticks.columns:
        raise RecordingError("<recording>", "missing column sigma")
    exc = excursion if excursion is not None else find_excursion(ticks)
    if exc is None:
        raise RecordingError("<recording>", "|F_T| never reached U: no excursion to plot")
    plt = _pyplot()
    t = ticks["t"].to_numpy(dtype=np.float64)
    a, b = exc
    lo, hi = t[a] - before_s, t[b - 1] + after_s
    w = (t >= lo) & (t <= hi)
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t[w], ticks["force_norm"].to_numpy()[w], color="#d95f02", lw=1.2, label="|F_T|")
    ax.plot(t[w], ticks["U"].to_numpy()[w], color="#d95f02", lw=0.8, ls="--", label="U (force threshold)")
    ax.axhline(contact_threshold, color="grey", lw=0.8, ls=":", label="C (contact)")
    ax.axvspan(t[a], t[b - 1], color="#d95f02", alpha=0.1, lw=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(t[w], ticks["sigma"].to_numpy()[w], color="#1b9e77", lw=1.5, label="sigma")
    ax2.set_ylabel("admittance gain sigma")
    ax2.set_ylim(0, max(1.9, float(np.nanmax(ticks["sigma"].to_numpy()[w])) * 1.1))
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    op = ""
    if "operating" in ticks.columns:
        op = str(ticks["operating"].fillna("").astype(str).iloc[a])
    fig.suptitle(title or f"Gain decay during an excursion above U{' on ' + op if op else ''}")
    fig.tight_layout()
    return _save(fig, stem)
