"""forcectl run / forcectl.lab: configuration errors, start-up failures, a short wall-clock run."""

import os
import signal
import threading

import numpy as np
import pytest
import yaml

from forcectl.cli import main
from forcectl.errors import ConfigError, InputError, SensorFault
from forcectl.io.recording import read_recording
from forcectl.lab import Lab, parse_lab_config, run_lab
from forcectl.lab.pacing import Pacer

SIM = {
    "robot": {"kind": "simulated", "grab_s": 0.2},
    "sensors": {"wrist": {"kind": "simulated"}, "drill": {"kind": "simulated"}},
    "anatomy": "phantom",
    "control": {
        "engage": "deadman",
        "priority": "none",
        "duration_s": 120.0,  # a bound, not the test: a run ends by its SIGINT long before
    },
}


def cfg(**changes):
    data = yaml.safe_load(yaml.safe_dump(SIM))
    for key, value in changes.items():
        data[key] = value
    return data


def test_unknown_backend_is_one_config_error_naming_the_field():
    c = parse_lab_config(cfg(sensors={"wrist": {"kind": "optoforce"}, "drill": {"kind": "simulated"}}))
    with pytest.raises(ConfigError, match=r"sensors\.wrist\.kind.*unknown backend"):
        Lab(c).start()


def test_missing_anatomy_and_bad_registration_are_refused_at_load():
    with pytest.raises(ConfigError, match="anatomy.*no such file"):
        parse_lab_config(cfg(anatomy="/nonexistent/bone.seg.nrrd"))
    with pytest.raises(ConfigError, match="registration"):
        parse_lab_config(cfg(registration=[[1, 0, 0], [0, 1, 0]]))
    with pytest.raises(ConfigError, match=r"control\.engage"):
        parse_lab_config(cfg(control={"engage": "auto"}))
    with pytest.raises(ConfigError, match="sensors"):
        parse_lab_config(cfg(sensors={"wrist": {"kind": "simulated"}}))


def test_cli_bad_config_is_one_line_and_exit_1(tmp_path, capsys):
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(cfg(robot={"kind": "kuka"})))
    assert main(["run", "--config", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "robot.kind" in err[0] and "kuka" in err[0]


def test_a_silent_sensor_fails_the_start_up_and_nothing_is_engaged():
    import lab_fakes

    lab_fakes.CREATED.clear()
    data = cfg(sensors={"wrist": {"kind": "lab_fakes:silent_sensor"}, "drill": {"kind": "simulated"}})
    data["robot"] = {"kind": "lab_fakes:watched_simulated_robot", "grab_s": 0.2}
    data["control"] = {"startup_timeout_s": 0.3, "priority": "none"}
    lab = Lab(parse_lab_config(data))
    try:
        with pytest.raises(SensorFault, match=r"sensors\.wrist.*no sample within"):
            lab.start()
    finally:
        lab.shutdown()
    (robot,) = lab_fakes.CREATED
    assert robot.is_stopped and lab.loop is not None and not lab.loop.engaged


def test_non_finite_joints_at_start_are_refused():
    import lab_fakes

    lab_fakes.CREATED.clear()
    data = cfg(robot={"kind": "lab_fakes:nan_robot"})
    lab = Lab(parse_lab_config(data))
    try:
        with pytest.raises(InputError, match=r"robot\.q.*non-finite"):
            lab.start()
    finally:
        lab.shutdown()
    (robot,) = lab_fakes.CREATED
    assert robot.is_stopped and all(not np.any(c) for c in robot.commands)


def test_pacer_keeps_the_grid_and_skips_missed_deadlines():
    t = [0.0]

    def sleep(dt):
        t[0] += dt

    p = Pacer(500.0, spin_s=0.0, now=lambda: t[0], sleep=sleep)
    starts = [p.wait()]
    for _ in range(10):
        t[0] += 0.5e-3
        starts.append(p.wait())
    assert np.allclose(np.diff(starts), 2e-3)
    t[0] += 9e-3  # a long tick: four deadlines missed
    late = p.wait()
    assert late == pytest.approx(t[0]) and p.missed == 4
    assert p.wait() == pytest.approx(starts[-1] + 5 * 2e-3)  # back on the grid: the 30 ms deadline


@pytest.mark.slow
@pytest.mark.serial  # a wall-clock run with its physics process
def test_wall_clock_run_with_simulated_backends_starts_engages_and_stops_on_sigint(tmp_path):
    """Clean start, engage by the simulated deadman, SIGINT -> stopped, drill off, readable recording."""
    data = cfg(recording=str(tmp_path / "lab.mcap"))
    state = {}

    def on_ready(lab):
        state["lab"] = lab

    def on_tick(tick):
        if tick.engaged and "engaged_at" not in state:
            state["engaged_at"] = tick.t
            threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGINT)).start()  # the Ctrl-C

    res = run_lab(parse_lab_config(data), on_ready=on_ready, on_tick=on_tick)
    lab = state["lab"]
    assert res.stopped_by == "signal" and "engaged_at" in state
    assert lab.loop.robot.is_stopped and not lab.loop.drill_on and not lab.loop.engaged
    rec = read_recording(tmp_path / "lab.mcap")
    assert not rec.truncated and len(rec.ticks) == res.ticks > 0
    kinds = list(rec.events["kind"])
    assert kinds.index("tare") < kinds.index("engage") < kinds.index("stop")
    for col in ("period_s", "compute_s", "tip_patient_0", "recovery"):
        assert col in rec.ticks.columns
    assert rec.ticks["dq_2"].abs().max() > 0  # the hand moved the robot while engaged
    op = lab.backend.drill.operator  # the simulated surgeon (in the control process; the physics in its own)
    assert op.grabbed and lab.backend.drill.report["steps"] > 0
    ev = rec.events
    t_stop = float(ev[ev["kind"] == "stop"]["t"].iloc[-1])
    for t_fault in ev[ev["kind"] == "fault"]["t"]:  # a fault long before the stop was withdrawn from and reset
        if t_stop - t_fault > op.fault_reset_s + op.withdraw_max_s + 1.0:
            later = ev[(ev["t"] >= t_fault) & ev["kind"].isin(["reset", "reset_refused"])]
            assert len(later) > 0


