"""Recordings that are damaged, foreign or impossible: a clear RecordingError or a warning naming what was lost."""

import base64
import json
import warnings

import numpy as np
import pytest

from forcectl.errors import RecordingError
from forcectl.io import SessionRecorder, read_recording
from forcectl.io.reader import RecordingWarning
from forcectl.io.recording import META_TOPIC, TICK_TOPIC


def _write(path, n=500, fmt="foxglove", **kw):
    with SessionRecorder(path, {"k": 1}, chunk_duration_s=0.05, tick_format=fmt, **kw) as rec:
        for i in range(n):
            rec.write_tick({"t": i * 0.002, "force_norm": 0.1 + 1e-4 * i, "sigma": 1.7, "regime": "free"})
    return path


def _chunk_offsets(path):
    from mcap.reader import make_reader

    with open(path, "rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    return [(c.chunk_start_offset, c.chunk_length, c.message_start_time / 1e9, c.message_end_time / 1e9) for c in idx]


@pytest.mark.parametrize("fmt", ["foxglove", "binary"])
def test_damaged_middle_chunk_is_a_warning_naming_the_lost_span(tmp_path, fmt):
    path = _write(tmp_path / "d.mcap", fmt=fmt)
    chunks = _chunk_offsets(path)
    start, length, t0, t1 = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    for k in range(start + 60, start + length - 8, 7):  # scribble over the compressed payload, footer intact
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.warns(RecordingWarning, match=rf"t = {t0:.3f} s to {t1:.3f} s"):
        r = read_recording(path)
    assert not r.truncated  # the file is complete: this is damage, not an interrupted run
    assert r.lost_spans == [(t0, t1)]
    t = r.ticks["t"].to_numpy()
    assert 0 < len(t) < 500 and not ((t >= t0) & (t <= t1)).any()
    assert t[-1] == pytest.approx(0.998)  # the chunks after the damage are kept


def test_damaged_record_header_resyncs_at_the_next_chunk(tmp_path):
    path = _write(tmp_path / "h.mcap")
    chunks = _chunk_offsets(path)
    start = chunks[3][0]
    data = bytearray(path.read_bytes())
    data[start : start + 9] = b"\xee" * 9  # opcode and length of a chunk record destroyed
    path.write_bytes(bytes(data))
    with pytest.warns(RecordingWarning, match="lost"):
        r = read_recording(path)
    assert not r.truncated and len(r.lost_spans) == 1
    t0, t1 = r.lost_spans[0]
    assert chunks[2][3] <= t0 < t1 <= chunks[4][2] + 1e-9  # bounded by the neighbouring ticks
    assert r.ticks["t"].iloc[-1] == pytest.approx(0.998)


def test_truncated_file_stays_truncated_without_warning(tmp_path):
    path = _write(tmp_path / "t.mcap")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = read_recording(path)
    assert r.truncated and r.lost_spans == []


def _mcap_with(path, meta_json=None, meta_message=None, tick_schema=("forcectl.TickBatch", "jsonschema"), ticks=()):
    from mcap.writer import Writer

    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        if meta_json is not None:
            w.add_metadata("forcectl", {"json": meta_json})
        sm = w.register_schema("forcectl.Meta", "jsonschema", b"{}")
        cm = w.register_channel(META_TOPIC, "json", sm)
        if meta_message is not None:
            w.add_message(cm, log_time=0, data=meta_message, publish_time=0)
        st = w.register_schema(tick_schema[0], tick_schema[1], b"{}")
        ct = w.register_channel(TICK_TOPIC, "json" if tick_schema[1] == "jsonschema" else "cdr", st)
        for i, data in enumerate(ticks):
            w.add_message(ct, log_time=i, data=data, publish_time=i)
        w.finish()
    return path


def test_broken_metadata_json_names_the_metadata(tmp_path):
    path = _mcap_with(tmp_path / "m.mcap", meta_json='{"seed": 1,,,')
    with pytest.raises(RecordingError, match="metadata record 'forcectl' is not valid JSON") as info:
        read_recording(path)
    assert "no /forcectl/meta channel" not in str(info.value)
    path2 = _mcap_with(tmp_path / "m2.mcap", meta_message=b"{not json")
    with pytest.raises(RecordingError, match="/forcectl/meta message is not valid JSON"):
        read_recording(path2)
    path3 = _mcap_with(tmp_path / "m3.mcap", meta_message=b"[1, 2]")
    with pytest.raises(RecordingError, match="not an object"):
        read_recording(path3)


def test_foreign_program_on_forcectl_topics(tmp_path):
    """Another program's MCAP using /forcectl/meta and /forcectl/tick with its own schemas."""
    path = _mcap_with(
        tmp_path / "f.mcap", meta_message=b"{}", tick_schema=("geometry_msgs/Twist", "ros2msg"), ticks=[b"\x00\x01"]
    )
    with pytest.raises(RecordingError, match="not a forcectl tick schema"):
        read_recording(path)
    path2 = _mcap_with(tmp_path / "f2.mcap", meta_message=b"{}", ticks=[b"[1, 2, 3]"])
    with pytest.raises(RecordingError, match="JSON list, not an object"):
        read_recording(path2)
    path3 = _mcap_with(tmp_path / "f3.mcap", meta_message=b"{}", ticks=[b"{}"])
    with pytest.raises(RecordingError, match="no field 't'"):
        read_recording(path3)


@pytest.mark.parametrize(
    ("batch", "match"),
    [
        ({"t0": 0, "n": 2, "format": "json", "columns": [[0.0, 0.1]]}, "'columns' is a list"),
        ({"t0": 0, "n": "2", "format": "json", "columns": {"t": [0.0, 0.1]}}, "'n' must be a row count"),
        ({"t0": 0, "n": 2, "format": "json", "columns": {"t": 5}}, "column 't' is malformed"),
        ({"t0": 0, "n": 3, "format": "json", "columns": {"t": [0.0, 0.1]}}, "declares 3 rows"),
        ({"t0": 0, "n": 1, "format": "b64f8", "columns": {"t": "!!notbase64"}}, "column 't' is malformed"),
    ],
)
def test_malformed_tick_batches(tmp_path, batch, match):
    path = _mcap_with(tmp_path / "b.mcap", meta_message=b"{}", ticks=[json.dumps(batch).encode()])
    with pytest.raises(RecordingError, match=match):
        read_recording(path)


@pytest.mark.parametrize("fmt", ["foxglove", "binary"])
def test_negative_force_norm_is_refused(tmp_path, fmt):
    path = tmp_path / "n.mcap"
    with SessionRecorder(path, {}, tick_format=fmt) as rec:
        for i in range(10):
            rec.write_tick({"t": i * 0.002, "force_norm": -0.5 if i == 6 else 0.2})
    with pytest.raises(RecordingError, match=r"force_norm has 1 negative value.*-0.5 N at t = 0.012"):
        read_recording(path)


def test_nan_force_norm_is_not_negative(tmp_path):
    path = tmp_path / "nan.mcap"
    with SessionRecorder(path, {}) as rec:
        rec.write_tick({"t": 0.0, "force_norm": float("nan")})
        rec.write_tick({"t": 0.002, "force_norm": 0.3})
    assert np.isnan(read_recording(path).ticks["force_norm"].iloc[0])


@pytest.mark.parametrize("bad", [None, 3, 2.5, ["a.mcap"], b"\x00"])
def test_read_recording_argument_is_a_path(bad):
    with pytest.raises(RecordingError, match="parameter path must be a file path"):
        read_recording(bad)


@pytest.mark.parametrize("bad", [None, 7])
def test_recorder_path_argument(bad):
    with pytest.raises(RecordingError, match="parameter path"):
        SessionRecorder(bad, {})


def test_not_mcap_and_declared_huge_chunk(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(RecordingError, match="no record after the magic"):
        read_recording(p)
    path = _write(tmp_path / "big.mcap")
    start = _chunk_offsets(path)[1][0]
    data = bytearray(path.read_bytes())
    data[start + 9 + 16 : start + 9 + 24] = (1 << 40).to_bytes(8, "little")  # uncompressed size: 1 TiB
    path.write_bytes(bytes(data))
    with pytest.warns(RecordingWarning):
        r = read_recording(path)
    assert len(r.lost_spans) == 1


def test_integer_column_with_a_float_is_a_recording_error(tmp_path):
    rec = SessionRecorder(tmp_path / "i.mcap", {})
    rec.write_tick({"t": 0.0, "n": 1})
    rec.write_flat([0.002, 1.5])
    with pytest.raises(RecordingError, match="integer column 'n' got 1.5"):
        rec.flush()
    rec.close()
    base64.b64encode(b"")  # keep the import used by the batch cases above
