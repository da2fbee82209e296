"""The pretraining store: a stored pretraining loads bit-identical to the one computed, is found again by a later
process only under the same fingerprint, and is computed once by workers that need it together."""

import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

import envs
from rdrl_jax import claims, pretrain_store, variants
from rdrl_jax import pretrain as pt
from tests.test_variants import TINY, expert_dataset

BC = "none-none-bc-none"
IBRL = "none-none-none-ibrl"


@pytest.fixture(scope="module")
def env():
    return envs.make("PointReach")


@pytest.fixture(scope="module")
def dataset(env):
    return expert_dataset(env, jax.random.key(5), episodes=6)


def keys(n=2, seed=0):
    return jax.random.split(jax.random.key(seed), n)


def prepared(env, dataset, name, store, **over):
    return variants.prepare(variants.make_config(name, **{**TINY, **over}), env, keys(), dataset, store=store)[1]


def _raw(x):
    return np.asarray(jax.random.key_data(x) if jax.numpy.issubdtype(x.dtype, jax.dtypes.prng_key) else x)


def leaves_equal(a, b) -> bool:
    """Same structure, dtypes and bits (typed PRNG keys by their key data)."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        x.dtype == y.dtype and np.array_equal(_raw(x), _raw(y), equal_nan=True) for x, y in zip(la, lb)
    )


def test_a_stored_pretraining_loads_bit_identical_and_is_not_recomputed(env, dataset, tmp_path, monkeypatch):
    log = []
    store = pretrain_store.PretrainStore(tmp_path / "store", log=log.append)
    fresh = prepared(env, dataset, BC, store)
    entries = [p for p in (tmp_path / "store").iterdir() if not p.name.startswith(".")]
    assert len(entries) == 1 and not list((tmp_path / "store").glob("*.claim"))  # the claim is released
    meta = json.loads((entries[0] / "meta.json").read_text())
    assert meta["fingerprint"]["method"] == "bc_gauss" and meta["fingerprint"]["seeds"] == 2
    assert "not in the pretraining store" in log[0]

    def no_pretraining(*a, **k):
        raise AssertionError("pretrained again although the store holds it")

    monkeypatch.setattr(pt, "pretrain", no_pretraining)
    log.clear()
    again = prepared(env, dataset, BC, pretrain_store.PretrainStore(tmp_path / "store", log=log.append))
    assert "loaded from the pretraining store" in log[0]
    assert leaves_equal(fresh, again)  # the whole initial state: actor, critics, optimiser states, keys
    with pytest.raises(AssertionError, match="pretrained again"):  # IBRL's prior is another method: not stored
        prepared(env, dataset, IBRL, store)


def test_a_loaded_result_equals_the_computed_one_field_by_field(env, dataset, tmp_path):
    kw = {"hidden": (16,), "batch_size": 16, "eval_every": 8, "eval_envs": 2, "eval_steps": 10}
    result = pt.pretrain("bc_gauss", env, dataset, keys(), 16, **kw)
    store = pretrain_store.PretrainStore(tmp_path)
    fp = pretrain_store.fingerprint("bc_gauss", env, dataset, keys(), 16, kw)
    store.save(fp, result)
    shape = {k: v for k, v in kw.items() if k not in ("eval_envs", "eval_steps")}
    loaded = store.load(fp, pt.result_template("bc_gauss", env, keys(), 16, **shape))
    assert loaded.method == result.method and leaves_equal(loaded, result)


def test_the_fingerprint_changes_with_every_input(env, dataset):
    kw = {"hidden": (16,), "batch_size": 16}
    key = lambda *a: pretrain_store.key_of(pretrain_store.fingerprint(*a))  # noqa: E731
    base = key("bc_gauss", env, dataset, keys(), 16, kw)
    assert key("bc_gauss", env, dataset, keys(), 16, dict(kw)) == base  # recomputed: the same
    other_data = dataset.replace(action=dataset.action.at[0, 0, 0].add(1e-3))
    changed = [
        key("bc", env, dataset, keys(), 16, kw),
        key("bc_gauss", env, other_data, keys(), 16, kw),
        key("bc_gauss", env, dataset, keys(seed=1), 16, kw),
        key("bc_gauss", env, dataset, keys(3), 16, kw),
        key("bc_gauss", env, dataset, keys(), 32, kw),
        key("bc_gauss", env, dataset, keys(), 16, {**kw, "batch_size": 32}),
        key("bc_gauss", envs.make("PointReach", episode_length=60), dataset, keys(), 16, kw),
    ]
    assert len({base, *changed}) == len(changed) + 1


def test_a_live_claim_is_waited_for_and_a_dead_one_taken_over(env, dataset, tmp_path):
    kw = {"hidden": (16,), "batch_size": 16, "eval_every": 8, "eval_envs": 2, "eval_steps": 10}
    fp = pretrain_store.fingerprint("bc_gauss", env, dataset, keys(), 16, kw)
    shape = {k: v for k, v in kw.items() if k not in ("eval_envs", "eval_steps")}
    template = lambda: pt.result_template("bc_gauss", env, keys(), 16, **shape)  # noqa: E731
    runs = []

    def compute():
        runs.append(1)
        return pt.pretrain("bc_gauss", env, dataset, keys(), 16, **kw)

    claim = tmp_path / f"{pretrain_store.key_of(fp)}.claim"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    claim.write_text(json.dumps({"host": socket.gethostname(), "pid": int(dead.stdout)}))
    log = []
    store = pretrain_store.PretrainStore(tmp_path, log=log.append, poll_s=0.01, wait_s=0.05)
    first = store.get_or_run(fp, compute, template)
    assert runs == [1] and len(log) == 1 and "not in the pretraining store" in log[0] and not claim.exists()

    # a live holder (the parent of this process, on this host): wait, then give up after wait_s and compute
    store.entry(fp).rename(tmp_path / "moved")
    claim.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getppid()}))
    log.clear()
    second = store.get_or_run(fp, compute, template)
    assert runs == [1, 1] and "waiting" in log[0] and "still claimed" in log[-2]
    assert leaves_equal(first, second) and claim.exists()  # another holder's claim is left alone
    claims.release(claim)
    assert claim.exists()
