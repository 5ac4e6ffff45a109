"""Figures of sessions and studies, fit for a paper (matplotlib, Agg backend; PNG, SVG and PDF).

One style for every figure (:data:`STYLE`: fonts, sizes, text kept as text
in SVG/PDF so it can be edited), titles built the same way for ``forcectl
report`` and ``forcectl study`` (``"<figure>: <subject>"``), every axis
labelled with its unit, legends outside the data area (no line crosses an
entry), every shaded band and reference line in a legend, and a caption under
the figure saying what bars, error bars and marks mean.

1. :func:`plot_tip_trajectory`: tool-tip x, y, z [mm] over time, contact spans
   shaded by operating structure;
2. :func:`plot_force_sets`: grouped bars of the contact / high / undesired
   mean forces and of the share of drilling time above the safety limit per
   structure, one bar per condition; structures never drilled in a condition
   are marked "not drilled" (no bar), never drawn as zero;
3. :func:`plot_gain_decay`: |F_T| with U and C, and sigma, around one excursion above U.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from .errors import ConfigError, RecordingError
from .io.atomic import atomic_output
from .metrics import SessionMetrics, pool_metrics
from .metrics.sets import SET_NAMES

__all__ = [
    "EMPTY_SET",
    "NOT_DRILLED",
    "STYLE",
    "find_excursion",
    "plot_force_sets",
    "plot_gain_decay",
    "plot_tip_trajectory",
    "tip_positions",
]

#: matplotlib rcParams of every forcectl figure.
STYLE: Mapping[str, Any] = {
    "font.size": 9,
    "axes.titlesize": 9,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "figure.titlesize": 11,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "svg.fonttype": "none",  # text stays text in SVG (editable, searchable)
    "pdf.fonttype": 42,  # TrueType in PDF (editable in a vector editor)
}
#: The mark of a structure a condition never drilled (no data, not zero).
NOT_DRILLED = "not drilled"
#: The mark of a structure drilled without a tick in that force set (an empty set, not a zero force).
EMPTY_SET = "no tick in set"
_CONDITION_COLOURS = {"without": "#d95f02", "with": "#1b9e77"}
_STRUCTURE_COLOURS = ("#e41a1c", "#984ea3", "#377eb8", "#a6761d", "#ff7f00", "#4daf4a", "#f781bf", "#999999")
_SET_TITLES = {
    "contact": "contact set (|F_T| > C)",
    "high": "high set (|F_T| > λ)",
    "undesired": "undesired set (|F_T| > λ + 0.2 N)",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _figure(plt: Any, *args: Any, **kw: Any) -> tuple[Any, Any]:
    with plt.rc_context(dict(STYLE)):
        return plt.subplots(*args, **kw)


def _title(base: str, subject: str | None, title: str | None) -> str:
    if title is not None:
        return title
    return f"{base}: {subject}" if subject else base


_CAPTION_PT = 7.5  # caption font size [pt]
_CHAR_EM = 0.56  # mean character width of the style's sans-serif font [em], a little above DejaVu Sans' own


def _caption(fig: Any, text: str) -> None:
    """The caption along the figure's bottom, wrapped to the figure's width.

    Wrapped here by character count (paragraph by paragraph) rather than by
    matplotlib's ``wrap=True``, which lays the text out again for every word
    on every save and made a figure's captions cost more than its plots.
    """
    import textwrap

    width_pt = 0.98 * float(fig.get_figwidth()) * 72.0
    columns = max(20, int(width_pt / (_CAPTION_PT * _CHAR_EM)))
    wrapped = "\n".join(textwrap.fill(par, columns) if par else "" for par in text.split("\n"))
    fig.text(0.01, 0.005, wrapped, ha="left", va="bottom", fontsize=_CAPTION_PT, color="#333333")


#: The formats of every figure, with the extra ``savefig`` arguments of each.
_FORMATS: tuple[tuple[str, Mapping[str, Any]], ...] = (("png", {"dpi": 150}), ("svg", {}), ("pdf", {}))


def _save(fig: Any, stem: str | Path) -> list[Path]:
    """Write ``fig`` as ``stem.png``, ``.svg`` and ``.pdf``, all three or none.

    Each file is written to a temporary file beside its target
    (:func:`forcectl.io.atomic.atomic_output`) and the three are renamed only
    when all three are complete, so a save that fails (a full disk, a
    rendering error, an interrupt) leaves the previous figures untouched and
    never a half-written or mismatched set. The figure is closed either way.
    """
    plt = _pyplot()
    stem = Path(stem)
    paths = [stem.with_suffix(f".{fmt}") for fmt, _ in _FORMATS]
    try:
        with contextlib.ExitStack() as stack, plt.rc_context(dict(STYLE)):
            for path, (fmt, extra) in zip(paths, _FORMATS, strict=True):
                tmp = stack.enter_context(atomic_output(path))
                fig.savefig(tmp, format=fmt, bbox_inches="tight", **extra)
    finally:
        plt.close(fig)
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

    Uses recorded tip columns when present (``tip_patient_0..2``, ``tip_0..2``,
    ``tip_x/y/z`` or ``p_tip_0..2``); otherwise forward kinematics of the
    recorded joint positions ``q_<i>`` with ``model`` (a
    :class:`forcectl.admittance.RobotModel`, the bundled REMS-like model when
    omitted), in the robot base frame, or in the patient frame when the
    recording's metadata has ``T_base_from_patient`` (4 x 4, as the simulator writes it).

    Raises:
        RecordingError: Neither tip nor joint columns are present.
    """
    ticks = _ticks(source)
    for names in (
        ["tip_patient_0", "tip_patient_1", "tip_patient_2"],
        ["tip_0", "tip_1", "tip_2"],
        ["tip_x", "tip_y", "tip_z"],
        ["p_tip_0", "p_tip_1", "p_tip_2"],
    ):
        if all(n in ticks.columns for n in names):
            return ticks[names].to_numpy(dtype=np.float64), "patient"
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
    subject: str | None = None,
    structures: Sequence[str] | None = None,
) -> list[Path]:
    """Figure 1: tool-tip x, y, z [mm] over time, contact shaded by operating structure.

    Args:
        source: A Recording or its tick DataFrame.
        stem: Output path without suffix; ``.png``, ``.svg`` and ``.pdf`` are written.
        contact_threshold: C [N]; ticks with |F_T| > C are shaded.
        model: Robot model for forward kinematics when the recording has no tip columns.
        title: Figure title (overrides the standard ``"Tool-tip position: <subject>"``).
        subject: What the figure shows (session name), appended to the standard title.
        structures: Names in colour order (the table order); default: as they appear.

    Returns:
        The PNG, SVG and PDF paths.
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
    fig, axes = _figure(plt, 3, 1, sharex=True, figsize=(9, 6.5))
    contact = force > contact_threshold
    t_end = np.append(t[1:], t[-1] + (t[-1] - t[-2] if len(t) > 1 else 0.0))
    used: set[str] = set()
    for a, b in _runs(contact):
        start = a  # split each contact run into segments of constant operating structure
        for i in range(a + 1, b + 1):
            if i == b or ops[i] != ops[start]:
                name = ops[start] or "contact, no operating structure"
                c = colour.get(ops[start], "#bbbbbb")
                for ax in axes:
                    ax.axvspan(t[start], t_end[i - 1], color=c, alpha=0.25, lw=0, label=None if name in used else name)
                used.add(name)
                start = i
    for ax, k, lab in zip(axes, range(3), "xyz", strict=True):
        ax.plot(t, p[:, k] * 1e3, color="black", lw=1.0, label="tool tip" if k == 0 else None)
        ax.set_ylabel(f"tip {lab} ({frame} frame) [mm]")
    axes[-1].set_xlabel("time [s]")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.0, 0.93), title="shaded: contact on", frameon=False)
    fig.suptitle(_title("Tool-tip position", subject, title))
    _caption(fig, f"Shaded: ticks with |F_T| > C = {contact_threshold:g} N, coloured by the operating structure.")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return _save(fig, stem)


def _bar_stats(ms: Sequence[SessionMetrics], names: Sequence[str], set_name: str) -> tuple[NDArray, NDArray, NDArray]:
    """Mean and standard deviation over sessions of a set's mean force per structure, and the session counts."""
    vals = np.array([[m[n].set(set_name).mean_force_N for m in ms] for n in names], dtype=float).reshape(len(names), -1)
    finite = np.isfinite(vals)
    counts = finite.sum(axis=1)
    with np.errstate(all="ignore"):
        mean = np.where(counts > 0, np.nansum(np.where(finite, vals, 0.0), axis=1) / np.maximum(counts, 1), np.nan)
        std = np.array([row[f].std(ddof=1) if f.sum() > 1 else 0.0 for row, f in zip(vals, finite, strict=True)])
    return mean, std, counts


