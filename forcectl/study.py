r"""The assisted-vs-unassisted study: simulated sessions in parallel, paired statistics, JSON.

A study runs every surgeon profile under both conditions ("without": plain
admittance, sigma = 1; "with": situational-aware assistance) for N seeds. The
two sessions of a pair share the seed, the surgeon profile and the anatomy;
only the controller differs. Each session is recorded and its metrics are
computed from the recording (:func:`forcectl.metrics.compute_metrics`), never
from simulator internals.

Sessions are independent, so they run in parallel through Dask distributed:
on a local cluster started in-process (one single-threaded worker process per
core) or, with ``scheduler=ADDRESS``, on an existing cluster. Each session's
outcome depends only on its spec, and outcomes are put back in spec order, so
results are identical whatever the number of workers. Without Dask the
sessions run serially and the result says so in ``notes``.

Per profile and structure the paired statistic is the Wilcoxon signed-rank
test on the per-seed differences of the share of drilling time above the
safety limit, :math:`d_k = s^{with}_k - s^{without}_k`, over the seeds where
the structure was drilled in both conditions (zero differences dropped,
``zero_method="wilcox"``; p is NaN with a note when fewer than
``min_pairs`` non-zero differences remain).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ._checks import check_positive
from .config import StructureTable
from .errors import ConfigError, ForceCtlError
from .metrics import SET_NAMES, OperatingColumn, SessionMetrics, compute_metrics, pool_metrics

__all__ = [
    "CONDITIONS",
    "AnatomySource",
    "DEFAULT_PROFILES",
    "ConditionSummary",
    "PairedTest",
    "SessionOutcome",
    "SENSITIVITY_PARAMETERS",
    "SessionSpec",
    "StudyResult",
    "assemble_study",
    "json_safe",
    "paired_wilcoxon",
    "run_session_spec",
    "run_study",
    "summarise",
]

Condition = Literal["without", "with"]
CONDITIONS: tuple[Condition, Condition] = ("without", "with")
DEFAULT_PROFILES: tuple[str, ...] = ("novice", "attending", "erratic")

SessionFn = Callable[..., Any]


_ANATOMY_CACHE: dict[Any, Any] = {}  # AnatomySource -> Anatomy, per process (see AnatomySource.load)
_ANATOMY_CACHE_SIZE = 4


@dataclass(frozen=True)
class AnatomySource:
    """A small picklable recipe for an anatomy, loaded where the session runs (e.g. on a Dask worker).

    Attributes:
        path: A 3D Slicer ``.seg.nrrd``, a label map (``.nrrd``, ``.nhdr``,
            ``.nii``, ``.nii.gz``) or a folder of RGBA PNG slices; None for the
            procedural temporal-bone phantom.
        phantom_seed: Seed of the phantom's geometry (ignored for files).
        structures: Control structure table given to the loader (None: the default).
        mapping: Source segment (name, label value or colour name) -> control
            structure name, "bone" or None, as (key, target) pairs; required for
            label maps, optional otherwise (see :mod:`forcectl.twin.loaders`).
    """

    path: str | None = None
    phantom_seed: int = 0
    structures: StructureTable | None = None
    mapping: tuple[tuple[Any, Any], ...] | None = None

    @classmethod
    def parse(
        cls,
        spec: str | Path,
        phantom_seed: int = 0,
        structures: StructureTable | None = None,
        mapping: Mapping[Any, Any] | None = None,
    ) -> AnatomySource:
        """``"phantom"`` or a path; a path must exist, and a label map needs a mapping.

        Raises:
            ConfigError: The path does not exist, has an unknown suffix, or is a
                label map without a mapping.
        """
        pairs = None if mapping is None else tuple(mapping.items())
        if str(spec) == "phantom":
            return cls(None, int(phantom_seed), structures, pairs)
        p = Path(spec)
        if not p.exists():
            raise ConfigError("anatomy", str(spec), "no such file or folder")
        name = p.name.lower()
        if not (p.is_dir() or name.endswith((".seg.nrrd", ".nrrd", ".nhdr", ".nii", ".nii.gz"))):
            raise ConfigError(
                "anatomy", str(spec), "expected 'phantom', a .seg.nrrd, .nrrd, .nhdr, .nii(.gz) file or a PNG folder"
            )
        if pairs is None and not p.is_dir() and not name.endswith(".seg.nrrd"):
            raise ConfigError(
                "anatomy_mapping", None, f"the label map {p} needs a mapping of label values to structures"
            )
        return cls(str(p), int(phantom_seed), structures, pairs)

    def load(self) -> Any:
        """Build or load the :class:`forcectl.twin.Anatomy`, once per process.

        The anatomy is cached per process (the last few sources): a Dask worker
        running many sessions on one anatomy builds or reads it once. Sessions
        never modify it (the world and the twin drill their own copies).
        """
        cached = _ANATOMY_CACHE.get(self)
        if cached is None:
            cached = self._load()
            while len(_ANATOMY_CACHE) >= _ANATOMY_CACHE_SIZE:
                _ANATOMY_CACHE.pop(next(iter(_ANATOMY_CACHE)))
            _ANATOMY_CACHE[self] = cached
        return cached

    def _load(self) -> Any:
        kwargs: dict[str, Any] = {} if self.structures is None else {"structures": self.structures}
        if self.path is None:
            from .twin import temporal_bone_phantom

            return temporal_bone_phantom(seed=self.phantom_seed, **kwargs)
        from .twin import loaders

        mapping = None if self.mapping is None else dict(self.mapping)
        p = Path(self.path)
        if p.is_dir():
            return loaders.load_png_stack(p, mapping=mapping, **kwargs)
        if p.name.lower().endswith(".seg.nrrd"):
            return loaders.load_slicer_segmentation(p, mapping, **kwargs)
        if mapping is None:
            raise ConfigError(
                "anatomy_mapping", None, f"the label map {p} needs a mapping of label values to structures"
            )
        return loaders.load_label_map(p, mapping, **kwargs)

    @property
    def label(self) -> str:
        """A readable name: phantom(seed=N) or the path."""
        return f"phantom(seed={self.phantom_seed})" if self.path is None else self.path


@dataclass(frozen=True)
class SessionSpec:
    """Everything that defines one simulated session.

    Attributes:
        profile: Surgeon profile name ("novice", "attending", "erratic", ...).
        assist: True for situational-aware assistance, False for plain admittance.
        seed: Seed of the session (surgeon noise, physics); shared by a pair.
        duration: Simulated duration [s].
        options: Extra keyword arguments for the session function, as sorted
            (name, value) pairs (e.g. a sensitivity scale).
        variant: Label of the parameter variant ("baseline" or e.g. "force_bound x0.7").
    """

    profile: str
    assist: bool
    seed: int
    duration: float
    options: tuple[tuple[str, Any], ...] = ()
    variant: str = "baseline"

    @property
    def condition(self) -> Condition:
        """The condition name: "with" or "without" assistance."""
        return "with" if self.assist else "without"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (stored in each recording's metadata as ``study_spec``)."""
        return json.loads(
            json.dumps(
                {
                    "profile": self.profile,
                    "assist": self.assist,
                    "seed": self.seed,
                    "duration": self.duration,
                    "options": [[k, v] for k, v in self.options],
                    "variant": self.variant,
                }
            )
        )

    @property
    def key(self) -> str:
        """A file-name-safe identifier, e.g. ``novice-with-s003``."""
        v = "" if self.variant == "baseline" else "-" + "".join(c if c.isalnum() else "_" for c in self.variant)
        return f"{self.profile}-{self.condition}-s{self.seed:03d}{v}"


