"""The check split around its compiled call (``tick_kernel_args``, ``check_tick``, ``checked``) equals ``check``.

The controller's whole tick (``forcectl.tick_kernel.checked_tick``) runs the check's kernel
itself between the supervisor's two Python parts; every tick must give the same
:class:`TickCheck`, outcome and latched fault as :meth:`SafetySupervisor.check`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.hal.base import STATUS_GAUGE_ERROR
from forcectl.safety.command import finish_tick
from forcectl.safety.tick import CheckFlag, check_tick, proceeds_unreported
from tests.safety.test_safety_supervisor import F_H, F_T, J6, PINV, G, Loop, make


class SplitLoop(Loop):
    """:class:`Loop` whose check is the compiled caller's: the two Python parts around ``check_tick``."""

    def tick(self, F_H=F_H, F_T=F_T, q=None, distances=None, J=J6, samples=None, sigma=1.7, **skw):
        assert distances is None  # the split check takes no distances
        s = self.samples(**skw) if samples is None else samples
        args = self.sup.tick_kernel_args(self.t, self.q if q is None else q, F_H, F_T, samples=s)
        if args is None:  # not arrays of their shapes: the check reports them
            chk = self.sup.check(self.t, self.q if q is None else q, F_H, F_T, None, samples=s)
        else:
            check, _finish, go_on = args
            code, force_norm = check_tick(*check)
            self.unreported.append(go_on and proceeds_unreported(code))
            chk = self.sup.checked(code, force_norm)
        if chk.proceed:
            out = self.sup.finish(PINV @ (sigma * G * chk.F_H), J, sigma=sigma)
        else:
            out = self.sup.finish(None, J)
        self.q = self.q + out.dq * DT
        self.k += 1
        return chk, out


DT = 0.002


def _same_check(a, b) -> None:
    for f in a._fields:
        x, y = getattr(a, f), getattr(b, f)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert x is not None and y is not None and np.array_equal(x, y), f
        elif f == "fault":
            assert (x is None) == (y is None) and (x is None or (x.signal, x.reason) == (y.signal, y.reason)), f
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), f
        else:
            assert x == y, (f, x, y)


def _script():
    """(keyword arguments of one tick) for normal ticks, stale data, a status error, NaN, a wrong shape."""
    out = [{} for _ in range(20)]
    out += [{"fresh": False} for _ in range(8)]  # stale: hold, then fresh again
    out += [{} for _ in range(5)]
    out += [{"F_T": np.array([np.nan, 0.0, 0.0])}]  # a latched fault
    out += [{} for _ in range(3)]
    return out


def test_split_check_equals_check_tick_for_tick():
    plain, split = Loop(make()), SplitLoop(make())
    split.unreported = []
    for k, kw in enumerate(_script()):
        a, oa = plain.tick(distances=None, **kw)
        b, ob = split.tick(distances=None, **kw)
        _same_check(a, b)
        assert np.array_equal(oa.dq, ob.dq) and oa.report == ob.report and oa.hold == ob.hold, k
    assert plain.sup.fault is not None and split.sup.fault is not None
    assert plain.sup.fault.signal == split.sup.fault.signal == "F_T"
    assert plain.sup.latch.ring.tobytes() == split.sup.latch.ring.tobytes()  # NaN rows too
    assert True in split.unreported and False in split.unreported  # both paths taken


def test_a_status_error_and_a_wrong_shape_take_the_reporting_path():
    plain, split = Loop(make()), SplitLoop(make())
    split.unreported = []
    for loop in (plain, split):
        for _ in range(5):
            loop.tick(distances=None)
    a, _ = plain.tick(distances=None, status={"wrist": STATUS_GAUGE_ERROR})
    b, _ = split.tick(distances=None, status={"wrist": STATUS_GAUGE_ERROR})
    _same_check(a, b)
    assert not b.proceed and split.unreported[-1] is False
    assert split.sup.tick_kernel_args(split.t, np.zeros(4), F_H, F_T) is None  # q of the wrong shape: check()


def test_checked_needs_tick_kernel_args_first():
    sup = make()
    with pytest.raises(ConfigError, match="tick_kernel_args"):
        sup.checked(0, 0.0)
    args = sup.tick_kernel_args(0.0, np.zeros(5), F_H, F_T)
    assert args is not None
    sup.checked(*check_tick(*args[0]))
    with pytest.raises(ConfigError, match="tick_kernel_args"):  # once per tick
        sup.checked(0, 0.0)


class DoneLoop(SplitLoop):
    """:class:`SplitLoop` whose common ticks are limited in the caller too, then ``finished_tick``."""

    def tick(self, F_H=F_H, F_T=F_T, q=None, distances=None, J=J6, samples=None, sigma=1.7, **skw):
        assert distances is None and q is None
        s = self.samples(**skw) if samples is None else samples
        args = self.sup.tick_kernel_args(self.t, self.q, F_H, F_T, samples=s)
        assert args is not None
        check, (ring, head), go_on = args
        code, force_norm = check_tick(*check)
        if not (go_on and proceeds_unreported(code)):
            chk = self.sup.checked(code, force_norm)  # the reporting path, as the split loop's
            out = (
                self.sup.finish(PINV @ (sigma * G * chk.F_H), J, sigma=sigma)
                if chk.proceed
                else self.sup.finish(None, J)
            )
            self.q = self.q + out.dq * DT
            self.k += 1
            return (chk.t, out.dq, out.report), False
        dq = np.empty(5)
        flags = finish_tick(PINV @ (sigma * G * F_H), J, dq, check[3], ring, head, sigma)
        assert flags >= 0
        t, report = self.sup.finished_tick(code, dq, flags)
        assert not dq.flags.writeable
        self.q = self.q + dq * DT
        self.k += 1
        return (t, dq, report), True


def test_finished_tick_equals_checked_then_finished():
    plain, done = Loop(make()), DoneLoop(make())
    fused = []
    for k, kw in enumerate(_script()):
        a, oa = plain.tick(distances=None, **kw)
        (t, dq, report), was_done = done.tick(**kw)
        fused.append(was_done)
        assert t == a.t and np.array_equal(oa.dq, dq) and oa.report == report, k
        if was_done:
            assert a.proceed and not oa.stopped and oa.drill_enabled and oa.fault is None, k
    assert True in fused and False in fused  # both paths taken
    assert plain.sup.fault is not None and done.sup.fault is not None
    assert plain.sup.fault.signal == done.sup.fault.signal == "F_T"
    assert plain.sup.latch.ring.tobytes() == done.sup.latch.ring.tobytes()
    assert plain.sup.latch.head == done.sup.latch.head


def test_finished_tick_refuses_any_other_tick_and_changes_nothing():
    sup = make()
    with pytest.raises(ConfigError, match="finished_tick"):  # no tick_kernel_args before it
        sup.finished_tick(int(CheckFlag.WINDOW), np.zeros(5), 0)
    Loop(sup)  # engaged
    args = sup.tick_kernel_args(0.002, np.zeros(5), F_H, np.array([np.nan, 0.0, 0.0]))
    assert args is not None
    code, force_norm = check_tick(*args[0])
    assert not proceeds_unreported(code)
    head = sup.latch.head
    with pytest.raises(ConfigError, match="finished_tick"):  # a tick with something to report
        sup.finished_tick(code, np.zeros(5), 0)
    assert sup.latch.head == head
    chk = sup.checked(code, force_norm)  # the tick is still pending: its check goes on as usual
    assert not chk.proceed and sup.fault is not None and sup.fault.signal == "F_T"
