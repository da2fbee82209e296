"""``python -m envs.validation.sim_to_sim``: an actor's policy closed loop in ManiSkill and in MJX from the same states.

Without ManiSkill (CI): the numpy forward pass the ManiSkill worker acts with equals the JAX policy, the paired
interval and the gate, the cube-to-goal distances and the command's one-line errors. With ManiSkill's interpreter
(``.venv-ms`` or ``$RDRL_MANISKILL_PYTHON``; skipped otherwise) the command itself runs on three episodes.
"""

from __future__ import annotations

import hashlib
import io
import json
import os

import flax.traverse_util
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.validation import actor_numpy
from envs.validation import sim_to_sim as s2s
from envs.validation import sim_to_sim_stats as S
from rdrl_jax import actor_export
from tests.pipeline_helpers import enable_compile_cache

OBS, ACT = 35, 8  # PushCube-panda


def make_actor(
    path, algo="sac", hidden=(32, 32), obs_size=OBS, seed=0, scale=1.0, activation="mish", layer_norm=True, **extra
):
    """An actor file in rdrl_jax.actor_export's format from a freshly initialised network (no training run);
    ``scale`` multiplies the kernels (the init's std 0.02 gives actions ~0: a scaled one moves the arm)."""
    meta = {
        "format": actor_export.FORMAT,
        "task": "PushCube",
        "robot": "panda",
        "algo": algo,
        "actor": actor_export.ACTORS[algo],
        "obs_size": obs_size,
        "action_size": ACT,
        "action_low": [-1.0] * ACT,
        "action_high": [1.0] * ACT,
        "hidden": list(hidden),
        "activation": activation,
        "layer_norm": layer_norm,
        "compute_dtype": "float32",
        **extra,
    }
    net = actor_export.build_agent({**meta, "compute_dtype": "float32"}).nets.actor
    params = net.init(jax.random.PRNGKey(seed), jnp.zeros((1, obs_size)))
    params = jax.tree_util.tree_map_with_path(
        lambda p, x: x * scale if "kernel" in jax.tree_util.keystr(p) else x, params
    )
    buf = io.BytesIO()
    np.savez(buf, **{"/".join(k): np.asarray(v) for k, v in flax.traverse_util.flatten_dict(params).items()})
    path.write_bytes(buf.getvalue())
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    actor_numpy.sidecar_path(path).write_text(json.dumps(meta))
    return meta


@pytest.mark.parametrize(
    "algo, hidden, activation, layer_norm",
    [
        ("sac", (64, 64, 64), "mish", True),
        ("sac", (32, 16), "relu", False),
        ("td3", (32, 32), "silu", True),
    ],
    ids=["sac", "sac-relu-no-layernorm", "td3-silu"],
)
def test_numpy_forward_pass_equals_the_jax_policy(tmp_path, algo, hidden, activation, layer_norm):
    make_actor(tmp_path / "a.npz", algo, hidden, activation=activation, layer_norm=layer_norm, scale=20.0)
    obs = np.random.default_rng(1).normal(size=(64, OBS)).astype(np.float32)
    policy, _ = s2s.load_jax_policy(tmp_path / "a.npz")  # what the MJX side acts with
    want = np.asarray(jax.jit(jax.vmap(policy))(obs))
    got = actor_numpy.load(tmp_path / "a.npz")(obs)
    assert got.shape == (64, ACT) and got.dtype == np.float32
    assert np.abs(want).max() > 0.5  # large weights: actions spread over (-1, 1), not trivially ~0
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(actor_numpy.load(tmp_path / "a.npz")(obs[0]), want[0], atol=1e-5)  # unbatched


def test_numpy_forward_pass_scales_to_the_sidecars_action_box(tmp_path):
    make_actor(tmp_path / "a.npz", scale=20.0)
    obs = np.random.default_rng(2).normal(size=(8, OBS)).astype(np.float32)
    unit = actor_numpy.load(tmp_path / "a.npz")(obs)
    make_actor(tmp_path / "a.npz", scale=20.0, action_low=[0.0] * ACT, action_high=[2.0] * ACT)
    np.testing.assert_allclose(actor_numpy.load(tmp_path / "a.npz")(obs), unit + 1.0, atol=1e-6)
    policy, _ = s2s.load_jax_policy(tmp_path / "a.npz")
    np.testing.assert_allclose(np.asarray(jax.vmap(policy)(obs)), unit + 1.0, atol=1e-5)