@dataclass(frozen=True)
class SessionOutcome:
    """The result of one session, small enough to send back from a worker.

    Attributes:
        spec: The session's spec.
        metrics: Metrics computed from its recording.
        injury_voxels: Voxels of each critical structure the burr overlapped
            (final value of the ``injury_<structure>`` columns).
        recording: Path of the kept recording, or None.
        faults: Number of ticks with a latched safety fault.
        wall_time_s: Wall-clock time the session took on its worker [s] (not
            part of the result's identity).
    """

    spec: SessionSpec
    metrics: SessionMetrics
    injury_voxels: dict[str, int]
    recording: str | None
    faults: int = 0
    wall_time_s: float = field(default=0.0, compare=False)


@dataclass(frozen=True)
class PairedTest:
    """Wilcoxon signed-rank test of one structure's paired shares.

    Attributes:
        structure: Structure name.
        n_pairs: Seeds where the structure was drilled in both conditions.
        n_nonzero: Pairs with a non-zero difference (those the test uses).
        median_difference: Median of with - without over the pairs (NaN when none).
        statistic: The test statistic (NaN when not computed).
        p_value: Two-sided p-value, NaN when not computable.
        note: Why p is NaN, or "".
    """

    structure: str
    n_pairs: int
    n_nonzero: int
    median_difference: float
    statistic: float
    p_value: float
    note: str = ""


