"""The ControlLoop: its per-tick overhead, the 60 s session before/after, and a wall-clock run.

python -m pytest benchmarks/test_bench_loop.py --benchmark-enable -q -s
python -m pytest benchmarks/test_bench_loop.py -k short_sessions --benchmark-enable -q -s   (10 s sessions x 4, wall and CPU)
python -m pytest benchmarks/test_bench_loop.py -k wall_clock_quiet --benchmark-enable -q -s   (5 min per pacing mode)
python -m pytest benchmarks/test_bench_loop.py -k wall_clock_busy --benchmark-enable -q -s    (two busy processes beside)
FORCECTL_BENCH_WALL_S sets the run length (default 300 s), FORCECTL_BENCH_PACING the pacing modes
(default "sleep,guard", alternated), FORCECTL_BENCH_WALL_BEFORE=1 adds the runs with the simulation
on threads of the control process.

With benchmarks disabled (the suite's default) every test runs once, briefly, as a plain test.
"""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.deadlines import deadline_summary
from forcectl.io.recording import read_recording
from forcectl.loop import ControlLoop
from forcectl.sim import DrillingPlan, run_session
from forcectl.sim._reference import reference_session
from forcectl.sim.backends import SimulatedSetup
from forcectl.sim.surgeons import surgeon_profile
from forcectl.twin.phantom import temporal_bone_phantom


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def plan(phantom):
    return DrillingPlan.from_anatomy(phantom)


def _setup(phantom, plan):
    s = SimulatedSetup(
        phantom,
        surgeon_profile("novice"),
        plan,
        assist=True,
        seed=0,
        registration_error_rms=0.5e-3,
        burr_radius=1e-3,
        materials=None,
        removal_coefficient=1.5e-3,
        hardness_scale=1.0,
        region_time=12.0,
        backend=None,
        twin_refresh_hz=10.0,
    )
    st = s.robot.true_state
    for _ in range(100):  # tare: robot still, nobody holding the tool
        s.robot.advance(1e-3)
        s.tip_step()
        s.sense(s.robot.t)
    w = [s.wrist.latest()] * 8
    d = [s.drill.latest()] * 8
    return s, st, w, d


def _drive(s, t, k):
    """Two physics steps and the samples due by the tick."""
    for _ in range(2):
        k += 1
        tt = t + k * 1e-3
        s.physics_step(tt, 1e-3)
        s.sense(tt)
    s.wrist.sample(tt)
    s.drill.sample(tt)
    return tt, k


def _engaged_loop(phantom, plan):
    """A session's setup, tared and engaged under a ControlLoop on a SimClock."""
    from forcectl.hal import SimClock

    s, st, w, d = _setup(phantom, plan)
    clock = SimClock(0.0)
    loop = ControlLoop(s.controller, s.robot, s.wrist, s.drill, estimator=s.estimator, clock=clock, drill_switch=s)
    clock.set(s.robot.t)
    loop.tare(w, d, state=st)
    loop.engage()
    return s, clock, loop


