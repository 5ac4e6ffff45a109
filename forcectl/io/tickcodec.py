"""The per-tick protobuf message ``forcectl.Tick``: its schema, a batch encoder and a decoder.

One control tick is one protobuf message whose fields are the recording's
flattened columns (``t``, ``q_0``, ..., ``force_norm``, ``sigma``, ``regime``),
so Foxglove's Plot panel plots ``/forcectl/tick.sigma`` directly. The schema is
built from the columns of the first tick: numbers are ``double``, integers
``sfixed64``, booleans ``bool`` and strings ``string``; field numbers follow the
column order (numbers from 16, see :data:`FIRST_FIELD`). Column names that are not protobuf identifiers are
written with ``_`` for the offending characters; the original names go to the
channel metadata ``forcectl.columns`` (a JSON list).

Encoding cost. Every numeric field of the message has a fixed size (its 2-byte
tag and 8 bytes, 1 byte for a bool) and is written even when zero, so the
numeric part of a message has the same byte layout for every tick: one
``struct`` call per tick packs it, and the records of a whole chunk (MCAP
message headers and the message index entries included) are assembled from
those bytes by one compiled kernel call (:func:`_tick_records`; its copies are
loops over views from index 0, which compile to block copies: loops over
offsets into whole arrays cost a bounds wrap per byte). Only the string fields are appended per run of ticks
with the same strings, from a cache (they rarely change from one tick to the
next). Protobuf allows default values written explicitly, so any protobuf
reader decodes these messages; :func:`decode_ticks` takes the same fast path
back (also for the grouped field order of earlier recordings) and falls back
to the protobuf library for messages another writer laid out differently.
"""

from __future__ import annotations

import json
import operator
import re
import struct
from collections.abc import Sequence
from itertools import starmap
from typing import Any

import numpy as np
import pandas as pd

from .._jit import njit
from ..errors import RecordingError
from ._mcap import MESSAGE_HEADER_DTYPE, MessageBlock

SCHEMA_NAME = "forcectl.Tick"
#: Channel metadata key holding the JSON list of the original column names.
COLUMNS_KEY = "forcectl.columns"
_WIRE = {"number": 1, "integer": 1, "boolean": 0, "string": 2}
_SIZE = {"number": 8, "integer": 8, "boolean": 1}
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def field_name(column: str) -> str:
    """The protobuf field name of a column (non-identifier characters become ``_``)."""
    if _IDENT.match(column):
        return column
    name = re.sub(r"[^A-Za-z0-9_]", "_", column)
    return name if _IDENT.match(name) else f"_{name}"


def tick_schema(columns: Sequence[str], types: Sequence[str]) -> bytes:
    """The serialised ``FileDescriptorSet`` of ``forcectl.Tick`` for these columns and types."""
    from google.protobuf import descriptor_pb2

    fdp = descriptor_pb2.FileDescriptorProto(name="forcectl/Tick.proto", package="forcectl", syntax="proto3")
    msg = fdp.message_type.add(name="Tick")
    kinds = {
        "number": descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
        "integer": descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64,
        "boolean": descriptor_pb2.FieldDescriptorProto.TYPE_BOOL,
        "string": descriptor_pb2.FieldDescriptorProto.TYPE_STRING,
    }
    seen: set[str] = set()
    for number, (col, kind) in enumerate(zip(columns, types, strict=True), start=FIRST_FIELD):
        name = field_name(col)
        while name in seen:
            name += "_"
        seen.add(name)
        msg.field.add(
            name=name, number=number, type=kinds[kind], label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL
        )
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


#: Numeric fields are numbered from here: field numbers 16..2047 have 2-byte tags, so every
#: numeric field of the message takes the same number of bytes (a uniform stride for numpy).
FIRST_FIELD = 16
MAX_COLUMNS = 2047 - FIRST_FIELD
_GROUPS = (("number", "<f8"), ("integer", "<i8"), ("boolean", "u1"))


