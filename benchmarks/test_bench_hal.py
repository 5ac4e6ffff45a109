"""The simulated hardware, estimation and surgeon on the session's hot path, against their pre-kernel versions.

python -m pytest benchmarks/test_bench_hal.py --benchmark-enable -q -s

The baseline is the same classes at commit ``BASELINE`` (before the compiled
kernels), loaded from git into this process, so both run on the same machine
state. ``hal-second`` times one simulated second of the runner's calls into
this part (1000 physics steps: ``advance``, ``true_state``, ``hand_wrench``;
200 sensor feeds: true wrist/drill wrench + ``set_truth`` x 2; 500 control
ticks: ``read_state``, ``sample`` x 2, ``ForceEstimator.update``,
``command_velocity``). ``test_per_call_ratios`` prints the median of every call,
old and new, and their ratio. With benchmarks disabled (the suite's default)
everything runs once on a short stretch.
"""

import math
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

import forcectl.hal.estimation as est_new
import forcectl.hal.sim_rems as rems_new
import forcectl.hal.sim_sensors as sens_new
import forcectl.sim.surgeons as surg_new
from forcectl.admittance import RobotModel
from forcectl.hal.wrench import WrenchModel, sensor_truth, sensor_truth_q
from forcectl.sim.plan import DrillingPlan
from forcectl.twin.phantom import temporal_bone_phantom

BASELINE = "aa14ac3"  # the last commit before the hal kernels
ROOT = Path(__file__).resolve().parents[1]
MODEL = RobotModel.rems()


