"""Parameters assigned after construction reach the kernels' state (as they did before the kernels)."""

import pytest

from forcectl.errors import ConfigError
from forcectl.safety import ForceLimitMonitor, FreshnessWatchdog


def _trips(mon, force, until=0.05, dt=0.002):
    t = 0.0
    while t < until:
        if mon.update(t, force):
            return True
        t += dt
    return False


def test_force_limit_assigned_later_takes_effect():
    mon = ForceLimitMonitor(5.0, 0.010)
    assert not _trips(mon, 2.0)
    mon.reset()
    mon.limit_N = 1.5
    assert mon.limit_N == 1.5 and _trips(mon, 2.0)
    mon.reset()
    mon.sustain_s = 1.0  # now 2 N must last a second
    assert not _trips(mon, 2.0, until=0.5)
    with pytest.raises(ConfigError, match="force_limit"):
        mon.limit_N = -1.0
    assert mon.limit_N == 1.5


def test_watchdog_ages_assigned_later_take_effect():
    wd = FreshnessWatchdog("wrist", 0.010, 0.020)
    wd.observe(0.0, 1)
    assert wd.observe(0.008, 1) == "fresh"
    wd.stale_after_s = 0.005
    assert wd.observe(0.008, 1) == "stale"
    wd.fault_after_s = 0.007
    assert wd.observe(0.008, 1) == "lost"
    with pytest.raises(ConfigError, match="stale_after_s"):
        wd.stale_after_s = 0.009  # not below fault_after_s
    with pytest.raises(ConfigError, match="fault_after_s"):
        wd.fault_after_s = 0.004  # not above stale_after_s
    assert (wd.stale_after_s, wd.fault_after_s) == (0.005, 0.007)
