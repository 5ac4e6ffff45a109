import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forcectl.errors import ConfigError, InputError, SensorFault
from forcectl.hal import Fault, FaultInjection, SimulatedDrillSensor, SimulatedWristSensor
from forcectl.hal.base import STATUS_COMMS_ERROR, STATUS_GAUGE_ERROR, STATUS_OK, STATUS_SATURATED, status_names
from forcectl.hal.sim_sensors import SimulatedForceSensor


def ideal(**kw):
    """A noise-free, bias-free, unquantised sensor with zero latency."""
    base = dict(calibrated_range=10.0, latency_s=0.0, bias=np.zeros(6))
    base.update(kw)
    return SimulatedForceSensor("s", "f", **base)


def run(sensor, truth_fn, t_end, dt=1e-3):
    """Feed truth at 1 kHz, collect the distinct delivered samples."""
    out = []
    n = int(round(t_end / dt))
    for i in range(n + 1):
        t = i * dt
        s = sensor.set_truth(t, truth_fn(t))
        if s is not None and (not out or out[-1] is not s):
            out.append(s)
    return out


def test_noise_free_sensor_reports_truth_on_200hz_grid():
    s = ideal()
    samples = run(s, lambda t: np.array([t, -t, 2 * t, 0.1, 0.0, -0.1]), 0.1)
    ts = np.array([x.t for x in samples])
    np.testing.assert_allclose(np.diff(ts), 1 / 200, atol=1e-12)
    assert [x.seq for x in samples] == list(range(len(samples)))
    for x in samples:
        np.testing.assert_allclose(x.wrench, [x.t, -x.t, 2 * x.t, 0.1, 0.0, -0.1], atol=1e-12)
        assert x.status == STATUS_OK and x.frame == "f" and x.sensor == "s"


def test_latency_delays_delivery_not_timestamp():
    s = ideal(latency_s=0.003)
    assert s.set_truth(0.0, np.ones(6)) is None
    assert s.set_truth(0.002, np.ones(6)) is None
    got = s.set_truth(0.003, np.ones(6))
    assert got is not None and got.t == 0.0 and got.seq == 0


def test_noise_statistics_match_configuration():
    s = ideal(noise_std=[0.01, 0.02, 0.03, 0.001, 0.002, 0.003], seed=3)
    samples = run(s, lambda t: np.zeros(6), 20.0, dt=5e-3)
    W = np.array([x.wrench for x in samples])
    assert len(W) > 3900
    np.testing.assert_allclose(W.std(axis=0), [0.01, 0.02, 0.03, 0.001, 0.002, 0.003], rtol=0.06)
    np.testing.assert_allclose(W.mean(axis=0), 0.0, atol=4 * 0.03 / math.sqrt(len(W)))


def test_quantisation_step():
    s = ideal(resolution=0.01)
    x = s.set_truth(0.0, [0.123456, -0.004, 0.0051, 0, 0, 0])
    np.testing.assert_allclose(x.wrench[:3], [0.12, -0.0, 0.01], atol=1e-12)


