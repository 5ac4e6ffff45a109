"""A simulated session against real time, and the controller tick inside it, each with a baseline.

python -m pytest benchmarks/test_bench_session.py --benchmark-enable -q -s

With benchmarks disabled (the suite's default) every test runs once on a short
session so the file stays quick as a plain test.
"""

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.sim import DrillingPlan, DrillingWorld, run_session
from forcectl.twin import DigitalTwin
from forcectl.twin.phantom import temporal_bone_phantom

FULL_S = 60.0  # simulated seconds of the benchmarked session
SHORT_S = 0.5  # simulated seconds when benchmarks are disabled
ZERO = np.zeros(3)  # tip velocity (checked, not used by the contact model)


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def plan(phantom):
    return DrillingPlan.from_anatomy(phantom)


def report(name, res):
    split = {k: v / res.duration_s * 1e3 for k, v in res.timings_s.items()}  # ms per simulated second
    ctl = {k: v / max(res.n_ticks, 1) * 1e6 for k, v in res.controller_timings_s.items()}  # us per tick
    print(
        f"\n{name}: {res.duration_s:.0f} s simulated in {res.wall_time_s:.2f} s = {res.realtime_factor:.2f}x real time"
    )
    print("  ms per simulated second: " + ", ".join(f"{k} {v:.1f}" for k, v in split.items()))
    print("  controller us per tick (mean): " + ", ".join(f"{k} {v:.1f}" for k, v in ctl.items()))


@pytest.mark.benchmark(group="session")
def test_session_novice_assisted(benchmark, phantom, plan, tmp_path):
    """The headline figure: 60 s, phantom, novice, assistance on, recorded."""
    duration = SHORT_S if benchmark.disabled else FULL_S
    out = {}

    def run():
        out["res"] = run_session(
            phantom, "novice", True, seed=0, duration=duration, recording=tmp_path / "s.mcap", plan=plan, progress=False
        )

    benchmark.pedantic(run, rounds=1, iterations=1)
    res = out["res"]
    assert res.n_ticks == round(duration * 500)
    benchmark.extra_info["realtime_factor"] = res.realtime_factor
    benchmark.extra_info["ms_per_sim_s"] = {k: v / duration * 1e3 for k, v in res.timings_s.items()}
    report("assisted, recorded", res)


@pytest.mark.benchmark(group="session")
def test_session_baseline_unassisted_unrecorded(benchmark, phantom, plan):
    """Baseline in the same run: the same session without assistance and without a recording."""
    duration = SHORT_S if benchmark.disabled else FULL_S
    out = {}

    def run():
        out["res"] = run_session(phantom, "novice", False, seed=0, duration=duration, plan=plan, progress=False)

    benchmark.pedantic(run, rounds=1, iterations=1)
    report("unassisted, not recorded", out["res"])


def _tick_setup(phantom, twin_on):
    """A controller in contact with bone: the tip 0.2 mm into the cortical shell."""
    model = RobotModel.rems()
    q = np.array(model.q_neutral, dtype=np.float64)
    tip, _ = model.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)  # patient_from_base: tip at z = 0.8 mm
    twin = DigitalTwin(phantom, registration=T) if twin_on else None
    ctl = SituationalAwareController(model, twin=twin, assist=True)
    ctl.engage(0.0, q)
    return ctl, q


@pytest.mark.benchmark(group="controller-tick")
def test_controller_tick_with_twin(benchmark, phantom):
    """Twin (distances, classification, drilling) + gains + solver, as inside the session."""
    ctl, q = _tick_setup(phantom, True)
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    t = [0.0]

    def tick():
        t[0] += 2e-3
        return ctl.step(t[0], q, F_H, F_T)

    for _ in range(200):  # load every kernel before pytest-benchmark calibrates its rounds
        tick()
    res = benchmark(tick)
    assert res.fault is None and res.operating is not None


