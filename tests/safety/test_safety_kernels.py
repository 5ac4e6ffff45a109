"""The safety layer's compiled kernels against straightforward NumPy / Python references.

The behaviour of the classes is covered by the other safety tests (they run the
same kernels); here: the arithmetic against independent references, the
supervisor fed float64 arrays and a samples dict against lists and a list of
samples, the ring buffer, copies and pickles, and the uncompiled run.
"""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from forcectl.hal import WrenchSample
from forcectl.hal.base import STATUS_GAUGE_ERROR
from forcectl.safety import CommandLimiter, SafetyParams, SafetySupervisor
from forcectl.safety._numeric import hypot3

DT = 0.002
V = np.array([0.02, 0.02, 0.02, 0.25, 0.25])
LO = np.array([-0.05, -0.05, -0.05, -0.5236, -0.5236])
HI = -LO
J6 = np.array(
    [
        [1.0, 0, 0, 0, -0.15],
        [0, 1.0, 0, 0.15, 0],
        [0, 0, 1.0, 0, 0],
        [0, 0, 0, 1.0, 0],
        [0, 0, 0, 0, 1.0],
        [0, 0, 0, 0, 0],
    ]
)
ROOT = Path(__file__).resolve().parents[2]


def test_hypot3_is_math_hypot_bit_for_bit():
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 50.0, 1e-200, 1e200, 1e-310):
        for a, b, c in (rng.normal(0, 1, (3000, 3)) * scale * rng.uniform(0, 2, (3000, 3)) ** 3).tolist():
            assert hypot3(a, b, c) == math.hypot(a, b, c)
    for a, b, c in [(0.0, 0.0, 0.0), (-0.0, 3.0, -4.0), (math.inf, 1.0, math.nan), (math.nan, 1.0, 2.0)]:
        h, ref = hypot3(a, b, c), math.hypot(a, b, c)
        assert h == ref or (math.isnan(h) and math.isnan(ref))


def _limiter(**kw):
    return CommandLimiter(SafetyParams(**kw).resolve(V, LO, HI, DT))


def _reference_windows(lim, q, prev):
    """The window formulas of the limiter's module docstring, in NumPy."""
    L = lim.limits
    d_up = np.maximum(L.q_upper - q, 0.0)
    d_lo = np.maximum(q - L.q_lower, 0.0)
    hi_h = np.minimum(L.velocity, np.minimum(np.sqrt(2 * L.braking * d_up), d_up / DT))
    lo_h = -np.minimum(L.velocity, np.minimum(np.sqrt(2 * L.braking * d_lo), d_lo / DT))
    a = L.acceleration * DT
    lo = np.maximum(lo_h, np.minimum(prev - a, hi_h))
    hi = np.minimum(hi_h, np.maximum(prev + a, lo_h))
    disjoint = bool(np.any(hi_h < prev - a) or np.any(lo_h > prev + a))
    return lo_h, hi_h, lo, hi, disjoint


@pytest.mark.parametrize("where", ["free", "near", "beyond"])
def test_windows_match_the_numpy_formulas(where):
    lim = _limiter()
    rng = np.random.default_rng({"free": 1, "near": 2, "beyond": 3}[where])
    for _ in range(300):
        if where == "free":
            q = rng.uniform(LO * 0.5, HI * 0.5)
        elif where == "near":
            q = HI - rng.uniform(0, 2e-3, 5) if rng.random() < 0.5 else LO + rng.uniform(0, 2e-3, 5)
        else:
            q = HI + rng.uniform(0, 1e-2, 5)
        prev = rng.uniform(-V, V)
        lo_h, hi_h, lo, hi, disjoint = _reference_windows(lim, q, prev)
        got_h = lim.hard_window(q)
        # outside the braking zone the window is exactly +-v (the kernel skips the square roots there)
        np.testing.assert_allclose(got_h[0], lo_h, rtol=1e-15, atol=0)
        np.testing.assert_allclose(got_h[1], hi_h, rtol=1e-15, atol=0)
        glo, ghi, gdis = lim.window_info(q, prev)
        np.testing.assert_allclose(glo, lo, rtol=1e-15, atol=1e-18)
        np.testing.assert_allclose(ghi, hi, rtol=1e-15, atol=1e-18)
        assert gdis == (disjoint and where != "free")


def _reference_limit(lim, dq_des, lo, hi, J_lin, c):
    """The limiter's tool-tip cap (module docstring) in NumPy: (dq, cartesian_scaled, relaxed_by_cap)."""
    x = np.minimum(np.maximum(dq_des, lo), hi)
    v = J_lin @ x
    if v @ v <= c * c:
        return x, False, False
    anchor = np.minimum(np.maximum(0.0, lo), hi)
    va = J_lin @ anchor
    if va @ va <= c * c:
        w = v - va
        a2, b, cc = w @ w, va @ w, va @ va - c * c
        s = (-b + np.sqrt(max(b * b - a2 * cc, 0.0))) / a2 if a2 > 0 else 0.0
        return anchor + min(max(s, 0.0), 1.0) * (1 - 1e-12) * (x - anchor), True, False
    return anchor * (c / np.sqrt(va @ va) * (1 - 1e-12)), True, True


