"""The QP kernels split into named steps against the single-body kernels they replaced, in one run.

``box_qp_kernel`` (the admittance QP on the joint box) and ``rows_qp_kernel``
(the same with the virtual fixtures' rows, whose dual iterations were one
106-line function) were split into small compiled steps so that no function
of the library is longer than 80 lines. The baseline is the same module at
``BASELINE`` (the commit before the split), loaded from git into this process;
both first give bit-identical solutions and objective values on every problem,
then each solves the same problems, alternated in one pytest-benchmark run::

    python -m pytest benchmarks/test_bench_layout.py --benchmark-enable -q
"""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forcectl.admittance import _qp, _rows

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "5e5d02e"
N_PROBLEMS = 200


def _baseline(module: str) -> Any:
    """``forcectl.admittance.<module>`` as it was at :data:`BASELINE` (skips when git or the commit is missing)."""
    name = f"forcectl.admittance._baseline{module}"
    if name in sys.modules:
        return sys.modules[name]
    try:
        src = subprocess.run(
            ["git", "show", f"{BASELINE}:forcectl/admittance/{module}.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"baseline {BASELINE} not available ({exc})")
    mod = types.ModuleType(name)
    mod.__package__ = "forcectl.admittance"
    sys.modules[name] = mod
    exec(compile(src, f"{BASELINE}:forcectl/admittance/{module}.py", "exec"), mod.__dict__)
    return mod


def _problems(n_rows: int) -> list[tuple[np.ndarray, ...]]:
    """Seeded 5-variable QPs like the admittance's: H = J'J + damping, a box that binds, ``n_rows`` rows."""
    rng = np.random.default_rng(7)
    out = []
    for _ in range(N_PROBLEMS):
        J = rng.standard_normal((6, 5))
        H = J.T @ J + 1e-6 * np.eye(5)
        f = rng.standard_normal(5) * 2.0
        hi = rng.uniform(0.05, 1.0, 5)
        lo = -rng.uniform(0.05, 1.0, 5)
        A = rng.standard_normal((n_rows, 5))
        b = -rng.uniform(0.0, 0.5, n_rows)
        out.append((H, f, lo, hi, A, b))
    return out


def _box(kernel: Any, problems: list[tuple[np.ndarray, ...]]) -> list[tuple[int, float, np.ndarray]]:
    state = np.zeros((2, 5))
    res = []
    for H, f, lo, hi, _A, _b in problems:
        x = np.empty(5)
        code, fval = kernel(H, f, lo, hi, x, state)
        res.append((code, fval, x))
    return res


def _rows_qp(kernel: Any, problems: list[tuple[np.ndarray, ...]]) -> list[tuple[int, float, np.ndarray]]:
    res = []
    for H, f, lo, hi, A, b in problems:
        x = np.empty(5)
        code, fval = kernel(H, f, lo, hi, A, b, x)
        res.append((code, fval, x))
    return res


def _same(a: list[tuple[int, float, np.ndarray]], b: list[tuple[int, float, np.ndarray]]) -> None:
    for (ca, fa, xa), (cb, fb, xb) in zip(a, b, strict=True):
        assert ca == cb
        np.testing.assert_array_equal(xa, xb)
        assert fa == fb or (fa != fa and fb != fb)


@pytest.mark.parametrize("version", ["single-body", "split"])
@pytest.mark.benchmark(group="box-qp")
def test_box_qp_split_vs_single_body(benchmark, version):
    """200 box QPs (warm-started in sequence) per round; the split kernel gives the same bits."""
    problems = _problems(0)
    kernel = _baseline("_qp").box_qp_kernel if version == "single-body" else _qp.box_qp_kernel
    _same(_box(kernel, problems), _box(_qp.box_qp_kernel if version == "single-body" else kernel, problems))
    assert sum(code == 0 for code, _, _ in _box(kernel, problems)) == N_PROBLEMS
    benchmark.pedantic(_box, args=(kernel, problems), rounds=30 if benchmark.enabled else 1, warmup_rounds=1)


@pytest.mark.parametrize("version", ["single-body", "split"])
@pytest.mark.benchmark(group="rows-qp")
def test_rows_qp_split_vs_single_body(benchmark, version):
    """200 QPs with the box and 2 rows per round (the fixtures' case); the split kernel gives the same bits."""
    problems = _problems(2)
    base = _baseline("_rows").rows_qp_kernel
    kernel = base if version == "single-body" else _rows.rows_qp_kernel
    _same(_rows_qp(base, problems), _rows_qp(_rows.rows_qp_kernel, problems))
    codes = [code for code, _, _ in _rows_qp(kernel, problems)]
    assert codes.count(_rows.ROWS_OK) >= N_PROBLEMS // 2, codes
    benchmark.pedantic(_rows_qp, args=(kernel, problems), rounds=30 if benchmark.enabled else 1, warmup_rounds=1)


def test_alternated_per_solve_times(request):
    """Both versions alternated round by round (so both see the same machine load); prints us per solve."""
    import time

    enabled = request.config.getoption("benchmark_enable", False)
    box_base, rows_base = _baseline("_qp").box_qp_kernel, _baseline("_rows").rows_qp_kernel
    p0, p2 = _problems(0), _problems(2)
    cases = {
        "box single-body": (_box, box_base, p0),
        "box split": (_box, _qp.box_qp_kernel, p0),
        "rows single-body": (_rows_qp, rows_base, p2),
        "rows split": (_rows_qp, _rows.rows_qp_kernel, p2),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for fn, kernel, problems in cases.values():
        fn(kernel, problems)  # compiled or loaded
    for _ in range(60 if enabled else 2):
        for name, (fn, kernel, problems) in cases.items():
            t0 = time.perf_counter()
            fn(kernel, problems)
            times[name].append((time.perf_counter() - t0) / len(problems) * 1e6)
    print("\nper solve, alternated rounds [us]: min | median")
    for name, v in times.items():
        print(f"  {name:18s} {min(v):6.2f} | {float(np.median(v)):6.2f}")
    assert all(np.isfinite(v).all() for v in times.values())
