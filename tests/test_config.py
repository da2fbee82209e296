"""One run config, one home for every default: ``rdrl_jax.config.RunConfig`` takes its defaults and the task
presets from ``rdrl_jax.defaults``; the CLI's flags and a study's arm build the same config; the cost model counts
the updates the loop runs."""

import dataclasses

import pytest

from experiments import arm_run, study
from experiments.cli import build_parser
from experiments.train import given_flags, run_config
from rdrl_jax import defaults, driver
from rdrl_jax.config import RunConfig
from rdrl_jax.loop import TrainConfig
from tests.test_study import SAC, write_study

PREFILL = "demos-prefill-none-none"


def test_left_out_values_are_the_task_preset_or_the_defaults():
    toy, cube = RunConfig(task="PointReach"), RunConfig(task="PickCube")
    for field in (
        "hidden",
        "batch_size",
        "learning_starts",
        "eval_every",
        "steps",
        "buffer_capacity",
        "lr",
        "pretrain_steps",
    ):
        assert getattr(toy, field) == getattr(defaults.POINTREACH, field), field
        assert getattr(cube, field) == getattr(defaults.CUBE, field), field
    assert toy.prior_steps == defaults.POINTREACH.pretrain_steps and toy.pretrain_eval_every == 1_000
    assert (cube.gamma, cube.horizon, cube.num_envs, cube.eval_envs, cube.eval_steps) == (0.8, 3, 16, 12, 100)
    assert (cube.num_critics, cube.utd) == (None, None)  # the prefill rule, per variant
    given = RunConfig(task="PickCube", batch_size=64, learning_starts=0, pretrain_steps=100, hidden=[8])
    assert (given.batch_size, given.learning_starts, given.hidden, given.pretrain_eval_every) == (64, 0, (8,), 100)


def test_the_prefill_rule_and_explicit_values():
    c = RunConfig(task="PickCube")
    sac, prefill = c.variant_config(SAC), c.variant_config(PREFILL)
    assert (sac.agent.num_critics, sac.train.utd) == (2, 1.0)
    assert (prefill.agent.num_critics, prefill.train.utd, prefill.offline_batch) == (5, 5.0, 1024)
    mine = dataclasses.replace(c, num_critics=3, utd=2.0).variant_config(PREFILL)
    assert (mine.agent.num_critics, mine.train.utd) == (3, 2.0)
    agent_cls, agent = c.agent_config()
    assert (agent.num_critics, c.train_config().utd, agent.hidden, agent.batch_size) == (2, 1.0, defaults.HIDDEN, 1024)


def test_flags_parse_once_into_the_config():
    args = build_parser().parse_args(
        [
            "train",
            "--task",
            "PickCube",
            "--variant",
            PREFILL,
            "--utd",
            "2",
            "--hparams",
            "gamma=0.8,0.9",
            "--eval-envs",
            "64",
        ]
    )
    c = run_config(args)
    assert c == RunConfig(task="PickCube", variants=(PREFILL,), utd=2.0, eval_envs=64, hparams=(("gamma", (0.8, 0.9)),))
    assert c.points() == [{"gamma": 0.8}, {"gamma": 0.9}] and len(c.entries()) == 2
    fields, options = given_flags(["--no-tensorboard", "--eval-every", "2496", "--hidden", "32", "32"])
    assert fields == {"eval_every": 2496, "hidden": [32, 32]} and options == {"no_tensorboard": True}


@pytest.mark.parametrize("lane", [None, 1])
def test_an_arm_builds_the_config_its_command_line_parses_to(tmp_path, lane):
    s = study.load_study(
        write_study(
            tmp_path,
            settings=["PickCube-panda"],
            variants=[SAC, PREFILL],
            seeds=3,
            demos="demos/x.h5",
            train_args=["--no-tensorboard", "--eval-every", "2496", "--learning-starts", "64"],
        )
    )
    for arm in s.arms():
        unit = arm if lane is None else arm.part(lane)
        argv = arm_run.train_argv(unit, s, tmp_path / "run", tmp_path / "store")
        assert arm_run.arm_config(unit, s) == run_config(build_parser().parse_args(["train", *argv]))
        options = arm_run.arm_options(arm_run.arm_config(unit, s), s, tmp_path / "run", tmp_path / "store")
        assert options.no_tensorboard and options.out == str(tmp_path / "run")
        assert (options.pretrain_store is not None) == unit.uses_demos
    group = arm_run.arm_config(s.arms(), s)
    assert group.variants == (SAC, PREFILL) and group.demos is not None


@pytest.mark.parametrize(
    "ls, utd, steps",
    [(5_000, 1.0, 39_936), (5_000, 5.0, 24_960), (0, 1.0, 640), (96, 2.0, 1_152), (100_000, 1.0, 39_936)],
)
def test_a_runs_update_count_is_the_sum_of_its_chunks(ls, utd, steps):
    cfg = TrainConfig(learning_starts=ls, utd=utd, eval_every=2_496)
    n, chunks, total = driver.schedule_of(cfg, steps)
    per_chunk = [
        driver.updates_in_chunk(
            (k + 1) * n * cfg.steps_per_iteration,
            n,
            cfg.steps_per_iteration,
            cfg.learning_starts,
            cfg.updates_per_iteration,
        )
        for k in range(chunks)
    ]
    assert sum(per_chunk) == driver.updates_until(cfg, total)
