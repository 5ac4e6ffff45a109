"""Plans on drawn anatomies: every critical structure approached to its margin without drilling into it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from forcectl.config import StructureTable
from forcectl.errors import ConfigError
from forcectl.sim.coverage import plan_reach, session_coverage
from forcectl.sim.plan import DrillingPlan
from forcectl.twin import drawn_anatomy

CRITICAL = ("facial_nerve", "tegmen", "sigmoid_sinus")


@pytest.fixture(scope="module")
def anatomies():
    return [drawn_anatomy(s, voxel_size=0.3e-3) for s in (0, 3, 4, 5)]


def test_plan_skeletonises_every_critical_structure_of_drawn_anatomies(anatomies):
    for a in anatomies:
        plan = DrillingPlan.from_anatomy(a)
        assert set(plan.names) == set(a.structures.names)  # both bone types and every critical structure
        reach = plan_reach(plan, a)
        assert reach.unreachable == {}, (a.source, reach.unreachable)
        for name in CRITICAL:
            # within the margin, but the planned burr never enters the structure (bone is left over it)
            assert 0.0 < reach.closest_m[name] <= a.structures[a.structures.index(name)].margin, (a.source, name)
        assert reach.closest_m["cortical_bone"] == 0.0 and reach.closest_m["trabecular_bone"] == 0.0
        # bone regions drill out of every critical margin: the surgeon and the metrics see bone there
        bone_only = DrillingPlan(tuple(r for r in plan.regions if not r.critical), plan.approach)
        near = plan_reach(bone_only, a).closest_m
        for name in CRITICAL:
            assert near[name] > a.structures[a.structures.index(name)].margin, (a.source, name, near[name])


def test_a_plan_that_cannot_reach_a_structure_says_so(anatomies):
    a = anatomies[0]
    no_sinus = DrillingPlan.from_anatomy(a, order=("cortical_bone", "facial_nerve", "trabecular_bone", "tegmen"))
    reach = plan_reach(no_sinus, a)
    assert "sigmoid_sinus" in reach.unreachable and "no region" in reach.unreachable["sigmoid_sinus"]
    shy = DrillingPlan.from_anatomy(a, residual=3e-3)  # leaves 3 mm of bone: never within the 1.5 mm margin
    reach = plan_reach(shy, a)
    assert set(reach.unreachable) == set(CRITICAL)
    assert all("no closer than" in v for v in reach.unreachable.values())


def _recording(d_sinus, region):
    n = len(region)
    table = StructureTable.default()
    cols = {"t": np.arange(n) * 0.5, "region": region}
    for s in table:
        cols[f"d_{s.name}"] = np.full(n, 5e-3)
        if s.is_critical:
            cols[f"injury_{s.name}"] = np.zeros(n, dtype=int)
    cols["d_sigmoid_sinus"] = np.asarray(d_sinus)
    cols["d_cortical_bone"] = np.array([-1e-4] * n)
    plan = ["cortical_bone", "facial_nerve", "trabecular_bone", "tegmen", "sigmoid_sinus"]
    return SimpleNamespace(ticks=pd.DataFrame(cols), metadata={"plan": plan}), table


def test_session_coverage_times_and_reasons():
    rec, table = _recording([5e-3, 1e-3, 1e-3, 2e-3, 5e-3], ["cortical_bone"] * 2 + ["sigmoid_sinus"] * 3)
    cov = session_coverage(rec, table)
    assert cov.near_time_s["sigmoid_sinus"] == pytest.approx(1.0)  # two ticks of 0.5 s within 1.5 mm
    assert cov.near_time_s["cortical_bone"] == pytest.approx(2.0)
    assert cov.region_time_s["cortical_bone"] == pytest.approx(1.0)
    assert cov.closest_m["sigmoid_sinus"] == pytest.approx(1e-3)
    assert cov.not_approached["tegmen"].startswith("its plan region was not reached")
    assert "sigmoid_sinus" not in cov.not_approached
    rec, table = _recording([4e-3] * 5, ["sigmoid_sinus"] * 5)
    assert "closest 4.00 mm" in session_coverage(rec, table).not_approached["sigmoid_sinus"]
    assert session_coverage(rec, table).to_dict()["closest_mm"]["sigmoid_sinus"] == pytest.approx(4.0)


def test_crop_to_plan_keeps_the_patient_frame_and_every_structure(anatomies):
    from forcectl.sim.plan import crop_to_plan
    from forcectl.twin import Anatomy

    base = anatomies[1]
    n = 2 * max(base.shape)
    labels = np.zeros((n, n, n), dtype=base.labels.dtype)
    off = np.array([5, 17, 3])
    labels[off[0] : off[0] + base.shape[0], off[1] : off[1] + base.shape[1], off[2] : off[2] + base.shape[2]] = (
        base.labels
    )
    affine = base.affine.copy()
    affine[:3, 3] = base.voxel_to_world(-off.astype(float))
    big = Anatomy(labels, affine, base.structures, dict(base.label_values), base.convention, "big")
    plan = DrillingPlan.from_anatomy(big)
    small = crop_to_plan(big, plan)
    assert np.prod(small.shape) < np.prod(big.shape) / 2
    lo = np.array(small.metadata["crop"][0])
    np.testing.assert_allclose(small.voxel_to_world([0, 0, 0]), big.voxel_to_world(lo))
    for name in base.structures.names:
        assert small.mask(name).any()
    # every planned point keeps at least the pad of anatomy around it
    ijk = small.world_to_voxel(np.concatenate([r.waypoints for r in plan.regions]))
    assert ijk.min() >= 0 and np.all(ijk.max(axis=0) <= np.array(small.shape) - 1)
    assert crop_to_plan(small, DrillingPlan.from_anatomy(small), pad=1.0, air_pad=1.0) is small  # nothing to crop
    # the air beyond the fields' band of the material goes: with the whole path kept (pad 1 m) the box is
    # the material's grown by air_pad, every material voxel kept
    tight = crop_to_plan(big, plan, pad=1.0, air_pad=2e-3)
    m = np.argwhere(big.labels > 0)
    n_air = int(np.ceil(2e-3 / big.spacing[0]))
    lo_m, hi_m = np.maximum(m.min(axis=0) - n_air, 0), np.minimum(m.max(axis=0) + 1 + n_air, big.shape)
    assert tight.shape == tuple(int(v) for v in hi_m - lo_m)
    assert (tight.labels > 0).sum() == (big.labels > 0).sum()
    assert np.prod(crop_to_plan(big, plan, air_pad=2e-3).shape) <= np.prod(small.shape)


def test_bands_and_bone_removed_near_each_structure(anatomies):
    from forcectl.sim.coverage import removed_near, structure_bands

    a = anatomies[0]
    bands = structure_bands(a)
    assert set(bands) == set(CRITICAL)
    labels = np.asarray(a.labels).ravel()
    bone = np.concatenate([a.label_values["cortical_bone"], a.label_values["trabecular_bone"]])
    pts = {n: a.voxel_to_world(np.argwhere(a.mask(n)).astype(float)) for n in CRITICAL}
    for name, idx in bands.items():
        assert idx.size > 0 and np.isin(labels[idx], bone).all()  # bone only
        # every band voxel lies within the margin of the structure; the voxels just outside it do not
        ijk = np.stack(np.unravel_index(idx[:: max(1, idx.size // 50)], a.shape), 1).astype(float)
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pts[name]).query(a.voxel_to_world(ijk))
        assert d.max() <= 1.5e-3 + 1e-9
    initial = np.ones(a.shape)
    final = initial.copy()
    vox = float(np.prod(a.spacing))
    nerve = bands["facial_nerve"]
    final.ravel()[nerve[:10]] = 0.25  # three quarters of ten voxels drilled away near the nerve
    far = np.setdiff1d(np.flatnonzero(np.isin(labels, bone)), np.concatenate(list(bands.values())))
    final.ravel()[far[:100]] = 0.0  # bone far from every structure: counted nowhere
    got = removed_near(initial, final, bands, vox)
    expect = 7.5 * vox * 1e9
    assert got["facial_nerve"] == pytest.approx(expect)
    overlap = {n: np.isin(nerve[:10], bands[n]).sum() for n in ("tegmen", "sigmoid_sinus")}
    for n, k in overlap.items():
        assert got[n] == pytest.approx(0.75 * k * vox * 1e9)
    with pytest.raises(ConfigError, match="final"):
        removed_near(initial, final[:-1], bands, vox)


def test_a_session_reports_the_bone_removed_near_each_structure(anatomies):
    from forcectl.sim import run_session

    res = run_session(anatomies[0], "novice", duration=2.0, seed=1, progress=False)
    assert set(res.removed_near_mm3) == set(CRITICAL)
    assert all(v >= 0.0 for v in res.removed_near_mm3.values())
    # the bone removed in each band is part of the bone removed
    bone = res.removed_volume_mm3["cortical_bone"] + res.removed_volume_mm3["trabecular_bone"]
    assert bone > 0.0 and max(res.removed_near_mm3.values()) <= bone * (1 + 1e-9)


#: Time [s] every critical structure gets within its margin in a 60 s session on a drawn anatomy with the
#: study's deep share (the second half of each critical region's 12 s sweeps its deep path).
NEAR_S = 2.0


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "profile"), [(0, "novice"), (3, "novice"), (1, "attending")])
def test_surgeons_spend_time_near_every_critical_structure_of_drawn_anatomies(seed, profile, tmp_path):
    from forcectl.io.recording import read_recording
    from forcectl.sim.runner import run_session
    from forcectl.study.anatomies import DEEP_SHARE

    a = drawn_anatomy(seed)
    rec_path = tmp_path / "s.mcap"
    run_session(a, profile, seed=0, duration=60.0, recording=rec_path, deep_share=DEEP_SHARE, progress=False)
    cov = session_coverage(read_recording(rec_path), a.structures)
    assert cov.not_approached == {}, cov.not_approached
    for name in CRITICAL:
        assert cov.near_time_s[name] >= NEAR_S, (seed, profile, name, cov.near_time_s)
        assert cov.injury_voxels[name] == 0, (seed, profile, name, cov.injury_voxels)


def _cover_at(a, name, p, approach, radius=0.5e-3):
    """Bone cover [m] over structure ``name`` at the lateral position of ``p``: material top less the structure's top."""
    lateral = lambda x: x - np.outer(x @ approach, approach)  # noqa: E731
    mat = a.voxel_to_world(np.argwhere(a.labels > 0).astype(float))
    own = a.voxel_to_world(np.argwhere(a.mask(name)).astype(float))
    q = lateral(p[None, :])[0]
    near_mat = np.linalg.norm(lateral(mat) - q, axis=1) <= radius
    near_own = np.linalg.norm(lateral(own) - q, axis=1) <= radius
    if not near_own.any():
        return -np.inf
    return float((mat[near_mat] @ approach).max() - (own[near_own] @ approach).max())


