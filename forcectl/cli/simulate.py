"""``forcectl simulate``: one simulated session written to a recording."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io.atomic import atomic_output
from .common import anatomy_source, console, input_files, load_table, refuse_output, session_fn
from .limits import MAX_DURATION, check_duration, check_profiles, duration
from .options import (
    ANATOMY,
    ANATOMY_MAPPING,
    ANATOMY_SEED,
    LOADER_OPTIONS,
    PROFILE,
    TABLE,
    Opt,
    Options,
    UsageError,
    boolean,
    nonneg_int,
    string,
)

NAME = "simulate"
HELP = "simulate one session and write its recording"
POSITIONAL = None
OPTIONS: tuple[Opt, ...] = (
    PROFILE,
    Opt("seed", ("--seed",), nonneg_int, 0, "session seed"),
    Opt("duration", ("--duration",), duration, 60.0, "simulated seconds"),
    MAX_DURATION,
    Opt(
        "no_assist",
        ("--no-assist",),
        boolean,
        False,
        "plain admittance (sigma = 1): the unassisted condition",
        True,
    ),
    Opt(
        "no_progress",
        ("--no-progress",),
        boolean,
        False,
        "no progress (else a bar with the time left on a terminal, a line per 10%% on stderr when piped)",
        True,
    ),
    Opt("output", ("-o", "--output"), string, None, "recording to write (.mcap; required)", metavar="PATH"),
    ANATOMY,
    ANATOMY_MAPPING,
    *LOADER_OPTIONS,
    ANATOMY_SEED,
    TABLE,
    Opt(
        "view",
        ("--view",),
        boolean,
        False,
        "show the session live in the browser, in real time (needs the view extra)",
        True,
    ),
    Opt("view_port", ("--view-port",), nonneg_int, 8080, "TCP port of the live view (with --view)"),
    Opt(
        "scene",
        ("--scene",),
        boolean,
        False,
        "also write the anatomy's surfaces to the recording, for Foxglove's 3D panel (needs the view extra)",
        True,
    ),
)


def run(o: Options, ns: argparse.Namespace) -> int:
    """Run the command with the resolved options.

    Everything is checked before the session starts; the recording is written
    beside ``--output`` and renamed onto it only when the session completed, so
    a failed or interrupted run leaves a previous recording there intact (an
    interrupted run keeps what it recorded as ``NAME.interrupted.mcap``).
    """
    if o["output"] is None:
        raise UsageError("--output", None, "required: the recording file to write")
    check_duration(o)
    check_profiles(o, "profile")
    table = load_table(o["table"])
    source = anatomy_source(o, table)
    out = Path(o["output"])
    refuse_output(o, "output", input_files(o, ns, "table", "anatomy_mapping", "anatomy"))
    anatomy = source.load()
    if o["scene"]:
        try:
            import skimage  # noqa: F401  (marching cubes of the label volume)
        except ImportError as exc:
            raise UsageError(
                "--scene", exc.name, "the scene needs the view extra: pip install 'forcectl[view]'"
            ) from None
    live = None
    if o["view"]:
        from ..view.live import start_live_view
        from ..view.replay import robot_of

        live = start_live_view(anatomy, o["view_port"], robot=robot_of({"robot": "rems"}))  # the simulated REMS
        console().print(f"live view at {live[0].url}")
    fn = session_fn()
    partial = out.with_name(f"{out.stem}.interrupted{out.suffix}")
    try:
        with atomic_output(out, keep_on_interrupt=partial) as tmp:
            fn(
                anatomy=anatomy,
                surgeon=o["profile"],
                assist=not o["no_assist"],
                seed=o["seed"],
                duration=o["duration"],
                recording=tmp,
                progress=not o["no_progress"],
                scene=o["scene"],
                **({"subscribers": [live[1]], "realtime": True} if live is not None else {}),
            )
    except KeyboardInterrupt:
        if live is not None:
            live[0].close()
        if partial.is_file():
            print(f"forcectl: interrupted: the recording so far is {partial}; {out} is unchanged", file=sys.stderr)
        raise
    console().print(
        f"wrote {out} ({o['profile']}, {'without' if o['no_assist'] else 'with'} assistance, seed {o['seed']}, "
        f"{o['duration']:g} s)"
    )
    if live is not None:
        from ..view.live import hold

        hold(live[0], console())
    return 0
