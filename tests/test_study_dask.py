"""The study's orchestration with a real 2-worker Dask LocalCluster, on a scripted session function.

The scripted session writes a recording through the recording API whose
forces depend only on (seed, assist), so the expected effect and the
determinism across worker counts are known exactly. The closed-loop simulator
is exercised in test_study_sim.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from forcectl.errors import ConfigError
from forcectl.io.recording import SessionRecorder
from forcectl.study import run_study
from forcectl.study.serialise import json_safe


def scripted_session(*, anatomy, surgeon, assist, seed, duration, recording, force_scale=1.0):
    """Forces on the nerve then bone at 200 Hz; assistance scales them by 0.6."""
    rng = np.random.default_rng([seed, 1 if surgeon == "erratic" else 0])
    n = int(duration * 200)
    with SessionRecorder(recording, {"surgeon": surgeon, "assist": assist, "seed": seed}) as rec:
        for i in range(n):
            on_nerve = i < n // 2
            f = abs((1.1 if on_nerve else 1.6) + 0.3 * rng.standard_normal()) * (0.6 if assist else 1.0) * force_scale
            rec.write_tick(
                {
                    "t": i / 200,
                    "force_norm": f,
                    "operating": "facial_nerve" if on_nerve else "cortical_bone",
                    "U": 0.8 if on_nerve else 1.3,
                    "sigma": 0.7,
                    "drill_on": True,
                    "injury_facial_nerve": int(i * (0.01 if assist else 0.05)),
                    "fault": "",
                }
            )


@pytest.mark.serial  # its own 2-worker cluster
def test_same_results_serial_and_on_two_workers(tmp_path):
    kw = dict(profiles=("novice", "erratic"), seeds=4, duration=1.0, session_fn=scripted_session, progress=False)
    serial = run_study(serial=True, out_dir=tmp_path / "serial", **kw)
    parallel = run_study(workers=2, out_dir=tmp_path / "dask", **kw)
    assert serial.workers == 0 and parallel.workers == 2
    assert [o.spec for o in serial.outcomes] == [o.spec for o in parallel.outcomes]
    # compare through the JSON-safe form: NaN (structures never drilled) becomes None, which compares equal
    assert [json_safe(o.metrics.to_dict()) for o in serial.outcomes] == [
        json_safe(o.metrics.to_dict()) for o in parallel.outcomes
    ]
    assert [o.injury_voxels for o in serial.outcomes] == [o.injury_voxels for o in parallel.outcomes]
    for p in serial.profiles:
        for n in serial.structures:
            a, b = serial.tests[p][n].p_value, parallel.tests[p][n].p_value
            assert (math.isnan(a) and math.isnan(b)) or a == b
    # recordings kept, one per session, named by their spec
    assert len(list((tmp_path / "dask").glob("*.mcap"))) == 2 * 2 * 4
    # the scripted effect: assistance lowers the share above the limit on the nerve for every seed
    for p in serial.profiles:
        assert serial.relative_change(p)["facial_nerve"] < -0.5
        assert serial.tests[p]["facial_nerve"].p_value == pytest.approx(2 / 2**4)


def test_sensitivity_uses_only_parameters_the_session_function_has(tmp_path):
    r = run_study(
        profiles=("novice",),
        seeds=2,
        duration=0.5,
        serial=True,
        sensitivity=True,
        session_fn=scripted_session,
        progress=False,
    )
    # scripted_session has neither force_bound_scale nor hardness_scale
    assert r.sensitivity == ()
    assert sum("sensitivity on" in n for n in r.notes) == 2


def test_run_study_validates_its_arguments():
    with pytest.raises(ConfigError, match="seeds"):
        run_study(seeds=0, session_fn=scripted_session, serial=True)
    with pytest.raises(ConfigError, match="duration"):
        run_study(duration=-1.0, session_fn=scripted_session, serial=True)
    with pytest.raises(ConfigError, match="profiles"):
        run_study(profiles=("a", "a"), session_fn=scripted_session, serial=True)
    with pytest.raises(ConfigError, match="workers"):
        run_study(workers=0, session_fn=scripted_session)


def test_without_dask_runs_serially_and_says_so(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    r = run_study(profiles=("novice",), seeds=2, duration=0.2, session_fn=scripted_session, progress=False)
    assert r.workers == 0
    assert any("not installed" in n and "serially" in n for n in r.notes)
    with pytest.raises(ConfigError, match="scheduler"):
        run_study(seeds=1, duration=0.2, scheduler="tcp://127.0.0.1:1", session_fn=scripted_session, progress=False)


def test_progress_bar_only_on_a_terminal():
    from forcectl._progress import ProgressReport

    assert ProgressReport("sessions", 3, show=None).mode == "off"  # pytest captures output: not a terminal
    assert ProgressReport("sessions", 3, show=True).mode == "lines"  # piped: a line per 10 %
    assert ProgressReport("sessions", 3, show=False).mode == "off"


@pytest.mark.serial  # its own cluster
def test_existing_cluster_by_address(tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster:
        r = run_study(
            profiles=("novice",),
            seeds=2,
            duration=0.2,
            scheduler=cluster.scheduler_address,
            session_fn=scripted_session,
            progress=False,
        )
    assert r.workers == 1
    ref = run_study(
        profiles=("novice",), seeds=2, duration=0.2, serial=True, session_fn=scripted_session, progress=False
    )
    assert [json_safe(o.metrics.to_dict()) for o in r.outcomes] == [
        json_safe(o.metrics.to_dict()) for o in ref.outcomes
    ]


def test_resume_reuses_complete_recordings_of_the_same_spec(tmp_path):
    calls = []

    def counted(*, metadata=None, fixtures=None, **kw):
        assert not fixtures  # the paper's two conditions run without fixtures
        calls.append(kw["seed"])
        scripted_session(**kw)
        # the study passes its spec; a real run_session stores it in the recording's metadata
        from forcectl.io.recording import read_recording

        rec = read_recording(kw["recording"])
        with SessionRecorder(kw["recording"], {**rec.metadata, **(metadata or {})}) as out:
            for row in rec.ticks.to_dict("records"):
                out.write_tick(row)

    kw = dict(profiles=("novice",), seeds=2, duration=0.2, serial=True, progress=False, out_dir=tmp_path)
    first = run_study(session_fn=counted, **kw)
    assert len(calls) == 4
    again = run_study(session_fn=counted, reuse_recordings=True, **kw)
    assert len(calls) == 4  # nothing simulated again
    assert [json_safe(o.metrics.to_dict()) for o in first.outcomes] == [
        json_safe(o.metrics.to_dict()) for o in again.outcomes
    ]
    # another duration is another spec: simulated (here over the same files)
    other = tmp_path / "other"
    for f in tmp_path.glob("*.mcap"):
        (other / f.name).parent.mkdir(exist_ok=True)
        (other / f.name).write_bytes(f.read_bytes())
    run_study(session_fn=counted, reuse_recordings=True, **{**kw, "duration": 0.3, "out_dir": other})
    assert len(calls) == 8
    # a truncated recording is simulated again
    victim = tmp_path / "novice-with-s001.mcap"
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
    run_study(session_fn=counted, reuse_recordings=True, **kw)
    assert calls[8:] == [1]
