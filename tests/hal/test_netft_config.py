"""sensor_from_config: every field of a ``kind: netft`` section validated, emulate: true, a real box by address."""

import numpy as np
import pytest
from netft_helpers import wait_until

from forcectl.errors import ConfigError, SensorFault
from forcectl.hal import ForceSensor, SimClock, WallClock
from forcectl.hal.base import STATUS_GAUGE_ERROR, STATUS_SATURATED, STATUS_STUCK
from forcectl.hal.netft import NetFTSensor, sensor_from_config
from forcectl.hal.netft_protocol import fetch_calibration
from forcectl.hal.testing import NetFTEmulator

W = np.array([0.5, -0.25, 1.0, 0.01, 0.02, -0.03])


def build(config, truth=None, clock=None):
    return sensor_from_config(config, name="wrist", where="sensors.wrist", clock=clock or WallClock(), truth=truth)


def test_emulate_streams_the_truth_over_loopback():
    clock = WallClock()
    s = build({"kind": "netft", "emulate": True, "rate_hz": 500, "frame": "wrist_sensor"}, lambda t: W, clock)
    try:
        assert isinstance(s, ForceSensor) and isinstance(s, NetFTSensor)
        assert s.host == "127.0.0.1" and s.rate_hz == 500.0 and s.frame == "wrist_sensor" and s.name == "wrist"
        assert s.calibration.source.startswith("http://127.0.0.1:")  # read over the emulator's HTTP
        assert wait_until(lambda: s.counters().delivered >= 5)
        np.testing.assert_allclose(s.latest().wrench, W, atol=1e-6)
        np.testing.assert_allclose(s.calibrated_range, [40, 40, 120, 2, 2, 2])
    finally:
        s.close()
    assert s.state == "stopped"


def test_emulate_with_given_counts_and_range():
    cfg = {
        "emulate": True,
        "rate_hz": 200,
        "calibration": {"counts_per_force": 1000, "counts_per_torque": 1e5, "force_unit": "N", "torque_unit": "Nmm"},
        "calibrated_range": [10, 10, 10, 0.5, 0.5, 0.5],
        "timeouts": {"start_s": 5, "stall_s": 0.5},
        "status_map": {"0x20000000": "SATURATED", 0x40000000: ["GAUGE_ERROR", "STUCK"]},
    }
    s = build(cfg, lambda t: W)
    try:
        assert s.calibration.source == "config" and s.stall_timeout_s == 0.5 and s.start_timeout_s == 5.0
        assert wait_until(lambda: s.counters().delivered >= 3)
        np.testing.assert_allclose(s.latest().wrench, W, atol=1e-3)  # 1000 counts per N
        assert s.status_map == ((0x20000000, STATUS_SATURATED), (0x40000000, STATUS_GAUGE_ERROR | STATUS_STUCK))
    finally:
        s.close()


def test_a_box_by_address_reads_its_calibration_and_checks_the_rate():
    with NetFTEmulator(lambda t: W, rate_hz=250.0) as emu:
        cfg = {"host": "127.0.0.1", "rdt_port": emu.port, "http_port": emu.http_port, "frame": "f"}
        s = build(cfg)
        try:
            assert s.rate_hz == 250.0  # from comrdtrate
            assert wait_until(lambda: s.counters().delivered >= 2)
        finally:
            s.close()
        with pytest.raises(ConfigError) as info:
            build({**cfg, "rate_hz": 1000})
        assert info.value.parameter == "sensors.wrist.rate_hz" and "250 Hz" in str(info.value)
        assert emu.requests.get(0x0002, 0) == 1  # the contradicting config never started a stream


