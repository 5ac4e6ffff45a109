"""The rare paths' kernels are loaded when the controller engages, and loading them changes nothing."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from forcectl.admittance import AdmittanceSolver, RobotModel
from forcectl.admittance.warmup import warm_fixture_rows, warm_resolve
from forcectl.controller import SituationalAwareController
from forcectl.twin.phantom import temporal_bone_phantom
from forcectl.twin.twin import DigitalTwin

ROOT = Path(__file__).resolve().parents[2]


def _controller() -> tuple[SituationalAwareController, np.ndarray]:
    m = RobotModel.rems()
    q = np.array(m.q_neutral, dtype=np.float64)
    tip, _ = m.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 0.8e-3]) - np.asarray(tip)
    return SituationalAwareController(m, twin=DigitalTwin(temporal_bone_phantom(seed=0), registration=T)), q


def test_warming_changes_neither_the_solver_nor_the_fixtures():
    ctl, q = _controller()
    solver, fixtures = ctl.solver, ctl.fixtures
    assert fixtures is not None
    F_H = np.array([1.0, 0, 0, 0, 0, 0])
    records = fixtures.kernel_state.copy()
    solver.solve(q, F_H, 1.7, 0.002)
    state = solver.kernel_state.copy()
    warm_resolve(solver, q, ctl.dt)
    tip, _ = ctl.model.tool_pose(q)
    warm_fixture_rows(fixtures, ctl.twin.base_to_patient(tip), ctl.model.jacobian(q))
    assert np.array_equal(solver.kernel_state, state) and fixtures.active == () and fixtures.feed is None
    assert np.array_equal(fixtures.kernel_state, records)
    fresh = AdmittanceSolver(ctl.model)
    fresh.solve(q, F_H, 1.7, 0.002)
    assert np.array_equal(solver.kernel_state, fresh.kernel_state)  # the warm start as after the one solve
    assert np.array_equal(solver.solve(q, F_H, 1.7, 0.002), fresh.solve(q, F_H, 1.7, 0.002))


_FRESH_PROCESS = """
import dataclasses, gc
import numpy as np
from numba.core.registry import CPUDispatcher
import test_warmup as tw

ctl, q = tw._controller()
ctl.engage(0.0, q)
counts = lambda: {id(d): (d.py_func.__name__, len(d.overloads)) for d in gc.get_objects() if isinstance(d, CPUDispatcher)}
# the resolve path of a tick whose compiled solve did not solve, with the arguments' kinds of a session's tick
q_ro = q.copy()
q_ro.setflags(write=False)
F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
chk = ctl.safety.check(0.002, q_ro, F_H, F_T, None)
p, _R, J = ctl.model.tip_and_jacobian(q_ro)
ts = ctl.twin.update(p, chk.force_norm, 0.002)
d = np.zeros(len(ts.distances))
d.setflags(write=False)
before = counts()
A, b = ctl.fixtures.rows(dataclasses.replace(ts, distances=d), J, chk.F_T)  # every structure at zero distance
ctl.solver.resolve(chk.q, chk.F_H, 1.0, ctl.dt, dq_lower=chk.dq_lower, dq_upper=chk.dq_upper, J=J, A_ineq=A, b_ineq=b)
after = counts()
print(sorted(after[k] for k in after if k in before and after[k] != before[k]))
"""


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="interpreted: no kernel to load")
def test_engage_loads_the_resolve_paths_kernels():
    """After engage, a tick's resolve with the fixtures' rows compiles or loads no kernel variant (fresh process)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(Path(__file__).parent)]))
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_FRESH_PROCESS)], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.strip().splitlines()[-1] == "[]", proc.stdout


def test_a_solver_of_another_backend_is_not_copied(monkeypatch):
    """Only the compiled tick's solver has a resolve path to load: another backend's solver is left alone."""
    import forcectl.admittance.warmup as warmup

    def refuse(_obj):
        raise AssertionError("warm_resolve copied a solver that does not solve in the compiled tick")

    monkeypatch.setattr(warmup.copy, "deepcopy", refuse)
    m = RobotModel.rems()
    solver = AdmittanceSolver(m, backend="daqp")
    assert not solver.solves_in_kernel
    warm_resolve(solver, np.array(m.q_neutral, dtype=np.float64), 0.002)  # nothing to load, nothing copied
    with pytest.raises(AssertionError, match="copied"):
        warm_resolve(AdmittanceSolver(m), np.array(m.q_neutral, dtype=np.float64), 0.002)