def _mark_missing(
    ax: Any, xs: NDArray, missing: NDArray[np.bool_], drilled: NDArray[np.bool_], colour: str | None
) -> set[str]:
    marks = set()
    for x, was_drilled in zip(xs[missing], drilled[missing], strict=True):
        text = EMPTY_SET if was_drilled else NOT_DRILLED
        marks.add(text)
        ax.text(x, 0.02, text, rotation=90, ha="center", va="bottom", fontsize=6.5, color=colour or "black",
                transform=ax.get_xaxis_transform())  # fmt: skip
    return marks


def _set_panels(
    axes: Any,
    groups: Mapping[str, Sequence[SessionMetrics]],
    names: Sequence[str],
    labels: Sequence[str],
    x: NDArray,
    width: float,
    drilled: Mapping[str, NDArray[np.bool_]],
) -> set[str]:
    """The first three panels of :func:`plot_force_sets`: mean |F_T| [N] per structure in each set.

    Args:
        axes: The figure's four axes (the first three are drawn).
        groups: Condition label -> sessions' metrics.
        names: Structure names, in bar order.
        labels: Tick labels of the structures.
        x: Centre of each structure's group of bars (axis units).
        width: Width of one bar (axis units).
        drilled: Condition label -> whether each structure has drilling time.

    Returns:
        The marks written instead of missing bars (:data:`NOT_DRILLED`, :data:`EMPTY_SET`).
    """
    marked: set[str] = set()
    for j, set_name in enumerate(SET_NAMES):
        ax = axes[j]
        for g, (label, ms) in enumerate(groups.items()):
            mean, std, counts = _bar_stats(ms, names, set_name)
            xs = x + (g - (len(groups) - 1) / 2) * width
            ok = counts > 0
            c = _CONDITION_COLOURS.get(label)
            ax.bar(xs[ok], mean[ok], width, yerr=std[ok], capsize=2, color=c, label=f"{label} ({len(ms)} sessions)")
            marked |= _mark_missing(ax, xs, ~ok, drilled[label], c)
        ax.set_title(_SET_TITLES.get(set_name, set_name))
        ax.set_ylabel("mean |F_T| [N]")
        ax.set_xlabel("operating structure")
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_ylim(bottom=0.0)
    return marked