def test_a_box_that_never_answers_is_one_sensor_fault_line():
    with NetFTEmulator(answer=False) as emu:
        cfg = {"host": "127.0.0.1", "rdt_port": emu.port, "http_port": emu.http_port, "timeouts": {"start_s": 0.2}}
        with pytest.raises(SensorFault) as info:
            build(cfg)
        assert "no answer" in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("config", "field", "value"),
    [
        ({}, "sensors.wrist.host", None),
        ({"host": ""}, "sensors.wrist.host", ""),
        ({"host": "h", "speed": 3}, "sensors.wrist.speed", 3),
        ({"host": "h", "kind": "simulated"}, "sensors.wrist.kind", "simulated"),
        ({"host": "h", "rdt_port": 70000}, "sensors.wrist.rdt_port", 70000),
        ({"host": "h", "http_port": "80"}, "sensors.wrist.http_port", "80"),
        ({"host": "h", "rate_hz": -5}, "sensors.wrist.rate_hz", -5),
        ({"host": "h", "rate_hz": True}, "sensors.wrist.rate_hz", True),
        ({"host": "h", "frame": 3}, "sensors.wrist.frame", 3),
        ({"host": "h", "calibrated_range": [1, 2]}, "sensors.wrist.calibrated_range", [1, 2]),
        ({"host": "h", "calibrated_range": [1, 2, 3, 4, 5, 0]}, "sensors.wrist.calibrated_range", 0),
        ({"host": "h", "saturation_fraction": 0}, "sensors.wrist.saturation_fraction", 0),
        ({"host": "h", "timeouts": 3}, "sensors.wrist.timeouts", 3),
        ({"host": "h", "timeouts": {"start_s": 0}}, "sensors.wrist.timeouts.start_s", 0),
        ({"host": "h", "timeouts": {"boot_s": 1}}, "sensors.wrist.timeouts.boot_s", 1),
        ({"host": "h", "status_map": {"0xZZ": "STUCK"}}, "sensors.wrist.status_map.0xZZ", "0xZZ"),
        ({"host": "h", "status_map": {1: "BROKEN"}}, "sensors.wrist.status_map.1", "BROKEN"),
        ({"host": "h", "calibration": "usb"}, "sensors.wrist.calibration", "usb"),
        ({"host": "h", "calibration": {"counts_per_force": 1}}, "sensors.wrist.calibration.counts_per_torque", None),
        (
            {"host": "h", "calibration": {"counts_per_force": 1, "counts_per_torque": -1}},
            "sensors.wrist.calibration.counts_per_torque",
            -1,
        ),
        (
            {"host": "h", "calibration": {"counts_per_force": 1, "counts_per_torque": 1, "force_unit": "dyn"}},
            "sensors.wrist.calibration.force_unit",
            "dyn",
        ),
        (
            {"host": "h", "calibration": {"counts_per_force": 1, "counts_per_torque": 1, "gain": 2}},
            "sensors.wrist.calibration.gain",
            2,
        ),
        (
            {"host": "h", "calibration": {"counts_per_force": 1, "counts_per_torque": 1}},
            "sensors.wrist.rate_hz",
            None,
        ),
        (
            {"host": "h", "rate_hz": 100, "calibration": {"counts_per_force": 1, "counts_per_torque": 1}},
            "sensors.wrist.calibrated_range",
            None,
        ),
        ({"emulate": "yes"}, "sensors.wrist.emulate", "yes"),
        ({"emulate": True, "host": "10.0.0.2"}, "sensors.wrist.host", "10.0.0.2"),
        ({"emulate": True}, "sensors.wrist.emulate", True),  # no truth: nothing to emulate
    ],
)
def test_every_field_is_validated_with_one_line_naming_it(config, field, value):
    with pytest.raises(ConfigError) as info:
        build(config)
    err = info.value
    assert err.parameter == field and (err.value == value or value == 0)
    assert "\n" not in str(err) and field in str(err)


def test_a_section_that_is_not_a_mapping():
    with pytest.raises(ConfigError, match="sensors.wrist"):
        build(["host", "h"])


def test_the_emulator_closes_with_the_sensor():
    s = build({"emulate": True, "rate_hz": 300}, lambda t: W, SimClock())
    url = s.calibration.source
    assert fetch_calibration("127.0.0.1", port=int(url.split(":")[2].split("/")[0])).rdt_rate_hz == 300
    s.close()
    with pytest.raises(SensorFault, match="no answer"):  # the emulator went with the sensor
        fetch_calibration("127.0.0.1", port=int(url.split(":")[2].split("/")[0]), timeout_s=0.5)
