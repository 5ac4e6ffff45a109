"""``forcectl report``: metrics tables and figures from recordings."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..config import StructureTable
from .common import check_out_dir, console, fault_counts, input_files, load_table, read_all, refuse_output, write_json
from .options import OPERATING, TABLE, Opt, Options, boolean, names, string

NAME = "report"
HELP = "metrics table and figures from recordings"
POSITIONAL = "recordings"
OPTIONS: tuple[Opt, ...] = (
    Opt("out_dir", ("--out-dir",), string, "forcectl-report", "folder for the figures"),
    Opt("structures", ("--structures",), names, None, "only these structures in the tables (comma-separated)"),
    Opt(
        "json",
        ("--json",),
        string,
        None,
        "write the metrics to this JSON file ('-': standard output, the tables then go to stderr)",
        metavar="PATH",
    ),
    Opt("no_figures", ("--no-figures",), boolean, False, "do not draw figures", True),
    Opt(
        "session",
        ("--session",),
        names,
        None,
        "recordings (file names without .mcap, comma-separated, or 'all') that get the per-session tip and "
        "gain-decay figures (default: the first)",
        metavar="NAME",
    ),
    TABLE,
    OPERATING,
)


def _faults(rec: Any) -> dict[str, int]:
    ticks, episodes = fault_counts(rec.ticks)
    return {"fault_ticks": ticks, "fault_episodes": episodes}


def run(o: Options, ns: argparse.Namespace) -> int:
    """Run the command with the resolved options (the JSON file is written atomically, never over an input)."""
    from ..metrics import compute_metrics, pool_metrics
    from ..report import render, session_table

    to_stdout = o["json"] == "-"
    refuse_output(o, "json", input_files(o, ns, "table"))
    check_out_dir(o)
    table = load_table(o["table"]) or StructureTable.default()
    keep = _kept_structures(table, o["structures"])
    recs = read_all(ns.recordings)
    chosen = _chosen_sessions(recs, o["session"])  # before any work: a typo is one line, no tables
    metrics = [
        compute_metrics(r, table, operating_column=o["operating_column"], label=Path(str(r.path)).stem) for r in recs
    ]
    con = console(json_to_stdout=to_stdout)
    st = session_table(metrics)
    render(st[st.structure.isin(keep)], "Per session: share of drilling time above the safety limit, forces [N]", con)
    groups, participants = _grouped(recs, metrics)
    pooled = {c: pool_metrics(ms, label=c) for c, ms in groups.items()}
    _render_pooled(keep, groups, participants, pooled, con)
    _render_deadlines(recs, con)
    if o["json"] is not None:
        data = {
            "sessions": {m.label: {**m.to_dict(), **_faults(r)} for r, m in zip(recs, metrics, strict=True)},
            "participants": {
                f"{who}/{cond}": pool_metrics(ms, label=f"{who}-{cond}").to_dict()
                for (who, cond), ms in participants.items()
            },
            "pooled": {c: pm.to_dict() for c, pm in pooled.items()},
        }
        where = write_json(o["json"], data)
        if not to_stdout:
            con.print(f"wrote {where}")
    if not o["no_figures"]:
        _figures(Path(o["out_dir"]), recs, chosen, groups, table, con)
    return 0


def _kept_structures(table: StructureTable, wanted: Sequence[str] | None) -> list[str]:
    """The structures of the tables: ``--structures`` (each checked against the table) or all."""
    if wanted is None:
        return list(table.names)
    for n in wanted:
        table.index(n)  # ConfigError naming the unknown structure and the valid ones
    return list(wanted)


_ORDER = {"without": 0, "with": 1, "recorded": 2}


def _grouped(
    recs: Sequence[Any], metrics: Sequence[Any]
) -> tuple[dict[str, list[Any]], dict[tuple[str, str], list[Any]]]:
    """The sessions' metrics by condition (without / with assistance / recorded) and by (participant, condition)."""
    groups: dict[str, list[Any]] = {}
    participants: dict[tuple[str, str], list[Any]] = {}
    for r, m in zip(recs, metrics, strict=True):
        assist = r.metadata.get("assist")
        cond = "with" if assist is True else "without" if assist is False else "recorded"
        groups.setdefault(cond, []).append(m)
        who = str(r.metadata.get("participant") or r.metadata.get("surgeon") or "unknown")
        participants.setdefault((who, cond), []).append(m)
    groups = dict(sorted(groups.items(), key=lambda kv: _ORDER[kv[0]]))
    participants = dict(sorted(participants.items(), key=lambda kv: (kv[0][0], _ORDER[kv[0][1]])))
    return groups, participants


def _render_pooled(
    keep: Sequence[str],
    groups: dict[str, list[Any]],
    participants: dict[tuple[str, str], list[Any]],
    pooled: dict[str, Any],
    con: Any,
) -> None:
    """The per-participant table and the pooled share of drilling time above the limit."""
    import pandas as pd

    from ..metrics import pool_metrics
    from ..report import render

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


def _render_deadlines(recs: Sequence[Any], con: Any) -> None:
    """Tick periods, compute times and overruns of the recordings that have them (loop recordings)."""
    import pandas as pd

    from ..deadlines import deadline_summary
    from ..report import render

    timing = [s.row() for r in recs if (s := deadline_summary(r, label=Path(str(r.path)).stem)) is not None]
    if timing:
        render(pd.DataFrame(timing), "Deadlines: tick period, compute time, overruns and their times", con)


def _chosen_sessions(recs: Sequence[Any], wanted: Sequence[str] | None) -> list[Any]:
    """The recordings named by ``--session`` (file stems; 'all'), default the first one."""
    from ..errors import ConfigError

    if wanted is None:
        return list(recs[:1])
    if list(wanted) == ["all"]:
        return list(recs)
    by_stem = {Path(str(r.path)).stem: r for r in recs}
    unknown = [w for w in wanted if w not in by_stem]
    if unknown:
        raise ConfigError("--session", ",".join(unknown), f"not among the recordings {sorted(by_stem)} (or 'all')")
    return [by_stem[w] for w in wanted]


def _figures(
    figs: Path, recs: list[Any], chosen: list[Any], groups: dict[str, list[Any]], table: StructureTable, con: Any
) -> None:
    """The force-set figure of every recording and the per-session figures of ``chosen`` in ``figs``."""
    from ..report import find_excursion, plot_force_sets, plot_gain_decay, plot_tip_trajectory

    written = plot_force_sets(groups, figs / "force_sets", subject=f"{len(recs)} recording(s)")
    for r in chosen:
        stem = Path(str(r.path)).stem
        written += plot_tip_trajectory(r, figs / f"tip_{stem}", structures=table.names, subject=stem)
        if "sigma" in r.ticks and "U" in r.ticks and find_excursion(r) is not None:
            written += plot_gain_decay(r, figs / f"decay_{stem}", subject=stem)
        else:
            con.print(f"{stem}: no excursion above U: no gain-decay figure")
    for p in written:
        if p.suffix == ".png":
            con.print(f"figure {p} (+ .svg, .pdf)")
