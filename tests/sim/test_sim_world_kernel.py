"""The compiled world step against a brute-force NumPy reference of the same model, and its one validated path.

The reference evaluates every material voxel of the volume at every step (no cache,
no skipping), in absolute patient coordinates, following the model as the module
docstring states it: partial-volume overlap, equivalent cap depth, spring-damper
force, Preston removal over the projected contact area (refreshed every 8 eroding
steps), removal threshold checked on every 4th eroding step, unique injured voxels.
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, InputError
from forcectl.sim.world import Contact, DrillingWorld, cap_depth, default_materials
from forcectl.twin.anatomy import Anatomy

H = 0.2e-3
LABELS = {"facial_nerve": 1, "tegmen": 2, "sigmoid_sinus": 3, "cortical_bone": 4, "trabecular_bone": 5}
ROOT = Path(__file__).resolve().parents[2]
ZERO = np.zeros(3)


def mixed_anatomy():
    """Cortical slab (k < 16, top face z = 15.5 h) around a trabecular core and a nerve block reaching its top."""
    lab = np.zeros((30, 30, 28), dtype=np.int16)
    lab[:, :, :16] = 4
    lab[6:24, 6:24, 4:15] = 5  # one cortical voxel above it
    lab[17:23, 10:20, 12:16] = 1  # nerve reaching the surface at x in [17, 23) voxels
    lab[0, 0, 27] = 2
    lab[29, 0, 27] = 3
    return Anatomy.from_spacing(lab, [H] * 3, StructureTable.default(), LABELS)


class Reference:
    """The world's model on the whole volume in NumPy (what the kernel must reproduce)."""

    def __init__(self, anatomy, frac0, r=1e-3, k=1.5e-3, thr=0.02):
        names = anatomy.structures.names
        mats = default_materials(anatomy.structures)
        s = np.full(anatomy.labels.shape, -1)
        for i, name in enumerate(names):
            s[np.isin(anatomy.labels, anatomy.label_values[name])] = i
        keep = s >= 0
        ijk = np.argwhere(keep).astype(float)
        self.X = ijk @ anatomy.affine[:3, :3].T + anatomy.affine[:3, 3]
        self.s = s[keep]
        self.f = frac0[keep].copy()
        self.n = len(names)
        self.stiff = np.array([mats[m].stiffness for m in names])
        self.damp = np.array([mats[m].damping for m in names])
        self.hard = np.array([mats[m].hardness for m in names])
        self.bone = np.array([mats[m].drillable for m in names])[self.s]
        self.r, self.k, self.thr = r, k, thr
        self.vvox = H**3
        self.injured = np.zeros(self.s.shape, dtype=bool)
        self.injury = np.zeros(self.n, dtype=int)
        self.removed = np.zeros(self.n)
        self.removed_voxels = np.zeros(self.n, dtype=int)
        self.delta_prev = 0.0
        self.area = 0.0
        self.area_age = 0
        self.eroding_steps = 0

    def step(self, dt, c, drill_on):
        P = self.X - c
        d = np.sqrt(np.einsum("ij,ij->i", P, P) + 1e-18)
        w = (self.r + 0.5 * H - d) / H
        o = np.maximum(np.minimum(w, 1.0) + self.f - 1.0, 0.0)
        msum = o.sum()
        if msum <= 0.0:
            self.delta_prev = 0.0
            self.area_age = 0
            return 0.0, np.zeros(3), np.zeros(self.n), 0.0
        vs = np.bincount(self.s, weights=o, minlength=self.n)
        K = vs @ self.stiff / msum
        D = vs @ self.damp / msum
        delta = cap_depth(msum * self.vvox, self.r)
        rate = (delta - self.delta_prev) / dt
        self.delta_prev = delta
        Fn = max(K * delta + D * rate, 0.0)
        nrm = -(o @ P) / msum
        nrm /= np.linalg.norm(nrm)
        hit = ~self.bone & (d < self.r) & ~self.injured
        self.injured |= hit
        self.injury += np.bincount(self.s[hit], minlength=self.n)
        removed = 0.0
        ob = o * self.bone
        ob_sum = ob.sum()
        if drill_on and Fn > 0.0 and ob_sum > 0.0:
            H_ = np.bincount(self.s, weights=ob, minlength=self.n) @ self.hard / ob_sum
            if self.area_age <= 0:
                pn = P @ nrm
                cosw = np.where(o > 0.0, np.maximum(-pn / d, 0.0), 0.0)
                rho2 = cosw @ (d * d - pn * pn) / cosw.sum()
                self.area = max(2.0 * np.pi * rho2, np.pi * H * H)
                self.area_age = 8
            self.area_age -= 1
            u = self.k * Fn * (ob_sum / msum) / H_
            ratio = min(u * self.area * dt / (ob_sum * self.vvox), 1.0)
            self.f -= ob * ratio
            self.removed += np.bincount(self.s, weights=ob * ratio * self.vvox, minlength=self.n)
            removed = ratio * ob_sum * self.vvox
            self.eroding_steps += 1
            if self.eroding_steps % 4 == 0:
                low = (self.f < self.thr) & (self.f > 0.0)
                rest = np.bincount(self.s[low], weights=self.f[low], minlength=self.n) * self.vvox
                self.removed += rest
                self.removed_voxels += np.bincount(self.s[low], minlength=self.n)
                self.f[low] = 0.0
                removed += rest.sum()
        return Fn, Fn * nrm, vs / msum * Fn, removed


