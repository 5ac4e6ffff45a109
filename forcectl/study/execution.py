"""Running a study: every session of every variant, in parallel on Dask (or serially), in spec order.

Sessions are independent, so they run in parallel through Dask distributed:
on a local cluster started in-process (one single-threaded worker process per
core) or, with ``scheduler=ADDRESS``, on an existing cluster. Each session's
outcome depends only on its spec, and outcomes are put back in spec order, so
results are identical whatever the number of workers. Without Dask the
sessions run serially and the result says so in ``notes``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import check_positive
from .._progress import ProgressReport
from ..config import StructureTable
from ..errors import ConfigError, ForceCtlError
from ..metrics.source import OperatingColumn
from .result import StudyResult, assemble_study
from .session import SessionFn, SessionOutcome, default_session_fn, run_session_spec, sensitivity_supported
from .source import AnatomySource
from .spec import (
    CONDITIONS,
    DEFAULT_PROFILES,
    NOMINAL_VARIANT,
    SENSITIVITY_PARAMETERS,
    Condition,
    SessionSpec,
    check_conditions,
    specs_for,
)

__all__ = ["run_study"]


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
    with ProgressReport(label, len(specs), show=progress) as bar:
        if serial or not have_dask:
            for i, spec in enumerate(specs):
                results[i] = run_session_spec(spec, **kwargs)
                bar.advance()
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
                    bar.advance()
    out = [r for r in results if r is not None]
    if len(out) != len(specs):
        raise ForceCtlError(f"study {label}: {len(specs) - len(out)} sessions returned no result")
    return out, n_workers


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
    conditions: Sequence[str] = CONDITIONS,
) -> StudyResult:
    """Run profiles x conditions x seeds sessions and compare the conditions.

    Args:
        profiles: Surgeon profile names.
        seeds: Number of seeds (0..N-1) or the seeds themselves.
        duration: Simulated duration per session [s].
        anatomy: Anatomy for every session: an :class:`AnatomySource` (a
            phantom seed or a file, loaded on each worker), an in-memory
            :class:`forcectl.twin.Anatomy` (must be picklable for Dask), a
            path or "phantom" (parsed into an AnatomySource), or None for the
            default phantom (the default session function; a custom
            ``session_fn`` then gets None).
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
        progress: True: a progress bar with the time left on a terminal, else one
            line per 10 % of the sessions on stderr; None (default): the bar on a
            terminal only; False: no progress.
        session_fn: The session function (default :func:`forcectl.sim.runner.run_session`).
        reuse_recordings: Resume an interrupted study: sessions whose complete
            recording is already in ``out_dir`` (same spec, same anatomy) are
            read instead of simulated again.
        conditions: The conditions (:data:`~forcectl.study.spec.ALL_CONDITIONS`; must
            include "without" and "with"): e.g. ``("without", "with", "with+fixtures")``
            adds the virtual fixtures, same seeds and anatomy.

    Returns:
        The study result; sensitivity variants in ``result.sensitivity``.

    Raises:
        ConfigError: Bad profiles, seeds, duration or options.
    """
    profiles, seed_list, duration, conds = _checked_study_inputs(
        profiles, seeds, duration, conditions, workers, min_pairs
    )
    fn = session_fn if session_fn is not None else default_session_fn()
    anatomy, table = _study_anatomy_and_table(anatomy, table, session_fn)
    kwargs: dict[str, Any] = {
        "anatomy": anatomy,
        "table": table,
        "out_dir": str(out_dir) if out_dir is not None else None,
        "operating_column": operating_column,
        "session_fn": fn,
        "reuse": bool(reuse_recordings),
    }
    notes: list[str] = []
    variants = _variants(fn, tuple(sorted((session_options or {}).items())), sensitivity, sensitivity_scales, notes)
    all_specs: list[SessionSpec] = []
    for variant, opts in variants:
        all_specs += specs_for(profiles, seed_list, duration, opts, variant, conds)
    start = time.perf_counter()
    outcomes, n_workers = _run_all(all_specs, kwargs, scheduler, workers, serial, progress, notes, "sessions")
    wall = time.perf_counter() - start
    return _study_result(outcomes, variants, table, min_pairs, notes, n_workers, wall)


def _checked_study_inputs(
    profiles: Sequence[str],
    seeds: int | Sequence[int],
    duration: float,
    conditions: Sequence[str],
    workers: int | None,
    min_pairs: int,
) -> tuple[tuple[str, ...], tuple[int, ...], float, tuple[Condition, ...]]:
    """The study's checked profiles, seeds, duration and conditions, in :func:`run_study`'s order of checks.

    Args:
        profiles: Surgeon profile names (distinct, at least one).
        seeds: Number of seeds (0..N-1, at least 1) or the seeds themselves (distinct).
        duration: Simulated duration per session [s].
        conditions: The conditions (:func:`~forcectl.study.spec.check_conditions`).
        workers: Local cluster size (a positive integer) or None.
        min_pairs: Fewest non-zero paired differences for a p-value (>= 1).

    Returns:
        ``(profiles, seeds, duration [s], conditions)`` as tuples of the checked values.

    Raises:
        ConfigError: Bad profiles, seeds, duration, conditions, workers or min_pairs.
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
    conds = check_conditions(conditions)
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ConfigError("workers", workers, "must be a positive integer")
    if min_pairs < 1:
        raise ConfigError("min_pairs", min_pairs, "must be >= 1")
    return profiles, seed_list, duration, conds


