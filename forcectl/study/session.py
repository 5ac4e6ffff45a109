"""One session of a study: run it (or reuse its recording), then measure it from the recording."""

from __future__ import annotations

import contextlib
import json
import math
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..chatter import ChatterMetrics, chatter_metrics
from ..config import StructureTable
from ..errors import ConfigError, ForceCtlError
from ..io.atomic import atomic_output, write_text_atomic
from ..metrics import SessionMetrics, compute_metrics
from ..metrics.source import OperatingColumn
from .source import AnatomySource
from .spec import SENSITIVITY_PARAMETERS, SessionSpec

__all__ = ["SessionFn", "SessionOutcome", "fault_counts", "run_session_spec", "volume_sidecar"]

SessionFn = Callable[..., Any]


@dataclass(frozen=True)
class SessionOutcome:
    """The result of one session, small enough to send back from a worker.

    Attributes:
        spec: The session's spec.
        metrics: Metrics computed from its recording.
        injury_voxels: Voxels of each critical structure the burr overlapped
            (final value of the ``injury_<structure>`` columns).
        recording: Path of the kept recording, or None.
        fault_ticks: Control ticks spent stopped by a latched safety fault
            (as :attr:`forcectl.sim.SessionResult.fault_ticks`).
        fault_episodes: Latched faults: runs of consecutive fault ticks (as
            :attr:`forcectl.sim.SessionResult.faults`).
        wall_time_s: Wall-clock time the session took on its worker [s] (not
            part of the result's identity).
        chatter: Regime switches and high-frequency tip velocity
            (:mod:`forcectl.chatter`), or None when the recording cannot give them.
        min_distance_m: Smallest distance [m] from the burr surface to each
            critical structure over the session, as the twin saw it (the
            ``d_<structure>`` columns; NaN without them).
        margin_penetration_m: How deep the burr surface entered each critical
            structure's margin gamma_n at most, ``max(gamma_n - min distance, 0)`` [m]
            (the twin's view).
        removed_volume_mm3: Bone removed per structure [mm^3] as the session
            function reported it (the world's truth), empty when it did not;
            a reused recording gets it from its sidecar (:func:`volume_sidecar`)
            when the run that made it wrote one.
        removed_near_mm3: Bone removed within each critical structure's margin [mm^3]
            (the world's truth, :func:`forcectl.sim.coverage.removed_near`), empty
            when the session function did not report it or the recording was reused.
    """

    spec: SessionSpec
    metrics: SessionMetrics
    injury_voxels: dict[str, int]
    recording: str | None
    fault_ticks: int = 0
    fault_episodes: int = 0
    wall_time_s: float = field(default=0.0, compare=False)
    chatter: ChatterMetrics | None = None
    min_distance_m: dict[str, float] = field(default_factory=dict)
    margin_penetration_m: dict[str, float] = field(default_factory=dict)
    removed_volume_mm3: dict[str, float] = field(default_factory=dict)
    removed_near_mm3: dict[str, float] = field(default_factory=dict)


def fault_counts(ticks: Any) -> tuple[int, int]:
    """``(fault_ticks, fault_episodes)`` of a recording's ticks, from its ``fault`` column (0, 0 without one).

    A tick is a fault tick when its ``fault`` is non-empty; an episode is a run
    of consecutive fault ticks, the same quantities as :class:`forcectl.sim.SessionResult`'s
    ``fault_ticks`` and ``faults``.
    """
    if "fault" not in getattr(ticks, "columns", ()):
        return 0, 0
    active = (ticks["fault"].fillna("").astype(str) != "").to_numpy(dtype=bool)
    if active.size == 0:
        return 0, 0
    episodes = int(active[0]) + int(np.count_nonzero(active[1:] & ~active[:-1]))
    return int(active.sum()), episodes


def volume_sidecar(recording: Path) -> Path:
    """The file beside a kept recording that holds the session's removed bone volume (``<key>.volume.json``).

    The removed volume is the world's truth, which the recording does not hold;
    the sidecar lets a resumed study (``reuse``) report it for the sessions it
    does not simulate again. It is written atomically after the recording and
    holds ``{"study_spec": ..., "removed_volume_mm3": {structure: mm^3},
    "removed_near_mm3": {critical structure: mm^3}}`` (the bone removed per
    bone type, and within each critical structure's margin).
    """
    return recording.with_suffix(".volume.json")


def _write_volume(path: Path, spec: SessionSpec, removed: dict[str, float], near: dict[str, float]) -> None:
    if removed or near:
        data = {"study_spec": spec.to_dict(), "removed_volume_mm3": removed, "removed_near_mm3": near}
        write_text_atomic(volume_sidecar(path), json.dumps(data, sort_keys=True) + "\n")