@pytest.mark.benchmark(group="controller-tick")
def test_estimation_and_controller_tick_with_twin(benchmark, phantom):
    """The issue's tick: estimation (from raw wrist and drill samples) + twin + gains + QP, with safety.

    Also timed: feeding the two simulated sensors (``set_truth``, about 4 us each
    when a sample is due), so this is an upper bound of estimation + controller.
    Sensor samples come from the simulated sensors at 200 Hz on a constant truth
    (hand pushing down 1 N, 0.9 N of tissue force); between samples the
    estimator predicts, as in a session.
    """
    from forcectl.hal import SimulatedDrillSensor, SimulatedWristSensor
    from forcectl.hal.estimation import ForceEstimator
    from forcectl.hal.wrench import WrenchModel
    from forcectl.safety import SafetySupervisor

    model = RobotModel.rems()
    q = np.array(model.q_neutral, dtype=np.float64)
    tip, _ = model.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)  # tip 0.2 mm into the cortical shell
    wm = WrenchModel(model)
    wrist, drill = SimulatedWristSensor(seed=1), SimulatedDrillSensor(seed=2)
    sup = SafetySupervisor.for_model(
        model,
        None,
        2e-3,
        sensors=(wrist.name, drill.name),
        calibrated_ranges={wrist.name: wrist.calibrated_range, drill.name: drill.calibrated_range},
        n_structures=len(phantom.structures),
    )
    ctl = SituationalAwareController(model, twin=DigitalTwin(phantom, registration=T), assist=True, safety=sup)
    est = ForceEstimator(model, tool_mass=wm.tool.mass, tool_com=wm.tool.com)
    W0, D0 = wm.wrist(q, np.zeros(6), np.zeros(3)), wm.drill(q, np.zeros(3))
    tare_w, tare_d = [], []
    for k in range(1, 41):  # 0.2 s of tare, nobody holding the tool
        tare_w.append(wrist.set_truth(k * 5e-3, W0))
        tare_d.append(drill.set_truth(k * 5e-3, D0))
    est.tare(q, [s for s in tare_w if s is not None][-8:], [s for s in tare_d if s is not None][-8:])
    sup.mark_tared(wrist.name, np.zeros(model.nv))
    sup.mark_tared(drill.name, np.zeros(model.nv))
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    W, D = wm.wrist(q, F_H, F_T), wm.drill(q, F_T)
    t = [0.2]
    ctl.engage(t[0], q)
    names = (wrist.name, drill.name)

    def tick():
        t[0] += 2e-3
        ws, ds = wrist.set_truth(t[0], W), drill.set_truth(t[0], D)
        e = est.update(t[0], q, ws, ds)
        return ctl.step(t[0], q, e.F_H, e.F_T, samples={names[0]: ws, names[1]: ds})

    for _ in range(200):  # settle the filter and load every kernel before timing
        tick()
    res = benchmark(tick)
    assert res.fault is None and res.operating is not None


@pytest.mark.benchmark(group="controller-tick")
def test_controller_tick_baseline_given_distances(benchmark, phantom):
    """Baseline: the same tick with the distances given (no twin): the twin's share is the difference."""
    ctl, q = _tick_setup(phantom, False)
    F_H = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0])
    F_T = np.array([0.0, 0.0, 0.9])
    d = np.array([2e-3, 2e-3, 2e-3, -0.2e-3, 1e-3])
    t = [0.0]

    def tick():
        t[0] += 2e-3
        return ctl.step(t[0], q, F_H, F_T, d)

    res = benchmark(tick)
    assert res.fault is None and res.operating == "cortical_bone"


@pytest.mark.benchmark(group="world-step")
def test_world_step_in_contact(benchmark, phantom):
    """One 1 kHz physics step of the true world while cutting a groove in the cortical shell."""
    world = DrillingWorld(phantom)
    p = np.array([-6e-3, -3e-3, 0.7e-3])  # burr bottom 0.3 mm under the surface z = 0
    t = [0.0]
    contacts = []

    def step():
        t[0] += 1e-3
        p[0] += 2e-6  # 2 mm/s along x: always new bone ahead
        c = world.step(t[0], 1e-3, p, ZERO, True)
        contacts.append(c.in_contact)
        return c

    benchmark.pedantic(step, rounds=3000, iterations=1, warmup_rounds=200)
    assert np.mean(contacts) > 0.95


@pytest.mark.benchmark(group="world-step")
def test_world_step_free_space_baseline(benchmark, phantom):
    """Baseline: the same step in air above the bone (the coarse occupancy check only)."""
    world = DrillingWorld(phantom)
    p = np.array([7.4e-3, 1.6e-3, 5e-3])
    c = benchmark(world.step, 0.0, 1e-3, p, ZERO, True)
    assert not c.in_contact
