"""``rdrl demos --motion-planning``: the committed planner demonstrations and the command's paths.

CI has no ManiSkill, so the demonstrations were generated once (``demos/PickCube-panda-mp200.h5``; the exact
command, seeds and versions are in its sidecar) and are read here: format, shapes, success, the sidecar's
checksum, loading as ``--demos``, and an open-loop MJX replay of a few episodes from their recorded ManiSkill
initial states. The CLI's own paths run against a stand-in for ManiSkill's interpreter (a script that exits with
an error, or writes the worker's raw file). The one test that runs ManiSkill itself is marked ``maniskill`` and
skips without its interpreter.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import stat
import sys
import textwrap

import numpy as np
import pytest

from experiments import demos as demos_cmd
from experiments.cli import main
from rdrl_jax import data

REPO = pathlib.Path(__file__).resolve().parents[1]
FILE = REPO / "demos" / "PickCube-panda-mp200.h5"
OBS, ACT, DOF = 42, 8, 9  # PickCube-panda: observation, action, joints
REPLAYED = 6  # episodes replayed in MJX (spread over the file)


@pytest.fixture(scope="module")
def mp():
    return data.read_h5(FILE, obs_size=OBS, action_size=ACT)


def test_file_holds_200_successful_pd_joint_vel_episodes(mp):
    info = mp.env_info
    assert mp.num_episodes >= 200
    assert info["env_id"] == "PickCube-v1"
    assert info["env_kwargs"] == {
        "obs_mode": "state",
        "control_mode": "pd_joint_vel",
        "sim_backend": "cpu",
        "robot_uids": "panda",
        "reward_mode": "normalized_dense",
        "render_mode": None,
    }
    assert all(ep["control_mode"] == "pd_joint_vel" and ep["success"] for ep in mp.episodes)
    assert all(bool(s[-1]) for s in mp.success)
    assert mp.lengths.max() <= 50  # fits rdrl train's 50-step episodes
    seeds = [ep["episode_seed"] for ep in mp.episodes]
    assert len(set(seeds)) == len(seeds) and seeds == sorted(seeds)
    for i in range(mp.num_episodes):
        t = len(mp.actions[i])
        assert mp.obs[i].shape == (t + 1, OBS) and mp.actions[i].shape == (t, ACT)
        assert np.abs(mp.actions[i]).max() <= 1.0 + 1e-6  # normalized joint velocities and gripper
        r = mp.rewards[i]
        assert r.min() >= 0.0 and r.max() <= 1.0 + 1e-6  # normalized dense; exactly 1 on success steps
        assert np.allclose(r[mp.success[i]], 1.0)
        es = mp.env_states[i]
        assert es["articulations"]["panda"].shape == (t + 1, 13 + 2 * DOF)
        assert es["actors"]["cube"].shape == (t + 1, 13) and es["actors"]["goal_site"].shape == (t + 1, 13)
        # the state dict and the observation agree (obs starts with the joint positions)
        assert np.allclose(es["articulations"]["panda"][:, 13 : 13 + DOF], mp.obs[i][:, :DOF], atol=1e-6)


def test_sidecar_records_how_to_regenerate_the_file(mp):
    gen = mp.env_info["generation"]
    assert gen["command"].startswith("rdrl demos --motion-planning --task PickCube --robot panda --episodes 200 ")
    assert gen["versions"]["mani_skill"] == "3.0.1" and gen["versions"]["mplib"] == "0.1.1"
    assert gen["versions"]["numpy"].startswith("1.")
    assert gen["status_counts"]["ok"] == mp.num_episodes == gen["episodes_kept"]
    assert sum(gen["status_counts"].values()) == gen["seeds_tried"]
    with open(FILE, "rb") as f:
        assert hashlib.sha256(f.read()).hexdigest() == gen["h5_sha256"]


def test_file_loads_as_training_demos(mp):
    buf, info = data.load_dataset(FILE, obs_size=OBS, action_size=ACT, gamma=0.8, episode_length=50)
    assert info["episodes"] == mp.num_episodes and info["transitions"] == mp.num_transitions
    assert int(buf.count) == mp.num_episodes


def replay_in_mjx(traj, idx):
    """Open-loop replay of episodes ``idx`` from their recorded ManiSkill initial states (one jitted single-env
    step; XLA:CPU runs that fast, unlike the vmapped step). Returns (obs error at t=0, success per step).
    Compiling the MJX step is most of the time; the persistent cache the pipeline tests share keeps it for reruns."""
    import jax

    import envs
    from envs.maniskill import state_from_maniskill
    from tests.pipeline_helpers import enable_compile_cache

    enable_compile_cache()

    env = envs.make("PickCube", "panda")
    init = jax.jit(lambda sd: state_from_maniskill(env, sd))
    step = jax.jit(env.step)
    err0, success = 0.0, []
    for i in idx:
        s = init(jax.tree.map(lambda x: x[0], traj.env_states[i]))
        err0 = max(err0, float(np.abs(np.asarray(s.obs) - traj.obs[i][0]).max()))
        flags = []
        for a in traj.actions[i]:
            s = step(s, a)
            flags.append(float(s.info["success"]) > 0.5)
        success.append(np.array(flags))
    return err0, success


def test_episodes_replay_to_success_in_mjx(mp, record_property):
    """The parity check's demo replay (envs/validation/parity.py) on the committed file, with its 80 % gate."""
    idx = np.linspace(0, mp.num_episodes - 1, REPLAYED).round().astype(int).tolist()
    err0, success = replay_in_mjx(mp, idx)
    reached = {i: bool(s.any()) for i, s in zip(idx, success)}
    record_property("mjx_replay_success", reached)
    assert err0 < 1e-4  # the recorded initial state gives ManiSkill's first observation
    assert sum(reached.values()) >= 0.8 * len(idx), f"episodes that never succeed in MJX: {reached}"