@pytest.mark.benchmark(group="loop-overhead")
def test_loop_overhead_per_tick(benchmark, phantom, plan):
    """loop.tick() against the same tick composed inline (estimator + controller + command).

    Two identical sessions (same seed) run side by side, tick for tick: one
    ticked by the loop, the other composed inline, so both see the same load.
    """
    n = 300 if benchmark.disabled else 3000
    times = {"loop": [], "inline": [], "controller": []}
    s_in, clock_in, _ = _engaged_loop(phantom, plan)
    s_lp, clock_lp, loop = _engaged_loop(phantom, plan)
    t0 = s_in.robot.t
    pc = time.perf_counter
    k_in = k_lp = 0
    names = (s_in.wrist.name, s_in.drill.name)
    for i in range(n):
        tt, k_lp = _drive(s_lp, t0, k_lp)
        clock_lp.set(tt)
        c0 = pc()
        loop.tick()
        times["loop"].append(pc() - c0)
        tt, k_in = _drive(s_in, t0, k_in)
        clock_in.set(tt)
        c0 = pc()
        js = s_in.robot.read_state()
        ws, ds = s_in.wrist.latest(), s_in.drill.latest()
        est = s_in.estimator.update(tt, js.q, ws, ds)
        res = s_in.controller.step(tt, js.q, est.F_H, est.F_T, samples={names[0]: ws, names[1]: ds})
        s_in.robot.command_velocity(res.dq, tt)
        times["inline"].append(pc() - c0)
        times["controller"].append(res.timings.get("total", np.nan))
        if i == 100:  # the first ticks load kernels: not counted
            for v in times.values():
                v.clear()
    med = {key: float(np.nanmedian(v)) * 1e6 for key, v in times.items()}
    print(
        f"\nper tick (median of {n - 101}): loop {med['loop']:.1f} us, inline composition {med['inline']:.1f} us, "
        f"controller.step {med['controller']:.1f} us; loop overhead {med['loop'] - med['inline']:.1f} us; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    benchmark.extra_info.update(med)
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)


@pytest.mark.benchmark(group="loop-session")
def test_session_before_and_after(benchmark, phantom, plan, tmp_path):
    """The 60 s novice session, recorded: the pre-loop composition (reference) and run_session, alternated."""
    duration = 0.5 if benchmark.disabled else 60.0
    rounds = 1 if benchmark.disabled else 2
    walls = {"before": [], "after": []}
    for _ in range(rounds):
        _, wall = reference_session(phantom, "novice", plan, seed=0, duration=duration, recording=tmp_path / "r.mcap")
        walls["before"].append(wall)
        res = run_session(
            phantom, "novice", True, seed=0, duration=duration, recording=tmp_path / "n.mcap", plan=plan, progress=False
        )
        walls["after"].append(res.wall_time_s)
    b, a = min(walls["before"]), min(walls["after"])
    print(
        f"\n{duration:.0f} s session (best of {rounds}): before {b:.2f} s = {duration / b:.1f}x real time, "
        f"after {a:.2f} s = {duration / a:.1f}x real time (after/before {a / b:.3f}); "
        f"load {os.getloadavg()[0]:.1f}"
    )
    benchmark.extra_info.update({"before_s": walls["before"], "after_s": walls["after"]})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)


@pytest.mark.benchmark(group="loop-session")
def test_short_sessions_before_and_after(benchmark, phantom, plan, tmp_path):
    """10 s novice sessions, recorded, best of 4, reference and run_session alternated: wall and CPU time.

    Steadier than two 60 s sessions on a shared machine. CPU is ``time.process_time`` of the whole call
    (setup and the recorder's writer thread included); wall is the session's loop, as above.
    """
    duration = 0.2 if benchmark.disabled else 10.0
    rounds = 1 if benchmark.disabled else 4
    wall = {"before": [], "after": []}
    cpu = {"before": [], "after": []}
    for _ in range(rounds):
        c0 = time.process_time()
        _, w = reference_session(phantom, "novice", plan, seed=0, duration=duration, recording=tmp_path / "r.mcap")
        cpu["before"].append(time.process_time() - c0)
        wall["before"].append(w)
        c0 = time.process_time()
        res = run_session(
            phantom, "novice", True, seed=0, duration=duration, recording=tmp_path / "n.mcap", plan=plan, progress=False
        )
        cpu["after"].append(time.process_time() - c0)
        wall["after"].append(res.wall_time_s)
    wb, wa, cb, ca = min(wall["before"]), min(wall["after"]), min(cpu["before"]), min(cpu["after"])
    print(
        f"\n{duration:.0f} s sessions (best of {rounds}): wall before {wb:.2f} s, after {wa:.2f} s "
        f"(after/before {wa / wb:.3f}); CPU before {cb:.2f} s, after {ca:.2f} s (after/before {ca / cb:.3f}); "
        f"load {os.getloadavg()[0]:.1f}"
    )
    benchmark.extra_info.update({"wall_s": wall, "cpu_s": cpu})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)


