"""NetFTSensor against the loopback emulator: conversion, sequence accounting and every fault."""

import socket
import threading
import time

import numpy as np
import pytest
from netft_helpers import WAIT_S, Manual, connect, wait_until

from forcectl.errors import ConfigError, SensorFault
from forcectl.hal import WallClock
from forcectl.hal.base import STATUS_GAUGE_ERROR, STATUS_OK, STATUS_SATURATED
from forcectl.hal.netft import NetFTSensor
from forcectl.hal.netft_protocol import NetFTCalibration, pack_record, unpack_request
from forcectl.hal.testing import NetFTEmulator

# real sockets and stall timeouts of 50-100 ms on the wall clock: alone in a parallel run
pytestmark = pytest.mark.serial

W = np.array([1.5, -2.0, 3.25, 0.01, -0.02, 0.03])


@pytest.fixture
def rig():
    r = Manual(lambda t: W)
    yield r
    r.close()


def test_counts_become_si_wrenches_in_the_declared_frame_with_arrival_times(rig):
    s = rig.push()
    assert s.sensor == "wrist" and s.frame == "netft" and s.status == STATUS_OK
    np.testing.assert_allclose(s.wrench, W, atol=1e-6)  # 1e6 counts per N and per N*m
    assert s.t == rig.clock.now()  # stamped on arrival with the injected clock
    s2 = rig.push()
    assert s2.seq == s.seq + 1 and s2.t > s.t
    c = rig.sensor.counters()
    assert (c.delivered, c.lost, c.duplicated, c.out_of_order, c.malformed) == (2, 0, 0, 0, 0)
    np.testing.assert_array_equal(rig.sensor.recent_arrivals(), [s.t, s2.t])


def test_lost_datagrams_are_a_counted_gap(rig):
    first = rig.push()
    rig.emu.drop(3)
    rig.emu.send(3)  # lost on the way
    s = rig.push()
    assert s.seq == first.seq + 4
    assert rig.sensor.counters().lost == 3 and rig.sensor.counters().delivered == 2


def test_duplicates_are_dropped_and_counted(rig):
    rig.push()
    rig.emu.duplicate(2)
    a = rig.push()
    b = rig.push()
    c = rig.sensor.counters()
    assert c.duplicated == 2 and c.delivered == 3 and b.seq == a.seq + 1
    assert rig.sensor.latest() is b


def test_reordered_datagrams_drop_the_late_one(rig):
    first = rig.push()
    rig.emu.reorder()
    rig.emu.send(1)  # held back by the emulator
    late_first = rig.push()  # record k+2 arrives, then k+1
    c = rig.sensor.counters()
    assert late_first.seq == first.seq + 2
    assert c.out_of_order == 1 and c.lost == 1 and c.delivered == 2
    assert rig.sensor.latest() is late_first  # the older record never replaces the newest


def test_a_nonzero_status_word_invalidates_the_sample(rig):
    rig.emu.status(0x00010000, n=2)
    s = rig.push()
    assert s.status == STATUS_GAUGE_ERROR and not s.ok
    assert rig.push().status == STATUS_GAUGE_ERROR
    assert rig.push().status == STATUS_OK
    c = rig.sensor.counters()
    assert c.status_errors == 2 and c.last_box_status == 0


def test_status_map_maps_box_bits_and_unmapped_bits_still_invalidate():
    r = Manual(lambda t: W, status_map={0x20000000: STATUS_SATURATED})
    try:
        r.emu.status(0x20000000)
        assert r.push().status == STATUS_SATURATED
        r.emu.status(0x20000001)
        assert r.push().status == STATUS_SATURATED | STATUS_GAUGE_ERROR
        assert r.sensor.counters().last_box_status == 0x20000001
    finally:
        r.close()
    with pytest.raises(ConfigError, match="status_map"):
        NetFTSensor("127.0.0.1", NetFTCalibration(1, 1), clock=WallClock(), rate_hz=1.0, status_map={0: 1})


def test_saturation_latches_until_tare():
    load = {"w": W.copy()}
    r = Manual(lambda t: load["w"])
    try:
        assert r.push().status == STATUS_OK
        load["w"] = np.array([0, 0, 130.0, 0, 0, 0])  # > 1.05 x 120 N
        assert r.push().status & STATUS_SATURATED and r.sensor.is_saturated
        load["w"] = W.copy()
        assert r.push().status & STATUS_SATURATED  # latched
        r.sensor.tare()
        assert wait_until(lambda: r.emu.biases == 1)
        s = r.push()
        assert s.status == STATUS_OK and not r.sensor.is_saturated
        np.testing.assert_allclose(s.wrench, 0.0, atol=1e-6)  # the box applied the bias
        assert r.sensor.is_tared
    finally:
        r.close()


