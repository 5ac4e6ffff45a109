r"""Per-structure force metrics of drilling sessions, and thresholds derived from them.

The metrics are those of the situational-aware force control evaluation. For
structure n, take the ticks where n is the operating structure (the recording's
``operating`` column, or ``operating_true`` for the simulator's ground truth)
and the drill is on. With F = |F_T| (the ``force_norm`` column) [N], C the
contact threshold, lambda_n the structure's force threshold and m the table's
safety margin, three nested sets are formed:

- contact: F > C,
- high: F > lambda_n,
- undesired: F > lambda_n + m (above the *safety limit*).

For each set S the metrics are the time-weighted mean force, the maximum
force and the share of drilling time spent in it,

.. math::

    \bar F_S = \frac{\sum_{i \in S} F_i \Delta t_i}{\sum_{i \in S} \Delta t_i}, \qquad
    F^{max}_S = \max_{i \in S} F_i, \qquad
    s_S = \frac{\sum_{i \in S} \Delta t_i}{\sum_{i \in D_n} \Delta t_i},

where D_n is the set of drilling ticks on structure n and Delta t_i the tick's
duration (zero-order hold: ``t[i+1] - t[i]``; the last tick lasts as long as
the one before it), so the shares stay correct when the tick rate varies. The
headline number is s_undesired, the share of drilling time above the safety
limit. An empty set has NaN mean and maximum and a share of 0; a structure
that was never the operating structure has NaN everywhere.

Results carry the sufficient statistics (time and force-time integral per
set), so sessions pool exactly (:func:`pool_metrics`): the pooled share is
total time in the set over total drilling time.

:func:`derive_thresholds` estimates lambda_n as the mean contact force on
each structure over a set of sessions (the published thresholds are the mean
contact forces of two attending surgeons' mastoidectomies).

The concepts exported here: :func:`compute_metrics` (one session: a
:class:`SessionMetrics` of :class:`StructureMetrics`, one :class:`SetMetrics`
per set), :func:`pool_metrics` (sessions pooled) and :func:`derive_thresholds`
(a :class:`ThresholdEstimate` of :class:`StructureThreshold` s).

The package, one concept per module: :mod:`~forcectl.metrics.sets` (the
force sets and the result types; the set names ``SET_NAMES`` / ``SetName``),
:mod:`~forcectl.metrics.source` (reading and validating the ticks: the
accepted sources ``MetricsSource``, the ``OperatingColumn`` choice and
``tick_durations``), :mod:`~forcectl.metrics.compute` (one session, a pool of
sessions) and :mod:`~forcectl.metrics.thresholds` (lambda_n from sessions).
Helpers stay importable from those modules.
"""

from __future__ import annotations

from .compute import compute_metrics, pool_metrics
from .sets import SessionMetrics, SetMetrics, StructureMetrics
from .thresholds import StructureThreshold, ThresholdEstimate, derive_thresholds

__all__ = [
    "SessionMetrics",
    "SetMetrics",
    "StructureMetrics",
    "StructureThreshold",
    "ThresholdEstimate",
    "compute_metrics",
    "derive_thresholds",
    "pool_metrics",
]
