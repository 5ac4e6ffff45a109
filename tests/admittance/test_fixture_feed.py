"""The fixtures' feed row: the feed along the tool-tissue force near a critical structure, bounded below its limit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_fixtures import DT, placed_twin

from forcectl.admittance import RobotModel
from forcectl.admittance.fixtures import VirtualFixtures, feed_row
from forcectl.config import Structure, StructureTable
from forcectl.controller import SituationalAwareController
from forcectl.errors import ConfigError

LIMIT = 1.0  # tegmen: lambda 0.8 N + safety margin 0.2 N
GAIN = 5e-3  # default feed gain [m/(s*N)]


@pytest.fixture(scope="module")
def rems():
    return RobotModel.rems()


def table_with(**fields) -> StructureTable:
    return StructureTable(
        tuple(dataclasses.replace(s, **fields) if s.is_critical else s for s in StructureTable.default())
    )


# -- parameters -----------------------------------------------------------------------------------------


def test_feed_gain_default_yaml_and_bad_values():
    t = StructureTable.default()
    assert t["tegmen"].fixture_feed_gain == GAIN and t["cortical_bone"].fixture_feed_gain == GAIN
    data = t.to_dict()
    assert data["structures"][1]["fixture_feed_gain_mm_s_per_N"] == 5.0
    assert data["structures"][1]["fixture_feed_mm"] == 1.9
    data["structures"][1]["fixture_feed_gain_mm_s_per_N"] = 0.0  # off: the distance row only
    data["structures"][1]["fixture_feed_mm"] = 1.7
    u = StructureTable.from_dict(data)
    assert u["tegmen"].fixture_feed_gain == 0.0 and u["tegmen"].fixture_feed_distance == pytest.approx(1.7e-3)
    for bad in (0.0, -1.0, float("nan")):
        data["structures"][1]["fixture_feed_mm"] = bad
        with pytest.raises(ConfigError) as e:
            StructureTable.from_dict(data, "table.yaml")
        assert "fixture_feed_mm" in e.value.parameter
    data["structures"][1]["fixture_feed_mm"] = 1.9
    for bad in (-1.0, float("nan"), float("inf"), "fast"):
        data["structures"][1]["fixture_feed_gain_mm_s_per_N"] = bad
        with pytest.raises(ConfigError) as e:
            StructureTable.from_dict(data, "table.yaml")
        assert "fixture_feed_gain_mm_s_per_N" in e.value.parameter and e.value.source == "table.yaml"
    with pytest.raises(ConfigError, match=r"structures\[tegmen\]\.fixture_feed_gain"):
        Structure("tegmen", "critical", 1.5e-3, 0.8, fixture_feed_gain=-1e-3)


# -- the row ----------------------------------------------------------------------------------------------


def test_feed_row_formula(rems):
    J = rems.jacobian(np.array(rems.q_neutral))
    a, b = feed_row(np.array([0.0, 3.0, 4.0]), J, GAIN, LIMIT, 0.6)
    np.testing.assert_allclose(a, np.array([0.0, 0.6, 0.8]) @ J[:3])
    assert b == pytest.approx(-GAIN * 0.4)
    assert feed_row(np.array([0.0, 0.0, 1.0]), J, GAIN, LIMIT, 1.7)[1] == 0.0  # above the limit: no feed, no retreat


def states(rems, twin, forces, dt=DT, lift_after=None):
    """Twin states at the neutral tip with |F_T| per tick (optionally lifted 1 mm after tick ``lift_after``)."""
    p, _, J = rems.tip_and_jacobian(np.array(rems.q_neutral))
    out = []
    for k, F in enumerate(forces):
        up = 1e-3 if lift_after is not None and k > lift_after else 0.0
        out.append(twin.update(p + [0.0, 0.0, up], F, k * dt, drill_on=False))
    return out, J


def test_feed_row_only_while_the_structure_is_operating(rems):
    twin = placed_twin(rems, 1.2e-3)  # burr in the bone, 1.2 mm above the tegmen: within its margin
    fx = VirtualFixtures(twin.anatomy.structures, twin)
    (s_free, s_contact), J = states(rems, twin, [0.1, 0.6])
    F_T = np.array([0.3, 0.0, 0.4]) * 0.6 / 0.5  # 0.6 N, sideways and up: cutting the bone over the plate
    assert s_free.classification.name is None
    A, b = fx.rows(s_free, J, F_T)  # no contact: the distance row only
    assert A.shape[0] == 1 and fx.feed is None and fx.active == ("tegmen",)
    assert s_contact.classification.name == "tegmen"
    A, b = fx.rows(s_contact, J, F_T)
    assert A.shape[0] == 2 and fx.feed == "tegmen"
    np.testing.assert_allclose(A[1], F_T / np.linalg.norm(F_T) @ J[:3])
    assert b[1] == pytest.approx(-GAIN * (LIMIT - 0.6))
    assert fx.rows(s_contact, J, None)[0].shape[0] == 1  # no force vector given: no feed row
    off = placed_twin(rems, 1.2e-3, table_with(fixture_feed_gain=0.0))
    fx_off = VirtualFixtures(off.anatomy.structures, off)
    (_, s_off), J = states(rems, off, [0.1, 0.6])
    assert fx_off.rows(s_off, J, F_T)[0].shape[0] == 1 and fx_off.feed is None


def test_feed_row_without_distance_row(rems):
    """Beyond the activation distance but within the feed distance: the feed row alone."""
    table = table_with(fixture_activation_distance=1.0e-3, fixture_safety_distance=0.3e-3)
    twin = placed_twin(rems, 1.2e-3, table)
    fx = VirtualFixtures(table, twin)
    (s,), J = states(rems, twin, [0.9])
    A, b = fx.rows(s, J, np.array([0.0, 0.0, 0.9]))
    assert fx.active == () and fx.feed == "tegmen" and A.shape == (1, rems.nv)
    assert b[0] == pytest.approx(-GAIN * 0.1)


def test_no_contact_or_bone_operating_means_no_feed_row(rems):
    """The row needs the structure operating and a force direction: contact ended, or over bone only, no row."""
    twin = placed_twin(rems, 1.2e-3)
    fx = VirtualFixtures(twin.anatomy.structures, twin)
    (s_contact, s_after), J = states(rems, twin, [0.8, 0.1])
    fx.rows(s_contact, J, np.array([0.0, 0.8, 0.0]))
    assert fx.feed == "tegmen"
    fx.rows(s_after, J, np.array([0.0, 0.0, 0.1]))
    assert fx.feed is None  # |F_T| below the contact threshold: no operating structure, no direction
    far = placed_twin(rems, 2.5e-3)  # 2.5 mm above the plate: beyond the 1.9 mm feed distance
    fx_far = VirtualFixtures(far.anatomy.structures, far)
    (s_bone,), J = states(rems, far, [1.2])
    assert s_bone.classification.name == "cortical_bone"
    assert fx_far.rows(s_bone, J, np.array([0.0, 0.0, 1.2])) is None and fx_far.feed is None


def test_feed_row_reaches_beyond_the_margin(rems):
    """1.7 mm from the plate the bone is operating (limit 1.5 N), but the feed is already held below the tegmen's 1 N."""
    twin = placed_twin(rems, 1.7e-3)
    fx = VirtualFixtures(twin.anatomy.structures, twin)
    (s,), J = states(rems, twin, [1.2])
    assert s.classification.name != "tegmen" and s.distances[1] == pytest.approx(1.7e-3, abs=0.1e-3)
    A, b = fx.rows(s, J, np.array([0.0, 1.2, 0.0]))
    assert fx.active == () and fx.feed == "tegmen" and A.shape == (1, rems.nv)
    np.testing.assert_allclose(A[0], np.array([0.0, 1.0, 0.0]) @ J[:3])
    assert b[0] == 0.0  # 1.2 N is above the tegmen's limit: no feed into the bone, no retreat asked
    near = table_with(fixture_feed_distance=1.5e-3)
    t2 = placed_twin(rems, 1.7e-3, near)
    (s2,), J = states(rems, t2, [1.2])
    assert VirtualFixtures(near, t2).rows(s2, J, np.array([0.0, 1.2, 0.0])) is None


