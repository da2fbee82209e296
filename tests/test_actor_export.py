"""``rdrl_jax.actor_export`` and ``rdrl export-actor`` on tiny PointReach runs (SAC via ``rdrl expert``, TD3 via
``rdrl train --algo td3``): the exported policy is the trainer's own evaluation action of that seed, it works
under jit and vmap, the default seed is ``rdrl expert``'s, and bad input is one line (exit 2), nothing written."""

from __future__ import annotations

import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import train
from experiments.cli import build_parser, main
from rdrl_jax import driver
from rdrl_jax.actor_export import agent_config, best_seed, export_actor, load_policy
from rdrl_jax.checkpoint import CheckpointDir
from tests.pipeline_helpers import TINY, enable_compile_cache


def export(run_dir, out_path, **kw):
    """``export_actor`` with the project's envs (the library takes the env factory as an argument)."""
    return export_actor(run_dir, out_path, make_env=envs.make, **kw)


def tiny(steps):
    args = list(TINY)
    args[args.index("--steps") + 1] = steps
    return args


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    enable_compile_cache()
    root = tmp_path_factory.mktemp("export")
    assert main(["expert", *TINY, "--no-tensorboard", "--out", str(root / "sac")]) == 0
    assert main(["train", "--algo", "td3", *tiny("384"), "--no-tensorboard", "--out", str(root / "td3")]) == 0
    return root


def reference(run, argv):
    """seed, obs -> the trainer's evaluation action of that seed, from the driver's own restore of the run."""
    job = train.algo_job(train.run_config(build_parser().parse_args(["train", *argv])), run)
    state, _ = driver.restore(
        run / "checkpoints", job.trainer, job.abstract(), job.steps, key_impl=jax.random.key_impl(job.seed_keys)
    )
    return lambda s, obs: job.trainer.eval_action(jax.tree.map(lambda x: x[s], state.seeds), obs, jax.random.key(0))


def observations(n=64, size=6):
    return 2.0 * jax.random.normal(jax.random.key(7), (n, size))


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_exported_policy_is_the_trainers_evaluation_action(runs, tmp_path, algo):
    run = runs / algo
    act = reference(run, TINY if algo == "sac" else ["--algo", "td3", *tiny("384")])
    obs = observations()
    summary = json.loads((run / "summary.json").read_text())
    actions = []
    for seed in (0, 1):
        meta = export(run, tmp_path / f"s{seed}.npz", seed=seed)
        policy, loaded = load_policy(tmp_path / f"s{seed}.npz")
        assert loaded == meta and meta["seed"] == seed and meta["algo"] == algo
        assert meta["actor"] == ("tanh_gaussian" if algo == "sac" else "deterministic")
        assert (meta["obs_size"], meta["action_size"], meta["hidden"]) == (6, 2, [16, 16])
        assert meta["env_step"] == summary["env_steps"] and meta["checkpoint"] == f"step_{summary['env_steps']}"
        assert meta["final_success"] == summary["final_success"][seed]
        np.testing.assert_allclose(policy(obs), act(seed, obs), atol=1e-6, rtol=0)
        actions.append(np.asarray(policy(obs)))
    assert np.abs(actions[0] - actions[1]).max() > 1e-4  # each seed's own parameters, not one seed's twice
    with np.load(tmp_path / "s0.npz") as f:
        assert all(f[k].dtype == np.float32 for k in f.files)
        heads = {"params/mean/kernel", "params/log_std/kernel"} if algo == "sac" else {"params/MLP_0/Dense_2/kernel"}
        assert heads <= set(f.files) and "params/MLP_0/Dense_0/kernel" in f.files
        assert not any("critic" in k or "opt" in k for k in f.files)
    assert (tmp_path / "s0.npz").stat().st_size < 20_000  # the actor of one seed only
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s0.json", "s0.npz", "s1.json", "s1.npz"]  # no tmp left