def _study_anatomy_and_table(
    anatomy: Any, table: StructureTable | None, session_fn: SessionFn | None
) -> tuple[Any, StructureTable]:
    """The anatomy every session gets and the structure table of the metrics.

    Args:
        anatomy: An :class:`AnatomySource`, an in-memory anatomy, a path or "phantom", or None.
        table: Structure table of the metrics, or None (the anatomy's, else the paper's).
        session_fn: The caller's session function, or None (the default one).

    Returns:
        ``(anatomy, table)``: a path or "phantom" parsed into an :class:`AnatomySource`, None
        the default phantom's source for the default session function (else None).
    """
    if isinstance(anatomy, (str, Path)):
        anatomy = AnatomySource.parse(anatomy, structures=table)
    if anatomy is None and session_fn is None:
        # the default session's phantom, as a source: built once per process and its plan and fields shared
        anatomy = AnatomySource()
    if table is None:
        if isinstance(anatomy, AnatomySource):
            table = anatomy.structures
        else:
            table = getattr(anatomy, "structures", None)
        table = table if table is not None else StructureTable.default()
    return anatomy, table


def _variants(
    fn: SessionFn,
    base_options: tuple[tuple[str, Any], ...],
    sensitivity: bool,
    sensitivity_scales: Sequence[float],
    notes: list[str],
) -> list[tuple[str, tuple[tuple[str, Any], ...]]]:
    """The study's variants: the nominal one, then the sensitivity ones the session function accepts.

    Args:
        fn: The session function.
        base_options: The sessions' extra keyword arguments, sorted by name.
        sensitivity: Add the sensitivity variants (each parameter scaled by each scale).
        sensitivity_scales: The scales of the sensitivity check (positive).
        notes: The study's notes; a skipped sensitivity parameter is noted here.

    Returns:
        ``(variant name, sorted session options)`` per variant, the nominal one first.

    Raises:
        ConfigError: A scale that is not positive.
    """
    variants: list[tuple[str, tuple[tuple[str, Any], ...]]] = [(NOMINAL_VARIANT, base_options)]
    if sensitivity:
        for name, kw in SENSITIVITY_PARAMETERS.items():
            if not sensitivity_supported(fn, name):
                notes.append(f"sensitivity on {name} skipped: the session function has no {kw} parameter")
                continue
            for scale in sensitivity_scales:
                scale = check_positive("sensitivity_scales", scale)
                opts = tuple(sorted({**dict(base_options), kw: float(scale)}.items()))
                variants.append((f"{name} x{scale:g}", opts))
    return variants


def _study_result(
    outcomes: Sequence[SessionOutcome],
    variants: Sequence[tuple[str, tuple[tuple[str, Any], ...]]],
    table: StructureTable,
    min_pairs: int,
    notes: Sequence[str],
    n_workers: int,
    wall: float,
) -> StudyResult:
    """The study's result: the nominal variant's, with the sensitivity variants' in ``sensitivity``.

    Args:
        outcomes: Every session's outcome, in spec order.
        variants: The study's variants (:func:`_variants`), the nominal one first.
        table: Structure table of the metrics.
        min_pairs: Fewest non-zero paired differences for a p-value.
        notes: The study's notes (on the nominal result only).
        n_workers: Workers that ran the sessions.
        wall: Wall-clock time of all the sessions [s].

    Returns:
        The study result.
    """
    results = [
        assemble_study(
            [o for o in outcomes if o.spec.variant == variant],
            table,
            min_pairs=min_pairs,
            notes=notes if variant == NOMINAL_VARIANT else (),
            workers=n_workers,
            wall_time_s=wall,
        )
        for variant, _ in variants
    ]
    base = results[0]
    if len(results) == 1:
        return base
    return dataclasses.replace(base, sensitivity=tuple(results[1:]))