def trajectory():
    """Down into the cortical top, across into the nerve (injury), up to free space, down with the drill off."""
    pts = []
    p = np.array([9 * H + 0.03e-3, 15 * H + 0.01e-3, 15.5 * H + 1.2e-3])
    for v, steps in (
        ((0.0, 0.0, -2e-6), 250),  # descend 0.5 mm: contact then cutting
        ((4e-6, 0.0, 0.0), 550),  # 2.2 mm sideways into the nerve block
        ((0.0, 0.0, 3e-6), 450),  # up into free space
        ((-3e-6, 1e-6, 0.0), 200),  # across in the air
        ((0.0, 0.0, -2.5e-6), 600),  # down again onto the nerve's edge, the drill off at the end
    ):
        for _ in range(steps):
            p = p + np.array(v)
            pts.append(p.copy())
    drill = np.ones(len(pts), dtype=bool)
    drill[-150:] = False
    return pts, drill


def test_kernel_matches_the_brute_force_reference():
    a = mixed_anatomy()
    world = DrillingWorld(a, seed=7)
    ref = Reference(a, world.remaining_fraction())
    pts, drill = trajectory()
    saw = {"contact": 0, "free": 0, "removed": 0.0, "injury": 0}
    for k, (p, on) in enumerate(zip(pts, drill, strict=True)):
        c = world.step((k + 1) * 1e-3, 1e-3, p, ZERO, bool(on))
        Fn, force, sforces, removed = ref.step(1e-3, p, on)
        assert c.normal_force == pytest.approx(Fn, rel=1e-9, abs=1e-12), k
        assert np.allclose(c.force, force, rtol=1e-9, atol=1e-12), k
        assert np.allclose(c.structure_forces, sforces, rtol=1e-9, atol=1e-12), k
        assert c.removed_volume_m3 == pytest.approx(removed, rel=1e-9, abs=1e-21), k
        saw["contact" if Fn > 0 else "free"] += 1
        saw["removed"] += removed
        saw["injury"] += c.new_injury_voxels
    assert np.array_equal(world.injury_counts, ref.injury)
    assert list(world.state().removed_voxels.values()) == ref.removed_voxels.tolist()
    assert np.allclose(world.removed_volume_m3, ref.removed, rtol=1e-9, atol=1e-20)
    frac = world.remaining_fraction()
    assert np.allclose(frac[a.labels > 0], ref.f, rtol=0, atol=1e-12)
    # the trajectory exercised every branch: contact and free space, removal, removed voxels, injury
    assert saw["contact"] > 500 and saw["free"] > 300
    assert saw["removed"] > 0 and ref.removed_voxels.sum() > 0 and ref.injury[0] > 0 == ref.injury[3]


def test_every_step_returns_its_own_contact():
    a = mixed_anatomy()
    world = DrillingWorld(a)
    p = np.array([9 * H, 15 * H, 15.5 * H + 0.9e-3])
    first = world.step(1e-3, 1e-3, p, ZERO, True)
    assert type(first) is Contact and first.in_contact and first.material == "cortical_bone"
    assert first.normal_force > 0 and np.linalg.norm(first.force) == pytest.approx(first.normal_force)
    free = world.step(2e-3, 1e-3, p + [0, 0, 2e-3], ZERO, True)
    assert free.normal_force == 0.0 and not free.in_contact and free.material is None and free.t == 2e-3
    assert np.all(free.force == 0.0) and np.all(free.structure_forces == 0.0) and np.all(free.normal == 0.0)
    assert first.normal_force > 0 and np.linalg.norm(first.force) == pytest.approx(first.normal_force)  # kept
    # successive steps: independent results, the same values as a second world fed alike
    w2, w3 = DrillingWorld(a), DrillingWorld(a)
    snaps = [w2.step(k * 1e-3, 1e-3, p + [0, 0, -k * 1e-5], [0, 0, 0], True) for k in range(1, 4)]
    assert len({s.normal_force for s in snaps}) == 3 and all(type(s) is Contact for s in snaps)
    assert snaps[0].force is not snaps[1].force and snaps[0].structure_forces is not snaps[1].structure_forces
    for k in range(1, 4):
        lc = w3.step(k * 1e-3, 1e-3, p + [0, 0, -k * 1e-5], ZERO, True)
        s = snaps[k - 1]
        assert lc.normal_force == s.normal_force and np.array_equal(lc.force, s.force)
        assert lc.depth == s.depth and lc.depth_rate == s.depth_rate and lc.material == s.material
        assert np.array_equal(lc.normal, s.normal) and np.array_equal(lc.structure_forces, s.structure_forces)
        assert lc.removed_volume_m3 == s.removed_volume_m3 and lc.new_injury_voxels == s.new_injury_voxels
    snaps[0].force[0] = 99.0  # a result is the caller's: writing it changes nothing else
    assert snaps[1].force[0] != 99.0 and w2.step(4e-3, 1e-3, p, ZERO, True).force[0] != 99.0


