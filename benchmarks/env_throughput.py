"""Env steps per second of the MJX cube tasks, with random actions and auto-reset.

One env step = 5 physics substeps of 0.01 s + observation + reward/success + auto-reset (a fresh random
reset where an episode ended, ``envs.tasks.wrappers.AutoReset``).  The benchmark jit-compiles
``vmap(step)`` inside a ``lax.scan`` of ``--steps`` env steps (random actions drawn on device), reports
the compile time of that program, then times ``--repeats`` runs of it.  Appends one JSON record per
(task, robot, num_envs) to ``benchmarks/results/env_throughput.json``.

Needs only jax, mujoco, mujoco-mjx, brax and this repository (no network, no ManiSkill).

Usage (GPU):
  python -m benchmarks.env_throughput --tasks PickCube PushCube StackCube --robots panda \
      --num-envs 1024 4096 8192
Smoke test (CPU): python -m benchmarks.env_throughput --tasks PickCube --num-envs 4 --steps 5 --repeats 1 --no-save
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import json
import os
import pathlib
import time

import jax

from benchmarks import kernel_profile
from benchmarks.records import append
from envs.tasks.scene import parse_physics

RESULTS = pathlib.Path(__file__).parent / "results" / "env_throughput.json"


# --drive: the validated robot drives, or cheaper ones that show what the PhysX emulation costs (speed probes
# only: "exact" drops the TGS emulation, which the Panda's sweep tracking needs; "resolve" also drops the
# second constraint solve, which the xArm6's four-bar loops need).
DRIVES = {
    "validated": {},
    "exact": {"drive_solver_iterations": None},
    "resolve": {"drive_scheme": "resolve", "drive_solver_iterations": None},
}


# Named scopes of one env step: MJX's forward stages (collisions and constraint rows sit in fwd_position),
# its constraint solve, and envs.tasks' drive emulation, sensing (obs, reward, is_grasping) and auto-reset.
STEP_SCOPES = (
    "fwd_position",
    "fwd_velocity",
    "fwd_actuation",
    "fwd_acceleration",
    "solve",
    "euler",
    "drive_tgs",
    "sense",
    "autoreset",
)


def bench(
    task: str,
    robot: str,
    num_envs: int,
    steps: int,
    repeats: int,
    seed: int = 0,
    physics=None,
    cpu_fusion: bool = False,
    drive: str = "validated",
    profile: bool = False,
) -> dict:
    import dataclasses

    from envs.robots import get_robot
    from envs.tasks import make_task
    from envs.tasks.wrappers import AutoReset
    from rdrl_jax.loop import compiler_options

    spec = dataclasses.replace(get_robot(robot), **DRIVES[drive])
    base = make_task(task, spec, **({"physics": physics} if physics else {}))
    env = AutoReset(base)
    # The options the training programs use (XLA:CPU without its fusion pass for MJX); --cpu-fusion keeps
    # XLA's defaults, to measure what that choice is worth.
    opts = None if cpu_fusion else compiler_options(base)
    reset = jax.jit(jax.vmap(env.reset), compiler_options=opts)
    step = jax.vmap(env.step)

    def rollout(state, key):
        def body(carry, k):
            s = carry
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = step(s, a)
            return s, s.reward.mean()

        state, r = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state, r.mean()

    key = jax.random.PRNGKey(seed)
    state = reset(jax.random.split(key, num_envs))
    jax.block_until_ready(state.obs)
    run = jax.jit(rollout, donate_argnums=0, compiler_options=opts)
    t0 = time.perf_counter()
    compiled = run.lower(state, key).compile()
    compile_s = time.perf_counter() - t0
    state, r = compiled(state, jax.random.fold_in(key, 0))  # warm-up run
    jax.block_until_ready(r)
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        state, r = compiled(state, jax.random.fold_in(key, i + 1))
        jax.block_until_ready(r)
        times.append(time.perf_counter() - t0)
    best = min(times)
    dev = jax.devices()[0]
    # One traced run, broken down per batched env step (the profile's "update" is one step of all envs).
    breakdown = kernel_profile.profile(compiled, (state, key), 1, steps, scopes=STEP_SCOPES) if profile else None
    return {
        "task": task,
        "robot": robot,
        "num_envs": num_envs,
        "env_steps_per_s": num_envs * steps / best,
        "env_steps_per_s_median": num_envs * steps / sorted(times)[len(times) // 2],
        "physics_steps_per_s": num_envs * steps * base.substeps / best,
        "steps_per_run": steps,
        "repeats": repeats,
        "compile_s": compile_s,
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "jax": jax.__version__,
        "mujoco_mjx": _version("mujoco-mjx"),
        "matmul_precision": str(jax.config.jax_default_matmul_precision),
        "xla_options": opts or {},
        "xla_flags": os.environ.get("XLA_FLAGS", ""),  # e.g. command buffers off for a per-kernel profile
        "drive": {"option": drive, "scheme": spec.drive_scheme, "solver_iterations": spec.drive_solver_iterations},
        "mjx_options": {
            **base.physics.as_dict(),
            "substeps": base.substeps,
            "timestep": float(base.sys.opt.timestep),
            "ncon": int(base._data0._impl.ncon),
            "nefc": int(base._data0._impl.nefc),
        },
        "mean_reward": float(r),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        **({"profile": breakdown} if breakdown is not None else {}),
    }


def _version(pkg: str) -> str:
    try:
        from importlib.metadata import version

        return version(pkg)
    except Exception:  # pragma: no cover
        return "unknown"


def physics_setting(text: str) -> dict:
    """``NAME=VALUE,...`` -> PhysicsOptions overrides (``envs.tasks.scene.parse_physics``)."""
    try:
        return parse_physics(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["PickCube", "PushCube", "StackCube"])
    p.add_argument("--robots", nargs="+", default=["panda"])
    p.add_argument("--num-envs", nargs="+", type=int, default=[1024, 4096, 8192])
    p.add_argument("--steps", type=int, default=100, help="env steps per timed run (one lax.scan)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument(
        "--physics",
        nargs="+",
        type=physics_setting,
        default=[{}],
        metavar="NAME=VALUE,...",
        help="PhysicsOptions overrides, one record per setting, e.g. iterations=4,ls_iterations=8 "
        "max_contact_points=-1 (default: the task's PhysicsOptions, 2 / 2 iterations and 24 "
        "contacts)",
    )
    p.add_argument(
        "--cpu-fusion",
        choices=["off", "on", "both"],
        default="off",
        help="XLA:CPU fusion pass for the env program: off (what training uses), on (XLA's default) or "
        "both (one record each); ignored on GPU",
    )
    p.add_argument(
        "--drive",
        nargs="+",
        choices=list(DRIVES),
        default=["validated"],
        help="robot drive model: validated (default), or speed probes without the PhysX TGS emulation "
        "(exact) or without the second constraint solve too (resolve); one record each",
    )
    p.add_argument(
        "--profile",
        action="store_true",
        help="add a per-kernel breakdown of one traced run, per batched env step (on a GPU set "
        "XLA_FLAGS=--xla_gpu_enable_command_buffer= to see kernels, not CUDA graphs)",
    )
    p.add_argument("--no-save", action="store_true", help="print the records only (default: append them to --out)")
    p.add_argument("--out", type=pathlib.Path, default=RESULTS, help="the JSON list of records (default %(default)s)")
    a = p.parse_args(argv)
    # XLA:CPU's fusion pass is a CPU-only switch: on a GPU one setting is measured
    fusions = (
        {"off": [False], "on": [True], "both": [False, True]}[a.cpu_fusion]
        if jax.default_backend() == "cpu"
        else [False]
    )
    records = []
    for robot, task, n, fusion, drive, physics in itertools.product(
        a.robots, a.tasks, a.num_envs, fusions, a.drive, a.physics
    ):
        rec = bench(
            task, robot, n, a.steps, a.repeats, physics=physics, cpu_fusion=fusion, drive=drive, profile=a.profile
        )
        print(json.dumps({k: v for k, v in rec.items() if k != "profile"}), flush=True)
        if "profile" in rec:
            print(kernel_profile.format_profile(rec["profile"], unit="step"), flush=True)
        records.append(rec)
        if not a.no_save:
            append([rec], a.out)
    return records


if __name__ == "__main__":
    main()