# --- the command's bad inputs and its worker protocol, without ManiSkill ------------------------------------


def run_cli(argv, capsys):
    rc = main(["demos", *argv])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err[-1] if err else ""


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--from", "x.h5", "--motion-planning", "--task", "PickCube", "--episodes", "3"], "mutually exclusive"),
        ([], "pass --from"),
        (["--motion-planning", "--task", "PickCube", "--episodes", "0"], "--episodes must be a positive integer"),
        (["--motion-planning", "--task", "PickCube", "--episodes", "-2"], "--episodes must be a positive integer"),
        (["--motion-planning", "--task", "PickCube"], "needs --episodes"),
        (["--motion-planning", "--episodes", "3"], "needs --task"),
        (["--motion-planning", "--task", "PickCube", "--episodes", "3", "--top", "10"], "do not apply"),
        (["--motion-planning", "--task", "PickCube", "--episodes", "3", "--max-tries", "2"], "at least --episodes"),
        (["--motion-planning", "--task", "PickCube", "--episodes", "3", "--planner-acc", "0"], "must be positive"),
        (["--from", "x.h5", "--episodes", "3"], "only with --motion-planning"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(argv, message, tmp_path, capsys):
    out = tmp_path / "d.h5"
    rc, line = run_cli([*argv, "--out", str(out), "--maniskill-python", sys.executable], capsys)
    assert rc == 2 and message in line, line
    assert not list(tmp_path.iterdir())


def test_missing_maniskill_interpreter_says_how_to_make_one(tmp_path, capsys, monkeypatch):
    out = tmp_path / "d.h5"
    base = ["--motion-planning", "--task", "PickCube", "--episodes", "3", "--out", str(out)]
    rc, line = run_cli([*base, "--maniskill-python", str(tmp_path / "no-python")], capsys)
    assert rc == 2 and "--maniskill-python" in line and "install-maniskill-cpu.sh" in line
    monkeypatch.setenv("RDRL_MANISKILL_PYTHON", str(tmp_path / "nope"))
    rc, line = run_cli(base, capsys)
    assert rc == 2 and "$RDRL_MANISKILL_PYTHON" in line and "install-maniskill-cpu.sh" in line
    assert not out.exists()


FAKE_WORKER = """
import json, sys
import numpy as np
args = sys.argv[2:]  # argv[1] is the real worker's path
out, episodes = args[args.index("--out") + 1], int(args[args.index("--episodes") + 1])
rng = np.random.default_rng(0)
T, kept = [3, 5], min(episodes, 2)
cat = lambda parts: np.concatenate(parts[:kept])
raw = {"T": np.array(T[:kept], np.int32), "seed": np.array([0, 2][:kept]), "planner_T": np.array(T[:kept], np.int32),
       "obs": cat([rng.normal(size=(t + 1, 42)).astype(np.float32) for t in T]),
       "actions": cat([rng.uniform(-1, 1, (t, 8)).astype(np.float32) for t in T]),
       "rewards": cat([np.linspace(0.1, 1, t, dtype=np.float32) for t in T]),
       "terminated": cat([np.arange(t) == t - 1 for t in T]), "truncated": cat([np.zeros(t, bool) for t in T]),
       "success": cat([np.arange(t) == t - 1 for t in T]),
       "state__actors__cube": cat([np.zeros((t + 1, 13), np.float32) for t in T]),
       "state__articulations__panda": cat([np.zeros((t + 1, 31), np.float32) for t in T]),
       "tried_seed": np.array([0, 1, 2]), "tried_status": np.array(["ok", "too_long", "ok"]),
       "tried_planner_T": np.array([3, 70, 5], np.int32)}
meta = {"env_id": "PickCube-v1", "env_kwargs": {"control_mode": "pd_joint_vel"}, "max_episode_steps": 1000,
        "obs_dim": 42, "action_dim": 8, "planner": "fake", "planner_joint_vel_limit": 0.9,
        "planner_joint_acc_limit": 2.0, "kept": kept, "tried": 3, "wall_s": 1.0, "versions": {"mani_skill": "fake"}}
np.savez(out, meta=np.array(json.dumps(meta)), **raw)
"""


def fake_python(tmp_path, body: str) -> str:
    """A stand-in for ManiSkill's interpreter: a shell script the command runs as ``PY plan_demos.py ARGS``."""
    path = tmp_path / "fake-python"
    path.write_text("#!/bin/sh\n" + body + "\n")
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return str(path)


def test_worker_output_becomes_a_checked_h5_with_its_checksum(tmp_path, capsys):
    worker = tmp_path / "worker.py"
    worker.write_text(textwrap.dedent(FAKE_WORKER))
    py = fake_python(tmp_path, f'exec "{sys.executable}" "{worker}" "$@"')
    out = tmp_path / "sub" / "mp.h5"
    argv = [
        "--motion-planning",
        "--task",
        "PickCube",
        "--episodes",
        "2",
        "--seed",
        "0",
        "--maniskill-python",
        py,
        "--out",
        str(out),
    ]
    assert main(["demos", *argv]) == 0
    traj = data.read_h5(out, obs_size=OBS, action_size=ACT)
    assert traj.lengths.tolist() == [3, 5] and [ep["episode_seed"] for ep in traj.episodes] == [0, 2]
    assert traj.env_states[1]["articulations"]["panda"].shape == (6, 31)
    gen = traj.env_info["generation"]
    assert gen["command"] == demos_cmd.mp_command(
        {**demos_cmd.MP_DEFAULTS, "task": "PickCube", "episodes": 2, "max_tries": 30}, out
    )
    assert gen["seeds_not_kept"] == {"too_long": [1]} and gen["status_counts"] == {"ok": 2, "too_long": 1}
    assert hashlib.sha256(out.read_bytes()).hexdigest() == gen["h5_sha256"]
    assert sorted(p.name for p in out.parent.iterdir()) == ["mp.h5", "mp.json"]  # no staging left behind
    # too few successes: one line, nothing written
    out2 = tmp_path / "mp3.h5"
    rc, line = run_cli([*argv[:-1], str(out2), "--episodes", "3"], capsys)
    assert rc == 2 and "only 2 of 3 episodes" in line and not out2.exists()


@pytest.mark.parametrize(
    "body, message",
    [
        ("exit 3", "cannot import ManiSkill"),
        ("exit 1", "failed with exit status 1"),
        ("ulimit -c 0; kill -11 $$", "killed by signal 11"),
    ],
)
def test_worker_failures_are_one_line_and_write_nothing(body, message, tmp_path, capsys):
    out = tmp_path / "mp.h5"
    rc, line = run_cli(
        [
            "--motion-planning",
            "--task",
            "PickCube",
            "--episodes",
            "1",
            "--out",
            str(out),
            "--maniskill-python",
            fake_python(tmp_path, body),
        ],
        capsys,
    )
    assert rc == 2 and message in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fake-python"]


# --- with ManiSkill: the command reproduces the committed file's episodes ----------------------------------


def maniskill_python_or_skip() -> str:
    try:
        return demos_cmd.maniskill_python(None)
    except demos_cmd.CliError:
        pytest.skip("no ManiSkill interpreter (.venv-ms or $RDRL_MANISKILL_PYTHON); see generate_reference.py")


@pytest.mark.maniskill
def test_planner_reproduces_the_committed_episode(mp, tmp_path):
    """One reset seed planned again gives the committed episode bit for bit (fresh envs, deterministic planner)."""
    py = maniskill_python_or_skip()
    ep = mp.episodes[0]
    out = tmp_path / "one.h5"
    assert (
        main(
            [
                "demos",
                "--motion-planning",
                "--task",
                "PickCube",
                "--episodes",
                "1",
                "--seed",
                str(ep["episode_seed"]),
                "--max-tries",
                "1",
                "--maniskill-python",
                py,
                "--out",
                str(out),
            ]
        )
        == 0
    )
    again = data.read_h5(out)
    assert np.array_equal(again.actions[0], mp.actions[0]) and np.array_equal(again.obs[0], mp.obs[0])
    assert os.path.getsize(out) > 0
