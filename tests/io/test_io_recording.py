import json
import math
import os
import textwrap

import numpy as np
import pandas as pd
import pytest
from sigkill_helpers import run_and_sigkill

from forcectl.errors import RecordingError
from forcectl.io import SessionRecorder, read_recording
from forcectl.io.recording import EVENT_TOPIC, META_TOPIC, TICK_TOPIC, flatten_tick

STRUCTS = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")


def make_tick(i, rng):
    tick = {
        "t": i * 0.002,
        "q": rng.standard_normal(5),
        "dq": rng.standard_normal(5),
        "F_W": rng.standard_normal(6),
        "F_D": rng.standard_normal(6),
        "F_H": rng.standard_normal(6),
        "F_T": rng.standard_normal(3),
        "force_norm": float(rng.random()),
        "sigma": 1.7,
        "regime": "free" if i % 3 else "contact",
        "operating": None if i % 2 else "tegmen",
        "U": 0.8,
        "contact": bool(i % 2),
        "drill_on": True,
        "fault": "",
    }
    for n in STRUCTS:
        tick[f"d_{n}"] = float(rng.random() * 1e-2)
        tick[f"injury_{n}"] = int(i // 7)
    return tick


@pytest.mark.parametrize("fmt", ["foxglove", "json", "binary", "per_tick"])
def test_round_trip_bit_exact(tmp_path, fmt):
    rng = np.random.default_rng(0)
    ticks = [make_tick(i, rng) for i in range(300)]
    path = tmp_path / "s.mcap"
    with SessionRecorder(path, {"seed": 3, "surgeon": "novice", "gains": np.array([1.0, 2.0])}, tick_format=fmt) as rec:
        for tk in ticks:
            rec.write_tick(tk)
        rec.write_event(0.1, "fault", "stale wrist", signal="wrist", value=0.012)
    r = read_recording(path)
    assert not r.truncated
    assert r.metadata == {"seed": 3, "surgeon": "novice", "gains": [1.0, 2.0]}
    df = r.ticks
    assert len(df) == 300
    expected = pd.DataFrame([flatten_tick(t) for t in ticks])
    assert list(df.columns) == list(expected.columns)
    for c in expected.columns:
        if expected[c].dtype.kind == "f":
            np.testing.assert_array_equal(df[c].to_numpy(), expected[c].to_numpy())  # bit exact
        else:
            assert df[c].tolist() == expected[c].tolist(), c
    assert df["operating"].iloc[1] == "" and df["operating"].iloc[0] == "tegmen"
    assert df["contact"].dtype == bool and df["injury_tegmen"].dtype.kind == "i"
    assert r.events.iloc[0].to_dict() == {
        "t": 0.1,
        "kind": "fault",
        "detail": "stale wrist",
        "signal": "wrist",
        "value": 0.012,
    }
    assert r.duration_s == pytest.approx(299 * 0.002)


def test_legacy_batches_readable_by_the_mcap_reader(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "s.mcap"
    rng = np.random.default_rng(1)
    with SessionRecorder(path, {"a": 1}, tick_format="json") as rec:
        for i in range(200):
            rec.write_tick(make_tick(i, rng))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert topics == {META_TOPIC, TICK_TOPIC, EVENT_TOPIC}
        schemas = {s.encoding for s in summary.schemas.values()}
        assert schemas == {"jsonschema"}
        n = 0
        for _, channel, message in reader.iter_messages(topics=[TICK_TOPIC]):
            assert channel.message_encoding == "json"
            n += json.loads(message.data)["n"]
        assert n == 200
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta["forcectl"]["json"]) == {"a": 1}


def test_per_tick_messages_for_foxglove(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "p.mcap"
    rng = np.random.default_rng(5)
    with SessionRecorder(path, {}, tick_format="per_tick") as rec:
        for i in range(120):
            rec.write_tick(make_tick(i, rng))
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        msgs = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=[TICK_TOPIC])]
        times = [m.log_time for _, _, m in reader.iter_messages(topics=[TICK_TOPIC])]
        schema = next(s for s in reader.get_summary().schemas.values() if s.name == "forcectl.Tick")
    assert len(msgs) == 120 and msgs[3]["t"] == pytest.approx(0.006)
    assert times == [int(m["t"] * 1e9) for m in msgs]
    props = json.loads(schema.data)["properties"]
    assert props["q_0"] == {"type": "number"} and props["contact"] == {"type": "boolean"}
    assert props["regime"] == {"type": "string"} and props["injury_tegmen"] == {"type": "integer"}


def test_chunks_cut_by_recorded_time(tmp_path):
    path = tmp_path / "s.mcap"
    rng = np.random.default_rng(2)
    with SessionRecorder(path, {}, chunk_duration_s=0.1) as rec:
        for i in range(501):  # 1.0 s at 500 Hz
            rec.write_tick(make_tick(i, rng))
        n_flushes = rec.n_chunks
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        chunks = make_reader(fh).get_summary().statistics.chunk_count
    # one chunk with the metadata, then one per 0.1 s of ticks (51 ticks, t0 .. t0 + 0.1 s)
    assert n_flushes == 1 + 9
    assert chunks == 1 + 10


