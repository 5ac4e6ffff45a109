"""The live view of a running loop: ``forcectl simulate --view`` and ``forcectl run --view``.

The view is started before the session (so a port in use fails before any
work), subscribed to the control loop through a bounded queue of its own (a
slow browser never delays a tick; dropped ticks are counted by the
subscription), and kept serving after the session until Ctrl-C when the
command runs on a terminal.
"""

from __future__ import annotations

import sys
import time
from typing import Any

from ..errors import ConfigError
from .app import SessionView, ViewSubscriber

__all__ = ["VIEW_PORT_DEFAULT", "hold", "start_live_view"]

#: Default TCP port of the live view.
VIEW_PORT_DEFAULT = 8080


def start_live_view(
    anatomy: Any, port: int, host: str = "127.0.0.1", robot: Any = None
) -> tuple[SessionView, ViewSubscriber]:
    """A view on ``host:port`` and the loop subscriber that feeds it (``robot``: see :class:`SessionView`).

    Raises:
        ConfigError: The view extra is not installed, or the port is in use.
    """
    try:
        import skimage  # noqa: F401
        import viser  # noqa: F401
    except ImportError as exc:
        raise ConfigError("--view", exc.name, "the view needs the view extra: pip install 'forcectl[view]'") from None
    view = SessionView(anatomy, {}, host=host, port=port, robot=robot)
    return view, ViewSubscriber(view)


def hold(view: SessionView, out: Any) -> None:
    """After the session: keep the page up until Ctrl-C on a terminal, then stop the server."""
    try:
        if sys.stdin is not None and sys.stdin.isatty():
            out.print(f"session over; the view stays at {view.url} (Ctrl-C to stop)")
            while True:
                time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()
