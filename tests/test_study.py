"""Studies, the results ledger, rdrl plan's cost model and rdrl arm's run-file-resume cycle."""

import dataclasses
import json
import pathlib

import pytest

from experiments import arm as arm_cli
from experiments import costs, study
from experiments.errors import CliError, RunStopped

SAC = "none-none-none-none"


TOY_ARGS = [
    "--no-tensorboard",
    "--eval-every",
    "500",
    "--learning-starts",
    "250",
    "--eval-envs",
    "2",
    "--eval-steps",
    "10",
    "--hidden",
    "16",
    "16",
    "--batch-size",
    "16",
]


def write_study(tmp_path, **over):
    fields = dict(name="toy_v1", settings=["PointReach"], variants=[SAC], seeds=2, steps=1000, train_args=TOY_ARGS)
    fields.update(over)
    lines = []
    for k, v in fields.items():
        lines.append(f"{k} = {json.dumps(v)}")
    path = tmp_path / "study.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_load_study_and_queue_order(tmp_path):
    s = study.load_study(
        write_study(tmp_path, settings=["PickCube-panda", "PushCube-xarm6"], variants=[SAC, "demos-prefill-bc-none"])
    )
    assert [a.label for a in s.arms()] == [
        "PickCube-panda/none-none-none-none",
        "PickCube-panda/demos-prefill-bc-none",
        "PushCube-xarm6/none-none-none-none",
        "PushCube-xarm6/demos-prefill-bc-none",
    ]
    assert s.matmul_precision == "tensorfloat32"


@pytest.mark.parametrize(
    "over, message",
    [
        (dict(variants=["not-a-variant"]), "variant 'not-a-variant'"),
        (dict(settings=["PickCube-ur5"]), "unknown robot"),
        (dict(seeds=0), "seeds must be a positive integer"),
        (dict(colour="red"), "unknown key(s) colour"),
        (dict(variants=[SAC, SAC]), "listed twice"),
        (dict(variants="some"), 'variants must be a list of variant names or "all"'),
        (dict(matmul_precision="fp8"), "matmul_precision must be one of"),
    ],
)
def test_bad_study_files_fail_in_one_line(tmp_path, over, message):
    with pytest.raises(CliError, match=message.replace("(", r"\(").replace(")", r"\)")):
        study.load_study(write_study(tmp_path, **over))


def test_unknown_study_name_lists_the_known_ones():
    with pytest.raises(CliError, match="pickcube_panda_v1"):
        study.load_study("no_such_study")


def test_the_committed_study_parses_and_pins_its_demos():
    s = study.load_study("pickcube_panda_v1")
    assert s.seeds == 3 and s.settings == (("PickCube", "panda"),)
    assert s.variants[0] == SAC and "demos-prefill-bc-none" in s.variants and len(set(s.variants)) == 6
    assert s.demos is not None


def test_status_tells_done_stale_and_missing(tmp_path):
    s = study.load_study(
        write_study(tmp_path, variants=[SAC, "demos-prefill-none-none", "demos-auxbc-none-none"], demos="demos/x.h5")
    )
    ledger = tmp_path / "results"
    done, stale, _ = s.arms()
    for a, identity in ((done, done.identity()), (stale, {**stale.identity(), "steps": 999})):
        table, meta = study.arm_paths(a, ledger)
        table.parent.mkdir(parents=True, exist_ok=True)
        table.write_text("variant\n")
        meta.write_text(json.dumps({"arm": identity}))
    d, st, m = study.status(s, ledger)
    assert [a.variant for a in d] == [SAC]
    assert [a.variant for a in st] == ["demos-prefill-none-none"]
    assert [a.variant for a in m] == ["demos-auxbc-none-none"]


# --- the cost model ----------------------------------------------------------------------------------

H = {"horizon": 3, "hidden": [256, 256, 256]}
RECORDS = [
    {"critics": 2, "batch_slices": 1024, **H, "seeds": 1, "seed_updates_per_s": 1000},
    {"critics": 2, "batch_slices": 1024, **H, "seeds": 8, "seed_updates_per_s": 2000},
    {"critics": 5, "batch_slices": 2048, **H, "seeds": 1, "seed_updates_per_s": 500},
]


