"""forcectl run on examples/lab-netft-emulated.yaml: the simulated robot and two emulated Net F/T boxes over real sockets."""

import threading
from pathlib import Path

import pytest
import yaml

from forcectl.cli import main
from forcectl.hal.netft import NetFTSensor
from forcectl.io.recording import read_recording
from forcectl.lab import parse_lab_config, run_lab

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "lab-netft-emulated.yaml"


@pytest.mark.slow
@pytest.mark.serial  # a wall-clock run over real sockets, judged by stalls == 0
def test_the_whole_loop_runs_over_loopback_sockets(tmp_path):
    data = yaml.safe_load(EXAMPLE.read_text())
    data["recording"] = str(tmp_path / "netft.mcap")
    data["control"]["duration_s"] = 60.0  # an upper bound: stopped below once engaged
    state = {}

    def on_ready(lab):
        state["lab"] = lab

    def on_tick(tick):
        if tick.engaged and "engaged" not in state:
            state["engaged"] = tick.t
            threading.Timer(0.5, state["lab"].request_stop).start()

    res = run_lab(
        parse_lab_config(data, str(EXAMPLE), EXAMPLE.parent), handle_signals=False, on_ready=on_ready, on_tick=on_tick
    )
    lab = state["lab"]
    assert "engaged" in state and res.stopped_by == "api" and res.ticks > 0
    sensors = [s for s in lab.sensors if isinstance(s, NetFTSensor)]
    assert [s.name for s in sensors] == ["wrist", "drill"]
    for s in sensors:
        c = s.counters()
        assert s.state == "stopped" and c.delivered > 0 and c.stalls == 0 and c.malformed == c.errors == 0
    rec = read_recording(tmp_path / "netft.mcap")
    kinds = list(rec.events["kind"])
    assert kinds.index("tare") < kinds.index("engage") < kinds.index("stop")
    assert len(rec.ticks) == res.ticks


def test_the_example_is_a_valid_run_configuration_and_a_bad_field_is_one_line(tmp_path, capsys):
    data = yaml.safe_load(EXAMPLE.read_text())
    parse_lab_config(data, str(EXAMPLE), EXAMPLE.parent)  # the file as shipped
    data["sensors"]["drill"]["rate_hz"] = -1
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert main(["run", "--config", str(bad), "--duration", "1"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sensors.drill.rate_hz" in err and "-1" in err
