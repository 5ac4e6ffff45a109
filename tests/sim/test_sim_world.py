"""Drilling physics: contact geometry, the steady-state force balance, erosion, injury."""

from dataclasses import replace

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError, InputError
from forcectl.sim.world import DrillingWorld, cap_depth, cap_volume, default_materials
from forcectl.twin.anatomy import Anatomy

H = 0.2e-3  # voxel size [m]
LABELS = {"facial_nerve": 1, "tegmen": 2, "sigmoid_sinus": 3, "cortical_bone": 4, "trabecular_bone": 5}


def slab(label=4, nz=60, top=50, shape=(40, 40)):
    """A slab of one label filling k < top; the other labels as single corner voxels (non-empty table)."""
    lab = np.zeros((*shape, nz), dtype=np.int16)
    lab[:, :, :top] = label
    for i, v in enumerate(v for v in LABELS.values() if v != label):
        lab[i, 0, nz - 1] = v
    return Anatomy.from_spacing(lab, [H] * 3, StructureTable.default(), LABELS)


SURFACE_Z = 49.5 * H  # top face of the slab [m]


def push(world, v, steps, *, start_gap=0.5e-3, x=20 * H + 0.03e-3, drill_on=True):
    """Feed the burr straight down at speed v [m/s]; return the contacts."""
    r = world.burr_radius
    p = np.array([x, 20 * H, SURFACE_Z + r + start_gap])
    out = []
    for n in range(steps):
        p[2] -= v * 1e-3
        out.append(world.step((n + 1) * 1e-3, 1e-3, p, [0.0, 0.0, -v], drill_on))
    return out


@pytest.mark.parametrize("depth", np.linspace(0.0, 2e-3, 17))
def test_cap_depth_inverts_cap_volume(depth):
    assert cap_depth(cap_volume(depth, 1e-3), 1e-3) == pytest.approx(depth, abs=1e-12)


def test_cap_volume_limits():
    r = 1e-3
    assert cap_volume(2 * r, r) == pytest.approx(4 / 3 * np.pi * r**3)
    assert cap_volume(r, r) == pytest.approx(2 / 3 * np.pi * r**3)
    assert cap_depth(0.0, r) == 0.0 and cap_depth(1.0, r) == 2 * r


def test_free_space_gives_zero_force():
    w = DrillingWorld(slab())
    c = w.step(0.001, 1e-3, [20 * H, 20 * H, SURFACE_Z + 1.5e-3], [0, 0, 0], True)
    assert c.normal_force == 0.0 and not c.in_contact and c.material is None
    c = w.step(0.002, 1e-3, [1.0, 1.0, 1.0], [0, 0, 0], True)  # far outside the volume
    assert c.normal_force == 0.0


def test_static_contact_force_and_normal():
    """A burr pressed (drill off) into a flat face: force along the face normal, grows with depth."""
    w = DrillingWorld(slab(), materials=default_materials())
    forces = []
    for gap in (0.05e-3, -0.05e-3, -0.1e-3, -0.15e-3):
        w2 = DrillingWorld(slab())
        p = np.array([20 * H, 20 * H, SURFACE_Z + w.burr_radius + gap])
        w2.step(0.0, 1e-3, p, [0, 0, 0], False)
        c = w2.step(0.001, 1e-3, p, [0, 0, 0], False)  # second step: depth rate 0
        forces.append(c.normal_force)
        if c.in_contact:
            assert c.normal @ [0, 0, 1] > 0.999
            assert np.allclose(c.force, c.normal_force * c.normal)
            assert c.material == "cortical_bone"
            assert c.structure_forces[3] == pytest.approx(c.normal_force)
    assert forces[0] == 0.0
    assert np.all(np.diff(forces) > 0)


def test_side_contact_normal_points_away_from_the_wall():
    lab = np.zeros((40, 40, 40), dtype=np.int16)
    lab[:20] = 4  # bone for i < 20: wall face at x = 19.5 h
    for i, v in enumerate((1, 2, 3, 5)):
        lab[39, i, 39] = v
    w = DrillingWorld(Anatomy.from_spacing(lab, [H] * 3, StructureTable.default(), LABELS))
    p = np.array([19.5 * H + 0.95e-3, 20 * H, 20 * H])
    c = w.step(0.001, 1e-3, p, [0, 0, 0], False)
    assert c.in_contact and c.normal @ [1, 0, 0] > 0.999