def test_update_rate_interpolates_in_log_seeds_and_scales_unmeasured_shapes():
    sac = {"critics": 2, "batch_slices": 1024, "horizon": 3, "hidden": [256, 256, 256]}
    assert costs.update_rate(RECORDS, sac, 1)[0] == 1000
    assert costs.update_rate(RECORDS, sac, 8)[0] == 2000
    mid, basis = costs.update_rate(RECORDS, sac, 2)
    assert mid == pytest.approx(1000 + 1000 / 3) and basis == "measured shape"
    assert costs.update_rate(RECORDS, sac, 64)[0] == 2000  # no extrapolation past the measured counts
    odd, basis = costs.update_rate(RECORDS, {**sac, "critics": 4}, 1)
    assert odd == pytest.approx(1000 * 2 / 4) and "scaled" in basis


def test_estimates_grow_with_steps_and_prefill_costs_most(tmp_path):
    s = study.load_study(
        write_study(
            tmp_path,
            settings=["PickCube-panda"],
            steps=24960,
            train_args=[],
            variants=[SAC, "demos-prefill-none-none"],
            demos="demos/x.h5",
        )
    )
    sac_arm, prefill_arm = s.arms()
    e_sac = costs.estimate(sac_arm, s, RECORDS, 0.7, {})
    e_pre = costs.estimate(prefill_arm, s, RECORDS, 0.7, {})
    assert (e_pre["critics"], e_pre["utd"], e_pre["batch_slices"]) == (5, 5.0, 2048)
    # the loop's own count: a burst of 64 x UTD after each 64 env steps from 5,056 (the first >= 5,000) to 24,960
    bursts = (24960 - 5056) // 64 + 1
    assert e_sac["updates_per_seed"] == bursts * 64 and e_pre["updates_per_seed"] == 5 * bursts * 64
    assert e_pre["minutes"] > 3 * e_sac["minutes"]
    longer = dataclasses.replace(s, steps=2 * 24960)
    assert costs.estimate(longer.arms()[0], longer, RECORDS, 0.7, {})["minutes"] > e_sac["minutes"]
    steps, costliest = costs.fit_steps(s, e_pre["minutes"], RECORDS, 0.7, {})
    assert steps % 4992 == 0 and steps >= 24960 and costliest.variant == "demos-prefill-none-none"


def test_next_with_a_budget_skips_arms_over_it_and_continues_a_started_one(tmp_path, monkeypatch, capsys):
    s = study.load_study(
        write_study(
            tmp_path,
            settings=["PickCube-panda"],
            steps=24960,
            train_args=[],
            variants=[SAC, "demos-prefill-none-none", "demos-auxbc-none-none"],
            demos="demos/x.h5",
        )
    )
    monkeypatch.setattr(costs, "load_records", lambda device, precision: RECORDS)
    runs, ledger = tmp_path / "runs", tmp_path / "results"
    sac, prefill, auxbc = queue = s.arms()
    cost = {a.variant: costs.estimate(a, s, RECORDS, costs.LOOP_FACTOR, {})["minutes"] for a in queue}
    assert cost[SAC] < cost["demos-prefill-none-none"]
    assert arm_cli.pick_next(queue, s, runs, ledger) == sac  # no budget: the queue's head
    fits = cost["demos-prefill-none-none"] * arm_cli.BUDGET_MARGIN
    assert arm_cli.pick_next(queue[1:], s, runs, ledger, budget=fits) == prefill
    # a budget under the prefill arm's estimate (with the margin) takes one seed of it where that fits
    # (tests/test_seed_parts.py), else skips it for the next arm that fits
    assert arm_cli.pick_next(queue[1:], s, runs, ledger, budget=fits - 0.1) == prefill.part(0)
    one = costs.estimate(prefill.part(0), s, RECORDS, costs.LOOP_FACTOR, {})["minutes"] * arm_cli.BUDGET_MARGIN
    assert cost["demos-auxbc-none-none"] * arm_cli.BUDGET_MARGIN < one - 0.01
    assert arm_cli.pick_next(queue[1:], s, runs, ledger, budget=one - 0.01) == auxbc
    assert arm_cli.pick_next(queue[1:], s, runs, ledger, budget=fits - 0.1, margin=1.0) == prefill
    with pytest.raises(arm_cli.NothingFits, match="cheapest: PickCube-panda/demos-auxbc-none-none"):
        arm_cli.pick_next(queue[1:], s, runs, ledger, budget=0.01)
    # an arm with a checkpoint on this machine comes first, whatever the budget says
    started = runs / auxbc.study / auxbc.setting / auxbc.variant / "checkpoints"
    started.mkdir(parents=True)
    (started / "index.json").write_text("{}")
    assert arm_cli.pick_next(queue, s, runs, ledger, budget=0.01) == auxbc
    assert arm_cli.pick_next([], s, runs, ledger, budget=100) is None
    # the CLI: nothing that fits is a message and exit status 0, a budget without --next a one-line error
    started.joinpath("index.json").unlink()
    argv = ["--study", str(s.path), "--runs", str(runs), "--ledger", str(ledger)]
    assert arm_cli.main([*argv, "--next", "--budget-minutes", "0.01"]) == 0
    assert "no missing arm or seed part of toy_v1 fits 0.01 minutes" in capsys.readouterr().out
    with pytest.raises(CliError, match="use it with --next"):
        arm_cli.main([*argv, "--variant", SAC, "--budget-minutes", "5"])


