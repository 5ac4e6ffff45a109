"""``forcectl run --config lab.yaml``: the controller on a lab set-up (real or simulated) on the wall clock.

The YAML is described in :mod:`forcectl.lab.config`; ``examples/lab-sim.yaml``
runs with simulated backends out of the box. Every section of the file can
also be given on the command line as YAML (``--robot "{kind: simulated, seed: 3}"``);
``--recording``, ``--duration`` and ``--engage`` override single fields.
Ctrl-C / SIGTERM: zero velocity, drill off, robot stopped, recording closed,
one line, exit status 0. A start-up failure (unknown backend, missing anatomy,
a silent sensor, non-finite joints) is one line and exit status 1, never engaged.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .._yaml import parse_yaml
from ..errors import ConfigError
from .common import console
from .options import Opt, boolean, choice, nonneg_int, positive_float, string

NAME = "run"
HELP = "run the controller on a lab set-up (robot + two force sensors) at 500 Hz on the wall clock"
POSITIONAL = None


def _section(parameter: str, value: Any, source: str | None) -> Any:
    """A YAML section as given in the file, or parsed from a command-line string."""
    if source is None and isinstance(value, str):
        try:  # the checks of a YAML file (alias bombs, nesting; 1e-3 is a number)
            return parse_yaml(value, parameter)
        except ConfigError as exc:
            raise ConfigError(parameter, value, exc.reason) from None
    return value


_SECTIONS = ("robot", "sensors", "anatomy", "anatomy_seed", "anatomy_mapping", "registration", "tables", "control")
OPTIONS: tuple[Opt, ...] = (
    *(
        Opt(s, (f"--{s.replace('_', '-')}",), _section, None, f"the YAML's {s} (as YAML)", metavar="YAML")
        for s in _SECTIONS
    ),
    Opt("recording", ("--recording",), string, None, "recording file (.mcap; overrides the YAML's)", metavar="FILE"),
    Opt("duration", ("--duration",), positive_float, None, "stop after this many seconds (control.duration_s)"),
    Opt(
        "engage", ("--engage",), choice("api", "key", "deadman"), None, "operator action that engages (control.engage)"
    ),
    Opt("view", ("--view",), boolean, False, "show the run live in the browser (needs the view extra)", True),
    Opt("view_port", ("--view-port",), nonneg_int, 8080, "TCP port of the live view (with --view)"),
)


def run(o: dict[str, Any], ns: argparse.Namespace) -> int:
    """Run the command with the resolved options."""
    from ..lab import parse_lab_config, run_lab

    path = getattr(ns, "config", None)
    data: dict[str, Any] = {k: o[k] for k in (*_SECTIONS, "recording") if o.get(k) is not None}
    run_section = dict(data.get("control") or {})
    if o.get("duration") is not None:
        run_section["duration_s"] = o["duration"]
    if o.get("engage") is not None:
        run_section["engage"] = o["engage"]
    if run_section:
        data["control"] = run_section
    cfg = parse_lab_config(data, path or "<command line>", Path(path).parent if path else None)
    con = console()
    con.print(
        f"forcectl run: {cfg.robot.kind} robot, sensors {cfg.wrist.kind}/{cfg.drill.kind}, engage: {cfg.run.engage}"
    )
    con.print(
        "keys (+ Enter): "
        + ("Enter engage, " if cfg.run.engage == "key" else "")
        + "r reset a fault, d disengage, t re-tare, s reset the sensors, q stop (Ctrl-C too)"
    )
    live = _live_view(cfg, o) if o.get("view") else None
    on_ready = None
    if live is not None:

        def on_ready(lab: Any) -> None:
            model = getattr(lab.loop.robot, "model", None)
            if callable(getattr(model, "tool_pose", None)):
                live[0].robot = model  # the shaft follows the joints, as in simulate --view
            live[1].on_metadata(lab.scene_metadata())
            lab.loop.subscribe(live[1], queue_size=1024)

    try:
        res = run_lab(cfg, engage=cfg.run.engage == "api", on_ready=on_ready)
    except BaseException:
        if live is not None:
            live[0].close()
        raise
    rec = f", recording {res.recording}" if res.recording else ""
    print(
        f"forcectl run: stopped ({res.stopped_by}): {res.ticks} ticks, engaged {res.engaged_s:.1f} s, "
        f"{res.overruns} overruns, {res.faults} faults{rec}"
    )
    if live is not None:
        from ..view.live import hold

        hold(live[0], con)
    return 0


def _live_view(cfg: Any, o: dict[str, Any]) -> Any:
    """The live view of the run (started before the robot: a port in use fails first)."""
    from ..config import StructureTable, load_yaml
    from ..study import AnatomySource
    from ..view.live import start_live_view

    table = StructureTable.from_yaml(cfg.structures) if cfg.structures else None
    mapping = load_yaml(cfg.anatomy_mapping) if cfg.anatomy_mapping else None
    anatomy = AnatomySource.parse(cfg.anatomy, cfg.anatomy_seed, table, mapping).load()
    live = start_live_view(anatomy, o["view_port"])
    console().print(f"live view at {live[0].url}")
    return live
