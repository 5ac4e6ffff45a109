"""The study's fixture condition: specs, session keyword, assembly with three conditions, tables, JSON, CLI check."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pandas as pd
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError
from forcectl.metrics import compute_metrics
from forcectl.study import SessionOutcome, SessionSpec, run_study
from forcectl.study.result import assemble_study
from forcectl.study.session import _session_kwargs
from forcectl.study.spec import ALL_CONDITIONS, NOMINAL_VARIANT, check_conditions, specs_for
from forcectl.study.tables import chatter_table, condition_table

TABLE = StructureTable.default()
SCALE = {"without": 1.0, "with": 0.7, "with+fixtures": 0.35}  # a known effect per condition


def ticks(seed: int, condition: str, n: int = 600) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    ops = np.where(np.arange(n) < n // 2, "tegmen", "cortical_bone")
    f = np.abs((np.where(ops == "tegmen", 1.2, 1.6) + rng.normal(0, 0.3, n)) * SCALE[condition])
    return pd.DataFrame({"t": t, "force_norm": f, "operating": ops})


def outcome(seed: int, condition: str) -> SessionOutcome:
    assist, fixtures = {"without": (False, False), "with": (True, False), "with+fixtures": (True, True)}[condition]
    spec = SessionSpec("erratic", assist, seed, 1.2, fixtures=fixtures)
    m = compute_metrics(ticks(seed, condition), TABLE, label=spec.key)
    pen = {"facial_nerve": 0.0, "tegmen": 1e-3 * SCALE[condition], "sigmoid_sinus": 0.0}
    return SessionOutcome(spec, m, {"facial_nerve": 0, "tegmen": 0, "sigmoid_sinus": 0}, None, margin_penetration_m=pen)


def test_conditions_are_checked_and_ordered():
    assert check_conditions(["with+fixtures", "with", "without"]) == ALL_CONDITIONS
    for bad in (["without", "with", "with+magic"], ["without", "without", "with"], ["with", "with+fixtures"]):
        with pytest.raises(ConfigError) as e:
            check_conditions(bad)
        assert e.value.parameter == "conditions"
    with pytest.raises(ConfigError, match="with\\+fixtures"):
        SessionSpec("novice", False, 0, 1.0, fixtures=True)


def test_specs_and_keys_for_three_conditions():
    specs = specs_for(("novice",), (0, 1), 5.0, (), NOMINAL_VARIANT, ALL_CONDITIONS)
    assert [s.condition for s in specs] == list(ALL_CONDITIONS) * 2
    assert specs[2].key == "novice-with+fixtures-s000"
    assert specs[2].to_dict()["fixtures"] is True
    assert "fixtures" not in specs[1].to_dict()  # the paper's conditions keep their recorded spec


def test_session_function_gets_fixtures_explicitly():
    def fn(*, anatomy, surgeon, assist, seed, duration, recording, fixtures=None):
        return None

    def old(*, anatomy, surgeon, assist, seed, duration, recording):
        return None

    assert _session_kwargs(fn, SessionSpec("novice", True, 0, 1.0), TABLE)["fixtures"] is False
    assert _session_kwargs(fn, SessionSpec("novice", True, 0, 1.0, fixtures=True), TABLE)["fixtures"] is True
    assert "fixtures" not in _session_kwargs(old, SessionSpec("novice", True, 0, 1.0), TABLE)
    with pytest.raises(ConfigError, match="fixtures"):
        _session_kwargs(old, SessionSpec("novice", True, 0, 1.0, fixtures=True), TABLE)


def test_three_condition_assembly_tables_and_json(tmp_path):
    outs = [outcome(s, c) for s in range(6) for c in ALL_CONDITIONS]
    r = assemble_study(outs, TABLE)
    assert r.conditions == ALL_CONDITIONS
    assert set(r.comparisons) == {("without", "with"), ("with", "with+fixtures"), ("without", "with+fixtures")}
    test = r.comparisons[("with", "with+fixtures")]["erratic"]["tegmen"]
    assert test["share"].median_difference < 0 and test["margin_penetration"].median_difference < 0
    assert test["share"].p_value == pytest.approx(2 / 2**6)  # every seed lower: the exact minimum
    change = r.relative_change("erratic", "with", "with+fixtures")["tegmen"]
    a = r.summary("erratic", "with").time_above_limit["tegmen"]
    b = r.summary("erratic", "with+fixtures").time_above_limit["tegmen"]
    assert change == pytest.approx((b - a) / a) and change < 0
    ct = condition_table(r)
    row = ct[(ct.structure == "tegmen") & (ct.condition == "with+fixtures")].iloc[0]
    assert row.change_vs_ref == pytest.approx(change)
    assert row.margin_penetration_mm == pytest.approx(0.35)
    assert set(ct.structure) == {"facial_nerve", "tegmen", "sigmoid_sinus"}
    assert len(chatter_table(r)) == 3
    r.write_json(tmp_path / "s.json")
    data = json.loads((tmp_path / "s.json").read_text())
    assert data["conditions"] == list(ALL_CONDITIONS)
    assert "with -> with+fixtures" in data["profiles"]["erratic"]["comparisons"]
    assert data["profiles"]["erratic"]["with+fixtures"]["margin_penetration_mm"]["tegmen"] == pytest.approx(0.35)


def test_chatter_table_has_the_removed_volume_change_and_its_test():
    vol = {"without": 200.0, "with": 190.0, "with+fixtures": 171.0}  # -10 % with the fixtures

    def with_volume(seed, condition):
        o = outcome(seed, condition)
        v = vol[condition] + seed
        return dataclasses.replace(o, removed_volume_mm3={"cortical_bone": v - 50.0, "trabecular_bone": 50.0})

    r = assemble_study([with_volume(s, c) for s in range(6) for c in ALL_CONDITIONS], TABLE)
    ct = chatter_table(r).set_index("condition")
    assert ct.loc["with", "removed_volume_mm3"] == pytest.approx(192.5)
    assert ct.loc["with+fixtures", "removed_change_vs_ref"] == pytest.approx((173.5 - 192.5) / 192.5)
    assert ct.loc["with", "removed_change_vs_ref"] == pytest.approx((192.5 - 202.5) / 202.5)
    assert ct.loc["with+fixtures", "p_removed"] == pytest.approx(2 / 2**6)  # every seed lower
    assert math.isnan(ct.loc["without", "removed_change_vs_ref"]) and math.isnan(ct.loc["without", "p_removed"])


def test_missing_fixture_session_is_refused():
    outs = [outcome(s, c) for s in range(3) for c in ALL_CONDITIONS][:-1]
    with pytest.raises(ConfigError, match="every condition"):
        assemble_study(outs, TABLE)


def test_run_study_passes_the_condition_to_the_session(tmp_path):
    seen = []

    def fn(*, anatomy, surgeon, assist, seed, duration, recording, fixtures=None, metadata=None, progress=None):
        seen.append((assist, fixtures))
        df = ticks(seed, "with+fixtures" if fixtures else ("with" if assist else "without"))
        from forcectl.io.recording import SessionRecorder

        with SessionRecorder(recording, {"surgeon": surgeon}) as rec:
            for row in df.to_dict("records"):
                rec.write_tick(row)

    r = run_study(profiles=("erratic",), seeds=2, duration=1.2, serial=True, session_fn=fn, conditions=ALL_CONDITIONS)
    assert sorted(seen) == sorted([(False, False), (True, False), (True, True)] * 2)
    assert r.conditions == ALL_CONDITIONS
    assert math.isnan(r.summary("erratic", "with+fixtures").removed_volume_mm3)  # the fake reports none


def test_cli_refuses_unknown_conditions_in_one_line(capsys):
    from forcectl.cli import main

    assert main(["study", "--conditions", "without,magic", "--seeds", "1", "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--conditions" in err[0] and "magic" in err[0]


def test_a_resumed_study_keeps_the_removed_volume(tmp_path):
    """The removed volumes are not in the recording: the sidecar gives them back to a reused session, for that spec only."""
    from types import SimpleNamespace

    from forcectl.io.recording import SessionRecorder
    from forcectl.study.session import run_session_spec, volume_sidecar

    calls = []

    def fn(*, anatomy, surgeon, assist, seed, duration, recording, metadata=None, fixtures=None):
        calls.append(seed)
        with SessionRecorder(recording, {"surgeon": surgeon, **(metadata or {})}) as rec:
            for row in ticks(seed, "with").to_dict("records"):
                rec.write_tick(row)
        return SimpleNamespace(
            removed_volume_mm3={"cortical_bone": 10.0 + seed, "trabecular_bone": 2.5},
            removed_near_mm3={"tegmen": 0.5 + seed},
        )

    spec = SessionSpec("attending", True, 3, 1.2)
    first = run_session_spec(spec, out_dir=str(tmp_path), session_fn=fn)
    assert first.removed_volume_mm3 == {"cortical_bone": 13.0, "trabecular_bone": 2.5}
    assert volume_sidecar(tmp_path / f"{spec.key}.mcap").is_file()
    again = run_session_spec(spec, out_dir=str(tmp_path), session_fn=fn, reuse=True)
    assert calls == [3] and again.removed_volume_mm3 == first.removed_volume_mm3
    assert first.removed_near_mm3 == {"tegmen": 3.5} and again.removed_near_mm3 == first.removed_near_mm3
    # a sidecar of another spec (or a damaged one) gives nothing rather than a wrong volume
    side = volume_sidecar(tmp_path / f"{spec.key}.mcap")
    data = json.loads(side.read_text())
    data["study_spec"]["seed"] = 4
    side.write_text(json.dumps(data))
    assert run_session_spec(spec, out_dir=str(tmp_path), session_fn=fn, reuse=True).removed_volume_mm3 == {}
    side.write_text("{not json")
    assert run_session_spec(spec, out_dir=str(tmp_path), session_fn=fn, reuse=True).removed_volume_mm3 == {}
    assert calls == [3]