# --- rdrl arm: run, stop at the time limit, resume, file ----------------------------------------------


def test_arm_stops_resumes_and_files_a_record(tmp_path, monkeypatch):
    path = write_study(tmp_path)
    s = study.load_study(path)
    runs, ledger = tmp_path / "runs", tmp_path / "results"
    (a,) = s.arms()
    with pytest.raises(RunStopped):  # a limit this small stops at the first checkpoint
        arm_cli.run_arm(a, s, runs, ledger, time_limit=1e-4)
    assert study.read_record(a, ledger) is None
    caches = []  # the cache itself is process-wide state: checked in a subprocess below, recorded here
    monkeypatch.setattr(arm_cli, "use_compile_cache", caches.append)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert arm_cli.main(["--study", str(path), "--next", "--runs", str(runs), "--ledger", str(ledger)]) == 0
    assert caches == [runs / "jax_cache"]
    record = study.read_record(a, ledger)
    assert record is not None and record["stretches"] == 2
    for key in ("command", "git_commit", "device", "matmul_precision", "wall_s", "env_steps_per_s", "updates_per_s"):
        assert key in record, key
    assert record["matmul_precision"] == "tensorfloat32"
    assert len(record["auc_success_per_seed"]) == 2
    table, _ = study.arm_paths(a, ledger)
    import pandas as pd

    df = pd.read_csv(table)
    assert sorted(df.seed.unique()) == [0, 1] and df.env_step.max() >= 1000
    # the study is complete now: --next has nothing left to do, and plan says so
    assert study.status(s, ledger)[2] == []
    assert arm_cli.main(["--study", str(path), "--next", "--runs", str(runs), "--ledger", str(ledger)]) == 0


def test_report_lists_a_studys_filed_and_missing_arms(tmp_path):
    from experiments import report

    s = study.load_study(write_study(tmp_path, variants=[SAC, "demos-prefill-none-none"], demos="demos/x.h5"))
    ledger = tmp_path / "results"
    filed = s.arms()[0]
    table, meta = study.arm_paths(filed, ledger)
    table.parent.mkdir(parents=True)
    rows = ["variant,task,robot,seed,env_step,eval_success,eval_return,diverged"]
    rows += [
        f"{SAC},PointReach,panda,{seed},{step},{0.5 * (step > 0)},1.0,False" for seed in (0, 1) for step in (0, 1000)
    ]
    table.write_text("\n".join(rows) + "\n")
    meta.write_text(json.dumps({"arm": filed.identity(), "auc_success_per_seed": [250.0, 250.0], "wall_s": 60}))
    out = tmp_path / "report"
    assert report.main([str(ledger), "--out", str(out), "--study", str(s.path), "--ledger", str(ledger)]) == 0
    md = (out / "report.md").read_text()
    assert "## Study toy_v1" in md and "1 of 2 arms filed" in md
    (line,) = [ln for ln in md.splitlines() if ln.startswith("| PointReach-panda/none-none-none-none |")]
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1] == "filed" and float(cells[2]) == 2 and float(cells[3]) == 250.0 and float(cells[4]) == 0.0
    assert "Missing: PointReach-panda/demos-prefill-none-none" in md
    assert report.main([str(ledger), "--out", str(out), "--study", "no_such_study"]) == 2


