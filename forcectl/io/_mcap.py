"""A small MCAP writer whose chunks are built from pre-serialised message blocks.

The ``mcap`` package's ``Writer.add_message`` is costly per message in Python
(a record object, a buffer write and index bookkeeping per message: more than
the whole per-tick budget of a recording; see docs/benchmarks.md). This writer takes a chunk's
messages as blocks of already serialised MCAP message records (the tick codec
builds a whole chunk of tick records in one compiled kernel call) and does the
bookkeeping once per block: message indexes from offset arrays, statistics
from counts. Compressing a chunk and writing it (with its message indexes, in one
system call on the file descriptor) run on a writer thread (C calls that release
the GIL), so the thread that records never waits for zstd; one chunk is in flight
at most. Each call that releases the GIL costs the writer's thread a hand-over of
the GIL back from a busy recording thread, so the writer makes two (the CRC is
computed on the caller's thread). The chunk and
message index records are packed here; everything else (header, schemas,
channels, metadata, chunk indexes, statistics, summary, footer) is written with
the ``mcap`` package's own record classes, so the file is standard MCAP (spec:
"MCAP format specification", version 0x30) and reads in every MCAP tool.

Schemas and channels are written in the data section before the first chunk
that uses them (not inside chunks) and repeated in the summary, so a file cut
short by a crash is readable sequentially up to its last complete chunk.
"""

from __future__ import annotations

import os
import queue
import struct
import threading
import zlib
from collections import defaultdict
from collections.abc import Callable
from typing import BinaryIO

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
#: Bytes of a message record before its data: opcode u8, length u64, channel u16, sequence u32, log and publish time u64.
MESSAGE_HEADER = struct.Struct("<BQHIQQ")
#: The same header as a numpy record, for building many message records at once.
MESSAGE_HEADER_DTYPE = np.dtype(
    [
        ("op", "u1"),
        ("length", "<u8"),
        ("channel", "<u2"),
        ("sequence", "<u4"),
        ("log_time", "<u8"),
        ("publish_time", "<u8"),
    ]
)
_CHUNK_HEAD = struct.Struct("<BQQQQII")


class MessageBlock:
    """Serialised message records of one channel, ready to go into a chunk.

    Attributes:
        channel_id: The channel of every record.
        data: The records, back to back (each with its MCAP message header).
        log_times_ns: Log time of each record [ns], ``uint64``, non-decreasing.
        offsets: Byte offset of each record within ``data``, ``uint64``.
        entries: None, or the block's message index entries as one (n, 2) little-endian ``uint64``
            array of ``(log time, offset)`` rows (``log_times_ns`` and ``offsets`` are its columns),
            so a block alone in its channel's index needs no layout of its own.
    """

    __slots__ = ("channel_id", "data", "entries", "log_times_ns", "offsets")

    def __init__(
        self,
        channel_id: int,
        data: bytes,
        log_times_ns: np.ndarray,
        offsets: np.ndarray,
        entries: np.ndarray | None = None,
    ):
        self.channel_id = channel_id
        self.data = data
        self.log_times_ns = log_times_ns
        self.offsets = offsets
        self.entries = entries


class _ChunkJob:
    """One chunk laid out on the caller's thread, to be compressed and written on the writer's."""

    __slots__ = ("crc", "indexes", "raw", "t_hi", "t_lo")

    def __init__(self, raw: bytes, t_lo: int, t_hi: int, indexes: list[tuple[int, bytes]]):
        self.raw = raw
        self.crc = zlib.crc32(raw)  # on the caller's thread: one GIL hand-over less on the writer's
        self.t_lo = t_lo
        self.t_hi = t_hi
        self.indexes = indexes


def message_record(channel_id: int, sequence: int, log_time_ns: int, data: bytes) -> bytes:
    """One serialised MCAP message record (log time used as publish time)."""
    return MESSAGE_HEADER.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time_ns, log_time_ns) + data