def _time_above_panel(
    ax: Any,
    groups: Mapping[str, Sequence[SessionMetrics]],
    names: Sequence[str],
    labels: Sequence[str],
    x: NDArray,
    width: float,
    drilled: Mapping[str, NDArray[np.bool_]],
) -> set[str]:
    """The last panel of :func:`plot_force_sets`: share [%] of drilling time above the safety limit.

    Args:
        ax: The panel's axes.
        groups: Condition label -> sessions' metrics (pooled per condition).
        names: Structure names, in bar order.
        labels: Tick labels of the structures.
        x: Centre of each structure's group of bars (axis units).
        width: Width of one bar (axis units).
        drilled: Condition label -> whether each structure has drilling time.

    Returns:
        The marks written instead of missing bars.
    """
    marked: set[str] = set()
    for g, (label, ms) in enumerate(groups.items()):
        pooled = pool_metrics(ms)
        share = np.array([pooled[n].time_above_limit for n in names]) * 100.0
        xs = x + (g - (len(groups) - 1) / 2) * width
        ok = np.isfinite(share)
        c = _CONDITION_COLOURS.get(label)
        ax.bar(xs[ok], share[ok], width, color=c)
        marked |= _mark_missing(ax, xs, ~ok, drilled[label], c)
    ax.set_title("time above the safety limit")
    ax.set_ylabel("share of drilling time above limit [%]")
    ax.set_xlabel("operating structure")
    finite = [
        v for v in (pool_metrics(ms)[n].time_above_limit for ms in groups.values() for n in names) if math.isfinite(v)
    ]
    top = max(finite, default=0.0) * 100.0
    ax.set_ylim(0, min(100.0, max(5.0, 1.2 * top)))
    ax.set_xticks(x, labels, fontsize=7)
    return marked


def _force_sets_legend_and_caption(fig: Any, axes: Any, n_groups: int, title: str, marked: set[str]) -> None:
    """Legend (conditions and the safety limit), title and caption of :func:`plot_force_sets`.

    Args:
        fig: The figure.
        axes: Its four axes (the legend entries come from the first and third).
        n_groups: Number of conditions.
        title: The figure title.
        marked: The marks written instead of missing bars (each gets its note in the caption).
    """
    h0, l0 = axes[0].get_legend_handles_labels()
    h2, l2 = axes[2].get_legend_handles_labels()
    lim = [h for h, lab in zip(h2, l2, strict=True) if lab.startswith("safety limit")]
    fig.legend(h0 + lim, l0 + [lim[0].get_label()] * len(lim), loc="upper right", ncol=n_groups + 1, frameon=False)
    fig.suptitle(title, x=0.01, ha="left")
    note = ""
    if NOT_DRILLED in marked:
        note += f' "{NOT_DRILLED}": no drilling time on the structure in that condition (no data, not zero).'
    if EMPTY_SET in marked:
        note += f' "{EMPTY_SET}": drilled, but no tick with |F_T| in that set (an empty set, not a zero force).'
    _caption(
        fig,
        "Bars: mean over sessions of each session's mean |F_T| in the set; error bars: ±1 sample standard deviation "
        "over sessions (none for a single session). Right: share of drilling time on the structure with |F_T| above "
        "its safety limit, pooled over sessions." + note,
    )


