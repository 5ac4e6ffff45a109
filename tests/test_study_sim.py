"""The study on the closed-loop simulator: serial vs a real 2-worker LocalCluster, thresholds from attending sessions.

Sessions are short (1 s simulated) so the module stays fast; the full study is
measured separately (see the README, "Experiments").
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.config import StructureTable
from forcectl.io.recording import read_recording
from forcectl.metrics import derive_thresholds
from forcectl.study import run_study
from forcectl.study.serialise import json_safe

# the module fixture starts its own 2-worker Dask cluster: alone on the machine in a parallel run
pytestmark = pytest.mark.serial

DURATION = 1.0  # simulated seconds per session
SEEDS = 2


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    base = tmp_path_factory.mktemp("sim_study")
    kw = dict(profiles=("attending",), seeds=SEEDS, duration=DURATION, progress=False)
    serial = run_study(serial=True, out_dir=base / "serial", **kw)
    dask = run_study(workers=2, out_dir=base / "dask", **kw)
    return serial, dask


def test_identical_results_whatever_the_number_of_workers(studies):
    serial, dask = studies
    assert serial.workers == 0 and dask.workers == 2
    assert len(dask.outcomes) == 2 * SEEDS
    assert [o.spec for o in serial.outcomes] == [o.spec for o in dask.outcomes]
    assert [json_safe(o.metrics.to_dict()) for o in serial.outcomes] == [
        json_safe(o.metrics.to_dict()) for o in dask.outcomes
    ]
    assert [o.injury_voxels for o in serial.outcomes] == [o.injury_voxels for o in dask.outcomes]
    # the recordings themselves are identical tick for tick
    for a, b in zip(serial.outcomes, dask.outcomes, strict=True):
        ta, tb = read_recording(a.recording).ticks, read_recording(b.recording).ticks
        assert ta.shape == tb.shape
        np.testing.assert_array_equal(ta["force_norm"].to_numpy(), tb["force_norm"].to_numpy())


def test_pairs_share_surgeon_seed_and_anatomy_and_differ_in_the_controller(studies):
    serial, _ = studies
    for seed in serial.seeds:
        a = read_recording(serial.outcome("attending", "without", seed).recording)
        b = read_recording(serial.outcome("attending", "with", seed).recording)
        for key in ("surgeon", "seed", "anatomy", "T_base_from_patient"):
            assert a.metadata[key] == b.metadata[key]
        assert a.metadata["assist"] is False and b.metadata["assist"] is True
        # without assistance sigma is held at 1; with it the schedule runs
        assert np.all(a.ticks["sigma"].to_numpy() == 1.0)
        assert not np.all(b.ticks["sigma"].to_numpy() == 1.0)


def test_thresholds_from_simulated_attending_sessions(studies, tmp_path):
    serial, dask = studies
    paths_a = [o.recording for o in serial.outcomes if o.spec.condition == "without"]
    paths_b = [o.recording for o in dask.outcomes if o.spec.condition == "without"]
    est_a = derive_thresholds(paths_a)
    est_b = derive_thresholds(paths_b)
    # reproducible for a fixed seed
    assert est_a.to_dataframe().equals(est_b.to_dataframe())
    derived = [s for s in est_a.structures if s.derived]
    assert derived, "the attending sessions touched no structure"
    for s in derived:
        assert math.isfinite(s.threshold_N) and s.threshold_N > 0.3 and s.n_ticks > 0
    out = tmp_path / "table.yaml"
    est_a.table.to_yaml(out)
    loaded = StructureTable.from_yaml(out)
    assert loaded == est_a.table
    from forcectl.admittance import RobotModel
    from forcectl.controller import SituationalAwareController

    default = SituationalAwareController(RobotModel.rems())
    tuned = SituationalAwareController(RobotModel.rems(), table=loaded)
    i = loaded.index(derived[0].structure)
    assert tuned.table.thresholds[i] == pytest.approx(derived[0].threshold_N)
    assert tuned.table.thresholds[i] != default.table.thresholds[i]
