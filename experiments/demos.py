"""``rdrl demos``: a ManiSkill-format demonstration file, from a replay buffer or from ManiSkill's motion planner.

  rdrl demos --from runs/expert/PickCube-panda --top 15 --out demos/PickCube-panda-top15.h5
  rdrl demos --motion-planning --task PickCube --robot panda --episodes 200 --out demos/PickCube-panda-mp200.h5

``--from`` (the paper's protocol, after ``rdrl expert``) keeps the episodes whose return is at least
(1 - X/100) x the best return (``--top X``; the paper used top15 for the deterministic BC prior of IBRL, CHEQ and
residual RL, top10 for Gaussian BC, the whole buffer, X=100, for CQL, CalQL and MCQ), optionally only the
``--limit`` highest.

``--motion-planning`` needs no expert run: ManiSkill 3.0.1's own planner solutions (``mani_skill.examples.
motionplanning.{panda,xarm6}.solutions``) are run on CPU in ManiSkill's interpreter (a separate venv, since
mplib needs numpy < 2 and jax numpy 2; ``--maniskill-python``, else ``$RDRL_MANISKILL_PYTHON``, else
``.venv-ms/bin/python``) by the worker ``envs/validation/plan_demos.py``, converted to ``pd_joint_vel`` with
ManiSkill's converter and recorded with ``obs_mode="state"`` and normalized dense rewards. Reset seeds are
``--seed``, ``--seed`` + 1, ... (one fresh env each), so a command reproduces its file. An episode is kept when it
succeeds within ``--max-steps`` steps (default 50, ``rdrl train``'s episode length: ``--demos`` cannot load longer
ones) and is cut after its last successful step among them. ManiSkill's planner limits joints to 0.9 rad/s and
0.9 rad/s^2; at that acceleration no PickCube solution succeeds within 50 steps (they take 60-90), so
``--planner-acc`` defaults to 2 rad/s^2 (about half then do; ``--planner-acc 0.9 --max-steps 0`` gives
ManiSkill's own, longer demos).

Both write with ``rdrl_jax.data`` (``.h5`` + ``.json`` sidecar, atomically). Nothing is written when the input
is bad or the planner falls short of ``--episodes``.
"""

from __future__ import annotations

import argparse
import os
import pathlib

from envs import ROBOTS as MP_ROBOTS  # ManiSkill has a motion-planning solution for every task on both robots
from envs import TASKS as MP_TASKS
from experiments.errors import CliError

REPO = pathlib.Path(__file__).resolve().parents[1]
WORKER = REPO / "envs" / "validation" / "plan_demos.py"
MS_VENV_HELP = (
    "python3 -m venv .venv-ms && WITH_MPLIB_NUMPY1=1 bash ../shared/tools/install-maniskill-cpu.sh .venv-ms/bin/python"
)
# --motion-planning's options and their defaults (None in the parser, so that --from can refuse them)
MP_DEFAULTS = {
    "task": None,
    "robot": "panda",
    "episodes": None,
    "seed": 0,
    "max_tries": None,
    "max_steps": 50,
    "planner_vel": 0.9,
    "planner_acc": 2.0,
    "maniskill_python": None,
}