def _load_baseline(path, package):
    try:
        src = subprocess.run(
            ["git", "show", f"{BASELINE}:{path}"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"baseline {BASELINE}:{path} not available ({exc})")
    name = f"{package}._baseline_{Path(path).stem}"
    mod = types.ModuleType(name)
    mod.__package__ = package
    sys.modules[name] = mod  # dataclasses look their module up
    exec(compile(src, f"{BASELINE}:{path}", "exec"), mod.__dict__)
    return mod


@pytest.fixture(scope="module")
def versions():
    old = types.SimpleNamespace(
        rems=_load_baseline("forcectl/hal/sim_rems.py", "forcectl.hal"),
        sens=_load_baseline("forcectl/hal/sim_sensors.py", "forcectl.hal"),
        est=_load_baseline("forcectl/hal/estimation.py", "forcectl.hal"),
        surg=_load_baseline("forcectl/sim/surgeons.py", "forcectl.sim"),
        runner=_load_baseline("forcectl/sim/runner.py", "forcectl.sim"),  # its float-level wrist_truth
        new_truth=False,
    )
    new = types.SimpleNamespace(rems=rems_new, sens=sens_new, est=est_new, surg=surg_new, new_truth=True)
    fused = types.SimpleNamespace(**{**vars(new), "fused": True})
    return {"baseline": old, "kernels": new, "fused": fused}


@pytest.fixture(scope="module")
def plan():
    return DrillingPlan.from_anatomy(temporal_bone_phantom(), burr_radius=1e-3)


class Rig:
    """The runner's calls into the hal and the surgeon, on one version of the classes."""

    def __init__(self, v, plan):
        self.v = v
        self.robot = v.rems.SimulatedREMS(MODEL, seed=7)
        self.hand = v.surg.SimulatedSurgeon(v.surg.surgeon_profile("novice"), plan, np.random.default_rng(3))
        self.wrist = v.sens.SimulatedWristSensor(seed=11)
        self.drill = v.sens.SimulatedDrillSensor(seed=12)
        self.wm = WrenchModel(MODEL)
        self.est = v.est.ForceEstimator(MODEL, tool_mass=self.wm.tool.mass, tool_com=self.wm.tool.com)
        self.mg = tuple((self.wm.tool.mass * self.wm.tool.gravity).tolist())
        self.com = tuple(np.asarray(self.wm.tool.com).tolist())
        self.W, self.D = np.zeros(6), np.zeros(6)
        # the sensor-truth kernels' arguments (the simulator's compiled feed)
        self.kin = MODEL.kernel_tables(self.wm.sensor_frame)
        self.mg_a = np.asarray(self.wm.tool.mass * self.wm.tool.gravity, dtype=np.float64)
        self.com_a = np.ascontiguousarray(self.wm.tool.com, dtype=np.float64)
        self.pose = np.empty((4, 3))
        self.fused = getattr(v, "fused", False)
        self.p_T, self.R_T = np.empty(3), np.empty((3, 3))
        self.t = 0.0
        self.k = 0
        self.felt = 0.0
        self.times = {}
        wl, dl = [], []
        for _ in range(100):  # tare: robot still, nobody holding the tool
            self.t += 1e-3
            self.robot.advance(1e-3)
            if round(self.t * 1000) % 5 == 0:
                self.sense(self.robot.true_state.q, np.zeros(6), np.zeros(3), timed=False)
                wl.append(self.wrist.latest())
                dl.append(self.drill.latest())
        st = self.robot.true_state
        self.est.tare(st.q, [w for w in wl[-8:] if w], [d for d in dl[-8:] if d], dq=st.dq)
        self.p_prev = np.asarray(MODEL.tool_pose(st.q)[0])

    def _time(self, key, dt_ns):
        self.times.setdefault(key, []).append(dt_ns)

    def sense(self, q, F_H, F_T, timed=True):
        pc = time.perf_counter_ns
        if self.fused:  # the tool pose is at hand (advance_with_pose), the sensor pose comes from q
            a = pc()
            sensor_truth_q(q, *self.kin, self.p_T, self.R_T, F_H, F_T, self.mg_a, self.com_a, self.pose, self.W, self.D)
            W, D = self.W, self.D
            b = pc()
            self._time("frame_pose + sensor truth", b - a)
            self.wrist.set_truth(self.t, W)
            c = pc()
            self.drill.set_truth(self.t, D)
            d = pc()
            if timed:
                self._time("set_truth wrist", c - b)
                self._time("set_truth drill", d - c)
            return
        a0 = pc()
        p_S, R_S = MODEL.frame_pose(q, self.wm.sensor_frame)
        a1 = pc()
        p_T, R_T = MODEL.tool_pose(q)  # the runner has it from the physics step: not timed
        a = pc()
        if self.v.new_truth:
            sensor_truth(p_S, R_S, p_T, R_T, F_H, F_T, self.mg_a, self.com_a, self.W, self.D)
            W, D = self.W, self.D
        else:
            W = self.v.runner.wrist_truth(p_S, R_S, p_T, F_H, F_T, self.mg, self.com)
            D = np.zeros(6)
            D[:3] = R_T.T @ F_T
        b = pc()
        self.wrist.set_truth(self.t, W)
        c = pc()
        self.drill.set_truth(self.t, D)
        d = pc()
        if timed:
            self._time("frame_pose + sensor truth", (a1 - a0) + (b - a))
            self._time("set_truth wrist", c - b)
            self._time("set_truth drill", d - c)

    def run(self, steps, timed=True):
        pc = time.perf_counter_ns
        robot, hand, wrist, drill, est = self.robot, self.hand, self.wrist, self.drill, self.est
        for _ in range(steps):
            self.k += 1
            self.t += 1e-3
            t = self.t
            a = pc()
            if self.fused:
                q = robot.advance_with_pose(1e-3, self.p_T, self.R_T)
                p = self.p_T.copy()
            else:
                robot.advance(1e-3)
                q = robot.true_state.q
                p = np.asarray(MODEL.tool_pose(q)[0])
            b = pc()
            v = (p - self.p_prev) * 1000.0
            self.p_prev = p
            d = pc()
            F_H = hand.hand_wrench(t, p, v, self.felt)
            e = pc()
            F_T = np.array([0.0, 0.0, 0.5 + 0.5 * math.sin(7 * t)])
            self.felt = float(F_T[2])
            if timed:
                self._time("advance + true_state + tool_pose", b - a)
                self._time("hand_wrench", e - d)
            if self.k % 5 == 0:
                self.sense(q, F_H, F_T, timed)
            if self.k % 2:
                continue
            a = pc()
            js = robot.read_state()
            b = pc()
            ws = wrist.sample(t)
            ds = drill.sample(t)
            c = pc()
            fe = est.update(t, js.q, ws, ds)
            d = pc()
            dq = np.array([fe.F_H[0], fe.F_H[1], fe.F_H[2], 0.0, 0.0]) * 1e-3
            d2 = pc()
            robot.command_velocity(dq, t)
            e = pc()
            if timed:
                self._time("read_state", b - a)
                self._time("sample x 2", c - b)
                self._time("estimator.update", d - c)
                self._time("command_velocity", e - d2)


@pytest.mark.parametrize("version", ["baseline", "kernels", "fused"])
@pytest.mark.benchmark(group="hal-second")
def test_one_simulated_second_of_hal_calls(benchmark, versions, plan, version):
    rig = Rig(versions[version], plan)
    rig.run(200, timed=False)  # warm-up: kernels compiled or loaded
    steps = 1000 if benchmark.enabled else 50
    benchmark.pedantic(rig.run, args=(steps, False), rounds=15, iterations=1)
    assert np.isfinite(rig.robot.true_state.q).all()


def test_per_call_ratios(versions, plan, request):
    enabled = request.config.getoption("benchmark_enable", False)
    rigs = {name: Rig(v, plan) for name, v in versions.items()}
    for rig in rigs.values():
        rig.run(300, timed=False)
    steps = 4000 if enabled else 100
    for _ in range(steps // 100):  # interleaved, so both see the same machine load
        for rig in rigs.values():
            rig.run(100)
    base, new, fused = (rigs[k].times for k in ("baseline", "kernels", "fused"))
    print(
        f"\nper call, median over {steps} physics steps [us]: baseline | kernels (ratio) | fused entry points (ratio)"
    )
    for key in base:
        b, n, f = (np.median(x[key]) / 1e3 for x in (base, new, fused))
        print(f"  {key:34s} {b:7.2f} | {n:6.2f} ({b / n:4.1f}x) | {f:6.2f} ({b / f:4.1f}x)")
    tb, tn, tf = (sum(np.sum(v) for v in x.values()) / 1e6 / (steps / 1000) for x in (base, new, fused))
    print(f"  total [ms per simulated second]: {tb:.1f} | {tn:.1f} ({tb / tn:.1f}x) | {tf:.1f} ({tb / tf:.1f}x)")
    assert set(base) == set(new) == set(fused)


PACKED_SENSORS = "5e5d02e"  # the last commit with the sensors' packed state array (rows addressed by offsets)


def _packed_sensor_module():
    """``forcectl.hal.sim_sensors`` at :data:`PACKED_SENSORS`, loaded from git into this process."""
    name = "forcectl.hal._packed_sim_sensors"
    if name in sys.modules:
        return sys.modules[name]
    try:
        src = subprocess.run(
            ["git", "show", f"{PACKED_SENSORS}:forcectl/hal/sim_sensors.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"baseline {PACKED_SENSORS} not available ({exc})")
    # that version built its samples through WrenchSample.unchecked, since removed: the constructor takes
    # the same arguments in the same order (and costs the same within 2 %), so the baseline uses it
    src = src.replace("WrenchSample.unchecked", "WrenchSample")
    mod = types.ModuleType(name)
    mod.__package__ = "forcectl.hal"
    sys.modules[name] = mod
    exec(compile(src, f"{PACKED_SENSORS}:forcectl/hal/sim_sensors.py", "exec"), mod.__dict__)
    return mod


def _sensor_feed(mod, n, **kw):
    """A wrist sensor of module ``mod`` (defaults: noise, bias drift) and ``n`` 1 kHz truth feeds."""
    sensor = mod.SimulatedWristSensor(seed=3, **kw)
    rng = np.random.default_rng(11)
    truths = [np.ascontiguousarray(w) for w in rng.normal(0.0, 5.0, (n, 6))]
    return sensor, [(1e-3 * k, truths[k]) for k in range(n)]


def _samples(sensor, feed):
    out = []
    for t, w in feed:
        s = sensor.set_truth(t, w)
        if s is not None and (not out or s is not out[-1]):
            out.append(s)
    return out


@pytest.mark.parametrize("version", ["packed", "named"])
@pytest.mark.benchmark(group="sensor-state")
def test_sensor_set_truth_packed_vs_named_state(benchmark, version):
    """1 kHz ``set_truth`` calls (a 200 Hz measurement on every fifth) with the packed and the named record.

    Both first give the same samples, bit for bit, over 2 s with faults (spike,
    NaN, stuck, dropout) and with random drops, and the same tare.
    """
    old = _packed_sensor_module()
    faults = lambda mod: [  # noqa: E731
        mod.Fault("spike", 0.2, 0.05, element=2, magnitude=3.0),
        mod.Fault("nan", 0.5, 0.0, element=1),
        mod.Fault("stuck", 0.9, 0.03),
        mod.Fault("dropout", 1.3, 0.02),
    ]
    for kw in ({}, {"drop_rate": 0.1}):
        a_s, feed = _sensor_feed(old, 2000, faults=faults(old), **kw)
        b_s, _ = _sensor_feed(sens_new, 2000, faults=faults(sens_new), **kw)
        a, b = _samples(a_s, feed), _samples(b_s, feed)
        assert len(a) == len(b) > 300
        for x, y in zip(a, b, strict=True):
            assert (x.t, x.seq, x.status) == (y.t, y.seq, y.status)
            np.testing.assert_array_equal(x.wrench, y.wrench)
        a_s.tare()
        b_s.tare()
        np.testing.assert_array_equal(a_s.tare_offset, b_s.tare_offset)
    n = 20_500 if benchmark.enabled else 600
    sensor, feed = _sensor_feed(old if version == "packed" else sens_new, n)
    _samples(sensor, feed[:400])  # warm-up: kernels compiled or loaded
    it = iter(feed[400:])

    def call():
        t, w = next(it)
        return sensor.set_truth(t, w)

    rounds = n - 450
    benchmark.pedantic(call, rounds=rounds, iterations=1, warmup_rounds=0)
    assert sensor.n_measured > rounds // 6