def _read_volume(path: Path, spec: SessionSpec) -> tuple[dict[str, float], dict[str, float]]:
    """The sidecar's removed volumes (per bone type, near each critical structure) when it belongs to ``spec``.

    Both are empty when the sidecar is absent, damaged or another spec's; the
    near volumes are empty in a sidecar written before they were kept.
    """
    try:
        data = json.loads(volume_sidecar(path).read_text())
        if data["study_spec"] != json.loads(json.dumps(spec.to_dict())):
            return {}, {}
        removed = {str(k): float(v) for k, v in data["removed_volume_mm3"].items()}
        near = {str(k): float(v) for k, v in data.get("removed_near_mm3", {}).items()}
        return removed, near
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return {}, {}


def default_session_fn() -> SessionFn:
    """The session function a study runs when none is given: :func:`forcectl.sim.runner.run_session`."""
    from ..sim.runner import run_session

    return run_session


def accepted_keywords(fn: SessionFn) -> set[str] | None:
    """Keyword names ``fn`` accepts, or None when it takes ``**kwargs`` (or cannot be inspected).

    Args:
        fn: A session function (:data:`SessionFn`).
    """
    import inspect

    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    return set(params)


def sensitivity_supported(fn: SessionFn, name: str) -> bool:
    """Does ``fn`` take the scale of sensitivity variant ``name`` (e.g. ``hardness_scale``)?

    Args:
        fn: A session function (:data:`SessionFn`).
        name: A key of :data:`forcectl.study.spec.SENSITIVITY_PARAMETERS`.
    """
    accepted = accepted_keywords(fn)
    return accepted is None or SENSITIVITY_PARAMETERS[name] in accepted


def _session_kwargs(fn: SessionFn, spec: SessionSpec, table: StructureTable) -> dict[str, Any]:
    """Keyword arguments for ``fn`` from the spec: surgeon, options, no progress bar, the spec as metadata."""
    del table  # the structure table travels with the anatomy
    accepted = accepted_keywords(fn)
    out: dict[str, Any] = {"surgeon": spec.profile, **dict(spec.options)}
    if accepted is not None and "progress" in accepted:
        out["progress"] = False  # the study has its own progress bar
    if accepted is None or "metadata" in accepted:
        out["metadata"] = {"study_spec": spec.to_dict()}  # lets a resumed study recognise the recording
    if accepted is None or "fixtures" in accepted:
        out["fixtures"] = spec.fixtures  # explicit: the paper's conditions run without fixtures
    elif spec.fixtures:
        raise ConfigError("conditions", spec.condition, "the session function has no 'fixtures' parameter")
    return out


def _reusable(path: Path, spec: SessionSpec, anatomy: Any) -> Any:
    """The recording at ``path`` if it is a complete recording of ``spec`` on ``anatomy``, else None."""
    from ..io.recording import read_recording

    if not path.is_file():
        return None
    try:
        rec = read_recording(path)
    except ForceCtlError:
        return None
    meta = rec.metadata
    if rec.truncated:
        return None
    if "study_spec" in meta:
        if meta["study_spec"] != spec.to_dict():
            return None
    elif spec.options or not (
        # a recording made without a study: forcectl's run_session metadata must say the same
        meta.get("surgeon") == spec.profile
        and meta.get("assist") is spec.assist
        and meta.get("seed") == spec.seed
        and isinstance(meta.get("duration_s"), (int, float))
        and math.isclose(float(meta["duration_s"]), spec.duration)
        and bool(meta.get("fixtures", False)) is spec.fixtures
    ):
        return None
    source = getattr(anatomy, "source", None)
    if source is not None and "anatomy" in meta and meta["anatomy"] != source:
        return None
    return rec


