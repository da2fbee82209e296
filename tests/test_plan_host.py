"""``rdrl plan --devices D``: a study's missing arms grouped as rdrl sweep stacks them and priced on a D-GPU
host."""

import json

import pytest

from experiments import costs, plan, study
from tests.test_study import RECORDS, SAC, write_study

VARIANTS = [
    SAC,
    "none-none-bc-none",
    "demos-prefill-none-none",
    "demos-prefill-auxbc-none-none",
    "demos-prefill-bc-none",
    "none-none-none-ibrl",
]


def grid(tmp_path, **over):
    fields = dict(
        settings=["PickCube-panda", "PushCube-xarm6"],
        variants=VARIANTS,
        seeds=3,
        steps=24960,
        train_args=[],
        demos="demos/x.h5",
    )
    return study.load_study(write_study(tmp_path, **{**fields, **over}))


def test_arms_group_by_setting_and_shared_program(tmp_path):
    s = grid(tmp_path)
    got = [[a.label for a in g] for g in costs.groups(s, s.arms())]
    for setting in ("PickCube-panda", "PushCube-xarm6"):
        assert [f"{setting}/{v}" for v in (SAC, "none-none-bc-none")] in got  # pretraining is data
        # prefill with and without aux-BC or BC pretraining: one program (aux-BC weight 0 / 1, variants.harmonise)
        assert [f"{setting}/{v}" for v in VARIANTS[2:5]] in got
        assert [f"{setting}/none-none-none-ibrl"] in got  # a mixer is its own program
    assert len(got) == 6


def test_a_group_pays_each_distinct_pretraining_once(tmp_path):
    s = grid(
        tmp_path,
        settings=["PickCube-panda"],
        variants=["demos-prefill-bc-none", "demos-prefill-auxbc-bc-none", "demos-prefill-cql-h-none"],
    )
    (group,) = costs.groups(s, s.arms())
    one, n1 = costs.pretrain_seconds(group[:1], s, RECORDS)
    two, n2 = costs.pretrain_seconds(group[:2], s, RECORDS)
    three, n3 = costs.pretrain_seconds(group, s, RECORDS)
    assert (n1, n2, n3) == (1, 1, 2) and two == one  # aux-BC or not: the same Gaussian-BC pretraining
    assert three == pytest.approx(one * (1 + costs.CRITIC_PRETRAIN_COST))  # CQL-H: one more, at twice the cost


def test_the_host_pays_each_pretraining_once_across_groups_and_settings_apart(tmp_path):
    # none-none-bc-none (SAC's program) and demos-prefill-bc-none (the prefill program) pretrain the same Gaussian
    # BC actor: the store shares it between their groups, in one setting, not across settings (other data)
    s = grid(
        tmp_path,
        settings=["PickCube-panda", "PushCube-panda"],
        variants=["none-none-bc-none", "demos-prefill-bc-none", "demos-prefill-cql-h-none"],
    )
    groups = costs.groups(s, s.arms())
    assert len(groups) == 4  # per setting: [bc], [prefill-bc, prefill-cql-h]
    seen: set = set()
    counts = [costs.pretrain_seconds(g, s, RECORDS, seen=seen)[1] for g in groups]
    assert counts == [1, 1, 1, 1]  # bc_gauss | cql_h (bc_gauss paid) | again per setting
    alone = [costs.pretrain_seconds(g, s, RECORDS)[1] for g in groups]
    assert alone == [1, 2, 1, 2]
    p = costs.project(s, s.arms(), 1, RECORDS, [], 1.0)
    assert sum(r["pretrainings"] for r in p["groups"]) == 4


def test_makespan_is_longest_first_onto_the_least_loaded():
    span, assignment = costs.makespan([3, 5, 3, 4, 3], 2)
    assert span == 10  # loads 5|4, 5|7, 8|7, 8|10: longest first is a heuristic (5+4 | 3+3+3 would be 9)
    assert sorted(i for a in assignment for i in a) == [0, 1, 2, 3, 4]
    assert costs.makespan([2.0, 1.0], 4)[0] == 2.0
    assert costs.makespan([], 3)[0] == 0.0


