"""The live and replay view of a session in the browser (``forcectl view``; needs the ``view`` extra).

The concepts: the :class:`SessionView` served from the process (viser is
imported when a view starts, not when this package loads), the
:class:`ViewSubscriber` that feeds it from a running control loop, and the
:class:`Replay` of a recording's :class:`Timeline`.

Helpers stay importable from their modules: the live view's start and hold
(``start_live_view``, ``hold``) in :mod:`forcectl.view.live`, the records a
view draws (``record_from_loop_tick``) in :mod:`forcectl.view.records`, the
structure meshes in :mod:`forcectl.view.meshes`, the drilled bone in
:mod:`forcectl.view.drilled` and :mod:`forcectl.view.carve`.
"""

from __future__ import annotations

from .app import SessionView, ViewSubscriber
from .records import Timeline
from .replay import Replay

__all__ = ["Replay", "SessionView", "Timeline", "ViewSubscriber"]