def build_parser(sub=None) -> argparse.ArgumentParser:
    desc = (
        "A ManiSkill .h5 of demonstrations: filter a replay buffer (rdrl expert's buffer.h5) by return "
        "(--from), or run ManiSkill's motion planner (--motion-planning)."
    )
    p = sub.add_parser("demos", help=desc, description=desc) if sub else argparse.ArgumentParser("rdrl demos")
    p.add_argument(
        "--out",
        default=None,
        help="output .h5 (default: <source dir>/demos_top<TOP>.h5, or demos/<task>-<robot>-mp<episodes>.h5)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    g = p.add_argument_group("from a replay buffer (the paper's protocol: rdrl expert, then rdrl demos --from)")
    g.add_argument("--from", dest="source", default=None, help="a trajectory .h5, or an rdrl expert run directory")
    g.add_argument("--top", type=int, default=None, help="keep return >= (1 - TOP/100) x best (default 15)")
    g.add_argument(
        "--limit", type=int, default=None, help="then keep at most this many, highest return first (default: no limit)"
    )
    g = p.add_argument_group("from ManiSkill's motion planner (no expert run; needs the ManiSkill venv)")
    g.add_argument("--motion-planning", action="store_true", help="plan demonstrations with ManiSkill's solutions")
    g.add_argument("--task", choices=MP_TASKS, default=None, help="the task to plan (required with --motion-planning)")
    g.add_argument("--robot", choices=MP_ROBOTS, default=None, help="the robot (default panda)")
    g.add_argument("--episodes", type=int, default=None, help="successful episodes to keep")
    g.add_argument("--seed", type=int, default=None, help="first reset seed (default 0); seeds go up by one")
    g.add_argument("--max-tries", type=int, default=None, help="seeds to try at most (default 5 x episodes + 20)")
    g.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="keep episodes that succeed within this many steps (default 50 = rdrl train's episode "
        "length; 0: no limit)",
    )
    g.add_argument("--planner-vel", type=float, default=None, help="planner joint velocity limit, rad/s (0.9)")
    g.add_argument(
        "--planner-acc",
        type=float,
        default=None,
        help="planner joint acceleration limit, rad/s^2 (default 2; ManiSkill's own is 0.9)",
    )
    g.add_argument(
        "--maniskill-python",
        default=None,
        help="ManiSkill's interpreter (default $RDRL_MANISKILL_PYTHON, else .venv-ms/bin/python)",
    )
    p.set_defaults(func=run)
    return p


def resolve_source(source: str) -> pathlib.Path:
    p = pathlib.Path(source)
    if p.is_dir():
        p = p / "buffer.h5"
    if not p.is_file():
        raise CliError(
            f"--from {source}: no such trajectory file"
            + (" (no buffer.h5 in that directory)" if pathlib.Path(source).is_dir() else "")
        )
    return p


def run(args) -> int:
    mp_given = [k for k in MP_DEFAULTS if getattr(args, k, None) is not None]
    if args.source is not None and args.motion_planning:
        raise CliError("--from and --motion-planning are mutually exclusive: filter a buffer or plan, not both")
    if args.motion_planning:
        if args.top is not None or args.limit is not None:
            raise CliError("--top/--limit filter a buffer (--from); they do not apply to --motion-planning")
        return run_motion_planning(args)
    if args.source is None:
        raise CliError(
            "pass --from BUFFER_OR_RUN_DIR (filter an expert's buffer) or --motion-planning "
            "(ManiSkill's planner; see rdrl demos --help)"
        )
    if mp_given:
        flags = ", ".join("--" + k.replace("_", "-") for k in mp_given)
        raise CliError(f"{flags}: only with --motion-planning (--from filters an existing buffer)")
    return run_from(args)


def run_from(args) -> int:
    import numpy as np

    from rdrl_jax import data

    args.top = 15 if args.top is None else args.top
    if not 0 <= args.top <= 100:
        raise CliError(f"--top must be in 0..100, got {args.top}")
    if args.limit is not None and args.limit < 1:
        raise CliError(f"--limit must be a positive integer, got {args.limit}")
    src = resolve_source(args.source)
    out = pathlib.Path(args.out) if args.out else src.parent / f"demos_top{args.top}.h5"
    if out.suffix != ".h5":
        raise CliError(f"--out {out}: the file name must end in .h5 (the .json sidecar goes next to it)")
    if out.exists() and not args.force:
        raise CliError(f"--out {out} exists; pass --force to overwrite it")
    if os.path.abspath(out) == os.path.abspath(src):
        raise CliError("--out must differ from --from")
    try:
        traj = data.read_h5(src)
    except data.DatasetError as e:
        raise CliError(str(e).splitlines()[0]) from None
    kept = data.filter_by_return(traj, args.top / 100.0)
    if args.limit is not None and kept.num_episodes > args.limit:
        order = np.argsort(-kept.returns(), kind="stable")[: args.limit]
        kept = kept.select(np.sort(order))
    kept.env_info = {**kept.env_info, "filter": f"top{args.top}", "source_file": str(src)}
    data.write_h5(out, kept)
    before, after = data.counts(traj), data.counts(kept)
    print(
        f"kept {after['episodes']} of {before['episodes']} episodes ({after['transitions']} transitions; returns "
        f"{after['return_min']:.2f}..{after['return_max']:.2f}, best {before['return_max']:.2f}) -> {out}"
    )
    return 0


# --- --motion-planning ---------------------------------------------------------------------------------------


def maniskill_python(flag) -> str:
    """The interpreter that runs the worker: --maniskill-python, else $RDRL_MANISKILL_PYTHON, else .venv-ms."""
    if flag:
        origin, path = "--maniskill-python", flag
    elif os.environ.get("RDRL_MANISKILL_PYTHON"):
        origin, path = "$RDRL_MANISKILL_PYTHON", os.environ["RDRL_MANISKILL_PYTHON"]
    else:
        origin, path = "the default", str(REPO / ".venv-ms" / "bin" / "python")
    if not (os.path.isfile(path) and os.access(path, os.X_OK)):
        raise CliError(
            f"--motion-planning runs ManiSkill in its own Python, and {origin} {path} is not an "
            f"executable: create it in {REPO} with `{MS_VENV_HELP}`, or pass --maniskill-python PATH"
        )
    return path


def mp_options(args) -> dict:
    """--motion-planning's options with defaults filled in, checked (CliError on the first bad one)."""
    o = {k: (v if getattr(args, k, None) is None else getattr(args, k)) for k, v in MP_DEFAULTS.items()}
    if o["task"] is None:
        raise CliError(f"--motion-planning needs --task ({', '.join(MP_TASKS)})")
    if o["episodes"] is None:
        raise CliError("--motion-planning needs --episodes N (the number of successful episodes to keep)")
    if o["episodes"] < 1:
        raise CliError(f"--episodes must be a positive integer, got {o['episodes']}")
    if o["max_tries"] is None:
        o["max_tries"] = 5 * o["episodes"] + 20
    if o["max_tries"] < o["episodes"]:
        raise CliError(f"--max-tries ({o['max_tries']}) must be at least --episodes ({o['episodes']})")
    if o["seed"] < 0:
        raise CliError(f"--seed must be >= 0 (ManiSkill reset seeds), got {o['seed']}")
    if o["max_steps"] < 0:
        raise CliError(f"--max-steps must be >= 0 (0: no limit), got {o['max_steps']}")
    for k in ("planner_vel", "planner_acc"):
        if not o[k] > 0:
            raise CliError(f"--{k.replace('_', '-')} must be positive, got {o[k]}")
    return o


def _planner_flags(o, number) -> list[str]:
    """The planning options as flags, floats written by ``number``; the worker reads the same ones."""
    flags = []
    for k in ("task", "robot", "episodes", "seed", "max_tries", "max_steps", "planner_vel", "planner_acc"):
        v = o[k]
        flags += [f"--{k.replace('_', '-')}", number(v) if isinstance(v, float) else str(v)]
    return flags


def mp_command(o, out) -> str:
    """The command with every option spelled out: it regenerates the file."""
    import shlex

    return shlex.join(["rdrl", "demos", "--motion-planning", *_planner_flags(o, lambda x: f"{x:g}"), "--out", str(out)])


def run_worker(py: str, o: dict, raw: str) -> None:
    """Runs envs/validation/plan_demos.py under ManiSkill's Python (its progress goes to our stderr)."""
    import subprocess
    import sys

    cmd = [py, str(WORKER), *_planner_flags(o, repr), "--out", raw]  # repr: the floats exactly
    print(
        f"rdrl demos: planning {o['episodes']} {o['task']}-{o['robot']} episodes with ManiSkill ({py})",
        file=sys.stderr,
        flush=True,
    )
    # the planner prints its own chatter ("screw plan failed") on stdout: the worker's status lines say it all
    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode
    if rc == 3:
        raise CliError(
            f"{py} cannot import ManiSkill and mplib (see above): create the ManiSkill venv with "
            f"`{MS_VENV_HELP}`, or pass --maniskill-python PATH"
        )
    if rc < 0:
        raise CliError(
            f"the motion-planning worker was killed by signal {-rc} (mplib 0.1.1 segfaults with "
            f"numpy 2: {py} needs numpy < 2); nothing written"
        )
    if rc != 0:
        raise CliError(
            f"the motion-planning worker failed with exit status {rc} (its messages are above); nothing written"
        )


def mp_trajectories(raw: dict, meta: dict, o: dict, command: str):
    """The worker's raw arrays -> Trajectories (ManiSkill's episode entries + the generation metadata)."""
    import numpy as np

    from rdrl_jax import data

    T = np.asarray(raw["T"], np.int64)
    so, sa = np.concatenate([[0], np.cumsum(T + 1)]), np.concatenate([[0], np.cumsum(T)])
    state_keys = sorted(k for k in raw if k.startswith("state__"))
    cols = {k: [] for k in ("obs", "actions", "rewards", "terminated", "truncated", "success", "env_states")}
    episodes = []
    for i, t in enumerate(T):
        a, b, c, d = sa[i], sa[i + 1], so[i], so[i + 1]
        cols["obs"].append(raw["obs"][c:d])
        for k in ("actions", "rewards", "terminated", "truncated", "success"):
            cols[k].append(raw[k][a:b])
        states = {"actors": {}, "articulations": {}}
        for k in state_keys:
            _, group, name = k.split("__", 2)
            states[group][name] = raw[k][c:d]
        cols["env_states"].append(states)
        seed = int(raw["seed"][i])
        episodes.append(
            {
                "episode_id": i,
                "episode_seed": seed,
                "reset_kwargs": {"seed": seed},
                "control_mode": "pd_joint_vel",
                "elapsed_steps": int(t),
                "success": bool(raw["success"][b - 1]),
                "planner_steps": int(raw["planner_T"][i]),
            }
        )
    statuses = [str(s) for s in raw["tried_status"]]
    tried_seeds = [int(s) for s in raw["tried_seed"]]
    not_kept = {}
    for s, st in zip(tried_seeds, statuses):
        if st != "ok":
            not_kept.setdefault(st, []).append(s)
    import h5py

    generation = {
        "source": "motion_planning",
        "command": command,
        "planner": meta["planner"],
        "planner_joint_vel_limit": meta["planner_joint_vel_limit"],
        "planner_joint_acc_limit": meta["planner_joint_acc_limit"],
        "converter": "mani_skill.trajectory.utils.actions.conversion.from_pd_joint_pos (pd_joint_pos -> pd_joint_vel)",
        "max_steps": o["max_steps"],
        "episode_end": "the last successful step within max_steps",
        "reset_seeds_tried": [tried_seeds[0], tried_seeds[-1]] if tried_seeds else [],
        "episodes_kept": len(T),
        "seeds_tried": len(tried_seeds),
        "status_counts": {st: statuses.count(st) for st in sorted(set(statuses))},
        "seeds_not_kept": not_kept,
        "worker_wall_s": round(float(meta["wall_s"]), 1),
        "kept_per_minute": round(len(T) / max(float(meta["wall_s"]), 1e-9) * 60, 2),
        "versions": {**meta["versions"], "writer_numpy": np.__version__, "writer_h5py": h5py.__version__},
    }
    env_info = {
        "env_id": meta["env_id"],
        "env_kwargs": meta["env_kwargs"],
        "max_episode_steps": meta["max_episode_steps"],
        "generation": generation,
    }
    return data.Trajectories(
        obs=cols["obs"],
        actions=cols["actions"],
        rewards=cols["rewards"],
        terminated=cols["terminated"],
        truncated=cols["truncated"],
        success=cols["success"],
        env_states=cols["env_states"],
        episodes=episodes,
        env_info=env_info,
    )


def write_checked(out: pathlib.Path, traj, obs_size: int, action_size: int) -> str:
    """Writes (compressed) into a staging folder next to ``out``, reads it back with the checks ``--demos`` runs,
    records the .h5's sha256 in the sidecar (env_info.generation.h5_sha256), then moves both into place.
    Returns the sha."""
    import hashlib
    import json
    import shutil
    import tempfile

    from rdrl_jax import data

    out.parent.mkdir(parents=True, exist_ok=True)
    stage = tempfile.mkdtemp(prefix=".rdrl-demos-", dir=out.parent)
    try:
        h5 = os.path.join(stage, "demos.h5")
        data.write_h5(h5, traj, compress=True)
        try:
            data.read_h5(h5, obs_size=obs_size, action_size=action_size)
        except data.DatasetError as e:
            raise CliError(
                f"the planned episodes do not make a valid file ({str(e).splitlines()[0]}); nothing written"
            ) from None
        with open(h5, "rb") as f:
            sha = hashlib.sha256(f.read()).hexdigest()
        side = data.sidecar_path(h5)
        with open(side) as f:
            index = json.load(f)
        index["env_info"]["generation"]["h5_sha256"] = sha
        with open(side, "w") as f:
            json.dump(index, f, indent=2)
        for path in (h5, side):  # mkstemp made them owner-only
            os.chmod(path, 0o644)
        os.replace(h5, out)
        os.replace(side, data.sidecar_path(out))
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return sha


def run_motion_planning(args) -> int:
    import json
    import tempfile

    import numpy as np

    from rdrl_jax import data

    o = mp_options(args)
    default = pathlib.Path("demos") / f"{o['task']}-{o['robot']}-mp{o['episodes']}.h5"
    out = pathlib.Path(args.out) if args.out else default
    if out.suffix != ".h5":
        raise CliError(f"--out {out}: the file name must end in .h5 (the .json sidecar goes next to it)")
    if out.exists() and not args.force:
        raise CliError(f"--out {out} exists; pass --force to overwrite it")
    py = maniskill_python(o["maniskill_python"])
    command = mp_command(o, out)
    with tempfile.TemporaryDirectory(prefix="rdrl-demos-mp-") as tmp:
        raw_path = os.path.join(tmp, "raw.npz")
        run_worker(py, o, raw_path)
        with np.load(raw_path, allow_pickle=False) as f:
            raw = {k: f[k] for k in f.files}
    meta = json.loads(str(raw["meta"]))
    kept, tried = int(meta["kept"]), int(meta["tried"])
    if kept < o["episodes"]:
        within = f"within {o['max_steps']} steps " if o["max_steps"] else ""
        raise CliError(
            f"only {kept} of {o['episodes']} episodes succeeded {within}in {tried} seeds; nothing written "
            "(raise --max-tries)"
        )
    traj = mp_trajectories(raw, meta, o, command)
    sha = write_checked(out, traj, int(meta["obs_dim"]), int(meta["action_dim"]))
    c = data.counts(traj)
    wall = float(meta["wall_s"])
    print(
        f"kept {kept} of {tried} planned episodes ({c['transitions']} transitions, {c['min_length']}-"
        f"{c['max_length']} steps, returns {c['return_min']:.2f}..{c['return_max']:.2f}) in {wall / 60:.1f} min "
        f"({kept / max(wall, 1e-9) * 60:.1f} kept/min) -> {out} ({out.stat().st_size / 1e6:.2f} MB, sha256 "
        f"{sha[:12]})"
    )
    return 0
