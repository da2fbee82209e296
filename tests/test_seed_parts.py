"""Arms run seed by seed: a part is one seed of an arm with the key it has in the whole arm, filed on
its own and merged into the arm's table when the last seed is in; ``--next --budget-minutes`` takes a part when
only one seed fits."""

import json

import jax
import numpy as np
import pandas as pd
import pytest

import envs
from experiments import arm as arm_cli
from experiments import costs, plan, seed_parts, study
from experiments.errors import CliError
from rdrl_jax import data, jobs
from tests.test_study import RECORDS, SAC, TOY_ARGS
from tests.test_study import write_study as study_file
from tests.test_variants import expert_dataset

BC = "none-none-bc-none"


def write_study(tmp_path, **over):
    return study.load_study(study_file(tmp_path, **over))


def test_seed_keys_of_one_index_are_that_seeds_keys_in_the_whole_run():
    whole = jax.random.key_data(jobs.seed_keys(7, 3))
    for k in range(3):
        np.testing.assert_array_equal(jax.random.key_data(jobs.seed_keys(7, 3, index=k)), whole[k : k + 1])
    stacked = jax.random.key_data(jobs.seed_keys(7, 3, repeat=2, index=1))
    np.testing.assert_array_equal(stacked, np.concatenate([whole[1:2]] * 2))
    with pytest.raises(ValueError, match="not one of the 3 seeds"):
        jobs.seed_keys(7, 3, index=3)


def test_a_part_has_its_own_identity_paths_and_run_directory(tmp_path):
    s = write_study(tmp_path, seeds=3)
    (a,) = s.arms()
    p = a.part(2)
    assert p.identity() == {**a.identity(), "seed_index": 2} and p.whole == a
    assert p.label == "PointReach-panda/none-none-none-none.seed2" and p.run_seeds == 1 and a.run_seeds == 3
    assert [x.name for x in study.arm_paths(p, tmp_path)] == [f"{SAC}.seed2.csv", f"{SAC}.seed2.json"]
    assert study.run_dir(p, tmp_path).name == f"{SAC}.seed2"
    assert arm_cli.train_argv(p, s, tmp_path)[-len(TOY_ARGS) - 2 : -len(TOY_ARGS)] == ["--seed-index", "2"]
    with pytest.raises(CliError, match="seed index 3 is not one of its 3 seeds"):
        a.part(3)


def _fake_part(part, ledger, auc, wall):
    table, meta = study.arm_paths(part, ledger)
    table.parent.mkdir(parents=True, exist_ok=True)
    table.write_text(
        f"variant,seed,env_step,eval_success\n{part.variant},{part.lane},0,0.0\n"
        f"{part.variant},{part.lane},500,{auc / 500}\n"
    )
    meta.write_text(
        json.dumps(
            {
                "arm": part.identity(),
                "command": ["rdrl", "arm", str(part.lane)],
                "device": "gpu:card",
                "wall_s": wall,
                "prepare_s": 1.0,
                "updates_per_s": 9.0,
                "auc_success_per_seed": [auc],
                "final_success": [auc / 500],
                "stretches": 1,
            }
        )
    )


def test_merge_waits_for_every_part_then_writes_the_arm_and_removes_the_parts(tmp_path):
    s = write_study(tmp_path, seeds=2)
    (a,) = s.arms()
    ledger = tmp_path / "results"
    _fake_part(a.part(1), ledger, 50.0, 30.0)
    assert seed_parts.filed_parts(a, ledger) == [1] and seed_parts.next_part(a, ledger) == a.part(0)
    assert seed_parts.merge_parts(a, ledger) is None and study.read_record(a, ledger) is None
    assert study.arms_table(s, ledger).state.tolist() == ["1/2 seeds"]  # what the report shows meanwhile
    _fake_part(a.part(0), ledger, 20.0, 40.0)
    table, meta = seed_parts.merge_parts(a.part(0), ledger)
    record = study.read_record(a, ledger)
    assert record["auc_success_per_seed"] == [20.0, 50.0] and record["wall_s"] == 70.0
    assert record["device"] == "gpu:card" and record["updates_per_s"] is None and len(record["seed_parts"]) == 2
    df = pd.read_csv(table)
    assert df.seed.tolist() == [0, 0, 1, 1] and list(df.columns) == ["variant", "seed", "env_step", "eval_success"]
    assert seed_parts.filed_parts(a, ledger) == [] and not list(table.parent.glob("*.seed*"))
    assert study.status(s, ledger)[0] == [a] and study.arms_table(s, ledger).state.tolist() == ["filed"]


def test_next_takes_a_part_when_only_one_seed_fits_and_goes_on_part_by_part(tmp_path, monkeypatch):
    s = write_study(
        tmp_path,
        settings=["PickCube-panda"],
        steps=24960,
        train_args=[],
        demos="demos/x.h5",
        variants=["demos-prefill-none-none", "demos-auxbc-none-none"],
        seeds=3,
    )
    monkeypatch.setattr(costs, "load_records", lambda device, precision: RECORDS)
    runs, ledger = tmp_path / "runs", tmp_path / "results"
    prefill, auxbc = queue = s.arms()
    whole, one = (costs.estimate(x, s, RECORDS, costs.LOOP_FACTOR, {})["minutes"] for x in (prefill, prefill.part(0)))
    assert one < whole / 2  # one seed of a saturated shape costs about a third of three
    m = arm_cli.BUDGET_MARGIN
    assert arm_cli.pick_next(queue, s, runs, ledger, budget=whole * m) == prefill
    assert arm_cli.pick_next(queue, s, runs, ledger, budget=one * m) == prefill.part(0)
    # once a part is filed the arm goes on part by part, with or without a budget
    _fake_part(prefill.part(0), ledger, 10.0, 60.0)
    assert arm_cli.pick_next(queue, s, runs, ledger) == prefill.part(1)
    assert arm_cli.pick_next(queue, s, runs, ledger, budget=whole * m) == prefill.part(1)
    # a started part (its checkpoint on this machine) comes first
    ckpt = study.run_dir(prefill.part(2), runs) / "checkpoints"
    ckpt.mkdir(parents=True)
    (ckpt / "index.json").write_text("{}")
    assert arm_cli.pick_next(queue, s, runs, ledger, budget=0.01) == prefill.part(2)
    rows = {r["arm"]: r for r in _plan_rows(s, ledger, monkeypatch)}
    assert rows[prefill.label]["state"] == "1/3 seeds"
    assert rows[prefill.label]["minutes"] == pytest.approx(2 * one)