@pytest.mark.slow
@pytest.mark.serial  # a wall-clock run with its physics process
def test_key_mode_engages_on_enter_and_stops_on_q(tmp_path):
    """engage: key. Nothing moves before Enter; 'q' stops the run like Ctrl-C (robot stopped, recording closed)."""
    import queue as q_

    lines: q_.Queue = q_.Queue()

    def key_lines():
        while True:
            line = lines.get()
            yield line

    data = cfg(recording=str(tmp_path / "keys.mcap"), control={"engage": "key", "priority": "none", "duration_s": 30.0})
    lab = Lab(parse_lab_config(data), key_input=key_lines())
    seen = {"engaged_before_enter": False, "n": 0}

    def on_tick(tick):
        seen["n"] += 1
        if seen["n"] < 50:
            seen["engaged_before_enter"] |= tick.engaged
        elif seen["n"] % 100 == 50 and not tick.engaged:
            # the operator: reset (a stale-data fault of a loaded machine refuses the engage), then Enter
            lines.put("r\n")
            lines.put("\n")
        elif tick.engaged and "at" not in seen:
            seen["at"] = seen["n"]
            lines.put("q\n")

    try:
        lab.start()
        res = lab.run(on_tick=on_tick)
    finally:
        lab.shutdown()
    assert not seen["engaged_before_enter"] and "at" in seen
    assert res.stopped_by == "key" and lab.loop.robot.is_stopped
    kinds = list(read_recording(tmp_path / "keys.mcap").events["kind"])
    assert kinds.index("engage") < kinds.index("stop")


def test_a_stop_during_the_start_up_never_engages():
    """A stop request (Ctrl-C) while the start-up waits: shutdown, nothing engaged, nothing raised."""
    import lab_fakes

    lab_fakes.CREATED.clear()
    data = cfg(sensors={"wrist": {"kind": "lab_fakes:silent_sensor"}, "drill": {"kind": "simulated"}})
    data["robot"] = {"kind": "lab_fakes:watched_simulated_robot"}
    data["control"] = {"startup_timeout_s": 30.0, "priority": "none"}
    lab = Lab(parse_lab_config(data))
    threading.Timer(1.0, lab.request_stop, ("signal",)).start()
    from forcectl.lab.runner import Stopped

    try:
        with pytest.raises(Stopped):
            lab.start()
    finally:
        lab.shutdown()
    (robot,) = lab_fakes.CREATED
    assert robot.is_stopped and not lab.loop.engaged
