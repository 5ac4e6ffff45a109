"""Session recordings: MCAP files written incrementally and crash-safe, read back as pandas.

Layout of a recording written with the default ``tick_format="foxglove"``
(details, schemas and how to open a file in Foxglove: docs/guide/recordings.md):

* ``/forcectl/meta`` (JSON, schema ``forcectl.Meta``): one message at the start
  with the session metadata (also stored as the MCAP metadata record ``forcectl``).
* ``/forcectl/tick`` (protobuf, schema ``forcectl.Tick``): one message per
  control tick whose fields are the flattened tick columns (numpy arrays
  flattened to ``name_0 .. name_k``, ``None`` written as ``""``; see
  :mod:`forcectl.io.tickcodec`), so Foxglove plots ``/forcectl/tick.sigma``.
* ``/forcectl/event`` (JSON, schema ``forcectl.Event``): faults and notes,
  ``{"t", "kind", "detail", ...}``; the same events as ``foxglove.Log`` on ``/forcectl/log``.
* ``/forcectl/tf``, ``/forcectl/scene/tool``, ``/forcectl/scene/anatomy``:
  the scene as Foxglove's well-known 3D schemas (:mod:`forcectl.io.scene`).

``tick_format="json"`` and ``"binary"`` write the earlier chunked layout
(schema ``forcectl.TickBatch``: the ticks of one chunk column-wise in one JSON
message, numbers as JSON arrays or base64 float64); ``"per_tick"`` one JSON
object per tick (schema ``forcectl.Tick`` as JSON schema). They stay readable and
writable (:mod:`forcectl.io.chunked`).

Crash safety: ticks are collected in memory and handed over as one MCAP chunk
as soon as they span ``chunk_duration_s`` of recorded time (default 0.1 s), and
on every event. The chunk is compressed, written and flushed to the operating
system on the writer's thread (:mod:`forcectl.io._mcap`), and the next tick
waits for it if it is not done yet (events and :meth:`SessionRecorder.flush`
wait at once). A process killed with SIGKILL therefore leaves a file whose
complete chunks are readable; at most ``chunk_duration_s`` and one tick of ticks are lost. :func:`read_recording` reads such a
truncated file sequentially, keeps every complete chunk and reports
``truncated=True``. (The data reaches the OS page cache; pass ``fsync=True`` to
survive a power loss too, at a cost per chunk.)
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .._checks import check_positive
from ..errors import RecordingError
from ._mcap import McapFileWriter, MessageBlock, single_block
from .chunked import batch_block, json_schema, json_tick_blocks
from .reader import EVENT_TOPIC, META_TOPIC, TICK_TOPIC, Recording, read_recording
from .scene import ANATOMY_TOPIC, LOG_TOPIC, TF_TOPIC, SceneWriter, StructureMesh
from .tickcodec import COLUMNS_KEY, SCHEMA_NAME, TickEncoder, tick_schema
from .values import flatten_tick, ns, robot_name, schema_type, to_jsonable

__all__ = [
    "EVENT_TOPIC",
    "META_TOPIC",
    "TICK_TOPIC",
    "TICK_FORMATS",
    "Recording",
    "SessionRecorder",
    "flatten_tick",
    "read_recording",
]

_PROFILE = "forcectl"
#: The tick formats :class:`SessionRecorder` writes (the first is the default).
TICK_FORMATS = ("foxglove", "json", "binary", "per_tick")
_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}
_EVENT_SCHEMA = {
    "type": "object",
    "title": "forcectl.Event",
    "properties": {"t": {"type": "number"}, "kind": {"type": "string"}, "detail": {"type": "string"}},
    "required": ["t", "kind"],
}
_INF = math.inf


class SessionRecorder:
    """Write a session to an MCAP file, incrementally and crash-safe.

    Args:
        path: Output file (``.mcap``); parent folders are created.
        metadata: Session metadata (seed, surgeon, assist, parameters, ...);
            must be JSON-serialisable after numpy conversion.
        chunk_duration_s: Recorded time spanned by one chunk before it is
            written and flushed [s] (default 0.1 s: at most 100 ms lost on a kill).
        compression: ``"zstd"`` (default, when available), ``"lz4"`` or ``"none"``.
        tick_format: ``"foxglove"`` (default: one protobuf message per tick plus
            the Foxglove scene channels), ``"json"`` / ``"binary"`` (the chunked
            ``forcectl.TickBatch`` layout, JSON arrays or base64 float64) or
            ``"per_tick"`` (one JSON object per tick; the costliest to write).
        fsync: Also ``os.fsync`` after each chunk (survives power loss; slower).
        writer_thread: Compress and write each chunk on a writer thread (default); False: in the
            calling thread (a caller on a thread of its own, as the lab's background recorder).
        meshes: Structure surfaces written once to ``/forcectl/scene/anatomy``
            (``tick_format="foxglove"`` only; see :func:`forcectl.view.meshes.structure_meshes`).
        scene_rate_hz: Rate of the tool and tip-transform scene messages [Hz] (``"foxglove"`` only).
        robot: A robot model with ``tool_pose(q) -> (p, R)`` (a
            :class:`~forcectl.admittance.kinematics.RobotModel`): the scene's tool frame
            follows the recorded joints ``q_0..`` (``"foxglove"`` only; default: base axes);
            the metadata gets its name as ``"robot"`` (see :func:`robot_name`).
        bone: The drilled bone's surface for the scene (``"foxglove"`` only): an object with
            ``names``, ``meshes()``, ``submit(tips, force_norm, drill_on)``, ``request(t)``,
            ``set_encoder(fn)``, ``encoded()``, ``finish(t)`` and ``close()``, as
            :class:`forcectl.view.drilled.DrilledBone`; its surface is re-published at
            ``bone_rate_hz`` of recorded time on ``/forcectl/scene/anatomy`` while it is drilled.
        bone_rate_hz: Most bone surface updates per second of recorded time [Hz].

    Raises:
        RecordingError: The file cannot be created, or an option is unknown.

    Example:
        >>> with SessionRecorder("run.mcap", {"seed": 0}) as rec:  # doctest: +SKIP
        ...     rec.write_tick({"t": 0.0, "q": q, "sigma": 1.7})
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        metadata: Mapping[str, Any] | None = None,
        *,
        chunk_duration_s: float = 0.1,
        compression: str = "zstd",
        tick_format: str = "foxglove",
        fsync: bool = False,
        writer_thread: bool = True,
        meshes: Sequence[StructureMesh] | None = None,
        scene_rate_hz: float = 30.0,
        robot: Any = None,
        bone: Any = None,
        bone_rate_hz: float = 1.0,
    ):
        if not isinstance(path, str | os.PathLike):
            raise RecordingError(repr(path), f"parameter path must be a file path, got {type(path).__name__}")
        self.path = Path(path)
        self.chunk_duration_s = check_positive("chunk_duration_s", chunk_duration_s)
        check_positive("scene_rate_hz", scene_rate_hz)
        if compression not in _COMPRESSION:
            raise RecordingError(
                str(self.path), f"unknown compression {compression!r}; expected one of {sorted(_COMPRESSION)}"
            )
        if tick_format not in TICK_FORMATS:
            raise RecordingError(str(self.path), f"unknown tick_format {tick_format!r}; expected one of {TICK_FORMATS}")
        self.metadata: dict[str, Any] = to_jsonable(dict(metadata or {}))
        self.tick_format = tick_format
        self._fsync = bool(fsync)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise RecordingError(str(self.path), f"cannot create ({exc.strerror})") from None
        try:
            self._writer = McapFileWriter(
                self._file, _COMPRESSION[compression], fsync=self._fsync, thread=bool(writer_thread)
            )
        except ImportError as exc:  # the compression library is missing
            self._writer = McapFileWriter(self._file, "", fsync=self._fsync, thread=bool(writer_thread))
            self.metadata.setdefault("_recording_note", f"compression {compression} unavailable ({exc}); none used")
        self._scene: SceneWriter | None = None
        self._scene_channels: dict[str, int] = {}
        self._tick_channel: int | None = None
        self._encoder: TickEncoder | None = None
        self._keys: tuple[str, ...] = ()
        self._cols: tuple[str, ...] = ()
        self._n_cols = -1  # the row length write_flat takes: -1 before the first tick and after close()
        self._t_index = 0
        self._types: tuple[str, ...] = ()
        self._rows: list[list[Any]] = []
        self._batch_t0 = 0.0
        self._seq = 0
        self._in_flight = False
        self._closed = False
        self._last_t = -math.inf
        self.n_ticks = 0
        self.n_chunks = 0
        self._robot = robot
        if robot is not None and tick_format == "foxglove":
            self.metadata.setdefault("robot", robot_name(robot))
        self._bone = bone if tick_format == "foxglove" else None
        self._bone_period_s = 1.0 / check_positive("bone_rate_hz", bone_rate_hz)
        self._bone_next_t = -math.inf
        self._bone_cols: tuple[int, int, int, int, int] | None = None
        try:
            self._start(meshes, scene_rate_hz)
        except OSError as exc:
            self._closed = True
            self._writer.abandon()
            with contextlib.suppress(OSError):
                self._file.close()
            raise RecordingError(str(self.path), f"cannot write ({exc.strerror or exc})") from None
        self._flush()

    def _start(self, meshes: Sequence[StructureMesh] | None, scene_rate_hz: float) -> None:
        """The header, schemas, channels, metadata and the first chunk (metadata message, scene), on the OS."""
        w = self._writer
        w.start(profile=_PROFILE, library="forcectl")
        meta_schema = w.register_schema(
            "forcectl.Meta", "jsonschema", json.dumps({"type": "object", "title": "forcectl.Meta"}).encode()
        )
        event_schema = w.register_schema("forcectl.Event", "jsonschema", json.dumps(_EVENT_SCHEMA).encode())
        self._meta_channel = w.register_channel(META_TOPIC, "json", meta_schema)
        self._event_channel = w.register_channel(EVENT_TOPIC, "json", event_schema)
        w.add_metadata("forcectl", {"json": json.dumps(self.metadata)})
        first = [single_block(self._meta_channel, 0, 0, json.dumps(self.metadata).encode())]
        if self.tick_format == "foxglove":
            first += self._start_scene(meshes, scene_rate_hz)
        w.write_chunk(first, wait=True)

    def _start_scene(self, meshes: Sequence[StructureMesh] | None, rate_hz: float) -> list[MessageBlock]:
        robot = self._robot
        rotation = None if robot is None else (lambda q: robot.tool_pose(q)[1])
        if self._bone is not None:  # the bone as tiles (re-published where drilled), the rest as given
            names = set(self._bone.names)
            meshes = [m for m in meshes or () if m.name not in names] + list(self._bone.meshes())
        scene = self._scene = SceneWriter(self.metadata, meshes, scene_rate_hz=rate_hz, tool_rotation=rotation)
        if self._bone is not None:
            self._bone.set_encoder(scene.anatomy_update)  # the updates are encoded on the bone's thread too
        for topic, (name, data) in scene.schemas().items():
            if topic == ANATOMY_TOPIC and not scene.meshes:
                continue
            sid = self._writer.register_schema(name, "protobuf", data)
            self._scene_channels[topic] = self._writer.register_channel(topic, "protobuf", sid)
        blocks = [single_block(self._scene_channels[TF_TOPIC], self._next_seq(), 0, scene.registration())]
        if scene.meshes:
            blocks.append(single_block(self._scene_channels[ANATOMY_TOPIC], self._next_seq(), 0, scene.anatomy()))
        return blocks

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    # ------------------------------------------------------------------ writing
    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    @property
    def columns(self) -> tuple[str, ...]:
        """Flattened tick columns of the current batch (``()`` before the first tick)."""
        return self._cols

    def write_tick(self, mapping: Mapping[str, Any]) -> None:
        """Record one control tick (needs a finite, non-decreasing ``"t"`` [s]).

        The first tick fixes the flattened columns; later ticks with the same
        keys in the same order and the same array sizes take a fast path (a list
        of values, no per-tick encoding). A tick with other keys closes the
        chunk and starts a new one (with a new tick channel in the ``"foxglove"`` format).

        Raises:
            RecordingError: The recorder is closed, ``t`` is missing, not finite
                or earlier than the previous tick, or a field has an unsupported type.
        """
        if self._closed:
            raise RecordingError(str(self.path), "write_tick after close()")
        if not isinstance(mapping, Mapping):
            raise RecordingError(str(self.path), f"write_tick needs a mapping, got {type(mapping).__name__}")
        t = mapping.get("t")
        if not isinstance(t, numbers.Real) or isinstance(t, bool) or not math.isfinite(t) or t < self._last_t:
            raise RecordingError(str(self.path), f"tick field 't' must be a finite non-decreasing time [s], got {t!r}")
        row = self._fast_row(mapping)
        if row is None:
            flat = flatten_tick(mapping)
            cols = tuple(flat)
            types = tuple(schema_type(v) for v in flat.values())
            if self._rows and (cols != self._cols or types != self._types):
                self._emit_batch()
                self._in_flight = True
                self._flush()
            if (cols, types) != (self._cols, self._types):
                self._tick_channel = None
                self._encoder = None
            self._keys = tuple(mapping)
            self._cols = cols
            self._n_cols = len(cols)
            self._t_index = cols.index("t")
            self._types = types
            row = list(flat.values())
        self._append(row, float(t))

    def write_flat(self, row: list[Any]) -> None:
        """Record one tick given as its flattened values, in :attr:`columns` order.

        The hot path of long sessions: a caller that records the same fields
        every tick writes its first tick with :meth:`write_tick` (which fixes the
        columns) and every later one as a flat list, built with ``list.extend``
        of ``array.tolist()``; no dict is built per tick. The list is kept
        as it is (the caller must not reuse it). Values must have the column's
        type (numbers for numeric columns); ``"t"`` is checked like in :meth:`write_tick`.

        Raises:
            RecordingError: No tick was written yet, the row length is not
                ``len(columns)``, or ``t`` is missing, not finite or decreasing.
        """
        if len(row) != self._n_cols:  # also closed, or no columns yet (-1)
            self._flat_error(row)
        t = row[self._t_index]
        if type(t) is not float:
            if not isinstance(t, numbers.Real) or isinstance(t, bool):
                raise RecordingError(
                    str(self.path), f"tick field 't' must be a finite non-decreasing time [s], got {t!r}"
                )
            t = float(t)
        if not (self._last_t <= t < _INF):  # NaN fails; so do -inf (after the first tick) and +inf
            raise RecordingError(str(self.path), f"tick field 't' must be a finite non-decreasing time [s], got {t!r}")
        if self._in_flight:  # the chunk handed to the writer at the previous tick must be on the OS by now
            self._in_flight = False
            self._wait()
        self._last_t = t
        rows = self._rows
        if not rows:
            self._batch_t0 = t
        rows.append(row)
        self.n_ticks += 1
        if t - self._batch_t0 >= self.chunk_duration_s:
            self._emit_batch()
            self._in_flight = True
            self._flush()

    def _flat_error(self, row: list[Any]) -> None:
        """The RecordingError of a write_flat call that cannot be taken (closed, no columns, wrong length)."""
        if self._closed:
            raise RecordingError(str(self.path), "write_flat after close()")
        if not self._cols:
            raise RecordingError(str(self.path), "write_flat before the first write_tick (no columns yet)")
        raise RecordingError(
            str(self.path), f"write_flat row has {len(row)} values, expected {len(self._cols)} columns"
        )

    def _append(self, row: list[Any], t: float) -> None:
        if self._in_flight:  # the chunk handed to the writer at the previous tick must be on the OS by now
            self._in_flight = False
            self._wait()
        self._last_t = t
        if not self._rows:
            self._batch_t0 = t
        self._rows.append(row)
        self.n_ticks += 1
        if t - self._batch_t0 >= self.chunk_duration_s:
            self._emit_batch()
            self._in_flight = True
            self._flush()

    def _fast_row(self, mapping: Mapping[str, Any]) -> list[Any] | None:
        if tuple(mapping) != self._keys:
            return None
        row: list[Any] = []
        ext = row.extend
        app = row.append
        for v in mapping.values():
            if type(v) is np.ndarray:
                ext(v.ravel().tolist())
            elif v is None:
                app("")
            else:
                app(v)
        return row if len(row) == len(self._cols) else None

    def _emit_batch(self) -> None:
        rows = self._rows
        if not rows:
            return
        self._rows = []
        try:
            if self.tick_format == "foxglove":
                blocks = self._foxglove_blocks(rows)
            elif self.tick_format == "per_tick":
                cid = self._legacy_channel("forcectl.Tick")
                blocks = json_tick_blocks(rows, self._cols, self._t_index, cid, self._seq + 1)
                self._seq += len(rows)
            else:
                cid = self._legacy_channel("forcectl.TickBatch")
                binary = self.tick_format == "binary"
                blocks = [batch_block(rows, self._cols, self._types, binary, self._batch_t0, cid, self._next_seq())]
        except (TypeError, ValueError) as exc:
            raise RecordingError(str(self.path), f"cannot encode tick fields ({exc})") from None
        except RecordingError as exc:
            raise RecordingError(str(self.path), exc.detail) from None
        try:
            self._writer.write_chunk(blocks)
        except OSError as exc:
            raise RecordingError(str(self.path), f"cannot write ({exc.strerror or exc})") from None

    def _wait(self) -> None:
        """Wait for the chunk in flight (errors of the writer's thread as RecordingError)."""
        try:
            self._writer.wait()
        except OSError as exc:
            raise RecordingError(str(self.path), f"cannot write ({exc.strerror or exc})") from None

    def _foxglove_blocks(self, rows: list[list[Any]]) -> list[MessageBlock]:
        if self._encoder is None:
            schema = tick_schema(self._cols, self._types)
            sid = self._writer.register_schema(SCHEMA_NAME, "protobuf", schema)
            meta = {COLUMNS_KEY: json.dumps(list(self._cols))}
            cid = self._writer.register_channel(TICK_TOPIC, "protobuf", sid, meta)
            self._encoder = TickEncoder(self._cols, self._types, cid)
            if self._scene is not None:
                self._scene.set_columns(self._cols)
        block = self._encoder.encode(rows, self._seq + 1)
        self._seq += len(rows)
        blocks = [block]
        if self._scene is not None:
            extra = self._scene.tool_blocks(rows, self._t_index, self._scene_channels, self._seq + 1)
            self._seq += sum(len(b.offsets) for b in extra)
            blocks += extra
        if self._bone is not None:
            blocks += self._bone_blocks(rows)
        return blocks

    def _bone_blocks(self, rows: list[list[Any]]) -> list[MessageBlock]:
        """Carve the chunk's ticks into the bone; ask for a re-mesh at the bone rate; the finished ones."""
        bone = self._bone
        assert bone is not None
        if self._bone_cols is None:
            c = {name: i for i, name in enumerate(self._cols)}
            tip = next((p for p in ("tip_patient", "tip") if all(f"{p}_{i}" in c for i in range(3))), None)
            if tip is None or "force_norm" not in c:
                self._bone = None  # nothing to carve with: the anatomy stays as it was
                return []
            drill = c.get("drill_on", c["force_norm"])
            self._bone_cols = (c[f"{tip}_0"], c[f"{tip}_1"], c[f"{tip}_2"], c["force_norm"], drill)
        ix, iy, iz, f, d = self._bone_cols
        has_drill = d != f
        arr = np.array([(r[ix], r[iy], r[iz], r[f], bool(r[d]) if has_drill else True) for r in rows], dtype=float)
        bone.submit(arr[:, :3], arr[:, 3], arr[:, 4] > 0)  # carved on the bone's thread
        t = float(rows[-1][self._t_index])
        if t >= self._bone_next_t and bone.request(t):
            self._bone_next_t = t + self._bone_period_s
        return self._bone_updates(bone.encoded())

    def _bone_updates(self, updates: list[tuple[float, bytes]]) -> list[MessageBlock]:
        """Blocks of the anatomy updates the bone's thread meshed and encoded."""
        cid = self._scene_channels[ANATOMY_TOPIC]
        return [single_block(cid, self._next_seq(), ns(t), data) for t, data in updates]

    def _legacy_channel(self, name: str) -> int:
        """The JSON tick channel of the earlier formats (registered with the first chunk)."""
        if self._tick_channel is None:
            schema = json_schema(name, self._cols, self._types)
            sid = self._writer.register_schema(name, "jsonschema", schema)
            self._tick_channel = self._writer.register_channel(TICK_TOPIC, "json", sid)
        return self._tick_channel

    def write_event(self, t: float, kind: str, detail: str = "", **fields: Any) -> None:
        """Record an event (fault, note, phase change) at time ``t`` [s]; flushed at once."""
        self.write_events([(t, kind, detail, fields)])

    def write_events(self, events: Iterable[tuple[float, str, str, Mapping[str, Any]]]) -> None:
        """Record several events ``(t [s], kind, detail, fields)`` in one chunk; flushed at once.

        The same records as one :meth:`write_event` per event, for one chunk and
        one flush (a control loop writes its frequent events this way).
        """
        if self._closed:
            raise RecordingError(str(self.path), "write_event after close()")
        checked = []
        for t, kind, detail, fields in events:
            try:
                tt = float(t)
            except (TypeError, ValueError):
                raise RecordingError(str(self.path), f"event time must be a number [s], got {t!r}") from None
            if not math.isfinite(tt):
                raise RecordingError(str(self.path), f"event time must be finite, got {t!r}")
            checked.append((tt, str(kind), str(detail), fields))
        if not checked:
            return
        self._emit_batch()
        blocks = []
        for tt, kind, detail, fields in checked:
            msg = {"t": tt, "kind": kind, "detail": detail, **to_jsonable(fields)}
            blocks.append(single_block(self._event_channel, self._next_seq(), ns(tt), json.dumps(msg).encode()))
            if self._scene is not None:
                log = self._scene.log(tt, kind, detail)
                blocks.append(single_block(self._scene_channels[LOG_TOPIC], self._next_seq(), ns(tt), log))
        self._writer.write_chunk(blocks)
        self._in_flight = False
        self._wait()
        self._flush()

    def flush(self) -> None:
        """Write the pending ticks as a chunk and flush the file now."""
        if not self._closed:
            self._emit_batch()
            self._in_flight = False
            self._wait()
            self._flush()

    def close(self) -> None:
        """Write the last chunk and the MCAP summary, and close the file (idempotent)."""
        if self._closed:
            return
        try:
            self._emit_batch()
            if self._bone is not None and self._scene is not None:  # the bone as it was left
                self._bone.finish(max(self._last_t, 0.0))
                self._bone.close()
                last = self._bone.encoded()
                if last:
                    self._writer.write_chunk(self._bone_updates(last))
        finally:
            self._closed = True
            self._n_cols = -1
            try:
                self._writer.finish()
                self._file.flush()
                if self._fsync:
                    os.fsync(self._file.fileno())
            except OSError as exc:
                raise RecordingError(str(self.path), f"cannot write ({exc.strerror or exc})") from None
            finally:
                self._file.close()

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _flush(self) -> None:
        """Count a chunk handed to the writer (which flushes, and fsyncs if asked, after every chunk)."""
        self.n_chunks += 1