def test_a_refused_step_leaves_the_world_untouched():
    """The kernel checks the values before it touches the state: a refused step is no step."""
    a = mixed_anatomy()
    w, ref = DrillingWorld(a), DrillingWorld(a)
    p = np.array([9 * H, 15 * H, 15.5 * H + 0.9e-3])
    for bad, error, name in (
        (dict(tip_position=[p[0], np.inf, p[2]]), InputError, "tip_position"),
        (dict(tip_velocity=[0.0, np.nan, 0.0]), InputError, "tip_velocity"),
        (dict(dt=np.nan), ConfigError, "dt"),
        (dict(dt=-1e-3), ConfigError, "dt"),
        (dict(tip_position=p[:2]), InputError, "tip_position"),
        (dict(tip_position="abc"), InputError, "tip_position"),
        (dict(dt="abc"), ConfigError, "dt"),
    ):
        args = dict(t=1e-3, dt=1e-3, tip_position=p, tip_velocity=ZERO, drill_on=True) | bad
        with pytest.raises(error, match=name):
            w.step(**args)
    assert w.state() == ref.state()
    c1, c2 = w.step(1e-3, 1e-3, p, ZERO, True), ref.step(1e-3, 1e-3, p, ZERO, True)
    assert c1.normal_force == c2.normal_force > 0 and c1.depth_rate == c2.depth_rate


def test_far_away_and_huge_positions_are_free_space():
    world = DrillingWorld(mixed_anatomy())
    for p in ([1.0, 1.0, 1.0], [-1e30, 0.0, 0.0], [0.0, 1e300, -1e300]):
        c = world.step(0.001, 1e-3, p, [0, 0, 0], True)
        assert c.normal_force == 0.0 and c.material is None


def test_interpreted_kernel_gives_the_same_results():
    """NUMBA_DISABLE_JIT=1 runs the kernels as Python: the same forces and removal, up to rounding."""
    code = textwrap.dedent(
        """
        import runpy, sys
        import numpy as np
        from forcectl.sim.world import DrillingWorld
        here = runpy.run_path(%r)
        w = DrillingWorld(here["mixed_anatomy"](), seed=3)
        pts, drill = here["trajectory"]()
        F = [w.step((k + 1) * 1e-3, 1e-3, p, np.zeros(3), bool(on)).normal_force
             for k, (p, on) in enumerate(zip(pts[::3], drill[::3]))]
        np.save(sys.argv[1], np.concatenate((F, w.removed_volume_m3, w.injury_counts)))
        """
    ) % str(Path(__file__).resolve())
    out = {}
    for mode in ("0", "1"):
        path = Path(os.environ.get("TMPDIR", "/tmp")) / f"world_kernel_{os.getpid()}_{mode}.npy"
        env = dict(os.environ, NUMBA_DISABLE_JIT=mode)
        subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, cwd=ROOT, timeout=240)
        out[mode] = np.load(path)
        path.unlink()
    assert np.allclose(out["0"], out["1"], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("how", ["pickle", "deepcopy"])
def test_a_copied_world_steps_like_the_original(how):
    """The default copy: the state is one array of records, copied whole; both evolve alike, apart."""
    import copy
    import pickle

    a = mixed_anatomy()
    pts, drill = trajectory()
    w = DrillingWorld(a, seed=5)
    for k in range(300):
        w.step((k + 1) * 1e-3, 1e-3, pts[k], ZERO, True)
    w2 = pickle.loads(pickle.dumps(w)) if how == "pickle" else copy.deepcopy(w)
    for k in range(300, 1000):
        c1 = w.step((k + 1) * 1e-3, 1e-3, pts[k], ZERO, True)
        c2 = w2.step((k + 1) * 1e-3, 1e-3, pts[k], ZERO, True)
        assert c1 is not c2 and c1.normal_force == c2.normal_force and np.array_equal(c1.force, c2.force)
    assert not hasattr(DrillingWorld, "__setstate__")  # nothing to re-point: the state has no views
    assert w.state() == w2.state() and w.state().injury_voxels["facial_nerve"] > 0
    assert np.array_equal(w.remaining_fraction(), w2.remaining_fraction())
    assert np.array_equal(w.injury_counts, w2.injury_counts) and np.array_equal(
        w.removed_volume_m3, w2.removed_volume_m3
    )
    w2.step(2.0, 1e-3, pts[500], ZERO, True)  # stepping the copy leaves the original alone
    assert w.state().t != w2.state().t