def _plan_rows(s, ledger, monkeypatch):
    out = {}
    monkeypatch.setattr(plan, "_emit", lambda args, p: out.update(p))
    assert plan.main(["--study", str(s.path), "--ledger", str(ledger), "--json"]) == 0
    return out["arms"]


def test_a_toy_arm_run_seed_by_seed_is_the_whole_arm(tmp_path):
    """A BC-pretrained arm, so that the part's pretraining is its seed's too."""
    demos = tmp_path / "demos.h5"
    data.write_h5(demos, data.from_buffer(expert_dataset(envs.make("PointReach"), jax.random.key(3), episodes=6)))
    s = write_study(
        tmp_path, steps=500, variants=[BC], demos=str(demos), train_args=TOY_ARGS + ["--pretrain-steps", "20"]
    )
    (a,) = s.arms()
    argv = ["--study", str(s.path), "--runs", str(tmp_path / "runs")]
    ledger, whole_ledger = tmp_path / "parts", tmp_path / "whole"
    assert arm_cli.main([*argv, "--ledger", str(ledger), "--variant", BC, "--seed-index", "1"]) == 0
    assert seed_parts.filed_parts(a, ledger) == [1] and study.read_record(a, ledger) is None
    with pytest.raises(CliError, match="seeds 1 are filed as parts"):
        arm_cli.main([*argv, "--ledger", str(ledger), "--variant", BC])
    assert arm_cli.main([*argv, "--ledger", str(ledger), "--next"]) == 0  # the missing part: seed 0
    record = study.read_record(a, ledger)
    assert record is not None and [p["arm"]["seed_index"] for p in record["seed_parts"]] == [0, 1]
    arm_cli.run_arm(a, s, tmp_path / "runs_whole", whole_ledger)
    by_parts, whole = (pd.read_csv(study.arm_paths(a, x)[0]) for x in (ledger, whole_ledger))
    assert by_parts.seed.tolist() == whole.seed.tolist() and by_parts.env_step.tolist() == whole.env_step.tolist()
    # the same seeds: equal up to float reassociation between a 1-lane and a 2-lane program
    np.testing.assert_allclose(by_parts.eval_return, whole.eval_return, rtol=1e-3, atol=1e-3)
    with pytest.raises(CliError, match="use it with --variant"):
        arm_cli.main([*argv, "--ledger", str(ledger), "--next", "--seed-index", "0"])


def test_train_refuses_a_seed_index_outside_its_seeds(capsys):
    from experiments import cli

    assert cli.main(["train", "--seeds", "2", "--seed-index", "2", "--steps", "10"]) == 2
    assert "--seed-index 2 is not one of the 2 seeds (0 .. 1)" in capsys.readouterr().err


def test_the_report_leaves_unmerged_parts_out_and_shows_how_many_seeds_are_in(tmp_path, capsys):
    from experiments import report

    s = write_study(tmp_path, variants=[SAC, "demos-prefill-none-none"], demos="demos/x.h5")
    sac, prefill = s.arms()
    ledger = tmp_path / "results"
    table, meta = study.arm_paths(sac, ledger)
    table.parent.mkdir(parents=True)
    table.write_text(
        "variant,task,robot,seed,env_step,eval_success,eval_return,diverged\n"
        + "".join(f"{SAC},PointReach,panda,{seed},{step},0.5,1.0,False\n" for seed in (0, 1) for step in (0, 1000))
    )
    meta.write_text(json.dumps({"arm": sac.identity(), "auc_success_per_seed": [500.0, 500.0]}))
    part_table, part_meta = study.arm_paths(prefill.part(1), ledger)
    part_table.write_text(
        "variant,task,robot,seed,env_step,eval_success,eval_return,diverged\n"
        "demos-prefill-none-none,PointReach,panda,1,0,1.0,1.0,False\n"
    )
    part_meta.write_text(json.dumps({"arm": prefill.part(1).identity(), "auc_success_per_seed": [1000.0]}))
    out = tmp_path / "report"
    assert report.main([str(ledger), "--out", str(out), "--study", str(s.path), "--ledger", str(ledger)]) == 0
    assert "1 seed part(s) of unfinished arms left out (demos-prefill-none-none.seed1.csv)" in capsys.readouterr().out
    md = (out / "report.md").read_text()
    (line,) = [ln for ln in md.splitlines() if ln.startswith("| PointReach-panda/demos-prefill-none-none |")]
    assert [c.strip() for c in line.strip("|").split("|")][1] == "1/2 seeds"
    assert "1 of 2 arms filed" in md and "Missing: PointReach-panda/demos-prefill-none-none" in md
