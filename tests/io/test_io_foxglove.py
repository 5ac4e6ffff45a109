"""The Foxglove-native recording: read with the independent mcap reader and protobuf, schemas checked."""

import json

import numpy as np
import pytest
from test_io_recording import make_tick

from forcectl.io import SessionRecorder, read_recording
from forcectl.io.recording import TICK_TOPIC
from forcectl.io.scene import ANATOMY_TOPIC, LOG_TOPIC, TF_TOPIC, TOOL_TOPIC, StructureMesh

pytest.importorskip("foxglove_schemas_protobuf")


def _classes(schema_data, full_name):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema_data).file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


def _scene_tick(i, rng):
    tick = make_tick(i, rng)
    tick["tip_patient"] = np.array([0.01, 0.02, 0.03]) + i * 1e-5
    return tick


def _tetra(name, critical):
    v = np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0], [0, 0, 1e-3]], dtype=float)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    return StructureMesh(name, v, f, (0.9, 0.8, 0.1, 0.4 if critical else 1.0), critical)


@pytest.fixture
def recording(tmp_path):
    rng = np.random.default_rng(7)
    path = tmp_path / "fox.mcap"
    ticks = [_scene_tick(i, rng) for i in range(250)]  # 0.5 s at 500 Hz
    meta = {"T_base_from_patient": np.eye(4).tolist(), "burr_radius_m": 1e-3}
    with SessionRecorder(path, meta, meshes=[_tetra("tegmen", True), _tetra("cortical_bone", False)]) as rec:
        for tk in ticks:
            rec.write_tick(tk)
        rec.write_event(0.2, "fault", "stale wrist", signal="wrist")
    return path, ticks


def test_one_protobuf_message_per_tick_with_numeric_fields(recording):
    """The mcap package's reader and the protobuf library alone (no forcectl code) decode every tick."""
    from mcap.reader import make_reader

    path, ticks = recording
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        msgs = list(reader.iter_messages(topics=[TICK_TOPIC]))
    assert len(msgs) == len(ticks)
    schema, channel = msgs[0][0], msgs[0][1]
    assert (schema.name, schema.encoding, channel.message_encoding) == ("forcectl.Tick", "protobuf", "protobuf")
    Tick = _classes(schema.data, "forcectl.Tick")
    fields = {f.name: f.type for f in Tick.DESCRIPTOR.fields}
    assert fields["sigma"] == fields["force_norm"] == fields["F_T_0"] == 1  # TYPE_DOUBLE: plottable
    assert fields["contact"] == 8 and fields["regime"] == 9  # bool, string
    for k in (0, 77, 249):
        m = Tick.FromString(msgs[k][2].data)
        assert m.t == pytest.approx(ticks[k]["t"]) and msgs[k][2].log_time == int(ticks[k]["t"] * 1e9)
        assert m.force_norm == ticks[k]["force_norm"] and m.F_T_2 == ticks[k]["F_T"][2]
        assert m.regime == ticks[k]["regime"] and m.operating == (ticks[k]["operating"] or "")
        assert m.injury_tegmen == ticks[k]["injury_tegmen"] and m.contact == ticks[k]["contact"]
    assert summary.statistics.channel_message_counts[channel.id] == len(ticks)


