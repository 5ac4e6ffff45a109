"""Benchmarks of the experiment pipeline: metrics of a 60 s session, against a per-tick loop baseline.

Run with ``python -m pytest benchmarks/test_bench_study.py --benchmark-enable -q``.
With benchmarks disabled (the default) each test runs once as a plain test and
still checks that both implementations agree.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from forcectl.config import StructureTable
from forcectl.metrics import compute_metrics

TABLE = StructureTable.default()
N_TICKS = 30_000  # 60 s at the 500 Hz control rate


@pytest.fixture(scope="module")
def session() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    names = np.array(list(TABLE.names) + [""] * 3, dtype=object)
    blocks = rng.choice(names, N_TICKS // 500)
    ops = np.repeat(blocks, 500)
    t = np.arange(N_TICKS) * 0.002 + rng.uniform(0, 1e-4, N_TICKS)
    t.sort()
    return pd.DataFrame(
        {
            "t": t,
            "force_norm": np.abs(rng.normal(1.0, 0.5, N_TICKS)),
            "operating": ops,
            "drill_on": rng.random(N_TICKS) > 0.05,
        }
    )


def naive_time_above_limit(df: pd.DataFrame, table: StructureTable) -> dict[str, float]:
    """The definition tick by tick, in plain Python (the baseline)."""
    t = df["t"].tolist()
    f = df["force_norm"].tolist()
    ops = df["operating"].tolist()
    drill = df["drill_on"].tolist()
    out = {}
    for s in table:
        limit = s.force_threshold + table.safety_margin
        total = above = 0.0
        for i in range(len(t)):
            dt = t[i + 1] - t[i] if i + 1 < len(t) else t[i] - t[i - 1]
            if ops[i] == s.name and drill[i]:
                total += dt
                if f[i] > limit:
                    above += dt
        out[s.name] = above / total if total > 0 else math.nan
    return out


def test_bench_metrics_vectorised(benchmark, session):
    m = benchmark(compute_metrics, session, TABLE)
    ref = naive_time_above_limit(session, TABLE)
    for name in TABLE.names:
        assert m[name].time_above_limit == pytest.approx(ref[name], rel=1e-9, nan_ok=True)


def test_bench_metrics_naive_loop(benchmark, session):
    ref = benchmark(naive_time_above_limit, session, TABLE)
    assert set(ref) == set(TABLE.names)
