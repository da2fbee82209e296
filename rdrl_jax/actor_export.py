"""One seed's actor of a trained run as a small, self-describing file, and the pure policy it defines.

File format (``FORMAT``). ``NAME.npz``: that seed's actor parameters only (float32), one array per leaf of the
flax parameter tree, keyed by its '/'-joined path (``params/MLP_0/Dense_0/kernel``, ``params/mean/bias``, ...;
a SAC actor's ``log_std`` head included). ``NAME.json`` beside it: ``format``, task, robot, algo (sac | td3),
actor (tanh_gaussian | deterministic), variant, obs_size, action_size, action_low / action_high (the env's box),
hidden, activation, layer_norm, compute_dtype, fused_layer_norm, mlp_kernel (what rebuilds the network), seed
(the run's seed number), final_success (that seed's success at the checkpoint's last evaluation), diverged,
env_step and checkpoint (the run's latest), run_dir, git_commit (of the exporting checkout, or null) and
npz_sha256 (checked on load). Each file is written to a temporary file and renamed (``os.replace``).

The policy is the training-time evaluation action (``agent.eval_policy`` of the same agent class): tanh of the
mean for SAC, the deterministic actor for TD3, scaled to [action_low, action_high] (ManiSkill's normalised
[-1, 1] for PointReach and Panda; the xArm6 gripper takes raw radians [0, 0.81]). Only plain actors can be
exported: ``rdrl train --algo``, ``rdrl expert`` and one-entry variant runs without a mixer.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import io
import json
import os
import pathlib
import subprocess
import uuid

import chex
import jax
import jax.numpy as jnp
import numpy as np

from rdrl_jax.agents import ALGORITHMS
from rdrl_jax.checkpoint import CheckpointDir, _key_name

FORMAT = "rdrl-actor/1"
CONFIGS = {"SACConfig": "sac", "HybridSACConfig": "sac", "TD3Config": "td3", "HybridTD3Config": "td3"}
ACTORS = {"sac": "tanh_gaussian", "td3": "deterministic"}
LITERALS = (ast.Constant, ast.Tuple, ast.List, ast.UnaryOp)  # what run.json's config repr holds besides calls
BODY = ("activation", "layer_norm", "compute_dtype", "fused_layer_norm", "mlp_kernel")


def best_seed(final_success, diverged) -> int:
    """``experiments.expert.save_buffer``'s pick: the highest final success, diverged lanes excluded, first on ties."""
    succ = np.where(np.asarray(diverged, bool), -np.inf, np.asarray(final_success, np.float64))
    return int(np.argmax(succ))


def agent_config(config_repr: str) -> tuple[str, dict]:
    """(algo, literal keyword fields) of the agent config in run.json's ``config`` (a dataclass repr)."""
    try:
        tree = ast.parse(config_repr, mode="eval")
    except SyntaxError:
        raise ValueError("run.json's config is not a readable config repr") from None
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) in CONFIGS:
            literal = [kw for kw in node.keywords if isinstance(kw.value, LITERALS)]
            return CONFIGS[node.func.id], {kw.arg: ast.literal_eval(kw.value) for kw in literal}
    raise ValueError(f"run.json names no SAC or TD3 agent config ({', '.join(CONFIGS)})")


def _read_run(run: pathlib.Path) -> dict:
    if not run.is_dir():
        raise ValueError(f"{run}: no such run directory")
    try:
        fp = json.loads((run / "run.json").read_text())
    except (OSError, ValueError):
        raise ValueError(f"{run}: no readable run.json (not an rdrl train / rdrl expert run)") from None
    if len(fp.get("variants", [])) != 1:
        raise ValueError(f"{run}: the run stacks {len(fp.get('variants', []))} entries; export needs one variant")
    algo, fields = agent_config(str(fp.get("config", "")))
    if fields.get("mixer", "none") != "none":
        raise ValueError(
            f"{run}: its policy mixes the actor with a prior (mixer {fields['mixer']!r}); only plain "
            "tanh-Gaussian (SAC) and deterministic (TD3) actors can be exported"
        )
    if not fields.get("hidden"):
        raise ValueError(f"{run}: run.json's agent config gives no hidden widths")
    return {"fp": fp, "algo": algo, "fields": fields}


