"""Reading recordings back: every tick format forcectl wrote, truncated and damaged files.

The file is scanned record by record (never trusting its summary), so a file
cut short by a crash yields every complete chunk (``truncated=True``). A chunk
that is present but damaged (bad checksum, undecodable data) is skipped and
its time span reported in :attr:`Recording.lost_spans`, with a
:class:`RecordingWarning` naming the span; the reader then resumes at the next
record, or, when the damage hit a record header, at the next chunk listed in
the file's summary. Tick formats read: ``forcectl.Tick`` protobuf (one message
per tick, the current format), ``forcectl.TickBatch`` (chunked JSON or base64
float64 columns) and ``forcectl.Tick`` JSON (one object per tick).
"""

from __future__ import annotations

import base64
import io
import json
import os
import struct
import warnings
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..errors import RecordingError
from ._mcap import MAGIC
from .tickcodec import COLUMNS_KEY, SCHEMA_NAME, decode_ticks

__all__ = ["EVENT_TOPIC", "META_TOPIC", "TICK_TOPIC", "Recording", "RecordingWarning", "read_recording"]

META_TOPIC = "/forcectl/meta"
"""MCAP topic of the session's metadata (one JSON message at the start)."""
TICK_TOPIC = "/forcectl/tick"
"""MCAP topic of the control ticks (one message per tick, or per chunk of ticks)."""
EVENT_TOPIC = "/forcectl/event"
"""MCAP topic of the session's events (engage, faults, stops: JSON)."""
#: Largest uncompressed chunk accepted [bytes] (a header declaring more is treated as damage).
MAX_CHUNK_BYTES = 1 << 30
_OPCODES = set(range(0x01, 0x10))


class RecordingWarning(UserWarning):
    """A recording was read with data missing (a damaged chunk); the message names the lost time span."""


@dataclass
class Recording:
    """A recording read back from disk.

    Attributes:
        path: The file.
        metadata: Session metadata (dict).
        ticks: One row per control tick, columns as written (see docs/guide/recordings.md).
        events: One row per event (``t``, ``kind``, ``detail``, extra fields).
        truncated: True when the file ended before its MCAP footer (an
            interrupted run); the ticks are those of the complete chunks.
        extra_topics: JSON messages of other channels, by topic.
        lost_spans: ``(t_start, t_end)`` [s] of every damaged chunk that was skipped.
    """

    path: Path
    metadata: dict[str, Any]
    ticks: pd.DataFrame
    events: pd.DataFrame
    truncated: bool = False
    extra_topics: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    lost_spans: list[tuple[float, float]] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Time spanned by the ticks [s] (0 for fewer than two ticks)."""
        if len(self.ticks) < 2:
            return 0.0
        return float(self.ticks["t"].iloc[-1] - self.ticks["t"].iloc[0])

    def to_parquet(self, path: str | os.PathLike[str]) -> Path:
        """Write the ticks to Parquet; metadata and events go to the file's key-value metadata."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        out = Path(path)
        table = pa.Table.from_pandas(self.ticks, preserve_index=False)
        kv = dict(table.schema.metadata or {})
        kv[b"forcectl.metadata"] = json.dumps(self.metadata).encode()
        kv[b"forcectl.events"] = self.events.to_json(orient="records").encode()
        try:
            pq.write_table(table.replace_schema_metadata(kv), out)
        except OSError as exc:
            raise RecordingError(str(out), f"cannot write Parquet ({exc})") from None
        return out


# ---------------------------------------------------------------------- the scan
@dataclass
class _Scan:
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, int, dict[str, str]]] = field(default_factory=dict)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # channel, log time [ns], data
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = True
    lost: list[tuple[float, float]] = field(default_factory=list)
    n_records: int = 0


def _stream(content: bytes | memoryview) -> Any:
    from mcap.data_stream import ReadDataStream

    return ReadDataStream(io.BytesIO(bytes(content)))


def _decompress(chunk: Any) -> bytes:
    size = int(chunk.uncompressed_size)
    if size > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk declares {size} bytes uncompressed (limit {MAX_CHUNK_BYTES})")
    if chunk.compression == "zstd":
        import zstandard

        raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=size)
    elif chunk.compression == "lz4":
        import lz4.frame

        raw = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        raw = bytes(chunk.data)
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression!r}")
    if len(raw) != size:
        raise ValueError(f"chunk holds {len(raw)} bytes, declares {size}")
    if chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
        raise ValueError("chunk checksum mismatch")
    return raw


