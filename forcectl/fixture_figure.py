"""The figure of one excursion towards a critical structure, with and without the virtual fixtures.

Two recordings of the same seed, surgeon and anatomy (the study's ``with`` and
``with+fixtures`` sessions) are cut around a moment of the session without
fixtures (its closest approach to a critical structure, or its largest force
above a critical structure's safety limit), and drawn one above the other:
the twin's distance from the burr surface to that structure [mm] (with the
fixture's safety and activation distances), and the tool-tissue force |F_T| [N]
with the structure's safety limit.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from .config import StructureTable
from .errors import ConfigError, RecordingError
from .io.atomic import atomic_output

__all__ = ["closest_approach", "peak_excess_force", "plot_fixture_excursion"]


def closest_approach(ticks: Any, table: StructureTable) -> tuple[str, int]:
    """The critical structure the burr came closest to and the tick index of that moment."""
    best = (np.inf, "", -1)
    for s in table:
        col = f"d_{s.name}"
        if not s.is_critical or col not in ticks.columns:
            continue
        d = ticks[col].to_numpy(dtype=np.float64)
        if np.isfinite(d).any():
            i = int(np.nanargmin(d))
            if d[i] < best[0]:
                best = (float(d[i]), s.name, i)
    if best[2] < 0:
        raise RecordingError("<recording>", "no critical-structure distance columns (d_<structure>)")
    return best[1], best[2]


def peak_excess_force(ticks: Any, table: StructureTable) -> tuple[str, int]:
    """The critical structure and tick where the force exceeded that structure's safety limit the most.

    Only ticks with a critical structure as the operating structure (the
    ``operating`` column) count: the excursion above the limit near a structure.
    """
    if "operating" not in ticks.columns or "force_norm" not in ticks.columns:
        raise RecordingError("<recording>", "no operating or force_norm column")
    op = ticks["operating"].astype(str).to_numpy()
    force = ticks["force_norm"].to_numpy(dtype=np.float64)
    excess = np.full(force.shape, -np.inf)
    for s in table:
        if s.is_critical:
            m = op == s.name
            excess[m] = force[m] - table.safety_limit(s.name)
    if not np.isfinite(excess).any():
        raise RecordingError("<recording>", "no tick with a critical structure as the operating structure")
    i = int(np.argmax(excess))
    return str(op[i]), i


def plot_fixture_excursion(
    without_fixtures: Any,
    with_fixtures: Any,
    out_stem: str | Path,
    *,
    table: StructureTable | None = None,
    window_s: float = 1.5,
    title: str = "",
    moment: str = "closest",
) -> list[Path]:
    """Draw the excursion (PNG and SVG at ``out_stem``); returns the paths.

    Both files are written beside their targets and renamed only when both are
    complete (:func:`forcectl.io.atomic.atomic_output`, as every figure of
    :mod:`forcectl.figures`): a save that fails leaves the previous figures as
    they were, never a half-written or mismatched pair.

    Args:
        without_fixtures: Recording (``read_recording``) of the session without fixtures.
        with_fixtures: Recording of the same session with them.
        out_stem: Output path without suffix.
        table: Structure table (fixture distances, safety limits); default the paper's.
        window_s: Half-width of the time window around the moment [s].
        title: Figure title.
        moment: ``"closest"``: the session without fixtures' closest approach to a
            critical structure (:func:`closest_approach`); ``"force"``: its largest
            force above a critical structure's safety limit (:func:`peak_excess_force`).
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    table = table if table is not None else StructureTable.default()
    a, b = without_fixtures.ticks, with_fixtures.ticks
    moments = {"closest": closest_approach, "force": peak_excess_force}
    if moment not in moments:
        raise ConfigError("moment", moment, f"expected one of {sorted(moments)}")
    name, i = moments[moment](a, table)
    st = table[name]
    t0 = float(a["t"].iloc[i])
    fig, (ax_d, ax_f) = plt.subplots(2, 1, figsize=(7.5, 5.2), sharex=True)
    for ticks, label, style in ((a, "force control alone", "-"), (b, "with virtual fixtures", "-")):
        m = (ticks["t"] >= t0 - window_s) & (ticks["t"] <= t0 + window_s)
        t = ticks["t"][m].to_numpy() - t0
        ax_d.plot(t, ticks[f"d_{name}"][m].to_numpy() * 1e3, style, label=label, lw=1.4)
        ax_f.plot(t, ticks["force_norm"][m].to_numpy(), style, label=label, lw=1.0)
    ax_d.axhline(st.fixture_safety_distance * 1e3, color="k", ls="--", lw=0.8, label="safety distance")
    ax_d.axhline(st.fixture_activation_distance * 1e3, color="0.5", ls=":", lw=0.8, label="activation distance")
    ax_d.set_ylabel(f"distance to {name} [mm]")
    ax_d.legend(fontsize=8, loc="upper right")
    ax_f.axhline(table.safety_limit(name), color="r", ls="--", lw=0.8, label="safety limit")
    ax_f.set_ylabel("|F_T| [N]")
    what = "closest approach" if moment == "closest" else "largest force above the limit"
    ax_f.set_xlabel(f"time from the {what} without fixtures (t = {t0:.2f} s) [s]")
    ax_f.legend(fontsize=8, loc="upper right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    stem = Path(out_stem)
    paths = [stem.with_suffix(suffix) for suffix in (".png", ".svg")]
    try:
        with contextlib.ExitStack() as stack:
            for p in paths:
                tmp = stack.enter_context(atomic_output(p))
                fig.savefig(tmp, format=p.suffix[1:], dpi=130)
    finally:
        plt.close(fig)
    return paths
