"""``python -m envs.validation.sim_to_sim``: does a policy learned on the MJX port keep its success in ManiSkill?

    python -m envs.validation.sim_to_sim --task PushCube --robot panda --actor ACTOR.npz --episodes 200 \\
        --out results/sim_to_sim/PushCube-panda.json

The deterministic policy (tanh of the mean, scaled to the action box) of an exported actor (``ACTOR.npz`` +
``ACTOR.json``, ``rdrl_jax.actor_export``) runs closed loop for the training episode length (50 steps) in

- ManiSkill 3.0.1 on the CPU (``pd_joint_vel``, ``obs_mode="state"``, normalized dense reward), in its own
  interpreter (``--maniskill-python``, else ``$RDRL_MANISKILL_PYTHON``, else ``.venv-ms/bin/python``) by the worker
  ``sim_to_sim_worker.py``, with the policy in numpy (``actor_numpy.py``: that venv has no jax), one fresh env
  per reset seed;
- MJX, from the same initial states: each episode's ManiSkill state dict right after ``reset(seed)`` becomes an
  MJX state with ``envs.maniskill.state_from_maniskill`` (the mapping the identical-state parity and the demo
  replays use), with the JAX policy.

Reset seeds are ``--seed``, ``--seed`` + 1, ...; the default base :data:`SEED_BASE` lies far above every seed
the fixtures, held-out sets and committed demos use (0-1,020 and 3,000-37,026), so no tuning saw these states.
The report (``--out``, JSON) has each simulator's success at the end and at any step, mean return and mean final
cube-to-goal distance, the paired difference in success at the end with 90 % intervals and the gate's verdict
(``sim_to_sim_stats``), two checks that both sides run the same thing (initial observations; the JAX policy on
ManiSkill's observations against the numpy actions it took), how far the two closed loops' joint positions drift
apart, the seeds, the command and the host (a push is chaotic: XLA:CPU rounds differently on AVX2 and AVX-512
hosts, ``host.py``, so MJX's per-episode outcomes may change between machines while the rates should not).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import pathlib
import shlex
import subprocess
import sys
import tempfile
import time

import numpy as np

from envs.validation import actor_numpy
from envs.validation import sim_to_sim_stats as S

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parents[1]
WORKER = HERE / "sim_to_sim_worker.py"
# fresh: fixtures 1-202, demos 0-1,020, held-out sets 3,000-37,026 (set_names.py, lab/validation/sets.py)
SEED_BASE = 100_000
USED_SEEDS_BELOW = 40_000
MS_VENV_HELP = (
    "python3 -m venv .venv-ms && WITH_MPLIB_NUMPY1=1 bash ../shared/tools/install-maniskill-cpu.sh .venv-ms/bin/python"
)


class Error(Exception):
    """Bad input or a failed worker: main() prints it as one line and exits 2."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser("python -m envs.validation.sim_to_sim", description=__doc__.split("\n")[0])
    p.add_argument("--task", required=True, choices=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--robot", default="panda", choices=["panda", "xarm6"])
    p.add_argument("--actor", required=True, help="an exported actor .npz (its .json sidecar next to it)")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=SEED_BASE, help=f"first reset seed (default {SEED_BASE})")
    p.add_argument("--steps", type=int, default=50, help="episode length (default 50, the one training uses)")
    p.add_argument("--out", required=True, help="the report (.json)")
    p.add_argument("--batch", type=int, default=25, help="MJX episodes stepped together (default 25)")
    p.add_argument(
        "--physics",
        default="",
        help="MJX PhysicsOptions overrides for a what-if, e.g. iterations=20 "
        "(default: none, the robot's own settings; the report records them)",
    )
    p.add_argument(
        "--maniskill-python",
        default=None,
        help="ManiSkill's interpreter (default $RDRL_MANISKILL_PYTHON, else .venv-ms/bin/python)",
    )
    return p


def maniskill_python(flag) -> str:
    origin, path = (
        ("--maniskill-python", flag)
        if flag
        else ("$RDRL_MANISKILL_PYTHON", os.environ["RDRL_MANISKILL_PYTHON"])
        if os.environ.get("RDRL_MANISKILL_PYTHON")
        else ("the default", str(REPO / ".venv-ms/bin/python"))
    )
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise Error(
            f"ManiSkill runs in its own Python, and {origin} {path} is not an executable: build it in "
            f"{REPO} with `{MS_VENV_HELP}`, or pass --maniskill-python PATH"
        )
    return path


