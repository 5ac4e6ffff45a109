"""``forcectl study``: profiles x conditions x seeds (Dask), the paper-style tables and figures."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .common import (
    anatomy_source,
    check_out_dir,
    console,
    input_files,
    load_table,
    refuse_output,
    session_fn,
    write_json,
)
from .limits import MAX_DURATION, MAX_SEEDS_OPT, check_duration, check_profiles, check_seeds, duration
from .options import (
    ANATOMY,
    ANATOMY_MAPPING,
    ANATOMY_SEED,
    LOADER_OPTIONS,
    OPERATING,
    TABLE,
    Opt,
    Options,
    boolean,
    names,
    positive_int,
    string,
)
from .study_anatomies import anatomies_option, run_anatomies

NAME = "study"
HELP = "profiles x conditions (without, with[, with+fixtures]) x seeds, in parallel with Dask; paper-style tables"
POSITIONAL = None
OPTIONS: tuple[Opt, ...] = (
    Opt("profiles", ("--profiles",), names, ("novice", "attending", "erratic"), "comma-separated surgeon profiles"),
    Opt("seeds", ("--seeds",), positive_int, 10, "number of seeds (pairs) per profile"),
    Opt(
        "conditions",
        ("--conditions",),
        names,
        ("without", "with"),
        "comma-separated conditions: without, with and optionally with+fixtures (the virtual fixtures)",
    ),
    MAX_SEEDS_OPT,
    Opt("duration", ("--duration",), duration, 60.0, "simulated seconds per session"),
    MAX_DURATION,
    Opt("scheduler", ("--scheduler",), string, None, "address of an existing Dask scheduler", metavar="ADDRESS"),
    Opt("workers", ("--workers",), positive_int, None, "local Dask workers (default: one per core)"),
    Opt("serial", ("--serial",), boolean, False, "run the sessions in this process, without Dask", True),
    Opt("out_dir", ("--out-dir",), string, "forcectl-study", "folder for recordings and figures"),
    Opt(
        "json",
        ("--json",),
        string,
        None,
        "write every number of the tables to this JSON file ('-': standard output, the tables then go to stderr)",
        metavar="PATH",
    ),
    Opt("sensitivity", ("--sensitivity",), boolean, False, "also run with force bound and hardness +-30%%", True),
    Opt("no_figures", ("--no-figures",), boolean, False, "do not draw figures", True),
    Opt(
        "no_progress",
        ("--no-progress",),
        boolean,
        False,
        "no progress (else a bar with the time left on a terminal, a line per 10%% on stderr when piped)",
        True,
    ),
    Opt(
        "resume",
        ("--resume",),
        boolean,
        False,
        "reuse complete recordings of the same sessions already in --out-dir (an interrupted study)",
        True,
    ),
    Opt(
        "scene",
        ("--scene",),
        boolean,
        False,
        "also write the anatomy, the drilled bone and the tool into every session's recording "
        "(recordings/PROFILE-CONDITION-sSEED.mcap), for Foxglove's 3D panel (needs the view extra)",
        True,
    ),
    ANATOMY,
    ANATOMY_MAPPING,
    *LOADER_OPTIONS,
    Opt(
        "anatomies",
        ("--anatomies",),
        anatomies_option,
        None,
        "run over several anatomies: N drawn ones (0..N-1) or a list (phantom,drawn:3,FILE); per anatomy and pooled",
        metavar="N|LIST",
    ),
    ANATOMY_SEED,
    TABLE,
    OPERATING,
)


def _print_study(result: Any, con: Any) -> None:
    from ..report import force_table, injury_table, render, time_above_limit_table

    ta = time_above_limit_table(result)
    render(
        ta.drop(columns=["note"]),
        f"Share of drilling time above the safety limit, mean over {len(result.seeds)} seeds "
        f"({result.variant} parameters); p: paired Wilcoxon signed-rank",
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
    if len(result.conditions) > 2:
        from ..study.tables import chatter_table, condition_table

        render(
            condition_table(result),
            "Per condition near each critical structure (p: paired Wilcoxon against the previous condition)",
            con,
        )
        render(chatter_table(result), "Chatter and bone removed per session (mean over seeds)", con)


def _study_figures(result: Any, out: Path) -> list[Path]:
    from ..io.recording import read_recording
    from ..report import find_excursion, plot_force_sets, plot_gain_decay, plot_tip_trajectory

    paths: list[Path] = []
    figs = out / "figures"
    for p in result.profiles:
        groups = {
            c: [o.metrics for o in result.outcomes if o.spec.profile == p and o.spec.condition == c]
            for c in ("without", "with")
        }
        paths += plot_force_sets(groups, figs / f"force_sets_{p}", subject=p)
    kept = [o for o in result.outcomes if o.recording is not None]
    if not kept:
        return paths
    first = next((o for o in kept if o.spec.condition == "with"), kept[0])
    rec = read_recording(first.recording)
    paths += plot_tip_trajectory(
        rec, figs / f"tip_{first.spec.key}", structures=result.structures, subject=first.spec.key
    )
    for o in kept:
        if o.spec.condition != "with":
            continue
        rec = read_recording(o.recording)
        if find_excursion(rec) is not None and "sigma" in rec.ticks.columns:
            paths += plot_gain_decay(rec, figs / f"decay_{o.spec.key}", subject=o.spec.key)
            break
    return paths


def _check(o: Options, ns: argparse.Namespace) -> tuple[Any, Any]:
    """Every input checked before a cluster starts: limits, profiles, files; returns (table, anatomy source)."""
    check_duration(o)
    check_seeds(o)
    check_profiles(o, "profiles")
    from ..study.spec import check_conditions

    try:
        check_conditions(o["conditions"])
    except ConfigError as exc:
        raise o.error("conditions", exc.reason) from None
    if len(set(o["profiles"])) != len(o["profiles"]):
        raise o.error("profiles", "a profile is listed twice")
    if o["serial"] and o["scheduler"] is not None:
        raise o.error("scheduler", "cannot be combined with --serial")
    table = load_table(o["table"])
    anatomy = anatomy_source(o, table)
    refuse_output(o, "json", input_files(o, ns, "table", "anatomy_mapping", "anatomy"))
    check_out_dir(o)
    if o["scene"]:
        if o["anatomies"] is not None:
            raise o.error("scene", "cannot be combined with --anatomies (run one study per anatomy)")
        try:
            import skimage  # noqa: F401  (marching cubes of the label volume)
        except ImportError as exc:
            raise o.error("scene", f"needs the view extra ({exc.name} missing): pip install 'forcectl[view]'") from None
    anatomy.load()  # a broken anatomy file fails here with one line, not on every worker
    return table, anatomy


def run(o: Options, ns: argparse.Namespace) -> int:
    """Run the command with the resolved options (every input checked before the first session)."""
    from ..study import run_study

    table, anatomy = _check(o, ns)
    fn = session_fn()
    out = Path(o["out_dir"])
    to_stdout = o["json"] == "-"
    con = console(json_to_stdout=to_stdout)
    progress = not o["no_progress"]  # a bar with the time left on a terminal, a line per 10 % when piped
    if o["anatomies"] is not None:
        return run_anatomies(o, table, fn, out, con, progress)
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
        conditions=o["conditions"],
        session_options={"scene": True} if o["scene"] else None,
    )
    where = "serially" if result.workers == 0 else f"on {result.workers} Dask workers"
    n_sessions = len(result.outcomes) + sum(len(v.outcomes) for v in result.sensitivity)
    con.print(f"{n_sessions} sessions in {result.wall_time_s:.1f} s {where}")
    for note in result.notes:
        con.print(f"note: {note}", markup=False, highlight=False)
    _print_study(result, con)
    for variant in result.sensitivity:
        from ..report import render, time_above_limit_table

        ta = time_above_limit_table(variant)
        render(ta.drop(columns=["note"]), f"Sensitivity: {variant.variant}", con)
    for note in (n for v in result.sensitivity for n in v.notes):
        con.print(f"note: {note}", markup=False, highlight=False)
    if o["json"] is not None:
        where = write_json(o["json"], result.to_json_dict())
        if not to_stdout:
            con.print(f"wrote {where}")
    if not o["no_figures"]:
        for p in _study_figures(result, out):
            if p.suffix == ".png":
                con.print(f"figure {p} (+ .svg, .pdf)")
    con.print(f"recordings in {out / 'recordings'}")
    return 0
