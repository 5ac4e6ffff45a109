"""Drilling plans from an anatomy: one region per structure, clearance over the critical structures."""

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.sim.plan import DrillingPlan
from forcectl.twin.phantom import temporal_bone_phantom


@pytest.fixture(scope="module")
def phantom():
    return temporal_bone_phantom()


@pytest.fixture(scope="module")
def plan(phantom):
    return DrillingPlan.from_anatomy(phantom)


def points(anatomy, name):
    return anatomy.voxel_to_world(np.argwhere(anatomy.mask(name)).astype(float))


def min_dist(a, b):
    return min(
        float(np.min(np.linalg.norm(a[:, None, :] - b[None, i : i + 2000, :], axis=2))) for i in range(0, len(b), 2000)
    )


def test_every_structure_gets_a_region_in_the_default_order(plan, phantom):
    assert sorted(plan.names) == sorted(phantom.structures.names)
    assert plan.names[0] == "cortical_bone"
    assert np.allclose(plan.approach, [0, 0, 1], atol=1e-6)  # air is above the phantom's bone


def test_waypoints_keep_the_burr_clear_of_every_critical_structure(plan, phantom):
    r, residual = 1e-3, 0.6e-3
    voxel_diag = float(np.linalg.norm(phantom.spacing))
    crit = np.concatenate([points(phantom, n) for n in ("facial_nerve", "tegmen", "sigmoid_sinus")])
    for region in plan.regions:
        d = min_dist(region.waypoints, crit)
        assert d >= r + 0.3e-3 - voxel_diag, region.structure
        if region.critical:
            # the deepest level leaves about `residual` of bone over the structure it thins
            final = region.waypoints[-region.final :]
            d_own = min_dist(final, points(phantom, region.structure))
            assert r + residual - voxel_diag <= d_own <= r + residual + 2.5e-3


def test_entries_are_in_air_above_the_bone(plan, phantom):
    for region in plan.regions:
        ijk = np.rint(phantom.world_to_voxel(region.entry)).astype(int)
        inside = np.all((ijk >= 0) & (ijk < phantom.shape))
        assert not inside or phantom.labels[tuple(ijk)] == 0
        assert region.entry[2] > 0.0  # the phantom's bone surface is z = 0


def test_plan_follows_a_given_approach_and_order(phantom):
    p = DrillingPlan.from_anatomy(phantom, approach=[0, 0, 2.0], order=("tegmen", "cortical_bone"))
    assert p.names == ("tegmen", "cortical_bone")
    with pytest.raises(ConfigError, match="order"):
        DrillingPlan.from_anatomy(phantom, order=("cochlea",))
    with pytest.raises(ConfigError, match="approach"):
        DrillingPlan.from_anatomy(phantom, approach=[0, 0, 0])
