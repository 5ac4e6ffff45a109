"""Admittance solve with up to 3 virtual-fixture rows on the REMS: boxqp (box + rows) vs today's box solve vs DAQP/OSQP.

Every variant solves the same 64 seeded ticks (random q in the middle 80 % of
each range, hand forces up to ~30 N, Jacobian precomputed), each with 1-3
fixture rows ``n^T J_p dq >= -k (d - d_safe)`` (random unit normals, d in
[0.3, 1.5] mm, k = 10 /s, d_safe = 0.3 mm; 33 of the 64 ticks have a binding row):

* ``box-only``        today's solve (boxqp, the rows ignored): the baseline
* ``boxqp-rows``      the default backend with the rows (compiled dual active set)
* ``daqp-rows``       persistent DAQP workspace with the rows as general constraints
* ``osqp-rows``       persistent OSQP workspace + exact refinement

Before timing, each variant's dq is checked on all 64 ticks against the
boxqp result (1e-9 for DAQP, 1e-6 for OSQP) and its KKT residual (NNLS
multipliers on the active set) recorded in ``extra_info``.

The fixtures' cost in the controller tick (group ``controller tick with the
twin, fixtures``): ``SituationalAwareController.step`` on the phantom's twin with
the burr 0.8 mm from the tegmen, the hand pushing towards it and |F_T| = 0.9 N,
so the tegmen's distance row and its feed row are both in the QP (``on``),
against the same tick with ``fixtures=False`` (``off``).

Run: ``python -m pytest benchmarks/test_bench_fixtures.py --benchmark-enable -q``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import nnls

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.sim.plan import DrillingPlan
from forcectl.twin import DigitalTwin
from forcectl.twin.phantom import temporal_bone_phantom

DT = 0.002
SIGMA = 1.7
N_TICKS = 64
VARIANTS = ("box-only", "boxqp-rows", "daqp-rows", "osqp-rows")
AGREE = {"boxqp-rows": 0.0, "daqp-rows": 1e-9, "osqp-rows": 1e-6}


def ticks(model: RobotModel, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    rng = np.random.default_rng(seed)
    lo, hi = np.array(model.q_lower), np.array(model.q_upper)
    out = []
    for k in range(N_TICKS):
        q = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
        F = rng.normal(size=6) * np.array([10.0, 10.0, 10.0, 0.3, 0.3, 0.3])
        J = model.jacobian(q)
        m = 1 + k % 3
        N = rng.normal(size=(m, 3))
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        d = rng.uniform(0.3e-3, 1.5e-3, m)
        out.append((q, F, J, N @ J[:3], -10.0 * (d - 0.3e-3)))
    return out


def kkt_residual(H, f, lo, hi, A, b, x):
    n = f.size
    C = [np.eye(n)[j] for j in range(n)] + [-np.eye(n)[j] for j in range(n)] + list(A)
    d = np.concatenate([lo, -hi, b])
    C = np.array(C)
    act = C @ x - d <= 1e-9 * (1 + np.abs(d))
    g = H @ x + f
    res = nnls(C[act].T, g)[1] if act.any() else float(np.linalg.norm(g))
    return max(res, float(np.max(np.maximum(d - C @ x, 0.0))))


@pytest.fixture(scope="module")
def rems():
    return RobotModel.rems()


@pytest.mark.parametrize("variant", VARIANTS)
def test_bench_fixture_solve(benchmark, rems, variant):
    data = ticks(rems)
    backend = "boxqp" if variant.startswith("box") else variant.split("-")[0]
    solver = AdmittanceSolver(rems, backend=backend)
    ref = AdmittanceSolver(rems)
    worst_diff = worst_kkt = 0.0
    rows_on = variant != "box-only"
    for q, F, J, A, b in data:
        if not rows_on:
            continue
        r = solver.solve_result(q, F, SIGMA, DT, J=J, A_ineq=A, b_ineq=b)
        expected = ref.solve(q, F, SIGMA, DT, J=J, A_ineq=A, b_ineq=b)
        worst_diff = max(worst_diff, float(np.max(np.abs(r.dq - expected))))
        H, f, lo, hi = solver.qp(q, F, SIGMA, DT, J=J)
        worst_kkt = max(worst_kkt, kkt_residual(H, f, lo, hi, A, r.b_ineq, r.dq))
        assert r.satisfies_bounds(0.0)
    if rows_on:
        assert worst_diff <= AGREE[variant], f"{variant} differs from boxqp by {worst_diff:.3g}"
    benchmark.group = "fixture solve rems"
    benchmark.extra_info["max_abs_diff_vs_boxqp"] = worst_diff
    benchmark.extra_info["max_kkt_residual"] = worst_kkt
    cycle = itertools.cycle(data)
    if rows_on:

        def tick() -> np.ndarray:
            q, F, J, A, b = next(cycle)
            return solver.solve(q, F, SIGMA, DT, J=J, A_ineq=A, b_ineq=b)

    else:

        def tick() -> np.ndarray:
            q, F, J, _A, _b = next(cycle)
            return solver.solve(q, F, SIGMA, DT, J=J)

    benchmark(tick)


@pytest.fixture(scope="module")
def near_tegmen(rems):
    """The phantom, a registration putting the REMS neutral tip 0.8 mm from the tegmen, and the tegmen's normal."""
    ph = temporal_bone_phantom(seed=0)
    plan = DrillingPlan.from_anatomy(ph, burr_radius=1e-3)
    probe = DigitalTwin(ph, burr_radius=1e-3)
    i = ph.structures.names.index("tegmen")
    region = next(r for r in plan.regions if r.structure == "tegmen")
    d = np.array([probe.fields.distances(w)[i] - 1e-3 for w in region.waypoints])
    target = region.waypoints[int(np.argmin(np.abs(d - 0.8e-3)))]
    p0 = rems.tool_pose(np.array(rems.q_neutral))[0]
    T = np.eye(4)
    T[:3, 3] = target - p0
    _d, n = DigitalTwin(ph, registration=T, burr_radius=1e-3).surface_normal(i, target)
    return ph, T, n


@pytest.mark.parametrize("fixtures", ["off", "on"])
def test_bench_tick_with_fixtures(benchmark, rems, near_tegmen, fixtures):
    ph, T, n = near_tegmen
    twin = DigitalTwin(ph, registration=T, burr_radius=1e-3)
    ctl = SituationalAwareController(rems, twin=twin, dt=DT, fixtures=fixtures == "on")
    q = np.array(rems.q_neutral, dtype=np.float64)
    ctl.engage(0.0, q)
    F_H = np.concatenate([-2.0 * n, np.zeros(3)])  # towards the tegmen
    F_T = 0.9 * np.array([0.6, 0.0, 0.8])  # in contact: the tegmen is the operating structure
    t = [0.0]

    def tick():
        t[0] += DT
        return ctl.step(t[0], q, F_H, F_T)

    for _ in range(200):  # load every compiled kernel first
        tick()
    benchmark.group = "controller tick with the twin, fixtures"
    res = benchmark(tick)
    assert res.fault is None and res.operating == "tegmen"
    if fixtures == "on":
        assert ctl.fixtures is not None and ctl.fixtures.active == ("tegmen",) and ctl.fixtures.feed == "tegmen"
    else:
        assert ctl.fixtures is None