class _Layout:
    """Field numbers and byte layout of a ``forcectl.Tick`` message.

    forcectl writes the numeric fields in column order (each a 2-byte tag and its
    value: 8 bytes for doubles and sfixed64, 1 for bools), then the non-empty
    strings. Recordings of earlier versions grouped the numeric fields by type
    (doubles, then sfixed64, then bools): ``grouped=True`` describes that layout
    (read only). Field numbers are ``FIRST_FIELD + column index``; the descriptor
    declares the fields in column order.

    Attributes:
        cols: Column indices of each numeric type, in layout order.
        order: The numeric columns in layout order.
        offsets: Byte offset of each numeric column's value in the fixed part (by column index).
        size: Bytes of the fixed (numeric) part.
        template: The fixed part with every tag set and every value zero.
        strings: ``(column, tag bytes)`` of every string column.
    """

    def __init__(self, types: Sequence[str], *, grouped: bool = False):
        if len(types) > MAX_COLUMNS:
            raise RecordingError("<tick>", f"{len(types)} tick columns; at most {MAX_COLUMNS} are supported")
        self.numbers = [FIRST_FIELD + i for i in range(len(types))]
        self.cols = {kind: [i for i, k in enumerate(types) if k == kind] for kind, _ in _GROUPS}
        numeric = [i for i, k in enumerate(types) if k in _SIZE]
        self.order = [i for kind, _ in _GROUPS for i in self.cols[kind]] if grouped else numeric
        self.offsets: dict[int, int] = {}
        template = bytearray()
        for i in self.order:
            template += _varint((self.numbers[i] << 3) | _WIRE[types[i]])
            self.offsets[i] = len(template)
            template += bytes(_SIZE[types[i]])
        self.template = bytes(template)
        self.size = len(template)
        self.strings = [(i, _varint((self.numbers[i] << 3) | 2)) for i, k in enumerate(types) if k == "string"]


_HEAD = MESSAGE_HEADER_DTYPE.itemsize
_NO_TAIL = np.zeros(0, dtype=np.uint8)