def _records(buf: bytes | memoryview, start: int = 0) -> Iterator[tuple[int, int, memoryview, int]]:
    """(opcode, offset, content, next offset) of the records in ``buf``; stops at a record that does not fit."""
    mv = memoryview(buf)
    pos = start
    while pos + 9 <= len(mv):
        op, length = struct.unpack_from("<BQ", mv, pos)
        end = pos + 9 + length
        if op not in _OPCODES or end > len(mv):
            return
        yield op, pos, mv[pos + 9 : end], end
        pos = end


def _handle(scan: _Scan, op: int, content: memoryview, in_chunk: bool) -> None:
    from mcap.records import Channel, Metadata, Schema

    if op == 0x05:
        cid, _, log_time, _ = struct.unpack_from("<HIQQ", content, 0)
        scan.messages.append((cid, log_time, bytes(content[22:])))
    elif op == 0x03:
        s = Schema.read(_stream(content))
        scan.schemas[s.id] = (s.name, s.encoding, bytes(s.data))
    elif op == 0x04:
        c = Channel.read(_stream(content))
        scan.channels[c.id] = (c.topic, c.message_encoding, c.schema_id, dict(c.metadata))
    elif op == 0x0C and not in_chunk:
        m = Metadata.read(_stream(content))
        scan.metadata.setdefault(m.name, dict(m.metadata))


def _chunk(scan: _Scan, content: memoryview) -> None:
    from mcap.records import Chunk

    try:
        chunk = Chunk.read(_stream(content))
    except Exception:
        scan.lost.append((float("nan"), float("nan")))
        return
    n_before = len(scan.messages)
    try:
        raw = _decompress(chunk)
        end = 0
        for op, _, inner, end in _records(raw):  # noqa: B007 - end: where the last record ended
            _handle(scan, op, inner, True)
        if end != len(raw):
            raise ValueError("chunk records do not fill the chunk")
    except Exception:
        del scan.messages[n_before:]  # a damaged chunk counts as lost as a whole
        scan.lost.append((chunk.message_start_time / 1e9, chunk.message_end_time / 1e9))


def _chunk_starts(data: bytes) -> list[int]:
    """Chunk offsets listed in the summary of a file whose footer is intact ([] otherwise)."""
    if len(data) < 8 + 29 + 8 or data[-8:] != MAGIC or data[-37] != 0x02:
        return []
    summary_start = struct.unpack_from("<Q", data, len(data) - 28)[0]
    if not 8 <= summary_start < len(data) - 37:
        return []
    starts = []
    for op, _, content, _ in _records(data[: len(data) - 37], summary_start):
        if op == 0x08:
            starts.append(struct.unpack_from("<QQQ", content, 0)[2])
    return sorted(starts)


def _scan(path: Path) -> _Scan:
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise RecordingError(str(path), f"cannot read ({exc.strerror})") from None
    if data[:8] != MAGIC:
        raise RecordingError(str(path), "not an MCAP file (no MCAP magic at the start)")
    scan = _Scan()
    pos = 8
    resync: list[int] | None = None
    while pos < len(data):
        for op, _, content, end in _records(data, pos):
            scan.n_records += 1
            if op == 0x06:
                _chunk(scan, content)
            elif op == 0x02:
                scan.truncated = False
                return scan
            elif op in (0x03, 0x04, 0x05, 0x0C):
                try:
                    _handle(scan, op, content, False)
                except Exception:
                    scan.lost.append((float("nan"), float("nan")))
            pos = end
        if pos < len(data):
            # a record that does not fit: the end of a truncated file, or damage before an intact footer
            if resync is None:
                resync = _chunk_starts(data)
            nxt = [s for s in resync if s > pos]
            if not resync or not nxt:
                if resync:  # damage in the last chunk of a complete file
                    scan.lost.append((float("nan"), float("nan")))
                    scan.truncated = False
                return scan
            scan.lost.append((float("nan"), float("nan")))
            pos = nxt[0]
    return scan