def build_agent(meta: dict):
    """The agent (``rdrl_jax.agents``) whose ``eval_policy`` the file's policy is; pallas MLPs rebuild as XLA."""
    agent_cls, config_cls = ALGORITHMS[meta["algo"]]
    body = {k: meta[k] for k in BODY if k in meta} | {"mlp_kernel": "xla"}
    cfg = config_cls(hidden=tuple(meta["hidden"]), **body)
    return agent_cls.build(
        cfg,
        meta["obs_size"],
        meta["action_size"],
        np.asarray(meta["action_low"], np.float32),
        np.asarray(meta["action_high"], np.float32),
    )


def _restore(path: str) -> dict:
    """The actor parameters, divergence flags and curves of a checkpoint, nothing else (orbax partial restore)."""
    import orbax.checkpoint as ocp

    from rdrl_jax.driver import _saved_shapes

    meta = _saved_shapes(path)
    seeds = meta["seeds"]
    want = {
        "seeds": {"agent": {"actor_params": seeds["agent"]["actor_params"]}, "diverged": seeds["diverged"]},
        **{k: meta[k] for k in ("evals", "env_step", "success")},
    }
    item = jax.tree.map(lambda m: np.zeros(m.shape, m.dtype), want)
    args = jax.tree.map(lambda m: ocp.RestoreArgs(restore_type=np.ndarray), want)
    ckpt = ocp.PyTreeCheckpointer()
    try:
        return ckpt.restore(path, args=ocp.args.PyTreeRestore(item=item, restore_args=args, partial_restore=True))
    finally:
        ckpt.close()


def _git_commit() -> str | None:
    if os.environ.get("RDRL_GIT_COMMIT"):
        return os.environ["RDRL_GIT_COMMIT"]
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                cwd=pathlib.Path(__file__).parent,
                capture_output=True,
                text=True,
                check=True,
                timeout=10,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        return None


