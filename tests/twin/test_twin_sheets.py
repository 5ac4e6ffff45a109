"""The sinus and tegmen of the drawn anatomies are extended sheets, and the dura lies directly under cortical bone in places."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.twin.family import drawn_anatomy
from forcectl.twin.phantom import PHANTOM_LABELS
from forcectl.twin.sheets import Sheet, sheet_mask


def test_sheet_is_shallowest_at_its_apex_with_the_drawn_cover():
    s = Sheet(((-5e-3, 5e-3), (-4e-3, 4e-3)), (1e-3, -1e-3), 0.5e-3, 2e-3, (0.1, 0.0, 0.2, 0.0), (0.0, 50.0, 0.0, 30.0))
    x = np.linspace(-5e-3, 5e-3, 101)
    y = np.linspace(-4e-3, 4e-3, 81)
    d = s.depth(x, y)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    assert d.min() == pytest.approx(0.5e-3)
    assert x[i] == pytest.approx(1e-3) and y[j] == pytest.approx(-1e-3)
    # one-sided: the slope along -x and the curvature along +x
    assert d[0, j] == pytest.approx(0.5e-3 + 0.1 * 6e-3)
    assert d[-1, j] == pytest.approx(0.5e-3 + 50.0 * 4e-3**2)
    z = -np.arange(0, 40) * 0.1e-3 - 0.05e-3
    m = sheet_mask(s, x, y, z, 0.0)
    top = z[np.flatnonzero(m[i, j])]
    assert top.max() <= -0.5e-3 and top.min() >= -2.5e-3  # the layer [cover, cover + thickness] under the apex


def test_sheet_refuses_an_apex_outside_and_negative_slopes():
    with pytest.raises(ConfigError, match="sheet.apex"):
        Sheet(((0.0, 1e-3), (0.0, 1e-3)), (2e-3, 0.0), 0.5e-3, 1e-3)
    with pytest.raises(ConfigError, match="sheet.slope"):
        Sheet(((0.0, 1e-3), (0.0, 1e-3)), (0.0, 0.0), 0.5e-3, 1e-3, (-0.1, 0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="sheet.region"):
        Sheet(((1e-3, 0.0), (0.0, 1e-3)), (0.5e-3, 0.0), 0.5e-3, 1e-3)


@pytest.fixture(scope="module")
def family():
    return [drawn_anatomy(s, voxel_size=0.4e-3) for s in range(6)]


def _top_band_area_mm2(a, name, band=0.8e-3):
    """Lateral area [mm^2] of the columns whose top voxel of ``name`` lies within ``band`` of the structure's top."""
    m = np.asarray(a.mask(name))
    h = float(a.spacing[0])
    k = np.where(m.any(axis=2), m.shape[2] - 1 - np.argmax(m[:, :, ::-1], axis=2), -1)
    kmax = k.max()
    return float(((k >= 0) & ((kmax - k) * h <= band + 1e-12)).sum() * h * h * 1e6)


def test_sinus_and_tegmen_are_extended_sheets(family):
    for a in family:
        p = a.metadata["params"]
        for name, sheet in (("sigmoid_sinus", p.sinus), ("tegmen", p.tegmen)):
            m = np.asarray(a.mask(name))
            cols = m.any(axis=2)
            h = float(a.spacing[0])
            lateral_mm2 = cols.sum() * h * h * 1e6
            # many times wider than thick, and thinly covered over an area, not at a point
            ii, jj = np.nonzero(cols)
            extent = min(np.ptp(ii), np.ptp(jj)) * h
            assert lateral_mm2 > 40.0 and extent > sheet.thickness, (a.source, name, lateral_mm2, extent)
            assert _top_band_area_mm2(a, name) > 4.0, (a.source, name)
        # the nerve is still a tube: its thinly covered area is small
        assert _top_band_area_mm2(a, "facial_nerve") < min(
            _top_band_area_mm2(a, "tegmen"), _top_band_area_mm2(a, "sigmoid_sinus")
        )


def test_dura_directly_under_cortical_bone_in_places(family):
    under_cortex = 0
    for a in family:
        L = np.asarray(a.labels)
        cort = L == PHANTOM_LABELS["cortical_bone"]
        for name in ("tegmen", "sigmoid_sinus"):
            s = L == PHANTOM_LABELS[name]
            # a voxel of the structure whose upper neighbour is cortical bone; no trabecular bone between
            if (s[:, :, :-1] & cort[:, :, 1:]).any():
                under_cortex += 1
    assert under_cortex >= 3
