"""The solver's named state: its sections, copies and pickles that continue exactly, reset."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from admittance_problems import DT, model

from forcectl.admittance import AdmittanceSolver
from forcectl.admittance.solver_state import SOLVER_DTYPE, solver_sections, state_size

_sections = getattr(solver_sections, "py_func", solver_sections)


def _ticks(m, n, seed=3):
    rng = np.random.default_rng(seed)
    lo, hi = np.array(m.q_lower), np.array(m.q_upper)
    for _ in range(n):
        q = rng.uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo))
        yield q, rng.normal(size=6) * np.array([20.0, 20.0, 20.0, 0.5, 0.5, 0.5])


@pytest.mark.parametrize("robot", ["rems", "panda"])
def test_sections_name_the_constants(robot):
    """The state holds the joint limits, weights, gains and damping under their names."""
    m = model(robot)
    s = AdmittanceSolver(m)
    assert s.kernel_state.dtype == np.uint8 and s.kernel_state.size == state_size(m.nv)
    rec, q_upper, q_lower, velocity, q_index, H, f, lower, upper, warm = _sections(s.kernel_state)
    assert rec.dtype == SOLVER_DTYPE and int(rec[0]["nv"]) == m.nv
    lim = m.limits
    np.testing.assert_array_equal(q_upper, lim.q_upper)
    np.testing.assert_array_equal(q_lower, lim.q_lower)
    np.testing.assert_array_equal(velocity, lim.velocity)
    np.testing.assert_array_equal(q_index, lim.q_index)
    np.testing.assert_array_equal(rec[0]["w2"], s.params.weight_diagonal**2)
    np.testing.assert_array_equal(rec[0]["neg_gain"], -s.params.gain_matrix_diagonal)
    assert rec[0]["damping"] == s.params.damping
    assert H.shape == (m.nv, m.nv) and warm.shape == (2, m.nv)
    q, F = next(_ticks(m, 1))
    Hq, fq, lq, uq = s.qp(q, F, 1.0, DT)  # the built QP is what the sections hold
    np.testing.assert_array_equal(H, Hq)
    np.testing.assert_array_equal(f, fq)
    np.testing.assert_array_equal(lower, lq)
    np.testing.assert_array_equal(upper, uq)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_copy_halfway_continues_exactly_and_independently(how):
    """A copy made mid-sequence gives the original's dq tick for tick; solving one leaves the other unchanged."""
    m = model("rems")
    s = AdmittanceSolver(m)
    ticks = list(_ticks(m, 40))
    for q, F in ticks[:20]:
        s.solve(q, F, 1.7, DT)
    c = copy.deepcopy(s) if how == "deepcopy" else pickle.loads(pickle.dumps(s))
    assert not np.shares_memory(c.kernel_state, s.kernel_state)
    ref = AdmittanceSolver(m)  # the same sequence on a third solver, to check the copy's own warm start
    for q, F in ticks[:20]:
        ref.solve(q, F, 1.7, DT)
    for q, F in ticks[20:30]:  # only the original moves on
        s.solve(q, F, 1.7, DT)
    for q, F in ticks[20:30]:
        np.testing.assert_array_equal(c.solve(q, F, 1.7, DT), ref.solve(q, F, 1.7, DT))
    for q, F in ticks[30:]:
        np.testing.assert_array_equal(c.solve(q, F, 1.7, DT), s.solve(q, F, 1.7, DT))


def test_reset_clears_the_warm_start_and_keeps_the_answer():
    """reset() empties the fused warm start; the next solve is the same dq (exact solver), started cold."""
    m = model("rems")
    s = AdmittanceSolver(m)
    q, F = next(_ticks(m, 1))
    dq = s.solve(q, F, 1.7, DT)
    warm = _sections(s.kernel_state)[9]
    np.testing.assert_array_equal(warm[1], dq)
    s.reset()
    np.testing.assert_array_equal(warm, 0.0)
    np.testing.assert_allclose(s.solve(q, F, 1.7, DT), dq, atol=1e-15)
