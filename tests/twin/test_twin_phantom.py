"""Tests of the procedural temporal-bone phantom."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError
from forcectl.twin.phantom import (
    PHANTOM_LABELS,
    PHANTOM_SURFACE_Z,
    PhantomParams,
    phantom_geometry,
    temporal_bone_phantom,
)

CRITICAL = ("facial_nerve", "tegmen", "sigmoid_sinus")


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


def test_default_shape_spacing_and_table(phantom):
    assert phantom.shape == (120, 120, 80)
    np.testing.assert_allclose(phantom.spacing, [0.2e-3] * 3)
    assert phantom.structures.names == StructureTable.default().names
    assert phantom.convention == "RAS"
    assert phantom.is_axis_aligned
    for name, value in PHANTOM_LABELS.items():
        assert phantom.label_values[name] == (value,)


def test_same_seed_identical_different_seed_differs(phantom):
    again = temporal_bone_phantom(seed=0)
    np.testing.assert_array_equal(again.labels, phantom.labels)
    np.testing.assert_array_equal(again.affine, phantom.affine)
    other = temporal_bone_phantom(seed=1)
    assert np.count_nonzero(other.labels != phantom.labels) > 100
    no_jitter = temporal_bone_phantom(seed=3, params=PhantomParams(jitter=0.0))
    np.testing.assert_array_equal(
        no_jitter.labels, temporal_bone_phantom(seed=4, params=PhantomParams(jitter=0.0)).labels
    )


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_every_structure_non_empty(seed):
    a = temporal_bone_phantom(seed=seed)
    for name in a.structures.names:
        assert a.mask(name).sum() > 100, name


def test_bone_surface_at_documented_z(phantom):
    tissue = phantom.labels > 0
    k_top = np.flatnonzero(tissue.any(axis=(0, 1))).max()
    h = phantom.spacing[2]
    z_centre = phantom.voxel_to_world([0, 0, k_top])[2]
    # the surface is the upper face of the topmost bone voxel
    assert z_centre + h / 2 == pytest.approx(PHANTOM_SURFACE_Z, abs=1e-9)
    # the volume column above the centre is air from the surface up
    ijk = np.rint(phantom.world_to_voxel([0.0, 0.0, PHANTOM_SURFACE_Z + h / 2])).astype(int)
    assert np.all(phantom.labels[ijk[0], ijk[1], ijk[2] :] == 0)
    # only cortical bone is exposed at the top surface
    top_layer = phantom.labels[:, :, k_top]
    assert set(np.unique(top_layer[top_layer > 0]).tolist()) == {PHANTOM_LABELS["cortical_bone"]}


@pytest.mark.parametrize("seed", [0, 2])
def test_critical_structures_covered_by_bone_from_above(seed):
    a = temporal_bone_phantom(seed=seed)
    L = a.labels
    bone = np.isin(L, [PHANTOM_LABELS["cortical_bone"], PHANTOM_LABELS["trabecular_bone"]])
    h = a.spacing[2]
    critical = np.isin(L, [PHANTOM_LABELS[n] for n in CRITICAL])
    # in every column, the first tissue voxel met from the top is cortical bone
    has = critical.any(axis=2)
    tissue = L > 0
    k_first = L.shape[2] - 1 - np.argmax(tissue[:, :, ::-1], axis=2)
    first_label = np.take_along_axis(L, k_first[..., None], axis=2)[..., 0]
    assert np.all(first_label[has] == PHANTOM_LABELS["cortical_bone"])
    # and at least cortical_thickness of bone lies above the highest critical voxel of each column
    k_crit_top = L.shape[2] - 1 - np.argmax(critical[:, :, ::-1], axis=2)
    for i, j in zip(*np.nonzero(has), strict=True):
        column = bone[i, j, k_crit_top[i, j] + 1 :]
        assert column.sum() * h >= 1.5e-3 - 1e-9
    # no critical voxel touches air (6-neighbourhood): reachable only through bone
    air = np.pad(L == 0, 1, constant_values=True)
    ii, jj, kk = np.nonzero(critical)
    for di, dj, dk in [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]:
        assert not air[ii + 1 + di, jj + 1 + dj, kk + 1 + dk].any()


def test_cortical_shell_thickness(phantom):
    L = phantom.labels
    i, j = L.shape[0] // 2, L.shape[1] // 2  # centre column, far from the structures at the top
    column = L[i, j, :]
    k_top = np.flatnonzero(column > 0).max()
    n_cortical = 0
    for k in range(k_top, -1, -1):
        if column[k] != PHANTOM_LABELS["cortical_bone"]:
            break
        n_cortical += 1
    assert abs(n_cortical * phantom.spacing[2] - 1.5e-3) <= phantom.spacing[2] + 1e-12
    assert column[k_top - n_cortical] == PHANTOM_LABELS["trabecular_bone"]


def test_geometry_matches_volume(phantom):
    g = phantom.metadata["phantom"]
    assert g.surface_z == PHANTOM_SURFACE_Z
    for name, target in g.targets.items():
        ijk = tuple(np.rint(phantom.world_to_voxel(target)).astype(int))
        expect = "cortical_bone" if name == "cortical_bone" else "trabecular_bone"
        assert phantom.labels[ijk] == PHANTOM_LABELS[expect], name
    for name in CRITICAL:
        m = phantom.mask(name)
        pts = phantom.voxel_to_world(np.argwhere(m))
        # the shallowest voxel centre is within one voxel of the analytic top point
        assert abs(pts[:, 2].max() - g.top_points[name][2]) <= phantom.spacing[2] + 1e-12
        assert 1.5e-3 <= g.cover_depth(name) <= 8e-3
    # tube voxels lie within radius + half a voxel diagonal of their centre line
    for name in ("facial_nerve", "sigmoid_sinus"):
        pts = phantom.voxel_to_world(np.argwhere(phantom.mask(name)))
        cl = g.centerlines[name]
        d = np.min(np.linalg.norm(pts[:, None, :] - cl[None, :, :], axis=-1), axis=1)
        seg = np.max(np.linalg.norm(np.diff(cl, axis=0), axis=1))
        assert d.max() <= g.radii[name] + seg / 2 + 1e-9
    with pytest.raises(ConfigError, match="cortical_bone"):
        g.cover_depth("cortical_bone")


def test_geometry_function_equals_metadata():
    g = phantom_geometry(5)
    a = temporal_bone_phantom(seed=5)
    for name in g.centerlines:
        np.testing.assert_array_equal(g.centerlines[name], a.metadata["phantom"].centerlines[name])


def test_voxel_size_and_size_parameters():
    a = temporal_bone_phantom(voxel_size=0.4e-3, size=(20e-3, 16e-3, 16e-3))
    assert a.shape == (50, 40, 40)
    lo, hi = a.bounds()
    assert hi[0] == pytest.approx(-lo[0])
    for name in a.structures.names:
        assert a.mask(name).any(), name


def test_invalid_parameters_raise():
    with pytest.raises(ConfigError, match="voxel_size"):
        temporal_bone_phantom(voxel_size=-1.0)
    with pytest.raises(ConfigError, match="size"):
        temporal_bone_phantom(size=(1e-3, np.nan, 1e-3))
    with pytest.raises(ConfigError, match="bone_height"):
        PhantomParams(bone_height=20e-3)
    with pytest.raises(ConfigError, match="tegmen_tilt_deg"):
        PhantomParams(tegmen_tilt_deg=80.0)
    table = StructureTable(StructureTable.default().structures[:4])
    with pytest.raises(ConfigError, match="trabecular_bone"):
        temporal_bone_phantom(structures=table)


def test_anatomy_is_read_only(phantom):
    with pytest.raises(ValueError):
        phantom.labels[0, 0, 0] = 3
    with pytest.raises(TypeError):
        phantom.metadata["x"] = 1  # type: ignore[index]