def test_bias_and_tare():
    b = np.array([0.5, -0.2, 0.1, 0.01, 0.0, -0.02])
    s = ideal(bias=b)
    x = s.set_truth(0.0, np.zeros(6))
    np.testing.assert_allclose(x.wrench, b)
    assert not s.is_tared
    s.tare()
    assert s.is_tared
    x = s.set_truth(0.005, [1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(x.wrench, [1, 0, 0, 0, 0, 0], atol=1e-12)


def test_bias_drift_is_a_random_walk_with_the_configured_intensity():
    finals = []
    for seed in range(200):
        s = ideal(bias_drift=0.01, seed=seed)
        run(s, lambda t: np.zeros(6), 1.0, dt=5e-3)
        finals.append(s.bias[0])
    # Var(b(T)) = drift^2 * T
    assert np.std(finals) == pytest.approx(0.01, rel=0.15)


def test_saturation_flagged_clipped_and_latched_until_tare():
    s = ideal(calibrated_range=[10, 10, 10, 1, 1, 1])
    x = s.set_truth(0.0, [11.0, 0, 0, 0, 0, 0])
    assert x.status & STATUS_SATURATED
    assert x.wrench[0] == pytest.approx(10.5)
    x = s.set_truth(0.005, np.zeros(6))
    assert x.status & STATUS_SATURATED and s.is_saturated
    # 104 % of range is not saturation
    s.tare()
    x = s.set_truth(0.010, [10.4, 0, 0, 0, 0, 0])
    assert x.status == STATUS_OK


def test_tare_refused_before_first_sample_and_while_saturated():
    s = ideal()
    with pytest.raises(SensorFault, match="s"):
        s.tare()
    s.set_truth(0.0, [20.0, 0, 0, 0, 0, 0])
    with pytest.raises(SensorFault):
        s.tare()


def test_random_drop_leaves_sequence_gaps():
    s = ideal(drop_rate=0.2, seed=5)
    samples = run(s, lambda t: np.zeros(6), 10.0)
    seqs = np.array([x.seq for x in samples])
    assert np.all(np.diff(seqs) >= 1)
    lost = s.n_measured - len(samples)
    assert lost == s.n_dropped
    assert lost / s.n_measured == pytest.approx(0.2, abs=0.03)


def test_dropout_fault_window():
    s = ideal(faults=[Fault("dropout", 0.0495, 0.0201)])  # samples at 50..65 ms lost
    samples = run(s, lambda t: np.zeros(6), 0.1)
    ts = [round(x.t * 1000) for x in samples]
    assert 45 in ts and 70 in ts
    assert not any(50 <= v <= 65 for v in ts)
    seqs = [x.seq for x in samples]
    assert seqs[ts.index(70)] - seqs[ts.index(45)] == 5


@pytest.mark.parametrize("element", [0, 3, 5, None])
@pytest.mark.parametrize("kind", ["nan", "inf"])
def test_nonfinite_injection(kind, element):
    s = ideal(faults=[Fault(kind, 0.02, 0.0, element=element, magnitude=-1.0)])
    samples = run(s, lambda t: np.ones(6), 0.05)
    bad = [x for x in samples if not np.all(np.isfinite(x.wrench))]
    assert len(bad) == 1 and bad[0].t == pytest.approx(0.02)
    idx = range(6) if element is None else [element]
    for i in idx:
        v = bad[0].wrench[i]
        assert math.isnan(v) if kind == "nan" else v == -math.inf
    assert not bad[0].ok


def test_stuck_repeats_sample_and_sequence_number():
    s = ideal(faults=[Fault("stuck", 0.02, 0.02)])
    samples = []
    for i in range(60):
        samples.append(s.set_truth(i * 1e-3, np.full(6, i * 1e-3)))
    at = {round(i * 1e-3, 6): x for i, x in enumerate(samples)}
    frozen = at[0.015]
    for t in (0.02, 0.025, 0.03, 0.035):
        assert at[t].seq == frozen.seq and at[t].t == frozen.t
    assert at[0.04].seq == frozen.seq + 5
    np.testing.assert_allclose(at[0.04].wrench, 0.04)


def test_status_spike_offset_drift():
    faults = FaultInjection(
        [
            Fault("status", 0.01, 0.0, status=STATUS_GAUGE_ERROR | STATUS_COMMS_ERROR),
            Fault("spike", 0.02, 0.0, element=2, magnitude=100.0),
            Fault("offset", 0.03, 0.01, element=1, magnitude=10.0),
            Fault("drift", 0.05, 0.1, element=0, magnitude=10.0),
        ]
    )
    s = ideal(calibrated_range=1000.0, faults=faults)
    samples = {round(x.t * 1000): x for x in run(s, lambda t: np.zeros(6), 0.2)}
    assert status_names(samples[10].status) == ("GAUGE_ERROR", "COMMS_ERROR")
    assert samples[15].status == STATUS_OK
    assert samples[20].wrench[2] == pytest.approx(100.0) and samples[25].wrench[2] == 0.0
    assert samples[30].wrench[1] == pytest.approx(10.0) and samples[35].wrench[1] == pytest.approx(10.0)
    assert samples[40].wrench[1] == 0.0
    assert samples[100].wrench[0] == pytest.approx(5.0)
    assert samples[150].wrench[0] == pytest.approx(10.0) and samples[200].wrench[0] == pytest.approx(10.0)


def test_random_dropouts_fraction():
    inj = FaultInjection.random_dropouts(rate=0.05, burst_s=0.02, duration_s=100.0, seed=1)
    lost = sum(f.duration_s for f in inj.faults)
    assert lost / 100.0 == pytest.approx(0.05, rel=0.3)


def test_defaults_and_determinism():
    w = SimulatedWristSensor()
    d = SimulatedDrillSensor()
    assert w.name == "wrist" and w.frame == "wrist_sensor" and w.rate_hz == 200.0
    assert d.name == "drill" and d.frame == "tool_tip"
    np.testing.assert_allclose(d.calibrated_range[:3], 10.0)
    np.testing.assert_allclose(w.calibrated_range[:3], [40, 40, 120])
    a = run(SimulatedDrillSensor(seed=4), lambda t: np.ones(6), 0.05)
    b = run(SimulatedDrillSensor(seed=4), lambda t: np.ones(6), 0.05)
    np.testing.assert_array_equal([x.wrench for x in a], [x.wrench for x in b])
    c = run(SimulatedDrillSensor(seed=5), lambda t: np.ones(6), 0.05)
    assert not np.array_equal([x.wrench for x in a], [x.wrench for x in c])


def test_input_validation():
    s = ideal()
    with pytest.raises(InputError, match=r"s\.truth\[2\]"):
        s.set_truth(0.0, [0, 0, math.nan, 0, 0, 0])
    s.set_truth(0.01, np.zeros(6))
    with pytest.raises(InputError, match=r"s\.t"):
        s.set_truth(0.005, np.zeros(6))
    with pytest.raises(ConfigError, match="noise_std"):
        ideal(noise_std=-1.0)
    with pytest.raises(ConfigError, match="drop_rate"):
        ideal(drop_rate=1.0)
    with pytest.raises(ConfigError, match="fault.kind"):
        Fault("melt", 0.0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="fault.element"):
        Fault("nan", 0.0, element=6)


def test_sample_is_read_only():
    s = ideal()
    x = s.set_truth(0.0, np.ones(6))
    with pytest.raises(ValueError):
        x.wrench[0] = 2.0


fault_st = st.builds(
    Fault,
    kind=st.sampled_from(["nan", "inf", "stuck", "status", "spike", "offset", "dropout"]),
    start_s=st.floats(0.0, 0.2),
    duration_s=st.sampled_from([0.0, 0.004, 0.011, 0.05]),
    element=st.one_of(st.none(), st.integers(0, 5)),
    magnitude=st.floats(-50.0, 50.0),
)


@settings(max_examples=40, deadline=None)
@given(faults=st.lists(fault_st, max_size=4), drop_rate=st.sampled_from([0.0, 0.05, 0.3]), seed=st.integers(0, 99))
def test_sequence_invariants_under_any_fault_schedule(faults, drop_rate, seed):
    """Delivered samples never go back in time or sequence; gaps account for every lost sample."""
    s = ideal(faults=faults, drop_rate=drop_rate, seed=seed, latency_s=0.002)
    delivered = run(s, lambda t: np.full(6, 0.5), 0.3)
    seqs = [x.seq for x in delivered]
    ts = [x.t for x in delivered]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False))
    assert all(b >= a for a, b in zip(ts, ts[1:], strict=False))
    assert all(0 <= q < s.n_measured for q in seqs)
    stuck = any(f.kind == "stuck" for f in faults)
    if not stuck:
        assert len(set(seqs)) == len(seqs)  # no repeats without a stuck fault
        # every measured sample was either delivered, lost, or is still in flight (latency)
        in_flight = s.n_measured - s.n_dropped - len(delivered)
        assert 0 <= in_flight <= 1
    for x in delivered:
        assert x.wrench.shape == (6,) and x.frame == "f"
