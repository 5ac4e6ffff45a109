"""The tool and tip-transform messages laid out by hand equal the protobuf library's serialisation."""

import math

import numpy as np
import pytest

from forcectl.io.scene import TF_TOPIC, TOOL_TOPIC, SceneWriter, _quat_from_matrix, quaternion_from_x
from forcectl.io.toolwire import varint

pytest.importorskip("foxglove_schemas_protobuf")

COLUMNS = ["t", "tip_patient_0", "tip_patient_1", "tip_patient_2", "F_T_0", "F_T_1", "F_T_2"]
COLUMNS += ["F_H_0", "F_H_1", "F_H_2", "sigma", "regime", "operating", "q_0", "q_1"]
ARROW_RGBA = {"F_T": (0.9, 0.1, 0.1, 1.0), "F_H": (0.1, 0.3, 0.9, 1.0)}


def _reference(ns, tip, quat, row, R_tb, burr=1e-3, scale=0.01, labels=True, shaft_len=0.03, shaft_d=2.35e-3):
    """The two messages built through the protobuf classes (the recorder's earlier encoder)."""
    from foxglove_schemas_protobuf import FrameTransform_pb2, SceneUpdate_pb2

    sec, nanos = divmod(ns, 1_000_000_000)
    tf = FrameTransform_pb2.FrameTransform(parent_frame_id="patient", child_frame_id="tool_tip")
    tf.timestamp.seconds, tf.timestamp.nanos = sec, nanos
    tf.translation.x, tf.translation.y, tf.translation.z = tip
    tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = quat
    su = SceneUpdate_pb2.SceneUpdate()
    ent = su.entities.add(frame_id="tool_tip", id="tool", frame_locked=True)
    ent.timestamp.seconds, ent.timestamp.nanos = sec, nanos
    d = 2 * burr
    sph = ent.spheres.add()
    sph.pose.orientation.w = 1.0
    sph.size.x = sph.size.y = sph.size.z = d
    sph.color.r, sph.color.g, sph.color.b, sph.color.a = (0.75, 0.75, 0.8, 1.0)
    shaft = ent.cylinders.add()
    shaft.pose.position.z = shaft_len / 2
    shaft.pose.orientation.w = 1.0
    shaft.size.x = shaft.size.y = shaft_d
    shaft.size.z = shaft_len
    shaft.bottom_scale = shaft.top_scale = 1.0
    shaft.color.r, shaft.color.g, shaft.color.b, shaft.color.a = (0.55, 0.55, 0.6, 1.0)
    c = {n: i for i, n in enumerate(COLUMNS)}
    for name in ("F_T", "F_H"):
        arrow = ent.arrows.add()
        arrow.shaft_diameter = 0.15 * d
        arrow.head_diameter = 0.4 * d
        arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = ARROW_RGBA[name]
        v = [row[c[f"{name}_{i}"]] for i in range(3)]
        # the same operation order as the recorder: r0*v0 + r1*v1 + r2*v2
        p = [R_tb[r][0] * v[0] + R_tb[r][1] * v[1] + R_tb[r][2] * v[2] for r in range(3)]
        n = math.sqrt(p[0] * p[0] + p[1] * p[1] + p[2] * p[2])
        length = n * scale if math.isfinite(n) else 0.0
        o = arrow.pose.orientation
        o.x, o.y, o.z, o.w = quaternion_from_x(p) if length > 0 else (0.0, 0.0, 0.0, 1.0)
        arrow.shaft_length = 0.7 * length
        arrow.head_length = 0.3 * length
    if labels:
        text = ent.texts.add(billboard=True, font_size=14, scale_invariant=True)
        text.pose.position.z = 3 * d
        text.pose.orientation.w = 1.0
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        sigma, regime, operating = row[c["sigma"]], row[c["regime"]], row[c["operating"]]
        text.text = f"sigma {sigma:.2f}  regime {regime or '-'}  operating {operating or '-'}"
    return tf.SerializeToString(), su.SerializeToString()


def _row(t, rng, zero_force=False, special=None):
    row = [t, *rng.standard_normal(3).tolist(), *rng.standard_normal(6).tolist(), 0.7, "contact", "", 0.01, -0.02]
    if zero_force:
        row[4:7] = [0.0, 0.0, 0.0]
    if special is not None:
        row[1:10] = special
    return row


def _decode_records(block):
    from forcectl.io._mcap import MESSAGE_HEADER

    out = []
    for o in block.offsets.tolist():
        head = MESSAGE_HEADER.unpack_from(block.data, o)
        out.append(block.data[o + MESSAGE_HEADER.size : o + 9 + head[1]])
    return out


