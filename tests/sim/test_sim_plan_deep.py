"""The deepest level's share of a critical region's time: the surgeon skips to it and sweeps it to and fro."""

import dataclasses

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.sim.plan import DEEP_LINES, DrillingPlan, PlanRegion
from forcectl.sim.surgeons import PROFILES, SimulatedSurgeon

G = 0.005  # admittance gain [m/(s*N)]
S = 2.5e-3  # half-length of a sweep line [m]


def _line(z, y, sgn):
    return [np.array([sgn * t * S, y, z]) for t in (1.0, 0.0, -1.0)]


def layered_region(critical=True):
    """Six levels 0.5 mm apart on the centre line, then two widening lines, then the deepest cycle."""
    wps = []
    for k in range(6):
        wps += _line(-0.5e-3 * k, 0.0, 1.0 if k % 2 == 0 else -1.0)
    deep = np.array(_line(-2.5e-3, 0.2e-3, 1.0))  # the skeletonising line, beside the centre line
    for y in (0.7e-3, -0.7e-3):
        for k in range(6):
            wps += _line(-0.5e-3 * k, y, 1.0 if k % 2 == 0 else -1.0)
    cycle = _line(-2.5e-3, 0.0, 1.0) + _line(-2.5e-3, 0.7e-3, -1.0) + _line(-2.5e-3, -0.7e-3, 1.0)
    region = PlanRegion(
        "tegmen" if critical else "cortical_bone",
        critical,
        np.array([0.0, 0.0, 3e-3]),
        np.array(wps + cycle),
        len(cycle),
        2.5e-3,
        deep,
    )
    return region


def drive(surgeon, seconds, sigma=0.25, dt=1e-3):
    """Ideal slow admittance robot in air; returns (t, target) at every target change."""
    p = surgeon.plan.regions[0].entry.copy()
    v = np.zeros(3)
    changes = []
    last = None
    for k in range(int(seconds / dt)):
        w = surgeon.hand_wrench(k * dt, p, v, 0.0)
        v = sigma * G * w[:3]
        p = p + v * dt
        tgt = surgeon.target
        if last is None or not np.array_equal(tgt, last):
            changes.append((k * dt, tgt))
            last = tgt
    return changes


def quiet_novice():
    return dataclasses.replace(PROFILES["novice"], tremor_amplitude=0.0, drift_amplitude=0.0)


def test_the_deepest_level_gets_its_share_of_a_critical_region():
    region = layered_region()
    plan = DrillingPlan((region,), np.array([0.0, 0.0, 1.0]))
    deep = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), region_time=10.0, deep_share=0.5)
    plain = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), region_time=10.0)
    assert deep.deep_share == 0.5 and plain.deep_share == 0.0
    changes = drive(deep, 10.0)
    reference = drive(plain, 10.0)
    # before the share begins the two follow the plan identically; the slow robot is still on the upper levels
    early = [c for c in changes if c[0] < 5.0]
    assert [t for t, _ in early] == [t for t, _ in reference[: len(early)]]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(early, reference, strict=False))
    assert reference[-1][1][2] > -2.5e-3  # without the share the deepest level is never reached in 10 s
    late = [tgt for t, tgt in changes if t >= 5.0]
    assert len(late) >= 3
    line = region.deep_path
    # from the first waypoint after the share began: only the deepest centre line, swept to and fro
    first = next(i for i, tgt in enumerate(late) if any(np.array_equal(tgt, w) for w in line))
    assert first <= 1
    idx = [next(j for j, w in enumerate(line) if np.array_equal(tgt, w)) for tgt in late[first:]]
    assert all(abs(a - b) == 1 for a, b in zip(idx, idx[1:], strict=False))
    assert set(idx) == {0, 1, 2}


def test_bone_regions_and_a_zero_share_keep_the_plan_order():
    region = layered_region(critical=False)
    plan = DrillingPlan((region,), np.array([0.0, 0.0, 1.0]))
    deep = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), region_time=10.0, deep_share=0.5)
    plain = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), region_time=10.0)
    a, b = drive(deep, 8.0), drive(plain, 8.0)
    assert len(a) == len(b) and all(np.array_equal(x, y) and s == t for (s, x), (t, y) in zip(a, b, strict=True))


def test_hand_made_regions_default_to_the_final_cycle():
    wps = np.array([[0.0, 0.0, -1e-3], [1e-3, 0.0, -1e-3], [2e-3, 0.0, -1e-3]])
    region = PlanRegion("tegmen", True, np.zeros(3), wps, 2, 1e-3)
    assert region.deep_path is None
    plan = DrillingPlan((region,), np.array([0.0, 0.0, 1.0]))
    s = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), region_time=1.0, deep_share=0.9)
    changes = drive(s, 1.0, sigma=1.7)
    assert all(any(np.array_equal(tgt, w) for w in wps[1:]) for t, tgt in changes if t > 0.2)


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_deep_share_is_validated(bad):
    plan = DrillingPlan((layered_region(),), np.array([0.0, 0.0, 1.0]))
    with pytest.raises(ConfigError, match="deep_share"):
        SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0), deep_share=bad)
    s = SimulatedSurgeon(quiet_novice(), plan, np.random.default_rng(0))
    with pytest.raises(ConfigError, match="deep_share"):
        s.deep_share = bad


def test_plans_from_an_anatomy_skeletonise_along_the_exposed_structure():
    from scipy.spatial import cKDTree

    from forcectl.twin import drawn_anatomy

    sheets = []
    for seed in (0, 1, 3):
        a = drawn_anatomy(seed, voxel_size=0.3e-3)
        plan = DrillingPlan.from_anatomy(a)
        for r in plan.regions:
            if not r.critical:
                assert r.deep_path is None
                continue
            # the centre line (three points) and up to DEEP_LINES parallel lines or half-lines each side
            n = r.deep_path.shape[0]
            assert 3 <= n <= 3 * (1 + 2 * DEEP_LINES)
            if r.structure != "facial_nerve":
                sheets.append(n)
            # along the whole deep path (its moves sampled) the burr is within the margin, never inside
            path = r.deep_path
            pts = np.concatenate(
                [p + (q - p) * np.linspace(0, 1, 11)[:, None] for p, q in zip(path[:-1], path[1:], strict=True)]
            )
            vox = a.voxel_to_world(np.argwhere(a.mask(r.structure)).astype(float))
            d = cKDTree(vox).query(pts)[0] - 1e-3
            margin = a.structures[a.structures.index(r.structure)].margin
            assert np.all(d <= margin) and np.all(d > 0.3e-3), (seed, r.structure, d)
    # most sheet regions (tegmen, sinus) are widened beside their centre line
    assert sum(n > 3 for n in sheets) >= 0.6 * len(sheets), sheets
