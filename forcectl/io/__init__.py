"""Session recordings (MCAP): write them with :class:`SessionRecorder`, read them with :func:`read_recording`.

A :class:`Recording` holds the tick table (pandas, ready for Parquet), the
metadata and the events. Helpers stay importable from their modules: the MCAP
topic names (``TICK_TOPIC``, ``META_TOPIC``, ``EVENT_TOPIC``) in
:mod:`forcectl.io.reader`, ``flatten_tick`` (one tick as a flat row) in
:mod:`forcectl.io.recording`, the scene messages in :mod:`forcectl.io.scene`
and the atomic writes of every output in :mod:`forcectl.io.atomic`.
"""

from __future__ import annotations

from .recording import Recording, SessionRecorder, read_recording

__all__ = ["Recording", "SessionRecorder", "read_recording"]
