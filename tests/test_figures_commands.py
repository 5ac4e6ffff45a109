"""The figures as ``forcectl report`` and ``forcectl study`` draw them: issue 13's list, checked on both.

Every axis labelled with its unit, error bars defined in a caption, structures
never drilled marked, no legend over a data area (no line across an entry),
every shaded band in a legend, one title and caption style for both commands,
and ``report --session`` choosing the per-session figures.
"""

import re

import pytest
from test_cli import write_recording
from test_figures import _assert_axes_labelled, _assert_legends_clear_of_data, _legend_entries, _texts

import forcectl.figures as figures
from forcectl.cli import main
from forcectl.cli.study import _study_figures
from forcectl.config import StructureTable
from forcectl.figures import NOT_DRILLED
from forcectl.io import read_recording
from forcectl.metrics import compute_metrics
from forcectl.study import SessionOutcome, SessionSpec
from forcectl.study.result import assemble_study

TABLE = StructureTable.default()
TITLE = re.compile(r"^(Force metrics per structure|Tool-tip position|Gain decay above U( on [a-z ]+)?): \S")


@pytest.fixture
def captured(monkeypatch):
    out = []
    save = figures._save

    def keep(fig, stem):
        fig.canvas.draw()
        fig.test_renderer = fig.canvas.get_renderer()
        out.append(fig)
        return save(fig, stem)

    monkeypatch.setattr(figures, "_save", keep)
    return out


def _recordings(tmp_path):
    return [
        write_recording(tmp_path / f"novice-{c}-s00{s}.mcap", seed=s, assist=c == "with", nerve_force=1.2)
        for s in range(2)
        for c in ("without", "with")
    ]


def _kind(fig):
    return fig.get_suptitle().split(":")[0].split(" on ")[0]


def _style(fig):
    """What must be the same in both commands: title size, caption size and alignment, axes title size."""
    caption = fig.texts[-1]
    titles = {ax.title.get_fontsize() for ax in fig.axes if ax.get_title()}
    return (fig._suptitle.get_fontsize(), caption.get_fontsize(), caption.get_ha(), tuple(sorted(titles)))


def _check(fig):
    _assert_axes_labelled(fig)
    _assert_legends_clear_of_data(fig)
    assert TITLE.match(fig.get_suptitle()), fig.get_suptitle()
    entries, _ = _legend_entries(fig)
    for ax in fig.axes:  # every shaded band (spans, filled areas) is a legend entry
        for band in [p for p in ax.patches if type(p).__name__ in ("Rectangle", "Polygon")] + list(ax.collections):
            label = band.get_label()
            if type(band).__name__ == "Rectangle" and not label.startswith("_") and band.get_height() < 1:
                continue  # a bar: its label is its condition, in the legend anyway
            if label.startswith("_"):
                continue  # unlabelled artists: bars of a labelled container, error bar lines
            assert label in entries, f"shaded band {label!r} not in the legend"
    caption = fig.texts[-1].get_text()
    if any(ax.containers for ax in fig.axes):  # bars with error bars: the caption says what they are
        assert "error bars: ±1 sample standard deviation" in caption
        assert NOT_DRILLED in caption


def test_report_and_study_draw_the_same_figures_in_one_style(tmp_path, captured, capsys):
    recs = _recordings(tmp_path)
    chosen = recs[1].stem  # report --session: only this recording gets the per-session figures
    assert main(["report", *map(str, recs), "--out-dir", str(tmp_path / "report"), "--session", chosen]) == 0
    report = list(captured)
    per_session = [f.get_suptitle() for f in report if _kind(f) != "Force metrics per structure"]
    assert len(per_session) == 2 and all(t.endswith(f": {chosen}") for t in per_session)
    captured.clear()
    outcomes = []
    for path in recs:
        _, condition, s = path.stem.split("-")
        spec = SessionSpec("novice", condition == "with", int(s[1:]), 1.2)
        m = compute_metrics(read_recording(path).ticks, TABLE, label=spec.key)
        outcomes.append(SessionOutcome(spec, m, {"facial_nerve": 0, "tegmen": 0, "sigmoid_sinus": 0}, str(path)))
    _study_figures(assemble_study(outcomes, TABLE), tmp_path / "study")
    study = list(captured)
    capsys.readouterr()
    kinds = {_kind(f) for f in report}
    assert kinds == {"Force metrics per structure", "Tool-tip position", "Gain decay above U"}
    assert {_kind(f) for f in study} == kinds
    for fig in report + study:
        _check(fig)
    styles = {_kind(f): _style(f) for f in report}
    for fig in study:
        assert _style(fig) == styles[_kind(fig)], _kind(fig)
    # structures never drilled are marked in both force-set figures, not drawn as zero
    for fig in (f for f in report + study if _kind(f) == "Force metrics per structure"):
        assert NOT_DRILLED in _texts(fig)
        assert all(p.get_height() > 0 for p in fig.axes[0].patches)
