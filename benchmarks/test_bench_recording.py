"""Per-tick cost of SessionRecorder: the Foxglove per-tick protobuf format against the chunked TickBatch baseline.

Each round writes one second of a simulated session at 500 Hz through ``write_flat`` (the path the
session runner takes), chunk encoding, compression and the 0.1 s flushes included; the rows are built
before the round (in ``setup``), so only the recorder is timed. Compare the groups' means in one run:
the per-tick cost is the mean divided by 500 (back to back: the writer's thread has no time between
ticks, so the calls wait for it as in a simulation faster than real time). The calling thread's CPU
time per tick (printed, and in ``extra_info``) is what a real-time loop feels: at 500 Hz the writer's
thread finishes a chunk long before the next tick; the CPU time of all threads (the writer's included)
is what the recording costs on the machine's cores. Before/after against another revision:
``benchmarks/recording_before_after.py``.
"""

import time
from pathlib import Path

import numpy as np
import pytest

import forcectl
from forcectl.io import SessionRecorder

TICKS = 500  # one second at 500 Hz
STRUCTS = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")


def _first_tick(rng):
    tick = {"t": 0.0}
    for name, n in (("q", 5), ("dq", 5), ("F_W", 6), ("F_D", 6), ("F_H", 6), ("F_T", 3)):
        tick[name] = rng.standard_normal(n)
    tick.update(force_norm=0.4, sigma=0.7, regime="contact", operating="tegmen", U=0.8)
    tick.update({f"d_{n}": 1e-3 for n in STRUCTS})
    tick.update(contact=True, drill_on=True)
    tick.update({f"injury_{n}": 0 for n in STRUCTS})
    tick.update(fault="", operating_true="tegmen", F_T_true=rng.standard_normal(3), region="antrum")
    tick["tip_patient"] = np.array([0.01, 0.02, 0.03])
    return tick


def _rows(rec, rng, t0):
    """One second of flat rows like the first one: floats redrawn, ``t`` advancing, strings kept."""
    proto = list(rec._rows[0]) if rec._rows else []  # noqa: SLF001 - the benchmark mirrors the first row
    floats = [i for i, v in enumerate(proto) if type(v) is float]
    t_index = list(rec.columns).index("t")
    noise = rng.standard_normal((TICKS, len(floats))).tolist()
    rows = []
    for k in range(TICKS):
        row = proto.copy()
        for j, i in enumerate(floats):
            row[i] = noise[k][j]
        row[t_index] = t0 + 0.002 * (k + 1)
        rows.append(row)
    return rows