def test_foxglove_schemas_are_the_published_ones(recording):
    """Every scene channel carries the descriptor of Foxglove's published schema and its messages decode with it."""
    import foxglove_schemas_protobuf.FrameTransform_pb2 as ft
    import foxglove_schemas_protobuf.Log_pb2 as lg
    import foxglove_schemas_protobuf.SceneUpdate_pb2 as su
    from google.protobuf import descriptor_pb2
    from mcap.reader import make_reader

    published = {
        "foxglove.FrameTransform": ft.FrameTransform,
        "foxglove.SceneUpdate": su.SceneUpdate,
        "foxglove.Log": lg.Log,
    }
    path, ticks = recording
    with open(path, "rb") as fh:
        by_topic = {}
        for schema, channel, message in make_reader(fh).iter_messages():
            by_topic.setdefault(channel.topic, []).append((schema, message))
    assert {TF_TOPIC, TOOL_TOPIC, ANATOMY_TOPIC, LOG_TOPIC} <= set(by_topic)
    for topic in (TF_TOPIC, TOOL_TOPIC, ANATOMY_TOPIC, LOG_TOPIC):
        schema = by_topic[topic][0][0]
        cls = published[schema.name]
        assert schema.encoding == "protobuf"
        files = {f.name: f for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file}
        ref = descriptor_pb2.FileDescriptorProto()
        cls.DESCRIPTOR.file.CopyToProto(ref)
        assert files[ref.name] == ref  # the published definition, byte for byte
        for _, message in by_topic[topic]:
            decoded = cls.FromString(message.data)
            assert decoded.ByteSize() == len(message.data)  # no unknown fields
    tool = [su.SceneUpdate.FromString(m.data) for _, m in by_topic[TOOL_TOPIC]]
    assert 14 <= len(tool) <= 16  # 30 Hz over 0.5 s
    ent = tool[3].entities[0]
    assert ent.frame_id == "tool_tip" and len(ent.spheres) == 1 and ent.spheres[0].size.x == pytest.approx(2e-3)
    assert len(ent.arrows) == 2 and "sigma 1.70" in ent.texts[0].text
    tfs = [ft.FrameTransform.FromString(m.data) for _, m in by_topic[TF_TOPIC]]
    assert (tfs[0].parent_frame_id, tfs[0].child_frame_id) == ("base", "patient")
    assert tfs[1].child_frame_id == "tool_tip" and tfs[1].translation.x == pytest.approx(0.01)
    anatomy = su.SceneUpdate.FromString(by_topic[ANATOMY_TOPIC][0][1].data)
    assert [e.id for e in anatomy.entities] == ["anatomy/tegmen", "anatomy/cortical_bone"]
    tri = anatomy.entities[0].triangles[0]
    assert len(tri.points) == 4 and list(tri.indices) == [0, 1, 2, 0, 1, 3, 0, 2, 3, 1, 2, 3] and tri.color.a == 0.4
    log = lg.Log.FromString(by_topic[LOG_TOPIC][0][1].data)
    assert log.level == 4 and "stale wrist" in log.message


def test_arrow_points_along_the_force():
    from forcectl.io.scene import quaternion_from_x

    for d in ([1.0, 0, 0], [0, 2.0, 0], [-1.0, 0, 0], [0.3, -0.4, 0.5]):
        x, y, z, w = quaternion_from_x(np.array(d))
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(R[:, 0], np.array(d) / np.linalg.norm(d), atol=1e-12)


def test_forcectl_reader_round_trip_and_columns_metadata(recording):
    path, ticks = recording
    r = read_recording(path)
    assert len(r.ticks) == len(ticks) and not r.truncated and r.lost_spans == []
    np.testing.assert_array_equal(r.ticks["tip_patient_1"], [t["tip_patient"][1] for t in ticks])
    assert r.events.iloc[0]["kind"] == "fault" and r.metadata["burr_radius_m"] == 1e-3


def test_column_names_that_are_not_identifiers(tmp_path):
    path = tmp_path / "odd.mcap"
    with SessionRecorder(path, {}) as rec:
        rec.write_tick({"t": 0.0, "a-b": 1.0, "2x": 2.0})
    df = read_recording(path).ticks
    assert list(df.columns) == ["t", "a-b", "2x"] and df["2x"].iloc[0] == 2.0


def test_non_canonical_protobuf_layout_reads_through_the_generic_path(tmp_path):
    """A tick channel written by another protobuf writer (fields in another order) still decodes."""
    from mcap.writer import Writer

    from forcectl.io.tickcodec import tick_schema

    schema = tick_schema(["t", "sigma", "regime"], ["number", "number", "string"])
    Tick = _classes(schema, "forcectl.Tick")
    path = tmp_path / "other.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("forcectl", {"json": json.dumps({"from": "elsewhere"})})
        sid = w.register_schema("forcectl.Tick", "protobuf", schema)
        cid = w.register_channel(TICK_TOPIC, "protobuf", sid)
        for i in range(5):
            m = Tick(t=i * 0.002, sigma=0.7 if i else 0.0, regime="contact")
            # reversed field order: valid protobuf, not forcectl's own layout
            data = b"".join(Tick(**{f: getattr(m, f)}).SerializeToString() for f in ("regime", "sigma", "t"))
            w.add_message(cid, log_time=i, data=data, publish_time=i)
        w.finish()
    df = read_recording(path).ticks
    assert df["sigma"].tolist() == [0.0, 0.7, 0.7, 0.7, 0.7] and df["regime"].iloc[2] == "contact"
    assert df["t"].iloc[4] == pytest.approx(0.008)