class TickEncoder:
    """Encode chunks of flattened ticks as MCAP message records of ``forcectl.Tick``.

    Each row is packed by one ``struct`` call in column order (a zero tag slot
    before every numeric value, one placeholder byte per string column); the
    chunk's records are then assembled by one kernel call: the runs of numeric
    columns between string columns copied into the message bodies, the tags
    written into their slots, the MCAP message headers (length, sequence, log and
    publish time) and the string fields of each run of ticks with the same strings
    written, and the chunk's message index entries with them (``MessageBlock.entries``).

    Args:
        columns: Flattened column names (fixed by the first tick).
        types: JSON-schema type of each column (``number``, ``integer``, ``boolean``, ``string``).
        channel_id: The MCAP channel of the ticks.
    """

    def __init__(self, columns: Sequence[str], types: Sequence[str], channel_id: int):
        self.columns = tuple(columns)
        self.types = tuple(types)
        self.channel_id = channel_id
        self._layout = lay = _Layout(types)
        codes = {"number": "xxd", "integer": "xxq", "boolean": "xx?", "string": "?"}
        self._pack = struct.Struct("<" + "".join(codes[k] for k in types))
        # byte runs of the packed row that are the message's fixed part (string placeholders left out)
        runs: list[tuple[int, int]] = []
        pos = 0
        for k in types:
            size = struct.calcsize("<" + codes[k])
            if k != "string":
                if runs and runs[-1][1] == pos:
                    runs[-1] = (runs[-1][0], pos + size)
                else:
                    runs.append((pos, pos + size))
            pos += size
        self._run_table = np.array(runs, dtype=np.int64).reshape(-1, 2)
        template = np.frombuffer(lay.template, dtype=np.uint8)
        is_value = np.zeros(len(template), dtype=bool)
        for i in lay.order:
            is_value[lay.offsets[i] : lay.offsets[i] + _SIZE[types[i]]] = True
        self._tag_pos = np.flatnonzero(~is_value).astype(np.int64)  # the tag bytes of the fixed part
        self._tag_val = template[self._tag_pos].copy()
        head = np.zeros(1, dtype=MESSAGE_HEADER_DTYPE)
        head["op"], head["channel"] = 5, channel_id
        self._head = np.frombuffer(head.tobytes(), dtype=np.uint8)
        ti = self.columns.index("t")
        t_kind = self.types[ti]
        self._t_dtype = "<f8" if t_kind == "number" else "<i8"
        self._t_offset = struct.calcsize("<" + "".join(codes[k] for k in types[:ti])) + 2
        idx = [i for i, _ in lay.strings]
        self._pick_str = operator.itemgetter(*idx) if idx else None
        self._single_str = len(idx) == 1
        self._str_cache: dict[Any, np.ndarray] = {}
        self._run_cache: dict[tuple[int, int], np.ndarray] = {}

    def _strings(self, values: tuple[Any, ...]) -> bytes:
        out = bytearray()
        for (i, tag), v in zip(self._layout.strings, values, strict=True):
            if not isinstance(v, str):
                raise RecordingError("<tick>", f"string column {self.columns[i]!r} got {v!r}")
            if v:
                raw = v.encode()
                out += tag + _varint(len(raw)) + raw
        return bytes(out)

    def _packed(self, rows: list[list[Any]]) -> bytes:
        """Every row packed by one struct call (RecordingError naming the column of a bad value)."""
        try:
            return b"".join(starmap(self._pack.pack, rows))
        except struct.error as exc:
            codes = {"number": "d", "integer": "q", "boolean": "?", "string": "?"}
            for c, kind in enumerate(self.types):
                one = struct.Struct("<" + codes[kind])
                for r in rows:
                    try:
                        one.pack(r[c])
                    except struct.error:
                        raise RecordingError("<tick>", f"{kind} column {self.columns[c]!r} got {r[c]!r}") from None
            raise RecordingError("<tick>", f"cannot encode the numeric columns ({exc})") from None
        except TypeError as exc:  # a row of the wrong length
            raise RecordingError("<tick>", f"cannot encode a tick row ({exc})") from None

    def encode(self, rows: list[list[Any]], sequence0: int) -> MessageBlock:
        """The message records of ``rows`` (sequence numbers from ``sequence0``), with their index entries.

        Raises:
            RecordingError: A value does not fit its column's type.
        """
        n = len(rows)
        raw = self._packed(rows)
        P = self._pack.size
        packed = np.frombuffer(raw, dtype=np.uint8)
        t = np.ndarray((n,), dtype=self._t_dtype, buffer=raw, offset=self._t_offset, strides=(P,))
        C = _HEAD + self._layout.size
        pick = self._pick_str
        keys = list(map(pick, rows)) if pick is not None else None
        if keys is None or keys.count(keys[0]) == n:  # one string tail for the whole chunk (the usual case)
            tails = self._tail(keys[0]) if keys is not None else _NO_TAIL
            bounds = self._one_run(n, len(tails))
            size = n * (C + len(tails))
        else:
            tails, bounds, size = self._runs(keys, C)
        out = np.empty(size, dtype=np.uint8)
        index = np.empty((n, 2), dtype="<u8")
        _tick_records(
            packed,
            P,
            self._run_table,
            self._tag_pos,
            self._tag_val,
            t,
            self._head,
            sequence0,
            tails,
            bounds,
            out,
            index,
        )
        return MessageBlock(self.channel_id, out.tobytes(), index[:, 0], index[:, 1], index)

    def _one_run(self, n: int, tail_len: int) -> np.ndarray:
        """The run table of a chunk whose ``n`` ticks share one string tail (cached)."""
        key = (n, tail_len)
        runs = self._run_cache.get(key)
        if runs is None:
            runs = np.array([[0, n, 0, tail_len]], dtype=np.int64)
            if len(self._run_cache) < 64:
                self._run_cache[key] = runs
        return runs

    def _runs(self, keys: list[Any], C: int) -> tuple[np.ndarray, np.ndarray, int]:
        """Ticks whose string fields change within the chunk: the tails and ``(first, end, tail range)`` of each run."""
        n = len(keys)
        starts = [0]
        starts += [i for i in range(1, n) if keys[i] != keys[i - 1]]
        starts.append(n)
        tails: list[np.ndarray] = []
        table: list[tuple[int, int, int, int]] = []
        size = offset = 0
        for a, b in zip(starts, starts[1:], strict=False):
            tail = self._tail(keys[a])
            tails.append(tail)
            table.append((a, b, offset, offset + len(tail)))
            offset += len(tail)
            size += (b - a) * (C + len(tail))
        return np.concatenate(tails), np.array(table, dtype=np.int64), size

    def _tail(self, key: Any) -> np.ndarray:
        """The encoded string fields of one row's strings (cached: a session has few distinct ones)."""
        cache = self._str_cache
        tail = cache.get(key)
        if tail is None:
            # writable, as a run table's concatenated tails: one kernel specialisation for both
            tail = np.frombuffer(self._strings((key,) if self._single_str else key), dtype=np.uint8).copy()
            if len(cache) < 4096:
                cache[key] = tail
        return tail


