"""``forcectl sensor check HOST`` against the loopback emulator."""

import threading
import time

import numpy as np
import pytest

from forcectl.cli import main
from forcectl.hal.testing import NetFTEmulator

# 500 Hz over loopback judged on the wall clock (lost 0, stalls 0): alone in a parallel run
pytestmark = pytest.mark.serial

W = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])


def check(emu, *extra):
    args = ["sensor", "check", emu.host, "--rdt-port", str(emu.port), "--seconds", "0.6", "--every", "0.2"]
    if "--no-http" not in extra:
        args += ["--http-port", str(emu.http_port)]
    return main([*args, *extra])


def test_check_prints_rate_jitter_status_and_the_wrench(capsys):
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        assert check(emu) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert "calibration http://127.0.0.1:" in lines[0] and "set rate 500 Hz" in lines[0]
    rows = [ln.split() for ln in lines[2:-1]]
    assert len(rows) == 3
    for row in rows:
        assert float(row[1]) > 0 and row[4] == "OK"  # rate, status
        np.testing.assert_allclose([float(x) for x in row[5:11]], W, atol=1e-4)
    assert lines[-1].startswith("delivered ") and " lost 0 " in lines[-1] and "stalls 0" in lines[-1]


def test_check_with_given_counts_and_bias(capsys):
    with NetFTEmulator(lambda t: W, rate_hz=500.0, http=False) as emu:
        rc = check(
            emu, "--no-http", "--counts-per-force", "1e6", "--counts-per-torque", "1e6", "--rate-hz", "500", "--bias"
        )
        assert rc == 0 and emu.biases == 1
    out = capsys.readouterr().out
    assert "software bias sent" in out and "calibration config" in out


def test_check_reports_box_status_errors(capsys):
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:
        emu.status(0x00010000, n=10**6)
        assert check(emu) == 0
    out = capsys.readouterr().out
    assert "GAUGE_ERROR" in out and "last box status 0x00010000" in out


def test_a_box_that_does_not_answer_is_one_line_and_exit_1(capsys):
    with NetFTEmulator(answer=False) as emu:
        assert check(emu, "--timeout", "0.2") == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("forcectl: error: sensor check: no answer from the Net F/T at")


def test_a_stream_that_stalls_during_the_check_is_exit_1(capsys):
    with NetFTEmulator(lambda t: W, rate_hz=500.0) as emu:

        def stall_once_streaming():
            emu.wait_streaming()
            time.sleep(0.1)
            emu.stall(5.0)

        threading.Thread(target=stall_once_streaming, daemon=True).start()
        assert check(emu, "--seconds", "3") == 1
    assert "stalled" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--no-http", "--counts-per-force", "1"], "--counts-per-torque"),
        (["--rdt-port", "70000"], "--rdt-port"),
        (["--http-port", "0"], "--http-port"),
        (["--seconds", "-1"], "--seconds"),
        (["--timeout", "nan"], "--timeout"),
    ],
)
def test_bad_options_are_one_usage_line(capsys, args, flag):
    assert main(["sensor", "check", "127.0.0.1", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and flag in err


def test_a_bad_value_in_the_config_file_names_the_file(tmp_path, capsys):
    cfg = tmp_path / "check.yaml"
    cfg.write_text("sensor: {rdt_port: 123456}\n")
    assert main(["sensor", "check", "127.0.0.1", "--config", str(cfg)]) == 1
    err = capsys.readouterr().err
    assert str(cfg) in err and "rdt_port" in err


def test_an_unknown_action_is_a_usage_error():
    assert main(["sensor", "probe", "127.0.0.1"]) == 2