def _write_atomic(path: pathlib.Path, blob: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")  # the umask's permissions
    try:
        with open(tmp, "xb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _nest(flat: dict) -> dict:
    """{'a/b/c': x} -> {'a': {'b': {'c': x}}}."""
    tree: dict = {}
    for key, x in flat.items():
        *parents, leaf = key.split("/")
        functools.reduce(lambda node, name: node.setdefault(name, {}), parents, tree)[leaf] = x
    return tree


def _check_fits(agent, params: dict, meta: dict, where) -> None:
    fresh = jax.eval_shape(agent.nets.actor.init, jax.random.key(0), jnp.zeros((1, meta["obs_size"])))
    if jax.tree.structure(fresh) != jax.tree.structure(params) or any(
        a.shape != np.shape(b) for a, b in zip(jax.tree.leaves(fresh), jax.tree.leaves(params))
    ):
        raise ValueError(
            f"{where}: the parameters are not those of the {meta['actor']} actor {meta['hidden']} "
            f"that this module rebuilds"
        )


def export_actor(run_dir, out_path, seed: int | None = None, *, make_env) -> dict:
    """Writes seed ``seed`` (default: ``best_seed``) of ``run_dir``'s latest checkpoint as ``out_path`` (.npz) plus
    its .json sidecar; returns the sidecar's dict. Bad input raises ValueError with a one-line message.

    ``make_env(task, robot)`` builds the run's env (``envs.make``), whose action box the sidecar records; the
    learner does not import the envs itself."""
    run, out = pathlib.Path(run_dir), pathlib.Path(out_path)
    if out.suffix != ".npz":
        raise ValueError(f"{out}: the output must be a .npz file")
    info = _read_run(run)
    fp, fields = info["fp"], info["fields"]
    try:
        ckpt_path = CheckpointDir(run / "checkpoints").path("latest")
    except FileNotFoundError:
        raise ValueError(f"{run}: no checkpoint in {run / 'checkpoints'} (run with --checkpoint-every 0?)") from None
    try:
        tree = _restore(ckpt_path)
    except Exception as e:  # orbax raises many kinds; one line for the CLI
        raise ValueError(f"{ckpt_path}: does not restore ({type(e).__name__}: {str(e)[:160]!r})") from None
    k = int(tree["evals"]) - 1
    success, diverged = np.asarray(tree["success"])[:, k], np.asarray(tree["seeds"]["diverged"], bool)
    first = int(fp.get("seed_index") or 0)  # a one-seed part of a run keeps its seed's number
    numbers = list(range(first, first + len(success)))
    if seed is None:
        if diverged.all():
            raise ValueError(f"{run}: every seed diverged; there is no actor worth exporting")
        lane = best_seed(success, diverged)
    elif seed in numbers:
        lane = numbers.index(seed)
    else:
        raise ValueError(f"seed {seed} is not one of this run's seeds ({numbers[0]} .. {numbers[-1]})")
    flat = jax.tree_util.tree_flatten_with_path(tree["seeds"]["agent"]["actor_params"])[0]
    params = {"/".join(_key_name(p) for p in path): np.asarray(x[lane], np.float32) for path, x in flat}
    kernel = params.get("params/MLP_0/Dense_0/kernel")
    head = params.get(
        "params/mean/kernel" if info["algo"] == "sac" else f"params/MLP_0/Dense_{len(fields['hidden'])}/kernel"
    )
    if kernel is None or head is None:
        raise ValueError(f"{run}: the checkpoint's actor is not a {ACTORS[info['algo']]} actor this module rebuilds")
    from rdrl_jax.loop import action_bounds

    low, high = action_bounds(make_env(fp["task"], fp["robot"]))
    meta = {
        "format": FORMAT,
        "task": fp["task"],
        "robot": fp["robot"],
        "algo": info["algo"],
        "actor": ACTORS[info["algo"]],
        "variant": fp["variants"][0],
        "obs_size": int(kernel.shape[0]),
        "action_size": int(head.shape[-1]),
        "action_low": np.asarray(low).tolist(),
        "action_high": np.asarray(high).tolist(),
        "hidden": list(fields["hidden"]),
        **{b: fields[b] for b in BODY if b in fields},
        "seed": numbers[lane],
        "final_success": float(success[lane]),
        "diverged": bool(diverged[lane]),
        "env_step": int(tree["env_step"][k]),
        "checkpoint": os.path.basename(ckpt_path),
        "run_dir": str(run.resolve()),
        "git_commit": _git_commit(),
    }
    _check_fits(build_agent(meta), _nest(params), meta, run)  # before anything is written
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(buf := io.BytesIO(), **params)
    meta["npz_sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    _write_atomic(out, buf.getvalue())
    _write_atomic(out.with_suffix(".json"), json.dumps(meta, indent=2).encode())
    return meta


def load_policy(path):
    """(policy, meta) of an exported actor (the .npz or its .json): ``policy(obs [..., obs_size]) -> action``,
    pure (jit, vmap); a wrong obs size raises ValueError."""
    npz = pathlib.Path(path).with_suffix(".npz")
    try:
        meta = json.loads(npz.with_suffix(".json").read_text())
        blob = npz.read_bytes()
    except (OSError, ValueError):
        raise ValueError(f"{npz}: no readable exported actor (.npz with its .json)") from None
    if meta.get("format") != FORMAT:
        raise ValueError(f"{npz}: format {meta.get('format')!r}, this code reads {FORMAT!r}")
    if hashlib.sha256(blob).hexdigest() != meta.get("npz_sha256"):
        raise ValueError(f"{npz}: sha256 differs from its .json's (the two files do not belong together)")
    with np.load(npz) as arrays:
        params = _nest({key: jnp.asarray(arrays[key], jnp.float32) for key in arrays.files})
    _check_fits(agent := build_agent(meta), params, meta, npz)
    obs_size = meta["obs_size"]

    def policy(obs):
        obs = jnp.asarray(obs, jnp.float32)
        try:
            chex.assert_axis_dimension(obs, -1, obs_size)
        except AssertionError:
            raise ValueError(f"observations of shape {obs.shape}: the last axis must have size {obs_size}") from None
        return agent.eval_policy(params, obs, None)

    return policy, meta


__all__ = ["FORMAT", "export_actor", "load_policy", "best_seed", "agent_config", "build_agent"]