def test_earlier_grouped_field_order_reads_on_the_fast_path(tmp_path, monkeypatch):
    """Recordings of earlier versions grouped the numeric fields by type: still read, without the protobuf fallback."""
    import struct

    from mcap.writer import Writer

    from forcectl.io import tickcodec
    from forcectl.io.tickcodec import COLUMNS_KEY, FIRST_FIELD, tick_schema

    cols = ["t", "flag", "n", "sigma", "regime"]
    types = ["number", "boolean", "integer", "number", "string"]
    schema = tick_schema(cols, types)
    Tick = _classes(schema, "forcectl.Tick")

    def tag(i, wire):
        return bytes([(((FIRST_FIELD + i) << 3) | wire) & 0x7F | 0x80, ((FIRST_FIELD + i) << 3) >> 7])

    path = tmp_path / "grouped.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.add_metadata("forcectl", {"json": json.dumps({"old": True})})
        sid = w.register_schema("forcectl.Tick", "protobuf", schema)
        cid = w.register_channel(TICK_TOPIC, "protobuf", sid, {COLUMNS_KEY: json.dumps(cols)})
        for k in range(4):
            t, sigma, n, flag = 0.002 * k, 0.5 + k, 3 - k, k % 2 == 1
            # doubles (t, sigma), then sfixed64 (n), then bools (flag), then the string: the earlier layout
            data = tag(0, 1) + struct.pack("<d", t) + tag(3, 1) + struct.pack("<d", sigma)
            data += tag(2, 1) + struct.pack("<q", n) + tag(1, 0) + bytes([flag]) + tag(4, 2) + b"\x07contact"
            m = Tick.FromString(data)
            assert (m.t, m.sigma, m.n, m.flag, m.regime) == (t, sigma, n, flag, "contact")  # valid protobuf
            w.add_message(cid, log_time=k, data=data, publish_time=k)
        w.finish()

    def no_fallback(*args):
        raise AssertionError("the grouped layout went to the protobuf fallback")

    monkeypatch.setattr(tickcodec, "_decode_generic", no_fallback)
    df = read_recording(path).ticks
    assert df["sigma"].tolist() == [0.5, 1.5, 2.5, 3.5] and df["n"].tolist() == [3, 2, 1, 0]
    assert df["flag"].tolist() == [False, True, False, True] and set(df["regime"]) == {"contact"}


def test_tick_messages_are_fixed_width_in_column_order(recording):
    """Every numeric field is written (zeros too) in column order: one byte layout for every tick."""
    from mcap.reader import make_reader

    from forcectl.io.tickcodec import FIRST_FIELD

    path, ticks = recording
    with open(path, "rb") as fh:
        msgs = list(make_reader(fh).iter_messages(topics=[TICK_TOPIC]))
    Tick = _classes(msgs[0][0].data, "forcectl.Tick")
    numeric = [f for f in Tick.DESCRIPTOR.fields if f.type != 9]  # all but strings
    first = msgs[0][2].data
    pos, seen, tags = 0, [], []
    for f in numeric:
        key = int.from_bytes(first[pos : pos + 2], "little")
        seen.append(((key & 0x7F) | ((key >> 8) << 7)) >> 3)
        tags.append(pos)
        pos += 2 + (1 if f.type == 8 else 8)
    assert seen == [f.number for f in numeric] and seen == sorted(seen) and seen[0] == FIRST_FIELD
    assert any(t["injury_tegmen"] == 0 for t in ticks)  # zero values are in the fixed part too
    for _, _, m in msgs:
        assert all(m.data[p : p + 2] == first[p : p + 2] for p in tags)
        assert Tick.FromString(m.data[pos:]).ListFields() == [
            (f, v) for f, v in Tick.FromString(m.data).ListFields() if f.type == 9
        ]  # after the fixed part: the non-empty strings only
