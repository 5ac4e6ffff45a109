"""The ``forcectl`` command: demo, simulate, study, report, thresholds.

Every subcommand takes ``--config FILE``: a YAML mapping of option names
(``seeds: 5``, ``profiles: [novice]``; dashes or underscores), either at the
top level or in a section named after the subcommand (``study: {seeds: 5}``).
Options given on the command line override the file. Errors are reported as
one line on stderr (the file, the field and the value) with exit status 1;
``--debug`` shows the traceback instead.

Exit status: 0 success, 1 a forcectl or file error, 2 a usage error.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .config import StructureTable, load_yaml
from .errors import ConfigError, ForceCtlError, RecordingError

__all__ = ["build_parser", "main"]


# -- option conversion (shared by the command line and the config file) ---------------------------


def _positive_int(parameter: str, value: Any, source: str | None) -> int:
    if isinstance(value, bool):
        raise ConfigError(parameter, value, "expected a positive integer", source)
    try:
        out = int(value)
    except (TypeError, ValueError):
        raise ConfigError(parameter, value, "expected a positive integer", source) from None
    if out != float(value) or out < 1:
        raise ConfigError(parameter, value, "expected a positive integer", source)
    return out


def _nonneg_int(parameter: str, value: Any, source: str | None) -> int:
    if isinstance(value, bool):
        raise ConfigError(parameter, value, "expected an integer >= 0", source)
    try:
        out = int(value)
    except (TypeError, ValueError):
        raise ConfigError(parameter, value, "expected an integer >= 0", source) from None
    if out != float(value) or out < 0:
        raise ConfigError(parameter, value, "expected an integer >= 0", source)
    return out


def _positive_float(parameter: str, value: Any, source: str | None) -> float:
    if isinstance(value, bool):
        raise ConfigError(parameter, value, "expected a number > 0", source)
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigError(parameter, value, "expected a number > 0", source) from None
    if not math.isfinite(out) or out <= 0:
        raise ConfigError(parameter, value, "expected a finite number > 0", source)
    return out


def _string(parameter: str, value: Any, source: str | None) -> str:
    if not isinstance(value, (str, Path)) or not str(value):
        raise ConfigError(parameter, value, "expected a non-empty string", source)
    return str(value)


def _names(parameter: str, value: Any, source: str | None) -> tuple[str, ...]:
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not items:
        raise ConfigError(parameter, value, "expected a list of names (or a comma-separated string)", source)
    out = tuple(str(v).strip() for v in items)
    if any(not v for v in out):
        raise ConfigError(parameter, value, "empty name in the list", source)
    return out


def _boolean(parameter: str, value: Any, source: str | None) -> bool:
    if isinstance(value, bool):
        return value
    raise ConfigError(parameter, value, "expected true or false", source)


def _choice(*choices: str) -> Callable[[str, Any, str | None], str]:
    def convert(parameter: str, value: Any, source: str | None) -> str:
        if value not in choices:
            raise ConfigError(parameter, value, f"expected one of {list(choices)}", source)
        return str(value)

    return convert


@dataclass(frozen=True)
class _Opt:
    """One option of a subcommand: flags, converter, default, help."""

    dest: str
    flags: tuple[str, ...]
    convert: Callable[[str, Any, str | None], Any]
    default: Any
    help: str
    flag: bool = False  # a store_true switch
    metavar: str | None = None


_ANATOMY = _Opt(
    "anatomy",
    ("--anatomy",),
    _string,
    "phantom",
    "anatomy: 'phantom' or a .seg.nrrd / label-map .nrrd/.nii(.gz) file / PNG-stack folder",
)
_ANATOMY_MAPPING = _Opt(
    "anatomy_mapping",
    ("--anatomy-mapping",),
    _string,
    None,
    "YAML mapping of the anatomy's segments (label values, names or colours) to structure names or 'bone'",
    metavar="FILE",
)
_ANATOMY_SEED = _Opt("anatomy_seed", ("--anatomy-seed",), _nonneg_int, 0, "seed of the phantom's geometry")
_TABLE = _Opt(
    "table", ("--table",), _string, None, "structure-table YAML (e.g. from 'forcectl thresholds'); default the paper's"
)
_OPERATING = _Opt(
    "operating_column",
    ("--operating-column",),
    _choice("operating", "operating_true"),
    "operating",
    "column defining the operating structure: 'operating' (controller) or 'operating_true' (simulator truth)",
)
_PROFILE = _Opt("profile", ("--profile",), _string, "novice", "surgeon profile (novice, attending, erratic)")

_OPTIONS: dict[str, tuple[_Opt, ...]] = {
    "demo": (
        _PROFILE,
        _Opt("seed", ("--seed",), _nonneg_int, 0, "session seed"),
        _Opt("duration", ("--duration",), _positive_float, 20.0, "simulated seconds per session"),
        _Opt("out_dir", ("--out-dir",), _string, "forcectl-demo", "folder for the recordings"),
        _ANATOMY,
        _ANATOMY_MAPPING,
        _ANATOMY_SEED,
        _TABLE,
        _OPERATING,
    ),
    "simulate": (
        _PROFILE,
        _Opt("seed", ("--seed",), _nonneg_int, 0, "session seed"),
        _Opt("duration", ("--duration",), _positive_float, 60.0, "simulated seconds"),
        _Opt(
            "no_assist",
            ("--no-assist",),
            _boolean,
            False,
            "plain admittance (sigma = 1): the unassisted condition",
            True,
        ),
        _Opt("output", ("-o", "--output"), _string, None, "recording to write (.mcap; required)", metavar="PATH"),
        _ANATOMY,
        _ANATOMY_MAPPING,
        _ANATOMY_SEED,
        _TABLE,
    ),
    "study": (
        _Opt(
            "profiles", ("--profiles",), _names, ("novice", "attending", "erratic"), "comma-separated surgeon profiles"
        ),
        _Opt("seeds", ("--seeds",), _positive_int, 10, "number of seeds (pairs) per profile"),
        _Opt("duration", ("--duration",), _positive_float, 60.0, "simulated seconds per session"),
        _Opt("scheduler", ("--scheduler",), _string, None, "address of an existing Dask scheduler", metavar="ADDRESS"),
        _Opt("workers", ("--workers",), _positive_int, None, "local Dask workers (default: one per core)"),
        _Opt("serial", ("--serial",), _boolean, False, "run the sessions in this process, without Dask", True),
        _Opt("out_dir", ("--out-dir",), _string, "forcectl-study", "folder for recordings and figures"),
        _Opt("json", ("--json",), _string, None, "write every number of the tables to this JSON file", metavar="PATH"),
        _Opt("sensitivity", ("--sensitivity",), _boolean, False, "also run with force bound and hardness +-30%%", True),
        _Opt("no_figures", ("--no-figures",), _boolean, False, "do not draw figures", True),
        _Opt("no_progress", ("--no-progress",), _boolean, False, "no progress bar", True),
        _Opt(
            "resume",
            ("--resume",),
            _boolean,
            False,
            "reuse complete recordings of the same sessions already in --out-dir (an interrupted study)",
            True,
        ),
        _ANATOMY,
        _ANATOMY_MAPPING,
        _ANATOMY_SEED,
        _TABLE,
        _OPERATING,
    ),
    "report": (
        _Opt("out_dir", ("--out-dir",), _string, "forcectl-report", "folder for the figures"),
        _Opt("structures", ("--structures",), _names, None, "only these structures in the tables (comma-separated)"),
        _Opt("json", ("--json",), _string, None, "write the metrics to this JSON file", metavar="PATH"),
        _Opt("no_figures", ("--no-figures",), _boolean, False, "do not draw figures", True),
        _TABLE,
        _OPERATING,
    ),
    "thresholds": (
        _Opt("output", ("-o", "--output"), _string, None, "structure-table YAML to write", metavar="PATH"),
        _TABLE,
        _OPERATING,
    ),
}

_HELP = {
    "demo": "one simulated novice session on the phantom, with and without assistance",
    "simulate": "simulate one session and write its recording",
    "study": "profiles x {without, with} x seeds, in parallel with Dask; paper-style table and figures",
    "report": "metrics table and figures from recordings",
    "thresholds": "derive per-structure thresholds (mean contact force) from recordings; write a structure table",
}

_POSITIONALS = {"report": "recordings", "thresholds": "recordings"}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (options default to 'not given' so the config file can fill them)."""
    parser = argparse.ArgumentParser(
        prog="forcectl",
        description="Situational-aware force control for robot-assisted skull base surgery: simulation, "
        "study and force metrics.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, opts in _OPTIONS.items():
        p = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        if name in _POSITIONALS:
            p.add_argument(_POSITIONALS[name], nargs="+", metavar="RECORDING", help="recording files (.mcap)")
        p.add_argument("--config", metavar="FILE", default=argparse.SUPPRESS, help="YAML file of options")
        for o in opts:
            default_text = (
                ""
                if o.default is None or o.flag
                else f" [{o.default if not isinstance(o.default, tuple) else ','.join(o.default)}]"
            )
            if o.flag:
                p.add_argument(*o.flags, dest=o.dest, action="store_true", default=argparse.SUPPRESS, help=o.help)
            else:
                p.add_argument(
                    *o.flags, dest=o.dest, default=argparse.SUPPRESS, metavar=o.metavar, help=o.help + default_text
                )
    return parser


def _resolve(command: str, ns: argparse.Namespace) -> dict[str, Any]:
    """Defaults, updated by the config file, updated by the command line; every value converted."""
    opts = {o.dest: o for o in _OPTIONS[command]}
    values: dict[str, Any] = {d: o.default for d, o in opts.items()}
    given = vars(ns)
    config = given.get("config")
    if config is not None:
        data = load_yaml(config)
        section = data.get(command) if isinstance(data.get(command), Mapping) else None
        flat = {k: v for k, v in data.items() if k not in _OPTIONS}
        for key, value in (*flat.items(), *((section or {}).items())):
            dest = str(key).replace("-", "_")
            if dest not in opts:
                raise ConfigError(f"{command}.{key}", value, f"unknown option; expected one of {sorted(opts)}", config)
            values[dest] = None if value is None else opts[dest].convert(f"{command}.{key}", value, config)
    for dest, o in opts.items():
        if dest in given:
            flag = o.flags[-1]
            values[dest] = True if o.flag else o.convert(flag, given[dest], None)
    return values


# -- helpers ------------------------------------------------------------------------------------


def _load_table(path: str | None) -> StructureTable | None:
    return None if path is None else StructureTable.from_yaml(path)


def _anatomy_source(o: Mapping[str, Any], table: StructureTable | None) -> Any:
    """'phantom' or a file/folder, as a picklable recipe (loaded where the session runs)."""
    from .study import AnatomySource

    mapping = None
    if o["anatomy_mapping"] is not None:
        mapping = load_yaml(o["anatomy_mapping"])
    try:
        return AnatomySource.parse(o["anatomy"], o["anatomy_seed"], table, mapping)
    except ConfigError as exc:
        raise ConfigError(f"--{exc.parameter.replace('_', '-')}", exc.value, exc.reason) from None


def _session_fn() -> Callable[..., Any]:
    from .sim.runner import run_session

    return run_session


def _console() -> Any:
    from rich.console import Console

    con = Console(highlight=False)
    # piped or captured output: do not squeeze the tables into 80 columns
    return con if con.is_terminal else Console(highlight=False, width=200)


def _err_console() -> Any:
    from rich.console import Console

    return Console(stderr=True, highlight=False)


def _pct(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.1%}"


# -- commands ---------------------------------------------------------------------------------------


def _cmd_demo(o: dict[str, Any]) -> int:
    from rich.table import Table

    from .study import run_study

    table = _load_table(o["table"])
    anatomy = _anatomy_source(o, table)
    out = Path(o["out_dir"])
    con = _console()
    con.print(
        f"simulating {o['duration']:g} s of a {o['profile']} surgeon on {anatomy.label}, without and with "
        "assistance (same seed, same surgeon) ..."
    )
    # the demo is the smallest study: one profile, one seed, both conditions, run in this process (a
    # 20 s session takes about a second; starting a Dask cluster would cost more than it saves)
    result = run_study(
        profiles=(o["profile"],),
        seeds=[o["seed"]],
        duration=o["duration"],
        anatomy=anatomy,
        serial=True,
        out_dir=out,
        table=table,
        operating_column=o["operating_column"],
        progress=None,
        session_fn=_session_fn(),
    )
    for note in result.notes:
        con.print(f"note: {note}", markup=False, highlight=False)
    a = result.outcome(o["profile"], "without", o["seed"])
    b = result.outcome(o["profile"], "with", o["seed"])
    t = Table(title="Share of drilling time above the safety limit (lambda + 0.2 N)", title_justify="left")
    for col in ("structure", "limit (N)", "drilling w/o (s)", "without", "drilling with (s)", "with"):
        t.add_column(col, justify="left" if col == "structure" else "right")
    for sa, sb in zip(a.metrics.structures, b.metrics.structures, strict=True):
        t.add_row(
            sa.structure,
            f"{sa.safety_limit:.2f}",
            f"{sa.drilling_time_s:.2f}",
            _pct(sa.time_above_limit),
            f"{sb.drilling_time_s:.2f}",
            _pct(sb.time_above_limit),
        )
    con.print(t)
    con.print("'-': the structure was never the operating structure in that session.")
    inj_a = ", ".join(f"{k} {v}" for k, v in a.injury_voxels.items())
    inj_b = ", ".join(f"{k} {v}" for k, v in b.injury_voxels.items())
    con.print(f"injured voxels without: {inj_a}; with: {inj_b}")
    con.print(f"recording without assistance: {a.recording}")
    con.print(f"recording with assistance: {b.recording}")
    con.print(f"({result.wall_time_s:.1f} s wall clock; 'forcectl report' draws the figures from the recordings)")
    return 0


def _cmd_simulate(o: dict[str, Any]) -> int:
    if o["output"] is None:
        raise ConfigError("--output", None, "required: the recording file to write")
    table = _load_table(o["table"])
    anatomy = _anatomy_source(o, table).load()
    fn = _session_fn()
    out = Path(o["output"])
    result = fn(
        anatomy=anatomy,
        surgeon=o["profile"],
        assist=not o["no_assist"],
        seed=o["seed"],
        duration=o["duration"],
        recording=out,
    )
    del result
    _console().print(
        f"wrote {out} ({o['profile']}, {'without' if o['no_assist'] else 'with'} assistance, seed {o['seed']}, "
        f"{o['duration']:g} s)"
    )
    return 0


def _print_study(result: Any, con: Any) -> None:
    from .report import force_table, injury_table, render, time_above_limit_table

    ta = time_above_limit_table(result)
    render(
        ta.drop(columns=["note"]),
        f"Share of drilling time above the safety limit, mean over {len(result.seeds)} seeds "
        f"({result.variant}); p: paired Wilcoxon signed-rank",
        con,
    )
    notes = ta[ta.note != ""]
    for row in notes.itertuples():
        con.print(f"  p = - for {row.profile}/{row.structure}: {row.note}")
    ft = force_table(result)
    wide = ft.pivot_table(
        index=["profile", "structure"], columns=["set", "condition"], values="mean_force_N", sort=False
    ).reset_index()
    wide.columns = [" ".join(str(x) for x in c if x) if isinstance(c, tuple) else c for c in wide.columns]
    render(wide, "Mean |F_T| [N] per set (mean over sessions)", con)
    wmax = ft.pivot_table(
        index=["profile", "structure"], columns=["set", "condition"], values="max_force_N", sort=False
    ).reset_index()
    wmax.columns = [" ".join(str(x) for x in c if x) if isinstance(c, tuple) else c for c in wmax.columns]
    render(wmax, "Max |F_T| [N] per set (over sessions)", con)
    render(injury_table(result), "Injured voxels per critical structure (per session)", con)


def _study_figures(result: Any, out: Path) -> list[Path]:
    from .io.recording import read_recording
    from .report import find_excursion, plot_force_sets, plot_gain_decay, plot_tip_trajectory

    paths: list[Path] = []
    figs = out / "figures"
    for p in result.profiles:
        groups = {
            c: [o.metrics for o in result.outcomes if o.spec.profile == p and o.spec.condition == c]
            for c in ("without", "with")
        }
        paths += plot_force_sets(groups, figs / f"force_sets_{p}", title=f"Force metrics per structure: {p}")
    kept = [o for o in result.outcomes if o.recording is not None]
    if not kept:
        return paths
    first = next((o for o in kept if o.spec.condition == "with"), kept[0])
    rec = read_recording(first.recording)
    paths += plot_tip_trajectory(
        rec, figs / f"tip_{first.spec.key}", structures=result.structures, title=f"Tool tip: {first.spec.key}"
    )
    for o in kept:
        if o.spec.condition != "with":
            continue
        rec = read_recording(o.recording)
        if find_excursion(rec) is not None and "sigma" in rec.ticks.columns:
            paths += plot_gain_decay(rec, figs / f"decay_{o.spec.key}", title=f"Gain decay: {o.spec.key}")
            break
    return paths


def _cmd_study(o: dict[str, Any]) -> int:
    from .study import run_study

    table = _load_table(o["table"])
    anatomy = _anatomy_source(o, table)
    fn = _session_fn()
    out = Path(o["out_dir"])
    con = _console()
    if o["no_progress"]:
        progress: bool | None = False
    else:
        progress = None
    result = run_study(
        profiles=o["profiles"],
        seeds=o["seeds"],
        duration=o["duration"],
        anatomy=anatomy,
        scheduler=o["scheduler"],
        workers=o["workers"],
        out_dir=out / "recordings",
        table=table,
        operating_column=o["operating_column"],
        serial=o["serial"],
        sensitivity=o["sensitivity"],
        progress=progress,
        session_fn=fn,
        reuse_recordings=o["resume"],
    )
    where = "serially" if result.workers == 0 else f"on {result.workers} Dask workers"
    n_sessions = len(result.outcomes) + sum(len(v.outcomes) for v in result.sensitivity)
    con.print(f"{n_sessions} sessions in {result.wall_time_s:.1f} s {where}")
    for note in result.notes:
        con.print(f"note: {note}", markup=False, highlight=False)
    _print_study(result, con)
    for variant in result.sensitivity:
        from .report import render, time_above_limit_table

        ta = time_above_limit_table(variant)
        render(ta.drop(columns=["note"]), f"Sensitivity: {variant.variant}", con)
    for note in (n for v in result.sensitivity for n in v.notes):
        con.print(f"note: {note}", markup=False, highlight=False)
    if o["json"] is not None:
        result.write_json(o["json"])
        con.print(f"wrote {o['json']}")
    if not o["no_figures"]:
        for p in _study_figures(result, out):
            if p.suffix == ".png":
                con.print(f"figure {p} (+ .svg)")
    con.print(f"recordings in {out / 'recordings'}")
    return 0


def _read_all(paths: Sequence[str]) -> list[Any]:
    from .io.recording import read_recording

    recs = []
    for p in paths:
        rec = read_recording(p)
        if rec.truncated:
            _err_console().print(f"warning: {p} is truncated (interrupted run); using its complete chunks")
        if len(rec.ticks) == 0:
            raise RecordingError(str(p), "has no ticks")
        recs.append(rec)
    return recs


def _cmd_report(o: dict[str, Any], paths: Sequence[str]) -> int:
    import json

    from .metrics import compute_metrics, pool_metrics
    from .report import find_excursion, plot_force_sets, plot_gain_decay, plot_tip_trajectory, render, session_table
    from .study import json_safe

    table = _load_table(o["table"]) or StructureTable.default()
    keep = list(table.names)
    if o["structures"] is not None:
        for n in o["structures"]:
            table.index(n)  # ConfigError naming the unknown structure and the valid ones
        keep = list(o["structures"])
    recs = _read_all(paths)
    metrics = [
        compute_metrics(r, table, operating_column=o["operating_column"], label=Path(str(r.path)).stem) for r in recs
    ]
    con = _console()
    st = session_table(metrics)
    render(st[st.structure.isin(keep)], "Per session: share of drilling time above the safety limit, forces [N]", con)
    groups: dict[str, list[Any]] = {}
    participants: dict[tuple[str, str], list[Any]] = {}
    for r, m in zip(recs, metrics, strict=True):
        assist = r.metadata.get("assist")
        cond = "with" if assist is True else "without" if assist is False else "recorded"
        groups.setdefault(cond, []).append(m)
        who = str(r.metadata.get("participant") or r.metadata.get("surgeon") or "unknown")
        participants.setdefault((who, cond), []).append(m)
    order = {"without": 0, "with": 1, "recorded": 2}
    groups = dict(sorted(groups.items(), key=lambda kv: order[kv[0]]))
    participants = dict(sorted(participants.items(), key=lambda kv: (kv[0][0], order[kv[0][1]])))
    pooled = {c: pool_metrics(ms, label=c) for c, ms in groups.items()}
    import pandas as pd

    rows = []
    for (who, cond), ms in participants.items():
        pm = pool_metrics(ms, label=f"{who}-{cond}")
        for n in keep:
            rows.append(
                {
                    "participant": who,
                    "condition": cond,
                    "sessions": len(ms),
                    "structure": n,
                    "drilling_time_s": pm[n].drilling_time_s,
                    "time_above_limit": pm[n].time_above_limit,
                    "contact_mean_N": pm[n].contact.mean_force_N,
                    "max_force_N": pm[n].contact.max_force_N,
                }
            )
    render(pd.DataFrame(rows), "Per participant and condition (pooled sessions)", con)
    rows = []
    for n in keep:
        row: dict[str, Any] = {"structure": n}
        for c, pm in pooled.items():
            row[f"{c} ({len(groups[c])})"] = pm[n].time_above_limit
        rows.append(row)
    render(pd.DataFrame(rows), "Pooled share of drilling time above the safety limit", con)
    if o["json"] is not None:
        data = {
            "sessions": {m.label: m.to_dict() for m in metrics},
            "participants": {
                f"{who}/{cond}": pool_metrics(ms, label=f"{who}-{cond}").to_dict()
                for (who, cond), ms in participants.items()
            },
            "pooled": {c: pm.to_dict() for c, pm in pooled.items()},
        }
        Path(o["json"]).write_text(json.dumps(json_safe(data), indent=2, allow_nan=False), encoding="utf-8")
        con.print(f"wrote {o['json']}")
    if not o["no_figures"]:
        figs = Path(o["out_dir"])
        first = recs[0]
        stem = Path(str(first.path)).stem
        written = plot_force_sets(groups, figs / "force_sets")
        written += plot_tip_trajectory(first, figs / f"tip_{stem}", structures=table.names)
        exc = next((r for r in recs if "sigma" in r.ticks and "U" in r.ticks and find_excursion(r) is not None), None)
        if exc is not None:
            written += plot_gain_decay(exc, figs / f"decay_{Path(str(exc.path)).stem}")
        else:
            con.print("no excursion above U in these recordings: no gain-decay figure")
        for p in written:
            if p.suffix == ".png":
                con.print(f"figure {p} (+ .svg)")
    return 0


def _cmd_thresholds(o: dict[str, Any], paths: Sequence[str]) -> int:
    from .metrics import derive_thresholds
    from .report import render

    table = _load_table(o["table"])
    recs = _read_all(paths)
    est = derive_thresholds(recs, table, operating_column=o["operating_column"])
    con = _console()
    df = est.to_dataframe()
    render(df, f"Thresholds lambda_n = mean contact force over {len(recs)} session(s)", con)
    if o["output"] is not None:
        est.table.to_yaml(o["output"])
        con.print(f"wrote {o['output']} (load with StructureTable.from_yaml or --table)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``forcectl`` command with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser = build_parser()
    try:
        ns = parser.parse_args(argv)
    except SystemExit as exc:  # --help or a usage error
        return int(exc.code) if isinstance(exc.code, int) else 2
    debug = bool(getattr(ns, "debug", False))
    try:
        options = _resolve(ns.command, ns)
        if ns.command == "demo":
            return _cmd_demo(options)
        if ns.command == "simulate":
            return _cmd_simulate(options)
        if ns.command == "study":
            return _cmd_study(options)
        if ns.command == "report":
            return _cmd_report(options, ns.recordings)
        return _cmd_thresholds(options, ns.recordings)
    except (ForceCtlError, OSError) as exc:
        if debug:
            raise
        if isinstance(exc, OSError) and not isinstance(exc, ForceCtlError):
            where = f"{exc.filename}: " if exc.filename else ""
            msg = f"{where}{exc.strerror or exc}"
        else:
            msg = str(exc)
        print(f"forcectl: error: {' '.join(msg.split())}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("forcectl: interrupted", file=sys.stderr)
        return 130