@njit
def _tick_records(
    packed: Any,
    P: int,
    runs: Any,
    tag_pos: Any,
    tag_val: Any,
    t: Any,
    head: Any,
    sequence0: int,
    tails: Any,
    bounds: Any,
    out: Any,
    index: Any,
) -> int:
    """The chunk's MCAP message records from the packed rows, and their message index entries.

    Args:
        packed: The rows as packed by the encoder's ``struct``, back to back (``P`` bytes each: zero
            tag slots, one placeholder byte per string column).
        P: Bytes of one packed row.
        runs: (k, 2) byte ranges of a packed row that are the message's fixed part, in order.
        tag_pos: Byte offset of every tag byte within the fixed part.
        tag_val: The tag bytes.
        t: (n,) the ticks' times [s] (float64 or int64), as log and publish times [ns], 0 for t <= 0.
        head: A message header with its opcode and channel set.
        sequence0: Sequence number of the first record (mod 2**32).
        tails: The encoded string fields of the runs, concatenated.
        bounds: (m, 4) per run of ticks with the same strings: its first tick, its end (exclusive),
            and its tail as the byte range ``tails[lo:hi]``.
        out: The records (written), as long as their sum.
        index: (n, 2) each record's log time [ns] and byte offset in ``out`` (written).

    Returns:
        The bytes written.
    """
    H = len(head)
    pos = 0
    for s in range(bounds.shape[0]):
        tail = tails[bounds[s, 2] : bounds[s, 3]]
        for k in range(bounds[s, 0], bounds[s, 1]):
            start = pos
            _copy(out[pos : pos + H], head)
            dst = pos + H
            row = packed[k * P : (k + 1) * P]
            for r in range(runs.shape[0]):
                m = runs[r, 1] - runs[r, 0]
                _copy(out[dst : dst + m], row[runs[r, 0] : runs[r, 1]])
                dst += m
            fixed = out[pos + H : dst]
            for j in range(len(tag_pos)):
                fixed[tag_pos[j]] = tag_val[j]
            _copy(out[dst : dst + len(tail)], tail)
            dst += len(tail)
            v = float(t[k])
            stamp = np.int64(v * 1e9) if v > 0.0 else np.int64(0)  # int64: numba mixes uint64 and int64 into floats
            _put_uint(out, start + 1, dst - start - 9, 8)
            _put_uint(out, start + 11, (sequence0 + k) & 0xFFFFFFFF, 4)
            _put_uint(out, start + 15, stamp, 8)
            _put_uint(out, start + 23, stamp, 8)
            index[k, 0] = stamp
            index[k, 1] = start
            pos = dst
    return pos


@njit
def _copy(dst: Any, src: Any) -> None:
    """``dst[:] = src`` for two views of the same length (a loop from 0 over views compiles to a block copy)."""
    for i in range(len(src)):
        dst[i] = src[i]


@njit
def _put_uint(out: Any, pos: int, value: Any, n: int) -> None:
    """``value`` as ``n`` little-endian bytes at ``pos``."""
    for i in range(n):
        out[pos + i] = (value >> (8 * i)) & 0xFF


# ---------------------------------------------------------------------- decoding
def _fields(schema: bytes) -> tuple[list[str], list[str]]:
    """Field names and forcectl types of a ``forcectl.Tick`` descriptor set, in field-number order."""
    from google.protobuf import descriptor_pb2

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema)
    msg = next(m for f in fds.file for m in f.message_type if m.name == "Tick")
    kinds = {
        descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE: "number",
        descriptor_pb2.FieldDescriptorProto.TYPE_SFIXED64: "integer",
        descriptor_pb2.FieldDescriptorProto.TYPE_BOOL: "boolean",
        descriptor_pb2.FieldDescriptorProto.TYPE_STRING: "string",
    }
    fields = list(msg.field)  # declaration order: the column order
    return [f.name for f in fields], [kinds[f.type] for f in fields]


def _parse_tail(tail: bytes, strings: set[int]) -> dict[int, str]:
    out: dict[int, str] = {}
    pos = 0
    while pos < len(tail):
        key, pos = _read_varint(tail, pos)
        col = (key >> 3) - FIRST_FIELD
        if key & 7 != 2 or col not in strings:
            raise ValueError("unexpected field in the string part")
        n, pos = _read_varint(tail, pos)
        out[col] = tail[pos : pos + n].decode()
        pos += n
    return out


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(buf):
            raise ValueError("truncated varint")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7