def scaling_record(devices, eff, critics=5, slices=2048, date="2026-12-18T00:00:00+00:00"):
    return {
        "devices": devices,
        "critics": critics,
        "batch_slices": slices,
        "efficiency_same_load": eff,
        "variant": "v",
        "lanes_per_device": 3,
        "date": date,
    }


def test_efficiency_is_the_nearest_measured_shape_else_one():
    shape = {"critics": 5, "batch_slices": 2048}
    recs = [scaling_record(2, 0.8), scaling_record(2, 0.95, critics=2, slices=1024), scaling_record(4, 0.7)]
    assert costs.efficiency(recs, 2, shape)[0] == 0.8
    assert costs.efficiency(recs, 2, {"critics": 2, "batch_slices": 1024})[0] == 0.95
    assert costs.efficiency(recs, 4, shape)[0] == 0.7
    eff, basis = costs.efficiency(recs, 3, shape)  # unmeasured count: the next larger one measured
    assert eff == 0.7 and basis.startswith("measured at 4 devices")
    eff, basis = costs.efficiency(recs, 8, shape)
    assert eff == 1.0 and basis.startswith("unmeasured")
    assert costs.efficiency([], 1, shape) == (1.0, "one device")


def test_projection_prices_sharding_and_queueing(tmp_path):
    s = grid(tmp_path)
    arms = s.arms()
    one = costs.project(s, arms, 1, RECORDS, [], 0.7)
    assert one["sharded_hours"] == pytest.approx(one["queued_hours"])  # one device: the same program sequence
    ideal = costs.project(s, arms, 3, RECORDS, [], 0.7)
    half = costs.project(s, arms, 3, RECORDS, [scaling_record(3, 0.5), scaling_record(3, 0.5, 2, 1024)], 0.7)
    assert not ideal["efficiency_measured"] and half["efficiency_measured"]
    for a, b in zip(ideal["groups"], half["groups"]):
        fixed = costs.COMPILE_S / 60 + a["pretrain_min"]
        assert b["sharded_min"] - fixed == pytest.approx(2 * (a["sharded_min"] - fixed))  # loop time / efficiency
        assert b["one_device_min"] == a["one_device_min"]
        assert a["lanes"] == 3 * len(a["variants"]) and a["devices_used"] == 3  # 3 seeds x entries: all 3 GPUs
        assert a["lanes_per_device"] * a["devices_used"] == a["lanes"]
    assert ideal["queued_hours"] < one["queued_hours"]
    assert ideal["hours"] == min(ideal["sharded_hours"], ideal["queued_hours"])


def test_cli_writes_the_projection_and_rejects_bad_counts(tmp_path, capsys):
    path = write_study(
        tmp_path,
        settings=["PickCube-panda"],
        variants=VARIANTS,
        seeds=3,
        steps=24960,
        train_args=[],
        demos="demos/x.h5",
    )
    out = tmp_path / "plan.json"
    assert plan.main(["--study", str(path), "--devices", "2", "--out", str(out), "--steps", "49920"]) == 0
    printed = capsys.readouterr().out
    assert "projected onto 2 x H100" in printed and "queued" in printed
    p = json.loads(out.read_text())
    assert p["devices"] == 2 and p["steps"] == 49920 and p["arms"] == len(VARIANTS) and len(p["groups"]) == 3
    assert sorted(i for a in p["queued_assignment"] for i in a) == [0, 1, 2]
    with pytest.raises(SystemExit):
        plan.main(["--study", str(path), "--devices", "0"])


def test_the_grid_study_lists_every_variant():
    from rdrl_jax.variants import list_variants

    s = study.load_study("paper_grid")
    assert list(s.variants) == list_variants() and len(s.variants) == 119 and len(s.settings) == 6
