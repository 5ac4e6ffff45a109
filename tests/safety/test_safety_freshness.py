import math

import numpy as np
import pytest

from forcectl.errors import ConfigError, InputError
from forcectl.hal import SimClock
from forcectl.safety import DeadlineMonitor, ForceLimitMonitor, FreshnessWatchdog


def stream_with_gap(gap_ms, t_gap=0.0995, period=0.005, t_end=0.25):
    """Samples at 200 Hz, 0.5 ms before the 2 ms control grid; none in (t_gap, t_gap + gap), then resumed.

    With this phase a control tick falls 0.5 ms after each deadline (10 ms, 20 ms after the
    last sample), so gaps of 11 and 21 ms are seen as stale / lost and 9 and 19 ms are not.
    """
    times = list(0.0045 + period * np.arange(20))
    assert abs(times[-1] - t_gap) < 1e-12
    t = t_gap + gap_ms * 1e-3
    while t < t_end:
        times.append(t)
        t += period
    return times


def run(times, dt=0.002, t_end=0.25):
    wd = FreshnessWatchdog("wrist")
    wd.start(0.0)
    states, ages = [], []
    i, seq, newest = 0, -1, None
    for k in range(int(round(t_end / dt))):
        t = k * dt
        while i < len(times) and times[i] <= t + 1e-12:
            seq += 1
            newest = (seq, times[i])
            i += 1
        st = wd.observe(t, None if newest is None else newest[0], None if newest is None else newest[1])
        states.append(st)
        ages.append(wd.age_s)
    return wd, states, ages


@pytest.mark.parametrize(
    ("gap_ms", "stale", "lost"),
    [(5, False, False), (9, False, False), (11, True, False), (19, True, False), (21, True, True), (100, True, True)],
)
def test_bursts_on_both_sides_of_the_deadlines(gap_ms, stale, lost):
    wd, states, ages = run(stream_with_gap(gap_ms))
    assert ("stale" in states) == stale
    assert ("lost" in states) == lost
    # the reference: every tick is classified by the age of the newest sample
    for st, age in zip(states, ages, strict=True):
        want = "lost" if age > 0.020 + 1e-9 else "stale" if age > 0.010 + 1e-9 else "fresh"
        assert st == want
    assert gap_ms * 1e-3 - 0.002 < max(ages) <= gap_ms * 1e-3 + 1e-12


def test_a_repeated_sequence_number_is_not_fresh():
    wd = FreshnessWatchdog("drill")
    assert wd.observe(0.0, 7, 0.0) == "fresh"
    # the sensor is stuck: same value, same seq, same timestamp
    states = [wd.observe(k * 0.002, 7, 0.0) for k in range(1, 12)]
    assert states[:5] == ["fresh"] * 5  # ages 2..10 ms
    assert states[5:] == ["stale"] * 5 + ["lost"]  # 12..20 ms stale, 22 ms lost
    assert wd.counts.repeats == 11 and wd.counts.duplicated == 0


def test_integrity_counters():
    wd = FreshnessWatchdog("wrist")
    seqs = [(0, 0.0), (1, 0.005), (4, 0.02), (4, 0.021), (3, 0.015), (5, 0.025), (5, 0.025)]
    for k, (s, ts) in enumerate(seqs):
        wd.observe(0.001 + 0.005 * k, s, ts)
    c = wd.counts
    assert (c.received, c.lost, c.duplicated, c.out_of_order, c.repeats) == (4, 2, 1, 1, 1)
    assert wd.last_seq == 5


def test_waiting_until_started_and_reset():
    wd = FreshnessWatchdog("wrist")
    assert wd.observe(1.0, None) == "waiting" and math.isinf(wd.age_s)
    wd.start(1.0)
    assert wd.observe(1.011, None) == "stale"
    assert wd.observe(1.021, None) == "lost"
    wd.reset()
    assert wd.observe(2.0, 0, 2.0) == "fresh" and wd.counts.received == 1


def test_sample_time_in_the_future_uses_the_tick_time():
    wd = FreshnessWatchdog("wrist")
    wd.observe(0.0, 0, 0.5)  # clock skew: sample stamped after the tick
    assert wd.age_s == 0.0
    assert wd.observe(0.011, 0, 0.5) == "stale"


def test_watchdog_parameters_validated():
    with pytest.raises(ConfigError):
        FreshnessWatchdog("wrist", 0.02, 0.01)


def test_force_limit_spike_vs_sustained():
    mon = ForceLimitMonitor(5.0, 0.010)
    # a single 200 Hz sample of 100 N is held for 5 ms (ticks at 0, 2, 4 ms): never trips
    assert not any(mon.update(k * 0.002, 100.0) for k in range(3))
    assert not mon.update(0.006, 1.0) and not mon.above
    # sustained: trips on the first tick more than 10 ms after the force went above
    trips = [mon.update(0.1 + k * 0.002, 6.0) for k in range(8)]
    assert trips.index(True) == 6  # 12 ms > 10 ms
    assert mon.above_since == pytest.approx(0.1)
    # at the limit is not above it
    mon.reset()
    assert not any(mon.update(k * 0.002, 5.0) for k in range(20))


def test_deadline_monitor_with_an_injected_clock():
    clock = SimClock()
    mon = DeadlineMonitor(0.002, 2.0, 5, clock=clock)
    statuses = []
    durations = [0.001] * 3 + [0.0041] * 4 + [0.001] + [0.005] * 5
    for d in durations:
        mon.begin()
        clock.advance(d)
        statuses.append(mon.end())
        clock.advance(0.002 - d if d < 0.002 else 0.0)
    missed = [s.missed for s in statuses]
    assert missed == [False] * 3 + [True] * 4 + [False] + [True] * 5
    tripped = [s.tripped for s in statuses]
    assert tripped.index(True) == 12  # the 5th miss in a row; the run of 4 was reset by a good tick
    assert mon.misses == 9 and mon.max_duration_s == pytest.approx(0.005)


def test_deadline_monitor_flags_a_late_start():
    mon = DeadlineMonitor(0.002)
    assert not mon.record(0.0, 0.0005).missed
    st = mon.record(0.0046, 0.0047)  # short tick, but it started 4.1 ms after the previous one ended
    assert st.missed and st.interval_s == pytest.approx(0.0046)
    assert not mon.record(0.0060, 0.0065).missed


def test_deadline_input_checks():
    mon = DeadlineMonitor(0.002)
    with pytest.raises(InputError):
        mon.record(0.0, math.nan)
    with pytest.raises(InputError):
        mon.record(1.0, 0.5)
    with pytest.raises(ConfigError):
        DeadlineMonitor(0.002, 1.0)
    with pytest.raises(ConfigError):
        DeadlineMonitor(0.002).begin()  # no clock
