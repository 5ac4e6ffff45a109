"""The scene's tool and tip-transform messages written by patching templates: protobuf's own bytes."""

import math

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.io.scene import TF_TOPIC, TOOL_TOPIC, SceneWriter
from forcectl.io.wirepatch import DoubleTemplate, timestamp_field, varint

pytest.importorskip("foxglove_schemas_protobuf")

COLUMNS = ["t", *(f"tip_patient_{i}" for i in range(3)), *(f"F_T_{i}" for i in range(3))]
COLUMNS += [*(f"F_H_{i}" for i in range(3)), "sigma", "regime", "operating", *(f"q_{i}" for i in range(5))]


def _writer(**kw):
    meta = {"T_base_from_patient": np.eye(4).tolist(), "burr_radius_m": 1e-3}
    w = SceneWriter(meta, **kw)
    w.set_columns(COLUMNS)
    return w


def _value(rng):
    """Random doubles with many exact zeros, negative zeros and extreme magnitudes."""
    kind = rng.integers(6)
    return [0.0, -0.0, float(rng.standard_normal()), -float(rng.standard_normal()) * 1e-300, 1e300, 1.0][kind]


def _ns(rng):
    return int(rng.choice([0, 1, 999_999_999, 1_000_000_000, int(rng.integers(0, 2**62))]))


def _decoded(cls, data):
    m = cls.FromString(data)
    return m, m.SerializeToString(deterministic=True)


def test_varint_and_timestamp_are_protobufs():
    from foxglove_schemas_protobuf import FrameTransform_pb2
    from google.protobuf.internal.encoder import _VarintBytes

    for n in (0, 1, 127, 128, 300, 2**31, 2**63 - 1):
        assert varint(n) == _VarintBytes(n)
    for ns in (0, 5, 1_000_000_000, 1_500_000_000, 123 * 10**15 + 7):
        ft = FrameTransform_pb2.FrameTransform()
        ft.timestamp.seconds, ft.timestamp.nanos = divmod(ns, 1_000_000_000)
        assert timestamp_field(b"\x0a", ns) == ft.SerializeToString()


@pytest.mark.parametrize("labels", [True, False])
def test_patched_messages_equal_protobuf_built_ones_for_random_values(labels):
    from foxglove_schemas_protobuf import FrameTransform_pb2, SceneUpdate_pb2

    rng = np.random.default_rng(3)
    w = _writer()
    if not labels:
        w._label_cols = []
        w._build_templates()
    n_tool = len(w._tool_slots)
    assert n_tool == 12  # two arrows: orientation and two lengths each
    for _ in range(400):
        ns = _ns(rng)
        tf_values = [_value(rng) for _ in range(7)]
        tool_values = [_value(rng) for _ in range(n_tool)]
        label = "".join(rng.choice(list("sigma 0.5 é-")) for _ in range(int(rng.integers(0, 200)))) if labels else ""
        tf_wire, tf_pb = w._tf_wire(ns, tf_values), w._tf_protobuf(ns, tf_values)
        assert tf_wire == tf_pb
        tool_wire, tool_pb = w._tool_wire(ns, tool_values, label), w._tool_protobuf(ns, tool_values, label)
        assert tool_wire == tool_pb
        (m_wire, b_wire), (m_pb, b_pb) = (_decoded(FrameTransform_pb2.FrameTransform, d) for d in (tf_wire, tf_pb))
        assert m_wire == m_pb and b_wire == b_pb
        got = [m_wire.translation.x, m_wire.translation.y, m_wire.translation.z]
        got += [m_wire.rotation.x, m_wire.rotation.y, m_wire.rotation.z, m_wire.rotation.w]
        assert [(v, math.copysign(1, v)) for v in got] == [(v, math.copysign(1, v)) for v in tf_values]
        ent = SceneUpdate_pb2.SceneUpdate.FromString(tool_wire).entities[0]
        assert ent.timestamp.seconds * 1_000_000_000 + ent.timestamp.nanos == ns
        got = []
        for a in ent.arrows:
            o = a.pose.orientation
            got += [o.x, o.y, o.z, o.w, a.shaft_length, a.head_length]
        assert [(v, math.copysign(1, v)) for v in got] == [(v, math.copysign(1, v)) for v in tool_values]
        assert [t.text for t in ent.texts] == ([label] if labels else [])