@pytest.mark.parametrize("size", [0, 12, 35, 40])
def test_malformed_datagrams_are_counted_and_ignored(rig, size):
    first = rig.push()
    rig.emu.malformed(n=2, size=size)
    a = rig.push()  # each record is preceded by a malformed datagram
    b = rig.push()
    c = rig.sensor.counters()
    assert c.malformed == 2 and c.errors == 0 and (a.seq, b.seq) == (first.seq + 1, first.seq + 2)
    assert rig.sensor.state == "streaming"


def test_foreign_datagrams_are_ignored(rig):
    rig.push()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
        other.sendto(b"\x00" * 36, ("127.0.0.1", rig.sensor.local_port))
    assert wait_until(lambda: rig.sensor.counters().foreign == 1)
    assert rig.sensor.counters().delivered == 1


def test_a_box_that_never_answers_fails_the_start_with_one_line():
    with NetFTEmulator(answer=False) as emu:
        s = connect(emu, start=False, start_timeout_s=0.3)
        t0 = time.monotonic()
        with pytest.raises(SensorFault) as info:
            s.start()
        assert time.monotonic() - t0 < WAIT_S  # the timeout, not a hang
        msg = str(info.value)
        assert "\n" not in msg and "no answer" in msg and f"127.0.0.1:{emu.port}" in msg and "0.3 s" in msg
        assert s.state == "stopped" and s.local_port is None
        assert emu.requests == {}  # it really never answered


def test_nothing_listening_fails_the_start_too():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    s = NetFTSensor(
        "127.0.0.1", NetFTCalibration(1e6, 1e6), clock=WallClock(), rate_hz=100, port=port, start_timeout_s=0.2
    )
    with pytest.raises(SensorFault, match="no answer"):
        s.start()


def test_unresolvable_host_is_one_line():
    s = NetFTSensor("no-such-box.invalid", NetFTCalibration(1e6, 1e6), clock=WallClock(), rate_hz=100)
    with pytest.raises(SensorFault, match="does not resolve"):
        s.start()


def test_a_stall_stops_delivery_until_an_explicit_reset():
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        s = connect(emu, stall_timeout_s=0.1)
        try:
            assert wait_until(lambda: s.counters().delivered >= 20)
            emu.stall(0.6)
            assert wait_until(lambda: s.state == "stalled")
            held = s.latest()
            assert wait_until(lambda: s.counters().ignored_while_stalled >= 5)  # the box is back: not silently
            assert s.latest() is held and s.state == "stalled" and s.counters().stalls == 1
            s.reset()
            assert s.state == "streaming" and s.counters().resets == 1
            assert wait_until(lambda: s.latest().seq > held.seq + 1)
            assert s.latest().seq > held.seq
        finally:
            s.close()


def test_a_rebooted_box_needs_the_reset_and_the_sequence_continues():
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        s = connect(emu, stall_timeout_s=0.1)
        try:
            assert wait_until(lambda: s.counters().delivered >= 50)
            emu.stall(0.3, reboot=True)
            assert wait_until(lambda: s.state == "stalled")
            held = s.latest()
            time.sleep(0.4)  # the reboot is over
            assert not emu.streaming
            assert s.counters().ignored_while_stalled == 0 and s.latest() is held  # it streams no more
            c0 = s.counters()
            s.reset()  # a new start request: the box's RDT sequence restarts at 1
            # the first sample after the reset is held.seq + 1 and each later one follows it: the
            # newest seq is held.seq plus the samples delivered (and numbers lost) since; the
            # stream goes on meanwhile, so counters and sample are read until no sample came between
            for _ in range(1000):
                c1, newest, c2 = s.counters(), s.latest(), s.counters()
                if c1 == c2:
                    break
            assert c1 == c2 and c1.delivered > c0.delivered
            assert newest.seq == held.seq + (c1.delivered - c0.delivered) + (c1.lost - c0.lost)
            assert c1.out_of_order == 0
        finally:
            s.close()