def test_policy_under_jit_and_vmap_and_on_batches(runs, tmp_path):
    export(runs / "sac", tmp_path / "a.npz")
    policy, meta = load_policy(tmp_path / "a.json")  # the sidecar's path works too
    obs = observations(12)
    eager = np.asarray(policy(obs))
    np.testing.assert_allclose(jax.jit(policy)(obs), eager, atol=1e-6)
    np.testing.assert_allclose(jax.vmap(policy)(obs), eager, atol=1e-6)
    np.testing.assert_allclose(jax.jit(jax.vmap(policy))(obs), eager, atol=1e-6)
    np.testing.assert_allclose(policy(obs.reshape(3, 4, 6)), eager.reshape(3, 4, 2), atol=1e-6)
    np.testing.assert_allclose(policy(obs[5]), eager[5], atol=1e-6)
    assert np.all(np.abs(eager) <= 1.0) and meta["action_low"] == [-1.0, -1.0]
    for bad in (jnp.zeros((4, 7)), jnp.zeros(()), jnp.zeros((6, 3))):
        with pytest.raises(ValueError, match="last axis must have size 6"):
            policy(bad)
    with pytest.raises(ValueError, match="last axis must have size 6"):
        jax.jit(policy)(jnp.zeros((2, 5)))


def test_best_seed_rule():
    assert best_seed([0.2, 0.7, 0.5], [False, False, False]) == 1
    assert best_seed([0.2, 0.7, 0.5], [False, True, False]) == 2  # a diverged seed is never picked
    assert best_seed([0.5, 0.5, 0.1], [False, False, False]) == 0  # ties: the first, as np.argmax


def test_variant_runs_export_only_without_a_mixer():
    from rdrl_jax import variants

    for name, algo, mixer in [
        ("demos-prefill-none-none", "sac", "none"),
        ("demos-prefill-none-ibrl", "sac", "ibrl"),
        ("demos-auxbc-bc-none", "td3", "none"),
    ]:
        got, fields = agent_config(repr([variants.make_config(name, hidden=(32, 8), algo=algo)]))
        assert (got, fields["hidden"], fields.get("mixer")) == (algo, (32, 8), mixer)
    with pytest.raises(ValueError, match="no SAC or TD3 agent config"):
        agent_config("(BCConfig(hidden=(4,)),)")


def fake_run(src, dst, success, diverged):
    """A copy of ``src``'s run.json and the parts of its latest checkpoint the exporter reads, with new finals."""
    dst.mkdir()
    shutil.copy(src / "run.json", dst / "run.json")
    ckpt = CheckpointDir(src / "checkpoints")
    tree = ckpt.restore("latest")
    k = int(tree["evals"]) - 1
    tree["success"][:, k] = success
    part = {
        "seeds": {"agent": {"actor_params": tree["seeds"]["agent"]["actor_params"]}, "diverged": np.asarray(diverged)},
        **{n: tree[n] for n in ("evals", "env_step", "success")},
    }
    CheckpointDir(dst / "checkpoints").save(int(tree["env_step"][k]), part)
    return dst


def test_default_seed_is_the_experts_best_seed(runs, tmp_path):
    summary = json.loads((runs / "sac" / "summary.json").read_text())
    assert export(runs / "sac", tmp_path / "a.npz")["seed"] == summary["buffer"]["seed"]  # save_buffer's
    best = fake_run(runs / "sac", tmp_path / "best", [0.25, 0.75], [False, False])
    assert export(best, tmp_path / "b.npz")["seed"] == 1
    assert export(best, tmp_path / "b.npz")["final_success"] == 0.75  # overwriting an export works
    one_diverged = fake_run(runs / "sac", tmp_path / "div", [0.25, 0.75], [False, True])
    meta = export(one_diverged, tmp_path / "c.npz")
    assert (meta["seed"], meta["final_success"], meta["diverged"]) == (0, 0.25, False)
    # the actions follow the chosen seed: c.npz (seed 0 of the fake run) is seed 0 of the real one
    export(runs / "sac", tmp_path / "s0.npz", seed=0)
    obs = observations()
    np.testing.assert_array_equal(load_policy(tmp_path / "c.npz")[0](obs), load_policy(tmp_path / "s0.npz")[0](obs))
    all_diverged = fake_run(runs / "sac", tmp_path / "alldiv", [0.25, 0.75], [True, True])
    with pytest.raises(ValueError, match="every seed diverged"):
        export(all_diverged, tmp_path / "d.npz")
    assert export(all_diverged, tmp_path / "d.npz", seed=1)["diverged"] is True  # asked for by number