def paired_wilcoxon(
    structure: str, without: Sequence[float], with_: Sequence[float], *, min_pairs: int = 3
) -> PairedTest:
    """Wilcoxon signed-rank test of ``with_ - without`` over the pairs where both are finite.

    Args:
        structure: Structure name (carried in the result).
        without: Per-seed values without assistance.
        with_: Per-seed values with assistance, same seeds in the same order.
        min_pairs: Fewest non-zero differences for which a p-value is reported.

    Raises:
        ConfigError: The sequences differ in length.
    """
    a = np.asarray(without, dtype=np.float64)
    b = np.asarray(with_, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 1:
        raise ConfigError("pairs", (a.shape, b.shape), "without and with must be 1-D and of equal length")
    ok = np.isfinite(a) & np.isfinite(b)
    d = b[ok] - a[ok]
    n_pairs = int(d.size)
    nonzero = int(np.count_nonzero(d))
    med = float(np.median(d)) if n_pairs else math.nan
    if n_pairs == 0:
        return PairedTest(structure, 0, 0, med, math.nan, math.nan, "never drilled in both conditions of a pair")
    if nonzero == 0:
        return PairedTest(structure, n_pairs, 0, med, math.nan, math.nan, "all paired differences are zero")
    if nonzero < min_pairs:
        return PairedTest(
            structure, n_pairs, nonzero, med, math.nan, math.nan, f"too few non-zero pairs ({nonzero} < {min_pairs})"
        )
    from scipy.stats import wilcoxon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = wilcoxon(d, zero_method="wilcox", alternative="two-sided")
    return PairedTest(structure, n_pairs, nonzero, med, float(res.statistic), float(res.pvalue))


# -- one session --------------------------------------------------------------------------------


def _default_session_fn() -> SessionFn:
    from .sim.runner import run_session

    return run_session


def _accepted(fn: SessionFn) -> set[str] | None:
    """Keyword names ``fn`` accepts, or None when it takes ``**kwargs`` (or cannot be inspected)."""
    import inspect

    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    return set(params)


def _sensitivity_supported(fn: SessionFn, name: str) -> bool:
    """Does ``fn`` take the scale of sensitivity variant ``name`` (e.g. ``hardness_scale``)?"""
    accepted = _accepted(fn)
    return accepted is None or SENSITIVITY_PARAMETERS[name] in accepted


def _session_kwargs(fn: SessionFn, spec: SessionSpec, table: StructureTable) -> dict[str, Any]:
    """Keyword arguments for ``fn`` from the spec: surgeon, options, no progress bar, the spec as metadata."""
    del table  # the structure table travels with the anatomy
    accepted = _accepted(fn)
    out: dict[str, Any] = {"surgeon": spec.profile, **dict(spec.options)}
    if accepted is not None and "progress" in accepted:
        out["progress"] = False  # the study has its own progress bar
    if accepted is None or "metadata" in accepted:
        out["metadata"] = {"study_spec": spec.to_dict()}  # lets a resumed study recognise the recording
    return out


def _reusable(path: Path, spec: SessionSpec, anatomy: Any) -> Any:
    """The recording at ``path`` if it is a complete recording of ``spec`` on ``anatomy``, else None."""
    from .io.recording import read_recording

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
    """
    from .io.recording import read_recording

    fn = session_fn if session_fn is not None else _default_session_fn()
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
        rec = _reusable(path, spec, anatomy) if reuse and out_dir is not None else None
        if rec is None:
            fn(
                anatomy=anatomy,
                assist=spec.assist,
                seed=spec.seed,
                duration=spec.duration,
                recording=path,
                **_session_kwargs(fn, spec, table),
            )
            rec = read_recording(path)
        metrics = compute_metrics(rec, table, operating_column=operating_column, label=spec.key)
        ticks = rec.ticks
        injury = {}
        for s in table:
            col = f"injury_{s.name}"
            if s.is_critical and col in ticks.columns and len(ticks):
                injury[s.name] = int(np.nanmax(ticks[col].to_numpy(dtype=np.float64)))
            elif s.is_critical:
                injury[s.name] = 0
        faults = 0
        if "fault" in ticks.columns:
            faults = int((ticks["fault"].fillna("").astype(str) != "").sum())
        kept = str(path) if out_dir is not None else None
    return SessionOutcome(spec, metrics, injury, kept, faults, time.perf_counter() - start)


# -- summaries ------------------------------------------------------------------------------------


def _nanmean(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else math.nan


def _nanmax(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.max()) if arr.size else math.nan


def _nanstd(values: Sequence[float]) -> float:
    arr = np.asarray(values, dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.std(ddof=1)) if arr.size > 1 else math.nan


@dataclass(frozen=True)
class ConditionSummary:
    """One profile under one condition, summarised over its seeds.

    The per-structure numbers are means over the sessions that drilled the
    structure (the paper's "average proportion of time"), maxima over all
    sessions, and the exact pool of all sessions.

    Attributes:
        profile: Surgeon profile.
        condition: "without" or "with".
        n_sessions: Sessions summarised.
        time_above_limit: Mean share of drilling time above the safety limit.
        time_above_limit_std: Its standard deviation across sessions (ddof=1).
        time_share: set -> structure -> mean share of drilling time in the set.
        mean_force: set -> structure -> mean over sessions of the set's mean force [N].
        mean_force_std: set -> structure -> its standard deviation across sessions [N].
        max_force: set -> structure -> maximum force over all sessions [N].
        drilling_time_s: structure -> mean drilling time on it per session [s].
        sessions_drilled: structure -> number of sessions that drilled it.
        injury_voxels: critical structure -> mean injured voxels per session.
        injury_voxels_max: critical structure -> most injured voxels in a session.
        pooled: Exact pool of the sessions' metrics.
    """

    profile: str
    condition: Condition
    n_sessions: int
    time_above_limit: dict[str, float]
    time_above_limit_std: dict[str, float]
    time_share: dict[str, dict[str, float]]
    mean_force: dict[str, dict[str, float]]
    mean_force_std: dict[str, dict[str, float]]
    max_force: dict[str, dict[str, float]]
    drilling_time_s: dict[str, float]
    sessions_drilled: dict[str, int]
    injury_voxels: dict[str, float]
    injury_voxels_max: dict[str, int]
    pooled: SessionMetrics


def summarise(outcomes: Sequence[SessionOutcome]) -> ConditionSummary:
    """Summarise the sessions of one profile and condition.

    Raises:
        ConfigError: No outcomes, or outcomes of different profiles/conditions.
    """
    if not outcomes:
        raise ConfigError("outcomes", [], "nothing to summarise")
    first = outcomes[0].spec
    for o in outcomes:
        if (o.spec.profile, o.spec.condition) != (first.profile, first.condition):
            raise ConfigError("outcomes", o.spec.key, f"mixes profile/condition with {first.key}")
    names = outcomes[0].metrics.names
    ms = [o.metrics for o in outcomes]
    share = {n: [m[n].time_above_limit for m in ms] for n in names}
    critical = sorted({k for o in outcomes for k in o.injury_voxels}, key=lambda k: names.index(k) if k in names else 0)
    return ConditionSummary(
        profile=first.profile,
        condition=first.condition,
        n_sessions=len(outcomes),
        time_above_limit={n: _nanmean(share[n]) for n in names},
        time_above_limit_std={n: _nanstd(share[n]) for n in names},
        time_share={s: {n: _nanmean([m[n].set(s).time_share for m in ms]) for n in names} for s in SET_NAMES},
        mean_force={s: {n: _nanmean([m[n].set(s).mean_force_N for m in ms]) for n in names} for s in SET_NAMES},
        mean_force_std={s: {n: _nanstd([m[n].set(s).mean_force_N for m in ms]) for n in names} for s in SET_NAMES},
        max_force={s: {n: _nanmax([m[n].set(s).max_force_N for m in ms]) for n in names} for s in SET_NAMES},
        drilling_time_s={n: float(np.mean([m[n].drilling_time_s for m in ms])) for n in names},
        sessions_drilled={n: sum(1 for m in ms if m[n].touched) for n in names},
        injury_voxels={k: float(np.mean([o.injury_voxels.get(k, 0) for o in outcomes])) for k in critical},
        injury_voxels_max={k: int(max(o.injury_voxels.get(k, 0) for o in outcomes)) for k in critical},
        pooled=pool_metrics(ms, label=f"{first.profile}-{first.condition}"),
    )


def _relative_change(without: float, with_: float) -> float:
    if not (math.isfinite(without) and math.isfinite(with_)) or without == 0:
        return math.nan
    return (with_ - without) / without


@dataclass(frozen=True)
class StudyResult:
    """Everything a study measured.

    Attributes:
        structures: Structure names of the table in use, in table order.
        table: The structure table of the metrics.
        profiles: Profiles in the order run.
        seeds: The seeds (shared by both conditions of a pair).
        duration: Simulated duration per session [s].
        outcomes: Every session's outcome, in spec order (profile, seed, condition).
        summaries: (profile, condition) -> summary.
        tests: profile -> structure -> paired test.
        variant: "baseline" or the sensitivity variant's label.
        sensitivity: Results of the sensitivity variants (empty unless asked).
        notes: Things a reader must know (serial run, missing parameters, ...).
        wall_time_s: Wall-clock time of the study [s].
        workers: Number of Dask workers used (0 when serial).
    """

    structures: tuple[str, ...]
    table: StructureTable
    profiles: tuple[str, ...]
    seeds: tuple[int, ...]
    duration: float
    outcomes: tuple[SessionOutcome, ...]
    summaries: dict[tuple[str, str], ConditionSummary]
    tests: dict[str, dict[str, PairedTest]]
    variant: str = "baseline"
    sensitivity: tuple[StudyResult, ...] = ()
    notes: tuple[str, ...] = ()
    wall_time_s: float = field(default=0.0, compare=False)
    workers: int = field(default=0, compare=False)

    def summary(self, profile: str, condition: str) -> ConditionSummary:
        """The summary of one profile under one condition ("without"/"with")."""
        try:
            return self.summaries[(profile, condition)]
        except KeyError:
            raise ConfigError(
                "profile/condition", (profile, condition), f"not in the study; profiles {list(self.profiles)}"
            ) from None

    def relative_change(self, profile: str) -> dict[str, float]:
        """(with - without) / without of the mean share above the safety limit, per structure."""
        a = self.summary(profile, "without").time_above_limit
        b = self.summary(profile, "with").time_above_limit
        return {n: _relative_change(a[n], b[n]) for n in self.structures}

    def outcome(self, profile: str, condition: str, seed: int) -> SessionOutcome:
        """The outcome of one session."""
        for o in self.outcomes:
            if (o.spec.profile, o.spec.condition, o.spec.seed) == (profile, condition, seed):
                return o
        raise ConfigError("session", (profile, condition, seed), "not in the study")

    def to_json_dict(self) -> dict[str, Any]:
        """Every number of the tables, JSON-ready (NaN becomes None).

        Layout: ``{"profiles": {P: {"without": {...}, "with": {...},
        "p_value": {S: p}, "relative_change": {S: r}, "tests": {...}}},
        "structures": [...], ...}``.
        """
        profiles: dict[str, Any] = {}
        for p in self.profiles:
            entry: dict[str, Any] = {}
            for c in CONDITIONS:
                s = self.summary(p, c)
                entry[c] = {
                    "n_sessions": s.n_sessions,
                    "time_above_limit": s.time_above_limit,
                    "time_above_limit_std": s.time_above_limit_std,
                    "time_share": s.time_share,
                    "mean_force_N": s.mean_force,
                    "mean_force_std_N": s.mean_force_std,
                    "max_force_N": s.max_force,
                    "drilling_time_s": s.drilling_time_s,
                    "sessions_drilled": s.sessions_drilled,
                    "injury_voxels": s.injury_voxels,
                    "injury_voxels_max": s.injury_voxels_max,
                    "pooled_time_above_limit": s.pooled.time_above_limit,
                    "per_seed_time_above_limit": {
                        n: [self.outcome(p, c, seed).metrics[n].time_above_limit for seed in self.seeds]
                        for n in self.structures
                    },
                }
            entry["p_value"] = {n: t.p_value for n, t in self.tests[p].items()}
            entry["relative_change"] = self.relative_change(p)
            entry["tests"] = {
                n: {
                    "n_pairs": t.n_pairs,
                    "n_nonzero": t.n_nonzero,
                    "median_difference": t.median_difference,
                    "statistic": t.statistic,
                    "p_value": t.p_value,
                    "note": t.note,
                }
                for n, t in self.tests[p].items()
            }
            profiles[p] = entry
        out: dict[str, Any] = {
            "variant": self.variant,
            "structures": list(self.structures),
            "safety_limits_N": {s.name: s.force_threshold + self.table.safety_margin for s in self.table},
            "seeds": list(self.seeds),
            "duration_s": self.duration,
            "profiles": profiles,
            "notes": list(self.notes),
            "wall_time_s": self.wall_time_s,
            "workers": self.workers,
            "sessions": [
                {
                    "key": o.spec.key,
                    "profile": o.spec.profile,
                    "condition": o.spec.condition,
                    "seed": o.spec.seed,
                    "recording": o.recording,
                    "faults": o.faults,
                    "wall_time_s": o.wall_time_s,
                }
                for o in self.outcomes
            ],
        }
        if self.sensitivity:
            out["sensitivity"] = [r.to_json_dict() for r in self.sensitivity]
        return json_safe(out)

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_json_dict` to ``path`` (strict JSON: NaN is null)."""
        Path(path).write_text(json.dumps(self.to_json_dict(), indent=2, allow_nan=False), encoding="utf-8")


def json_safe(x: Any) -> Any:
    """Convert nested mappings/sequences of numpy or Python scalars to strict-JSON values (NaN -> None)."""
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_safe(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


# -- orchestration --------------------------------------------------------------------------------


def _specs(
    profiles: Sequence[str],
    seeds: Sequence[int],
    duration: float,
    options: tuple[tuple[str, Any], ...],
    variant: str,
) -> list[SessionSpec]:
    return [
        SessionSpec(p, assist, int(s), duration, options, variant)
        for p in profiles
        for s in seeds
        for assist in (False, True)
    ]


@contextlib.contextmanager
def _dask_client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    from distributed import Client, LocalCluster

    if scheduler is not None:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    n = workers if workers is not None else (os.cpu_count() or 1)
    cluster = LocalCluster(
        n_workers=n,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",  # a free port: several studies (or tests) may run at once
        silence_logs=40,
    )
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def _progress(total: int, show: bool | None) -> Any:
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    disable = not console.is_terminal if show is None else not show
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=disable,
        transient=False,
    )


def _run_all(
    specs: list[SessionSpec],
    kwargs: dict[str, Any],
    scheduler: str | None,
    workers: int | None,
    serial: bool,
    progress: bool | None,
    notes: list[str],
    label: str,
) -> tuple[list[SessionOutcome], int]:
    results: list[SessionOutcome | None] = [None] * len(specs)
    have_dask = True
    if not serial:
        try:
            import distributed  # noqa: F401
        except ImportError:
            have_dask = False
            notes.append(
                "dask.distributed is not installed (pip install 'forcectl[dist]'): "
                f"ran the {len(specs)} sessions serially"
            )
    if serial and scheduler is not None:
        raise ConfigError("scheduler", scheduler, "cannot be combined with a serial run")
    if not have_dask and scheduler is not None:
        raise ConfigError("scheduler", scheduler, "needs dask.distributed: pip install 'forcectl[dist]'")
    with _progress(len(specs), progress) as bar:
        task = bar.add_task(label, total=len(specs))
        if serial or not have_dask:
            for i, spec in enumerate(specs):
                results[i] = run_session_spec(spec, **kwargs)
                bar.advance(task)
            n_workers = 0
        else:
            from distributed import as_completed

            with _dask_client(scheduler, workers) as client:
                n_workers = len(client.scheduler_info().get("workers", {}))
                anatomy = kwargs.get("anatomy")
                if anatomy is not None and not isinstance(anatomy, AnatomySource):
                    # ship an in-memory anatomy to every worker once, not with every task
                    try:
                        kwargs = {**kwargs, "anatomy": client.scatter(anatomy, broadcast=True)}
                    except Exception as exc:
                        raise ConfigError(
                            "anatomy",
                            type(anatomy).__name__,
                            f"cannot be sent to Dask workers ({exc}); pass an AnatomySource (file path or phantom "
                            "seed) so each worker loads it, or run serially",
                        ) from None
                futures = [
                    client.submit(run_session_spec, spec, key=f"forcectl-{label}-{spec.key}", pure=False, **kwargs)
                    for spec in specs
                ]
                index = {f.key: i for i, f in enumerate(futures)}
                for fut in as_completed(futures):
                    results[index[fut.key]] = fut.result()
                    bar.advance(task)
    out = [r for r in results if r is not None]
    if len(out) != len(specs):
        raise ForceCtlError(f"study {label}: {len(specs) - len(out)} sessions returned no result")
    return out, n_workers


def assemble_study(
    outcomes: Sequence[SessionOutcome],
    table: StructureTable | None = None,
    *,
    min_pairs: int = 3,
    notes: Sequence[str] = (),
    workers: int = 0,
    wall_time_s: float = 0.0,
) -> StudyResult:
    """Summaries and paired tests of a complete set of session outcomes.

    The profiles (in the order first seen), seeds (sorted) and duration are
    taken from the outcomes; every (profile, condition, seed) must be present exactly once.

    Raises:
        ConfigError: No outcomes, a missing or duplicated session, mixed
            variants or durations, or outcomes computed with another table.
    """
    if not outcomes:
        raise ConfigError("outcomes", [], "nothing to assemble")
    table = table if table is not None else StructureTable.default()
    profiles = tuple(dict.fromkeys(o.spec.profile for o in outcomes))
    seeds = tuple(sorted({o.spec.seed for o in outcomes}))
    variants = {o.spec.variant for o in outcomes}
    durations = {o.spec.duration for o in outcomes}
    if len(variants) != 1 or len(durations) != 1:
        raise ConfigError("outcomes", sorted(variants), "mix parameter variants or durations")
    by: dict[tuple[str, str, int], SessionOutcome] = {}
    for o in outcomes:
        k = (o.spec.profile, o.spec.condition, o.spec.seed)
        if k in by:
            raise ConfigError("outcomes", o.spec.key, "duplicated session")
        if o.metrics.names != table.names:
            raise ConfigError(
                "outcomes", o.spec.key, f"metrics structures {list(o.metrics.names)} differ from the table"
            )
        by[k] = o
    for p in profiles:
        for c in CONDITIONS:
            for s in seeds:
                if (p, c, s) not in by:
                    raise ConfigError("outcomes", (p, c, s), "missing session: every pair needs both conditions")
    summaries: dict[tuple[str, str], ConditionSummary] = {}
    tests: dict[str, dict[str, PairedTest]] = {}
    for p in profiles:
        for c in CONDITIONS:
            summaries[(p, c)] = summarise([by[(p, c, s)] for s in seeds])
        tests[p] = {
            n: paired_wilcoxon(
                n,
                [by[(p, "without", s)].metrics[n].time_above_limit for s in seeds],
                [by[(p, "with", s)].metrics[n].time_above_limit for s in seeds],
                min_pairs=min_pairs,
            )
            for n in table.names
        }
    notes = list(notes)
    faults = sum(o.faults > 0 for o in outcomes)
    variant = next(iter(variants))
    if faults:
        notes.append(f"{faults} of {len(outcomes)} sessions ({variant}) latched a safety fault")
    ordered = tuple(by[(p, c, s)] for p in profiles for s in seeds for c in CONDITIONS)
    return StudyResult(
        structures=table.names,
        table=table,
        profiles=profiles,
        seeds=seeds,
        duration=next(iter(durations)),
        outcomes=ordered,
        summaries=summaries,
        tests=tests,
        variant=variant,
        notes=tuple(notes),
        wall_time_s=wall_time_s,
        workers=workers,
    )


SENSITIVITY_PARAMETERS: dict[str, str] = {
    "force_bound": "force_bound_scale",
    "hardness": "hardness_scale",
}
"""Sensitivity variant name -> keyword of the session function that scales it."""


def run_study(
    profiles: Sequence[str] = DEFAULT_PROFILES,
    seeds: int | Sequence[int] = 10,
    duration: float = 60.0,
    anatomy: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    out_dir: str | Path | None = None,
    *,
    table: StructureTable | None = None,
    operating_column: OperatingColumn = "operating",
    serial: bool = False,
    sensitivity: bool = False,
    sensitivity_scales: Sequence[float] = (0.7, 1.3),
    session_options: Mapping[str, Any] | None = None,
    min_pairs: int = 3,
    progress: bool | None = None,
    session_fn: SessionFn | None = None,
    reuse_recordings: bool = False,
) -> StudyResult:
    """Run profiles x {without, with} x seeds sessions and compare the conditions.

    Args:
        profiles: Surgeon profile names.
        seeds: Number of seeds (0..N-1) or the seeds themselves.
        duration: Simulated duration per session [s].
        anatomy: Anatomy for every session: an :class:`AnatomySource` (a
            phantom seed or a file, loaded on each worker), an in-memory
            :class:`forcectl.twin.Anatomy` (must be picklable for Dask), a
            path or "phantom" (parsed into an AnatomySource), or None for the
            session function's default phantom.
        scheduler: Address of an existing Dask scheduler; None starts a local
            cluster in-process.
        workers: Local cluster size; default one worker per core.
        out_dir: Folder for the recordings (kept, one per session); None keeps
            none. On a remote cluster it must be a folder every worker can write.
        table: Structure table of the metrics (default: the anatomy's, else the paper's).
        operating_column: "operating" or "operating_true".
        serial: Run in this process, without Dask.
        sensitivity: Also run the study with the surgeon's force bound and the
            bone hardness each scaled by ``sensitivity_scales`` (passed as
            ``force_bound_scale`` / ``hardness_scale``; a variant the session
            function does not accept is skipped with a note).
        sensitivity_scales: The scales of the sensitivity check. Default (0.7, 1.3).
        session_options: Extra keyword arguments for every session.
        min_pairs: Fewest non-zero paired differences for a p-value.
        progress: Show a progress bar; None shows it only on a terminal.
        session_fn: The session function (default :func:`forcectl.sim.runner.run_session`).
        reuse_recordings: Resume an interrupted study: sessions whose complete
            recording is already in ``out_dir`` (same spec, same anatomy) are
            read instead of simulated again.

    Returns:
        The study result; sensitivity variants in ``result.sensitivity``.

    Raises:
        ConfigError: Bad profiles, seeds, duration or options.
    """
    profiles = tuple(str(p) for p in profiles)
    if not profiles or len(set(profiles)) != len(profiles):
        raise ConfigError("profiles", list(profiles), "expected distinct profile names")
    if isinstance(seeds, (int, np.integer)):
        if seeds < 1:
            raise ConfigError("seeds", seeds, "need at least one seed")
        seed_list = tuple(range(int(seeds)))
    else:
        seed_list = tuple(int(s) for s in seeds)
        if not seed_list or len(set(seed_list)) != len(seed_list):
            raise ConfigError("seeds", list(seeds), "expected distinct seeds")
    duration = check_positive("duration", duration)
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ConfigError("workers", workers, "must be a positive integer")
    if min_pairs < 1:
        raise ConfigError("min_pairs", min_pairs, "must be >= 1")
    fn = session_fn if session_fn is not None else _default_session_fn()
    if isinstance(anatomy, (str, Path)):
        anatomy = AnatomySource.parse(anatomy, structures=table)
    if table is None:
        if isinstance(anatomy, AnatomySource):
            table = anatomy.structures
        else:
            table = getattr(anatomy, "structures", None)
        table = table if table is not None else StructureTable.default()
    base_options = tuple(sorted((session_options or {}).items()))
    kwargs: dict[str, Any] = {
        "anatomy": anatomy,
        "table": table,
        "out_dir": str(out_dir) if out_dir is not None else None,
        "operating_column": operating_column,
        "session_fn": fn,
        "reuse": bool(reuse_recordings),
    }
    variants: list[tuple[str, tuple[tuple[str, Any], ...]]] = [("baseline", base_options)]
    notes: list[str] = []
    if sensitivity:
        for name, kw in SENSITIVITY_PARAMETERS.items():
            if not _sensitivity_supported(fn, name):
                notes.append(f"sensitivity on {name} skipped: the session function has no {kw} parameter")
                continue
            for scale in sensitivity_scales:
                scale = check_positive("sensitivity_scales", scale)
                opts = tuple(sorted({**dict(base_options), kw: float(scale)}.items()))
                variants.append((f"{name} x{scale:g}", opts))
    all_specs: list[SessionSpec] = []
    for variant, opts in variants:
        all_specs += _specs(profiles, seed_list, duration, opts, variant)
    start = time.perf_counter()
    outcomes, n_workers = _run_all(all_specs, kwargs, scheduler, workers, serial, progress, notes, "sessions")
    wall = time.perf_counter() - start
    results = [
        assemble_study(
            [o for o in outcomes if o.spec.variant == variant],
            table,
            min_pairs=min_pairs,
            notes=notes if variant == "baseline" else (),
            workers=n_workers,
            wall_time_s=wall,
        )
        for variant, _ in variants
    ]
    base = results[0]
    if len(results) == 1:
        return base
    return dataclasses.replace(base, sensitivity=tuple(results[1:]))
