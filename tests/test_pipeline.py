"""The restartable driver: a killed and resumed run is bit-exact the uninterrupted one, and no interrupted
save (a crash inside orbax, a leftover temporary directory, a damaged checkpoint) restores wrongly."""

from __future__ import annotations

import os
import pathlib

import jax
import numpy as np
import pytest

from rdrl_jax import checkpoint, driver
from rdrl_jax.driver import train
from tests.pipeline_helpers import enable_compile_cache, tiny_args

STEPS = 1152  # 3 evaluation intervals of 384 env steps (+ the evaluation at 0)


class Killed(Exception):
    pass


@pytest.fixture(scope="module")
def job():
    enable_compile_cache()
    from experiments.train import algo_job, run_config

    return algo_job(run_config(tiny_args()), pathlib.Path("unused"))


@pytest.fixture(scope="module")
def reference(job):
    """The run that was never stopped (no checkpoints)."""
    return driver.run(job.trainer, job.seed_keys, STEPS)


def leaves(tree):
    return [
        np.asarray(jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x)
        for x in jax.tree.leaves(tree)
    ]


def assert_bit_exact(a_state, a_curves, b_state, b_curves):
    for x, y in zip(
        leaves((a_curves.success, a_curves.ret, a_curves.env_step)),
        leaves((b_curves.success, b_curves.ret, b_curves.env_step)),
        strict=True,
    ):
        np.testing.assert_array_equal(x, y)
    la, lb = leaves((a_state.seeds, a_state.clock)), leaves((b_state.seeds, b_state.clock))
    assert len(la) == len(lb)
    for x, y in zip(la, lb):
        np.testing.assert_array_equal(x, y)


def kill_at(index):
    def on_eval(r):
        if r.index == index:
            raise Killed

    return on_eval


def resume(job, root):
    state, name = driver.restore(root, job.trainer, job.abstract(), STEPS, key_impl=jax.random.key_impl(job.seed_keys))
    return driver.run(job.trainer, job.seed_keys, STEPS, resume=state, checkpoints=root), name


def test_same_curves_as_train_train(job, reference):
    _, _, curves = train(job.trainer, job.seed_keys, STEPS)
    np.testing.assert_array_equal(np.asarray(curves.success), np.asarray(reference[1].success))
    np.testing.assert_array_equal(np.asarray(curves.ret), np.asarray(reference[1].ret))
    assert np.asarray(reference[1].env_step).tolist() == [0, 384, 768, 1152]


def test_killed_and_resumed_is_bit_exact(job, reference, tmp_path):
    with pytest.raises(Killed):
        driver.run(job.trainer, job.seed_keys, STEPS, checkpoints=tmp_path, on_eval=kill_at(2))
    (state, curves), name = resume(job, tmp_path)
    assert name == "step_768"  # the checkpoint of the evaluation it was killed at
    assert_bit_exact(state, curves, *reference)


def test_crash_inside_a_save_restores_the_previous_checkpoint(job, reference, tmp_path, monkeypatch):
    real = checkpoint.save_tree
    calls = {"n": 0}

    def crashing_save(path, tree):
        calls["n"] += 1
        if calls["n"] == 3:  # the third save (step 768) dies half-way: a partial directory, no index update
            os.makedirs(path)
            pathlib.Path(path, "half_written").write_bytes(b"\0" * 100)
            raise Killed
        return real(path, tree)

    monkeypatch.setattr(checkpoint, "save_tree", crashing_save)
    with pytest.raises(Killed):
        driver.run(job.trainer, job.seed_keys, STEPS, checkpoints=tmp_path)
    monkeypatch.setattr(checkpoint, "save_tree", real)
    # also what orbax leaves when killed before its rename
    (tmp_path / "step_1152.orbax-checkpoint-tmp-1234").mkdir()
    assert checkpoint.CheckpointDir(tmp_path).index()["latest"] == "step_384"
    (state, curves), name = resume(job, tmp_path)
    assert name == "step_384"
    assert_bit_exact(state, curves, *reference)


def test_damaged_latest_falls_back_to_an_older_good_checkpoint(job, reference, tmp_path):
    with pytest.raises(Killed):
        driver.run(job.trainer, job.seed_keys, STEPS, checkpoints=tmp_path, on_eval=kill_at(2))
    index = checkpoint.CheckpointDir(tmp_path).index()
    latest = tmp_path / index["latest"]
    assert index["best"] != index["latest"]  # two checkpoints kept; the best one is older here
    for p in latest.rglob("*"):
        if p.is_file() and p.stat().st_size > 0 and "manifest" not in p.name:
            p.write_bytes(b"garbage")
    with pytest.warns(UserWarning, match="does not restore"):
        (state, curves), name = resume(job, tmp_path)
    assert name == index["best"]
    assert_bit_exact(state, curves, *reference)


def test_restore_without_checkpoint_or_for_another_run(job, tmp_path):
    with pytest.raises(driver.CheckpointError, match="no checkpoint"):
        driver.restore(tmp_path, job.trainer, job.abstract(), STEPS)
    with pytest.raises(Killed):
        driver.run(job.trainer, job.seed_keys, STEPS, checkpoints=tmp_path, on_eval=kill_at(1))
    # a run with 3 seeds does not fit a checkpoint of 2
    keys3 = jax.random.split(jax.random.key(0), 3)
    with pytest.warns(UserWarning), pytest.raises(driver.CheckpointError, match="restores for this run"):
        driver.restore(tmp_path, job.trainer, driver.abstract_seeds(job.trainer, keys3), STEPS)
