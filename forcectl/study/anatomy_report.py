"""The report of a study over several anatomies, from its JSON alone: tables, goals and the docs' markdown.

:func:`anatomy_report` reads the JSON of
:meth:`~forcectl.study.anatomies.MultiAnatomyResult.to_json_dict` (the per-anatomy and
pooled study JSON, the counts, the coverage) and gathers what the multi-anatomy
question asks, per anatomy and pooled:

* per profile and structure: the mean share of drilling time above the safety
  limit without and with assistance, the relative change, the paired Wilcoxon p
  and its number of pairs (pooled: pairs over anatomy x seed);
* the sessions with a latched fault, the injured voxels per critical structure
  (mean and most per session), the bone removed per bone type and within each
  critical structure's margin (mean mm^3 per session), the attending surgeon's
  largest share above the limit;
* per structure with the profiles taken together (pairs over profile x seed on an
  anatomy, profile x anatomy x seed pooled; from the sessions' own shares, so only
  for a JSON whose sessions carry them): the same columns;
* the goals: the reduction holds on every structure pooled (p < 0.05) and in at
  least 80 % of the anatomies (p < 0.05 on that anatomy), read per profile and
  structure and per structure with the profiles together; injury with assistance
  never above injury without (mean per session, on every anatomy), the attending
  above the limit less than 10 % of the time everywhere (every anatomy and structure,
  with assistance).

:func:`markdown_report` renders it as the tables of the docs; :func:`write_markdown`
writes them from a JSON file, so the docs' table is made from one run's output.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .statistics import paired_wilcoxon

__all__ = ["PAPER_SHARE_ABOVE_LIMIT", "anatomy_report", "markdown_report", "write_markdown"]

#: The paper's participants: mean share of drilling time above the safety limit, (without, with) assistance.
PAPER_SHARE_ABOVE_LIMIT: Mapping[str, tuple[float, float]] = {
    "facial_nerve": (0.726, 0.322),
    "tegmen": (0.549, 0.370),
    "sigmoid_sinus": (0.567, 0.382),
    "cortical_bone": (0.372, 0.243),
    "trabecular_bone": (0.209, 0.042),
}

ALPHA = 0.05
ANATOMY_SHARE_GOAL = 0.8  # "in at least 8 of 10 anatomies"
ATTENDING_LIMIT = 0.10


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and v is not None else math.nan


def _share_rows(study: Mapping[str, Any]) -> dict[str, dict[str, dict[str, float]]]:
    """Profile -> structure -> without, with, relative_change, p_value, n_pairs."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for p, entry in study["profiles"].items():
        out[p] = {}
        for n in study["structures"]:
            test = entry["tests"].get(n, {})
            out[p][n] = {
                "without": _num(entry["without"]["time_above_limit"].get(n)),
                "with": _num(entry["with"]["time_above_limit"].get(n)),
                "relative_change": _num(entry["relative_change"].get(n)),
                "p_value": _num(test.get("p_value")),
                "n_pairs": int(test.get("n_pairs", 0) or 0),
            }
    return out


def _all_profiles_rows(study: Mapping[str, Any]) -> dict[str, dict[str, float]] | None:
    """Structure -> without, with, relative_change, p_value, n_pairs over the (profile, seed) pairs.

    The means are over every session of a condition that drilled the structure (as
    the per-profile means); the Wilcoxon test pairs each session without assistance
    with the one of the same profile and seed with it. None when the sessions do not
    carry their shares (a JSON written before they did).
    """
    sessions = study.get("sessions") or []
    if not sessions or any("time_above_limit" not in s for s in sessions):
        return None
    by = {(s["profile"], s["condition"], s["seed"]): s["time_above_limit"] for s in sessions}
    pairs = sorted(k[0::2] for k in by if k[1] == "without" and (k[0], "with", k[2]) in by)
    out: dict[str, dict[str, float]] = {}
    for n in study["structures"]:
        without = [_num(by[(p, "without", seed)].get(n)) for p, seed in pairs]
        with_ = [_num(by[(p, "with", seed)].get(n)) for p, seed in pairs]
        test = paired_wilcoxon(n, without, with_)
        m_without, m_with = _mean(without), _mean(with_)
        rel = (m_with - m_without) / m_without if math.isfinite(m_with) and m_without > 0 else math.nan
        out[n] = {
            "without": m_without,
            "with": m_with,
            "relative_change": rel,
            "p_value": test.p_value,
            "n_pairs": test.n_pairs,
        }
    return out