def load_jax_policy(path):
    """``(policy, meta)`` of an exported actor: ``policy(obs [obs_size]) -> action``, jittable (the MJX side)."""
    from rdrl_jax.actor_export import load_policy

    try:
        return load_policy(str(path))
    except ValueError as e:
        raise Error(f"--actor {path}: {e}") from None


def check_inputs(a, env) -> dict:
    """The actor's sidecar after the checks that need no simulator (each failure one clear line)."""
    actor = pathlib.Path(a.actor)
    if not actor.is_file():
        raise Error(f"--actor {actor}: no such file")
    if not actor_numpy.sidecar_path(actor).is_file():
        raise Error(f"--actor {actor}: its sidecar {actor_numpy.sidecar_path(actor)} (network sizes) is missing")
    for flag, v, lo in (
        ("--episodes", a.episodes, 1),
        ("--steps", a.steps, 1),
        ("--batch", a.batch, 1),
        ("--seed", a.seed, 0),
    ):
        if v < lo:
            raise Error(f"{flag} must be at least {lo}, got {v}")
    try:
        numpy_actor = actor_numpy.load(actor)
    except (OSError, ValueError, KeyError) as e:
        raise Error(f"--actor {actor}: {e}") from None
    name = f"{a.task}-{a.robot}"
    for what, have, want in (
        ("observations", numpy_actor.obs_size, env.observation_size),
        ("actions", numpy_actor.action_size, env.action_size),
    ):
        if have != want:
            raise Error(
                f"--actor {actor} takes {have} {what} but {name} has {want}: an actor of another task or robot?"
            )
    meta = numpy_actor.meta
    for key, want in (("task", a.task), ("robot", a.robot)):
        if meta.get(key) not in (None, want):
            raise Error(f"--actor {actor} was trained on {key} {meta[key]!r}, not {want!r}")
    if a.seed < USED_SEEDS_BELOW:
        print(
            f"sim_to_sim: warning: seeds below {USED_SEEDS_BELOW} overlap the fixtures, held-out sets or demos; "
            f"the default {SEED_BASE} is fresh",
            file=sys.stderr,
        )
    return meta


