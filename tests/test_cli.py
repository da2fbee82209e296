"""The commands end to end on PointReach (expert -> demos -> train --variant, killed and resumed; a sweep with two
variants stacked in one program) and every kind of bad input: one line, exit 2, nothing written."""

from __future__ import annotations

import csv
import importlib.util
import json
import pathlib

import numpy as np
import pytest

from experiments import run_dir, run_log
from experiments.cli import main
from rdrl_jax import data
from tests.pipeline_helpers import TINY, enable_compile_cache

VARIANT = ["--variant", "demos-prefill-bc-none", "--pretrain-steps", "100", "--prior-steps", "100"]


def tiny(steps="768"):
    args = list(TINY)
    args[args.index("--steps") + 1] = steps
    return args


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    """expert -> demos, shared by the tests below."""
    enable_compile_cache()
    root = tmp_path_factory.mktemp("pipeline")
    assert main(["expert", *tiny("1152"), "--out", str(root / "expert")]) == 0
    assert main(["demos", "--from", str(root / "expert"), "--top", "100", "--limit", "10"]) == 0
    return root


def read(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_expert_and_demos(pipeline):
    expert = pipeline / "expert"
    summary = json.loads((expert / "summary.json").read_text())
    assert summary["buffer"]["episodes"] == 16  # 1152 steps / 8 envs = 144 steps per env: 2 whole episodes each
    traj = data.read_h5(expert / "buffer.h5")
    assert traj.obs_size == 6 and traj.action_size == 2 and traj.lengths.tolist() == [50] * traj.num_episodes
    demos = data.read_h5(expert / "demos_top100.h5")
    assert demos.num_episodes == 10 and demos.env_info["filter"] == "top100"
    assert demos.returns().min() >= np.sort(traj.returns())[-10] - 1e-6
    assert list((expert / "tb").glob("events.out.tfevents.*"))
    rows = read(expert / "curves.csv")
    assert len(rows) == 2 * 4 and set(rows[0]) == {
        "variant",
        "task",
        "robot",
        "seed",
        "env_step",
        "eval_success",
        "eval_return",
        "diverged",
        "hparams",
        "eval_success_once",
    }


def test_train_hparams_grid_runs_as_lanes_of_one_program(tmp_path):
    out = tmp_path / "grid"
    assert (
        main(
            [
                "train",
                *tiny("768"),
                "--variant",
                "none-none-none-none",
                "--hparams",
                "critic_lr=1e-3,3e-3",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = read(out / "curves.csv")
    assert {(r["hparams"], r["seed"]) for r in rows} == {
        (h, s) for h in ("critic_lr=0.001", "critic_lr=0.003") for s in ("0", "1")
    }
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lanes"] == 4
    points = ("critic_lr=0.001", "critic_lr=0.003")
    assert set(summary["per_variant"]) == {f"none-none-none-none[{h}]" for h in points}
    # Same seeds, different critic step sizes: the curves of the two points are not all equal.
    by = {h: [float(r["eval_return"]) for r in rows if r["hparams"] == h] for h in points}
    assert by["critic_lr=0.001"] != by["critic_lr=0.003"]


def test_train_in_bfloat16_records_it_and_stays_finite(tmp_path):
    out = tmp_path / "bf16"
    assert main(["train", *tiny("768"), "--compute-dtype", "bfloat16", "--no-tensorboard", "--out", str(out)]) == 0
    assert "compute_dtype='bfloat16'" in json.loads((out / run_dir.RUN_FILE).read_text())["config"]
    rows = read(out / "curves.csv")
    assert rows and all(r["diverged"] in ("0", "False", "false") for r in rows)
    assert all(np.isfinite(float(r["eval_return"])) for r in rows)


@pytest.mark.slow  # two MJX compiles (92-200 s of CI); the Panda step alone is in tests/test_envs_panda.py
@pytest.mark.skipif(importlib.util.find_spec("mujoco") is None, reason="needs mujoco")
def test_train_runs_on_a_cube_task_and_its_checkpoint_restores(tmp_path):
    """The MJX env through the whole trainer on CPU (compiled without XLA:CPU fusion, see
    rdrl_jax.loop.compiler_options), and a checkpoint of its state (the MJX Data holds empty arrays) restores."""
    import jax

    from experiments.train import algo_job, run_config
    from rdrl_jax import driver
    from tests.pipeline_helpers import tiny_args

    flags = [
        "--task",
        "PickCube",
        "--robot",
        "panda",
        "--seeds",
        "2",
        "--steps",
        "256",
        "--num-envs",
        "4",
        "--hidden",
        "16",
        "16",
        "--batch-size",
        "16",
        "--learning-starts",
        "128",
        "--eval-every",
        "128",
        "--eval-envs",
        "2",
        "--eval-steps",
        "10",
        "--buffer-capacity",
        "2000",
    ]
    out = tmp_path / "pick"
    assert main(["train", *flags, "--no-tensorboard", "--out", str(out)]) == 0
    rows = read(out / "curves.csv")
    assert len(rows) == 2 * 3 and {r["task"] for r in rows} == {"PickCube"}
    assert all(np.isfinite(float(r["eval_return"])) and r["diverged"] == "False" for r in rows)
    args = tiny_args(*flags)
    job = algo_job(run_config(args), out)
    state, name = driver.restore(
        out / run_dir.CKPT_DIR, job.trainer, job.abstract(), job.steps, key_impl=jax.random.key_impl(job.seed_keys)
    )
    assert int(state.env_step[state.evals - 1]) == 256
    assert state.seeds.env_state.pipeline_state.act.shape[:2] == (2, 4)


def test_variant_killed_and_resumed(pipeline, tmp_path, monkeypatch, capsys):
    """(Bit-exactness of resume is tests/test_pipeline.py's; here the CLI path: kill, --resume, checks.)"""
    demos = ["--demos", str(pipeline / "expert" / "demos_top100.h5")]
    parts = tmp_path / "parts"
    real = run_log.RunLogger.__call__

    def killing(self, r):
        real(self, r)
        if r.index == 1:
            raise KeyboardInterrupt

    monkeypatch.setattr(run_log.RunLogger, "__call__", killing)
    assert main(["train", *tiny(), *VARIANT, *demos, "--out", str(parts)]) == 2
    assert not (parts / "curves.csv").exists()
    monkeypatch.setattr(run_log.RunLogger, "__call__", real)
    assert main(["train", *tiny(), *VARIANT, *demos, "--out", str(parts), "--resume"]) == 0
    assert "resuming" in capsys.readouterr().out
    rows = read(parts / "curves.csv")
    assert [int(r["env_step"]) for r in rows] == [0, 384, 768] * 2
    assert all(r["variant"] == "demos-prefill-bc-none" for r in rows)
    assert len(list((parts / "tb").glob("events.out.tfevents.*"))) == 2  # one writer per process
    summary = json.loads((parts / "summary.json").read_text())
    assert summary["resumed_from_step"] == 384 and summary["variants"] == ["demos-prefill-bc-none"]
    # Reference differences 1 and 2 (docs/reference-differences.md): run.json says who acted before learning starts and
    # which data each use read (the demos ring unfiltered, Gaussian BC pretraining on the top 10 % of the file's 10
    # episodes).
    run = json.loads((parts / run_dir.RUN_FILE).read_text())
    assert run["warmup"] == "policy"
    demos_file = data.read_h5(pipeline / "expert" / "demos_top100.h5")
    top10 = int((demos_file.returns() >= 0.9 * demos_file.returns().max()).sum())
    assert run["demos"]["file_episodes"] == 10 and run["demos"]["max_transitions"] == 10_000
    assert run["demos"]["uses"] == {
        "online": {"filter": "all", "episodes": 10, "transitions": 500},
        "bc_gauss": {"filter": "top10", "episodes": top10, "transitions": 50 * top10},
    }
    # resuming with other settings: one line, exit 2, the run untouched
    before = sorted(p.name for p in parts.iterdir())
    status, err = run_bad(capsys, ["train", *tiny("1152"), *VARIANT, *demos, "--out", str(parts), "--resume"])
    assert status == 2 and "different run" in err
    assert sorted(p.name for p in parts.iterdir()) == before
    status, err = run_bad(capsys, ["train", *tiny(), *VARIANT, *demos, "--out", str(parts)])
    assert status == 2 and "already holds a run" in err
    status, err = run_bad(capsys, ["train", *tiny(), *VARIANT, *demos, "--out", str(parts), "--resume", "--overwrite"])
    assert status == 2 and "contradict" in err


def test_sweep_groups_variants_by_program():
    from experiments.sweep import group_dir, groups
    from experiments.train import run_config
    from tests.pipeline_helpers import tiny_args

    names = [
        "demos-prefill-bc-none",
        "none-none-none-none",
        "demos-prefill-none-none",
        "demos-prefill-cql-h-none",
        "demos-prefill-none-ibrl",
        "demos-prefill-auxbc-none-none",
    ]
    got = groups(run_config(tiny_args(), variants=tuple(names)))
    assert [[n for n, _ in g] for g in got] == [
        [
            "demos-prefill-bc-none",
            "demos-prefill-none-none",
            "demos-prefill-cql-h-none",
            "demos-prefill-auxbc-none-none",
        ],  # aux-BC on/off is data (bc_weight), so the prefill pair shares
        ["none-none-none-none"],
        ["demos-prefill-none-ibrl"],
    ]
    args = tiny_args()
    args.hparams = ["critic_lr=1e-3,3e-3", "gamma=0.9"]
    got = groups(run_config(args, variants=("none-none-none-none", "none-none-bc-none")))
    assert (
        len(got) == 1
        and [p for _, p in got[0]] == [{"critic_lr": 1e-3, "gamma": 0.9}, {"critic_lr": 3e-3, "gamma": 0.9}] * 2
    )
    assert group_dir(got[0]) == "none-none-none-none+none-none-bc-none-x2"


def test_hparams_grid_bad_input(capsys):
    from experiments.errors import CliError
    from experiments.train import hparam_points
    from tests.pipeline_helpers import tiny_args

    args = tiny_args()
    for bad, msg in [
        (["num_critics=3"], "not a traced hyperparameter"),
        (["gamma"], "NAME=V1,V2"),
        (["gamma=0.9,x"], "must be numbers"),
        (["gamma=0.9", "gamma=0.8"], "given twice"),
        (["tau=0.1,0.1"], "repeated value"),
    ]:
        args.hparams = bad
        with pytest.raises(CliError, match=msg):
            hparam_points(args)
    args.hparams = None
    assert hparam_points(args) == [{}]


@pytest.mark.slow
def test_sweep_stacks_same_program_variants(pipeline, tmp_path):
    demos = str(pipeline / "expert" / "demos_top100.h5")
    args = tiny()
    args[args.index("--seeds") + 1] = "1"  # 2 variants x 1 seed = the 2 lanes of the train test's program
    out = tmp_path / "sweep"
    sweep_argv = [
        "sweep",
        *args,
        "--variants",
        "demos-prefill-bc-none",
        "demos-prefill-none-none",
        "--settings",
        "PointReach",
        "--demos",
        demos,
        "--pretrain-steps",
        "100",
        "--prior-steps",
        "100",
        "--out",
        str(out),
    ]
    assert main(sweep_argv) == 0
    sweep = json.loads((out / "sweep.json").read_text())
    assert len(sweep["groups"]) == 1 and sweep["groups"][0]["lanes"] == 2
    rows = read(out / "results.csv")
    assert {r["variant"] for r in rows} == {"demos-prefill-bc-none", "demos-prefill-none-none"}
    assert len(rows) == 2 * 3
    # --resume of a finished sweep skips its groups
    assert main([*sweep_argv, "--resume"]) == 0


# --- bad input ---------------------------------------------------------------------------------------


def run_bad(capsys, argv):
    capsys.readouterr()
    try:
        status = main(argv)
    except SystemExit as e:  # argparse's own checks (choices) exit from inside the parser
        status = e.code
    err = capsys.readouterr().err.strip()
    return status, err


@pytest.fixture
def wrong_size_demos(tmp_path):
    path = tmp_path / "wrong.h5"
    traj = data.Trajectories.from_padded(np.zeros((2, 51, 5)), np.zeros((2, 50, 2)), np.zeros((2, 50)))
    data.write_h5(path, traj)
    return path


def bad_cases(tmp_path, wrong):
    out = ["--out", str(tmp_path / "out")]
    cases = {
        "unknown variant": (["train", *TINY, "--variant", "demos-prefill-bogus-none", *out], "bogus"),
        "unknown task": (["train", *TINY[2:], "--task", "LiftCube", *out], "LiftCube"),
        "unknown robot": (["train", *TINY[2:], "--task", "PickCube", "--robot", "ur5", *out], "ur5"),
        "unknown algo": (["train", *TINY, "--algo", "ppo", *out], "ppo"),
        "missing demos flag": (["train", *TINY, *VARIANT, *out], "--demos"),
        "missing dataset": (["train", *TINY, *VARIANT, "--demos", str(tmp_path / "nope.h5"), *out], "not found"),
        "mismatched dataset": (["train", *TINY, *VARIANT, "--demos", str(wrong), *out], "observation size 5"),
        "bad demo filter": (["train", *TINY, *VARIANT, "--demos", str(wrong), "--demo-filter", "best", *out], "filter"),
        "missing checkpoint": (["train", *TINY, "--resume", *out], "no checkpoint"),
        "bad seeds": (["train", *TINY, "--seeds", "0", *out], "--seeds"),
        "bad compute dtype": (["train", *TINY, "--compute-dtype", "float16", *out], "float16"),
        "bad warmup": (["train", *TINY, "--warmup", "random", *out], "random"),
        "demos missing buffer": (
            ["demos", "--from", str(tmp_path / "nope"), "--out", str(tmp_path / "out" / "d.h5")],
            "no such",
        ),
        "demos bad top": (
            ["demos", "--from", str(wrong), "--top", "150", "--out", str(tmp_path / "out" / "d.h5")],
            "--top",
        ),
        "demos bad file": (
            ["demos", "--from", str(tmp_path / "junk.h5"), "--out", str(tmp_path / "out" / "d.h5")],
            "junk.h5",
        ),
        "sweep unknown variant": (
            ["sweep", *TINY, "--variants", "none-none-none-none", "nope", "--settings", "PointReach", *out],
            "nope",
        ),
        "sweep unknown setting": (
            ["sweep", *TINY, "--variants", "none-none-none-none", "--settings", "PickCube-ur5", *out],
            "ur5",
        ),
        "expert unknown task": (["expert", *TINY[2:], "--task", "Reach", *out], "Reach"),
    }
    if importlib.util.find_spec("wandb") is None:
        cases["wandb missing"] = (["train", *TINY, "--wandb", *out], "wandb")
    return cases


CASES = list(bad_cases(pathlib.Path("x"), pathlib.Path("x")))


@pytest.mark.parametrize("case", CASES)
def test_bad_input_is_one_line_exit_2_nothing_written(case, tmp_path, wrong_size_demos, capsys):
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    (tmp_path / "junk.json").write_text('{"episodes": [{"episode_id": 0}]}')
    argv, needle = bad_cases(tmp_path, wrong_size_demos)[case]
    status, err = run_bad(capsys, argv)
    assert status == 2, err
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "out").exists()