def test_numpy_actor_refuses_what_it_cannot_compute(tmp_path):
    make_actor(tmp_path / "a.npz", compute_dtype="bfloat16")
    with pytest.raises(ValueError, match="bfloat16"):
        actor_numpy.load(tmp_path / "a.npz")
    make_actor(tmp_path / "b.npz", obs_size=42)
    side = json.loads(actor_numpy.sidecar_path(tmp_path / "b.npz").read_text())
    actor_numpy.sidecar_path(tmp_path / "b.npz").write_text(json.dumps({**side, "obs_size": OBS}))
    with pytest.raises(ValueError, match="obs_size=35 but its parameters give 42"):
        actor_numpy.load(tmp_path / "b.npz")
    actor_numpy.sidecar_path(tmp_path / "b.npz").write_text(json.dumps({**side, "actor": "deterministic"}))
    with pytest.raises(ValueError, match="names a deterministic actor"):
        actor_numpy.load(tmp_path / "b.npz")


def test_paired_difference_by_hand():
    ms, mjx = [1, 1, 0, 0], [1, 0, 0, 0]  # one episode of four succeeds in ManiSkill only
    d = S.paired_difference(ms, mjx)
    se = np.std([0, 100, 0, 0], ddof=1) / 2  # 25
    assert d["points"] == pytest.approx(25.0) and d["se_points"] == pytest.approx(se)
    assert d["normal_90"] == pytest.approx([25 - S.Z90 * se, 25 + S.Z90 * se])
    lo, hi = d["bootstrap_90"]
    assert 0.0 <= lo <= 25.0 <= hi <= 100.0 and d["episodes_disagreeing"] == 1
    assert S.gate(d) == {"rule": S.gate(d)["rule"], "middle_points": pytest.approx(25.0), "passes": False}
    same = S.paired_difference(ms, ms)
    assert same["points"] == 0.0 and same["normal_90"] == [0.0, 0.0] and same["bootstrap_90"] == [0.0, 0.0]
    assert S.gate(same)["passes"]
    with pytest.raises(ValueError, match="equal non-empty"):
        S.paired_difference([1, 0], [1])


def test_paired_interval_is_narrower_than_unpaired_and_covers_the_truth():
    rng = np.random.default_rng(0)
    base = rng.random(400) < 0.8
    flip = rng.random(400) < 0.05  # the simulators disagree on 5 % of the states
    other = base ^ flip
    d = S.paired_difference(base, other)
    unpaired_se = 100 * np.sqrt((base.var() + other.var()) / 400)
    assert d["se_points"] < 0.6 * unpaired_se
    assert d["normal_90"][0] <= d["points"] <= d["normal_90"][1]
    assert abs(np.mean(d["bootstrap_90"]) - d["points"]) < 1.0


def test_summary_and_cube_to_goal():
    success = np.array([[0, 1, 0], [0, 1, 1], [0, 0, 0]], bool)
    s = S.summary(success, np.ones((3, 3)), [0.1, 0.2, 0.3])
    assert s == {
        "success_at_end": pytest.approx(1 / 3),
        "success_once": pytest.approx(2 / 3),
        "mean_return": 3.0,
        "mean_final_cube_to_goal_m": pytest.approx(0.2),
    }
    pose = lambda *p: np.array([*p, 1, 0, 0, 0] + [0] * 6, np.float32)  # noqa: E731
    assert S.cube_to_goal("PushCube", {"cube": pose(0.3, 0.4, 0.5), "goal_region": pose(0, 0, 0)}) == pytest.approx(
        0.5
    )  # xy only
    assert S.cube_to_goal("StackCube", {"cubeA": pose(0, 0, 0.06), "cubeB": pose(0, 0, 0.02)}) == pytest.approx(0)


def run_cli(argv, capsys):
    rc = s2s.main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, (err[-1] if err else "")


