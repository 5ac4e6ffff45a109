"""forcectl run's pacing modes (sleep, spin, guard) and the simulated robot's stale-data watchdog."""

import os
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from forcectl.errors import ConfigError
from forcectl.io.recording import read_recording
from forcectl.lab import Lab, parse_lab_config
from forcectl.lab.pacing import KeepAwake, Pacer
from forcectl.lab.simprocess import CommandWatchdog

SIM = {
    "robot": {"kind": "simulated", "grab_s": 0.2},
    "sensors": {"wrist": {"kind": "simulated"}, "drill": {"kind": "simulated"}},
    "anatomy": "phantom",
    "control": {"engage": "deadman", "priority": "none", "duration_s": 2.5, "startup_timeout_s": 30.0},
}


def cfg(**control):
    data = yaml.safe_load(yaml.safe_dump(SIM))
    data["control"].update(control)
    return data


def test_pacing_is_sleep_by_default_and_a_bad_mode_names_the_field():
    assert parse_lab_config(cfg()).run.pacing == "sleep"
    assert parse_lab_config(cfg(pacing="guard", priority="fifo")).run.pacing == "guard"
    assert parse_lab_config(cfg(pacing="spin", priority="nice")).run.pacing == "spin"
    with pytest.raises(ConfigError, match=r"control\.pacing.*'busy'.*expected one of"):
        parse_lab_config(cfg(pacing="busy"))


def test_a_whole_period_spin_at_sched_fifo_is_refused_at_load():
    with pytest.raises(ConfigError, match=r"control\.pacing.*'spin'.*throttling"):
        parse_lab_config(cfg(pacing="spin", priority="fifo"))


def test_the_whole_period_spin_never_sleeps_and_keeps_the_grid():
    t = [0.0]
    slept = []

    def now():
        t[0] += 0.1e-3  # every clock read costs time: the spin advances
        return t[0]

    def sleep(dt):
        slept.append(dt)

    p = Pacer(500.0, spin_s=0.3e-3, now=now, sleep=sleep, spin_whole=True)
    starts = [p.wait() for _ in range(20)]
    assert slept and all(dt == 0.0 for dt in slept)  # only the interpreter-lock hand-overs, never a sleep
    assert np.all(np.abs(np.diff(starts) - 2e-3) < 0.2e-3) and p.missed == 0
    q = Pacer(500.0, spin_s=0.3e-3, now=now, sleep=sleep)
    slept.clear()
    [q.wait() for _ in range(5)]
    assert any(dt > 1e-3 for dt in slept)  # the sleep mode sleeps most of the period


@pytest.mark.serial  # a spinning process per CPU
def test_keep_awake_runs_one_lowest_class_process_per_cpu_and_stops():
    guard = KeepAwake({0})
    try:
        report = guard.start()
        assert report.startswith("keep-awake: CPU 0 ") and ("SCHED_IDLE" in report or "nice 19" in report)
        assert guard.running == 1
        assert guard.start() == report and guard.running == 1  # idempotent
    finally:
        guard.stop()
    assert guard.running == 0
    guard.stop()  # idempotent


@pytest.mark.serial  # kills its parent, waits on the wall clock for the orphans
def test_keep_awake_processes_end_when_their_parent_is_killed():
    code = (
        "import sys, time\n"
        "from forcectl.lab.pacing import KeepAwake\n"
        "g = KeepAwake({0})\n"
        "g.start()\n"
        "print(' '.join(str(p.pid) for p in g._procs), flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in parent.stdout.readline().split()]
    assert pids
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 30.0
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.1)
        alive = [p for p in alive if _alive(p)]
    assert not alive  # orphaned keep-awake processes notice and end


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_the_watchdog_trips_once_per_moving_command_whose_data_passed_the_deadline():
    wd = CommandWatchdog(0.020)
    move = np.array([0.0, 0.01, 0.0])
    assert wd.check(1.000, 1, 0.990, move) is None  # 10 ms old data: fine
    assert wd.check(1.030, 1, 0.990, np.zeros(3)) is None  # a zero command of a disengaged loop never trips
    assert wd.check(1.030, 1, float("nan"), move) is None  # no sample yet: not judged
    age = wd.check(1.011, 1, 0.990, move)
    assert age == pytest.approx(0.021) and wd.trips == 1
    assert wd.check(1.012, 1, 0.990, move) is None and wd.trips == 1  # the same command is held, not re-tripped
    assert wd.check(1.013, 2, 1.010, move) is None  # a new command on fresh data moves again
    assert wd.check(1.040, 3, 1.015, move) == pytest.approx(0.025) and wd.trips == 2
    assert CommandWatchdog().check(9.0, 1, 0.0, move) is None  # no deadline set: off
    held = CommandWatchdog(0.020)  # an engaged loop holding zero on stale data trips; a disengaged one does not
    assert held.check(1.030, 1, 1.000, np.zeros(3), engaged=False) is None
    assert held.check(1.030, 1, 1.000, np.zeros(3), engaged=True) == pytest.approx(0.030)