def run_maniskill(py: str, a, seeds, tmp: str) -> dict:
    raw = os.path.join(tmp, "maniskill.npz")
    cmd = [
        py,
        str(WORKER),
        "--task",
        a.task,
        "--robot",
        a.robot,
        "--actor",
        str(pathlib.Path(a.actor).resolve()),
        "--steps",
        str(a.steps),
        "--out",
        raw,
        "--seeds",
        *map(str, seeds),
    ]
    print(f"sim_to_sim: {len(seeds)} episodes in ManiSkill ({py})", file=sys.stderr, flush=True)
    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode  # its progress lines come on stderr
    if rc == 3:
        raise Error(
            f"{py} cannot import ManiSkill (see above): build the ManiSkill venv with `{MS_VENV_HELP}`, "
            "or pass --maniskill-python PATH"
        )
    if rc != 0:
        raise Error(f"the ManiSkill worker failed with exit status {rc} (its messages are above); nothing written")
    with np.load(raw, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def state_dict(raw: dict, which: str) -> dict:
    """``{"actors": {name: [E, 13]}, "articulations": {...}}`` from the worker's ``state0__`` / ``stateT__`` keys."""
    sd = {"actors": {}, "articulations": {}}
    for k, v in raw.items():
        if k.startswith(which + "__"):
            _, group, name = k.split("__", 2)
            sd[group][name] = v
    return sd


def run_mjx(env, policy, raw: dict, steps: int, batch: int) -> dict:
    """The policy closed loop in MJX from the worker's initial states: obs0 [E, D], success/reward [E, T], final
    actors (ManiSkill-style) and the policy's actions on ManiSkill's own observations [E, T, A]."""
    import jax

    from envs.maniskill import GOAL_ACTOR, state_from_maniskill, state_to_maniskill

    opts = env.xla_cpu_options if jax.default_backend() == "cpu" else None  # base.py: ~100x on XLA:CPU
    sd0 = state_dict(raw, "state0")
    keep = set(env.cubes) | ({GOAL_ACTOR[env.task_name]} if env.has_goal else set())
    sd0["actors"] = {k: v for k, v in sd0["actors"].items() if k in keep}
    start = jax.jit(jax.vmap(lambda sd: state_from_maniskill(env, sd)), compiler_options=opts)
    step = jax.jit(jax.vmap(lambda s: env.step(s, policy(s.obs))), compiler_options=opts)
    final = jax.jit(jax.vmap(lambda s: state_to_maniskill(env, s)["actors"]))
    act = jax.jit(jax.vmap(policy))
    E = raw["seed"].shape[0]
    out = {"obs0": [], "success": [], "reward": [], "actors": [], "policy_on_ms_obs": [], "qpos": []}
    nq = env.robot.nq  # obs starts with the robot's joint positions (ManiSkill's order), in both simulators
    t0 = time.time()
    print(f"  MJX: compiling the step of {batch} episodes (a minute or two on XLA:CPU)", file=sys.stderr, flush=True)
    for lo in range(0, E, batch):
        idx = np.minimum(np.arange(lo, lo + batch), E - 1)  # the last chunk repeats its last episode: one compile
        k = min(batch, E - lo)
        s = start(jax.tree.map(lambda x: x[idx], sd0))
        out["obs0"].append(np.asarray(s.obs)[:k])
        su, rw, qp = [], [], []
        for _ in range(steps):
            s = step(s)
            su.append(np.asarray(s.info["success"])[:k] > 0.5)
            rw.append(np.asarray(s.reward)[:k])
            qp.append(np.asarray(s.obs)[:k, :nq])
        out["success"].append(np.stack(su, 1))
        out["reward"].append(np.stack(rw, 1))
        out["qpos"].append(np.stack(qp, 1))
        out["actors"].append(jax.tree.map(lambda x: np.asarray(x)[:k], final(s)))
        ms_obs = raw["obs"][idx, :steps].reshape(-1, raw["obs"].shape[-1])
        out["policy_on_ms_obs"].append(np.asarray(act(ms_obs)).reshape(batch, steps, -1)[:k])
        done = np.concatenate(out["success"])[:, -1]
        print(
            f"  MJX: {lo + k}/{E} episodes, success at the end {done.mean():.2f} ({time.time() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
    res = {key: np.concatenate(v) for key, v in out.items() if key != "actors"}
    res["actors"] = {n: np.concatenate([c[n] for c in out["actors"]]) for n in out["actors"][0]}
    return res


def report(a, argv, meta, raw, mj, walls, env) -> dict:
    import jax

    from envs.validation.host import host_info

    ms_meta = json.loads(str(raw["meta"]))
    ms_end, mj_end = raw["success"][:, -1], mj["success"][:, -1]
    ms_dist = S.cube_to_goal(a.task, state_dict(raw, "stateT")["actors"])
    mj_dist = S.cube_to_goal(a.task, mj["actors"])
    diff = S.paired_difference(ms_end, mj_end)
    # how far the two closed loops drift apart: per episode, the worst joint's worst |q_mjx - q_ms| over the steps
    q_gap = np.abs(mj["qpos"] - raw["obs"][:, 1:, : mj["qpos"].shape[-1]]).max((1, 2))
    return {
        "task": a.task,
        "robot": a.robot,
        "episodes": int(len(ms_end)),
        "steps": a.steps,
        "actor": {
            "path": str(a.actor),
            "sha256": hashlib.sha256(pathlib.Path(a.actor).read_bytes()).hexdigest(),
            "meta": meta,
        },
        "seeds": {"first": int(raw["seed"][0]), "last": int(raw["seed"][-1]), "all": raw["seed"].tolist()},
        "command": shlex.join(["python", "-m", "envs.validation.sim_to_sim", *argv]),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "host": {
            **host_info(),
            "cpus": os.cpu_count(),
            "jax": jax.__version__,
            "jax_device": str(jax.devices()[0]),
            "maniskill_side": ms_meta["versions"],
        },
        "maniskill_env": {"env_id": ms_meta["env_id"], **ms_meta["env_kwargs"]},
        "mjx_physics": {"overrides": a.physics, "options": env.physics.as_dict()},
        "maniskill": S.summary(raw["success"], raw["reward"], ms_dist),
        "mjx": S.summary(mj["success"], mj["reward"], mj_dist),
        "success_at_end_difference": diff,  # ManiSkill - MJX, points
        "success_once_difference": S.paired_difference(raw["success"].any(1), mj["success"].any(1)),
        "gate": S.gate(diff),
        "checks": {
            "initial_obs_max_abs_diff": float(np.abs(mj["obs0"] - raw["obs"][:, 0]).max()),
            "jax_policy_vs_numpy_actions_max_abs": float(np.abs(mj["policy_on_ms_obs"] - raw["actions"]).max()),
            "closed_loop_qpos_gap_median": float(np.median(q_gap)),
            "closed_loop_qpos_gap_max": float(q_gap.max()),
        },
        "per_episode": {
            "seed": raw["seed"].tolist(),
            "maniskill_success_end": ms_end.tolist(),
            "mjx_success_end": mj_end.tolist(),
            "maniskill_final_dist_m": ms_dist.round(5).tolist(),
            "mjx_final_dist_m": mj_dist.round(5).tolist(),
            "qpos_gap": q_gap.round(5).tolist(),
        },
        "wall_s": walls,
    }


def print_table(r: dict) -> None:
    print(
        f"{r['task']}-{r['robot']}, {r['episodes']} episodes of {r['steps']} steps, seeds "
        f"{r['seeds']['first']}-{r['seeds']['last']}"
    )
    print(f"  {'':<10}{'success end':>12}{'success once':>13}{'return':>9}{'final dist m':>13}")
    for sim in ("maniskill", "mjx"):
        s = r[sim]
        print(
            f"  {sim:<10}{s['success_at_end']:12.3f}{s['success_once']:13.3f}{s['mean_return']:9.2f}"
            f"{s['mean_final_cube_to_goal_m']:13.4f}"
        )
    d, g, c = r["success_at_end_difference"], r["gate"], r["checks"]
    print(
        f"  success at the end, ManiSkill - MJX: {d['points']:+.1f} points, 90 % [{d['normal_90'][0]:+.1f}, "
        f"{d['normal_90'][1]:+.1f}] (bootstrap [{d['bootstrap_90'][0]:+.1f}, {d['bootstrap_90'][1]:+.1f}]), "
        f"{d['episodes_disagreeing']} episodes disagree; gate {'PASS' if g['passes'] else 'FAIL'}"
    )
    print(
        f"  checks: initial obs max |diff| {c['initial_obs_max_abs_diff']:.1e}, JAX policy vs numpy actions "
        f"{c['jax_policy_vs_numpy_actions_max_abs']:.1e}, closed-loop joint gap median "
        f"{c['closed_loop_qpos_gap_median']:.3f} max {c['closed_loop_qpos_gap_max']:.3f}; wall {r['wall_s']}"
    )


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    a = build_parser().parse_args(argv)
    try:
        import envs
        from envs.tasks.scene import parse_physics

        try:
            physics = parse_physics(a.physics)
        except ValueError as e:
            raise Error(f"--physics: {e}") from None
        env = envs.make(a.task, a.robot, episode_length=a.steps, physics=physics)
        meta = check_inputs(a, env)
        policy, _ = load_jax_policy(a.actor)
        py = maniskill_python(a.maniskill_python)
        seeds = list(range(a.seed, a.seed + a.episodes))
        t0 = time.time()
        with tempfile.TemporaryDirectory(prefix="sim_to_sim-") as tmp:
            raw = run_maniskill(py, a, seeds, tmp)
        t1 = time.time()
        mj = run_mjx(env, policy, raw, a.steps, a.batch)
        walls = {"maniskill": round(t1 - t0, 1), "mjx": round(time.time() - t1, 1)}
        r = report(a, argv, meta, raw, mj, walls, env)
    except Error as e:
        print(f"sim_to_sim: error: {e}", file=sys.stderr)
        return 2
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(r, indent=1) + "\n")
    print_table(r)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