def test_feed_distance_beyond_the_band_is_refused(rems):
    table = table_with(fixture_feed_distance=2.5e-3)
    twin = placed_twin(rems, 1.2e-3, table)  # band 3 mm: 2.5 mm + the 1 mm burr reaches past it
    with pytest.raises(ConfigError, match=r"structures\[facial_nerve\]\.fixture_feed_distance"):
        VirtualFixtures(table, twin)


# -- closed loop -----------------------------------------------------------------------------------------


def cutting_loop(rems, fixtures, hardness, ticks=1000, F_H=3.0):
    """The hand pushes sideways (+x) through the bone over the plate; the bone's force follows the feed.

    Erosion model of the simulator: depth rate = feed - k F / H, F = K depth (K = 12 kN/m,
    k = 1.5e-3 m/(N*s)), the force against the feed (-x). Returns |F_T| per tick.
    """
    K, k_rem = 12000.0, 1.5e-3
    twin = placed_twin(rems, 1.0e-3)
    ctl = SituationalAwareController(rems, twin=twin, dt=DT, fixtures=fixtures)
    q = np.array(rems.q_neutral, dtype=float)
    ctl.engage(0.0, q)
    F, out = 0.0, []
    for i in range(ticks):
        res = ctl.step(i * DT, q, np.array([F_H, 0, 0, 0, 0, 0.0]), np.array([-F, 0.0, 0.0]))
        assert res.fault is None, res.fault
        v = float((rems.jacobian(q)[:3] @ res.dq)[0])
        depth = max(F / K + (v - k_rem * F / hardness) * DT, 0.0)
        F = K * depth
        q = q + res.dq * DT
        out.append(F)
    return np.array(out), ctl


@pytest.mark.parametrize(("hardness", "F_H"), [(1.0, 1.5), (0.4, 3.0)])  # cortical, trabecular
def test_cutting_force_stays_below_the_limit(rems, hardness, F_H):
    """Force control alone settles above the 1 N limit; the feed row holds the force at L a / (1 + a)."""
    f_off, _ = cutting_loop(rems, False, hardness, F_H=F_H)
    f_on, ctl = cutting_loop(rems, None, hardness, F_H=F_H)
    assert ctl.fixtures.feed == "tegmen"
    assert f_off[-250:].mean() > 1.2 * LIMIT  # (the burr stays over the plate: 2 s at about 2 mm/s)
    a = GAIN * hardness / 1.5e-3
    assert f_on[-250:].mean() == pytest.approx(LIMIT * a / (1 + a), rel=0.05)
    assert f_on[200:].max() < LIMIT