def test_reset_when_the_box_is_gone_raises_and_stays_stalled():
    emu = NetFTEmulator(rate_hz=500.0).start()
    s = connect(emu, stall_timeout_s=0.1, start_timeout_s=0.3)
    try:
        assert wait_until(lambda: s.counters().delivered >= 5)
        emu.close()
        assert wait_until(lambda: s.state == "stalled")
        with pytest.raises(SensorFault, match="reset: no answer"):
            s.reset()
        assert s.state == "stalled"
    finally:
        s.close()


def test_lifecycle_errors_are_sensor_faults():
    with NetFTEmulator(rate_hz=500.0) as emu:
        s = connect(emu, start=False)
        with pytest.raises(SensorFault, match="cannot tare"):
            s.tare()
        with pytest.raises(SensorFault, match="reset"):
            s.reset()
        s.start()
        with pytest.raises(SensorFault, match="already started"):
            s.start()
        s.stop()
        s.stop()  # idempotent
        assert s.state == "stopped"
        with s:  # the context manager starts and closes
            assert s.state == "streaming"
        assert emu.requests[0x0000] >= 2  # every stop told the box


def test_random_loss_is_all_accounted_for():
    with NetFTEmulator(lambda t: W, rate_hz=1000.0, loss_rate=0.1, seed=4) as emu:
        s = connect(emu)
        try:
            assert wait_until(lambda: s.counters().delivered >= 300)
            s.stop()
            c = s.counters()
            assert c.lost > 0 and c.out_of_order == c.duplicated == 0
            assert c.delivered + c.lost <= emu.records  # nothing invented
            assert s.latest().seq >= c.delivered + c.lost  # every record counted once
        finally:
            s.close()


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"rate_hz": -1.0}, "rate_hz"),
        ({"calibrated_range": [1, 2, 3]}, "calibrated_range"),
        ({"port": 0}, "port"),
        ({"start_timeout_s": 0}, "start_timeout_s"),
        ({"stall_timeout_s": float("nan")}, "stall_timeout_s"),
    ],
)
def test_constructor_validates(kw, match):
    kw = {"rate_hz": 100.0, **kw}
    with pytest.raises(ConfigError, match=match):
        NetFTSensor("127.0.0.1", NetFTCalibration(1e6, 1e6), clock=WallClock(), **kw)
    with pytest.raises(ConfigError, match="rate_hz"):
        NetFTSensor("127.0.0.1", NetFTCalibration(1e6, 1e6), clock=WallClock())