def test_limit_matches_the_numpy_reference():
    lim = _limiter()
    rng = np.random.default_rng(4)
    n_capped = 0
    for _ in range(2000):
        q = rng.uniform(LO, HI) if rng.random() < 0.7 else HI - rng.uniform(0, 1e-3, 5)
        prev = rng.uniform(-V, V) * rng.choice([0.1, 1.0])
        dq = rng.uniform(-V, V) * rng.choice([0.5, 1.0, 3.0])
        J_lin = J6[:3] * rng.choice([0.5, 1.0, 3.0])
        lo, hi, disjoint = lim.window_info(q, prev)
        want, capped, relaxed_by_cap = _reference_limit(lim, dq, lo, hi, J_lin, 0.05)
        got, rep = lim.limit(dq, q, prev, J_lin)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-17)
        clipped = not np.array_equal(np.minimum(np.maximum(dq, lo), hi), dq)
        assert rep.cartesian_scaled == capped
        assert rep.acceleration_relaxed == (disjoint or relaxed_by_cap)
        assert rep.clipped == clipped
        n_capped += capped
        if not (clipped or capped or disjoint):
            assert np.array_equal(got, dq) and rep.unchanged  # pass-through, bit for bit
    assert n_capped > 100


def test_one_kernel_call_windows_agree_with_the_public_limiter():
    """finish_tick limits with the window check_tick left in the tick record: same as CommandLimiter.limit."""
    p = SafetyParams()
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p, n_structures=None)
    lim = CommandLimiter(p.resolve(V, LO, HI, DT))
    rng = np.random.default_rng(5)
    q = np.zeros(5)
    sup.engage(0.0, q)
    prev = np.zeros(5)
    for k in range(1, 400):
        dq_des = rng.uniform(-V, V) * 2
        chk = sup.check(k * DT, q, np.zeros(6), np.zeros(3))
        out = sup.finish(dq_des, J6, sigma=1.0)
        want, rep = lim.limit(dq_des, chk.q, prev, J6[:3])
        assert np.array_equal(out.dq, want) and out.limits == rep
        prev = out.dq
        q = np.clip(q + out.dq * DT, LO, HI)


def test_the_ring_buffer_never_shows_the_tick_being_written():
    p = SafetyParams(history_length=3, require_tare=False)
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p)
    sup.engage(0.0, np.zeros(5))
    for k in range(1, 8):
        sup.check(k * DT, np.full(5, 1e-3 * k), np.zeros(6), np.zeros(3))
        sup.finish(np.zeros(5), J6)
    assert [r.t for r in sup.history] == pytest.approx([5 * DT, 6 * DT, 7 * DT])
    q_bad = np.full(5, 0.01)
    q_bad[2] = math.nan
    chk = sup.check(8 * DT, q_bad, np.zeros(6), np.zeros(3))
    f = chk.fault
    assert f is not None and f.signal == "q"
    # at the trip: the three finished ticks, untouched by the row of the tick being checked
    assert [r.t for r in f.history] == pytest.approx([5 * DT, 6 * DT, 7 * DT])
    np.testing.assert_array_equal(f.history[0].q, np.full(5, 5e-3))
    out = sup.finish(None, J6)
    assert out.fault is f
    # after the tick: it ends the history, with the bad q not recorded (None) and the stop's event
    assert [r.t for r in f.history] == pytest.approx([6 * DT, 7 * DT, 8 * DT])
    assert f.history[-1].q is None and f.history[-1].stopped and "q[2]" in f.history[-1].event
    assert f.history[0].event == "" and f.history[0].dq_des is not None and not f.history[0].stopped


def _drive(sup, fast, seed):
    """Random ticks with faults; fast: float64 arrays and a samples dict, else lists and a list of samples."""
    rng = np.random.default_rng(seed)
    sup.mark_tared("wrist")
    sup.mark_tared("drill")
    sup.engage(0.0, np.zeros(5))
    q = np.zeros(5)
    seq = {"wrist": 0, "drill": 0}
    out_log = []
    for k in range(1, 1500):
        t = k * DT
        fh = np.array([2.0, -1.0, 0.5, 0.0, 0.0, 0.0]) + rng.normal(0, 0.3, 6)
        ft = np.array([0.0, 0.0, 0.4]) + rng.normal(0, 0.05, 3)
        samples = []
        for name in ("wrist", "drill"):
            if k % 5 in (0, 3) and not (400 < k < 412 and name == "drill"):  # a stale burst of the drill
                seq[name] += 1
            w = np.r_[fh] if name == "wrist" else np.r_[ft, 0, 0, 0]
            if k in (700, 701) and name == "wrist":
                w = w.copy()
                w[4] = math.inf
            status = STATUS_GAUGE_ERROR if k == 1100 and name == "drill" else 0
            samples.append(WrenchSample(name, t - 1e-3, seq[name], w, "tip", status))
        if 900 <= k < 910:
            ft = ft * 200  # beyond the plausible range (debounced)
        if fast:
            chk = sup.check(t, q.copy(), fh, ft, samples={s.sensor: s for s in samples})
        else:
            chk = sup.check(t, q.tolist(), fh.tolist(), ft.tolist(), samples=samples)
        dq = 0.004 * np.r_[chk.F_H[:3], 0.0, 0.0] if chk.F_H is not None else np.zeros(5)
        if chk.proceed:
            out = sup.finish(dq if fast else dq.tolist(), J6 if fast else J6.tolist(), sigma=1.0)
        else:
            out = sup.finish(None, J6)
        fault = None if out.fault is None else (out.fault.signal, out.fault.reason, out.fault.element, out.fault.t)
        out_log.append((chk.proceed, chk.hold, chk.reason, out.dq.tolist(), out.stopped, out.report, fault))
        q = q + out.dq * DT
        if sup.state == "fault" and k % 50 == 0:
            try:
                sup.reset()
            except Exception:
                pass
    counts = [sup.counts(n) for n in ("wrist", "drill")]
    hist = [(r.t, r.event, r.stopped, None if r.q is None else r.q.tolist()) for r in sup.history]
    return out_log, counts, hist