def _mean(values: list[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return sum(vals) / len(vals) if vals else math.nan


def _session_tables(study: Mapping[str, Any]) -> dict[str, Any]:
    """Faults, injury and bone removed per profile and condition, from the study's sessions."""
    faults: dict[str, dict[str, int]] = {}
    n_sessions: dict[str, dict[str, int]] = {}
    injury: dict[str, dict[str, dict[str, dict[str, float]]]] = {}
    removed: dict[str, dict[str, dict[str, float]]] = {}
    crit = [n for n in study["structures"] if n in _critical(study)]
    for s in study["sessions"]:
        p, c = s["profile"], s["condition"]
        faults.setdefault(p, {}).setdefault(c, 0)
        n_sessions.setdefault(p, {}).setdefault(c, 0)
        faults[p][c] += int(s.get("fault_episodes", 0) > 0)
        n_sessions[p][c] += 1
    for p in n_sessions:
        injury[p], removed[p] = {}, {}
        for c in n_sessions[p]:
            rows = [s for s in study["sessions"] if s["profile"] == p and s["condition"] == c]
            injury[p][c] = {}
            for n in crit:
                vox = [float(s.get("injury_voxels", {}).get(n, 0)) for s in rows]
                injury[p][c][n] = {
                    "mean": _mean(vox),
                    "max": max(vox) if vox else 0.0,
                    "sessions": sum(v > 0 for v in vox),
                }
            removed[p][c] = {
                n: _mean(
                    [
                        _num(s.get("removed_near_mm3" if n in crit else "removed_volume_mm3", {}).get(n, math.nan))
                        for s in rows
                    ]
                )
                for n in study["structures"]
            }
    return {"faults": faults, "n_sessions": n_sessions, "injury": injury, "removed_mm3": removed}


def _critical(study: Mapping[str, Any]) -> set[str]:
    """The critical structures of a study JSON: those with injury counts (per-condition summaries)."""
    names: set[str] = set()
    for entry in study["profiles"].values():
        for c in ("without", "with"):
            names |= set(entry.get(c, {}).get("injury_voxels", {}))
    return names


def _study_report(study: Mapping[str, Any]) -> dict[str, Any]:
    rows = _share_rows(study)
    out: dict[str, Any] = {"share_above_limit": rows, "share_above_limit_all_profiles": _all_profiles_rows(study)}
    out.update(_session_tables(study))
    att = rows.get("attending", {})
    out["attending_max_share"] = {
        c: max((r[c] for r in att.values() if math.isfinite(r[c])), default=math.nan) for c in ("without", "with")
    }
    return out


def _goals(report: dict[str, Any], holds: Mapping[str, Mapping[str, int]], n_anatomies: int) -> dict[str, Any]:
    pooled = report["pooled"]["share_above_limit"]
    need = math.ceil(ANATOMY_SHARE_GOAL * n_anatomies - 1e-9)
    failed_pooled = [
        f"{p}/{n}"
        for p, per in pooled.items()
        for n, r in per.items()
        if not (r["relative_change"] < 0 and math.isfinite(r["p_value"]) and r["p_value"] < ALPHA)
    ]
    failed_anatomies = [
        f"{p}/{n} ({k} of {n_anatomies})" for p, per in holds.items() for n, k in per.items() if k < need
    ]
    together = _all_profiles_goal(report, need, n_anatomies)
    worse = []
    for label, rep in report["per_anatomy"].items():
        for p, per in rep["injury"].items():
            for n in per.get("with", {}):
                if per["with"][n]["mean"] > per["without"][n]["mean"]:
                    worse.append(f"{label} {p}/{n}")
    over = []
    for label, rep in report["per_anatomy"].items():
        for n, r in rep["share_above_limit"].get("attending", {}).items():
            if math.isfinite(r["with"]) and r["with"] >= ATTENDING_LIMIT:
                over.append(f"{label} {n} ({r['with']:.3f})")
    return {
        "anatomies_needed": need,
        "pooled_reduction_everywhere": not failed_pooled,
        "pooled_failed": failed_pooled,
        "reduction_in_enough_anatomies": not failed_anatomies,
        "anatomies_failed": failed_anatomies,
        **together,
        "injury_never_worse_with_assistance": not worse,
        "injury_worse": worse,
        "attending_below_limit_everywhere": not over,
        "attending_over": over,
    }


def _reduced(r: Mapping[str, float]) -> bool:
    return r["relative_change"] < 0 and math.isfinite(r["p_value"]) and r["p_value"] < ALPHA


def _all_profiles_goal(report: Mapping[str, Any], need: int, n_anatomies: int) -> dict[str, Any]:
    """The pooled and the 8-of-10 goals read per structure with the profiles together (empty without the rows)."""
    pooled = report["pooled"]["share_above_limit_all_profiles"]
    per = [report["per_anatomy"][a]["share_above_limit_all_profiles"] for a in report["anatomies"]]
    if pooled is None or any(rows is None for rows in per):
        return {}
    holds = {n: sum(_reduced(rows[n]) for rows in per) for n in pooled}
    return {
        "all_profiles_pooled_failed": [n for n, r in pooled.items() if not _reduced(r)],
        "all_profiles_holds": holds,
        "all_profiles_anatomies_failed": [f"{n} ({k} of {n_anatomies})" for n, k in holds.items() if k < need],
    }


def anatomy_report(data: Mapping[str, Any]) -> dict[str, Any]:
    """The report (module docstring) of a multi-anatomy study JSON.

    Raises:
        ConfigError: ``data`` is not the JSON of a multi-anatomy study.
    """
    missing = [k for k in ("anatomies", "per_anatomy", "pooled", "reduction_holds") if k not in data]
    if missing:
        raise ConfigError("json", sorted(data)[:8], f"not a multi-anatomy study: missing {missing}")
    report: dict[str, Any] = {
        "anatomies": list(data["anatomies"]),
        "seeds": len(data["pooled"]["seeds"]) // max(1, len(data["anatomies"])),
        "per_anatomy": {a: _study_report(data["per_anatomy"][a]) for a in data["anatomies"]},
        "pooled": _study_report(data["pooled"]),
        "reduction_holds": data["reduction_holds"],
        "reduction_direction": data.get("reduction_direction", {}),
    }
    not_approached = _count_sessions(data, "not_approached")
    report["not_approached"] = not_approached
    report["not_drilled"] = _count_sessions(data, "not_drilled")
    report["goals"] = _goals(report, data["reduction_holds"], len(data["anatomies"]))
    return report


def _count_sessions(data: Mapping[str, Any], key: str) -> dict[str, dict[str, int]]:
    """Anatomy -> structure -> sessions whose coverage names the structure under ``key``."""
    out: dict[str, dict[str, int]] = {}
    for label, rows in data.get("coverage", {}).items():
        for row in rows:
            for name in row.get(key, {}):
                out.setdefault(label, {}).setdefault(name, 0)
                out[label][name] += 1
    return out


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "p n/a"
    return f"p {p:.2g}" if p >= 1e-4 else f"p {p:.0e}"


def _cell(r: Mapping[str, float], full_pairs: int) -> str:
    if not (math.isfinite(r["without"]) and math.isfinite(r["with"])):
        return "not drilled"
    rel = r["relative_change"]
    rel_s = f"{rel * 100:+.0f} %" if math.isfinite(rel) else "n/a"
    pairs = f", {r['n_pairs']} pairs" if r["n_pairs"] < full_pairs else ""
    return f"{r['without']:.3f} -> {r['with']:.3f} ({rel_s}, {_p(r['p_value'])}{pairs})"


def _label(name: str) -> str:
    return name.replace("_", " ")


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def _share_table(rep: Mapping[str, Any], structures: list[str], full_pairs: int, paper: bool) -> list[str]:
    rows = [[p] + [_cell(per[n], full_pairs) for n in structures] for p, per in rep["share_above_limit"].items()]
    if paper:
        rows.append(
            ["paper (participants)"]
            + [
                f"{PAPER_SHARE_ABOVE_LIMIT[n][0]:.3f} -> {PAPER_SHARE_ABOVE_LIMIT[n][1]:.3f}"
                if n in PAPER_SHARE_ABOVE_LIMIT
                else ""
                for n in structures
            ]
        )
    return _table(["profile", *map(_label, structures)], rows)


def markdown_report(report: Mapping[str, Any]) -> str:
    """The docs' tables of :func:`anatomy_report`'s output (markdown)."""
    anatomies = report["anatomies"]
    n_a, seeds = len(anatomies), int(report["seeds"])
    pooled = report["pooled"]
    structures = list(next(iter(pooled["share_above_limit"].values())))
    crit = [n for n in structures if n in next(iter(pooled["injury"].values()))["without"]]
    out = [
        f"Pooled over {n_a} anatomies x {seeds} seeds (pairs: anatomy x seed, {n_a * seeds} per profile): mean share of "
        "drilling time above the safety limit, without -> with assistance (relative change, paired Wilcoxon p; "
        "the number of pairs where fewer drilled the structure in both conditions):",
        "",
        *_share_table(pooled, structures, n_a * seeds, True),
        "",
        f"Per anatomy ({seeds} seeds each):",
        "",
    ]
    rows = []
    for a in anatomies:
        for p, per in report["per_anatomy"][a]["share_above_limit"].items():
            rows.append([a, p] + [_cell(per[n], seeds) for n in structures])
    out += [*_table(["anatomy", "profile", *map(_label, structures)], rows), ""]
    holds, direction = report["reduction_holds"], report["reduction_direction"]
    out += [f"Anatomies (of {n_a}) where the share fell with p < 0.05 on that anatomy (in brackets: fell, any p):", ""]
    out += _table(
        ["profile", *map(_label, structures)],
        [[p] + [f"{holds[p][n]} ({direction.get(p, {}).get(n, 0)})" for n in structures] for p in holds],
    )
    out += _all_profiles_table(report, structures)
    out += [
        "",
        "Sessions with a latched fault, injured voxels per critical structure (mean per session, most in one session) and bone removed (mean mm^3 per session: per bone type, and within each critical structure's margin), pooled:",
        "",
    ]
    rows = []
    for p, per in pooled["faults"].items():
        for c in ("without", "with"):
            inj = pooled["injury"][p][c]
            rem = pooled["removed_mm3"][p][c]
            rows.append(
                [p, c, f"{per.get(c, 0)} of {pooled['n_sessions'][p].get(c, 0)}"]
                + [f"{inj[n]['mean']:.1f} ({inj[n]['max']:.0f})" for n in crit]
                + [f"{rem[n]:.1f}" if math.isfinite(rem[n]) else "n/a" for n in structures]
            )
    out += _table(
        [
            "profile",
            "condition",
            "latched fault",
            *(f"injury {_label(n)}" for n in crit),
            *(f"removed {'near ' if n in crit else ''}{_label(n)}" for n in structures),
        ],
        rows,
    )
    att = [
        [a, *(f"{report['per_anatomy'][a]['attending_max_share'][c]:.3f}" for c in ("without", "with"))]
        for a in anatomies
    ]
    att.append(["pooled", *(f"{pooled['attending_max_share'][c]:.3f}" for c in ("without", "with"))])
    out += ["", "Attending surgeon: largest share above the limit over the structures, without / with assistance:", ""]
    out += _table(["anatomy", "without", "with"], att)
    g = report["goals"]
    out += [
        "",
        "Goals:",
        "",
        f"- reduction on every structure pooled (p < 0.05): {'met' if g['pooled_reduction_everywhere'] else 'not met: ' + ', '.join(g['pooled_failed'])}",
        f"- reduction (p < 0.05) in at least {g['anatomies_needed']} of {n_a} anatomies: {'met' if g['reduction_in_enough_anatomies'] else 'not met: ' + ', '.join(g['anatomies_failed'])}",
        *_all_profiles_goal_lines(g, n_a),
        f"- injury with assistance never above injury without: {'met' if g['injury_never_worse_with_assistance'] else 'not met: ' + ', '.join(g['injury_worse'])}",
        f"- attending above the limit < 10 % everywhere (with assistance): {'met' if g['attending_below_limit_everywhere'] else 'not met: ' + ', '.join(g['attending_over'])}",
    ]
    out += _coverage_lines(report)
    return "\n".join(out) + "\n"


def _all_profiles_table(report: Mapping[str, Any], structures: list[str]) -> list[str]:
    """The markdown table of the shares per structure with the profiles together (empty without the rows)."""
    goals = report["goals"]
    if "all_profiles_holds" not in goals:
        return []
    pooled = report["pooled"]["share_above_limit_all_profiles"]
    full = max(r["n_pairs"] for r in pooled.values())
    per = {a: report["per_anatomy"][a]["share_above_limit_all_profiles"] for a in report["anatomies"]}
    full_a = max(r["n_pairs"] for rows in per.values() for r in rows.values())
    rows = [["pooled"] + [_cell(pooled[n], full) for n in structures]]
    rows += [[a] + [_cell(r[n], full_a) for n in structures] for a, r in per.items()]
    holds = goals["all_profiles_holds"]
    rows.append([f"anatomies with p < 0.05 (of {len(per)})"] + [str(holds[n]) for n in structures])
    return [
        "",
        f"Per structure with the profiles together (pairs: profile x seed, {full_a} per anatomy; "
        f"profile x anatomy x seed, {full} pooled), the same columns:",
        "",
        *_table(["anatomy", *map(_label, structures)], rows),
    ]


def _all_profiles_goal_lines(g: Mapping[str, Any], n_a: int) -> list[str]:
    if "all_profiles_holds" not in g:
        return []
    pooled, failed = g["all_profiles_pooled_failed"], g["all_profiles_anatomies_failed"]
    return [
        "- the same two, per structure with the profiles together: pooled "
        + ("met" if not pooled else "not met: " + ", ".join(pooled))
        + f"; in at least {g['anatomies_needed']} of {n_a} anatomies "
        + ("met" if not failed else "not met: " + ", ".join(failed)),
    ]


def _coverage_lines(report: Mapping[str, Any]) -> list[str]:
    """The markdown lists of the sessions that never approached, or never drilled, a critical structure."""
    out: list[str] = []
    for key, title in (
        ("not_approached", "Sessions that never came within a critical structure's margin:"),
        ("not_drilled", "Sessions that came within a critical structure's margin but never drilled it there:"),
    ):
        if report.get(key):
            out += ["", title, ""]
            out += [
                f"- {a}: " + ", ".join(f"{_label(n)} {k}" for n, k in per.items()) for a, per in report[key].items()
            ]
    return out


def write_markdown(json_path: str | Path, out_path: str | Path) -> None:
    """Write :func:`markdown_report` of the multi-anatomy study JSON at ``json_path`` to ``out_path``."""
    try:
        data = json.loads(Path(json_path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigError("json", str(json_path), f"cannot read the study JSON: {e}") from None
    # made again from the tables (the stored report has its NaNs as nulls)
    Path(out_path).write_text(markdown_report(anatomy_report(data)), encoding="utf-8")