def test_compile_cache_option_env_and_default(tmp_path):
    runs = tmp_path / "runs"
    assert arm_cli.compile_cache_dir(None, runs, {}) == runs / "jax_cache"
    assert arm_cli.compile_cache_dir(None, runs, {"JAX_COMPILATION_CACHE_DIR": "/x/cache"}) == pathlib.Path("/x/cache")
    assert arm_cli.compile_cache_dir("/y", runs, {"JAX_COMPILATION_CACHE_DIR": "/x"}) == pathlib.Path("/y")
    assert arm_cli.compile_cache_dir("off", runs, {"JAX_COMPILATION_CACHE_DIR": "/x"}) is None


CACHE_PROBE = """
import pathlib, sys, jax, jax.numpy as jnp
from jax import monitoring
from experiments.arm import use_compile_cache
hits = []
monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
jax.config.update("jax_compilation_cache_dir", sys.argv[1] + "_env")  # as if $JAX_COMPILATION_CACHE_DIR
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.jit(lambda x: x * 2.0)(jnp.ones(3)).block_until_ready()  # it opens that cache
use_compile_cache(pathlib.Path(sys.argv[1]), min_compile_s=0.0)
hits.clear()  # count only what the arm's cache serves
print(float(jax.jit(lambda x: jnp.tanh(x @ x.T).sum())(jnp.ones((8, 8)))), len(hits))
"""


def test_the_compile_cache_serves_a_second_process(tmp_path):
    """What a resumed arm relies on: a program compiled by one process is loaded, not compiled, by the next,
    with the same result; and ``--compile-cache`` wins over a cache the process had opened before."""
    import subprocess
    import sys

    cache = tmp_path / "jax_cache"

    def run():
        return subprocess.run(
            [sys.executable, "-c", CACHE_PROBE, str(cache)], capture_output=True, text=True, check=True, cwd=study.REPO
        ).stdout.split()

    first = run()
    assert any(cache.iterdir())
    second = run()
    assert first[0] == second[0]
    assert int(first[1]) == 0 and int(second[1]) >= 1


def test_ranking_text_orders_filed_arms_and_states_the_paper_claim():
    import pandas as pd

    from experiments.study import ranking_text

    def table(rows):
        return pd.DataFrame(
            [
                {"arm": f"PushCube-panda/{v}", "state": s, "auc_mean": a, "auc_frac": None if a is None else a / 100}
                for v, s, a in rows
            ]
        )

    t = ranking_text(
        table(
            [
                ("none-none-none-none", "filed", 30.0),
                ("none-none-bc-none", "filed", 55.0),
                ("none-none-none-ibrl", "missing", None),
            ]
        )
    )
    assert t.index("`none-none-bc-none` (0.550)") < t.index("`none-none-none-none` (0.300)")
    assert "ibrl" not in t and "SAC is last of 2" in t and "demos-prefill-bc-none` (the paper" in t
    t = ranking_text(
        table(
            [
                ("none-none-none-none", "filed", 60.0),
                ("none-none-bc-none", "filed", 55.0),
                ("demos-prefill-bc-none", "filed", 20.0),
            ]
        )
    )
    assert "SAC ranks 1 of 3: the paper has it last" in t and "`demos-prefill-bc-none` ranks 3 of 3" in t
    assert ranking_text(table([("none-none-none-none", "missing", None)])) == "No arm is filed yet."