def _supervisor(history_length=50):
    p = SafetyParams(history_length=history_length)
    return SafetySupervisor(
        p.resolve(V, LO, HI, DT),
        p,
        sensors=("wrist", "drill"),
        calibrated_ranges={"drill": (10, 10, 10, 0.5, 0.5, 0.5)},
    )


def test_arrays_and_a_samples_dict_agree_with_lists_and_a_list_of_samples():
    fast = _drive(_supervisor(), True, 6)
    general = _drive(_supervisor(), False, 6)
    assert fast == general
    log = fast[0]
    assert any(r[1] for r in log)  # the stale burst held
    assert {r[6][0] for r in log if r[6] is not None} >= {"wrist", "drill", "F_T"}
    assert sum(1 for r in log if r[0]) > 1000  # mostly proceeding


_NO_JIT_SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
from test_safety_kernels import _drive, _supervisor
log, counts, hist = _drive(_supervisor(7), True, 8)
print(json.dumps([log, [list(c.__dict__.values()) for c in counts], hist]))
"""


def test_uncompiled_kernels_give_the_same_results():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    code = _NO_JIT_SCRIPT.format(tests=str(Path(__file__).parent))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    log, counts, hist = _drive(_supervisor(7), True, 8)
    want = json.loads(json.dumps([log, [list(c.__dict__.values()) for c in counts], hist]))
    assert json.loads(proc.stdout) == want


def test_commands_handed_out_stay_as_they_were_and_read_only():
    """finish() hands out rows of preallocated blocks: each tick's command is its own, unchanged later."""
    p = SafetyParams()
    sup = SafetySupervisor(p.resolve(V, LO, HI, DT), p)
    sup.engage(0.0, np.zeros(5))
    rng = np.random.default_rng(9)
    kept, copies = [], []
    for k in range(1, 1300):  # more than two blocks
        sup.check(k * DT, np.zeros(5), np.zeros(6), np.zeros(3))
        out = sup.finish(rng.uniform(-V, V) * 0.01, J6, sigma=1.0)
        assert not out.dq.flags.writeable
        kept.append(out.dq)
        copies.append(out.dq.copy())
    for a, b in zip(kept, copies, strict=True):
        assert np.array_equal(a, b)
    assert not any(np.shares_memory(a, b) for a, b in zip(kept, kept[1:], strict=False))
    with pytest.raises(ValueError):
        kept[0][0] = 1.0


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_supervisor_continues_like_the_original_and_independently(how):
    import copy
    import pickle

    a = _supervisor()
    rng = np.random.default_rng(10)
    a.mark_tared("wrist")
    a.mark_tared("drill")
    a.engage(0.0, np.zeros(5))

    def tick(sup, k, fh):
        s = {
            n: WrenchSample(n, k * DT - 1e-3, k // 3, np.r_[fh] if n == "wrist" else np.zeros(6), "tip")
            for n in ("wrist", "drill")
        }
        chk = sup.check(k * DT, np.zeros(5) + 1e-4 * (k % 7), fh, np.zeros(3), samples=s)
        out = sup.finish(0.004 * np.r_[fh[:3], 0, 0], J6, sigma=1.0) if chk.proceed else sup.finish(None, J6)
        return out.dq.tolist(), out.stopped, out.report, chk.hold

    for k in range(1, 300):
        tick(a, k, rng.normal(0, 2, 6))
    assert a.state == "engaged"
    b = copy.deepcopy(a) if how == "deepcopy" else pickle.loads(pickle.dumps(a))
    for k in range(300, 900):
        fh = rng.normal(0, 2, 6)
        assert tick(a, k, fh) == tick(b, k, fh)
    assert [r.t for r in a.history] == [r.t for r in b.history]
    assert a.counts("wrist") == b.counts("wrist") and a.sample_age("drill") == b.sample_age("drill")
    # independent: a fault in one leaves the other running
    a.trip("test", "injected")
    assert a.state == "fault" and b.state == "engaged"
    assert not tick(b, 900, np.zeros(6))[1]
