"""The per-tick protobuf message ``forcectl.Tick``: its schema, a batch encoder and a decoder.

One control tick is one protobuf message whose fields are the recording's
flattened columns (``t``, ``q_0``, ..., ``force_norm``, ``sigma``, ``regime``),
so Foxglove's Plot panel plots ``/forcectl/tick.sigma`` directly. The schema is
built from the columns of the first tick: numbers are ``double``, integers
``sfixed64``, booleans ``bool`` and strings ``string``; field numbers follow the
column order (numbers from 16, see :data:`FIRST_FIELD`). Column names that are not protobuf identifiers are
written with ``_`` for the offending characters; the original names go to the
channel metadata ``forcectl.columns`` (a JSON list).

Encoding cost. Every numeric field of the message has a fixed size (its tag
and 8 bytes, 1 byte for a bool), so the numeric part of a whole chunk of ticks
is one numpy record array (every numeric field is a 2-byte tag and its value,
a uniform stride) filled column group by column group; only the string
fields are appended per tick, from a cache keyed by the tick's string values
(they rarely change from one tick to the next). The message records of the
chunk, MCAP headers included, are built in the same array. Protobuf allows the
fields in any order and default values written explicitly, so any protobuf
reader decodes these messages; :func:`decode_ticks` takes the same fast path
back and falls back to the protobuf library for messages another writer laid
out differently.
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
_CODES = (("number", "d"), ("integer", "q"), ("boolean", "?"))


def _getter(indices: Sequence[int]) -> Any:
    """``operator.itemgetter`` that always returns a tuple (also for one index)."""
    if len(indices) == 1:
        i = indices[0]
        return lambda r: (r[i],)
    return operator.itemgetter(*indices)


class _Layout:
    """Field numbers and byte layout of a ``forcectl.Tick`` message.

    The message is written as the numeric fields (doubles, then sfixed64, then
    bools; each a 2-byte tag and its value) followed by the non-empty strings.
    Field numbers are ``FIRST_FIELD + column index``; the descriptor declares
    the fields in column order.
    """

    def __init__(self, types: Sequence[str]):
        if len(types) > MAX_COLUMNS:
            raise RecordingError("<tick>", f"{len(types)} tick columns; at most {MAX_COLUMNS} are supported")
        self.numbers = [FIRST_FIELD + i for i in range(len(types))]
        self.cols = {kind: [i for i, k in enumerate(types) if k == kind] for kind, _ in _GROUPS}
        fields: list[tuple[str, Any, tuple[int]]] = []
        for kind, fmt in _GROUPS:
            n = len(self.cols[kind])
            if n:
                fields.append((kind, np.dtype([("tag", "u1", (2,)), ("v", fmt)]), (n,)))
        self.dtype = np.dtype(fields) if fields else np.dtype([])
        template = np.zeros(1, dtype=self.dtype)
        for kind, _ in _GROUPS:
            if self.cols[kind]:
                tags = [_varint((self.numbers[i] << 3) | _WIRE[kind]) for i in self.cols[kind]]
                template[kind]["tag"][0] = np.frombuffer(b"".join(tags), np.uint8).reshape(-1, 2)
        self.template = template.tobytes()
        self.size = self.dtype.itemsize
        self.strings = [(i, _varint((self.numbers[i] << 3) | 2)) for i, k in enumerate(types) if k == "string"]


class TickEncoder:
    """Encode chunks of flattened ticks as MCAP message records of ``forcectl.Tick``.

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
        self._t_index = self.columns.index("t")
        self._row = (
            np.dtype([("head", MESSAGE_HEADER_DTYPE), ("body", lay.dtype)]) if lay.size else MESSAGE_HEADER_DTYPE
        )
        template = np.zeros(1, dtype=self._row)
        head = template["head"] if lay.size else template
        head["op"], head["channel"] = 5, channel_id
        if lay.size:
            template["body"] = np.frombuffer(lay.template, dtype=lay.dtype)
        self._template = template
        # the numeric values of a row, in group order, packed in one struct call per row
        order = [i for kind, _ in _GROUPS for i in lay.cols[kind]]
        self._kinds = [kind for kind, _ in _GROUPS if lay.cols[kind]]
        self._pack = struct.Struct("<" + "".join(code * len(lay.cols[kind]) for kind, code in _CODES))
        self._pick = _getter(order)
        self._values_dtype = np.dtype([(kind, fmt, (len(lay.cols[kind]),)) for kind, fmt in _GROUPS if lay.cols[kind]])
        idx = [i for i, _ in lay.strings]
        self._pick_str = operator.itemgetter(*idx) if idx else None
        self._single_str = len(idx) == 1
        self._str_cache: dict[Any, bytes] = {}

    def _strings(self, values: tuple[Any, ...]) -> bytes:
        out = bytearray()
        for (i, tag), v in zip(self._layout.strings, values, strict=True):
            if not isinstance(v, str):
                raise RecordingError("<tick>", f"string column {self.columns[i]!r} got {v!r}")
            if v:
                raw = v.encode()
                out += tag + _varint(len(raw)) + raw
        return bytes(out)

    def _values(self, rows: list[list[Any]]) -> np.ndarray:
        """The numeric values of ``rows`` as a record array with one (k,) field per column group."""
        try:
            raw = b"".join(starmap(self._pack.pack, map(self._pick, rows)))
        except struct.error as exc:
            lay = self._layout
            for kind, code in _CODES:
                one = struct.Struct("<" + code)
                for c in lay.cols[kind]:
                    for r in rows:
                        try:
                            one.pack(r[c])
                        except struct.error:
                            raise RecordingError("<tick>", f"{kind} column {self.columns[c]!r} got {r[c]!r}") from None
            raise RecordingError("<tick>", f"cannot encode the numeric columns ({exc})") from None
        return np.frombuffer(raw, dtype=self._values_dtype)

    def encode(self, rows: list[list[Any]], sequence0: int) -> MessageBlock:
        """The message records of ``rows`` (sequence numbers from ``sequence0``)."""
        n = len(rows)
        block = np.repeat(self._template, n)
        head = block["head"] if self._layout.size else block
        if self._kinds:
            vals = self._values(rows)
            body = block["body"]
            for kind in self._kinds:
                body[kind]["v"] = vals[kind]
        t = np.fromiter(map(operator.itemgetter(self._t_index), rows), dtype=np.float64, count=n)
        ns = np.where(t > 0, t * 1e9, 0.0).astype(np.uint64)
        head["log_time"] = ns
        head["publish_time"] = ns
        head["sequence"] = np.arange(sequence0, sequence0 + n) & 0xFFFFFFFF
        L = self._row.itemsize
        if self._pick_str is None:
            head["length"] = L - 9
            return MessageBlock(self.channel_id, block.tobytes(), ns, np.arange(n, dtype=np.uint64) * np.uint64(L))
        return self._with_strings(rows, block, head, ns)

    def _with_strings(self, rows: list[list[Any]], block: np.ndarray, head: np.ndarray, ns: np.ndarray) -> MessageBlock:
        """Append each row's string fields: rows with the same strings (runs; they change rarely) in one copy."""
        n, L = len(rows), self._row.itemsize
        pick, single = self._pick_str, self._single_str
        assert pick is not None
        keys = list(map(pick, rows))
        starts = [0]
        starts += [i for i in range(1, n) if keys[i] != keys[i - 1]]
        tails = [self._tail(keys[i], single) for i in starts]
        starts.append(n)
        extra = np.empty(n, dtype=np.uint64)
        for a, b, tail in zip(starts, starts[1:], tails, strict=False):
            extra[a:b] = len(tail)
        head["length"] = extra + np.uint64(L - 9)
        offsets = np.zeros(n, dtype=np.uint64)
        np.cumsum((extra + np.uint64(L))[:-1], out=offsets[1:])
        records = block.view(np.uint8).reshape(n, L)
        out = np.empty(int(offsets[-1]) + L + len(tails[-1]), dtype=np.uint8)
        for a, b, tail in zip(starts, starts[1:], tails, strict=False):
            seg = out[int(offsets[a]) : int(offsets[a]) + (b - a) * (L + len(tail))].reshape(b - a, L + len(tail))
            seg[:, :L] = records[a:b]
            if tail:
                seg[:, L:] = np.frombuffer(tail, dtype=np.uint8)
        return MessageBlock(self.channel_id, out.tobytes(), ns, offsets)

    def _tail(self, key: Any, single: bool) -> bytes:
        """The encoded string fields of one row's strings (cached: a session has few distinct ones)."""
        cache = self._str_cache
        tail = cache.get(key)
        if tail is None:
            tail = self._strings((key,) if single else key)
            if len(cache) < 4096:
                cache[key] = tail
        return tail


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
    lay = _Layout(types)
    F = lay.size
    if any(len(m) < F for m in messages):
        raise ValueError("short message")
    n = len(messages)
    out: list[Any] = [None] * len(types)
    if F:
        fixed = np.frombuffer(b"".join(m[:F] for m in messages), dtype=lay.dtype)
        template = np.frombuffer(lay.template, dtype=lay.dtype)
        for kind, cols in lay.cols.items():
            if not cols:
                continue
            if not (fixed[kind]["tag"] == template[kind]["tag"]).all():
                raise ValueError("not forcectl's field layout")
            vals = fixed[kind]["v"]
            for j, c in enumerate(cols):
                out[c] = vals[:, j].astype(bool) if kind == "boolean" else vals[:, j].copy()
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
    del n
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