def edited_run(runs, tmp_path, name, edit):
    dst = tmp_path / name
    dst.mkdir()
    fp = json.loads((runs / "sac" / "run.json").read_text())
    (dst / "run.json").write_text(json.dumps(edit(fp)))
    return dst


def test_bad_input_is_one_line_and_writes_nothing(runs, tmp_path, capsys):
    out = tmp_path / "out"
    sac = runs / "sac"
    no_ckpt = edited_run(runs, tmp_path, "no_ckpt", lambda fp: fp)
    mixer = edited_run(
        runs,
        tmp_path,
        "mixer",
        lambda fp: {**fp, "config": fp["config"].replace("SACConfig(", "HybridSACConfig(mixer='ibrl', ")},
    )
    stacked = edited_run(runs, tmp_path, "stacked", lambda fp: {**fp, "variants": ["a", "b"]})
    (tmp_path / "empty").mkdir()
    cases = [
        (tmp_path / "nope", out / "a.npz", None, "no such run directory"),
        (tmp_path / "empty", out / "a.npz", None, "no readable run.json"),
        (no_ckpt, out / "a.npz", None, "no checkpoint"),
        (sac, out / "a.npz", 2, r"seed 2 is not one of this run's seeds \(0 .. 1\)"),
        (sac, out / "a.npz", -1, "seed -1 is not one of"),
        (mixer, out / "a.npz", None, "mixes the actor with a prior"),
        (stacked, out / "a.npz", None, "stacks 2 entries"),
        (sac, out / "a.h5", None, "must be a .npz"),
    ]
    for run, path, seed, message in cases:
        with pytest.raises(ValueError, match=message) as e:
            export(run, path, seed=seed)
        assert "\n" not in str(e.value)
        argv = ["export-actor", "--run", str(run), "--out", str(path)] + ([] if seed is None else ["--seed", str(seed)])
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("rdrl: error: ")
    assert not out.exists()
    with pytest.raises(SystemExit) as e:  # --out is required: argparse's one line and status 2
        main(["export-actor", "--run", str(sac)])
    assert e.value.code == 2 and capsys.readouterr().err.count("\n") == 1


def test_load_refuses_a_tampered_or_missing_file(runs, tmp_path):
    export(runs / "sac", tmp_path / "a.npz")
    with pytest.raises(ValueError, match="no readable exported actor"):
        load_policy(tmp_path / "missing.npz")
    blob = bytearray((tmp_path / "a.npz").read_bytes())
    blob[-30] ^= 0xFF
    (tmp_path / "a.npz").write_bytes(bytes(blob))
    with pytest.raises(ValueError, match="sha256 differs"):
        load_policy(tmp_path / "a.npz")


def test_cli_writes_the_file(runs, tmp_path, capsys):
    assert (
        main(["export-actor", "--run", str(runs / "td3"), "--out", str(tmp_path / "x" / "td3.npz"), "--seed", "1"]) == 0
    )
    assert "wrote seed 1" in capsys.readouterr().out
    meta = json.loads((tmp_path / "x" / "td3.json").read_text())
    assert meta["seed"] == 1 and meta["algo"] == "td3" and meta["task"] == "PointReach"
    assert load_policy(tmp_path / "x" / "td3.npz")[1] == meta
