"""The scene's tool and tip-transform messages written as protobuf wire bytes by one compiled kernel.

At ``scene_rate_hz`` a recording writes two scene messages (:mod:`forcectl.io.scene`): the
``patient -> tool_tip`` ``foxglove.FrameTransform`` and the tool's ``foxglove.SceneUpdate``
(burr, shaft, the F_T and F_H arrows, the label). Setting the fields of protobuf message
objects from Python cost about a third of a tick's whole recording, and laying the bytes
out in Python (a function call per field) cost more still, so one kernel writes every
message of a chunk, MCAP record headers included: everything that does not change (frame
names, the burr and shaft, colours, diameters, the text's style) is serialised once by the
protobuf library (:class:`ToolWire`); per message the kernel encodes the timestamp, the tip,
the tool frame's quaternion, the force arrows (rotated into the tool frame, their
orientation and length) and copies the label text formatted in Python.

The bytes are the protobuf library's own serialisation of the same message (fields in
field-number order, zero scalars left out as proto3 does, a ``-0.0`` kept as its bits):
``tests/io/test_io_toolwire.py`` compares them byte for byte with messages built through the
protobuf classes. Field numbers are read from the published descriptors of
``foxglove-schemas-protobuf``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import accumulate
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ._mcap import MESSAGE_HEADER, MessageBlock

_WIRE_I64, _WIRE_LEN = 1, 2
#: Columns of one scene instant in the kernel's input row: the tip (patient frame) [m], the
#: tool frame's rotation quaternion (x, y, z, w), R_tool_from_base (row-major), then 3 force
#: components [N] (base axes) per arrow.
TIP, ROTATION, R_TOOL, FORCES = 0, 3, 7, 16
#: Index of each field key in the kernel's ``keys`` array.
(
    _K_STAMP,
    _K_TRANSLATION,
    _K_ROTATION,
    _K_X,
    _K_Y,
    _K_Z,
    _K_W,
    _K_ENTITIES,
    _K_ENT_STAMP,
    _K_ARROWS,
    _K_TEXTS,
    _K_POSE,
    _K_ORIENTATION,
    _K_SHAFT,
    _K_HEAD,
    _K_TEXT,
) = range(16)
_HEAD = MESSAGE_HEADER.size


def varint(value: int) -> bytes:
    """The protobuf base-128 varint of a non-negative integer."""
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _key(message_cls: Any, field: str, wire_type: int) -> int:
    """The one-byte key (field number and wire type) of ``field`` of a protobuf message class."""
    k = (message_cls.DESCRIPTOR.fields_by_name[field].number << 3) | wire_type
    if k >= 0x80:
        raise ValueError(f"field {field} of {message_cls.DESCRIPTOR.full_name} needs a two-byte key")
    return k


def _bytes(data: bytes) -> NDArray[np.uint8]:
    return np.frombuffer(data, dtype=np.uint8).copy()


class ToolWire:
    """The fixed parts of the tool messages, and the kernel call that writes a chunk's messages.

    Args:
        entity_fixed: The tool entity's fields before its arrows (frame, id, frame lock), serialised.
        entity_shapes: The burr and the shaft (the entity's spheres and cylinders), serialised.
        arrows: For each force arrow, its fixed ``(shaft_diameter field, head_diameter and colour
            fields)``, serialised.
        text_style: The label's fields other than its text (pose, billboard, size, colour),
            serialised; None for no label.
        arrow_m_per_N: Arrow length per newton [m/N].
    """

    def __init__(
        self,
        entity_fixed: bytes,
        entity_shapes: bytes,
        arrows: Sequence[tuple[bytes, bytes]],
        text_style: bytes | None,
        arrow_m_per_N: float,
    ):
        from foxglove_schemas_protobuf import (
            ArrowPrimitive_pb2,
            FrameTransform_pb2,
            Pose_pb2,
            Quaternion_pb2,
            SceneEntity_pb2,
            SceneUpdate_pb2,
            TextPrimitive_pb2,
        )

        ft, ent, arrow = (
            FrameTransform_pb2.FrameTransform,
            SceneEntity_pb2.SceneEntity,
            ArrowPrimitive_pb2.ArrowPrimitive,
        )
        quat = Quaternion_pb2.Quaternion
        keys = [
            _key(ft, "timestamp", _WIRE_LEN),
            _key(ft, "translation", _WIRE_LEN),
            _key(ft, "rotation", _WIRE_LEN),
            *(_key(quat, c, _WIRE_I64) for c in "xyzw"),  # Vector3's x, y, z are the same fields 1-3
            _key(SceneUpdate_pb2.SceneUpdate, "entities", _WIRE_LEN),
            _key(ent, "timestamp", _WIRE_LEN),
            _key(ent, "arrows", _WIRE_LEN),
            _key(ent, "texts", _WIRE_LEN),
            _key(arrow, "pose", _WIRE_LEN),
            _key(Pose_pb2.Pose, "orientation", _WIRE_LEN),
            _key(arrow, "shaft_length", _WIRE_I64),
            _key(arrow, "head_length", _WIRE_I64),
            _key(TextPrimitive_pb2.TextPrimitive, "text", _WIRE_LEN),
        ]
        self._keys = np.array(keys, dtype=np.uint8)
        self._tf_fixed = _bytes(ft(parent_frame_id="patient", child_frame_id="tool_tip").SerializeToString())
        self._entity_fixed = _bytes(entity_fixed)
        self._shapes = _bytes(entity_shapes)
        parts = [p for pair in arrows for p in pair]
        self._arrow_parts = _bytes(b"".join(parts))
        self._arrow_offsets = np.array([0, *accumulate(len(p) for p in parts)], dtype=np.int64)
        self.n_arrows = len(arrows)
        self.has_text = text_style is not None
        self._style = _bytes(text_style or b"")
        self.arrow_m_per_N = float(arrow_m_per_N)
        self.width = FORCES + 3 * self.n_arrows
        self._f8 = np.zeros(1, dtype=np.float64)
        fixed = len(self._entity_fixed) + len(self._shapes) + len(self._arrow_parts) + len(self._style)
        # per message: header, length prefixes (<= 5 bytes each), timestamps, doubles; the text on top
        self._tool_cap = _HEAD + fixed + 64 + self.n_arrows * 96
        self._tf_cap = _HEAD + len(self._tf_fixed) + 96

    def blocks(
        self,
        values: NDArray[np.float64],
        times_ns: NDArray[np.uint64],
        texts: Sequence[bytes],
        channels: tuple[int, int],
        seq: int,
    ) -> list[MessageBlock]:
        """The transform and tool message blocks of the scene instants in ``values``.

        Args:
            values: (m, :attr:`width`) rows: tip, rotation, R_tool_from_base, forces (see :data:`TIP`).
            times_ns: Log time of each instant [ns].
            texts: The label of each instant, UTF-8 (ignored without a label style).
            channels: The transform's and the tool's MCAP channel ids.
            seq: Sequence number of the first transform (its tool message gets ``seq + 1``, ...).
        """
        m = len(times_ns)
        text = np.frombuffer(b"".join(texts), dtype=np.uint8) if self.has_text else np.zeros(0, dtype=np.uint8)
        text_off = np.zeros(m + 1, dtype=np.int64)
        if self.has_text:
            text_off[1:] = list(accumulate(len(t) for t in texts))
        tf_out = np.empty(m * self._tf_cap, dtype=np.uint8)
        tool_out = np.empty(m * self._tool_cap + len(text) + 8 * m, dtype=np.uint8)
        tf_off = np.empty(m, dtype=np.uint64)
        tool_off = np.empty(m, dtype=np.uint64)
        tf_len, tool_len = _tool_records(
            values,
            times_ns.view(np.int64),  # int64 in the kernel: numba mixes uint64 and int64 into floats
            text,
            text_off,
            self._keys,
            self._tf_fixed,
            self._entity_fixed,
            self._shapes,
            self._arrow_parts,
            self._arrow_offsets,
            self._style,
            self.has_text,
            self.arrow_m_per_N,
            channels[0],
            channels[1],
            seq,
            tf_out,
            tool_out,
            tf_off,
            tool_off,
            self._f8,
        )
        return [
            MessageBlock(channels[0], tf_out[:tf_len].tobytes(), times_ns, tf_off),
            MessageBlock(channels[1], tool_out[:tool_len].tobytes(), times_ns, tool_off),
        ]


# ---------------------------------------------------------------------- the kernel
@njit
def _uint(out: Any, pos: int, value: int, n: int) -> None:
    """``value`` as ``n`` little-endian bytes at ``pos``."""
    for i in range(n):
        out[pos + i] = (value >> (8 * i)) & 0xFF


@njit
def _varint(out: Any, pos: int, value: int) -> int:
    while value >= 0x80:
        out[pos] = (value & 0x7F) | 0x80
        value >>= 7
        pos += 1
    out[pos] = value
    return pos + 1


@njit
def _open(out: Any, pos: int, key: int) -> int:
    """Start a length-delimited field: its key, one byte kept for the length; returns the length's position."""
    out[pos] = key
    return pos + 1


@njit
def _close(out: Any, start: int, end: int) -> int:
    """Write the length of the body ``start + 1 .. end`` at ``start`` (the body moved if it needs more bytes)."""
    n = end - start - 1
    if n < 0x80:
        out[start] = n
        return end
    size = 1
    v = n
    while v >= 0x80:
        v >>= 7
        size += 1
    for i in range(end - 1, start, -1):
        out[i + size - 1] = out[i]
    _varint(out, start, n)
    return end + size - 1


@njit
def _double(out: Any, pos: int, key: int, value: float, f8: Any) -> int:
    """A double field, or nothing when its bits are zero (+0.0, as proto3 leaves it out)."""
    f8[0] = value
    bits = f8.view(np.uint64)[0]
    if bits == 0:
        return pos
    out[pos] = key
    b = f8.view(np.uint8)
    for i in range(8):
        out[pos + 1 + i] = b[i]
    return pos + 9


@njit
def _copy(out: Any, pos: int, src: Any, lo: int, hi: int) -> int:
    """``src[lo:hi]`` into ``out`` at ``pos``; returns the end (a loop from 0 over views: a block copy)."""
    dst = out[pos : pos + hi - lo]
    part = src[lo:hi]
    for i in range(hi - lo):
        dst[i] = part[i]
    return pos + hi - lo


@njit
def _stamp(out: Any, pos: int, key: int, ns: int) -> int:
    """A ``google.protobuf.Timestamp`` field of ``ns`` nanoseconds (zero seconds or nanos left out)."""
    s = _open(out, pos, key)
    p = s + 1
    sec, nanos = ns // 1_000_000_000, ns % 1_000_000_000
    if sec:
        out[p] = 0x08
        p = _varint(out, p + 1, sec)
    if nanos:
        out[p] = 0x10
        p = _varint(out, p + 1, nanos)
    return _close(out, s, p)


@njit
def _quaternion(out: Any, pos: int, keys: Any, x: float, y: float, z: float, w: float, f8: Any) -> int:
    pos = _double(out, pos, keys[_K_X], x, f8)
    pos = _double(out, pos, keys[_K_Y], y, f8)
    pos = _double(out, pos, keys[_K_Z], z, f8)
    return _double(out, pos, keys[_K_W], w, f8)


@njit
def _header(out: Any, start: int, end: int, channel: int, seq: int, ns: int) -> None:
    """The MCAP message header of the record ``start .. end`` (log time as publish time)."""
    out[start] = 5
    _uint(out, start + 1, end - start - 9, 8)
    _uint(out, start + 9, channel, 2)
    _uint(out, start + 11, seq & 0xFFFFFFFF, 4)
    _uint(out, start + 15, ns, 8)
    _uint(out, start + 23, ns, 8)


@njit
def _arrow(out: Any, pos: int, keys: Any, row: Any, col: int, length_per_N: float, f8: Any) -> tuple[int, float]:
    """The orientation field of one force arrow (rotated into the tool frame); returns the arrow's length [m]."""
    v0, v1, v2 = row[col], row[col + 1], row[col + 2]
    r = R_TOOL
    p0 = row[r] * v0 + row[r + 1] * v1 + row[r + 2] * v2
    p1 = row[r + 3] * v0 + row[r + 4] * v1 + row[r + 5] * v2
    p2 = row[r + 6] * v0 + row[r + 7] * v1 + row[r + 8] * v2
    n = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
    length = n * length_per_N if math.isfinite(n) else 0.0
    qx, qy, qz, qw = 0.0, 0.0, 0.0, 1.0
    if length > 0:  # the half-way quaternion rotating +x onto p (scene.quaternion_from_x)
        c = p0 / n
        if c < -1 + 1e-12:
            qx, qy, qz, qw = 0.0, 0.0, 1.0, 0.0
        else:
            qy, qz, qw = -p2 / n, p1 / n, 1.0 + c
            m = math.sqrt(qy * qy + qz * qz + qw * qw)
            qy, qz, qw = qy / m, qz / m, qw / m
    s_pose = _open(out, pos, keys[_K_POSE])
    s_orient = _open(out, s_pose + 1, keys[_K_ORIENTATION])
    p = _quaternion(out, s_orient + 1, keys, qx, qy, qz, qw, f8)
    p = _close(out, s_orient, p)
    return _close(out, s_pose, p), length


@njit
def _tool_records(
    values: Any,
    times_ns: Any,
    text: Any,
    text_off: Any,
    keys: Any,
    tf_fixed: Any,
    entity_fixed: Any,
    shapes: Any,
    arrow_parts: Any,
    arrow_off: Any,
    style: Any,
    has_text: bool,
    length_per_N: float,
    tf_channel: int,
    tool_channel: int,
    seq: int,
    tf_out: Any,
    tool_out: Any,
    tf_off: Any,
    tool_off: Any,
    f8: Any,
) -> tuple[int, int]:
    """Every transform and tool record of a chunk's scene instants; returns the two blocks' byte lengths."""
    n_arrows = (len(arrow_off) - 1) // 2
    tp = 0
    op = 0
    for k in range(len(times_ns)):
        row = values[k]
        ns = times_ns[k]
        # patient -> tool_tip
        tf_off[k] = tp
        p = _stamp(tf_out, tp + _HEAD, keys[_K_STAMP], ns)
        p = _copy(tf_out, p, tf_fixed, 0, len(tf_fixed))
        s = _open(tf_out, p, keys[_K_TRANSLATION])
        p = _double(tf_out, s + 1, keys[_K_X], row[TIP], f8)
        p = _double(tf_out, p, keys[_K_Y], row[TIP + 1], f8)
        p = _double(tf_out, p, keys[_K_Z], row[TIP + 2], f8)
        p = _close(tf_out, s, p)
        s = _open(tf_out, p, keys[_K_ROTATION])
        q = ROTATION
        p = _quaternion(tf_out, s + 1, keys, row[q], row[q + 1], row[q + 2], row[q + 3], f8)
        p = _close(tf_out, s, p)
        _header(tf_out, tp, p, tf_channel, seq + 2 * k, ns)
        tp = p
        # the tool's SceneUpdate: one entity
        tool_off[k] = op
        s_ent = _open(tool_out, op + _HEAD, keys[_K_ENTITIES])
        p = _stamp(tool_out, s_ent + 1, keys[_K_ENT_STAMP], ns)
        p = _copy(tool_out, p, entity_fixed, 0, len(entity_fixed))
        for a in range(n_arrows):
            s = _open(tool_out, p, keys[_K_ARROWS])
            p, length = _arrow(tool_out, s + 1, keys, row, FORCES + 3 * a, length_per_N, f8)
            p = _double(tool_out, p, keys[_K_SHAFT], 0.7 * length, f8)
            p = _copy(tool_out, p, arrow_parts, arrow_off[2 * a], arrow_off[2 * a + 1])
            p = _double(tool_out, p, keys[_K_HEAD], 0.3 * length, f8)
            p = _copy(tool_out, p, arrow_parts, arrow_off[2 * a + 1], arrow_off[2 * a + 2])
            p = _close(tool_out, s, p)
        p = _copy(tool_out, p, shapes, 0, len(shapes))
        if has_text:
            s = _open(tool_out, p, keys[_K_TEXTS])
            p = _copy(tool_out, s + 1, style, 0, len(style))
            if text_off[k + 1] > text_off[k]:
                s_text = _open(tool_out, p, keys[_K_TEXT])
                p = _copy(tool_out, s_text + 1, text, text_off[k], text_off[k + 1])
                p = _close(tool_out, s_text, p)
            p = _close(tool_out, s, p)
        p = _close(tool_out, s_ent, p)
        _header(tool_out, op, p, tool_channel, seq + 2 * k + 1, ns)
        op = p
    return tp, op
