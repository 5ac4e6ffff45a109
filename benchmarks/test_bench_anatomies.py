"""Session cost on a large field of view against the phantom's, in one run (docs/benchmarks.md, "Anatomies").

python -m pytest benchmarks/test_bench_anatomies.py --benchmark-enable -q -s

The large volumes are the default phantom centred in a 256^3 and a 512^3 field of
view (0.2 mm voxels; air around it, as a scanned specimen sits in its scan). A first
full-length session on the phantom loads every compiled kernel (untimed); then each
volume gets a first short session (the plan, the crop to the plan's path and the true
fields are built once per anatomy, as a study's worker does) and the timed sessions
alternate between the volumes, ``ROUNDS`` rounds, so a change of the machine's load
falls on every volume alike. The ratio is each volume's fastest timed session over
the phantom's. With benchmarks disabled one short session runs on the 256^3 volume so
the file stays quick as a plain test.
"""

import time

import numpy as np
import pytest

from forcectl.sim import run_session
from forcectl.twin.anatomy import Anatomy
from forcectl.twin.phantom import temporal_bone_phantom

FULL_S = 10.0  # simulated seconds of a timed session
SHORT_S = 0.3
ROUNDS = 2
NAMES = ("phantom", "256^3", "512^3")


def in_field_of_view(base: Anatomy, n: int) -> Anatomy:
    """``base`` centred in an n^3 volume of air, same voxel size and patient frame."""
    labels = np.zeros((n, n, n), dtype=base.labels.dtype)
    off = (np.array([n, n, n]) - np.array(base.shape)) // 2
    sl = tuple(slice(int(o), int(o) + s) for o, s in zip(off, base.shape, strict=True))
    labels[sl] = base.labels
    affine = base.affine.copy()
    affine[:3, 3] = base.voxel_to_world(-off.astype(float))
    return Anatomy(labels, affine, base.structures, dict(base.label_values), base.convention, f"phantom in {n}^3")


def _session(anatomy, duration, seed):
    return run_session(anatomy, "novice", assist=True, seed=seed, duration=duration, progress=False)


def _timed(anatomy):
    t0 = time.perf_counter()
    res = _session(anatomy, FULL_S, 1)
    return time.perf_counter() - t0, res.wall_time_s


def _interleaved(volumes):
    """Every volume's first session, then ROUNDS rounds of one timed session per volume."""
    first = {}
    for name in NAMES:
        t0 = time.perf_counter()
        _session(volumes[name], SHORT_S, 99)
        first[name] = time.perf_counter() - t0
    times = {name: [] for name in NAMES}
    for _ in range(ROUNDS):
        for name in NAMES:
            times[name].append(_timed(volumes[name]))
    return first, times


@pytest.mark.timeout(1800)
def test_session_cost_against_the_volume(benchmark):
    base = temporal_bone_phantom()
    if benchmark.disabled:
        res = _session(in_field_of_view(base, 256), SHORT_S, 1)
        assert res.n_ticks > 0
        return
    volumes = {"phantom": base, "256^3": in_field_of_view(base, 256), "512^3": in_field_of_view(base, 512)}
    _session(base, FULL_S, 98)  # loads every compiled kernel, untimed
    first, times = benchmark.pedantic(_interleaved, args=(volumes,), rounds=1, iterations=1)
    best = {name: min(times[name]) for name in NAMES}
    print("\nvolume | first (short) session | timed sessions (session / loop) | ratio to the phantom")
    for name in NAMES:
        runs = ", ".join(f"{s:.2f} / {loop:.2f}" for s, loop in times[name])
        ratio = best[name][0] / best["phantom"][0]
        print(f"{name} {volumes[name].shape} | {first[name]:.1f} s | {runs} s | {ratio:.2f}")
        benchmark.extra_info[f"ratio {name}"] = ratio
        benchmark.extra_info[f"session_s {name}"] = [s for s, _ in times[name]]
    assert all(best[name][0] > 0 for name in NAMES)