def single_block(channel_id: int, sequence: int, log_time_ns: int, data: bytes) -> MessageBlock:
    """A :class:`MessageBlock` holding one message."""
    return MessageBlock(
        channel_id,
        message_record(channel_id, sequence, log_time_ns, data),
        np.array([log_time_ns], dtype=np.uint64),
        np.zeros(1, dtype=np.uint64),
    )


class McapFileWriter:
    """Write an MCAP file chunk by chunk from :class:`MessageBlock` lists.

    Args:
        stream: Binary file opened for writing.
        compression: ``"zstd"``, ``"lz4"`` or ``""`` (none).
        zstd_level: zstd compression level (default -3, zstd's fast mode: much less CPU than
            level 1 for slightly larger files, see docs/benchmarks.md; every zstd decoder reads
            any level).
        fsync: Also ``os.fsync`` the file after every chunk.
        thread: Compress and write on the writer's thread (default); False: in the calling
            thread, before :meth:`write_chunk` returns (for a caller that already writes from a
            thread of its own: one thread hand-over less per chunk).
    """

    def __init__(
        self,
        stream: BinaryIO,
        compression: str = "zstd",
        zstd_level: int = -3,
        *,
        fsync: bool = False,
        thread: bool = True,
    ):
        self._stream = stream
        self._fsync = fsync
        self._threaded = thread
        self._thread: threading.Thread | None = None
        self._jobs: queue.SimpleQueue[_ChunkJob | None] = queue.SimpleQueue()
        self._done = threading.Lock()  # held from a chunk's hand-over until it is flushed
        self._error: OSError | None = None
        self._builder = RecordBuilder()
        self._fd = _descriptor(stream)
        self._compress = _compressor(compression, zstd_level)
        self.compression = compression
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        #: Per chunk written: start and end time, offset, length, message index offsets and length,
        #: compressed and uncompressed size (the ChunkIndex records of the summary).
        self._chunk_indexes: list[tuple[int, int, int, int, dict[int, int], int, int, int]] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._n_messages = 0
        self._t_min: int | None = None
        self._t_max = 0
        self._offset = 0

    def _write(self) -> None:
        self.wait()  # never interleave with a chunk in flight
        data = self._builder.end()
        self._stream.write(data)
        self._stream.flush()  # nothing stays in the stream's buffer: chunks go to the descriptor directly
        self._offset += len(data)

    def start(self, profile: str, library: str) -> None:
        """Write the magic and the header record."""
        self._stream.write(MAGIC)
        self._offset += len(MAGIC)
        Header(profile=profile, library=library).write(self._builder)
        self._write()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a schema record now; returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        schema = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = schema
        schema.write(self._builder)
        self._write()
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        """Write a channel record now; returns its id (1, 2, ...)."""
        cid = len(self._channels) + 1
        channel = Channel(
            id=cid, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata=dict(metadata or {})
        )
        self._channels[cid] = channel
        channel.write(self._builder)
        self._write()
        return cid

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record (indexed in the summary)."""
        offset = self._offset
        Metadata(name=name, metadata=data).write(self._builder)
        length = self._builder.count
        self._write()
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def write_chunk(self, blocks: list[MessageBlock], *, wait: bool = False) -> None:
        """Write one chunk with the given message blocks (in order) and its message indexes, then flush.

        The records, their message indexes, the chunk's times and its CRC are laid out on the
        calling thread; compression and the file write (C calls that release the GIL) run on
        the writer's thread. One chunk is in flight at most:
        the next call (and every other write) waits for it first.

        Args:
            blocks: The chunk's message blocks, in order.
            wait: Return only once the chunk is flushed to the operating system.

        Raises:
            OSError: A previous chunk could not be written (re-raised here).
        """
        blocks = [b for b in blocks if len(b.offsets)]
        if not blocks:
            if wait:
                self.wait()
            return
        by_channel: dict[int, list[MessageBlock]] = {}
        start_of: dict[int, int] = {}
        base = 0
        t_lo, t_hi = 1 << 64, 0
        counts = self._counts
        for b in blocks:  # each block's log times are non-decreasing: its first and last are its span
            cid = b.channel_id
            if cid in by_channel:
                by_channel[cid].append(b)
            else:
                by_channel[cid] = [b]
            start_of[id(b)] = base
            base += len(b.data)
            times = b.log_times_ns
            lo, hi = int(times[0]), int(times[-1])
            if lo < t_lo:
                t_lo = lo
            if hi > t_hi:
                t_hi = hi
            n = len(times)
            counts[cid] += n
            self._n_messages += n
        self._t_min = t_lo if self._t_min is None else min(self._t_min, t_lo)
        self._t_max = max(self._t_max, t_hi)
        parts = [(cid, _message_index(cid, recs, start_of)) for cid, recs in by_channel.items()]
        raw = blocks[0].data if len(blocks) == 1 else b"".join([b.data for b in blocks])
        self._submit(_ChunkJob(raw, t_lo, t_hi, parts))
        if wait:
            self.wait()

    # -- the writer's thread ----------------------------------------------------------------
    def _submit(self, job: _ChunkJob) -> None:
        if not self._threaded:
            self._write_job(job)
            return
        self._done.acquire()  # held while a chunk is in flight: waits for the previous one
        if self._error is not None:
            self._done.release()
            self._raise_error()
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="forcectl-mcap-writer", daemon=True)
            self._thread.start()
        self._jobs.put(job)

    def wait(self) -> None:
        """Block until the chunk in flight (if any) is written and flushed.

        Raises:
            OSError: Writing it failed (the error of the writer's thread).
        """
        self._done.acquire()
        self._done.release()
        self._raise_error()

    def _raise_error(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc

    @property
    def busy(self) -> bool:
        """True while a chunk is being compressed or written."""
        return self._done.locked()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self._write_job(job)
            except OSError as exc:
                self._error = exc
            finally:
                self._done.release()

    def _write_job(self, job: _ChunkJob) -> None:
        """Compress the chunk and write it with its message indexes in one system call (two GIL hand-overs)."""
        raw = job.raw
        packed = self._compress(raw)
        comp = self.compression.encode()
        chunk_start = self._offset
        # chunk record: opcode, length, start/end time, uncompressed size and CRC, compression, records
        body_len = 8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(packed)
        head = (
            _CHUNK_HEAD.pack(Opcode.CHUNK, body_len, job.t_lo, job.t_hi, len(raw), job.crc, len(comp))
            + comp
            + struct.pack("<Q", len(packed))
        )
        chunk_length = len(head) + len(packed)
        pos = chunk_start + chunk_length
        offsets: dict[int, int] = {}
        for cid, part in job.indexes:
            offsets[cid] = pos
            pos += len(part)
        index_bytes = b"".join([part for _, part in job.indexes])
        self._write_out(head, packed, index_bytes)
        self._offset = pos
        if self._fsync:
            os.fsync(self._stream.fileno())
        # the chunk index as its fields (the mcap record object is built once, in finish())
        self._chunk_indexes.append(
            (job.t_lo, job.t_hi, chunk_start, chunk_length, offsets, len(index_bytes), len(packed), len(raw))
        )

    def _write_out(self, *parts: bytes) -> None:
        """``parts`` to the operating system in one system call (``writev``; without a descriptor, the stream's write)."""
        fd = self._fd
        if fd is None:
            self._stream.write(b"".join(parts))
            self._stream.flush()
            return
        total = sum(len(p) for p in parts)
        done = os.writev(fd, parts)
        if done < total:  # a short write (rare on a regular file): the rest, byte-exact
            view = memoryview(b"".join(parts))[done:]
            while view:
                view = view[os.write(fd, view) :]

    def _stop(self) -> None:
        """Wait for the chunk in flight, then end the writer's thread (its error, if any, is raised after)."""
        if self._thread is not None:
            self._done.acquire()
            self._done.release()
            self._jobs.put(None)
            self._thread.join()
            self._thread = None
        self._raise_error()

    def abandon(self) -> None:
        """End the writer's thread after a write error (the file is not finished; nothing is raised)."""
        try:
            self._stop()
        except OSError:
            pass

    def _chunk_index(
        self,
        t_lo: int,
        t_hi: int,
        start: int,
        length: int,
        offsets: dict[int, int],
        index_length: int,
        packed: int,
        raw: int,
    ) -> ChunkIndex:
        return ChunkIndex(
            message_start_time=t_lo,
            message_end_time=t_hi,
            chunk_start_offset=start,
            chunk_length=length,
            message_index_offsets=offsets,
            message_index_length=index_length,
            compression=self.compression,
            compressed_size=packed,
            uncompressed_size=raw,
        )

    @property
    def n_chunks(self) -> int:
        """Chunks written so far."""
        return len(self._chunk_indexes)

    def finish(self) -> None:
        """Write the data end, the summary (schemas, channels, statistics, indexes), the footer and the magic."""
        self._stop()
        DataEnd(data_section_crc=0).write(self._builder)
        self._write()
        summary_start = self._offset
        sb = RecordBuilder()
        groups: list[SummaryOffset] = []

        def group(opcode: Opcode, records: list) -> None:
            if not records:
                return
            start = sb.count
            for r in records:
                r.write(sb)
            groups.append(
                SummaryOffset(group_opcode=opcode, group_start=summary_start + start, group_length=sb.count - start)
            )

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        stats = Statistics(
            message_count=self._n_messages,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._t_min or 0,
            message_end_time=self._t_max,
            channel_message_counts=dict(self._counts),
        )
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, [self._chunk_index(*c) for c in self._chunk_indexes])
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for g in groups:
            g.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._stream.write(summary)
        self._offset += len(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(
            self._builder
        )
        self._write()
        self._stream.write(MAGIC)


_SMALL_INDEX = 8  # message index entries of a block below which plain struct beats numpy


def _message_index(channel_id: int, blocks: list[MessageBlock], start_of: dict[int, int]) -> bytes:
    """The message index record of one channel's blocks in a chunk (entries in log-time order)."""
    if len(blocks) == 1 and len(blocks[0].offsets) <= _SMALL_INDEX:  # the scene's few messages: no numpy
        b = blocks[0]
        start = start_of[id(b)]
        flat: list[int] = []
        for t, o in zip(b.log_times_ns.tolist(), b.offsets.tolist(), strict=True):
            flat += (t, o + start)
        body = struct.pack(f"<{len(flat)}Q", *flat)
        return struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body)) + body
    given = blocks[0].entries if len(blocks) == 1 else None
    if given is not None:  # laid out with the records (the tick block)
        start = start_of[id(blocks[0])]
        entries = given if not start else given + np.array([0, start], dtype="<u8")
    elif len(blocks) == 1:
        b = blocks[0]
        entries = np.empty((len(b.offsets), 2), dtype="<u8")
        entries[:, 0] = b.log_times_ns
        entries[:, 1] = b.offsets
        start = start_of[id(b)]
        if start:
            entries[:, 1] += np.uint64(start)
    else:
        times = np.concatenate([b.log_times_ns for b in blocks])
        offs = np.concatenate([b.offsets + np.uint64(start_of[id(b)]) for b in blocks])
        entries = np.empty((len(times), 2), dtype="<u8")
        entries[:, 0] = times
        entries[:, 1] = offs
        if not bool(np.all(times[1:] >= times[:-1])):
            entries = entries[np.argsort(times, kind="stable")]
    body = entries.tobytes()
    return struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(body), channel_id, len(body)) + body


def _descriptor(stream: BinaryIO) -> int | None:
    """The file descriptor under ``stream`` (None for an in-memory or wrapped stream)."""
    try:
        return stream.fileno()
    except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is an OSError and a ValueError
        return None


def _compressor(compression: str, zstd_level: int) -> Callable[[bytes], bytes]:
    if compression == "zstd":
        import zstandard

        compress: Callable[[bytes], bytes] = zstandard.ZstdCompressor(level=zstd_level).compress
        return compress
    if compression == "lz4":
        import lz4.frame

        lz4_compress: Callable[[bytes], bytes] = lz4.frame.compress
        return lz4_compress
    if compression == "":
        return bytes
    raise ValueError(f"unknown compression {compression!r}")
