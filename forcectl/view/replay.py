"""Replay of a recording in the :class:`~forcectl.view.app.SessionView`: play/pause, seek, speed.

The replay feeds the view the recording's records in time order (the same
:meth:`SessionView.feed` the live loop uses), ``speed`` seconds of session per
second of wall time. Seeking backwards resets the view, carves the bone along
the trajectory up to the new time and refills the plots' history.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from .app import SessionView
from .records import Timeline

__all__ = ["SPEEDS", "Replay", "anatomy_of", "robot_of"]

#: Playback speeds offered in the panel (session seconds per wall second).
SPEEDS = ("0.1", "0.25", "0.5", "1", "2", "4", "8")


def anatomy_of(metadata: dict[str, Any]) -> Any:
    """The anatomy a recording was made on, when the metadata names the procedural phantom (else None)."""
    src = str(metadata.get("anatomy", ""))
    if not src.startswith("phantom"):
        return None
    from ..twin.phantom import temporal_bone_phantom

    seed = 0
    if src.startswith("phantom(seed=") and src.endswith(")"):
        try:
            seed = int(src[len("phantom(seed=") : -1])
        except ValueError:
            seed = 0
    return temporal_bone_phantom(seed=seed)


def robot_of(metadata: dict[str, Any]) -> Any:
    """The robot model a recording names, when it is the bundled REMS (else None).

    The name is the metadata's ``"robot_model"`` (a lab run's, whose ``"robot"`` is the backend
    kind), else its ``"robot"`` (a simulated session's).
    """
    if str(metadata.get("robot_model", metadata.get("robot", ""))) != "rems":
        return None
    try:
        from ..admittance.kinematics import RobotModel

        return RobotModel.rems()
    except ImportError:  # Pinocchio missing: the shaft is drawn along the base's +z
        return None


class Replay:
    """Play a :class:`Timeline` into a view, with the panel's play checkbox, time slider and speed menu.

    Args:
        view: The view to feed.
        timeline: The recording's records.
        speed: Initial speed (one of :data:`SPEEDS`, as a number).
        playing: Start playing at once.
        rate_hz: Replay steps per second of wall time [Hz].
    """

    def __init__(
        self, view: SessionView, timeline: Timeline, *, speed: float = 1.0, playing: bool = True, rate_hz: float = 30.0
    ):
        self.view = view
        self.timeline = timeline
        self.t0 = float(timeline.t[0])
        self._lock = threading.RLock()
        self._index = -1  # last record fed
        self._time = self.t0
        self._from_server = False
        gui = view.server.gui
        with gui.add_folder("Replay"):
            self.gui_play: Any = gui.add_checkbox("play", playing)
            self.gui_time: Any = gui.add_slider("time [s]", 0.0, max(timeline.duration_s, 1e-3), 0.01, 0.0)
            label = next((s for s in SPEEDS if float(s) == speed), "1")
            self.gui_speed: Any = gui.add_dropdown("speed", SPEEDS, initial_value=label)
        self.gui_time.on_update(self._on_seek)
        self._period = 1.0 / rate_hz
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="forcectl-replay", daemon=True)
        self.seek(self.t0)
        self._thread.start()

    @property
    def time_s(self) -> float:
        """Current replay time (recording time) [s]."""
        return self._time

    @property
    def finished(self) -> bool:
        """True once the last record was fed."""
        return self._index >= len(self.timeline) - 1

    def _on_seek(self, _event: Any) -> None:
        if not self._from_server:
            self.seek(self.t0 + float(self.gui_time.value))

    def seek(self, t: float) -> None:
        """Jump to recording time ``t`` [s] (the view shows the tick at or before it)."""
        tl = self.timeline
        with self._lock:
            i = tl.index_at(t)
            if i < self._index or self._index < 0:
                self.view.reset()
                start = tl.index_at(tl.t[i] - self.view.history_s)
                if self.view.carver is not None:
                    self.view.carver.carve_all(tl.tip[:start], tl.force_norm[:start], tl.drill_on[:start])
                self._index = start - 1
            self._advance_to(i)
            self._time = max(float(t), float(tl.t[0]))

    def _advance_to(self, i: int) -> None:
        for k in range(self._index + 1, i + 1):
            self.view.feed(self.timeline.record(k))
        self._index = max(self._index, i)

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(self._period):
            now = time.monotonic()
            dt, last = now - last, now
            if not self.gui_play.value or self.finished:
                continue
            with self._lock:
                self._time += dt * float(self.gui_speed.value)
                self._advance_to(self.timeline.index_at(self._time))
                self._from_server = True
                try:
                    self.gui_time.value = min(self._time - self.t0, self.gui_time.max)
                finally:
                    self._from_server = False

    def close(self) -> None:
        """Stop playing."""
        self._stop.set()
        self._thread.join(timeout=2.0)
