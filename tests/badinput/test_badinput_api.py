"""Public entry points on misuse: the documented forcectl error, naming the parameter, never a builtin error."""

from __future__ import annotations

import numpy as np
import pytest

from forcectl import DigitalTwin, RobotModel, temporal_bone_phantom
from forcectl.classifier import StructureClassifier
from forcectl.config import GainParams
from forcectl.errors import ConfigError, InputError, ModelError
from forcectl.gains import GainSchedule

NOT_NUMBERS = ["abc", "0.5", b"1", None, True, [0.5, 0.6], np.zeros(3), object()]


def _id(value: object) -> str:
    """The test id: the repr, but without the address of a bare object (every xdist worker must collect the same ids)."""
    return "object()" if type(value) is object else repr(value)


@pytest.mark.parametrize("bad", NOT_NUMBERS, ids=_id)
def test_gain_schedule_update(bad):
    for position, (error, name) in enumerate(((InputError, "force_norm"), (ConfigError, "U"), (InputError, "t"))):
        args: list[object] = [0.5, 0.8, 0.0]
        args[position] = bad
        with pytest.raises(error) as info:
            GainSchedule().update(*args)  # type: ignore[arg-type]
        assert name in str(info.value)


def test_gain_schedule_params():
    with pytest.raises(ConfigError, match="params"):
        GainSchedule("fast")  # type: ignore[arg-type]
    assert GainSchedule(GainParams()).update(np.float64(0.1), 0.8, 0) == pytest.approx(1.7)  # numpy scalars pass


@pytest.mark.parametrize("bad", NOT_NUMBERS, ids=_id)
def test_classifier_force(bad):
    with pytest.raises(InputError, match="force_norm"):
        StructureClassifier().classify(np.zeros(5), bad)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "bad", ["12345", b"12345", ["1", "2", "3", "4", "5"], None, np.zeros(4), [[0.0] * 5]], ids=repr
)
def test_classifier_distances(bad):
    with pytest.raises(InputError, match="distances"):
        StructureClassifier().classify(bad, 0.5)


def test_classifier_construction():
    with pytest.raises(ConfigError, match="table"):
        StructureClassifier("paper")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="contact_threshold"):
        StructureClassifier(contact_threshold="0.3")  # type: ignore[arg-type]


@pytest.mark.parametrize("bad", [None, 3, b"", ""], ids=repr)
def test_robot_model_from_urdf_path(bad):
    with pytest.raises(ModelError, match="parameter path"):
        RobotModel.from_urdf(bad, "tool_tip")  # type: ignore[arg-type]


def test_robot_model_from_urdf_tool_frame_and_q(tmp_path):
    from forcectl.admittance.robots import rems_urdf_path

    with rems_urdf_path() as path:
        with pytest.raises(ModelError, match="tool_frame"):
            RobotModel.from_urdf(path, None)  # type: ignore[arg-type]
    model = RobotModel.rems()
    for bad in ("00000", ["0", "0", "0", "0", "0"], None):
        with pytest.raises(InputError, match="q"):
            model.tool_pose(bad)  # type: ignore[arg-type]
        with pytest.raises(InputError, match="q"):
            model.jacobian(bad)  # type: ignore[arg-type]


def test_solver_refuses_text_where_numbers_belong():
    from forcectl.admittance import AdmittanceSolver

    model = RobotModel.rems()
    solver = AdmittanceSolver(model)
    with pytest.raises(InputError, match="signal q.*text"):
        solver.solve(["0"] * 5, [0.0] * 6, 1.0, 0.002)  # type: ignore[arg-type]
    with pytest.raises(InputError, match="signal F_H.*text"):
        solver.solve(model.q_neutral, ["0"] * 6, 1.0, 0.002)  # type: ignore[arg-type]
    # numbers of any numeric dtype are the same input
    np.testing.assert_array_equal(
        solver.solve(list(model.q_neutral), [0, 0, -2, 0, 0, 0], 1.0, 0.002),
        solver.solve(model.q_neutral, np.array([0.0, 0.0, -2.0, 0.0, 0.0, 0.0]), 1.0, 0.002),
    )


@pytest.fixture(scope="module")
def twin():
    return DigitalTwin(temporal_bone_phantom(), drilling=False)


@pytest.mark.parametrize("bad", ["123", b"123", "1,2,3", None, [1.0, 2.0], [["a"]]], ids=repr)
def test_twin_query_point(twin, bad):
    with pytest.raises(InputError, match="tip_position_patient"):
        twin.query(bad)


@pytest.mark.parametrize("far", [[1e300, 0, 0], [0, 0, -1e3], [0.5, 0.5, 0.5]])
def test_twin_query_outside_the_anatomy(twin, far):
    with pytest.raises(InputError, match="outside the anatomy"):
        twin.query(far)


def test_twin_query_inside_and_near_the_anatomy(twin):
    lo, hi = twin.anatomy.bounds()
    centre = twin.query((lo + hi) / 2)
    assert np.all(np.isfinite(centre.distances))
    above = twin.query([0.0, 0.0, hi[2] + 1e-3])  # 1 mm above the volume: still inside the fields' band
    assert np.all(np.isfinite(above.distances))


@pytest.mark.parametrize("bad", ["1", None, "abc", [1.0]], ids=repr)
def test_twin_force_and_time(twin, bad):
    p = np.mean(twin.anatomy.bounds(), axis=0)
    with pytest.raises(InputError, match="force_norm"):
        twin.query(p, bad)
    fresh = DigitalTwin(temporal_bone_phantom(), drilling=False)
    with pytest.raises(InputError, match="t"):
        fresh.update(p, 0.1, bad)


def test_constructors_name_their_parameter():
    with pytest.raises(ModelError, match="parameter model"):
        RobotModel(None, "tool_tip")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="anatomy"):
        DigitalTwin("phantom")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="tol"):
        RobotModel.rems().within_limits(np.zeros(5), tol="0.1")  # type: ignore[arg-type]


def test_config_from_dict_needs_a_mapping(tmp_path):
    from forcectl.config import StructureTable, save_yaml

    for bad in (5, ["structures"], None):
        with pytest.raises(ConfigError, match="structure_table"):
            StructureTable.from_dict(bad)  # type: ignore[arg-type]
        with pytest.raises(ConfigError, match="gains"):
            GainParams.from_dict(bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="data"):
        save_yaml([1, 2], tmp_path / "x.yaml")  # type: ignore[arg-type]
    assert not (tmp_path / "x.yaml").exists()
