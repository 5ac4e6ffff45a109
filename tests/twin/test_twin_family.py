"""The family of drawn anatomies: deterministic, within the documented ranges, both sides, thin and thick cover."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.study import AnatomySource
from forcectl.twin import drawn_anatomy
from forcectl.twin.family import FAMILY_RANGES, FamilyRanges, draw_params


@pytest.fixture(scope="module")
def family():
    return [drawn_anatomy(s, voxel_size=0.4e-3) for s in range(8)]


def test_draws_are_deterministic_and_within_ranges():
    for seed in range(20):
        d = draw_params(seed)
        p, side = d.phantom, d.side
        assert d == draw_params(seed)
        r = FAMILY_RANGES
        assert r.cortical_thickness[0] <= p.cortical_thickness <= r.cortical_thickness[1]
        assert r.sinus_thickness[0] <= d.sinus.thickness <= r.sinus_thickness[1]
        assert r.cover_sinus[0] <= d.sinus.cover <= r.cover_sinus[1]
        assert r.cover_tegmen[0] <= d.tegmen.cover <= r.cover_tegmen[1]
        assert r.cover_nerve[0] <= p.nerve_depth - p.nerve_radius <= r.cover_nerve[1]
        assert r.tegmen_thickness[0] <= d.tegmen.thickness <= r.tegmen_thickness[1]
        assert r.bone_height[0] <= p.bone_height <= r.bone_height[1]
        (x_lo, x_hi), _ = d.sinus.region
        assert r.sinus_width[0] - 1e-12 <= x_hi - x_lo <= r.sinus_width[1] + 1e-12
        _, (y_lo, y_hi) = d.tegmen.region
        assert r.tegmen_width[0] - 1e-12 <= y_hi - y_lo <= r.tegmen_width[1] + 1e-12
        # the sinodural angle: the sinus strip ends where the tegmen's begins
        assert d.sinus.region[1][1] == d.tegmen.region[1][0]
        assert side in ("left", "right")
    assert {draw_params(s).side for s in range(20)} == {"left", "right"}
    assert draw_params(0) != draw_params(1)
    with pytest.raises(ConfigError, match="cover_sinus"):
        FamilyRanges(cover_sinus=(2e-3, 1e-3))


def test_family_covers_thin_and_thick_bone_over_every_critical_structure(family):
    covers = {name: [a.metadata["cover"][name] for a in family] for name in family[0].metadata["cover"]}
    assert set(covers) == {"facial_nerve", "tegmen", "sigmoid_sinus"}
    # thin cover (dura under the cortical shell) and several mm occur within eight draws
    assert min(covers["tegmen"] + covers["sigmoid_sinus"]) < 1.0e-3
    assert max(covers["tegmen"] + covers["sigmoid_sinus"]) > 2.0e-3
    assert max(covers["facial_nerve"]) > 3.0e-3
    for a in family:
        for name in covers:
            assert a.mask(name).any()
        assert a.mask("cortical_bone").any() and a.mask("trabecular_bone").any()


def test_left_side_is_the_mirror_image(family):
    sides = {a.metadata["side"] for a in family}
    assert sides == {"left", "right"}
    for a in family:
        sinus_i = np.argwhere(a.mask("sigmoid_sinus"))[:, 0].mean()
        centre = (a.shape[0] - 1) / 2
        # the sinus is on the -x side of a right anatomy and on the +x side of a left one
        assert (sinus_i > centre) == (a.metadata["side"] == "left")


def test_anatomy_source_drawn_is_picklable_and_cached():
    src = AnatomySource.parse("drawn", 3)
    assert src.drawn and src.label == "drawn(seed=3)"
    a = src.load()
    assert a is src.load() and a.source == "drawn(seed=3)"
    import pickle

    assert pickle.loads(pickle.dumps(src)) == src