WALL_CHILD = """
import resource, sys, time
from forcectl.lab import Lab, parse_lab_config
cfg = parse_lab_config({
    "robot": {"kind": "simulated", "grab_s": 0.2, "process": sys.argv[4] == "process"},
    "sensors": {"wrist": {"kind": "simulated"}, "drill": {"kind": "simulated"}},
    "recording": sys.argv[1],
    "control": {"engage": "deadman", "duration_s": float(sys.argv[2]), "priority": sys.argv[3],
                "pacing": sys.argv[5], "startup_timeout_s": 30.0},
})
lab = Lab(cfg)
try:
    lab.start()
    c0, w0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    res = lab.run()
    c1, w1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
finally:
    lab.shutdown()
cpu = (c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime) / (w1 - w0)
sim = getattr(lab.backend.drill, "report", None)
steps = (f"; physics steps p99 {sim['step_p99_s'] * 1e3:.3f} max {sim['step_max_s'] * 1e3:.2f} ms, "
         f"{sim['steps_over_1ms']} > 1 ms, {sim['behind']} jumps") if sim else ""
print(f"{res.priority}; {res.pacing}; control process CPU {cpu:.2f} cores{steps}")
"""

#: Pacing modes of the wall-clock runs, alternated in one run (``FORCECTL_BENCH_PACING``, comma-separated).
PACINGS = tuple(os.environ.get("FORCECTL_BENCH_PACING", "sleep,guard").split(","))


def _stale_trips(faults):
    """The stale-data faults as "age/deadline ms (who)": the loop's own check or the robot's watchdog."""
    out = []
    for d, v, lim in zip(faults["detail"], faults.get("value", []), faults.get("limit", []), strict=False):
        if "no new sample" in str(d) and v == v and lim == lim:
            who = "robot" if "robot's watchdog" in str(d) else "loop"
            out.append(f"{float(v) * 1e3:.1f}/{float(lim) * 1e3:.0f} ms ({who})")
    return out


def _wall_run(tmp_path, name, seconds, priority, busy, sim, pacing):
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    try:
        path = tmp_path / f"{name}.mcap"
        out = subprocess.run(
            [sys.executable, "-c", WALL_CHILD, str(path), str(seconds), priority, sim, pacing],
            check=True,
            capture_output=True,
            text=True,
            timeout=seconds + 600,
        )
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    rec = read_recording(path)
    s = deadline_summary(rec, label=name)
    ev = rec.events
    faults = ev[ev["kind"] == "fault"]
    resets = int((ev["kind"] == "reset").sum())
    n_overrun_events = int((ev["kind"] == "overrun").sum())
    limits = np.asarray(RobotModel.rems().velocity_limits)
    dq = rec.ticks[[f"dq_{i}" for i in range(limits.size)]].to_numpy()
    speed = float(np.nanmax(np.abs(dq) / limits))  # <= 1: no joint velocity limit violated
    stale = _stale_trips(faults)
    print(
        f"\n{name}: {s.ticks} ticks, period p50 {s.period_p50_s * 1e3:.3f} p99 {s.period_p99_s * 1e3:.3f} "
        f"p99.9 {s.period_p999_s * 1e3:.3f} max {s.period_max_s * 1e3:.2f} ms; periods > 4 ms {s.overruns} "
        f"({n_overrun_events} overrun events); "
        f"compute p50 {s.compute_p50_s * 1e3:.3f} p99 {s.compute_p99_s * 1e3:.3f} ms; "
        f"faults {list(faults['detail'])[:3]} ({len(faults)}, {resets} resets); stale trips at {stale[:8]}; "
        f"max |dq| / limit {speed:.2f}; {out.stdout.strip()}; "
        f"load {os.getloadavg()[0]:.1f}"
    )
    return s


