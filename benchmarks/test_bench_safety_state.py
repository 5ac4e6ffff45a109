"""The safety layer's named state against the packed-buffer layout it replaced, in the same run.

python -m pytest benchmarks/test_bench_safety_state.py --benchmark-enable -q

The baseline is ``forcectl/safety`` as of commit ``BASELINE`` (packed float
buffers addressed by offsets, type-sniffing fast paths), read from git and
imported beside the current package as ``forcectl._safety_baseline``; the
first named version (commit ``FIRST_NAMED``: 19 kernel arguments, fresh arrays
per tick) likewise as ``forcectl._safety_first_named``, and the named version
at the start of the seventh session (commit ``SESSION_START``) as
``forcectl._safety_session_start``; all run the same ticks. Groups (compare
medians within a group):

* ``safety-state-tick``: ``SafetySupervisor.check`` + ``finish`` per tick, two
  sensors, read-only q, F_H, F_T as in a session, no distances;
* ``safety-state-controller``: ``SituationalAwareController.step`` with the twin
  (phantom, tip 0.2 mm into bone), two sensor samples per tick, the supervisor
  of either version.

In one process the named versions are not timed fairly against each other:
numba's dispatcher recognises a record array argument by its dtype object,
and an equal dtype of another copy of the module is compared field by field
on every call (about 3 us per record argument on this machine). The working
tree's version runs first, so its dtypes are the ones numba knows; the older
named versions pay the comparison. ``benchmarks/safety_before_after.py`` times
each version in its own process: its figures are the before/after ones.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from forcectl.admittance import RobotModel
from forcectl.controller import SituationalAwareController
from forcectl.hal import WrenchSample
from forcectl.safety import SafetyParams, SafetySupervisor
from forcectl.twin import DigitalTwin
from forcectl.twin.phantom import temporal_bone_phantom

BASELINE = "7efab54"
FIRST_NAMED = "5e5d02e"
SESSION_START = "8146110"
ROOT = Path(__file__).resolve().parents[1]
DT = 0.002
MODEL = RobotModel.rems()
_N = 200000  # samples enough for every round (the sequence number must not wrap)


def _baseline_package(tmp: Path, commit: str = BASELINE, name: str = "forcectl._safety_baseline"):
    """forcectl/safety at ``commit`` as the package ``name``."""
    if name in sys.modules:
        return sys.modules[name]
    try:
        files = subprocess.run(
            ["git", "ls-tree", "--name-only", f"{commit}:forcectl/safety"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        folder = tmp / name.rsplit(".", 1)[1]
        folder.mkdir(parents=True, exist_ok=True)
        for f in files:
            src = subprocess.run(
                ["git", "show", f"{commit}:forcectl/safety/{f}"], cwd=ROOT, capture_output=True, check=True
            ).stdout
            (folder / f).write_bytes(src)
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"baseline {commit} not available ({exc})")
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def versions(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("safety")
    return {
        "baseline": _baseline_package(tmp),
        "first_named": _baseline_package(tmp, FIRST_NAMED, "forcectl._safety_first_named"),
        "session_start": _baseline_package(tmp, SESSION_START, "forcectl._safety_session_start"),
        "named": sys.modules["forcectl.safety"],
    }


def _supervisor(pkg, q):
    sup = pkg.SafetySupervisor.for_model(
        MODEL,
        pkg.SafetyParams(),
        DT,
        sensors=("wrist", "drill"),
        calibrated_ranges={"wrist": (40, 40, 120, 2, 2, 2), "drill": (10, 10, 10, 0.5, 0.5, 0.5)},
        n_structures=5,
    )
    sup.mark_tared("wrist")
    sup.mark_tared("drill")
    sup.engage(0.0, q)
    return sup


class _Ticks:
    """Tick times at 500 Hz and the newest 200 Hz samples (made in advance: not timed)."""

    def __init__(self, F_H, F_T):
        self.k = 0
        self.wrist = [WrenchSample("wrist", i * 0.005, i, F_H, "tip") for i in range(_N)]
        self.drill = [WrenchSample("drill", i * 0.005, i, np.r_[F_T, 0, 0, 0], "tip") for i in range(_N)]

    def next(self):
        self.k += 1
        i = (self.k * 2 // 5) % _N
        return self.k * DT, {"wrist": self.wrist[i], "drill": self.drill[i]}


def _readonly(*xs):
    out = tuple(np.array(x, dtype=np.float64) for x in xs)
    for x in out:
        x.setflags(write=False)
    return out


@pytest.mark.parametrize("version", ["named", "baseline", "first_named", "session_start"])
def test_check_and_finish(benchmark, versions, version):
    benchmark.group = "safety-state-tick"
    q = np.asarray(MODEL.q_neutral, dtype=float) + np.array([0.01, -0.01, 0.0, 0.05, -0.05])
    F_H, F_T = np.array([2.0, 1.0, -1.5, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.5])
    J = MODEL.jacobian(q)
    dq = np.linalg.lstsq(J, 0.7 * 0.005 * F_H, rcond=None)[0]
    sup = _supervisor(versions[version], q)
    ticks = _Ticks(F_H, F_T)
    q, F_H, F_T = _readonly(q, F_H, F_T)

    def tick():
        t, s = ticks.next()
        sup.check(t, q, F_H, F_T, samples=s)
        return sup.finish(dq, J, sigma=0.7)

    for _ in range(200):  # ramp up to the admittance command, every kernel loaded
        tick()
    out = benchmark(tick)
    assert not out.stopped and out.fault is None
    np.testing.assert_allclose(out.dq, dq, atol=1e-15)


@pytest.mark.parametrize("version", ["named", "first_named", "session_start"])
def test_controller_tick_with_twin(benchmark, versions, version, phantom):
    benchmark.group = "safety-state-controller"
    q = np.array(MODEL.q_neutral, dtype=np.float64)
    tip, _ = MODEL.tool_pose(q)
    T = np.eye(4)
    T[:3, 3] = np.array([0.0, 0.0, 1e-3 - 0.2e-3]) - np.asarray(tip)  # tip 0.2 mm into the cortical shell
    ctl = SituationalAwareController(MODEL, twin=DigitalTwin(phantom, registration=T), assist=True)
    sup = _supervisor(versions[version], q)
    if version == "named":
        assert isinstance(sup, SafetySupervisor) and isinstance(sup.params, SafetyParams)
    ctl.safety = sup  # the controller calls check / finish / finish_recovery of whichever it holds
    ctl.engage(0.0, q)
    F_H, F_T = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.9])
    ticks = _Ticks(F_H, F_T)
    q, F_H, F_T = _readonly(q, F_H, F_T)

    def tick():
        t, s = ticks.next()
        return ctl.step(t, q, F_H, F_T, samples=s)

    for _ in range(200):
        tick()
    res = benchmark(tick)
    assert res.fault is None and res.operating is not None and not res.stopped
