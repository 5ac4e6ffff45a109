import math

import numpy as np
import pytest

from forcectl.config import load_yaml, save_yaml
from forcectl.errors import ConfigError
from forcectl.safety import SafetyParams

V = np.array([0.02, 0.02, 0.02, 0.25, 0.25])
LO = np.array([-0.05, -0.05, -0.05, -0.5, -0.5])
HI = -LO


def test_defaults_are_the_documented_figures():
    p = SafetyParams()
    assert p.cartesian_speed_limit == 0.05
    assert p.force_limit == 5.0
    assert p.force_sustain_s == 0.010
    assert p.stale_after_s == 0.010 and p.fault_after_s == 0.020
    assert p.deadline_factor == 2.0 and p.deadline_misses == 5
    assert p.history_length == 50
    assert p.stop_deceleration is None


@pytest.mark.parametrize(
    ("field", "value", "parameter"),
    [
        ("cartesian_speed_limit", 0.0, "safety.cartesian_speed_limit"),
        ("force_limit", -1.0, "safety.force_limit"),
        ("force_limit", math.nan, "safety.force_limit"),
        ("stale_after_s", math.inf, "safety.stale_after_s"),
        ("fault_after_s", 0.005, "safety.fault_after_s"),  # must exceed stale_after_s
        ("deadline_factor", 1.0, "safety.deadline_factor"),
        ("deadline_misses", 0, "safety.deadline_misses"),
        ("deadline_misses", 2.5, "safety.deadline_misses"),
        ("debounce_ticks", True, "safety.debounce_ticks"),
        ("history_length", 0, "safety.history_length"),
        ("braking_fraction", 1.5, "safety.braking_fraction"),
        ("velocity_limits", (0.1, -0.2), "safety.velocity_limits[1]"),
        ("acceleration_limits", (), "safety.acceleration_limits"),
        ("joint_limit_tolerance", -1e-3, "safety.joint_limit_tolerance"),
        ("require_tare", "yes", "safety.require_tare"),
        ("tissue_force_range", 4.0, "safety.force_limit"),  # force limit must be inside the range
    ],
)
def test_invalid_parameters_are_refused_by_name(field, value, parameter):
    with pytest.raises(ConfigError) as exc:
        SafetyParams(**{field: value})
    assert exc.value.parameter == parameter


def test_dict_and_yaml_roundtrip(tmp_path):
    p = SafetyParams(velocity_limits=(0.01,), acceleration_limits=(0.1, 0.1, 0.1, 1.0, 1.0), force_limit=4.0)
    d = p.to_dict()
    assert d["acceleration_limits"] == [0.1, 0.1, 0.1, 1.0, 1.0]
    save_yaml({"safety": d}, tmp_path / "s.yaml")
    back = SafetyParams.from_dict(load_yaml(tmp_path / "s.yaml")["safety"], source="s.yaml")
    assert back == p


def test_from_dict_refuses_unknown_keys_and_names_the_file():
    with pytest.raises(ConfigError) as exc:
        SafetyParams.from_dict({"force_limt": 3.0}, source="cfg.yaml")
    assert exc.value.parameter == "safety.force_limt" and exc.value.source == "cfg.yaml"
    with pytest.raises(ConfigError) as exc:
        SafetyParams.from_dict({"stale_after_s": 0.03}, source="cfg.yaml")
    assert exc.value.parameter == "safety.fault_after_s" and exc.value.source == "cfg.yaml"


def test_resolve_defaults_from_the_robot():
    lim = SafetyParams().resolve(V, LO, HI, 0.002)
    np.testing.assert_array_equal(lim.velocity, V)
    np.testing.assert_allclose(lim.acceleration, V / 0.1)
    np.testing.assert_allclose(lim.braking, 0.5 * V / 0.1)
    assert np.all(np.isinf(lim.stop_deceleration))
    np.testing.assert_allclose(lim.max_step(), V / 0.1 * 0.002)
    with pytest.raises(ValueError):
        lim.velocity[0] = 1.0  # read-only


def test_resolve_refuses_inconsistent_robot_settings():
    with pytest.raises(ConfigError) as exc:
        SafetyParams(velocity_limits=(0.03,)).resolve(V, LO, HI, 0.002)
    assert exc.value.parameter == "safety.velocity_limits[0]"
    with pytest.raises(ConfigError) as exc:
        SafetyParams().resolve(V, HI, LO, 0.002)  # lower > upper
    assert exc.value.parameter == "robot.q_lower[0]"
    with pytest.raises(ConfigError) as exc:
        SafetyParams().resolve(V, LO[:4], HI, 0.002)
    assert exc.value.parameter == "robot.q_lower"
    with pytest.raises(ConfigError) as exc:
        SafetyParams().resolve(np.array([0.02, np.nan, 0.02, 0.25, 0.25]), LO, HI, 0.002)
    assert exc.value.parameter == "robot.velocity_limits[1]"
    with pytest.raises(ConfigError) as exc:
        SafetyParams().resolve(V, LO, HI, 0.0)
    assert exc.value.parameter == "dt"
    with pytest.raises(ConfigError) as exc:
        SafetyParams(acceleration_limits=(1.0,), stop_deceleration=(0.5,)).resolve(V, LO, HI, 0.002)
    assert exc.value.parameter == "safety.stop_deceleration[0]"
    with pytest.raises(ConfigError) as exc:
        SafetyParams(acceleration_limits=(1.0, 2.0)).resolve(V, LO, HI, 0.002)
    assert exc.value.parameter == "safety.acceleration_limits"


def test_continuous_joints_have_infinite_position_limits():
    from forcectl.safety import CommandLimiter

    lo = LO.copy()
    hi = HI.copy()
    lo[3], hi[3] = -np.inf, np.inf
    lim = SafetyParams().resolve(V, lo, hi, 0.002)
    w_lo, w_hi = CommandLimiter(lim).hard_window(np.array([0, 0, 0, 1e3, 0.0]))
    assert w_lo[3] == -V[3] and w_hi[3] == V[3]
    with pytest.raises(ConfigError) as exc:
        SafetyParams().resolve(V, np.array([np.nan, 0, 0, 0, 0]) - 1, HI, 0.002)
    assert exc.value.parameter == "robot.q_lower[0]"
    with pytest.raises(ConfigError):
        SafetyParams().resolve(V, np.full(5, np.inf), np.full(5, np.inf), 0.002)
