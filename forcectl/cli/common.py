"""Helpers the commands share: tables, anatomies, consoles, reading recordings."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from ..config import StructureTable
from ..errors import ConfigError, RecordingError
from ..study.session import fault_counts

__all__ = [
    "anatomy_source",
    "check_out_dir",
    "console",
    "err_console",
    "fault_counts",
    "input_files",
    "load_table",
    "pct",
    "read_all",
    "refuse_output",
    "session_fn",
    "write_json",
]


def load_table(path: str | None) -> StructureTable | None:
    """The structure table of ``--table``, or None for the default."""
    return None if path is None else StructureTable.from_yaml(path)


def anatomy_source(o: Mapping[str, Any], table: StructureTable | None) -> Any:
    """'phantom', 'drawn' or a file/folder, as a picklable recipe (loaded where the session runs).

    The mapping file is read and checked here (before any work starts); the
    loader options (``--spacing``, ``--colors``, ``--strict``, ``--max-voxels``)
    travel with the recipe.
    """
    from ..study import AnatomySource
    from ..twin.loaders import load_mapping

    try:
        mapping = None if o["anatomy_mapping"] is None else load_mapping(o["anatomy_mapping"])
        options = {
            "spacing": o.get("spacing"),
            "colors": o.get("colors"),
            "strict": bool(o.get("strict", False)),
            "max_voxels": o.get("max_voxels"),
        }
        return AnatomySource.parse(
            o["anatomy"], o["anatomy_seed"], table, mapping, {k: v for k, v in options.items() if v is not None}
        )
    except ConfigError as exc:
        flag = exc.parameter if exc.parameter.startswith("mapping") else f"--{exc.parameter.replace('_', '-')}"
        raise ConfigError(flag, exc.value, exc.reason, exc.source) from None


def session_fn() -> Callable[..., Any]:
    """The session function (the simulator's ``run_session``)."""
    from ..sim.runner import run_session

    return run_session


def console(json_to_stdout: bool = False) -> Any:
    """A console for the tables: stdout, or stderr when ``--json -`` writes the JSON to stdout."""
    from rich.console import Console

    con = Console(highlight=False, stderr=json_to_stdout)
    # piped or captured output: do not squeeze the tables into 80 columns
    return con if con.is_terminal else Console(highlight=False, width=200, stderr=json_to_stdout)


def err_console() -> Any:
    """A console on stderr (warnings)."""
    from rich.console import Console

    con = Console(stderr=True, highlight=False)
    return con if con.is_terminal else Console(stderr=True, highlight=False, width=200)


def pct(v: float) -> str:
    """A share as a percentage, '-' when undefined."""
    return "-" if not math.isfinite(v) else f"{v:.1%}"


def read_all(paths: Sequence[str]) -> list[Any]:
    """Read every recording; a truncated one is a warning, one without ticks an error."""
    from ..io.recording import read_recording

    recs = []
    for p in paths:
        rec = read_recording(p)
        if rec.truncated:
            err_console().print(f"warning: {p} is truncated (interrupted run); using its complete chunks")
        if len(rec.ticks) == 0:
            raise RecordingError(str(p), "has no ticks")
        recs.append(rec)
    return recs


def input_files(o: Mapping[str, Any], ns: Any, *dests: str) -> list[str]:
    """Every file the command reads: the ``--config`` file, the options ``dests`` and the positional recordings."""
    out = [getattr(ns, "config", None), *(o.get(d) for d in dests), *(getattr(ns, "recordings", None) or ())]
    return [str(p) for p in out if p is not None]


def refuse_output(o: Any, dest: str, inputs: Sequence[str]) -> None:
    """Refuse the output option ``dest`` when it names one of ``inputs`` (or a folder), before any work.

    ``-`` (standard output) and None pass. The error is a usage error when the
    value came from the command line (see :meth:`Options.error`).
    """
    from ..io.atomic import refuse_inputs

    target = o[dest]
    if target is None or target == "-":
        return
    try:
        refuse_inputs(dest, target, inputs)
    except ConfigError as exc:
        raise o.error(dest, exc.reason) from None


def check_out_dir(o: Any, dest: str = "out_dir") -> None:
    """Refuse an output folder option that is a file or cannot be written, before any work."""
    from ..io.atomic import check_folder

    try:
        check_folder(dest, o[dest])
    except ConfigError as exc:
        raise o.error(dest, exc.reason) from None


def write_json(target: str, data: Any) -> str:
    """Write ``data`` as strict JSON (NaN -> null) to ``target`` atomically, or to stdout for ``-``.

    Returns a description of where it went, for the "wrote ..." line.
    """
    import json
    import sys

    from ..io.atomic import write_text_atomic
    from ..study.serialise import json_safe

    text = json.dumps(json_safe(data), indent=2, allow_nan=False) + "\n"
    if target == "-":
        sys.stdout.write(text)
        sys.stdout.flush()
        return "standard output"
    write_text_atomic(target, text)
    return target