# ---------------------------------------------------------------------- decoding
def read_recording(path: str | os.PathLike[str]) -> Recording:
    """Read a recording written by :class:`~forcectl.io.SessionRecorder`, tolerating truncation.

    Args:
        path: The ``.mcap`` file.

    Raises:
        RecordingError: ``path`` is not a path, the file is missing or not an
            MCAP file, its metadata is not valid JSON, it has no
            ``/forcectl/meta`` channel (not a forcectl recording), a forcectl
            topic holds messages of another schema, or a column holds
            impossible values (a negative ``force_norm``).
    """
    if not isinstance(path, str | os.PathLike):
        raise RecordingError(
            repr(path), f"parameter path must be a file path (str or os.PathLike), got {type(path).__name__}"
        )
    p = Path(path)
    if not p.is_file():
        raise RecordingError(str(p), "no such file")
    scan = _scan(p)
    if scan.n_records == 0:
        raise RecordingError(str(p), "not an MCAP file (no record after the magic)")
    by_topic: dict[str, list[tuple[int, int, bytes]]] = {}
    for m in scan.messages:
        ch = scan.channels.get(m[0])
        if ch is not None:
            by_topic.setdefault(ch[0], []).append(m)
    metadata = _metadata(str(p), scan, by_topic.get(META_TOPIC, []))
    ticks = _ticks(str(p), scan, by_topic.get(TICK_TOPIC, []))
    _check_columns(str(p), ticks)
    events = _events(str(p), by_topic.get(EVENT_TOPIC, []))
    extra: dict[str, list[dict[str, Any]]] = {}
    for topic, msgs in by_topic.items():
        if topic in (META_TOPIC, TICK_TOPIC, EVENT_TOPIC) or scan.channels[msgs[0][0]][1] != "json":
            continue
        try:
            extra[topic] = [json.loads(d) for _, _, d in msgs]
        except ValueError:
            continue  # another program's channel: not ours to interpret
    lost = [_span(s, ticks) for s in scan.lost]
    for t0, t1 in lost:
        warnings.warn(
            f"recording {p}: a damaged chunk was skipped; ticks from t = {t0:.3f} s to {t1:.3f} s are lost",
            RecordingWarning,
            stacklevel=2,
        )
    return Recording(p, metadata, ticks, events, scan.truncated, extra, lost)


def _span(span: tuple[float, float], ticks: pd.DataFrame) -> tuple[float, float]:
    """A lost span; an unknown one (damaged chunk header) is bounded by the neighbouring ticks."""
    if np.isfinite(span[0]):
        return span
    t = ticks["t"].to_numpy(dtype=float) if "t" in ticks and len(ticks) else np.zeros(0)
    gaps = np.diff(t)
    if len(gaps) == 0:
        return (float("nan"), float("nan"))
    i = int(np.argmax(gaps))
    return (float(t[i]), float(t[i + 1]))


def _metadata(path: str, scan: _Scan, msgs: list[tuple[int, int, bytes]]) -> dict[str, Any]:
    record = scan.metadata.get("forcectl")
    if record is not None:
        try:
            meta = json.loads(record.get("json", "{}"))
        except ValueError as exc:
            raise RecordingError(path, f"the metadata record 'forcectl' is not valid JSON ({exc})") from None
    elif msgs:
        try:
            meta = json.loads(msgs[0][2])
        except ValueError as exc:
            raise RecordingError(path, f"the {META_TOPIC} message is not valid JSON ({exc})") from None
    else:
        raise RecordingError(path, f"no {META_TOPIC} channel: not a forcectl recording (or cut before its first chunk)")
    if not isinstance(meta, dict):
        raise RecordingError(path, f"the session metadata is a JSON {type(meta).__name__}, not an object")
    return meta


def _ticks(path: str, scan: _Scan, msgs: list[tuple[int, int, bytes]]) -> pd.DataFrame:
    frames: list[pd.DataFrame] = []
    i = 0
    while i < len(msgs):
        cid = msgs[i][0]
        j = i
        while j < len(msgs) and msgs[j][0] == cid:
            j += 1
        frames.append(_segment(path, scan, cid, [d for _, _, d in msgs[i:j]]))
        i = j
    if not frames:
        return pd.DataFrame({"t": pd.Series(dtype=float)})
    out = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)
    if "t" not in out:
        raise RecordingError(path, f"{TICK_TOPIC} messages have no field 't'")
    return out