def test_new_columns_start_a_new_batch(tmp_path):
    path = tmp_path / "s.mcap"
    with SessionRecorder(path, {}) as rec:
        rec.write_tick({"t": 0.0, "a": 1.0})
        rec.write_tick({"t": 0.002, "a": 2.0, "b": np.array([1.0, 2.0])})
        rec.write_tick({"t": 0.004, "a": 3.0, "b": np.array([3.0, 4.0])})
    df = read_recording(path).ticks
    assert list(df.columns) == ["t", "a", "b_0", "b_1"]
    assert math.isnan(df["b_0"].iloc[0]) and df["b_1"].iloc[2] == 4.0


def test_nonfinite_values_survive(tmp_path):
    path = tmp_path / "s.mcap"
    with SessionRecorder(path, {}) as rec:
        rec.write_tick({"t": 0.0, "F_W": np.array([math.nan, math.inf, -math.inf])})
    df = read_recording(path).ticks
    v = df[["F_W_0", "F_W_1", "F_W_2"]].to_numpy()[0]
    assert math.isnan(v[0]) and v[1] == math.inf and v[2] == -math.inf


def test_write_validation(tmp_path):
    first = SessionRecorder(tmp_path / "first.mcap", {})
    with pytest.raises(RecordingError, match="'t'"):
        first.write_tick({"t": -math.inf})
    first.close()
    rec = SessionRecorder(tmp_path / "s.mcap", {})
    with pytest.raises(RecordingError, match="'t'"):
        rec.write_tick({"q": 1.0})
    rec.write_tick({"t": 1.0})
    with pytest.raises(RecordingError, match="non-decreasing"):
        rec.write_tick({"t": 0.5})
    with pytest.raises(RecordingError, match="'t'"):
        rec.write_tick({"t": math.nan})
    with pytest.raises(RecordingError, match="'t'"):
        rec.write_tick({"t": math.inf})
    with pytest.raises(RecordingError, match="'t'"):
        rec.write_tick({"t": True})
    rec.write_tick({"t": np.int64(1)})  # numpy numbers are fine
    with pytest.raises(RecordingError, match="unsupported type"):
        rec.write_tick({"t": 2.0, "x": object()})
    rec.close()
    rec.close()
    with pytest.raises(RecordingError, match="after close"):
        rec.write_tick({"t": 3.0})


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(RecordingError, match="no such file") as info:
        read_recording(tmp_path / "nope.mcap")
    assert info.value.path.endswith("nope.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(RecordingError, match="bad.mcap"):
        read_recording(bad)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordingError, match="empty.mcap"):
        read_recording(empty)