def _run(tmp_path, name, on_tick=None, box=None, **control):
    path = tmp_path / f"{name}.mcap"
    data = cfg(**control)
    data["recording"] = str(path)
    lab = Lab(parse_lab_config(data))
    if box is not None:
        box["lab"] = lab
    try:
        lab.start()
        res = lab.run(on_tick=on_tick)
    finally:
        lab.shutdown()
    return lab, res, read_recording(path)


@pytest.mark.slow
@pytest.mark.serial  # wall-clock runs; spin and guard keep CPUs busy
@pytest.mark.parametrize(("pacing", "priority"), [("spin", "none"), ("guard", "none")])
def test_each_pacing_mode_starts_engages_stops_and_records(tmp_path, pacing, priority):
    """Clean start, engaged by the simulated deadman, stopped at the duration, a readable recording (no timing)."""
    state = {"engaged": 0}
    box = {}

    def on_tick(tick):  # stop (like Ctrl-C) after 100 engaged ticks: the duration is only a bound
        state["engaged"] += bool(tick.engaged)
        if state["engaged"] == 100:
            box["lab"].request_stop("api")

    lab, res, rec = _run(tmp_path, pacing, on_tick=on_tick, box=box, pacing=pacing, priority=priority, duration_s=120.0)
    assert res.stopped_by == "api" and res.engaged_s > 0 and res.pacing.startswith(pacing)
    assert lab.loop.robot.is_stopped and not lab.loop.drill_on and not lab.loop.engaged
    assert not rec.truncated and len(rec.ticks) == res.ticks > 0
    kinds = list(rec.events["kind"])
    assert kinds.index("pacing") < kinds.index("engage") < kinds.index("stop")
    assert rec.events[rec.events["kind"] == "pacing"]["detail"].iloc[0].startswith(pacing)
    if pacing == "guard":
        assert "keep-awake: CPU" in res.pacing and lab._guard is not None and lab._guard.running == 0


@pytest.mark.slow
@pytest.mark.serial  # a 20 ms watchdog on the wall clock
def test_a_late_loop_is_stopped_by_the_robot_side_watchdog_and_latched_as_the_stale_data_fault(tmp_path):
    """The loop sleeps 60 ms inside a run while engaged: the sensors stay fresh, so only the robot side sees it."""
    seen = {"n": 0, "stalled": 0}
    box = {}

    def on_tick(tick):
        seen["n"] += 1
        if tick.engaged and not seen["stalled"] and seen["n"] > 300 and np.any(tick.result.dq):
            seen["stalled"] = seen["n"]
            time.sleep(0.060)
        elif seen["stalled"] and seen["n"] == seen["stalled"] + 50:
            box["lab"].request_stop("api")

    lab, res, rec = _run(tmp_path, "late", on_tick=on_tick, box=box, duration_s=120.0)
    assert seen["stalled"]
    ev = rec.events
    faults = ev[(ev["kind"] == "fault") & ev["detail"].str.contains("robot's watchdog")]
    assert len(faults) >= 1
    f = faults.iloc[0]
    assert f["limit"] == pytest.approx(0.020) and f["value"] > f["limit"]
    assert f["detail"].split(":")[0] in ("wrist", "drill")
    assert lab.backend.drill.report["steps"] > 0  # the simulator ran to the end
    assert os.path.exists(tmp_path / "late.mcap") and not rec.truncated
