"""The world's physics step (compiled kernel) against its previous implementations, in one process.

python -m pytest benchmarks/test_bench_world.py --benchmark-enable -q -s

Two baselines, loaded from git into temporary modules (without git history the
comparisons are skipped): forcectl/sim/world.py as of BASELINE_REV (the NumPy
step, before the kernel) and the world of PACKED_REV (the kernel on a packed
float buffer with integer offsets, before the named records; its unvalidated
``step_unchecked`` path, which the runner used then). Three cases: a replay of
the tip trajectory that a novice assisted session feeds its world (contact
about 95 % of the steps), a groove cut into new cortical bone, and free space.
Each prints the mean and median per step and their ratios; rounds alternate
between the implementations so machine load hits them alike. The last test runs
a whole 20 s session with the tree of PACKED_REV and with this tree, in
alternating child processes, and checks that both sessions are the same.
"""

import importlib.util
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import forcectl.sim.world as world_mod
from forcectl.sim import run_session
from forcectl.sim.world import DrillingWorld
from forcectl.twin.phantom import temporal_bone_phantom

BASELINE_REV = "aa14ac3"  # last commit with the NumPy step
PACKED_REV = "5e5d02e"  # last commit with the packed float buffer (F_* / I_* offsets) and step_unchecked
ROOT = Path(__file__).resolve().parents[1]
ZERO = np.zeros(3)


def _git_show(rev, path):
    try:
        return subprocess.run(
            ["git", "show", f"{rev}:{path}"], cwd=ROOT, capture_output=True, text=True, check=True, timeout=30
        ).stdout
    except (OSError, subprocess.SubprocessError):
        pytest.skip(f"baseline {rev} not in this checkout's history")


def _module(name, src, origin):
    full = f"forcectl.sim.{name}"
    spec = importlib.util.spec_from_loader(full, loader=None)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "forcectl.sim"
    sys.modules[full] = mod
    exec(compile(src, origin, "exec"), mod.__dict__)
    return mod


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def baseline():
    """The NumPy world of BASELINE_REV."""
    src = _git_show(BASELINE_REV, "forcectl/sim/world.py")
    return _module("_world_baseline", src, f"<{BASELINE_REV}:forcectl/sim/world.py>")


@pytest.fixture(scope="module")
def packed():
    """The packed-buffer world of PACKED_REV (its world.py and world_kernel.py)."""
    kernel = _git_show(PACKED_REV, "forcectl/sim/world_kernel.py")
    world = _git_show(PACKED_REV, "forcectl/sim/world.py")
    _module("_world_packed_kernel", kernel, f"<{PACKED_REV}:forcectl/sim/world_kernel.py>")
    world = world.replace("from .world_kernel import", "from ._world_packed_kernel import")
    return _module("_world_packed", world, f"<{PACKED_REV}:forcectl/sim/world.py>")


def named(world):
    """This tree's world: its one validated step, a :class:`Contact` per step."""
    return lambda t, dt, c, on: world.step(t, dt, c, ZERO, on)


def unchecked(world):
    """A baseline world's unvalidated hot path (what the runner called then)."""
    return world.step_unchecked


@pytest.fixture(scope="module")
def session_trajectory(phantom, request):
    """(t, dt, tip, drill_on) of every physics step of a short novice assisted session."""
    cfg = request.config
    disabled = cfg.getoption("benchmark_disable") and not cfg.getoption("benchmark_enable")
    steps = []
    orig = world_mod.DrillingWorld.step

    def recording(self, t, dt, c, v, drill_on):
        steps.append((t, dt, np.array(c, dtype=np.float64), bool(drill_on)))
        return orig(self, t, dt, c, v, drill_on)

    world_mod.DrillingWorld.step = recording
    try:
        run_session(phantom, "novice", True, seed=0, duration=1.0 if disabled else 10.0, progress=False)
    finally:
        world_mod.DrillingWorld.step = orig
    return steps[1:]  # the first is the world's own warm-up step far outside the volume


def replay(world, steps, stepper):
    """Mean and median wall time per step [us], and the normal forces."""
    ts = np.empty(len(steps))
    F = np.empty(len(steps))
    st = stepper(world)
    pc = time.perf_counter
    for k, (t, dt, c, on) in enumerate(steps):
        a = pc()
        F[k] = st(t, dt, c, on).normal_force
        ts[k] = pc() - a
    return ts.mean() * 1e6, float(np.median(ts)) * 1e6, F


