"""The study over several anatomies: pooling over anatomy x seed, the per-anatomy counts, the CLI branch."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.stats import wilcoxon
from test_study import TABLE, full_set

from forcectl.cli import main
from forcectl.errors import ConfigError
from forcectl.study.anatomies import ANATOMY_SEED_STRIDE, anatomy_sources, count_reductions, pool
from forcectl.study.result import assemble_study


def test_pool_pairs_over_anatomy_and_seed():
    a = assemble_study(full_set(seeds=range(5)), TABLE)
    b = assemble_study(full_set(seeds=range(4)), TABLE)
    pooled = pool([a, b])
    assert pooled.seeds == tuple(range(5)) + tuple(ANATOMY_SEED_STRIDE + s for s in range(4))
    assert len(pooled.outcomes) == len(a.outcomes) + len(b.outcomes)
    d = []
    for r in (a, b):
        for s in r.seeds:
            d.append(
                r.outcome("a", "with", s).metrics["facial_nerve"].time_above_limit
                - r.outcome("a", "without", s).metrics["facial_nerve"].time_above_limit
            )
    t = pooled.tests["a"]["facial_nerve"]
    assert t.n_pairs == 9
    assert t.p_value == pytest.approx(wilcoxon(np.array(d), zero_method="wilcox").pvalue)
    assert any("pooled over 2 anatomies" in n for n in pooled.notes)
    assert count_reductions([a, b], None)["a"]["facial_nerve"] == 2  # the direction: fell on both
    holds = count_reductions([a, b])
    # the synthetic effect (assistance x 0.6 on the nerve) is significant on each: counted on both
    assert holds["a"]["facial_nerve"] == sum(
        r.relative_change("a")["facial_nerve"] < 0 and r.tests["a"]["facial_nerve"].p_value < 0.05 for r in (a, b)
    )


def test_anatomy_sources_parse_counts_and_lists(tmp_path):
    assert [s.label for s in anatomy_sources(3)] == ["drawn(seed=0)", "drawn(seed=1)", "drawn(seed=2)"]
    assert [s.label for s in anatomy_sources("phantom,drawn:4")] == ["phantom(seed=0)", "drawn(seed=4)"]
    for bad in (0, "drawn:x", "phantom,phantom", "", str(tmp_path / "nope.nrrd")):
        with pytest.raises(ConfigError):
            anatomy_sources(bad)


def test_cli_study_over_two_drawn_anatomies(tmp_path, capsys):
    js = tmp_path / "multi.json"
    code = main(
        [
            "study",
            "--anatomies",
            "2",
            "--profiles",
            "novice",
            "--seeds",
            "1",
            "--duration",
            "0.3",
            "--serial",
            "--no-figures",
            "--no-progress",
            "--out-dir",
            str(tmp_path / "out"),
            "--json",
            str(js),
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    assert "per anatomy" in out and "Pooled over 2 anatomies" in out
    data = json.loads(js.read_text())
    assert data["anatomies"] == ["drawn(seed=0)", "drawn(seed=1)"]
    assert set(data["per_anatomy"]) == set(data["anatomies"]) and "profiles" in data["pooled"]
    assert set(data["reduction_direction"]["novice"]) == set(data["reduction_holds"]["novice"])
    rows = data["coverage"]["drawn(seed=0)"]
    assert len(rows) == 2 and {"near_time_s", "region_time_s", "not_approached"} <= set(rows[0])
    assert set(rows[0]["removed_near_mm3"]) == {"facial_nerve", "tegmen", "sigmoid_sinus"}
    assert set(data["report"]["goals"]) >= {"pooled_reduction_everywhere", "attending_below_limit_everywhere"}
    assert "goal injury never worse with assistance" in out and "Bone removed per session" in out
    md = (tmp_path / "out" / "anatomies.md").read_text()
    assert "Pooled over 2 anatomies x 1 seeds" in md and "| drawn(seed=1) | novice |" in md


def _multi(seeds=range(5)):
    import dataclasses

    from forcectl.study.anatomies import MultiAnatomyResult

    a = assemble_study(full_set(profiles=("novice", "attending"), seeds=seeds), TABLE)
    # anatomy "y": injury with assistance above injury without on the nerve, and a latched fault
    outs = []
    for o in full_set(profiles=("novice", "attending"), seeds=seeds):
        inj = dict(o.injury_voxels)
        inj["facial_nerve"] = 9 if o.spec.assist else 1
        faults = 1 if (o.spec.profile == "novice" and not o.spec.assist and o.spec.seed == 0) else 0
        outs.append(
            dataclasses.replace(
                o,
                injury_voxels=inj,
                fault_episodes=faults,
                removed_volume_mm3={"cortical_bone": 2.0, "trabecular_bone": 1.0},
                removed_near_mm3={"facial_nerve": 0.5, "tegmen": 0.0, "sigmoid_sinus": 0.25},
            )
        )
    b = assemble_study(outs, TABLE)
    results = [a, b]
    return MultiAnatomyResult(
        ("x", "y"), (a, b), pool(results), count_reductions(results), count_reductions(results, None), {}
    )


def test_report_tables_and_goals_from_the_json(tmp_path):
    from forcectl.study.anatomy_report import anatomy_report, markdown_report, write_markdown

    multi = _multi()
    data = multi.to_json_dict()
    rep = data["report"]
    pooled = rep["pooled"]["share_above_limit"]["novice"]["facial_nerve"]
    assert pooled["p_value"] == pytest.approx(multi.pooled.tests["novice"]["facial_nerve"].p_value)
    assert pooled["n_pairs"] == 10
    assert pooled["without"] == pytest.approx(
        multi.pooled.summary("novice", "without").time_above_limit["facial_nerve"]
    )
    assert rep["pooled"]["faults"]["novice"] == {"without": 1, "with": 0}
    assert rep["per_anatomy"]["x"]["faults"]["novice"]["without"] == 0
    inj = rep["per_anatomy"]["y"]["injury"]["novice"]
    assert inj["with"]["facial_nerve"] == {"mean": 9.0, "max": 9.0, "sessions": 5}
    assert rep["per_anatomy"]["y"]["removed_mm3"]["novice"]["with"]["sigmoid_sinus"] == pytest.approx(0.25)
    assert rep["per_anatomy"]["y"]["removed_mm3"]["novice"]["with"]["cortical_bone"] == pytest.approx(2.0)
    assert rep["per_anatomy"]["x"]["removed_mm3"]["novice"]["with"]["cortical_bone"] is None  # not reported
    goals = rep["goals"]
    assert goals["anatomies_needed"] == 2  # 80 % of 2
    assert not goals["injury_never_worse_with_assistance"]
    assert "y novice/facial_nerve" in goals["injury_worse"] and not any(
        g.startswith("x ") for g in goals["injury_worse"]
    )
    # tegmen, sinus and trabecular bone are never drilled in the synthetic sessions: the pooled goal fails on them
    assert not goals["pooled_reduction_everywhere"] and "novice/tegmen" in goals["pooled_failed"]
    assert "novice/facial_nerve" not in goals["pooled_failed"]
    att = rep["per_anatomy"]["x"]["attending_max_share"]["with"]
    assert att == pytest.approx(
        max(v for v in multi.per_anatomy[0].summary("attending", "with").time_above_limit.values() if v == v)
    )
    assert goals["attending_below_limit_everywhere"] == (
        max(rep["per_anatomy"][k]["attending_max_share"]["with"] for k in "xy") < 0.1
    )
    md = markdown_report(anatomy_report(data))
    assert "Pooled over 2 anatomies x 5 seeds" in md and "| paper (participants) |" in md
    assert "| y | novice |" in md and "injury worse" not in md and "y novice/facial_nerve" in md
    js = tmp_path / "multi.json"
    multi.write_json(js)
    out = tmp_path / "multi.md"
    write_markdown(js, out)
    assert out.read_text() == md  # the docs' table is made from the JSON alone
    with pytest.raises(ConfigError, match="multi-anatomy"):
        anatomy_report({"per_anatomy": {}})


def test_report_reads_each_structure_with_the_profiles_together(tmp_path):
    """The 8-of-10 reading per structure: pairs over profile x seed, from the sessions' own shares in the JSON."""
    from forcectl.study.anatomy_report import anatomy_report, markdown_report

    multi = _multi()
    data = multi.to_json_dict()
    s0 = data["per_anatomy"]["x"]["sessions"][0]
    o0 = multi.per_anatomy[0].outcome(s0["profile"], s0["condition"], s0["seed"])
    assert s0["time_above_limit"]["facial_nerve"] == o0.metrics["facial_nerve"].time_above_limit
    rep = anatomy_report(data)
    r = multi.per_anatomy[0]
    pairs = [(p, s) for p in r.profiles for s in r.seeds]
    wo = [r.outcome(p, "without", s).metrics["facial_nerve"].time_above_limit for p, s in pairs]
    wi = [r.outcome(p, "with", s).metrics["facial_nerve"].time_above_limit for p, s in pairs]
    row = rep["per_anatomy"]["x"]["share_above_limit_all_profiles"]["facial_nerve"]
    assert row["n_pairs"] == len(pairs) == 10
    assert row["p_value"] == pytest.approx(wilcoxon(np.array(wi) - np.array(wo), zero_method="wilcox").pvalue)
    assert row["without"] == pytest.approx(np.mean(wo)) and row["with"] == pytest.approx(np.mean(wi))
    assert row["relative_change"] == pytest.approx((np.mean(wi) - np.mean(wo)) / np.mean(wo))
    pooled = rep["pooled"]["share_above_limit_all_profiles"]["facial_nerve"]
    assert pooled["n_pairs"] == 20  # profile x anatomy x seed
    goals = rep["goals"]
    # the synthetic effect on the nerve is significant on both anatomies; the undrilled tegmen on none
    assert goals["all_profiles_holds"]["facial_nerve"] == 2 and goals["all_profiles_holds"]["tegmen"] == 0
    assert "tegmen (0 of 2)" in goals["all_profiles_anatomies_failed"]
    assert "tegmen" in goals["all_profiles_pooled_failed"] and "facial_nerve" not in goals["all_profiles_pooled_failed"]
    md = markdown_report(rep)
    assert "Per structure with the profiles together (pairs: profile x seed, 10 per anatomy" in md
    assert "| anatomies with p < 0.05 (of 2) | 2 |" in md
    assert "- the same two, per structure with the profiles together: pooled not met: " in md
    # a JSON written before the sessions carried their shares: the reading is left out, nothing else changes
    for study in [data["pooled"], *data["per_anatomy"].values()]:
        for s in study["sessions"]:
            del s["time_above_limit"]
    old = anatomy_report(data)
    assert old["pooled"]["share_above_limit_all_profiles"] is None and "all_profiles_holds" not in old["goals"]
    assert "profiles together" not in markdown_report(old)
