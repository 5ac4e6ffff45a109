"""Tests of the Anatomy container and the depth-based bone split."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.config import Structure, StructureTable
from forcectl.errors import AnatomyError, ConfigError
from forcectl.twin.anatomy import Anatomy, bone_depth, split_bone_by_depth

TWO = StructureTable((Structure("facial_nerve", "critical", 1.5e-3, 0.8), Structure("cortical_bone", "bone", 0.0, 1.3)))


def small(labels=None, **kw):
    if labels is None:
        labels = np.zeros((4, 5, 6), dtype=np.int16)
        labels[1, 1, 1] = 1
        labels[2:, 2:, 2:] = 2
    return Anatomy.from_spacing(labels, (1e-3, 2e-3, 3e-3), TWO, {"facial_nerve": 1, "cortical_bone": 2}, **kw)


def test_affine_round_trip_and_geometry():
    rng = np.random.default_rng(0)
    A = np.eye(4)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    A[:3, :3] = Q @ np.diag([0.2e-3, 0.3e-3, 0.4e-3])
    A[:3, 3] = rng.normal(size=3) * 0.01
    labels = small().labels
    a = Anatomy(labels, A, TWO, {"facial_nerve": (1,), "cortical_bone": (2,)}, "RAS")
    ijk = rng.uniform(0, 4, (10, 3))
    np.testing.assert_allclose(a.world_to_voxel(a.voxel_to_world(ijk)), ijk, atol=1e-9)
    np.testing.assert_allclose(a.spacing, [0.2e-3, 0.3e-3, 0.4e-3])
    np.testing.assert_allclose(a.voxel_to_world([1, 0, 0]) - a.voxel_to_world([0, 0, 0]), A[:3, 0])
    assert not a.is_axis_aligned
    s = small(origin=(0.01, 0.02, 0.03))
    np.testing.assert_allclose(s.voxel_to_world([1, 2, 3]), [0.011, 0.024, 0.039])
    assert s.voxel_volume_mm3() == pytest.approx(6.0)
    lo, hi = s.bounds()
    np.testing.assert_allclose(lo, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(hi, [0.013, 0.028, 0.045])


def test_masks_copy_metadata_and_read_only():
    s = small(metadata={"note": 1})
    assert s.mask("facial_nerve").sum() == 1
    assert s.metadata["note"] == 1
    with pytest.raises(TypeError):
        s.metadata["x"] = 2  # type: ignore[index]
    with pytest.raises(ValueError):
        s.labels[0, 0, 0] = 1
    c = s.copy()
    assert c.labels is not s.labels and c.metadata["note"] == 1
    np.testing.assert_array_equal(c.labels, s.labels)
    new = s.labels.copy()
    new[0, 0, 0] = 1
    w = s.with_labels(new)
    assert w.mask("facial_nerve").sum() == 2 and w.metadata["note"] == 1
    np.testing.assert_array_equal(w.affine, s.affine)
    with pytest.raises(AnatomyError, match="facial_nerve"):
        s.with_labels(np.where(s.labels == 1, 0, s.labels))
    with pytest.raises(AnatomyError, match="shape"):
        s.with_labels(new[:-1])
    with pytest.raises(ConfigError, match="tegmen"):
        s.mask("tegmen")


def test_validation_errors_name_the_field():
    labels = small().labels
    with pytest.raises(AnatomyError, match="spacing"):
        Anatomy.from_spacing(labels, (1e-3, np.nan, 1e-3), TWO, {"facial_nerve": 1, "cortical_bone": 2})
    with pytest.raises(AnatomyError, match="labels"):
        Anatomy.from_spacing(labels.astype(float), (1e-3,) * 3, TWO, {"facial_nerve": 1, "cortical_bone": 2})
    with pytest.raises(AnatomyError, match="do not occur"):
        Anatomy.from_spacing(labels, (1e-3,) * 3, TWO, {"facial_nerve": 7, "cortical_bone": 2})
    with pytest.raises(AnatomyError, match="no label values"):
        Anatomy.from_spacing(labels, (1e-3,) * 3, TWO, {"facial_nerve": 1})
    with pytest.raises(AnatomyError, match="convention"):
        small(convention="XYZ")


def test_bone_depth_of_a_slab_is_distance_to_its_faces():
    h = 0.1e-3
    tissue = np.zeros((10, 10, 40), dtype=bool)
    tissue[:, :, 5:35] = True  # slab through the whole x/y extent: the border is not a surface
    d = bone_depth(tissue, (h, h, h))
    k = np.arange(40)
    expect = np.where((k >= 5) & (k < 35), np.minimum(k - 5 + 0.5, 35 - k - 0.5) * h, 0.0)
    np.testing.assert_allclose(d[3, 4, :], expect, atol=1e-9)
    np.testing.assert_allclose(d, np.broadcast_to(expect, d.shape), atol=1e-9)
    assert np.all(bone_depth(np.ones((3, 3, 3), bool), (h, h, h)) == np.inf)
    assert np.all(bone_depth(np.zeros((3, 3, 3), bool), (h, h, h)) == 0)


def test_split_bone_by_depth_partitions_and_ignores_internal_structures():
    h = 0.2e-3
    tissue = np.zeros((40, 40, 40), dtype=bool)
    tissue[2:38, 2:38, 2:38] = True
    nerve = np.zeros_like(tissue)
    nerve[18:22, 18:22, 5:35] = True  # an internal structure is not an outer surface
    bone = tissue & ~nerve
    cortical, trabecular = split_bone_by_depth(bone, tissue, (h, h, h), 1.5e-3)
    assert not np.any(cortical & trabecular)
    np.testing.assert_array_equal(cortical | trabecular, bone)
    # bone right next to the nerve, deep in the block, is trabecular
    assert trabecular[17, 19, 20] and trabecular[22, 19, 20]
    # the shell along a line through the centre is 1.5 mm (7.5 voxels -> centres 0.1 .. 1.5 mm: 8 voxels)
    line = cortical[2:, 10, 10]
    n = int(np.argmin(line))
    assert n == 8
    thicker, _ = split_bone_by_depth(bone, tissue, (h, h, h), 3.0e-3)
    assert thicker.sum() > cortical.sum() and np.all(thicker[cortical])
    with pytest.raises(ConfigError, match="cortical_thickness"):
        split_bone_by_depth(bone, tissue, (h, h, h), -1.0)


@pytest.mark.parametrize(
    "module", ["anatomy", "loaders", "phantom", "registration", "family", "sdf", "drilling", "twin", "state"]
)
def test_every_exported_name_resolves_and_the_package_reexports_the_same_objects(module):
    """Each module's helpers resolve there; the package exports a few concepts, the very same objects."""
    import importlib

    import forcectl.twin as twin

    mod = importlib.import_module(f"forcectl.twin.{module}")
    for name in mod.__all__:
        assert getattr(mod, name) is not None
        if name in twin.__all__:
            assert getattr(twin, name) is getattr(mod, name), name


def test_the_package_exports_the_concepts_a_user_composes():
    import forcectl.twin as twin

    assert len(twin.__all__) <= 16, twin.__all__
    for name in ("DigitalTwin", "TwinState", "Anatomy", "SignedDistanceField", "BurrDrilling", "load_anatomy"):
        assert name in twin.__all__
