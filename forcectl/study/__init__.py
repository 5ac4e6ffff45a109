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

The concepts exported here: :func:`run_study` (its :class:`StudyResult`, with
a :class:`ConditionSummary` per condition and a :class:`PairedTest` per
profile and structure), the :class:`AnatomySource` the sessions run on, one
session's :class:`SessionSpec` and its :class:`SessionOutcome`
(:func:`run_session_spec` runs one spec again). Helpers stay importable from
their modules: the conditions and variants (``CONDITIONS``,
``ALL_CONDITIONS``, ``DEFAULT_PROFILES``, ``NOMINAL_VARIANT``,
``SENSITIVITY_PARAMETERS``) in :mod:`~forcectl.study.spec`,
``assemble_study`` in :mod:`~forcectl.study.result`, ``fault_counts`` in
:mod:`~forcectl.study.session`, ``paired_wilcoxon`` and ``summarise`` in
:mod:`~forcectl.study.statistics`, ``json_safe`` in
:mod:`~forcectl.study.serialise`.

The package holds one concept per module: :mod:`~forcectl.study.source` (where
the anatomy comes from), :mod:`~forcectl.study.spec` (conditions, profiles,
one session's spec), :mod:`~forcectl.study.session` (run and measure one
session), :mod:`~forcectl.study.statistics` (paired test, summaries),
:mod:`~forcectl.study.result` (the assembled result),
:mod:`~forcectl.study.serialise` (strict JSON) and
:mod:`~forcectl.study.execution` (Dask or serial: :func:`run_study`).
"""

from __future__ import annotations

from .execution import run_study
from .result import StudyResult
from .session import SessionOutcome, run_session_spec
from .source import AnatomySource
from .spec import SessionSpec
from .statistics import ConditionSummary, PairedTest

__all__ = [
    "AnatomySource",
    "ConditionSummary",
    "PairedTest",
    "SessionOutcome",
    "SessionSpec",
    "StudyResult",
    "run_session_spec",
    "run_study",
]