def compare(name, makers, steps, rounds, benchmark):
    """Replay ``steps`` on a fresh world of each implementation (``makers``: key -> (make, stepper)), alternating."""
    res = {key: [] for key in makers}
    forces = {}
    for _ in range(rounds):
        for key, (make, stepper) in makers.items():
            mean, med, F = replay(make(), steps, stepper)
            res[key].append((mean, med))
            forces[key] = F
    med = {key: np.median(np.array(v), axis=0) for key, v in res.items()}
    new = med["new"]
    parts = [f"{key} mean {m[0]:.2f} us, median {m[1]:.2f} us" for key, m in med.items()]
    ratios = [
        f"{key}/new mean {m[0] / new[0]:.2f}x, median {m[1] / new[1]:.2f}x" for key, m in med.items() if key != "new"
    ]
    print(f"\n{name} ({len(steps)} steps, median of {rounds} rounds): " + " | ".join(parts) + " | " + ", ".join(ratios))
    for key, m in med.items():
        benchmark.extra_info.update({f"{key}_mean_us": m[0], f"{key}_median_us": m[1]})
    make, stepper = makers["new"]
    benchmark.pedantic(lambda: replay(make(), steps, stepper), rounds=1, iterations=1)
    return forces


def implementations(phantom, baseline, packed):
    return {
        "new": (lambda: DrillingWorld(phantom), named),
        "packed": (lambda: packed.DrillingWorld(phantom), unchecked),
        "old": (lambda: baseline.DrillingWorld(phantom), unchecked),
    }


@pytest.mark.benchmark(group="world")
def test_world_session_replay(benchmark, phantom, baseline, packed, session_trajectory):
    """The steps a session feeds its world, replayed on a fresh world of each implementation."""
    forces = compare(
        "session replay",
        implementations(phantom, baseline, packed),
        session_trajectory,
        1 if benchmark.disabled else 3,
        benchmark,
    )
    assert np.allclose(forces["new"], forces["old"], rtol=1e-9, atol=1e-12)
    assert np.array_equal(forces["new"], forces["packed"])  # the named records change no bit
    assert np.mean(forces["new"] > 0) > 0.5


def groove(n):
    """2 mm/s along x with the burr bottom 0.3 mm under the cortical surface z = 0: new bone ahead at every step."""
    p = np.array([-6e-3, -3e-3, 0.7e-3])
    out = []
    for k in range(n):
        p = p + (2e-6, 0.0, 0.0)
        out.append(((k + 1) * 1e-3, 1e-3, p, True))
    return out


@pytest.mark.benchmark(group="world")
def test_world_step_in_contact(benchmark, phantom, baseline, packed):
    steps = groove(300 if benchmark.disabled else 3000)
    forces = compare(
        "contact, new cortical bone",
        implementations(phantom, baseline, packed),
        steps,
        1 if benchmark.disabled else 5,
        benchmark,
    )
    assert np.allclose(forces["new"], forces["old"], rtol=1e-9, atol=1e-12)
    assert np.array_equal(forces["new"], forces["packed"])
    assert np.mean(forces["new"] > 0) > 0.95


@pytest.mark.benchmark(group="world")
def test_world_step_free_space(benchmark, phantom, baseline, packed):
    p = np.array([7.4e-3, 1.6e-3, 5e-3])
    steps = [((k + 1) * 1e-3, 1e-3, p, True) for k in range(2000 if benchmark.disabled else 50000)]
    forces = compare(
        "free space",
        implementations(phantom, baseline, packed),
        steps,
        1 if benchmark.disabled else 5,
        benchmark,
    )
    assert all(np.all(f == 0.0) for f in forces.values())


def stepping_unchecked(cls):
    """A baseline world class whose ``step`` is its ``step_unchecked`` (how the runner stepped it then)."""

    class Unchecked(cls):
        def step(self, t, dt, tip_position, tip_velocity, drill_on):
            return self.step_unchecked(t, dt, tip_position, drill_on)

    return Unchecked


