"""The hal examples run and print what they promise."""

import runpy
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize(
    "name, expected",
    [
        (
            "hal_fault_injection.py",
            ["GAUGE_ERROR", "SATURATED", "stale=True", "after re-tare: saturation latched: False"],
        ),
        ("hal_record_replay.py", ["1000 ticks", "low-pass 10 Hz vs recorded Kalman"]),
    ],
)
def test_example_runs(name, expected, capsys):
    runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    out = capsys.readouterr().out
    for text in expected:
        assert text in out