def _segment(path: str, scan: _Scan, cid: int, data: list[bytes]) -> pd.DataFrame:
    topic, encoding, sid, meta = scan.channels[cid]
    name, schema_enc, schema = scan.schemas.get(sid, ("", "", b""))
    if (name, schema_enc, encoding) == (SCHEMA_NAME, "protobuf", "protobuf"):
        return decode_ticks(path, schema, meta.get(COLUMNS_KEY), data)
    if encoding == "json" and name in ("forcectl.TickBatch", "forcectl.Tick"):
        try:
            objs = [json.loads(d) for d in data]
        except ValueError as exc:
            raise RecordingError(path, f"a {topic} message is not valid JSON ({exc})") from None
        return _json_ticks(path, objs)
    raise RecordingError(
        path,
        f"channel {topic} carries schema {name or '(none)'!r} ({schema_enc or 'no'} schema, {encoding} messages), "
        "not a forcectl tick schema: a recording of another program?",
    )


def _json_ticks(path: str, objs: list[Any]) -> pd.DataFrame:
    frames, singles = [], []
    for k, b in enumerate(objs):
        if not isinstance(b, dict):
            raise RecordingError(path, f"tick message {k} is a JSON {type(b).__name__}, not an object")
        if "columns" not in b:  # a per-tick message
            singles.append(b)
            continue
        if singles:
            frames.append(pd.DataFrame.from_records(singles))
            singles = []
        frames.append(_batch(path, k, b))
    if singles:
        frames.append(pd.DataFrame.from_records(singles))
    return frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)


def _batch(path: str, k: int, b: dict[str, Any]) -> pd.DataFrame:
    cols, n, types = b.get("columns"), b.get("n"), b.get("types", {})
    if not isinstance(cols, dict):
        raise RecordingError(path, f"tick batch {k}: 'columns' is a {type(cols).__name__}, expected an object")
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise RecordingError(path, f"tick batch {k}: 'n' must be a row count, got {n!r}")
    if not isinstance(types, dict):
        types = {}
    data: dict[str, Any] = {}
    for name, col in cols.items():
        try:
            if b.get("format") == "b64f8" and isinstance(col, str):
                arr = np.frombuffer(base64.b64decode(col, validate=True), dtype="<f8")
                integral = types.get(name) == "integer" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))
                data[name] = arr.astype(np.int64) if integral else arr
            elif isinstance(col, list):
                data[name] = col
            else:
                raise ValueError(f"a {type(col).__name__}, expected an array")
        except ValueError as exc:
            raise RecordingError(path, f"tick batch {k}: column {name!r} is malformed ({exc})") from None
        if len(data[name]) != n:
            raise RecordingError(path, f"tick batch {k} declares {n} rows but column {name!r} holds {len(data[name])}")
    return pd.DataFrame(data) if data else pd.DataFrame(index=range(n))


def _check_columns(path: str, ticks: pd.DataFrame) -> None:
    if "force_norm" not in ticks or ticks.empty:
        return
    f = pd.to_numeric(ticks["force_norm"], errors="coerce").to_numpy(dtype=float)
    if np.isnan(f).all() and not ticks["force_norm"].isna().all():
        raise RecordingError(path, "column force_norm is not numeric")
    bad = np.flatnonzero(f < 0)
    if len(bad):
        t = ticks["t"].iloc[bad[0]]
        raise RecordingError(
            path,
            f"column force_norm has {len(bad)} negative value(s) (first {float(f[bad[0]])!r} N at t = {float(t)} s): |F_T| cannot be negative",
        )


def _events(path: str, msgs: list[tuple[int, int, bytes]]) -> pd.DataFrame:
    rows = []
    for k, (_, _, d) in enumerate(msgs):
        try:
            ev = json.loads(d)
        except ValueError as exc:
            raise RecordingError(path, f"event {k} on {EVENT_TOPIC} is not valid JSON ({exc})") from None
        if not isinstance(ev, dict) or "t" not in ev or "kind" not in ev:
            raise RecordingError(path, f"event {k} on {EVENT_TOPIC} is not an object with 't' and 'kind'")
        rows.append(ev)
    if not rows:
        return pd.DataFrame({"t": pd.Series(dtype=float), "kind": pd.Series(dtype=str), "detail": pd.Series(dtype=str)})
    return pd.DataFrame.from_records(rows)