def test_bad_input_gives_one_clear_line(tmp_path, capsys, monkeypatch):
    base = ["--task", "PushCube", "--episodes", "2", "--out", str(tmp_path / "r.json")]
    rc, line = run_cli([*base, "--actor", str(tmp_path / "none.npz")], capsys)
    assert rc == 2 and line == f"sim_to_sim: error: --actor {tmp_path / 'none.npz'}: no such file"
    make_actor(tmp_path / "pick.npz", obs_size=42)
    rc, line = run_cli([*base, "--actor", str(tmp_path / "pick.npz")], capsys)
    assert rc == 2 and "takes 42 observations but PushCube-panda has 35" in line
    make_actor(tmp_path / "push.npz")
    monkeypatch.setenv("RDRL_MANISKILL_PYTHON", str(tmp_path / "nope"))
    rc, line = run_cli([*base, "--actor", str(tmp_path / "push.npz")], capsys)
    assert rc == 2 and "$RDRL_MANISKILL_PYTHON" in line and "install-maniskill-cpu.sh" in line
    make_actor(tmp_path / "other.npz", task="PickCube")
    rc, line = run_cli([*base, "--actor", str(tmp_path / "other.npz")], capsys)
    assert rc == 2 and line.endswith("was trained on task 'PickCube', not 'PushCube'")
    side = tmp_path / "push.json"
    side.write_text(side.read_text().replace('"npz_sha256": "', '"npz_sha256": "0'))  # not the npz's
    rc, line = run_cli([*base, "--actor", str(tmp_path / "push.npz")], capsys)
    assert rc == 2 and "sha256 differs" in line
    rc, line = run_cli([*base, "--actor", str(tmp_path / "push.npz"), "--episodes", "0"], capsys)
    assert rc == 2 and line == "sim_to_sim: error: --episodes must be at least 1, got 0"
    assert not (tmp_path / "r.json").exists()


# --- with ManiSkill: the command on three episodes -----------------------------------------------------------


def maniskill_python_or_skip() -> str:
    try:
        return s2s.maniskill_python(None)
    except s2s.Error:
        pytest.skip(f"no ManiSkill interpreter (.venv-ms or $RDRL_MANISKILL_PYTHON); build it: {s2s.MS_VENV_HELP}")


@pytest.mark.maniskill
def test_command_runs_both_simulators_from_the_same_states(tmp_path, capsys):
    py = maniskill_python_or_skip()
    enable_compile_cache()  # the batched MJX step takes XLA:CPU a minute or two to compile
    make_actor(tmp_path / "a.npz", scale=20.0)  # moves the arm
    out = tmp_path / "r.json"
    argv = [
        "--task",
        "PushCube",
        "--robot",
        "panda",
        "--actor",
        str(tmp_path / "a.npz"),
        "--episodes",
        "3",
        "--batch",
        "3",
        "--maniskill-python",
        py,
        "--out",
        str(out),
    ]
    assert s2s.main(argv) == 0
    r = json.loads(out.read_text())
    assert r["seeds"]["all"] == [s2s.SEED_BASE, s2s.SEED_BASE + 1, s2s.SEED_BASE + 2]
    assert r["checks"]["initial_obs_max_abs_diff"] < 1e-5  # MJX starts where ManiSkill's reset put it
    assert r["checks"]["jax_policy_vs_numpy_actions_max_abs"] < 1e-5  # ManiSkill acted with the same policy
    for sim in ("maniskill", "mjx"):
        s = r[sim]
        assert 0 <= s["success_at_end"] <= s["success_once"] <= 1
        assert 0 < s["mean_return"] <= r["steps"] and 0 <= s["mean_final_cube_to_goal_m"] < 0.5
    d, pe = r["success_at_end_difference"], r["per_episode"]
    want = 100 * (np.mean(pe["maniskill_success_end"]) - np.mean(pe["mjx_success_end"]))
    assert d["points"] == pytest.approx(want)
    assert r["maniskill"]["success_at_end"] == pytest.approx(np.mean(pe["maniskill_success_end"]))
    assert r["gate"]["passes"] == (abs(d["points"]) <= S.GATE_POINTS)
    assert r["maniskill_env"]["control_mode"] == "pd_joint_vel" and r["maniskill_env"]["max_episode_steps"] == 50
    assert r["host"]["maniskill_side"]["mani_skill"] == "3.0.1" and "--episodes 3" in r["command"]
    assert os.path.exists(out) and "gate" in capsys.readouterr().out
