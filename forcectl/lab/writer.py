"""The wall-clock run's recording written on its own thread: the control thread only queues rows.

A :class:`~forcectl.io.recording.SessionRecorder` encodes a chunk of ticks
(protobuf, zstd) and writes it to the file every ``chunk_duration_s``; on the
control thread that is a pause of a millisecond or more every tenth of a
second. :class:`BackgroundRecorder` has the recorder's writing API
(``write_tick``, ``write_flat``, ``write_event``, ``n_ticks``, ``n_chunks``,
``closed``, ``close``) but only appends each call to a queue; a writer thread
drains it every ``poll_s`` into the recorder, in call order (ticks and events
keep their order, nothing is dropped). An error of the recorder (a full disk)
is raised as a :class:`~forcectl.errors.RecordingError` by the next call on the
control thread; :meth:`close` writes everything still queued, then closes the file.
The runner calls :meth:`kick` right after each tick, so the writer works while
the control thread sleeps towards its next deadline (the two share the
interpreter lock; a chunk encoded across a tick at worst lengthens that tick by
the switch interval's share). The writer thread runs one real-time priority below the control thread when
that one has SCHED_FIFO (:func:`~forcectl.lab.pacing.helper_thread_policy`), so
the control thread preempts it and no normal process does.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

from .._checks import check_positive
from ..errors import RecordingError
from .pacing import helper_thread_policy

__all__ = ["BackgroundRecorder"]


class BackgroundRecorder:
    """A recorder's writes queued by the caller and performed by a writer thread (see the module docstring).

    Args:
        recorder: The :class:`~forcectl.io.recording.SessionRecorder` (owned from now on: closed by :meth:`close`).
        poll_s: The writer thread's period [s].
    """

    def __init__(self, recorder: Any, *, poll_s: float = 0.02):
        self.recorder = recorder
        self.poll_s = check_positive("poll_s", poll_s)
        self._q: deque[tuple[Any, ...]] = deque()
        self._wake = threading.Event()
        self._stop = False
        self._closed = False
        self._error: BaseException | None = None
        #: Ticks queued (the caller's count: the first tick is a ``write_tick``, later ones ``write_flat``).
        self.n_ticks = 0
        #: Largest queue length seen (calls waiting for the writer).
        self.max_queued = 0
        self._thread = threading.Thread(target=self._run, name="forcectl-recorder", daemon=True)
        self._thread.start()

    @property
    def path(self) -> Any:
        """The recording's path."""
        return self.recorder.path

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    @property
    def n_chunks(self) -> int:
        """Chunks the recorder has written so far."""
        return int(self.recorder.n_chunks)

    def _put(self, item: tuple[Any, ...]) -> None:
        if self._error is not None:
            err, self._error = self._error, None
            raise RecordingError(str(self.recorder.path), f"the writer thread failed: {err}") from err
        if self._closed:
            raise RecordingError(str(self.recorder.path), "write after close()")
        q = self._q
        q.append(item)
        if len(q) > self.max_queued:
            self.max_queued = len(q)

    def write_tick(self, mapping: Mapping[str, Any]) -> None:
        """Queue one tick as a mapping (see ``SessionRecorder.write_tick``)."""
        self._put(("tick", dict(mapping)))
        self.n_ticks += 1

    def write_flat(self, row: list[Any]) -> None:
        """Queue one tick as its flat values (the list is kept: do not reuse it)."""
        self._put(("flat", row))
        self.n_ticks += 1

    def write_event(self, t: float, kind: str, detail: str = "", **fields: Any) -> None:
        """Queue one event for the events channel."""
        self._put(("event", t, kind, detail, fields))

    def write_events(self, events: Iterable[tuple[float, str, str, Mapping[str, Any]]]) -> None:
        """Queue several events ``(t [s], kind, detail, fields)``, written in one chunk."""
        self._put(("events", list(events)))

    def kick(self) -> None:
        """Wake the writer now (the control thread after its tick: the time until the next deadline is free)."""
        self._wake.set()

    def _drain(self) -> None:
        q, rec = self._q, self.recorder
        while q:
            item = q.popleft()
            if item[0] == "flat":
                rec.write_flat(item[1])
            elif item[0] == "tick":
                rec.write_tick(item[1])
            elif item[0] == "events":
                rec.write_events(item[1])
            else:
                rec.write_event(item[1], item[2], item[3], **item[4])

    def _run(self) -> None:
        helper_thread_policy()
        while True:
            stop = self._stop
            try:
                self._drain()
            except BaseException as exc:  # said on the control thread's next call; the rest is dropped
                self._error = exc
                self._q.clear()
            if stop:
                return
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def close(self) -> None:
        """Write everything queued, then close the recording (idempotent).

        Raises:
            RecordingError: the writer thread failed.
        """
        if self._closed:
            return
        self._closed = True
        self._stop = True
        self._wake.set()
        self._thread.join()
        try:
            if self._error is not None:
                raise RecordingError(str(self.recorder.path), f"the writer thread failed: {self._error}")
        finally:
            self.recorder.close()
