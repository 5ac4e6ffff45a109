"""The study over several anatomies: per anatomy, and pooled with the pairs taken over anatomy x seed.

Each anatomy gets a complete study (:func:`~forcectl.study.run_study`: every
profile under both conditions for the same seeds), so a pair (same anatomy, same
seed, same profile, with and without assistance) differs only by the controller.
The pooled result treats every (anatomy, seed) as one pair: its seed is
``index * ANATOMY_SEED_STRIDE + seed`` (index = the anatomy's position), and its
paired Wilcoxon tests run over all of them. The count of anatomies on which the
reduction holds (relative change < 0 with p < 0.05 on that anatomy) is reported
per profile and structure, and the plan coverage of every kept recording
(:func:`forcectl.sim.coverage.session_coverage`, with the bone removed per bone type and
near each critical structure) is kept per anatomy. The JSON's ``report``
(:mod:`forcectl.study.anatomy_report`) holds the tables and goals made from it.

The surgeons of this study keep :data:`DEEP_SHARE` of each critical region's time
for its deepest level (``deep_share`` of :func:`~forcectl.sim.runner.run_session`):
a mastoidectomy plan has far more bone to take off above a deep structure than a
region's ``region_time`` lets a surgeon drill, and without that share the time
near the structure on a drawn anatomy is the little left after the upper levels
(0-8 s of 60 s), so the per-structure tests could be empty. The single-phantom
study keeps the calibrated surgeon (share 0) so its published figures stay
reproducible; ``session_options={"deep_share": ...}`` overrides the share here.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError
from .result import StudyResult, assemble_study
from .serialise import json_safe
from .source import AnatomySource

__all__ = [
    "ANATOMY_SEED_STRIDE",
    "DEEP_SHARE",
    "MultiAnatomyResult",
    "anatomy_sources",
    "count_reductions",
    "pool",
    "run_anatomy_study",
]

#: Share of a critical region's time the surgeons of this study keep for its deepest level (module docstring).
DEEP_SHARE = 0.5

#: Pooled seed of (anatomy index i, seed s): ``i * ANATOMY_SEED_STRIDE + s`` (seeds must stay below it).
ANATOMY_SEED_STRIDE = 100_000


def anatomy_sources(spec: int | str | Sequence[Any], **parse: Any) -> list[AnatomySource]:
    """The anatomies of ``--anatomies``: N (the family's draws 0..N-1), or a list of 'phantom', 'drawn:K' or paths.

    Args:
        spec: A count, a comma-separated string or a sequence (AnatomySource items pass through).
        **parse: Keyword arguments of :meth:`AnatomySource.parse` for the paths (structures, mapping, options).
    """
    if isinstance(spec, bool):
        raise ConfigError("anatomies", spec, "expected a count or a list of anatomies")
    if isinstance(spec, int) or (isinstance(spec, str) and spec.strip().isdigit()):
        n = int(spec)
        if n < 1:
            raise ConfigError("anatomies", spec, "expected at least one anatomy")
        return [AnatomySource.parse("drawn", k, parse.get("structures")) for k in range(n)]
    items = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    if not items or any(isinstance(s, str) and not s for s in items):
        raise ConfigError("anatomies", spec, "expected a count or a non-empty list of anatomies")
    out: list[AnatomySource] = []
    for item in items:
        if isinstance(item, AnatomySource):
            out.append(item)
        elif isinstance(item, str) and item.startswith("drawn:"):
            try:
                k = int(item.split(":", 1)[1])
            except ValueError:
                raise ConfigError("anatomies", item, "expected drawn:K with an integer K >= 0") from None
            if k < 0:
                raise ConfigError("anatomies", item, "expected drawn:K with an integer K >= 0")
            out.append(AnatomySource.parse("drawn", k, parse.get("structures")))
        else:
            out.append(AnatomySource.parse(str(item), **parse))
    labels = [s.label for s in out]
    if len(set(labels)) != len(labels):
        raise ConfigError("anatomies", labels, "an anatomy is listed twice")
    return out


@dataclass(frozen=True)
class MultiAnatomyResult:
    """A study over several anatomies.

    Attributes:
        anatomies: The anatomies' labels, in order.
        per_anatomy: One complete study per anatomy, same order.
        pooled: Every session of every anatomy, pairs over anatomy x seed.
        reduction_holds: profile -> structure -> number of anatomies where the share
            above the limit fell with assistance (relative change < 0, p < 0.05).
        reduction_direction: The same counting the direction only (relative change < 0).
        coverage: Anatomy label -> per-session plan coverage dicts (empty without recordings).
    """

    anatomies: tuple[str, ...]
    per_anatomy: tuple[StudyResult, ...]
    pooled: StudyResult
    reduction_holds: dict[str, dict[str, int]]
    reduction_direction: dict[str, dict[str, int]]
    coverage: dict[str, list[dict[str, Any]]]

    def to_json_dict(self) -> dict[str, Any]:
        """Per anatomy and pooled tables (the study JSON layout each), the counts, the coverage and the report.

        ``report`` is :func:`~forcectl.study.anatomy_report.anatomy_report` of the rest:
        the tables and goals of the multi-anatomy question, made from this JSON alone.
        """
        from .anatomy_report import anatomy_report

        data = json_safe(
            {
                "anatomies": list(self.anatomies),
                "per_anatomy": {a: r.to_json_dict() for a, r in zip(self.anatomies, self.per_anatomy, strict=True)},
                "pooled": self.pooled.to_json_dict(),
                "pooled_seed_stride": ANATOMY_SEED_STRIDE,
                "reduction_holds": self.reduction_holds,
                "reduction_direction": self.reduction_direction,
                "coverage": self.coverage,
            }
        )
        data["report"] = json_safe(anatomy_report(data))
        return data

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_json_dict` to ``path`` (strict JSON)."""
        Path(path).write_text(json.dumps(self.to_json_dict(), indent=2, allow_nan=False), encoding="utf-8")


def pool(results: Sequence[StudyResult], *, min_pairs: int = 3) -> StudyResult:
    """One study of every session of ``results``, the (anatomy index, seed) pairs renumbered (module docstring)."""
    if not results:
        raise ConfigError("results", [], "nothing to pool")
    outcomes = []
    for i, r in enumerate(results):
        if max(r.seeds) >= ANATOMY_SEED_STRIDE:
            raise ConfigError("seeds", max(r.seeds), f"must stay below {ANATOMY_SEED_STRIDE} to be pooled")
        for o in r.outcomes:
            spec = dataclasses.replace(o.spec, seed=i * ANATOMY_SEED_STRIDE + o.spec.seed)
            outcomes.append(dataclasses.replace(o, spec=spec))
    notes = [
        f"pooled over {len(results)} anatomies: a pair is (anatomy, seed); seed = index * {ANATOMY_SEED_STRIDE} + seed"
    ]
    return assemble_study(
        outcomes,
        results[0].table,
        min_pairs=min_pairs,
        notes=notes,
        workers=max(r.workers for r in results),
        wall_time_s=sum(r.wall_time_s for r in results),
    )


def count_reductions(results: Sequence[StudyResult], alpha: float | None = 0.05) -> dict[str, dict[str, int]]:
    """Profile -> structure -> anatomies whose mean share above the limit fell with assistance.

    With ``alpha`` the fall must also have p < alpha on that anatomy (which needs enough
    seeds: with 3 pairs the smallest two-sided Wilcoxon p is 0.25); None counts the direction only.
    """
    out: dict[str, dict[str, int]] = {}
    for p in results[0].profiles:
        out[p] = {}
        for n in results[0].structures:
            count = 0
            for r in results:
                rel = r.relative_change(p)[n]
                pv = r.tests[p][n].p_value
                significant = alpha is None or (math.isfinite(pv) and pv < alpha)
                count += int(math.isfinite(rel) and rel < 0 and significant)
            out[p][n] = count
    return out


def _coverage(result: StudyResult) -> list[dict[str, Any]]:
    from ..io.recording import read_recording
    from ..sim.coverage import session_coverage

    rows = []
    for o in result.outcomes:
        if o.recording is None:
            continue
        cov = session_coverage(read_recording(o.recording), result.table)
        removed = {"removed_volume_mm3": dict(o.removed_volume_mm3), "removed_near_mm3": dict(o.removed_near_mm3)}
        rows.append({"session": o.spec.key, **cov.to_dict(), **removed})
    return rows


def run_anatomy_study(
    anatomies: int | str | Sequence[Any],
    *,
    out_dir: str | Path | None = None,
    coverage: bool = True,
    **study: Any,
) -> MultiAnatomyResult:
    """Run :func:`~forcectl.study.run_study` on every anatomy, then pool (module docstring).

    Args:
        anatomies: See :func:`anatomy_sources`.
        out_dir: Folder for the recordings, one sub-folder per anatomy (needed for the coverage).
        coverage: Read every kept recording for the plan coverage.
        **study: Keyword arguments of :func:`~forcectl.study.run_study` (profiles, seeds, duration, ...).
    """
    from .execution import run_study
    from .session import accepted_keywords, default_session_fn

    if "anatomy" in study:
        raise ConfigError("anatomy", study["anatomy"], "give the anatomies through 'anatomies'")
    accepted = accepted_keywords(study.get("session_fn") or default_session_fn())
    if accepted is None or "deep_share" in accepted:
        study["session_options"] = {"deep_share": DEEP_SHARE, **(study.get("session_options") or {})}
    sources = anatomy_sources(anatomies, structures=study.get("table"))
    results = []
    for k, src in enumerate(sources):
        sub = None if out_dir is None else Path(out_dir) / f"anatomy{k:02d}"
        results.append(run_study(anatomy=src, out_dir=sub, **study))
    labels = tuple(s.label for s in sources)
    cov = {lab: _coverage(r) for lab, r in zip(labels, results, strict=True)} if coverage else {}
    pooled = pool(results, min_pairs=study.get("min_pairs", 3))
    return MultiAnatomyResult(
        labels, tuple(results), pooled, count_reductions(results), count_reductions(results, None), cov
    )
