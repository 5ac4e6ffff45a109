"""Force metrics on hand-built traces with known answers."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, RecordingError
from forcectl.metrics import compute_metrics, derive_thresholds, pool_metrics
from forcectl.metrics.source import tick_durations

TABLE = StructureTable.default()


def trace(t, force, operating, drill_on=None, operating_true=None) -> pd.DataFrame:
    data = {
        "t": np.asarray(t, dtype=float),
        "force_norm": np.asarray(force, dtype=float),
        "operating": list(operating),
    }
    if drill_on is not None:
        data["drill_on"] = list(drill_on)
    if operating_true is not None:
        data["operating_true"] = list(operating_true)
    return pd.DataFrame(data)


def test_known_answer_uniform_rate():
    # 10 ticks of 0.1 s on the facial nerve (lambda 0.8, limit 1.0), forces chosen per set.
    f = [0.5, 0.5, 0.9, 0.9, 1.2, 1.2, 1.2, 0.4, 0.4, 0.4]
    m = compute_metrics(trace(np.arange(10) * 0.1, f, ["facial_nerve"] * 10), TABLE)
    s = m["facial_nerve"]
    assert s.n_ticks == 10
    assert s.drilling_time_s == pytest.approx(1.0)
    assert s.contact.time_share == pytest.approx(1.0)
    assert s.high.time_share == pytest.approx(0.5)
    assert s.undesired.time_share == pytest.approx(0.3)
    assert s.time_above_limit == pytest.approx(0.3)
    assert s.contact.mean_force_N == pytest.approx(np.mean(f))
    assert s.high.mean_force_N == pytest.approx((0.9 * 2 + 1.2 * 3) / 5)
    assert s.undesired.mean_force_N == pytest.approx(1.2)
    assert s.contact.max_force_N == pytest.approx(1.2)
    assert s.high.max_force_N == pytest.approx(1.2)


def test_structure_never_touched_is_nan_and_empty_set_has_zero_share():
    m = compute_metrics(trace(np.arange(5) * 0.01, [0.5] * 5, ["cortical_bone"] * 5), TABLE)
    bone = m["cortical_bone"]
    # touched, but no tick above lambda: empty high/undesired sets
    assert bone.touched
    assert bone.high.n_ticks == 0 and bone.high.time_share == 0.0
    assert math.isnan(bone.high.mean_force_N) and math.isnan(bone.high.max_force_N)
    assert bone.time_above_limit == 0.0
    nerve = m["facial_nerve"]
    assert not nerve.touched
    assert math.isnan(nerve.time_above_limit)
    assert math.isnan(nerve.contact.mean_force_N)
    assert math.isnan(nerve.contact.max_force_N)


def test_single_sample_excursion():
    n = 100
    f = np.full(n, 1.0)
    f[37] = 2.5  # one tick above the bone safety limit 1.5 N
    m = compute_metrics(trace(np.arange(n) * 0.002, f, ["trabecular_bone"] * n), TABLE)
    s = m["trabecular_bone"]
    assert s.undesired.n_ticks == 1
    assert s.time_above_limit == pytest.approx(1 / n)
    assert s.undesired.mean_force_N == pytest.approx(2.5)
    assert s.undesired.max_force_N == pytest.approx(2.5)
    assert s.high.n_ticks == 1  # 1.0 is below lambda=1.3


def test_varying_tick_rate_is_time_weighted():
    # first half at 1 kHz (500 ticks, 0.5 s) at 2.0 N; then 10 ticks at 10 Hz (1 s) at 0.5 N.
    t1 = np.arange(500) * 1e-3
    t2 = 0.5 + np.arange(10) * 0.1
    t = np.concatenate([t1, t2])
    f = np.concatenate([np.full(500, 2.0), np.full(10, 0.5)])
    m = compute_metrics(trace(t, f, ["cortical_bone"] * 510), TABLE)
    s = m["cortical_bone"]
    # durations: 499 ticks of 1 ms, one of (0.5 - 0.499) = 1 ms, then 9 of 0.1 s and the last 0.1 s
    assert s.drilling_time_s == pytest.approx(1.5)
    assert s.time_above_limit == pytest.approx(0.5 / 1.5)
    assert s.contact.mean_force_N == pytest.approx((2.0 * 0.5 + 0.5 * 1.0) / 1.5)
    # a tick count would have given 500/510: the weighting matters
    assert abs(s.time_above_limit - 500 / 510) > 0.5


def test_tick_durations_zero_order_hold():
    dt = tick_durations([0.0, 0.1, 0.3, 0.6])
    np.testing.assert_allclose(dt, [0.1, 0.2, 0.3, 0.3])
    np.testing.assert_allclose(tick_durations([2.0], nominal_dt=0.002), [0.002])
    with pytest.raises(RecordingError, match="single tick"):
        tick_durations([2.0])
    np.testing.assert_allclose(tick_durations([0.0, 0.1, 0.1, 0.2]), [0.1, 0.0, 0.1, 0.1])
    with pytest.raises(RecordingError, match="decreases at row 2"):
        tick_durations([0.0, 0.1, 0.05])
    with pytest.raises(RecordingError, match="non-finite"):
        tick_durations([0.0, np.nan])


def test_operating_structure_selects_ticks_and_drill_off_excluded():
    t = np.arange(6) * 0.1
    f = [2.0, 2.0, 2.0, 2.0, 0.1, 2.0]
    ops = ["tegmen", "tegmen", "sigmoid_sinus", "", "", "tegmen"]
    drill = [True, True, True, True, True, False]
    m = compute_metrics(trace(t, f, ops, drill_on=drill), TABLE)
    assert m["tegmen"].n_ticks == 2
    assert m["sigmoid_sinus"].n_ticks == 1
    assert m["tegmen"].time_above_limit == pytest.approx(1.0)
    assert m.drilling_time_s == pytest.approx(0.5)
    m_all = compute_metrics(trace(t, f, ops, drill_on=drill), TABLE, drilling_only=False)
    assert m_all["tegmen"].n_ticks == 3


def test_operating_true_column_choice():
    t = np.arange(4) * 0.1
    df = trace(t, [1.0] * 4, ["tegmen"] * 4, operating_true=["facial_nerve"] * 2 + [""] * 2)
    m = compute_metrics(df, TABLE, operating_column="operating_true")
    assert m["facial_nerve"].n_ticks == 2 and m["tegmen"].n_ticks == 0
    assert m.operating_column == "operating_true"


def test_force_from_F_T_when_no_force_norm_column():
    df = pd.DataFrame(
        {"t": [0.0, 0.1], "F_T_0": [3.0, 0.0], "F_T_1": [4.0, 0.0], "F_T_2": [0.0, 0.6], "operating": ["tegmen"] * 2}
    )
    s = compute_metrics(df, TABLE)["tegmen"]
    assert s.contact.max_force_N == pytest.approx(5.0)
    assert s.undesired.n_ticks == 1


def test_thresholds_follow_the_table():
    table = TABLE.with_thresholds({"facial_nerve": 0.5})
    df = trace(np.arange(4) * 0.1, [0.6, 0.6, 0.75, 0.75], ["facial_nerve"] * 4)
    assert compute_metrics(df, TABLE)["facial_nerve"].high.n_ticks == 0
    s = compute_metrics(df, table)["facial_nerve"]
    assert s.high.n_ticks == 4 and s.undesired.n_ticks == 2
    assert s.safety_limit == pytest.approx(0.7)


def test_bad_input_names_the_column():
    t = np.arange(3) * 0.1
    with pytest.raises(RecordingError, match="not in the table"):
        compute_metrics(trace(t, [1, 1, 1], ["facial_nerve", "brain", ""]), TABLE)
    with pytest.raises(RecordingError, match="missing column operating"):
        compute_metrics(pd.DataFrame({"t": t, "force_norm": [1, 1, 1]}), TABLE)
    with pytest.raises(RecordingError, match="force_norm"):
        compute_metrics(pd.DataFrame({"t": t, "operating": [""] * 3}), TABLE)
    with pytest.raises(RecordingError, match="non-finite"):
        compute_metrics(trace(t, [1, np.inf, 1], [""] * 3), TABLE)
    with pytest.raises(ConfigError, match="contact_threshold"):
        compute_metrics(trace(t, [1, 1, 1], [""] * 3), TABLE, contact_threshold=-1)
    with pytest.raises(ConfigError, match="operating_column"):
        compute_metrics(trace(t, [1, 1, 1], [""] * 3), TABLE, operating_column="closest")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown structure"):
        compute_metrics(trace(t, [1, 1, 1], [""] * 3), TABLE)["brain"]


def test_empty_recording_has_nan_everywhere():
    m = compute_metrics(trace([], [], []), TABLE)
    assert all(math.isnan(v) for v in m.time_above_limit.values())
    assert m.total_time_s == 0.0


def test_pooling_equals_concatenation():
    rng = np.random.default_rng(3)
    names = list(TABLE.names) + [""]
    parts = []
    t0 = 0.0
    for _ in range(3):
        n = int(rng.integers(50, 200))
        t = t0 + np.cumsum(rng.uniform(1e-3, 5e-3, n))
        parts.append(trace(t, rng.uniform(0.0, 2.5, n), rng.choice(names, n)))
        t0 = t[-1] + 1.0
    pooled = pool_metrics([compute_metrics(p, TABLE) for p in parts])
    # concatenating changes only the last tick's duration of each part (it spans the gap): compare counts and maxima
    whole = compute_metrics(pd.concat(parts, ignore_index=True), TABLE)
    assert pooled.sessions == 3
    for a, b in zip(pooled.structures, whole.structures, strict=True):
        assert a.n_ticks == b.n_ticks
        for name in ("contact", "high", "undesired"):
            assert a.set(name).n_ticks == b.set(name).n_ticks
            assert a.set(name).max_force_N == pytest.approx(b.set(name).max_force_N, nan_ok=True)
    # exact check of the sufficient statistics: pooled time equals the sum of the parts
    for name in TABLE.names:
        assert pooled[name].drilling_time_s == pytest.approx(
            sum(compute_metrics(p, TABLE)[name].drilling_time_s for p in parts)
        )


def test_pool_rejects_mixed_tables():
    df = trace([0.0, 0.1], [1.0, 1.0], ["tegmen"] * 2)
    a = compute_metrics(df, TABLE)
    b = compute_metrics(df, TABLE.with_thresholds({"tegmen": 0.5}))
    with pytest.raises(ConfigError):
        pool_metrics([a, b])
    with pytest.raises(ConfigError):
        pool_metrics([])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0.0, 5.0), min_size=2, max_size=60), st.integers(0, 2**31 - 1))
def test_set_invariants(forces, seed):
    rng = np.random.default_rng(seed)
    n = len(forces)
    t = np.cumsum(rng.uniform(1e-4, 1e-2, n))
    s = compute_metrics(trace(t, forces, ["sigmoid_sinus"] * n), TABLE)["sigmoid_sinus"]
    # nested sets: undesired within high within contact
    assert s.undesired.time_s <= s.high.time_s <= s.contact.time_s <= s.drilling_time_s + 1e-12
    assert 0.0 <= s.time_above_limit <= 1.0
    for m in (s.contact, s.high, s.undesired):
        if m.n_ticks:
            assert m.threshold < m.mean_force_N <= m.max_force_N + 1e-12


def test_tables_and_dicts():
    df = trace(np.arange(4) * 0.1, [0.5, 0.9, 1.1, 1.1], ["facial_nerve"] * 4)
    m = compute_metrics(df, TABLE, label="p1")
    frame = m.to_dataframe()
    assert len(frame) == len(TABLE) * 3
    row = frame[(frame.structure == "facial_nerve") & (frame.set == "undesired")].iloc[0]
    assert row.time_share == pytest.approx(0.5)
    d = m.to_dict()
    assert d["structures"]["facial_nerve"]["time_above_limit"] == pytest.approx(0.5)
    assert d["label"] == "p1"


def _session(rng, mean_nerve, mean_bone, n=400):
    t = np.arange(n) * 0.002
    ops = np.where(np.arange(n) < n // 2, "facial_nerve", "cortical_bone")
    f = np.where(ops == "facial_nerve", mean_nerve, mean_bone) + rng.normal(0, 0.05, n)
    return trace(t, f, ops)


def test_derive_thresholds_means_of_session_means():
    rng = np.random.default_rng(0)
    sessions = [_session(rng, 0.7, 1.2), _session(rng, 0.9, 1.4)]
    est = derive_thresholds(sessions, TABLE)
    nerve = est.structures[TABLE.index("facial_nerve")]
    assert nerve.derived and nerve.n_sessions == 2
    assert nerve.threshold_N == pytest.approx(0.8, abs=0.01)
    assert nerve.session_std_N == pytest.approx(np.std([0.7, 0.9], ddof=1), abs=0.01)
    assert nerve.force_std_N == pytest.approx(math.sqrt(0.1**2 + 0.05**2), abs=0.01)
    assert est.table["cortical_bone"].force_threshold == pytest.approx(1.3, abs=0.01)
    # untouched structures keep the previous threshold
    teg = est.structures[TABLE.index("tegmen")]
    assert not teg.derived and teg.threshold_N == TABLE["tegmen"].force_threshold
    assert est.table["tegmen"].force_threshold == TABLE["tegmen"].force_threshold
    assert est.to_dataframe().shape[0] == len(TABLE)


def test_derive_thresholds_equal_weight_per_session():
    rng = np.random.default_rng(1)
    long = _session(rng, 0.6, 1.2, n=2000)
    short = _session(rng, 1.0, 1.2, n=200)
    est = derive_thresholds([long, short], TABLE)
    assert est.thresholds["facial_nerve"] == pytest.approx(0.8, abs=0.01)


def test_derive_thresholds_errors():
    with pytest.raises(ConfigError, match="at least one recording"):
        derive_thresholds([], TABLE)