def plot_force_sets(
    groups: Mapping[str, Sequence[SessionMetrics]],
    stem: str | Path,
    *,
    title: str | None = None,
    subject: str | None = None,
) -> list[Path]:
    """Figure 2: grouped bars per structure, one bar per condition.

    Four panels: mean |F_T| [N] in the contact, high and undesired sets (bar:
    mean over the sessions that have ticks in the set; error bar: one sample
    standard deviation over those sessions), and the share of drilling time
    above the safety limit [%] (pooled over the sessions). A structure with no
    ticks in a set (or no drilling time) under a condition gets the mark
    "not drilled" instead of a bar. The caption says all this under the figure.

    Args:
        groups: Condition label ("without", "with", ...) -> sessions' metrics.
        stem: Output path without suffix.
        title: Figure title (overrides the standard ``"Force metrics per structure: <subject>"``).
        subject: What the figure shows (profile, study), appended to the standard title.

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
    fig, axes = _figure(plt, 1, 4, figsize=(15, 4.6))
    labels = [n.replace("_", "\n") for n in names]
    drilled = {
        label: np.array([any(m[n].drilling_time_s > 0 for m in ms) for n in names]) for label, ms in groups.items()
    }
    marked = _set_panels(axes, groups, names, labels, x, width, drilled)
    limits = [first[n].safety_limit for n in names]
    axes[2].scatter(x, limits, marker="_", s=300, color="black", label="safety limit λ + 0.2 N", zorder=3)
    marked |= _time_above_panel(axes[3], groups, names, labels, x, width, drilled)
    _force_sets_legend_and_caption(
        fig, axes, len(groups), _title("Force metrics per structure", subject, title), marked
    )
    fig.tight_layout(rect=(0, 0.06, 1, 0.93))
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
    subject: str | None = None,
) -> list[Path]:
    """Figure 3: |F_T| with U and C (left axis), and sigma (right axis), around one excursion above U.

    U is drawn as a step line: it is the force threshold λ of the operating
    structure, and the table's fallback λ (the bone value) while there is no
    operating structure (before and after contact); the caption says so.

    Args:
        source: A Recording or its ticks (``t, force_norm, U, sigma``; ``operating`` optional).
        stem: Output path without suffix.
        before_s: Time shown before the excursion starts [s].
        after_s: Time shown after it ends [s].
        excursion: Index range [a, b) to show; by default the excursion with
            the deepest decay (:func:`find_excursion`).
        contact_threshold: C [N], drawn as a reference line.
        title: Figure title (overrides the standard ``"Gain decay above U: <subject>"``).
        subject: What the figure shows (session name), appended to the standard title.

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
    w = (t >= t[a] - before_s) & (t <= t[b - 1] + after_s)
    ops = ticks["operating"].fillna("").astype(str).to_numpy() if "operating" in ticks.columns else np.full(len(t), "")
    fig, ax = _figure(plt, figsize=(9, 4.4))
    ax.plot(t[w], ticks["force_norm"].to_numpy()[w], color="#d95f02", lw=1.2, label="|F_T| (tool-tissue force)")
    ax.step(
        t[w], ticks["U"].to_numpy()[w], where="post", color="#7570b3", lw=1.0, ls="--", label="U (force threshold λ)"
    )
    ax.axhline(contact_threshold, color="grey", lw=0.8, ls=":", label=f"C = {contact_threshold:g} N (contact)")
    ax.axvspan(t[a], t[b - 1], color="#d95f02", alpha=0.12, lw=0, label="|F_T| ≥ U: sigma decays")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.set_ylim(bottom=0.0)
    with plt.rc_context(dict(STYLE)):
        ax2 = ax.twinx()
    ax2.grid(False)
    ax2.plot(t[w], ticks["sigma"].to_numpy()[w], color="#1b9e77", lw=1.5, label="sigma (admittance gain)")
    ax2.set_ylabel("admittance gain sigma [-]")
    ax2.set_ylim(0, max(1.9, float(np.nanmax(ticks["sigma"].to_numpy()[w])) * 1.1))
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    fig.legend(
        h1 + h2, l1 + l2, loc="upper left", bbox_to_anchor=(1.0, 0.9), frameon=False
    )  # outside: no line crosses it
    op = str(ops[a])
    fig.suptitle(_title("Gain decay above U" + (f" on {op.replace('_', ' ')}" if op else ""), subject, title))
    _caption(
        fig,
        "U is λ of the operating structure; while there is no operating structure (no contact, or the tip farther "
        "than the margin from every structure) U is the table's fallback λ, hence its step after contact.",
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    return _save(fig, stem)
