"""Tests of pivot calibration, paired-point registration and Slicer markups."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forcectl.errors import AnatomyError, ConfigError, InputError, RegistrationError
from forcectl.twin.registration import (
    invert_transform,
    load_slicer_markups,
    perturbed_registration,
    pivot_calibration,
    register_points,
    rms_displacement,
)


def random_rotation(rng, max_angle=np.pi):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    a = rng.uniform(-max_angle, max_angle)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def random_transform(rng):
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.uniform(-0.2, 0.2, 3)
    return T


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_register_points_exact_recovery(seed):
    rng = np.random.default_rng(seed)
    T = random_transform(rng)
    m = rng.uniform(-0.05, 0.05, (6, 3))
    f = m @ T[:3, :3].T + T[:3, 3]
    reg = register_points(m, f)
    np.testing.assert_allclose(reg.transform, T, atol=1e-12)
    assert reg.fre_rmse < 1e-12
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(reg.apply(m), f, atol=1e-12)
    np.testing.assert_allclose(reg.inverse() @ reg.transform, np.eye(4), atol=1e-12)


def test_register_points_noisy_fre_and_tre_within_expected_error():
    rng = np.random.default_rng(42)
    fle = 0.3e-3  # fiducial localisation error per axis [m]
    fre, tre = [], []
    for _ in range(200):
        T = random_transform(rng)
        m = rng.uniform(-0.04, 0.04, (8, 3))
        f = m @ T[:3, :3].T + T[:3, 3] + rng.normal(0, fle, (8, 3))
        reg = register_points(m, f)
        fre.append(reg.fre_rmse**2)
        target = np.zeros(3)  # centre of the fiducial cloud
        tre.append(np.sum((reg.apply(target) - (T[:3, :3] @ target + T[:3, 3])) ** 2))
        assert np.linalg.det(reg.rotation) == pytest.approx(1.0)
    # Fitzpatrick: E[FRE^2] = (1 - 2/N) FLE^2 with FLE^2 = 3 fle^2; TRE at the centroid ~ FLE^2 / N
    n = 8
    assert np.mean(fre) == pytest.approx((1 - 2 / n) * 3 * fle**2, rel=0.15)
    assert np.mean(tre) == pytest.approx(3 * fle**2 / n, rel=0.4)


def test_reflection_guard_returns_a_rotation():
    rng = np.random.default_rng(3)
    m = rng.uniform(-0.05, 0.05, (5, 3))
    f = m * np.array([-1.0, 1.0, 1.0])  # a mirror image: the best proper rotation is not a reflection
    reg = register_points(m, f)
    assert np.linalg.det(reg.rotation) == pytest.approx(1.0)
    assert reg.fre_rmse > 1e-3


def test_register_points_weights():
    rng = np.random.default_rng(4)
    T = random_transform(rng)
    m = rng.uniform(-0.05, 0.05, (5, 3))
    f = m @ T[:3, :3].T + T[:3, 3]
    f_bad = f.copy()
    f_bad[4] += 0.01  # an outlier with zero weight does not disturb the result
    reg = register_points(m, f_bad, weights=[1, 1, 1, 1, 0])
    np.testing.assert_allclose(reg.transform, T, atol=1e-10)


def test_register_points_degenerate_inputs_raise():
    with pytest.raises(RegistrationError, match="at least 3") as exc:
        register_points(np.zeros((2, 3)), np.zeros((2, 3)))
    assert exc.value.n_points == 2
    line = np.outer(np.linspace(0, 1, 5), [1.0, 2.0, 3.0])
    with pytest.raises(RegistrationError, match="collinear"):
        register_points(line, line + 1.0)
    with pytest.raises(RegistrationError, match="collinear"):
        register_points(np.ones((4, 3)), np.ones((4, 3)))
    with pytest.raises(InputError, match="fixed"):
        register_points(np.zeros((4, 3)), np.zeros((5, 3)))
    bad = np.eye(3)
    bad[0, 0] = np.nan
    with pytest.raises(InputError, match="moving"):
        register_points(bad, np.eye(3))


def pivot_poses(rng, tip, pivot, n, noise=0.0, max_angle=0.6):
    R = np.array([random_rotation(rng, max_angle) for _ in range(n)])
    t = pivot - R @ tip + rng.normal(0, noise, (n, 3)) if noise else pivot - R @ tip
    return R, t


def test_pivot_calibration_exact_and_noisy():
    rng = np.random.default_rng(0)
    tip = np.array([0.01, -0.02, 0.15])
    pivot = np.array([0.3, 0.1, -0.05])
    R, t = pivot_poses(rng, tip, pivot, 20)
    res = pivot_calibration(R, t)
    np.testing.assert_allclose(res.tip_offset, tip, atol=1e-12)
    np.testing.assert_allclose(res.pivot_point, pivot, atol=1e-12)
    assert res.rmse < 1e-12 and res.n_poses == 20
    noise = 0.2e-3
    R, t = pivot_poses(rng, tip, pivot, 200, noise=noise)
    res = pivot_calibration(R, t)
    assert np.linalg.norm(res.tip_offset - tip) < 1e-3
    assert np.linalg.norm(res.pivot_point - pivot) < 1e-3
    # residual RMS of a 6-parameter fit to 3n noisy equations: sqrt(3 sigma^2 (1 - 6/(3n)))
    assert res.rmse == pytest.approx(np.sqrt(3 * noise**2 * (1 - 6 / 600)), rel=0.1)


def test_pivot_calibration_degenerate_inputs_raise():
    rng = np.random.default_rng(1)
    tip, pivot = np.array([0, 0, 0.1]), np.zeros(3)
    R, t = pivot_poses(rng, tip, pivot, 2)
    with pytest.raises(RegistrationError, match="at least 3"):
        pivot_calibration(R, t)
    R = np.tile(np.eye(3), (10, 1, 1))
    with pytest.raises(RegistrationError, match="rotate"):
        pivot_calibration(R, np.zeros((10, 3)))
    # all rotations about one axis leave the tip undetermined along it
    angles = np.linspace(0, 1, 8)
    Rz = np.array([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in angles])
    with pytest.raises(RegistrationError, match="rotate"):
        pivot_calibration(Rz, pivot - Rz @ tip)
    not_rot = np.tile(np.eye(3), (4, 1, 1))
    not_rot[2] *= 2.0
    with pytest.raises(InputError, match="rotations") as exc:
        pivot_calibration(not_rot, np.zeros((4, 3)))
    assert exc.value.element == 2


def write_markups(path, points, system="LPS", units=None, statuses=None):
    cps = []
    for i, p in enumerate(points):
        cp = {"id": str(i + 1), "label": f"F-{i + 1}", "position": list(p)}
        if statuses:
            cp["positionStatus"] = statuses[i]
        cps.append(cp)
    mk = {"type": "Fiducial", "coordinateSystem": system, "controlPoints": cps}
    if units:
        mk["coordinateUnits"] = units
    path.write_text(json.dumps({"@schema": "markups-schema-v1.0.3", "markups": [mk]}))
    return path


def test_load_slicer_markups_units_and_convention(tmp_path):
    pts_mm = [[10.0, -20.0, 30.0], [1.5, 2.5, -3.5], [0.0, 0.0, 1.0]]
    path = write_markups(tmp_path / "f.mrk.json", pts_mm, system="LPS")
    mk = load_slicer_markups(path)
    assert mk.convention == "LPS" and mk.labels == ("F-1", "F-2", "F-3")
    np.testing.assert_allclose(mk.points, np.array(pts_mm) * 1e-3)
    ras = load_slicer_markups(path, convention="RAS")
    assert ras.convention == "RAS"
    np.testing.assert_allclose(ras.points, np.array(pts_mm) * 1e-3 * [-1, -1, 1])
    np.testing.assert_allclose(mk.point("F-2"), [1.5e-3, 2.5e-3, -3.5e-3])
    with pytest.raises(ConfigError, match="F-9"):
        mk.point("F-9")


def test_load_slicer_markups_skipped_and_errors(tmp_path):
    path = write_markups(tmp_path / "s.mrk.json", [[1, 2, 3], [4, 5, 6]], statuses=["defined", "undefined"])
    mk = load_slicer_markups(path)
    assert mk.labels == ("F-1",) and mk.skipped == ("F-2",)
    bad = write_markups(tmp_path / "b.mrk.json", [[1, 2, "x"]])
    with pytest.raises(AnatomyError, match="position") as exc:
        load_slicer_markups(bad)
    assert exc.value.source.endswith("b.mrk.json")
    assert exc.value.field == "markups[0].controlPoints[0].position"
    unit = write_markups(tmp_path / "u.mrk.json", [[1, 2, 3]], units="inch")
    with pytest.raises(AnatomyError, match="coordinateUnits"):
        load_slicer_markups(unit)
    (tmp_path / "j.mrk.json").write_text("{not json")
    with pytest.raises(AnatomyError, match="JSON"):
        load_slicer_markups(tmp_path / "j.mrk.json")
    with pytest.raises(AnatomyError, match="cannot read"):
        load_slicer_markups(tmp_path / "missing.mrk.json")


def test_markups_to_registration_round_trip(tmp_path):
    rng = np.random.default_rng(7)
    T = random_transform(rng)
    pts = rng.uniform(-40, 40, (5, 3))
    image = load_slicer_markups(write_markups(tmp_path / "img.mrk.json", pts))
    tracker_pts = image.points @ T[:3, :3].T + T[:3, 3]
    reg = register_points(image.points, tracker_pts)
    np.testing.assert_allclose(reg.transform, T, atol=1e-10)


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_perturbed_registration_has_requested_rms(share):
    rng = np.random.default_rng(11)
    base = random_transform(rng)
    centre = np.array([0.01, 0.02, -0.01])
    T = perturbed_registration(rng, 0.5e-3, base=base, centre=centre, radius=10e-3, rotation_share=share)
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    c_source = (invert_transform(base) @ np.append(centre, 1.0))[:3]
    assert rms_displacement(T, base, centre=c_source, radius=10e-3) == pytest.approx(0.5e-3, rel=1e-9)
    # Monte Carlo over the ball agrees with the closed form
    u = rng.normal(size=(40000, 3))
    u *= (10e-3 * rng.uniform(size=(40000, 1)) ** (1 / 3)) / np.linalg.norm(u, axis=1, keepdims=True)
    q = centre + u
    p = q @ invert_transform(base)[:3, :3].T + invert_transform(base)[:3, 3]
    d = (p @ T[:3, :3].T + T[:3, 3]) - q
    assert np.sqrt(np.mean(np.sum(d**2, axis=1))) == pytest.approx(0.5e-3, rel=0.03)


def test_perturbed_registration_seeded_and_validated():
    a = perturbed_registration(np.random.default_rng(1), 0.5e-3)
    b = perturbed_registration(np.random.default_rng(1), 0.5e-3)
    np.testing.assert_array_equal(a, b)
    assert np.allclose(perturbed_registration(np.random.default_rng(1), 0.0), np.eye(4))
    with pytest.raises(ConfigError, match="rotation_share"):
        perturbed_registration(np.random.default_rng(1), 1e-3, rotation_share=1.5)
    with pytest.raises(ConfigError, match="rms_error"):
        perturbed_registration(np.random.default_rng(1), -1e-3)
    with pytest.raises(ConfigError, match="rotation_share"):
        perturbed_registration(np.random.default_rng(1), 0.1, radius=1e-3)
