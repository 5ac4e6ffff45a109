"""``forcectl view``: replay a recording in the browser (3D scene, panel, plots; play/pause/seek/speed)."""

from __future__ import annotations

import argparse
import time
from typing import Any

from ..errors import ConfigError
from .common import console, err_console
from .options import Opt, nonneg_int, positive_float, string

NAME = "view"
HELP = "replay a recording in the browser: the tool in the anatomy, forces, sigma, regime (needs the view extra)"
POSITIONAL = None
OPTIONS: tuple[Opt, ...] = (
    Opt("host", ("--host",), string, "127.0.0.1", "interface to serve the page on"),
    Opt("port", ("--port",), nonneg_int, 8080, "TCP port of the page (http://HOST:PORT)"),
    Opt("speed", ("--speed",), positive_float, 1.0, "initial playback speed (session seconds per second)"),
    Opt(
        "anatomy",
        ("--anatomy",),
        string,
        None,
        "anatomy to draw: 'phantom' or a file as for simulate (default: the recording's, when it names the phantom)",
    ),
    Opt("serve_s", ("--serve-s",), positive_float, None, "stop after this many seconds (default: until Ctrl-C)"),
)


def configure(parser: argparse.ArgumentParser) -> None:
    """The recording to replay."""
    parser.add_argument("recording", metavar="RECORDING", help="recording file (.mcap)")


def _anatomy(o: dict[str, Any], metadata: dict[str, Any]) -> Any:
    from ..view.replay import anatomy_of

    if o["anatomy"] is None:
        return anatomy_of(metadata)
    from ..study import AnatomySource

    return AnatomySource.parse(o["anatomy"], 0, None, None).load()


def run(o: dict[str, Any], ns: argparse.Namespace) -> int:
    """Run the command with the resolved options."""
    port = o["port"]
    try:
        import skimage  # noqa: F401
        import viser  # noqa: F401
    except ImportError as exc:
        raise ConfigError("view", exc.name, "the view needs the view extra: pip install 'forcectl[view]'") from None
    from ..io.recording import read_recording
    from ..view.app import SessionView, check_port
    from ..view.records import Timeline
    from ..view.replay import Replay, robot_of

    check_port(o["host"], port)
    rec = read_recording(ns.recording)
    if rec.truncated:
        t_end = float(rec.ticks["t"].iloc[-1]) if len(rec.ticks) else 0.0
        err_console().print(f"warning: {ns.recording} is truncated (interrupted run); playing up to t = {t_end:.3f} s")
    timeline = Timeline(rec.ticks, str(ns.recording))
    anatomy = _anatomy(o, rec.metadata)
    if anatomy is None:
        err_console().print("warning: the recording names no phantom and no --anatomy was given: no structures drawn")
    view = SessionView(anatomy, rec.metadata, host=o["host"], port=port, robot=robot_of(rec.metadata))
    replay = Replay(view, timeline, speed=o["speed"])
    console().print(f"view of {ns.recording} ({timeline.duration_s:.1f} s) at {view.url} (Ctrl-C to stop)")
    try:
        end = None if o["serve_s"] is None else time.monotonic() + o["serve_s"]
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        replay.close()
        view.close()
    return 0