@pytest.mark.benchmark(group="world")
def test_world_inside_a_session(benchmark, phantom, baseline, packed, monkeypatch):
    """The runner's own 'world' timing (ms wall per simulated second), with each implementation in the runner.

    Rounds alternate between the implementations; the median and the minimum (the least disturbed by
    the other processes of a shared machine) are printed.
    """
    import forcectl.sim.backends as runner_mod  # the session builds its world there

    duration = 1.0 if benchmark.disabled else 10.0
    rounds = 1 if benchmark.disabled else 2
    classes = {
        "new": DrillingWorld,
        "packed": stepping_unchecked(packed.DrillingWorld),
        "old": stepping_unchecked(baseline.DrillingWorld),
    }
    out = {key: [] for key in classes}
    results = {}
    for _ in range(rounds):
        for key, cls in classes.items():
            monkeypatch.setattr(runner_mod, "DrillingWorld", cls)
            res = run_session(phantom, "novice", True, seed=0, duration=duration, progress=False)
            out[key].append(res.timings_s["world"] / duration * 1e3)
            results[key] = res
    monkeypatch.setattr(runner_mod, "DrillingWorld", DrillingWorld)
    med = {key: float(np.median(v)) for key, v in out.items()}
    low = {key: min(v) for key, v in out.items()}
    print(
        f"\nworld inside a {duration:.0f} s session ({rounds} rounds), ms per simulated s = us per step: "
        + " | ".join(f"{key} median {med[key]:.2f}, min {low[key]:.2f}" for key in classes)
        + " | "
        + ", ".join(
            f"{key}/new median {med[key] / med['new']:.2f}x, min {low[key] / low['new']:.2f}x"
            for key in classes
            if key != "new"
        )
    )
    benchmark.extra_info.update({f"{key}_ms_per_sim_s": v for key, v in out.items()})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
    a, b, c = results["new"], results["old"], results["packed"]
    assert a.injury_voxels == b.injury_voxels == c.injury_voxels
    assert a.removed_volume_mm3 == pytest.approx(b.removed_volume_mm3, rel=1e-6, abs=1e-9)
    assert a.removed_volume_mm3 == c.removed_volume_mm3 and a.mean_sigma == c.mean_sigma


_SESSION = textwrap.dedent(
    """
    import json, sys, time
    import numpy as np
    import forcectl
    from forcectl.sim import run_session
    from forcectl.twin.phantom import temporal_bone_phantom
    phantom = temporal_bone_phantom()
    run_session(phantom, "novice", True, seed=0, duration=0.2, progress=False)  # kernels loaded
    cpu, wall = time.process_time(), time.perf_counter()
    res = run_session(phantom, "novice", True, seed=0, duration=float(sys.argv[1]), progress=False)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    print(json.dumps({"file": forcectl.__file__, "cpu_s": cpu, "wall_s": wall, "world_s": res.timings_s["world"],
                      "surgeon_s": res.timings_s["surgeon"], "injury": res.injury_voxels,
                      "removed": res.removed_volume_mm3, "sigma": res.mean_sigma, "ticks": res.n_ticks}))
    """
)


def _tree(rev):
    """The package of ``rev`` extracted once into a folder of its own (its kernels cached there by numba)."""
    folder = Path(tempfile.gettempdir()) / f"forcectl-tree-{rev}"
    if not (folder / "forcectl" / "__init__.py").is_file():
        archive = folder.with_suffix(".tar")
        try:
            with archive.open("wb") as fh:
                subprocess.run(["git", "archive", rev, "forcectl"], cwd=ROOT, stdout=fh, check=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            pytest.skip(f"{rev} not in this checkout's history")
        with tarfile.open(archive) as tar:
            tar.extractall(folder, filter="data")
        archive.unlink()
    return folder


@pytest.mark.benchmark(group="world")
def test_session_before_and_after(benchmark):
    """A whole 20 s novice assisted session with the tree of PACKED_REV and with this one, in alternating processes.

    CPU time of ``run_session`` (``time.process_time``, the kernels loaded by a short session first) and
    the runner's world and surgeon timings; both trees must give the same session.
    """
    duration = 1.0 if benchmark.disabled else 20.0
    rounds = 1 if benchmark.disabled else 3
    trees = {"before": _tree(PACKED_REV), "after": ROOT}
    out = {key: [] for key in trees}
    for _ in range(rounds):
        for key, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=str(tree))
            run = subprocess.run(  # in the tree's folder: `python -c` puts the working folder first on sys.path
                [sys.executable, "-c", _SESSION, str(duration)],
                env=env,
                cwd=tree,
                capture_output=True,
                text=True,
                timeout=1800,
            )
            assert run.returncode == 0, run.stderr[-2000:]
            res = json.loads(run.stdout.strip().splitlines()[-1])
            assert Path(res["file"]).resolve().is_relative_to(tree.resolve())
            out[key].append(res)
    for k in ("injury", "removed", "sigma", "ticks"):
        assert out["before"][-1][k] == out["after"][-1][k], k  # the same session, bit for bit
    med = {
        key: {k: float(np.median([r[k] for r in v])) for k in ("cpu_s", "wall_s", "world_s", "surgeon_s")}
        for key, v in out.items()
    }
    print(
        f"\n{duration:.0f} s session, median of {rounds} alternating rounds: "
        + " | ".join(f"{key}: " + ", ".join(f"{k} {v:.3f}" for k, v in m.items()) for key, m in med.items())
        + f" | after/before CPU {med['after']['cpu_s'] / med['before']['cpu_s']:.3f}"
    )
    benchmark.extra_info.update({key: v for key, v in out.items()})
    benchmark.pedantic(lambda: None, rounds=1, iterations=1)