@pytest.mark.parametrize("robot", [False, True])
def test_messages_equal_the_protobuf_serialisation_byte_for_byte(robot):
    rng = np.random.default_rng(3)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rotation = (lambda q: R @ np.diag([1.0, -1.0, -1.0])) if robot else None
    meta = {"T_base_from_patient": np.eye(4).tolist(), "burr_radius_m": 1e-3}
    w = SceneWriter(meta, scene_rate_hz=1000.0, tool_rotation=rotation)
    w.set_columns(COLUMNS)
    specials = [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],  # everything zero: omitted fields, no arrow length
        [-0.0, 1.0, -0.0, -1.0, 0.0, 0.0, math.nan, 0.0, 0.0],  # -0.0 kept as its bits, a NaN force
        [1e-3, 2e-3, 3e-3, 0.0, 0.0, 2.0, math.inf, 1.0, 0.0],  # a force along +z, an infinite one
        [1e-3, 2e-3, 3e-3, -1.0, 0.0, 0.0, 0.0, 5.0, 0.0],  # a force along -x: the half-turn quaternion
    ]
    rows = [_row(0.0, rng, special=specials[0])]  # t = 0: an empty timestamp
    rows += [_row(1e-3 * k, rng, special=specials[k]) for k in range(1, len(specials))]
    rows += [_row(2.5 + 1e-3 * k, rng, zero_force=k % 2 == 0) for k in range(20)]  # seconds > 0
    rows[-1][11] = ""  # an empty regime: "-" in the label
    blocks = w.tool_blocks(rows, 0, {TF_TOPIC: 3, TOOL_TOPIC: 4}, 1)
    tfs, tools = _decode_records(blocks[0]), _decode_records(blocks[1])
    assert len(tfs) == len(tools) == len(rows)
    for row, tf_bytes, tool_bytes in zip(rows, tfs, tools, strict=True):
        ns = int(row[0] * 1e9) if row[0] > 0 else 0
        if robot:
            R_bt = np.asarray(rotation(np.array(row[13:15])))
            quat, R_tb = _quat_from_matrix(w.R_patient_from_base @ R_bt), R_bt.T.tolist()
        else:
            quat, R_tb = _quat_from_matrix(np.eye(3)), np.eye(3).tolist()
        ref_tf, ref_tool = _reference(ns, row[1:4], quat, row, R_tb)
        assert tf_bytes == ref_tf
        assert tool_bytes == ref_tool


def test_varint_matches_protobuf():
    from google.protobuf.internal import encoder

    for v in (0, 1, 127, 128, 300, 2**31 - 1, 999_999_999, 2**40 + 5):
        out = []
        encoder._VarintEncoder()(out.append, v, True)  # noqa: SLF001 - the library's own varint writer
        assert varint(v) == b"".join(out)


def test_due_ticks_are_the_first_finite_tip_a_period_after_the_last():
    """The bisection picks the ticks of a linear scan: due once 1 / rate after the last drawn, tip finite."""
    from forcectl.io._mcap import MESSAGE_HEADER

    rng = np.random.default_rng(5)
    rows = [_row(0.002 * k, rng) for k in range(400)]
    for k in (0, 1, 17, 18, 19, 40, 200, 399):  # non-finite tips: skipped, the next tick takes their place
        rows[k][1 + k % 3] = math.nan if k % 2 else math.inf
    for k in range(120, 131):  # equal times
        rows[k][0] = rows[120][0]
    want, next_t = [], -math.inf
    for k, row in enumerate(rows):
        if row[0] >= next_t and all(math.isfinite(v) for v in row[1:4]):
            want.append(k)
            next_t = row[0] + 1 / 30
    w = SceneWriter({"burr_radius_m": 1e-3}, scene_rate_hz=30.0)
    w.set_columns(COLUMNS)
    got = []
    for lo in range(0, len(rows), 37):  # chunks of any size: the due time carries over
        blocks = w.tool_blocks(rows[lo : lo + 37], 0, {TF_TOPIC: 3, TOOL_TOPIC: 4}, 1)
        for o in blocks[0].offsets.tolist() if blocks else ():
            ns = MESSAGE_HEADER.unpack_from(blocks[0].data, o)[4]
            got.append(next(k for k, r in enumerate(rows) if (int(r[0] * 1e9) if r[0] > 0 else 0) == ns))
    assert got == want and len(want) > 20