@pytest.mark.parametrize("fmt", ["binary", "foxglove"])
@pytest.mark.benchmark(group="recording-write-flat")
def test_write_flat_one_second(benchmark, tmp_path, fmt):
    """Wall time of the calls (waits for the writer's thread included) and the calling thread's CPU time."""
    rng = np.random.default_rng(0)
    rec = SessionRecorder(tmp_path / f"{fmt}.mcap", {"bench": True}, tick_format=fmt)
    rec.write_tick(_first_tick(rng))
    state: dict = {"t": 0.0, "cpu_s": []}

    def setup():
        state["batch"] = _rows(rec, rng, state["t"])
        state["t"] += 0.002 * TICKS
        return (), {}

    def second():
        write = rec.write_flat
        c0, p0 = time.thread_time(), time.process_time()
        for row in state["batch"]:
            write(row)
        state["cpu_s"].append(time.thread_time() - c0)
        state.setdefault("all_s", []).append(time.process_time() - p0)

    benchmark.pedantic(second, setup=setup, rounds=15, iterations=1, warmup_rounds=1)
    rec.close()
    cpu, every = sorted(state["cpu_s"]), sorted(state["all_s"])
    benchmark.extra_info["calling_thread_cpu_us_per_tick_median"] = 1e6 * cpu[len(cpu) // 2] / TICKS
    benchmark.extra_info["calling_thread_cpu_us_per_tick_min"] = 1e6 * cpu[0] / TICKS
    benchmark.extra_info["all_threads_cpu_us_per_tick_median"] = 1e6 * every[len(every) // 2] / TICKS
    print(
        f"{fmt}: CPU per tick median: calling thread {1e6 * cpu[len(cpu) // 2] / TICKS:.2f} us, "
        f"all threads {1e6 * every[len(every) // 2] / TICKS:.2f} us"
    )
    assert rec.n_ticks > TICKS


@pytest.mark.benchmark(group="recording-write-flat")
def test_write_flat_one_second_drilling_the_scene(benchmark, tmp_path):
    """The Foxglove format with the scene: the tool frame from the REMS model and the bone carved every chunk.

    The tip sweeps through the phantom's bone in contact, so every chunk carves and the bone's
    thread re-meshes the touched tiles once a second (its CPU is not the calling thread's).
    """
    pytest.importorskip("skimage")
    from forcectl.admittance.kinematics import RobotModel
    from forcectl.twin.phantom import temporal_bone_phantom
    from forcectl.view.drilled import scene_options

    anatomy = temporal_bone_phantom(seed=0)
    lo, hi = anatomy.bounds()
    centre = (lo + hi) / 2
    rng = np.random.default_rng(0)
    rec = SessionRecorder(
        tmp_path / "scene.mcap", {"bench": True}, **scene_options(anatomy, 1e-3, robot=RobotModel.rems())
    )
    first = _first_tick(rng)
    first["tip_patient"] = centre.copy()
    rec.write_tick(first)
    tip = [list(rec.columns).index(f"tip_patient_{i}") for i in range(3)]
    state: dict = {"t": 0.0, "cpu_s": []}

    def setup():
        rows = _rows(rec, rng, state["t"])
        for k, row in enumerate(rows):  # a 6 mm/s sweep through the bone, a new voxel every few ticks
            s = (state["t"] + 0.002 * k) * 6e-3
            row[tip[0]], row[tip[1]], row[tip[2]] = centre[0] + 2e-3 * np.sin(s * 300), centre[1], hi[2] - 1e-3 - s
        state["batch"] = rows
        state["t"] += 0.002 * TICKS
        return (), {}

    def second():
        write = rec.write_flat
        c0 = time.thread_time()
        for row in state["batch"]:
            write(row)
        state["cpu_s"].append(time.thread_time() - c0)

    benchmark.pedantic(second, setup=setup, rounds=8, iterations=1, warmup_rounds=1)
    rec.close()
    cpu = sorted(state["cpu_s"])
    benchmark.extra_info["calling_thread_cpu_us_per_tick_median"] = 1e6 * cpu[len(cpu) // 2] / TICKS
    print(f"foxglove+scene: calling thread CPU per tick median {1e6 * cpu[len(cpu) // 2] / TICKS:.2f} us")
    assert rec.n_ticks > TICKS


@pytest.mark.benchmark(group="recording-scene-messages")
def test_scene_tool_messages_one_second(benchmark):
    """The 30 Hz tool and tip-transform messages of one second, in base axes and in the REMS's tool axes.

    Times :meth:`SceneWriter.tool_blocks` alone over chunks of 50 rows (the recorder's); the printed
    figures are the calling thread's CPU per tick [us], medians over the rounds, the two set-ups
    alternated. The same file run with ``PYTHONPATH`` at another tree compares revisions.
    """
    from forcectl.admittance.kinematics import RobotModel
    from forcectl.io.recording import flatten_tick
    from forcectl.io.scene import TF_TOPIC, TOOL_TOPIC, SceneWriter

    rng = np.random.default_rng(0)
    first = flatten_tick(_first_tick(rng))
    cols = list(first)
    proto = list(first.values())
    floats = [i for i, v in enumerate(proto) if type(v) is float]
    q_cols = [cols.index(f"q_{i}") for i in range(5)]
    rows = []
    for k, noise in enumerate(rng.standard_normal((TICKS, len(floats))).tolist()):
        row = proto.copy()
        for j, i in enumerate(floats):
            row[i] = noise[j]
        for i in q_cols:
            row[i] = 0.05 * row[i]  # joint positions near the neutral pose
        row[cols.index("t")] = 0.002 * (k + 1)
        rows.append(row)
    robot = RobotModel.rems()
    channels = {TF_TOPIC: 3, TOOL_TOPIC: 4}
    writers = {}
    for axes, rotation in (("base axes", None), ("REMS tool axes", lambda q: robot.tool_pose(q)[1])):
        writers[axes] = SceneWriter({"bench": True}, tool_rotation=rotation)
        writers[axes].set_columns(cols)

    def second(w):
        w._next_t = -np.inf  # noqa: SLF001 - replay the same second
        c0 = time.thread_time()
        n = sum(
            len(b.offsets) for lo in range(0, TICKS, 50) for b in w.tool_blocks(rows[lo : lo + 50], 0, channels, lo)
        )
        assert n == 2 * 30  # 30 Hz: a transform and a tool message each
        return time.thread_time() - c0

    times: dict[str, list[float]] = {axes: [] for axes in writers}
    for _ in range(40):
        for axes, w in writers.items():
            times[axes].append(second(w))
    benchmark.pedantic(second, args=(writers["REMS tool axes"],), rounds=5, iterations=1)
    for axes, ts in times.items():
        med = 1e6 * sorted(ts)[len(ts) // 2] / TICKS
        benchmark.extra_info[f"{axes}: calling thread us per tick"] = med
        print(f"\nscene tool messages, {axes}: {med:.3f} us per tick (calling thread, median of {len(ts)})", end="")
        print(f" [forcectl from {Path(forcectl.__file__).parent}]")
