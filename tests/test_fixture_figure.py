"""The excursion figure: closest approach found from the distance columns, both files written."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, RecordingError
from forcectl.fixture_figure import closest_approach, peak_excess_force, plot_fixture_excursion

TABLE = StructureTable.default()


def rec(depth_mm: float) -> SimpleNamespace:
    t = np.arange(2000) * 0.002
    d = {f"d_{s.name}": np.full(t.size, 2e-3) for s in TABLE}
    d["d_tegmen"] = (1.5 - (1.5 - depth_mm) * np.exp(-(((t - 2.0) / 0.3) ** 2))) * 1e-3
    return SimpleNamespace(ticks=pd.DataFrame({"t": t, "force_norm": 0.5 + 0.0 * t, **d}))


def test_closest_approach_and_figure(tmp_path):
    a, b = rec(0.1), rec(0.3)
    name, i = closest_approach(a.ticks, TABLE)
    assert name == "tegmen" and a.ticks.t.iloc[i] == pytest.approx(2.0)
    paths = plot_fixture_excursion(a, b, tmp_path / "fig", title="t")
    assert [p.suffix for p in paths] == [".png", ".svg"] and all(p.stat().st_size > 1000 for p in paths)


def test_no_distance_columns_is_a_recording_error():
    with pytest.raises(RecordingError):
        closest_approach(pd.DataFrame({"t": [0.0, 0.1]}), TABLE)


def test_failed_save_leaves_the_previous_figures(tmp_path, monkeypatch):
    """Both files or neither: an SVG that fails to render keeps the old PNG and SVG, and no partial file."""
    import matplotlib.figure

    a, b = rec(0.1), rec(0.3)
    paths = plot_fixture_excursion(a, b, tmp_path / "fig")
    before = {p: p.read_bytes() for p in paths}
    real = matplotlib.figure.Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        if kwargs.get("format") == "svg":
            raise OSError(28, "No space left on device")
        return real(self, fname, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    with pytest.raises(OSError):
        plot_fixture_excursion(rec(0.5), b, tmp_path / "fig", title="new")
    assert {p: p.read_bytes() for p in paths} == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["fig.png", "fig.svg"]


def test_peak_excess_force_counts_critical_operating_ticks_only(tmp_path):
    a = rec(0.1)
    t = a.ticks
    op = np.where(t.t < 1.0, "cortical_bone", np.where(t.t < 3.0, "tegmen", "facial_nerve"))
    force = np.where(t.t < 1.0, 5.0, 0.5)  # the largest force is on bone: not an excursion near a structure
    force[(t.t > 2.5).to_numpy() & (t.t < 2.51).to_numpy()] = 1.4  # tegmen: 0.4 N above its 1 N limit
    force[(t.t > 3.5).to_numpy() & (t.t < 3.51).to_numpy()] = 1.3
    t = t.assign(operating=op, force_norm=force)
    name, i = peak_excess_force(t, TABLE)
    assert name == "tegmen" and 2.5 < t.t.iloc[i] < 2.51
    paths = plot_fixture_excursion(SimpleNamespace(ticks=t), rec(0.3), tmp_path / "f", moment="force")
    assert all(p.stat().st_size > 1000 for p in paths)
    with pytest.raises(ConfigError, match="moment"):
        plot_fixture_excursion(SimpleNamespace(ticks=t), rec(0.3), tmp_path / "g", moment="nearest")
    assert not list(tmp_path.glob("g*"))
    with pytest.raises(RecordingError):
        peak_excess_force(t.assign(operating="cortical_bone"), TABLE)
