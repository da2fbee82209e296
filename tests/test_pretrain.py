"""Pretraining on PointReach expert demos (seeds vmapped), best/final selection, the CLI and its bad input."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import pretrain as cli
from rdrl_jax import data
from rdrl_jax import pretrain as P
from rdrl_jax.agents.offline import make_offline_agent
from rdrl_jax.agents.sac import SAC, SACConfig
from rdrl_jax.agents.td3 import TD3, TD3Config

TINY = {"hidden": (16, 16), "batch_size": 32}


def expert_dataset(n=8, T=50, seed=0) -> data.Trajectories:
    """The scripted PointReach expert a = clip((goal - pos) / (dt v_max), -1, 1), as Trajectories."""
    env = envs.make("PointReach")

    @jax.jit
    def roll(key):
        st = jax.vmap(env.reset)(jax.random.split(key, n))

        def step(st, _):
            a = jnp.clip(st.obs[:, 4:6] / (env.dt * env.v_max), -1.0, 1.0)
            nst = jax.vmap(env.step)(st, a)
            return nst, (st.obs, a, nst.reward, nst.info["success"])

        st, (o, a, r, s) = jax.lax.scan(step, st, None, length=T)
        return (
            jnp.concatenate([o.swapaxes(0, 1), st.obs[:, None]], 1),
            a.swapaxes(0, 1),
            r.swapaxes(0, 1),
            s.swapaxes(0, 1),
        )

    obs, act, rew, succ = (np.asarray(x) for x in roll(jax.random.key(seed)))
    return data.Trajectories.from_padded(obs, act, rew, success=succ, env_info={"env_id": "PointReach"})


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("demos") / "trajectory.h5"
    traj = expert_dataset()
    assert data.counts(traj)["success_at_end"] == 1.0  # the scripted expert solves the task
    data.write_h5(path, traj)
    return path


def test_pretrain_mcq_selects_final_and_curves(demo_file):
    env = envs.make("PointReach")
    buf, _ = data.load_dataset(demo_file, obs_size=6, action_size=2, gamma=0.8)
    res = P.pretrain(
        "mcq", env, buf, jax.random.split(jax.random.key(0), 2), 20, eval_every=10, eval_envs=2, eval_steps=10, **TINY
    )
    assert res.eval_return.shape == (2, 3) and list(np.asarray(res.eval_step)) == [0, 10, 20]
    assert np.all(np.asarray(res.selected_step) == 20)
    assert P.SELECT_FINAL == ("mcq",)
    pairs = zip(jax.tree.leaves(res.selected), jax.tree.leaves(res.final), strict=True)
    assert all(bool(jnp.array_equal(a, b)) for a, b in pairs)
    assert int(res.final.steps[0]) == 20 and not np.any(np.asarray(res.diverged))
    # the two seeds are different runs
    k = res.final.critic_params["params"]["VmapCritic_0"]["MLP_0"]["Dense_0"]["kernel"]
    assert not jnp.allclose(k[0], k[1])


def test_cli_bc_pretrains_selects_best_and_finetunes(demo_file, tmp_path, capsys):
    out = tmp_path / "bc"
    rc = cli.main(
        [
            "--method",
            "bc",
            "--task",
            "PointReach",
            "--dataset",
            str(demo_file),
            "--seeds",
            "2",
            "--steps",
            "300",
            "--eval-every",
            "100",
            "--eval-envs",
            "4",
            "--hidden",
            "32",
            "32",
            "--batch-size",
            "64",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    assert sorted(os.listdir(out)) == ["final", "meta.json", "selected"]
    tree, meta = P.load_pretrained(out)
    assert meta["method"] == "bc" and meta["selection"] == "best_eval_return"
    rets = np.asarray(meta["eval_return"])
    assert rets.shape == (2, 4)
    np.testing.assert_allclose(meta["selected_return"], rets.max(1), rtol=1e-6)
    # BC on expert demos learns the task: far better than the untrained policy
    assert np.all(rets.max(1) > rets[:, 0] + 20.0), rets
    # bc reads the reference's BC_DET dataset by default: the file's top 15 % by return (reference difference 2)
    rets = data.read_h5(demo_file).returns()
    assert meta["filter"] == "top15" and meta["dataset_counts"]["file_episodes"] == 8
    assert meta["dataset_counts"]["episodes"] == int((rets >= 0.85 * rets.max()).sum())
    # BC_DET's actor into a fresh online TD3 actor (the same deterministic architecture), 2 seeds
    td3 = TD3.build(TD3Config(hidden=(32, 32)), 6, 2, -jnp.ones(2), jnp.ones(2))
    states = P.finetune_state(td3, jax.random.split(jax.random.key(1), 2), tree, load_critics=False)
    obs = jnp.asarray(expert_dataset(n=2, T=5, seed=3).obs[0])
    a_td3 = jax.jit(jax.vmap(lambda p: td3.eval_policy(p, obs, None)))(states.actor_params)
    bc = make_offline_agent("bc", 6, 2, -jnp.ones(2), jnp.ones(2), hidden=(32, 32))
    a_bc = jax.jit(jax.vmap(lambda p: bc.eval_policy(p, obs, None)))(tree["actor_params"])
    np.testing.assert_allclose(a_td3, a_bc, rtol=1e-5, atol=1e-6)  # TD3's actor is the BC actor
    # SAC's tanh-Gaussian actor (backbone + mean / log-std heads, the reference's shape) has no place for it
    sac = SAC.build(SACConfig(hidden=(32, 32)), 6, 2, -jnp.ones(2), jnp.ones(2))
    with pytest.raises(ValueError, match="not this agent.s actor architecture .no params/(mean|log_std)/"):
        P.finetune_state(sac, jax.random.split(jax.random.key(1), 2), tree, load_critics=False)
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--method", "dqn"], "invalid choice: 'dqn'"),
        (["--task", "Nope"], "unknown task 'Nope'; valid tasks: PickCube, PushCube, StackCube, PointReach"),
        (["--seeds", "0"], "--seeds must be a positive integer"),
        (["--filter", "best"], "valid: all, topX"),
        (["--dataset", "MISSING"], "file not found"),
    ],
)
def test_cli_bad_input_one_line_exit_2_nothing_written(argv, needle, demo_file, tmp_path, capsys):
    out = tmp_path / "out"
    args = {"--method": "bc", "--task": "PointReach", "--dataset": str(demo_file), "--out": str(out)}
    for k, v in zip(argv[::2], argv[1::2]):
        args[k] = str(tmp_path / "missing.h5") if v == "MISSING" else v
    flat = [x for kv in args.items() for x in kv]
    try:
        rc = cli.main(flat)
    except SystemExit as e:
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and needle in err, err
    if "--method" in argv:  # the valid choices are named (argparse quotes them differently across versions)
        assert all(m in err for m in ("bc_gauss", "cql_h", "cql_rho", "calql", "mcq")), err
    assert not out.exists()


def test_cli_bad_dataset_obs_size(tmp_path, capsys):
    traj = expert_dataset(n=2, T=5)
    traj.obs = [o[:, :5] for o in traj.obs]
    path = tmp_path / "wrong.h5"
    data.write_h5(path, traj)
    rc = cli.main(["--method", "cql_h", "--task", "PointReach", "--dataset", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "observation size 5, but the env's is 6" in err
    assert str(path) in err and not (tmp_path / "o").exists()
