"""Per-structure narrow bands: each field exact within gamma_n + r + 0.5 mm, clamped values compare right."""

from __future__ import annotations

import numpy as np
import pytest
from test_twin_twin import TOP, block_anatomy

from forcectl.twin.sdf import SignedDistanceField, structure_bands
from forcectl.twin.twin import DigitalTwin


@pytest.fixture(scope="module")
def anatomy():
    return block_anatomy()


def test_default_bands_follow_each_structures_margin(anatomy):
    twin = DigitalTwin(anatomy)
    np.testing.assert_allclose(twin.fields.bands, [3e-3, 3e-3, 3e-3, 1.5e-3, 1.5e-3])
    assert twin.fields.band == pytest.approx(3e-3)
    np.testing.assert_allclose(structure_bands(anatomy, 1e-3), twin.fields.bands)


def test_beyond_its_own_band_a_field_reports_the_largest_band(anatomy):
    sdf = SignedDistanceField.build(anatomy, structure_bands(anatomy, 1e-3))
    uniform = SignedDistanceField.build(anatomy, 3e-3)
    # 2 mm above the bone top (surface at TOP - H/2): beyond bone's 1.5 mm band, inside the 3 mm one
    p = np.array([6e-3, 6e-3, TOP + 2.0e-3])
    d = sdf.distances(p)
    assert d[3] == pytest.approx(3e-3)  # "at least 1.5 mm": reported as the largest band
    assert uniform.distances(p)[3] == pytest.approx(2.1e-3, abs=1e-4)
    # within its band both agree
    q = np.array([6e-3, 6e-3, TOP + 0.8e-3])
    assert sdf.distances(q)[3] == pytest.approx(uniform.distances(q)[3], abs=1e-7)
    # batch agrees with single-point queries
    P = np.array([p, q, [3e-3, 7e-3, TOP - 1e-3]])
    np.testing.assert_allclose(sdf.distances_batch(P), np.array([sdf.distances(x) for x in P]), atol=1e-7)
    # the critical fields are unchanged by the smaller bone bands
    np.testing.assert_allclose(d[:3], uniform.distances(p)[:3], atol=1e-7)


def test_refresh_with_per_structure_bands_matches_a_full_rebuild(anatomy):
    twin = DigitalTwin(anatomy, refresh_rate_hz=1e6)
    for k in range(40):  # a 4 mm stroke across the top surface, drill on
        twin.update([3e-3 + 1e-4 * k, 6e-3, TOP + 0.3e-3], 1.0, 0.001 * k)
    twin.refresh()
    occ = [None, None, None, twin.burr.occupancy("cortical_bone"), twin.burr.occupancy("trabecular_bone")]
    full = SignedDistanceField.build(anatomy, list(twin.fields.bands), occupancies=occ)
    rng = np.random.default_rng(4)
    P = np.column_stack(
        [rng.uniform(1.5e-3, 9e-3, 400), rng.uniform(3e-3, 9e-3, 400), rng.uniform(TOP - 3e-3, TOP + 2e-3, 400)]
    )
    a = twin.fields.distances_batch(P)
    b = full.distances_batch(P)
    np.testing.assert_allclose(a, b, atol=1e-6)
