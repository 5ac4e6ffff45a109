"""``forcectl study --anatomies``: the study over several anatomies, per anatomy and pooled (tables and JSON)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["anatomies_option", "print_multi", "run_anatomies"]


def anatomies_option(parameter: str, value: Any, source: str | None) -> Any:
    """``--anatomies``: a count N (drawn anatomies 0..N-1) or a comma-separated list (phantom, drawn:K, paths)."""
    from ..errors import ConfigError

    if isinstance(value, bool) or value is None:
        raise ConfigError(parameter, value, "expected a count or a comma-separated list of anatomies", source)
    if isinstance(value, int) or (isinstance(value, str) and value.strip().isdigit()):
        n = int(value)
        if n < 1:
            raise ConfigError(parameter, value, "expected at least one anatomy", source)
        return n
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not items or any(not str(v).strip() for v in items):
        raise ConfigError(parameter, value, "expected a count or a comma-separated list of anatomies", source)
    return tuple(str(v).strip() for v in items)


def print_multi(result: Any, con: Any) -> None:
    """Per-anatomy table, the pooled table, the counts where the reduction holds, coverage, bone removed, the goals."""
    import pandas as pd

    from ..report import injury_table, render, time_above_limit_table

    frames = []
    for label, r in zip(result.anatomies, result.per_anatomy, strict=True):
        ta = time_above_limit_table(r).drop(columns=["note"])
        ta.insert(0, "anatomy", label)
        frames.append(ta)
    render(pd.concat(frames, ignore_index=True), "Share of drilling time above the safety limit, per anatomy", con)
    pooled = result.pooled
    render(
        time_above_limit_table(pooled).drop(columns=["note"]),
        f"Pooled over {len(result.anatomies)} anatomies x {len(result.per_anatomy[0].seeds)} seeds "
        "(pairs: anatomy x seed; p: paired Wilcoxon signed-rank)",
        con,
    )
    render(injury_table(pooled), "Injured voxels per critical structure (pooled, per session)", con)
    holds = pd.DataFrame(
        [{"profile": p, **counts} for p, counts in result.reduction_holds.items()],
    )
    render(holds, f"Anatomies (of {len(result.anatomies)}) where the share fell with p < 0.05", con)
    fell = pd.DataFrame([{"profile": p, **counts} for p, counts in result.reduction_direction.items()])
    render(fell, f"Anatomies (of {len(result.anatomies)}) where the mean share fell (any p)", con)
    faults = sum(o.fault_episodes > 0 for o in pooled.outcomes)
    con.print(f"sessions with a latched fault: {faults} of {len(pooled.outcomes)}")
    for label, rows in result.coverage.items():
        missing: dict[str, int] = {}
        for row in rows:
            for name in row["not_approached"]:
                missing[name] = missing.get(name, 0) + 1
        if missing:
            con.print(f"coverage {label}: never within the margin of {missing} (sessions)", markup=False)
        dry: dict[str, int] = {}
        for row in rows:
            for name in row.get("not_drilled", {}):
                dry[name] = dry.get(name, 0) + 1
        if dry:
            con.print(f"coverage {label}: within the margin but never drilled there {dry} (sessions)", markup=False)
    report = result.to_json_dict()["report"]
    removed = pd.DataFrame(
        [
            {"profile": p, "condition": c, **{k: round(v, 1) if v is not None else None for k, v in per[c].items()}}
            for p, per in report["pooled"]["removed_mm3"].items()
            for c in ("without", "with")
        ]
    )
    render(
        removed, "Bone removed per session [mm^3] (bone types; critical structures: within their margin), pooled", con
    )
    for goal, ok in report["goals"].items():
        if isinstance(ok, bool):
            con.print(f"goal {goal.replace('_', ' ')}: {'met' if ok else 'not met'}", markup=False)


def run_anatomies(o: dict[str, Any], table: Any, fn: Any, out: Path, con: Any, progress: bool | None) -> int:
    """Run and print the multi-anatomy study (the ``--anatomies`` branch of ``forcectl study``)."""
    from ..study.anatomies import anatomy_sources, run_anatomy_study

    spec = o["anatomies"]
    options = {"strict": o.get("strict", False), "max_voxels": o.get("max_voxels")}
    if not isinstance(spec, int):
        spec = anatomy_sources(spec, structures=table, options={k: v for k, v in options.items() if v is not None})
    result = run_anatomy_study(
        spec,
        out_dir=out / "recordings",
        profiles=o["profiles"],
        seeds=o["seeds"],
        duration=o["duration"],
        scheduler=o["scheduler"],
        workers=o["workers"],
        table=table,
        operating_column=o["operating_column"],
        serial=o["serial"],
        progress=progress,
        session_fn=fn,
        reuse_recordings=o["resume"],
    )
    con.print(
        f"{len(result.pooled.outcomes)} sessions on {len(result.anatomies)} anatomies in "
        f"{result.pooled.wall_time_s:.1f} s"
    )
    print_multi(result, con)
    from ..study.anatomy_report import anatomy_report, markdown_report

    data = result.to_json_dict()
    md = out / "anatomies.md"
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(markdown_report(anatomy_report(data)), encoding="utf-8")
    con.print(f"wrote the tables (markdown) to {md}")
    if o["json"] is not None:
        result.write_json(o["json"])
        con.print(f"wrote {o['json']}")
    con.print(f"recordings in {out / 'recordings'}")
    return 0