def _wall_runs(benchmark, tmp_path, busy):
    """The wall-clock runs of every pacing mode (and, on request, the threads' design), alternated."""
    seconds = 2.0 if benchmark.disabled else float(os.environ.get("FORCECTL_BENCH_WALL_S", "300"))
    priority = os.environ.get("FORCECTL_BENCH_PRIORITY", "fifo")
    sims = ["process"] + (["threads"] if os.environ.get("FORCECTL_BENCH_WALL_BEFORE") == "1" else [])
    label = "busy" if busy else "quiet"
    for sim in sims:
        for pacing in PACINGS:
            name = f"{label}-{sim}-{pacing}"
            s = _wall_run(tmp_path, name, seconds, priority, busy, sim, pacing)
            assert s.ticks > 0
            benchmark.extra_info[name] = s.row()
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)


@pytest.mark.slow
@pytest.mark.timeout(0)  # 5-minute runs: longer than the suite's 300 s per test
@pytest.mark.benchmark(group="loop-wall")
def test_wall_clock_quiet(benchmark, tmp_path):
    """forcectl run with simulated backends at 500 Hz, nothing else of ours running: each pacing mode in turn.

    The simulation in its own process (the default); ``FORCECTL_BENCH_WALL_BEFORE=1`` adds the same runs
    with the simulation on threads of the control process (``process: false``, the earlier design).
    """
    _wall_runs(benchmark, tmp_path, busy=0)


@pytest.mark.slow
@pytest.mark.timeout(0)
@pytest.mark.benchmark(group="loop-wall")
def test_wall_clock_busy(benchmark, tmp_path):
    """The same with two busy background processes (``while True: pass``) beside the run."""
    _wall_runs(benchmark, tmp_path, busy=2)


def _record_read_times(buf, sdt, n):
    """Best of 5 per read [s]: the structured copy and SeqRecord.read, alternated."""
    from forcectl.lab.simchild import SeqRecord

    rec = SeqRecord(buf, sdt, 0)
    arr = np.ndarray((1,), dtype=sdt, buffer=buf, offset=0)

    def structured():
        r = arr.copy()[0]
        return int(r["js_seq"]), float(r["t"]), r["q"].copy(), r["dq"].copy()

    def views():
        r = rec.read()
        return int(r["js_seq"]), float(r["t"]), r["q"].copy(), r["dq"].copy()

    best = {"structured": [], "views": []}
    pc = time.perf_counter
    for _ in range(5):
        for name, fn in (("structured", structured), ("views", views)):
            t0 = pc()
            for _ in range(n):
                fn()
            best[name].append((pc() - t0) / n)
    return min(best["structured"]), min(best["views"])


@pytest.mark.benchmark(group="loop-wall")
def test_simulator_record_read(benchmark):
    """One read of the simulator's state record as ``read_state`` uses it: a structured copy vs bytes + views.

    The structured copy is how the records were read before (``record.copy()[0]`` and field access on the
    ``np.void``); ``SeqRecord.read`` copies the bytes and returns field views made once. Alternated in one run.
    """
    from multiprocessing.shared_memory import SharedMemory

    from forcectl.lab.simchild import layouts

    sdt, cdt = layouts(6, 6)
    shm = SharedMemory(create=True, size=sdt.itemsize + cdt.itemsize)
    try:
        a, b = _record_read_times(shm.buf, sdt, 200 if benchmark.disabled else 5000)
    finally:
        shm.close()
        shm.unlink()
    print(
        f"\nstate record read + fields: structured copy {a * 1e6:.1f} us, bytes + views {b * 1e6:.1f} us "
        f"({a / b:.1f}x); load {os.getloadavg()[0]:.1f}"
    )
    benchmark.extra_info.update({"structured_us": a * 1e6, "views_us": b * 1e6})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
