"""Session recordings (MCAP) and their export to pandas / Parquet."""

from __future__ import annotations

from .recording import EVENT_TOPIC, META_TOPIC, TICK_TOPIC, Recording, SessionRecorder, flatten_tick, read_recording

__all__ = ["EVENT_TOPIC", "META_TOPIC", "TICK_TOPIC", "Recording", "SessionRecorder", "flatten_tick", "read_recording"]