def run_session_spec(
    spec: SessionSpec,
    *,
    anatomy: Any = None,
    table: StructureTable | None = None,
    out_dir: str | None = None,
    operating_column: OperatingColumn = "operating",
    session_fn: SessionFn | None = None,
    reuse: bool = False,
) -> SessionOutcome:
    """Run one session, record it, and compute its metrics from the recording.

    Args:
        spec: The session.
        anatomy: Passed to the session function: an Anatomy, an
            :class:`AnatomySource` (loaded here), or None (its default phantom).
        table: Metrics table; the anatomy's (else the paper's) when omitted.
        out_dir: Folder for the recording (kept); None records to a temporary
            file that is removed afterwards.
        operating_column: Column defining the operating structure in the metrics.
        session_fn: ``run_session``-like callable (default
            :func:`forcectl.sim.runner.run_session`), called as
            ``fn(anatomy=..., surgeon=..., assist=..., seed=..., duration=..., recording=path, **options)``,
            plus ``progress=False`` and ``metadata={"study_spec": ...}`` when it accepts them.
        reuse: Keep an existing recording of this spec in ``out_dir`` instead
            of simulating again, when it is complete (not truncated) and its
            metadata ``study_spec`` (and anatomy source) match. Sessions are
            deterministic, so the result is the same.

    A kept recording is written beside its final name and renamed when the
    session completed (:func:`forcectl.io.atomic.atomic_output`): a failed or
    interrupted session never leaves a damaged file under that name.
    """
    fn = session_fn if session_fn is not None else default_session_fn()
    start = time.perf_counter()
    if isinstance(anatomy, AnatomySource):
        anatomy = anatomy.load()
    if table is None:
        table = getattr(anatomy, "structures", None) or StructureTable.default()
    with contextlib.ExitStack() as stack:
        if out_dir is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="forcectl-")))
        else:
            folder = Path(out_dir)
            folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{spec.key}.mcap"
        reusable = _reusable(path, spec, anatomy) if reuse and out_dir is not None else None
        rec, removed, near = _recorded(fn, spec, anatomy, table, path, reusable, keep=out_dir is not None)
        metrics = compute_metrics(rec, table, operating_column=operating_column, label=spec.key)
        ticks = rec.ticks
        injury = _injury_voxels(ticks, table)
        fault_ticks, fault_episodes = fault_counts(ticks)
        kept = str(path) if out_dir is not None else None
        chatter, closest = _fixture_measures(rec, table, spec.key)
    penetration = _margin_penetration(table, closest)
    return SessionOutcome(
        spec,
        metrics,
        injury,
        kept,
        fault_ticks,
        fault_episodes,
        time.perf_counter() - start,
        chatter=chatter,
        min_distance_m=closest,
        margin_penetration_m=penetration,
        removed_volume_mm3=removed,
        removed_near_mm3=near,
    )


def _recorded(
    fn: SessionFn,
    spec: SessionSpec,
    anatomy: Any,
    table: StructureTable,
    path: Path,
    reusable: Any,
    *,
    keep: bool,
) -> tuple[Any, dict[str, float], dict[str, float]]:
    """The session's recording and removed bone: ``reusable`` with its sidecar, else a session run by ``fn``.

    Args:
        fn: The session function.
        spec: The session.
        anatomy: Passed to the session function.
        table: The metrics' structure table (for the session's keyword arguments).
        path: The recording's path (written through :func:`forcectl.io.atomic.atomic_output`).
        reusable: A complete recording of ``spec`` already at ``path`` (:func:`_reusable`), or None.
        keep: The recording is kept: write the removed volumes' sidecar beside it.

    Returns:
        ``(recording, removed volume per structure [mm^3], removed near each critical structure [mm^3])``.
    """
    from ..io.recording import read_recording

    if reusable is not None:
        removed, near = _read_volume(path, spec)
        return reusable, removed, near
    with atomic_output(path) as tmp:
        res = fn(
            anatomy=anatomy,
            assist=spec.assist,
            seed=spec.seed,
            duration=spec.duration,
            recording=tmp,
            **_session_kwargs(fn, spec, table),
        )
    removed = {str(k): float(v) for k, v in dict(getattr(res, "removed_volume_mm3", None) or {}).items()}
    near = {str(k): float(v) for k, v in dict(getattr(res, "removed_near_mm3", None) or {}).items()}
    rec = read_recording(path)
    if keep:
        _write_volume(path, spec, removed, near)
    return rec, removed, near


def _injury_voxels(ticks: Any, table: StructureTable) -> dict[str, int]:
    """Injured voxels per critical structure: the largest count in the recording, 0 without its column or rows."""
    injury = {}
    for s in table:
        col = f"injury_{s.name}"
        if s.is_critical and col in ticks.columns and len(ticks):
            injury[s.name] = int(np.nanmax(ticks[col].to_numpy(dtype=np.float64)))
        elif s.is_critical:
            injury[s.name] = 0
    return injury


def _margin_penetration(table: StructureTable, closest: Mapping[str, float]) -> dict[str, float]:
    """How deep [m] the burr went into each critical structure's margin (NaN when never measured)."""
    return {
        s.name: max(s.margin - closest[s.name], 0.0) if math.isfinite(closest.get(s.name, math.nan)) else math.nan
        for s in table
        if s.is_critical
    }


def _fixture_measures(rec: Any, table: StructureTable, key: str) -> tuple[ChatterMetrics | None, dict[str, float]]:
    """The chatter metrics (None when the recording lacks their columns) and each critical structure's closest distance."""
    ticks = rec.ticks
    try:
        chatter = chatter_metrics(rec, source=key)
    except ForceCtlError:
        chatter = None
    closest: dict[str, float] = {}
    for s in table:
        col = f"d_{s.name}"
        if s.is_critical:
            vals = ticks[col].to_numpy(dtype=np.float64) if col in ticks.columns else np.array([])
            vals = vals[np.isfinite(vals)]
            closest[s.name] = float(vals.min()) if vals.size else math.nan
    return chatter, closest
