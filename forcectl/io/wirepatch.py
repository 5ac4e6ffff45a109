"""Protobuf messages of a fixed layout, written by patching their numbers into serialised bytes.

The scene's tool and tip-transform messages (:mod:`forcectl.io.scene`) have the
same structure every time: only their ``double`` fields, their timestamp and one
text change. A protobuf ``double`` is eight little-endian bytes after its tag
(wire type fixed64), so a message serialised once with a distinct non-zero
sentinel in every changing field (proto3 omits zero scalars: a zero would leave
no bytes to find) has one byte offset per field; each later message is those
bytes with its numbers written at their offsets. Fields at +0.0 are omitted as
protobuf does (one layout per pattern of zero fields, see
:class:`DoubleTemplate`), so the bytes are protobuf's own. The variable-length
parts (timestamps: varints; strings) are assembled around the patched bytes by
the helpers below.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any

from forcectl.errors import ConfigError

_DOUBLE = struct.Struct("<d")
_FIXED64 = 1
LEN = 2  # wire type of length-delimited fields


def _varint(value: int) -> bytes:
    out = bytearray()
    while value >= 0x80:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


_VARINTS = [_varint(n) for n in range(1 << 14)]  # the one- and two-byte varints, looked up


def varint(value: int) -> bytes:
    """The protobuf base-128 varint of a non-negative integer."""
    return _VARINTS[value] if value < 16384 else _varint(value)


def field_tag(field_number: int, wire_type: int) -> bytes:
    """The key (tag) bytes of a field."""
    return varint((field_number << 3) | wire_type)


def length_delimited(tag: bytes, payload: bytes) -> bytes:
    """A length-delimited field (sub-message, string, bytes) with its ``tag`` bytes."""
    n = len(payload)
    return tag + (_VARINTS[n] if n < 16384 else _varint(n)) + payload


def timestamp_field(tag: bytes, ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` field (``seconds`` 1, ``nanos`` 2) of ``ns`` >= 0 nanoseconds.

    Zero parts are omitted as protobuf does; the field itself is always present (as a
    timestamp set to zero in Python is).
    """
    seconds, nanos = divmod(ns, 1_000_000_000)
    body = (b"\x08" + varint(seconds) if seconds else b"") + (b"\x10" + varint(nanos) if nanos else b"")
    return tag + _VARINTS[len(body)] + body


class DoubleTemplate:
    """A message whose ``double`` fields are written into serialised bytes of its layout.

    protobuf omits a field whose value is +0.0 (its bits all zero; -0.0 is written), which
    shortens the message and its enclosing ones: the serialised layout depends on which slots
    are +0.0. One layout is serialised through protobuf per such zero pattern, when first met
    (at most ``max_layouts`` kept; past that the cache starts afresh), so that every message is
    byte for byte protobuf's own serialisation.

    Args:
        make: ``() -> (message, slots)``: a fresh protobuf message with every fixed part set and
            ``slots``, the ``(sub-message, field name)`` of each changing ``double`` field, in
            the order of the values given to :meth:`render` (each sub-message one reached from
            ``message``). The slots are set by the template (sentinels, or 0.0).
        max_layouts: Zero patterns kept.

    Raises:
        ConfigError: When a slot is not a ``double`` field with a one-byte tag, or its sentinel's
            bytes are not found exactly once after that tag.
    """

    def __init__(self, make: Callable[[], tuple[Any, Sequence[tuple[Any, str]]]], max_layouts: int = 64):
        self._make = make
        self.max_layouts = max_layouts
        self.n_slots = len(make()[1])
        self._values = struct.Struct(f"<{self.n_slots}d")
        self._layouts: dict[tuple[bool, ...] | None, tuple[struct.Struct, list[Any], tuple[int, ...]]] = {}

    def layout(self, zero: tuple[bool, ...] | None) -> tuple[struct.Struct, list[Any], tuple[int, ...]]:
        """The layout with the slots flagged in ``zero`` at +0.0 (None: no slot at +0.0).

        Returns:
            A ``struct`` of the message (its constant runs as ``Ns`` fields, each written slot as
            ``d``), its argument list with the constant runs in place (every other item, from the
            first) and the slots written, in order.
        """
        message, slots = self._make()
        zero = (False,) * len(slots) if zero is None else zero
        if len(slots) != len(zero):
            raise ConfigError("zero", zero, f"one flag per slot expected ({len(slots)} slots)")
        sentinels = []
        for k, ((sub, name), is_zero) in enumerate(zip(slots, zero, strict=True)):
            field = sub.DESCRIPTOR.fields_by_name.get(name)
            if field is None or field.type != field.TYPE_DOUBLE or field.number >= 16:
                raise ConfigError("slots", name, f"not a double field of {sub.DESCRIPTOR.full_name} with a 1-byte tag")
            value = 0.0 if is_zero else 1.0 + (k + 1) * 2.0**-40 + 2.0**-51  # distinct, non-zero, unlikely elsewhere
            setattr(sub, name, value)
            if not is_zero:
                sentinels.append((k, value, (field.number << 3) | _FIXED64))
        data = bytes(message.SerializeToString())
        found = []
        for k, value, tag in sentinels:
            pattern = _DOUBLE.pack(value)
            at = data.find(pattern)
            if at < 1 or data.find(pattern, at + 1) != -1 or data[at - 1] != tag:
                raise ConfigError("message", message.DESCRIPTOR.full_name, f"sentinel {value!r} not found once")
            found.append((at, k))
        found.sort()
        fmt, args, start = "<", [], 0
        for at, _ in found:
            fmt += f"{at - start}sd"
            args += [data[start:at], 0.0]
            start = at + 8
        fmt += f"{len(data) - start}s"
        args.append(data[start:])
        return struct.Struct(fmt), args, tuple(k for _, k in found)

    def render(self, values: Sequence[float]) -> bytes:
        """The message's bytes with ``values`` in the slots (same order as the slots)."""
        bits = memoryview(self._values.pack(*values)).cast("Q")
        zero = tuple([b == 0 for b in bits]) if 0 in bits else None  # +0.0 only: -0.0 is written
        found = self._layouts.get(zero)
        if found is None:
            if len(self._layouts) >= self.max_layouts:
                self._layouts.clear()
            found = self._layouts[zero] = self.layout(zero)
        packer, args, written = found
        args[1::2] = values if zero is None else [values[k] for k in written]
        return bytes(packer.pack(*args))


__all__ = ["LEN", "DoubleTemplate", "field_tag", "length_delimited", "timestamp_field", "varint"]
