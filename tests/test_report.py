"""Report tables and figures on synthetic recordings and studies."""

from __future__ import annotations

import io
import math

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from rich.console import Console

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, RecordingError
from forcectl.figures import _runs
from forcectl.metrics import compute_metrics
from forcectl.report import (
    find_excursion,
    force_table,
    injury_table,
    plot_force_sets,
    plot_gain_decay,
    plot_tip_trajectory,
    render,
    session_table,
    time_above_limit_table,
    tip_positions,
)
from forcectl.study import SessionOutcome, SessionSpec
from forcectl.study.result import assemble_study

TABLE = StructureTable.default()


def session_ticks(seed: int = 0, assist: bool = True, n: int = 1500) -> pd.DataFrame:
    """A drilling trace at 500 Hz: approach, bone contact, an excursion above U on the nerve with decay."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    z = -np.linspace(0, 6e-3, n)
    force = np.zeros(n)
    ops = np.full(n, "", dtype=object)
    bone = (t > 0.5) & (t < 1.5)
    nerve = t >= 1.5
    force[bone] = 1.0 + 0.2 * rng.standard_normal(bone.sum())
    ops[bone] = "cortical_bone"
    force[nerve] = np.where(t[nerve] < 2.0, 0.6, 1.4 * (0.6 if assist else 1.0))
    ops[nerve] = "facial_nerve"
    U = np.where(nerve, 0.8, 1.3)
    sigma = np.where(force < 0.3, 1.7, 0.7)
    over = force >= U
    t0 = t[np.argmax(over)] if over.any() else 0.0
    sigma = np.where(over, 0.4 * np.exp(-1.0 * (force - U) * (t - t0)) + 0.3, sigma)
    return pd.DataFrame(
        {
            "t": t,
            "tip_0": np.full(n, 1e-3),
            "tip_1": np.linspace(0, 2e-3, n),
            "tip_2": z,
            "force_norm": np.abs(force),
            "operating": ops,
            "U": U,
            "sigma": sigma,
            "injury_facial_nerve": np.zeros(n, dtype=int),
        }
    )


def study():
    outs = []
    for seed in range(4):
        for assist in (False, True):
            spec = SessionSpec("novice", assist, seed, 3.0)
            m = compute_metrics(session_ticks(seed, assist), TABLE, label=spec.key)
            outs.append(
                SessionOutcome(spec, m, {"facial_nerve": 0 if assist else seed, "tegmen": 0, "sigmoid_sinus": 0}, None)
            )
    return assemble_study(outs, TABLE)


def test_runs_are_half_open_ranges():
    assert _runs(np.array([0, 1, 1, 0, 1], dtype=bool)) == [(1, 3), (4, 5)]
    assert _runs(np.array([], dtype=bool)) == []
    assert _runs(np.ones(3, dtype=bool)) == [(0, 3)]


def test_find_excursion_picks_the_deepest_decay():
    df = pd.DataFrame({"t": np.arange(10) * 0.1, "force_norm": [0, 2, 0, 2, 2, 2, 0, 2, 2, 0], "U": [1.0] * 10})
    assert find_excursion(df) == (3, 6)  # exponent (2 - 1) * 0.2 beats (2 - 1) * 0.1
    df2 = df.assign(force_norm=[0, 2, 0, 1.2, 1.2, 1.2, 0, 2, 5, 0])
    assert find_excursion(df2) == (7, 9)  # shorter, but (5 - 1) * 0.1 > 0.2 * 0.2
    assert find_excursion(df, min_duration_s=0.15) == (3, 6)
    assert find_excursion(df.assign(force_norm=0.0)) is None
    with pytest.raises(RecordingError, match="U"):
        find_excursion(df.drop(columns="U"))


def test_tip_positions_from_columns_and_from_kinematics():
    df = session_ticks()
    p, frame = tip_positions(df)
    assert frame == "patient" and p.shape == (len(df), 3)
    np.testing.assert_allclose(p[:, 2], df["tip_2"])
    from forcectl.admittance import RobotModel

    model = RobotModel.rems()
    rng = np.random.default_rng(1)
    q = model.q_neutral + rng.uniform(-0.05, 0.05, (4, model.nq))
    qdf = pd.DataFrame({f"q_{i}": q[:, i] for i in range(model.nq)} | {"t": np.arange(4) * 0.002})
    pk, frame = tip_positions(qdf, model)
    assert frame == "robot base"
    for i in range(4):
        np.testing.assert_allclose(pk[i], model.tool_pose(q[i])[0])
    with pytest.raises(RecordingError, match="tool-tip"):
        tip_positions(pd.DataFrame({"t": [0.0]}))


def test_paper_table_numbers():
    r = study()
    df = time_above_limit_table(r)
    row = df[(df.profile == "novice") & (df.structure == "facial_nerve")].iloc[0]
    assert row["without"] == pytest.approx(r.summary("novice", "without").time_above_limit["facial_nerve"])
    assert row["with"] == pytest.approx(0.0)  # 0.84 N with assistance is below the 1.0 N limit
    assert row["relative_change"] == pytest.approx(-1.0)
    assert row["n_pairs"] == 4
    assert math.isnan(df[df.structure == "tegmen"].iloc[0]["without"])
    ft = force_table(r)
    assert len(ft) == 2 * 3 * len(TABLE)
    it = injury_table(r)
    assert it[(it.condition == "without") & (it.structure == "facial_nerve")].iloc[0]["max_voxels"] == 3
    st = session_table([o.metrics for o in r.outcomes])
    assert len(st) == len(r.outcomes) * len(TABLE)


def test_render_prints_dash_for_nan():
    buf = io.StringIO()
    render(time_above_limit_table(study()), "table", Console(file=buf, width=200))
    out = buf.getvalue()
    assert "facial_nerve" in out and "-100%" in out and " - " in out


def _check_png(path):
    with Image.open(path) as im:
        assert im.size[0] > 400 and im.size[1] > 200
        arr = np.asarray(im.convert("L"))
        assert arr.std() > 5  # not a blank canvas


def test_figures_are_written_as_png_and_svg(tmp_path):
    df = session_ticks(assist=True)
    paths = plot_tip_trajectory(df, tmp_path / "fig1", structures=TABLE.names)
    assert [p.suffix for p in paths] == [".png", ".svg", ".pdf"]
    _check_png(paths[0])
    assert "<svg" in paths[1].read_text()[:500]
    r = study()
    groups = {
        c: [o.metrics for o in r.outcomes if o.spec.condition == c and o.spec.profile == "novice"]
        for c in ("without", "with")
    }
    paths = plot_force_sets(groups, tmp_path / "fig2")
    _check_png(paths[0])
    paths = plot_gain_decay(df, tmp_path / "fig3")
    _check_png(paths[0])


def test_figure_errors():
    df = session_ticks().assign(force_norm=0.1)
    with pytest.raises(RecordingError, match="never reached U"):
        plot_gain_decay(df, "unused")
    with pytest.raises(RecordingError, match="sigma"):
        plot_gain_decay(df.drop(columns="sigma"), "unused")
    with pytest.raises(ConfigError):
        plot_force_sets({}, "unused")
    with pytest.raises(RecordingError, match="no ticks"):
        plot_tip_trajectory(df.iloc[:0], "unused")