class RawBox:
    """A box made of one UDP socket: the test writes each record by hand."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(WAIT_S)
        self.client = None

    @property
    def port(self):
        return self.sock.getsockname()[1]

    def accept(self):
        data, self.client = self.sock.recvfrom(64)
        return unpack_request(data)

    def send(self, sensor, *rdts):
        for r in rdts:
            before = sensor.counters().datagrams
            self.sock.sendto(pack_record(r, r, 0, (1000, 0, 0, 0, 0, 0)), self.client)
            assert wait_until(lambda b=before: sensor.counters().datagrams > b)


def test_the_box_restarting_its_sequence_after_a_start_is_no_loss():
    box = RawBox()
    s = NetFTSensor("127.0.0.1", NetFTCalibration(1e6, 1e6), clock=WallClock(), rate_hz=100, port=box.port)
    try:
        s.start(wait=False)
        assert box.accept() == (0x0002, 0)
        box.send(s, 500, 501)  # an old stream still in flight is taken for the first records
        box.send(s, 1, 2, 3)  # then the start takes effect: the sequence starts again
        c = s.counters()
        assert (c.delivered, c.sequence_restarts, c.out_of_order, c.lost) == (5, 1, 0, 0)
        assert s.latest().seq == 504  # 500, 501, then 502.. continuing
        box.send(s, 2)  # a reordered record shortly behind is still dropped
        box.send(s, *range(4, 4 + 300))
        box.send(s, 100)  # long after the start, far behind: out of order, not a restart
        c = s.counters()
        assert (c.sequence_restarts, c.out_of_order) == (1, 2) and s.latest().seq == 804
    finally:
        s.close()
        box.sock.close()


def test_reset_drains_the_old_stream_before_starting_again():
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        s = connect(emu, stall_timeout_s=0.1)
        try:
            assert wait_until(lambda: s.counters().delivered >= 20)
            emu.stall(0.3)  # the box keeps streaming afterwards: records arrive while stalled
            assert wait_until(lambda: s.counters().ignored_while_stalled >= 10)
            held = s.latest()
            s.reset()
            before = s.counters().delivered
            assert wait_until(lambda: s.counters().delivered >= before + 50)
            c = s.counters()
            assert c.out_of_order == 0 and c.lost == 0 and c.sequence_restarts == 0
            assert emu.requests[0x0000] >= 1  # the reset stopped the old stream first
            assert s.latest().seq > held.seq
        finally:
            s.close()


def test_a_reset_asks_for_a_new_tare():
    r = Manual(lambda t: W)
    try:
        r.push()
        r.sensor.tare()
        assert r.sensor.is_tared

        def keep_pushing():
            while r.sensor.state != "streaming" or r.sensor.counters().resets == 0:
                if r.emu.streaming:
                    r.emu.send(1)
                time.sleep(0.005)

        th = threading.Thread(target=keep_pushing, daemon=True)
        th.start()
        r.sensor.reset()
        th.join(WAIT_S)
        assert r.sensor.counters().resets == 1 and not r.sensor.is_tared
    finally:
        r.close()


class FlakyClock:
    """A clock whose reading fails once: an unexpected error inside the receive thread."""

    def __init__(self):
        self.calls = 0

    def now(self):
        self.calls += 1
        if self.calls == 2:
            raise RuntimeError("clock glitch")
        return float(self.calls)


def test_an_unexpected_error_in_the_thread_is_counted_and_the_thread_lives():
    box = RawBox()
    s = NetFTSensor("127.0.0.1", NetFTCalibration(1e6, 1e6), clock=FlakyClock(), rate_hz=100, port=box.port)
    try:
        s.start(wait=False)
        box.accept()
        box.sock.sendto(pack_record(1, 1, 0, (0,) * 6), box.client)
        box.sock.sendto(pack_record(2, 2, 0, (0,) * 6), box.client)  # its clock reading fails
        assert wait_until(lambda: s.counters().errors == 1)
        box.send(s, 3)
        c = s.counters()
        assert c.errors == 1 and c.delivered == 2 and s.latest().seq == 3 and c.lost == 1
    finally:
        s.close()
        box.sock.close()


def _hold_the_interpreter(seconds):
    """Keep the interpreter lock for about ``seconds`` in one C call (as a kernel compile does)."""
    n = 200_000
    t0 = time.perf_counter()
    sum(range(n))
    per = max(time.perf_counter() - t0, 1e-6) / n
    sum(range(int(seconds / per)))


def test_a_starved_receive_thread_is_no_stall_of_the_box():
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:  # in this process: starved with the sensor
        s = connect(emu, stall_timeout_s=0.05)
        try:
            assert wait_until(lambda: s.counters().delivered >= 10)
            _hold_the_interpreter(0.6)  # 12 stall timeouts without any thread of this process running
            before = s.counters().delivered
            assert wait_until(lambda: s.counters().delivered >= before + 20)
            assert s.state == "streaming" and s.counters().stalls == 0
        finally:
            s.close()


def test_hold_truth_streams_on_while_the_truth_blocks():
    gate = threading.Event()
    gate.set()

    def truth(t):
        gate.wait()  # a simulator step holding its lock
        return W

    with NetFTEmulator(truth, rate_hz=500.0, hold_truth=True) as emu:
        s = connect(emu, stall_timeout_s=0.05)
        try:
            assert wait_until(lambda: s.counters().delivered >= 10)
            gate.clear()  # the truth blocks
            before = s.counters().delivered
            assert wait_until(lambda: s.counters().delivered >= before + 100)  # the box streams the held value
            assert s.state == "streaming" and s.counters().stalls == 0
            np.testing.assert_allclose(s.latest().wrench, W, atol=1e-6)
        finally:
            gate.set()
            s.close()


def test_a_late_emulator_does_not_burst():
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        s = connect(emu)
        try:
            assert wait_until(lambda: s.counters().delivered >= 10)
            _hold_the_interpreter(0.5)  # 250 periods in which no thread of this process ran
            n0 = emu.records
            assert wait_until(lambda: emu.records > n0)
            t1 = time.monotonic()
            time.sleep(0.1)
            sent = emu.records - n0
            assert sent < 500.0 * (time.monotonic() - t1) + 100  # the schedule restarted: not 250 records at once
        finally:
            s.close()
