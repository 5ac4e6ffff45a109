"""Study statistics, assembly and JSON on synthetic outcomes (the simulated study is in test_study_sim.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import wilcoxon

from forcectl.config import StructureTable
from forcectl.errors import ConfigError
from forcectl.metrics import compute_metrics
from forcectl.study import SessionOutcome, SessionSpec
from forcectl.study.result import assemble_study
from forcectl.study.statistics import paired_wilcoxon, summarise

TABLE = StructureTable.default()


def synthetic_ticks(seed: int, assist: bool, n: int = 600) -> pd.DataFrame:
    """Forces on the nerve and on cortical bone; assistance scales them by 0.6 (a known effect)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(1e-3, 3e-3, n))
    ops = np.where(np.arange(n) < n // 2, "facial_nerve", "cortical_bone")
    base = np.where(ops == "facial_nerve", 1.1, 1.6) + rng.normal(0, 0.3, n)
    f = np.abs(base * (0.6 if assist else 1.0))
    injury = np.cumsum(rng.random(n) < (0.001 if assist else 0.01))
    return pd.DataFrame({"t": t, "force_norm": f, "operating": ops, "injury_facial_nerve": injury})


def outcome(profile: str, seed: int, assist: bool, duration: float = 1.0) -> SessionOutcome:
    ticks = synthetic_ticks(seed * 2 + (7 if profile == "b" else 0), assist)
    spec = SessionSpec(profile, assist, seed, duration)
    m = compute_metrics(ticks, TABLE, label=spec.key)
    injury = {"facial_nerve": int(ticks["injury_facial_nerve"].iloc[-1]), "tegmen": 0, "sigmoid_sinus": 0}
    return SessionOutcome(spec, m, injury, None)


def full_set(profiles=("a", "b"), seeds=range(6)) -> list[SessionOutcome]:
    return [outcome(p, s, a) for p in profiles for s in seeds for a in (False, True)]


def test_paired_wilcoxon_matches_scipy_and_handles_degenerate_cases():
    rng = np.random.default_rng(0)
    a = rng.uniform(0.3, 0.8, 10)
    b = a - rng.uniform(0.05, 0.2, 10)
    t = paired_wilcoxon("x", a, b)
    ref = wilcoxon(b - a)
    assert t.p_value == pytest.approx(ref.pvalue)
    assert t.n_pairs == 10 and t.n_nonzero == 10 and t.median_difference < 0
    assert t.p_value == pytest.approx(2 / 2**10)  # all differences negative: exact minimum
    # NaN pairs (structure not drilled) are dropped
    a2 = np.append(a, np.nan)
    b2 = np.append(b, 0.1)
    assert paired_wilcoxon("x", a2, b2).n_pairs == 10
    zero = paired_wilcoxon("x", [0.2, 0.3, 0.4], [0.2, 0.3, 0.4])
    assert math.isnan(zero.p_value) and "zero" in zero.note
    few = paired_wilcoxon("x", [0.2, 0.3], [0.1, 0.1])
    assert math.isnan(few.p_value) and "too few" in few.note
    none = paired_wilcoxon("x", [np.nan], [0.1])
    assert none.n_pairs == 0 and math.isnan(none.p_value)
    with pytest.raises(ConfigError):
        paired_wilcoxon("x", [0.1, 0.2], [0.1])


def test_summarise_means_and_maxima():
    outs = [outcome("a", s, True) for s in range(4)]
    s = summarise(outs)
    shares = [o.metrics["facial_nerve"].time_above_limit for o in outs]
    assert s.time_above_limit["facial_nerve"] == pytest.approx(np.mean(shares))
    assert s.time_above_limit_std["facial_nerve"] == pytest.approx(np.std(shares, ddof=1))
    assert math.isnan(s.time_above_limit["tegmen"])  # never drilled
    assert s.sessions_drilled == {
        "facial_nerve": 4,
        "tegmen": 0,
        "sigmoid_sinus": 0,
        "cortical_bone": 4,
        "trabecular_bone": 0,
    }
    assert s.max_force["contact"]["cortical_bone"] == pytest.approx(
        max(o.metrics["cortical_bone"].contact.max_force_N for o in outs)
    )
    assert s.injury_voxels_max["facial_nerve"] == max(o.injury_voxels["facial_nerve"] for o in outs)
    assert s.pooled.sessions == 4
    with pytest.raises(ConfigError, match="mixes"):
        summarise([outcome("a", 0, True), outcome("a", 0, False)])


def test_assemble_detects_the_known_effect():
    r = assemble_study(full_set(), TABLE)
    assert r.profiles == ("a", "b") and r.seeds == tuple(range(6))
    for p in r.profiles:
        rel = r.relative_change(p)
        assert rel["facial_nerve"] < -0.5 and rel["cortical_bone"] < -0.5
        assert r.tests[p]["facial_nerve"].p_value == pytest.approx(2 / 2**6)
        assert math.isnan(r.tests[p]["tegmen"].p_value)
        assert (
            r.summary(p, "with").injury_voxels["facial_nerve"] < r.summary(p, "without").injury_voxels["facial_nerve"]
        )
    # ordering is canonical whatever the input order
    outs = full_set()
    shuffled = [o for o in outs if o.spec.profile == "a"][::-1] + [o for o in outs if o.spec.profile == "b"][::-1]
    assert assemble_study(shuffled, TABLE).outcomes == r.outcomes


def test_assemble_rejects_incomplete_or_mixed_sets():
    outs = full_set(seeds=range(2))
    with pytest.raises(ConfigError, match="missing session"):
        assemble_study(outs[:-1], TABLE)
    with pytest.raises(ConfigError, match="duplicated"):
        assemble_study(outs + outs[:1], TABLE)
    with pytest.raises(ConfigError, match="durations"):
        assemble_study(outs + [outcome("c", 0, False, duration=2.0), outcome("c", 0, True, duration=2.0)], TABLE)
    with pytest.raises(ConfigError):
        assemble_study([], TABLE)


def test_json_has_the_table_numbers_and_no_nan(tmp_path):
    r = assemble_study(full_set(), TABLE)
    path = tmp_path / "study.json"
    r.write_json(path)
    text = path.read_text()
    assert "NaN" not in text
    data = json.loads(text)
    assert set(data["profiles"]) == {"a", "b"}
    entry = data["profiles"]["a"]
    assert set(entry["without"]["time_above_limit"]) == set(TABLE.names)
    assert entry["without"]["time_above_limit"]["facial_nerve"] == pytest.approx(
        r.summary("a", "without").time_above_limit["facial_nerve"]
    )
    assert entry["with"]["time_above_limit"]["tegmen"] is None
    assert entry["p_value"]["facial_nerve"] == pytest.approx(r.tests["a"]["facial_nerve"].p_value)
    assert entry["p_value"]["tegmen"] is None
    assert len(entry["without"]["per_seed_time_above_limit"]["facial_nerve"]) == 6
    assert len(data["sessions"]) == 24


def test_session_spec_key_and_condition():
    s = SessionSpec("novice", True, 3, 60.0)
    assert s.condition == "with" and s.key == "novice-with-s003"
    v = SessionSpec("novice", False, 3, 60.0, (("hardness_scale", 0.7),), "hardness x0.7")
    assert v.key == "novice-without-s003-hardness_x0_7"


def test_sensitivity_options_reach_the_session_function():
    from forcectl.sim.runner import run_session
    from forcectl.study.session import _session_kwargs, sensitivity_supported

    assert sensitivity_supported(run_session, "force_bound") and sensitivity_supported(run_session, "hardness")
    spec = SessionSpec("novice", True, 0, 1.0, (("force_bound_scale", 1.3), ("hardness_scale", 0.7)), "x")
    kw = _session_kwargs(run_session, spec, TABLE)
    assert kw["force_bound_scale"] == 1.3 and kw["hardness_scale"] == 0.7 and kw["surgeon"] == "novice"
    assert kw["progress"] is False
    assert kw["metadata"] == {"study_spec": spec.to_dict()}

    def other(*, anatomy, surgeon, assist, seed, duration, recording, hardness_scale=1.0):
        del anatomy, surgeon, assist, seed, duration, recording, hardness_scale

    assert sensitivity_supported(other, "hardness") and not sensitivity_supported(other, "force_bound")
    assert _session_kwargs(other, SessionSpec("novice", False, 0, 1.0), TABLE) == {"surgeon": "novice"}


def test_anatomy_source_loads_once_per_process():
    from forcectl.study import AnatomySource

    src = AnatomySource(phantom_seed=5)
    a = src.load()
    assert src.load() is a  # cached: a worker builds the phantom once
    assert AnatomySource(phantom_seed=5).load() is a  # equal sources share it
    assert AnatomySource(phantom_seed=6).load() is not a