def test_skeletonising_starts_where_the_structure_lies_under_bone_to_thin(anatomies):
    from forcectl.sim.plan import THINNING_COVER

    thin = 0
    for a in anatomies:
        plan = DrillingPlan.from_anatomy(a)
        for r in plan.regions:
            if not r.critical:
                continue
            apex_cover = a.metadata["cover"][r.structure]
            thin += apex_cover < THINNING_COVER - 0.3e-3
            # the centre of the deep path's first (centre) line: the region's anchor
            anchor = r.deep_path[1]
            cover = _cover_at(a, r.structure, anchor, plan.approach)
            # under the anchor the structure lies under the thinning band (a voxel of tolerance), even where
            # its apex is under a few tenths of a millimetre
            assert cover >= THINNING_COVER - 0.35e-3, (a.source, r.structure, apex_cover, cover)
    assert thin >= 2  # drawn 0 (tegmen 0.4 mm) and 3 (sinus 0.4 mm): the apex rule would have skimmed them


def test_session_coverage_tells_approached_from_drilled():
    rec, table = _recording([5e-3, 1e-3, 1e-3, 1e-3, 5e-3], ["cortical_bone"] * 2 + ["sigmoid_sinus"] * 3)
    ticks = rec.ticks
    ticks["contact"] = [True, True, False, False, False]  # within the sinus's margin only in air
    ticks["operating"] = ["cortical_bone", "cortical_bone", "", "", ""]
    cov = session_coverage(rec, table)
    assert cov.near_time_s["sigmoid_sinus"] == pytest.approx(1.5)
    assert cov.drilled_time_s["sigmoid_sinus"] == 0.0 and cov.drilled_time_s["cortical_bone"] == pytest.approx(1.0)
    assert "sigmoid_sinus" not in cov.not_approached
    assert cov.not_drilled["sigmoid_sinus"].startswith("1.5 s within its margin, never in contact")
    assert set(cov.not_drilled) == {"sigmoid_sinus"}  # the others were never near: not_approached names them
    ticks.loc[3, "contact"] = True
    ticks.loc[3, "operating"] = "sigmoid_sinus"
    cov = session_coverage(rec, table)
    assert cov.drilled_time_s["sigmoid_sinus"] == pytest.approx(0.5) and cov.not_drilled == {}
    assert cov.to_dict()["drilled_time_s"]["sigmoid_sinus"] == pytest.approx(0.5)


def test_a_session_drills_every_critical_structure_even_under_thin_cover(anatomies, tmp_path):
    """60 s of the study's surgeon on drawn anatomy 3 (sinus under 0.4 mm at its apex): each structure drilled."""
    from forcectl.io.recording import read_recording
    from forcectl.sim import run_session
    from forcectl.study.anatomies import DEEP_SHARE

    a = anatomies[1]
    assert a.metadata["cover"]["sigmoid_sinus"] < 0.5e-3
    path = tmp_path / "s.mcap"
    res = run_session(a, "novice", False, seed=0, recording=path, deep_share=DEEP_SHARE, fixtures=False, progress=False)
    cov = session_coverage(read_recording(path), a.structures)
    assert cov.not_approached == {} and cov.not_drilled == {}, (cov.not_approached, cov.not_drilled)
    for name in CRITICAL:
        # drilled with the structure as the operating structure for over a second; never injured
        assert cov.drilled_time_s[name] > 1.0, (name, cov.drilled_time_s)
        assert res.injury_voxels[name] == 0
    assert cov.drilled_time_s["cortical_bone"] > 5.0 and cov.drilled_time_s["trabecular_bone"] > 1.0