def test_truncated_file_keeps_complete_chunks(tmp_path):
    path = tmp_path / "s.mcap"
    rng = np.random.default_rng(3)
    with SessionRecorder(path, {"k": 1}, chunk_duration_s=0.05) as rec:
        for i in range(500):
            rec.write_tick(make_tick(i, rng))
    data = path.read_bytes()
    full = read_recording(path).ticks
    previous = -1
    for cut in (len(data) // 3, len(data) // 2, len(data) - 200):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        r = read_recording(part)
        assert r.truncated and r.metadata == {"k": 1}
        n = len(r.ticks)
        assert previous <= n <= 500
        previous = n
        pd.testing.assert_frame_equal(r.ticks, full.iloc[:n].reset_index(drop=True), check_dtype=False)
    assert 0 < len(read_recording(tmp_path / f"cut{len(data) // 3}.mcap").ticks) < 500
    assert previous == 500  # only the summary section was cut


WRITER = textwrap.dedent(
    """
    import sys, numpy as np
    from forcectl.io import SessionRecorder
    rec = SessionRecorder(sys.argv[1], {"run": "killed"}, chunk_duration_s=0.1, writer_thread=sys.argv[3] == "1")
    i = 0
    while True:
        t = i * 0.002
        rec.write_tick({"t": t, "q": np.full(5, t), "sigma": 1.7})
        i += 1
        if i == 1000:  # 2 s of data written: tell the parent, then keep writing
            print("ready", flush=True)
        if i % 1000 == 0:
            with open(sys.argv[2], "w") as fh:
                fh.write(repr(t))
    """
)


@pytest.mark.serial  # SIGKILLs a writer process mid-run
@pytest.mark.parametrize("writer_thread", [True, False])
def test_sigkill_leaves_readable_file_losing_at_most_100ms(tmp_path, writer_thread):
    path = tmp_path / "killed.mcap"
    last_t = run_and_sigkill(WRITER, path, tmp_path / "progress.txt", args=("1" if writer_thread else "0",))
    r = read_recording(path)
    assert r.truncated and r.metadata == {"run": "killed"}
    t = r.ticks["t"].to_numpy()
    np.testing.assert_allclose(np.diff(t), 0.002, atol=1e-12)
    # ticks up to last_t were written before the progress file; at most 100 ms (+1 tick) lost
    assert t[-1] >= last_t - 0.1 - 0.002 - 1e-9
    np.testing.assert_allclose(r.ticks[[f"q_{i}" for i in range(5)]].to_numpy(), np.repeat(t[:, None], 5, axis=1))


def test_to_parquet(tmp_path):
    import pyarrow.parquet as pq

    path = tmp_path / "s.mcap"
    rng = np.random.default_rng(4)
    with SessionRecorder(path, {"seed": 9}) as rec:
        for i in range(50):
            rec.write_tick(make_tick(i, rng))
        rec.write_event(0.05, "note", "hello")
    r = read_recording(path)
    out = r.to_parquet(tmp_path / "s.parquet")
    back = pd.read_parquet(out)
    pd.testing.assert_frame_equal(back, r.ticks, check_dtype=False)
    meta = pq.read_schema(out).metadata
    assert json.loads(meta[b"forcectl.metadata"]) == {"seed": 9}
    assert json.loads(meta[b"forcectl.events"])[0]["kind"] == "note"


@pytest.mark.parametrize("fmt", ["foxglove", "json", "binary", "per_tick"])
def test_write_flat_records_the_same_as_write_tick(tmp_path, fmt):
    rng = np.random.default_rng(1)
    ticks = [make_tick(i, rng) for i in range(120)]
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    with SessionRecorder(a, {}, tick_format=fmt) as rec:
        for tk in ticks:
            rec.write_tick(tk)
    with SessionRecorder(b, {}, tick_format=fmt) as rec:
        rec.write_tick(ticks[0])
        for tk in ticks[1:]:
            rec.write_flat(list(flatten_tick(tk).values()))
        assert rec.n_ticks == len(ticks)
    da, db = read_recording(a).ticks, read_recording(b).ticks
    assert list(da.columns) == list(db.columns)
    for c in da.columns:
        assert da[c].tolist() == db[c].tolist() or np.array_equal(da[c].to_numpy(), db[c].to_numpy(), equal_nan=True)


def test_write_flat_validation(tmp_path):
    rec = SessionRecorder(tmp_path / "s.mcap", {})
    with pytest.raises(RecordingError, match="before the first write_tick"):
        rec.write_flat([0.0])
    rec.write_tick({"t": 1.0, "q": np.zeros(2)})
    with pytest.raises(RecordingError, match="3 columns"):
        rec.write_flat([2.0, 0.0])
    with pytest.raises(RecordingError, match="non-decreasing"):
        rec.write_flat([0.5, 0.0, 0.0])
    with pytest.raises(RecordingError, match="'t'"):
        rec.write_flat([math.nan, 0.0, 0.0])
    rec.write_flat([2.0, 1.0, 1.0])
    rec.close()
    with pytest.raises(RecordingError, match="after close"):
        rec.write_flat([3.0, 0.0, 0.0])
    assert read_recording(tmp_path / "s.mcap").ticks["q_1"].tolist() == [0.0, 1.0]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full (Linux) to fail a write")
def test_write_error_on_the_writer_thread_is_a_recording_error():
    # /dev/full opens but every flush fails with ENOSPC: the writer's thread reports it to the caller
    with pytest.raises(RecordingError, match="cannot write"):
        SessionRecorder("/dev/full", {"k": 1})


def test_events_and_flush_are_on_the_os_when_they_return(tmp_path):
    path = tmp_path / "s.mcap"
    rng = np.random.default_rng(5)
    rec = SessionRecorder(path, {})
    for i in range(10):
        rec.write_tick(make_tick(i, rng))
    rec.write_event(0.02, "fault", "wrist: stale")
    # the file is read while the recorder is still open: the event's chunk is complete on the OS
    r = read_recording(path)
    assert r.truncated and len(r.ticks) == 10 and list(r.events["kind"]) == ["fault"]
    rec.write_tick(make_tick(10, rng))
    rec.flush()
    assert len(read_recording(path).ticks) == 11
    rec.close()
    assert not read_recording(path).truncated


def test_writer_thread_off_writes_the_same_file_without_a_thread(tmp_path):
    """``writer_thread=False`` (the lab's background recorder): the same records, no writer thread started."""
    import threading

    rng = np.random.default_rng(11)
    ticks = [make_tick(i, rng) for i in range(200)]
    paths = {}
    for threaded in (True, False):
        paths[threaded] = tmp_path / f"{threaded}.mcap"
        with SessionRecorder(paths[threaded], {"k": 1}, writer_thread=threaded) as rec:
            for tk in ticks:
                rec.write_tick(tk)
            rec.write_event(0.1, "note", "x")
            names = {t.name for t in threading.enumerate()}
            assert ("forcectl-mcap-writer" in names) == threaded
    a, b = read_recording(paths[True]), read_recording(paths[False])
    pd.testing.assert_frame_equal(a.ticks, b.ticks)
    pd.testing.assert_frame_equal(a.events, b.events)
    assert paths[True].read_bytes() == paths[False].read_bytes()
