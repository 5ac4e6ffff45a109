import numpy as np
import pytest

from forcectl.classifier import StructureClassifier
from forcectl.config import Structure, StructureTable
from forcectl.errors import ConfigError, InputError

NAMES = ("facial_nerve", "tegmen", "sigmoid_sinus", "cortical_bone", "trabecular_bone")


def clf():
    return StructureClassifier(StructureTable.default(), contact_threshold=0.3)


def test_closest_within_margin_and_force_above_C_is_operating():
    d = [1.2e-3, 5e-3, 6e-3, 2e-3, 3e-3]  # facial nerve closest and within 1.5 mm
    res = clf().classify(d, 0.5)
    assert res.name == "facial_nerve" and res.operating_index == 0
    assert res.U == 0.8 and res.safety_limit == pytest.approx(1.0)
    assert not res.fallback and res.in_contact


def test_literal_rule_needs_the_closest_structure_within_its_margin():
    literal = StructureClassifier(StructureTable.default(), 0.3, rule="closest")
    d = [1.2e-3, 5e-3, 6e-3, 0.5e-3, 3e-3]  # cortical bone closest but 0.5 mm away (margin 0)
    res = literal.classify(d, 0.5)
    assert res.name is None and res.fallback and res.U == 0.8
    d = [1.2e-3, 5e-3, 6e-3, -1e-4, 3e-3]  # cutting bone 1.2 mm above the nerve: bone is closest
    assert literal.classify(d, 0.5).name == "cortical_bone"


def test_critical_first_rule_protects_a_critical_structure_under_the_bone_being_cut():
    d = [1.2e-3, 5e-3, 6e-3, -1e-4, 3e-3]  # cutting bone 1.2 mm above the nerve
    res = clf().classify(d, 1.0)
    assert res.name == "facial_nerve" and res.U == 0.8 and res.closest_name == "cortical_bone"
    d = [1.6e-3, 1.4e-3, 6e-3, -1e-4, 3e-3]  # nerve outside its margin, tegmen inside
    assert clf().classify(d, 1.0).name == "tegmen"
    d = [1.6e-3, 1.7e-3, 6e-3, -1e-4, 3e-3]  # no critical structure within its margin: the bone
    assert clf().classify(d, 1.0).name == "cortical_bone"
    d = [1.6e-3, 1.7e-3, 6e-3, 0.5e-3, 3e-3]  # nothing within its margin: fallback
    res = clf().classify(d, 1.0)
    assert res.name is None and res.fallback


def test_critical_first_picks_a_non_critical_candidate_behind_a_closer_non_candidate():
    table = StructureTable((Structure("nerve", "critical", 1e-3, 0.8), Structure("bone", "bone", 2e-3, 1.3)))
    res = StructureClassifier(table).classify([1.5e-3, 1.8e-3], 1.0)  # nerve closest but outside 1 mm
    assert res.name == "bone" and res.closest_name == "nerve"
    literal = StructureClassifier(table, rule="closest")
    assert literal.classify([1.5e-3, 1.8e-3], 1.0).name is None


def test_unknown_rule_is_refused():
    with pytest.raises(ConfigError, match="classifier.rule"):
        StructureClassifier(StructureTable.default(), 0.3, rule="nearest")  # type: ignore[arg-type]


def test_bone_operating_when_touching():
    d = [4e-3, 5e-3, 6e-3, -1e-4, 3e-3]
    res = clf().classify(d, 1.0)
    assert res.name == "cortical_bone" and res.U == 1.3 and res.safety_limit == pytest.approx(1.5)


def test_no_operating_structure_without_contact():
    d = [1e-4, 5e-3, 6e-3, 2e-3, 3e-3]
    res = clf().classify(d, 0.3)  # F must exceed C strictly
    assert res.name is None and not res.in_contact and not res.fallback
    assert res.closest_name == "facial_nerve" and res.closest_distance == 1e-4


def test_margin_boundary_inclusive():
    d = [1.5e-3, 5e-3, 6e-3, 2e-3, 3e-3]
    assert clf().classify(d, 1.0).name == "facial_nerve"
    d[0] = 1.5e-3 + 1e-9
    assert clf().classify(d, 1.0).name is None


def test_tie_break_prefers_smaller_threshold_then_table_order():
    d = [-1e-4, 5e-3, 6e-3, -1e-4, 3e-3]  # nerve and cortical tie
    assert clf().classify(d, 1.0).name == "facial_nerve"
    d = [5e-3, -2e-4, -2e-4, 4e-3, 3e-3]  # tegmen and sinus tie, same threshold -> table order
    assert clf().classify(d, 1.0).name == "tegmen"
    table = StructureTable((Structure("bone_a", "bone", 0.0, 1.3), Structure("nerve_b", "critical", 1e-3, 0.8)))
    assert StructureClassifier(table).classify([0.0, 0.0], 1.0).name == "nerve_b"


def test_input_validation():
    with pytest.raises(InputError, match="distances"):
        clf().classify([1.0, 2.0], 1.0)
    with pytest.raises(InputError) as info:
        clf().classify([1.0, np.nan, 1, 1, 1], 1.0)
    assert info.value.signal == "distances" and info.value.element == 1
    with pytest.raises(InputError, match="force_norm"):
        clf().classify([1.0] * 5, np.inf)


def test_contact_threshold_must_be_below_every_threshold():
    with pytest.raises(ConfigError, match="contact_threshold"):
        StructureClassifier(StructureTable.default(), contact_threshold=0.9)


@pytest.mark.parametrize("in_contact", [False, True])
def test_operating_is_the_results_name_and_U_for_every_decision(in_contact):
    """``operating(op)`` is ``result(op, ...)``'s name and U, the very objects (the recorder reads them so)."""
    c = clf()
    for op in range(-1, len(c.table.names)):
        r = c.result(op, 0, 1e-3, in_contact)
        name, U = c.operating(op)
        assert name is r.name and U is r.U
        assert (name is None) == (op < 0)