@pytest.mark.parametrize("material", ["cortical_bone", "trabecular_bone"])
def test_steady_state_force_scales_with_sigma(material):
    """At constant hand force the feed is v = sigma*G*F_H and the steady contact force F_T = v*H/k.

    Tolerance 6 %: the voxelised overlap (0.2 mm voxels, partial-volume weights) and the
    equivalent-cap depth make the measured balance deviate by up to about 4 % from the
    continuum value at equivalent depths between 0.03 and 0.15 mm (forces 0.3 to 1.5 N
    on cortical bone); trabecular porosity adds noise averaged out over the last third.
    """
    G = 0.005  # admittance gain [m/(s*N)]
    F_H = 0.4 if material == "cortical_bone" else 1.0  # hand force [N]: steady forces 0.4 to 1.3 N
    label = LABELS[material]
    mats = default_materials()
    k = 1.5e-3
    # porous bone holds less material per volume: the balance uses the mean solid fraction 1 - porosity/2
    hardness = mats[material].hardness * (1.0 - mats[material].porosity / 2)
    ratios = []
    for sigma in (0.3, 0.5, 0.7, 1.0):
        v = sigma * G * F_H
        w = DrillingWorld(slab(label, nz=140, top=130), removal_coefficient=k)
        steps = int(min(12e-3 / v, 4.0) * 1000)
        p = np.array([20 * H + 0.03e-3, 20 * H, 129.5 * H + 1.05e-3])
        F = []
        for n in range(steps):
            p[2] -= v * 1e-3
            F.append(w.step((n + 1) * 1e-3, 1e-3, p, np.zeros(3), True).normal_force)
        F_T = float(np.mean(F[-steps // 3 :]))
        assert F_T == pytest.approx(v * hardness / k, rel=0.06)
        ratios.append(F_T / sigma)
    assert max(ratios) / min(ratios) < 1.08


def test_removal_only_with_the_drill_on_and_volume_is_conserved():
    w_off = DrillingWorld(slab())
    push(w_off, 2e-3, 600, drill_on=False)
    assert w_off.state().removed_volume_mm3["cortical_bone"] == 0.0
    w = DrillingWorld(slab())
    v0 = w.remaining_volume_m3()
    contacts = push(w, 2e-3, 1500)
    removed = w.removed_volume_m3.copy()
    assert removed[3] > 0
    assert np.allclose(v0 - w.remaining_volume_m3(), removed, rtol=1e-9, atol=1e-15)
    assert sum(c.removed_volume_m3 for c in contacts) <= removed[3] + 1e-15
    assert w.state().removed_voxels["cortical_bone"] > 0
    # the burr advanced 3 mm - 0.5 mm gap into bone: roughly a cylinder of the burr's cross-section
    depth = 1500 * 2e-3 * 1e-3 - 0.5e-3
    assert removed[3] == pytest.approx(np.pi * w.burr_radius**2 * depth, rel=0.35)


def test_critical_structure_is_stiff_not_drilled_and_injury_counts_unique_voxels():
    w = DrillingWorld(slab(label=1))  # facial nerve slab
    contacts = push(w, 1e-3, 700)
    assert w.state().removed_volume_mm3["facial_nerve"] == 0.0
    inj = w.state().injury_voxels["facial_nerve"]
    assert inj > 0 and inj == sum(c.new_injury_voxels for c in contacts)
    # pressing on the same spot again adds no new injured voxels
    p = np.array([20 * H + 0.03e-3, 20 * H, SURFACE_Z + 1e-3 - 0.15e-3])
    w2 = DrillingWorld(slab(label=1))
    w2.step(0.0, 1e-3, p, [0, 0, 0], True)
    first = w2.state().injury_voxels["facial_nerve"]
    for n in range(20):
        w2.step((n + 1) * 1e-3, 1e-3, p, [0, 0, 0], True)
    assert w2.state().injury_voxels["facial_nerve"] == first > 0
    # stiffer than bone at the same penetration
    wb = DrillingWorld(slab(label=4))
    wb.step(0.0, 1e-3, p, [0, 0, 0], False)
    fb = wb.step(1e-3, 1e-3, p, [0, 0, 0], False).normal_force
    fc = w2.step(0.03, 1e-3, p, [0, 0, 0], False).normal_force
    assert fc > 2 * fb > 0


def test_deterministic_from_seed_and_porosity_depends_on_it():
    a = slab(label=5)
    f1 = [c.normal_force for c in push(DrillingWorld(a, seed=3), 2e-3, 800)]
    f2 = [c.normal_force for c in push(DrillingWorld(a, seed=3), 2e-3, 800)]
    f3 = [c.normal_force for c in push(DrillingWorld(a, seed=4), 2e-3, 800)]
    assert f1 == f2
    assert f1 != f3
    frac = DrillingWorld(a, seed=3).remaining_fraction()
    bone = a.mask("trabecular_bone")
    assert frac[bone].min() >= 0.7 - 1e-12 and frac[bone].max() <= 1.0 and frac[~a.labels.astype(bool)].max() == 0.0


def test_world_keeps_its_own_copy():
    a = slab()
    w = DrillingWorld(a)
    push(w, 3e-3, 800)
    assert np.count_nonzero(a.labels == 4) == 40 * 40 * 50  # caller's anatomy untouched
    assert w.remaining_fraction().sum() < 40 * 40 * 50


def test_validation_names_the_offending_input():
    w = DrillingWorld(slab())
    with pytest.raises(InputError, match="tip_position"):
        w.step(0.0, 1e-3, [0.0, np.nan, 0.0], [0, 0, 0], True)
    with pytest.raises(InputError, match="tip_velocity"):
        w.step(0.0, 1e-3, [0.0, 0.0, 0.0], [0, 0], True)
    with pytest.raises(ConfigError, match="dt"):
        w.step(0.0, 0.0, [0.0, 0.0, 0.0], [0, 0, 0], True)
    with pytest.raises(ConfigError, match="burr_radius"):
        DrillingWorld(slab(), burr_radius=-1.0)
    mats = default_materials()
    del mats["tegmen"]
    with pytest.raises(ConfigError, match="tegmen"):
        DrillingWorld(slab(), materials=mats)
    with pytest.raises(ConfigError, match="porosity"):
        replace(mats["cortical_bone"], porosity=1.5)


def test_hardness_scale_scales_bone_only():
    m = default_materials(hardness_scale=1.3)
    base = default_materials()
    assert m["cortical_bone"].hardness == pytest.approx(1.3 * base["cortical_bone"].hardness)
    assert m["facial_nerve"] == base["facial_nerve"]


def test_physics_does_not_depend_on_the_cache_margin():
    a = slab()
    runs = []
    for margin in (0.1e-3, 0.45e-3):
        w = DrillingWorld(a, cache_margin=margin)
        f = [c.normal_force for c in push(w, 3e-3, 900)]
        runs.append((f, w.removed_volume_m3.copy()))
    assert np.allclose(runs[0][0], runs[1][0], rtol=1e-9, atol=1e-12)
    assert np.allclose(runs[0][1], runs[1][1], rtol=1e-9, atol=1e-18)