def test_tool_blocks_equal_the_protobuf_path(monkeypatch):
    """A whole recording's scene blocks (zero, negative-zero and NaN forces, a robot's tool axes) as before."""
    from forcectl.admittance.kinematics import RobotModel

    robot = RobotModel.rems()
    rng = np.random.default_rng(5)
    rows = []
    for k in range(2000):
        row = [0.0] * len(COLUMNS)
        row[0] = 0.002 * k
        row[1:4] = (rng.standard_normal(3) * 0.01).tolist()
        forces = rng.standard_normal(6).tolist()
        for j in range(6):
            forces[j] = [0.0, -0.0, math.nan, forces[j]][int(rng.integers(4))]
        row[4:10] = forces
        row[10] = float(rng.random())
        row[11] = str(rng.choice(["free", "contact", ""]))
        row[12] = str(rng.choice(["tegmen", "", "sigmoid_sinus"]))
        row[13:18] = (0.05 * rng.standard_normal(5)).tolist()
        rows.append(row)
    channels = {TF_TOPIC: 3, TOOL_TOPIC: 4}
    for rotation in (None, lambda q: robot.tool_pose(q)[1]):
        patched = _writer(tool_rotation=rotation)
        ref = _writer(tool_rotation=rotation)
        monkeypatch.setattr(ref, "_tf_wire", ref._tf_protobuf)
        monkeypatch.setattr(ref, "_tool_wire", ref._tool_protobuf)
        for lo in range(0, len(rows), 50):
            got = patched.tool_blocks(rows[lo : lo + 50], 0, channels, lo)
            want = ref.tool_blocks(rows[lo : lo + 50], 0, channels, lo)
            assert [(b.channel_id, b.data, b.log_times_ns.tolist(), b.offsets.tolist()) for b in got] == [
                (b.channel_id, b.data, b.log_times_ns.tolist(), b.offsets.tolist()) for b in want
            ]


def test_layout_cache_restarts_and_stays_exact():
    from foxglove_schemas_protobuf import FrameTransform_pb2

    def make():
        ft = FrameTransform_pb2.FrameTransform(parent_frame_id="a")
        return ft, [(ft.translation, "x"), (ft.translation, "y"), (ft.rotation, "w")]

    tpl = DoubleTemplate(make, max_layouts=2)
    rng = np.random.default_rng(1)
    for _ in range(200):
        x, y, w = (_value(rng) for _ in range(3))
        ft = FrameTransform_pb2.FrameTransform(parent_frame_id="a")
        ft.translation.x, ft.translation.y, ft.rotation.w = x, y, w
        assert tpl.render((x, y, w)) == ft.SerializeToString()
        assert len(tpl._layouts) <= 2


def test_template_rejects_a_field_that_is_not_a_double():
    from foxglove_schemas_protobuf import SceneUpdate_pb2

    def make():
        su = SceneUpdate_pb2.SceneUpdate()
        ent = su.entities.add(id="x")
        return su, [(ent, "frame_locked")]

    with pytest.raises(ConfigError, match="frame_locked"):
        DoubleTemplate(make).render([1.0])


@pytest.mark.parametrize("n", [1, 3, 8, 9, 40])
def test_small_message_indexes_equal_the_numpy_layout(monkeypatch, n):
    from forcectl.io import _mcap

    rng = np.random.default_rng(n)
    times = np.sort(rng.integers(0, 2**60, n)).astype(np.uint64)
    offsets = np.cumsum(rng.integers(30, 300, n)).astype(np.uint64) - np.uint64(30)
    block = _mcap.MessageBlock(4, b"x" * int(offsets[-1] + 300), times, offsets)
    for start in (0, 12345):
        got = _mcap._message_index(4, [block], {id(block): start})
        monkeypatch.setattr(_mcap, "_SMALL_INDEX", 0)
        want = _mcap._message_index(4, [block], {id(block): start})
        monkeypatch.undo()
        assert got == want
        entries = np.frombuffer(got[15:], dtype="<u8").reshape(-1, 2)
        assert entries[:, 0].tolist() == times.tolist() and entries[:, 1].tolist() == (offsets + start).tolist()