def decode_ticks(path: str, schema: bytes, columns_json: str | None, messages: list[bytes]) -> pd.DataFrame:
    """The tick table of ``forcectl.Tick`` messages (fast path for forcectl's layout, else protobuf).

    Raises:
        RecordingError: The schema is not a ``forcectl.Tick`` descriptor or a message does not decode.
    """
    try:
        names, types = _fields(schema)
    except Exception as exc:
        raise RecordingError(path, f"the {SCHEMA_NAME} schema is not a readable protobuf descriptor ({exc})") from None
    columns = names
    if columns_json:
        try:
            listed = json.loads(columns_json)
            if isinstance(listed, list) and len(listed) == len(names):
                columns = [str(c) for c in listed]
        except ValueError:
            pass
    if not messages:
        return pd.DataFrame({c: pd.Series(dtype=float) for c in columns})
    try:
        data = _decode_fast(types, messages)
    except ValueError:
        data = _decode_generic(path, schema, names, types, messages)
    return pd.DataFrame(dict(zip(columns, data, strict=True)))


def _decode_fast(types: list[str], messages: list[bytes]) -> list[Any]:
    """Decode forcectl's own layouts (column order, or the earlier grouped one), else ValueError."""
    column = _Layout(types)
    grouped = _Layout(types, grouped=True)
    try:
        return _decode_layout(column, types, messages)
    except ValueError:
        if grouped.order == column.order:
            raise
    return _decode_layout(grouped, types, messages)


def _decode_layout(lay: _Layout, types: list[str], messages: list[bytes]) -> list[Any]:
    F = lay.size
    if any(len(m) < F for m in messages):
        raise ValueError("short message")
    out: list[Any] = [None] * len(types)
    if F:
        fixed = np.frombuffer(b"".join(m[:F] for m in messages), dtype=np.uint8).reshape(len(messages), F)
        template = np.frombuffer(lay.template, dtype=np.uint8)
        is_tag = np.ones(F, dtype=bool)
        for i in lay.order:
            is_tag[lay.offsets[i] : lay.offsets[i] + _SIZE[types[i]]] = False
        if not (fixed[:, is_tag] == template[is_tag]).all():
            raise ValueError("not forcectl's field layout")
        dtypes = {"number": "<f8", "integer": "<i8", "boolean": "u1"}
        for i in lay.order:
            vals = np.ndarray(
                (len(messages),), dtype=dtypes[types[i]], buffer=fixed, offset=lay.offsets[i], strides=(F,)
            )
            out[i] = vals.astype(bool) if types[i] == "boolean" else vals.copy()
    if lay.strings:
        strings = {i for i, _ in lay.strings}
        cache: dict[bytes, dict[int, str]] = {}
        cols_s: dict[int, list[str]] = {i: [] for i in strings}
        for m in messages:
            tail = m[F:]
            parsed = cache.get(tail)
            if parsed is None:
                parsed = cache[tail] = _parse_tail(tail, strings)
            for i, lst in cols_s.items():
                lst.append(parsed.get(i, ""))
        for i, lst in cols_s.items():
            out[i] = lst
    elif any(len(m) != F for m in messages):
        raise ValueError("unexpected bytes after the numeric fields")
    return out


def _decode_generic(path: str, schema: bytes, names: list[str], types: list[str], messages: list[bytes]) -> list[Any]:
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(schema).file:
        pool.Add(f)
    full = next(
        f"{f.package}.Tick" if f.package else "Tick" for f in descriptor_pb2.FileDescriptorSet.FromString(schema).file
    )
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(full))
    cols: list[list[Any]] = [[] for _ in names]
    for k, m in enumerate(messages):
        try:
            msg = cls.FromString(m)
        except Exception as exc:
            raise RecordingError(path, f"tick message {k} does not decode as {SCHEMA_NAME} ({exc})") from None
        for j, name in enumerate(names):
            cols[j].append(getattr(msg, name))
    dtypes = {"number": np.float64, "integer": np.int64, "boolean": np.bool_}
    return [np.asarray(c, dtype=dtypes[t]) if t in dtypes else c for c, t in zip(cols, types, strict=True)]
