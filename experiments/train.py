"""``rdrl train``: one variant (or plain SAC/TD3) on one task, every seed vmapped and sharded over all devices.

  rdrl train --variant demos-prefill-bc-none --task PickCube --robot panda --demos demos.h5 --seeds 4 --steps 100000
  rdrl train --algo td3 --task PointReach --seeds 4          # the plain online agents, without the variant grid
  rdrl train --algo td3 --variant demos-prefill-none-ibrl --task PickCube --demos demos.h5   # a variant on TD3

Writes into ``--out``: ``run.json`` (what defines the run; ``--resume`` checks it), ``checkpoints/`` (orbax,
the whole run state at every evaluation by default), ``tb/`` (TensorBoard), ``curves.csv`` (the tidy table:
variant, task, robot, seed, env_step, eval_success, eval_return, diverged) and ``summary.json`` (per-seed
finals, aggregates over the seeds that did not diverge, rates, wall time). Every input is checked before the
first file is written; bad input prints one line and exits 2. ``--resume`` continues from the latest good
checkpoint and gives the same result as a run that was never stopped.
"""

from __future__ import annotations

import argparse
import pathlib

from experiments.common import CliError, add_common_args, add_run_args, check_positive, check_wandb, preset_default
from experiments.execute import execute

# Small defaults for the CPU toy task; the cube tasks use the paper's numbers.
PRESETS = {
    # lr 1e-3 (not the paper's 3e-4) so that the toy task visibly learns within the CPU main job. Batch 64 and
    # 9,920 steps (5 evaluation intervals of 1,984) reach the same final success as the earlier batch 128 and
    # 12,000 steps (13,888 scheduled): 1.00 on all 4 seeds of the quick start, with about a third of the compute
    # (a newcomer's first run should finish in minutes).
    "PointReach": dict(hidden=(64, 64), batch_size=64, learning_starts=1_000, eval_every=2_000, steps=9_920,
                       buffer_capacity=100_000, lr=1e-3, pretrain_steps=2_000, pretrain_eval_every=1_000),
    "default": dict(hidden=(256, 256, 256), batch_size=1024, learning_starts=5_000, eval_every=5_000,
                    steps=1_000_000, buffer_capacity=500_000, lr=3e-4, pretrain_steps=50_000,
                    pretrain_eval_every=5_000),
}


def add_train_args(p, *, variant=True) -> None:
    add_common_args(p, PRESETS)
    add_run_args(p)
    if variant:
        p.add_argument("--variant", default=None,
                       help="a variant name <source>-<usage>-<pretrain>-<mixer> (rdrl variants lists them); "
                            "default: plain --algo")
        p.add_argument("--demos", default=None,
                       help="ManiSkill .h5 demonstrations, needed by every variant but SAC (default: none)")
        p.add_argument("--demo-filter", default=None,
                       help="one filter by return for every use of the demos: all | topX, e.g. top15 (default: "
                            "per use, as the reference: top15 for the BC prior, top10 for Gaussian BC, all for "
                            "CQL / Cal-QL / MCQ and the demos ring; each capped at the file's newest 10,000 "
                            "transitions)")
        p.add_argument("--pretrain-store", default=None, metavar="DIR",
                       help="reuse pretrainings stored in DIR by earlier runs and store the new ones there (same "
                            "method, data, seeds, env, code and device -> the same bits; rdrl_jax.pretrain_store); "
                            "default: pretrain in this run only")
        p.add_argument("--pretrain-steps", type=int, default=None,
                       help=f"offline pretraining gradient steps ({preset_default(PRESETS, 'pretrain_steps')})")
        p.add_argument("--prior-steps", type=int, default=None,
                       help=f"BC prior gradient steps of the mixers ({preset_default(PRESETS, 'pretrain_steps')})")
        p.add_argument("--hparams", nargs="+", default=None, metavar="NAME=V1,V2",
                       help="a grid of traced hyperparameters run as extra lanes of the same program, e.g. "
                            "critic_lr=3e-4,1e-3 gamma=0.8,0.9 (the product: 4 points x seeds lanes per variant); "
                            "names: gamma tau actor_lr critic_lr alpha_lr bc_alpha bc_weight (td3: no alpha_lr) "
                            "(default: none, the variant's own values)")
        p.add_argument("--mcq-policy", choices=["bc", "mcq"], default="bc",
                       help="the policy an mcq variant starts from: the BC policy (Gaussian BC for sac, BC_DET for "
                            "td3), as the reference code and the paper (default), or MCQ's own Q-maximising actor")
    p.add_argument("--algo", default="sac",
                   help="sac | td3: the online agent, alone or under --variant's strategies (TD3 versions of IBRL, "
                        "CHEQ, residual RL, prefill, aux-BC) (default %(default)s)")
    p.add_argument("--warmup", choices=["policy", "uniform"], default="policy",
                   help="who acts before --learning-starts: the variant's own (pretrained, mixed or fresh) policy "
                        "from step 0, as the reference code (default), or uniform actions, as the paper's text")
    p.add_argument("--utd", type=float, default=None, help="gradient steps per env step (default 1; prefill 5)")
    p.add_argument("--num-critics", type=int, default=None, help="critic ensemble (default 2; prefill 5)")
    p.add_argument("--horizon", type=int, default=3, help="h of the h-step slice targets (default 3)")
    p.add_argument("--gamma", type=float, default=0.8, help="discount factor (default %(default)s, the paper's)")
    p.add_argument("--lr", type=float, default=None,
                   help=f"learning rate of actor, critics and temperature ({preset_default(PRESETS, 'lr')})")


def build_parser(sub=None) -> argparse.ArgumentParser:
    desc = "One variant (or --algo sac|td3) on one task; seeds vmapped and sharded over all devices; restartable."
    p = sub.add_parser("train", help=desc, description=desc) if sub else argparse.ArgumentParser("rdrl train")
    add_train_args(p)
    p.add_argument("--seed-index", type=int, default=None, metavar="K",
                   help="run only seed K of the --seeds seeds, with the key it has in the whole run (a long study "
                        "arm runs seed by seed: rdrl arm); default: all of them")
    p.add_argument("--from-checkpoint", default=None, metavar="DIR",
                   help="continue the run from an export of its checkpoint (rdrl checkpoint export), e.g. one "
                        "brought from another machine: written into --out, then resumed; refused when it is "
                        "another run's (default: none)")
    p.set_defaults(func=run)
    return p


def make_env(task, robot):
    import envs

    try:
        return envs.make(task, robot)
    except ValueError as e:
        raise CliError(str(e)) from None


def settings(args) -> dict:
    """The one preset resolver: every value a flag sets or the task's preset (``PRESETS``) fills in, by the
    names ``rdrl_jax.variants.make_config`` and ``TrainConfig`` use; ``eval_envs`` / ``eval_steps`` only if
    given (their defaults are the config's)."""
    pr = PRESETS.get(args.task, PRESETS["default"])
    s = dict(hidden=tuple(args.hidden) if args.hidden else pr["hidden"],
             batch_size=args.batch_size or pr["batch_size"], num_envs=args.num_envs,
             learning_starts=pr["learning_starts"] if args.learning_starts is None else args.learning_starts,
             eval_every=args.eval_every or pr["eval_every"],
             buffer_capacity=args.buffer_capacity or pr["buffer_capacity"],
             lr=args.lr or pr["lr"], steps=args.steps or pr["steps"],
             pretrain_steps=getattr(args, "pretrain_steps", None) or pr["pretrain_steps"],
             prior_steps=getattr(args, "prior_steps", None) or pr["pretrain_steps"],
             pretrain_eval_every=pr["pretrain_eval_every"], warmup=getattr(args, "warmup", "policy"),
             compute_dtype=getattr(args, "compute_dtype", "float32"), mlp_kernel=getattr(args, "mlp_kernel", "xla"))
    for name in ("eval_envs", "eval_steps"):
        if getattr(args, name, None):
            s[name] = getattr(args, name)
    return s


def train_config(args):
    from rdrl_jax.train import TrainConfig

    s = settings(args)
    kw = {k: s[k] for k in ("num_envs", "warmup", "learning_starts", "eval_every", "buffer_capacity", "eval_envs",
                            "eval_steps") if k in s}
    try:
        return TrainConfig(utd=args.utd or 1.0, **kw)
    except ValueError as e:
        raise CliError(str(e)) from None


def make_configs(args):
    """``--algo`` path: (agent class, agent config, TrainConfig, steps); raises CliError on bad input."""
    from rdrl_jax.agents import ALGORITHMS

    if args.algo not in ALGORITHMS:
        raise CliError(f"unknown algorithm {args.algo!r}; valid: {', '.join(ALGORITHMS)}")
    s = settings(args)
    agent_cls, config_cls = ALGORITHMS[args.algo]
    lr = {"actor_lr": s["lr"], "critic_lr": s["lr"]}
    if args.algo == "sac":
        lr["alpha_lr"] = s["lr"]
    agent_cfg = config_cls(hidden=s["hidden"], num_critics=args.num_critics or 2, gamma=args.gamma,
                           batch_size=s["batch_size"], horizon=args.horizon, compute_dtype=s["compute_dtype"],
                           mlp_kernel=s["mlp_kernel"], **lr)
    return agent_cls, agent_cfg, train_config(args), s["steps"]


def check_args(args) -> None:
    check_positive(args, "seeds", "steps", "num_envs", "batch_size", "eval_every", "eval_envs", "eval_steps",
                   "buffer_capacity", "num_critics", "pretrain_steps", "prior_steps")
    if args.hidden is not None and any(h < 1 for h in args.hidden):
        raise CliError(f"--hidden widths must be positive, got {args.hidden}")
    index = getattr(args, "seed_index", None)
    if index is not None and not 0 <= index < args.seeds:
        raise CliError(f"--seed-index {index} is not one of the {args.seeds} seeds (0 .. {args.seeds - 1})")
    if args.checkpoint_every < 0:
        raise CliError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
    check_wandb(args)


def algo_job(args, out: pathlib.Path):
    """The ``--algo`` job (no ``--variant``): ``rdrl_jax.jobs.algo_job`` from the flags."""
    from rdrl_jax import jobs

    agent_cls, agent_cfg, train_cfg, steps = make_configs(args)
    env = make_env(args.task, args.robot)
    return jobs.algo_job(out, args.task, args.robot, env, agent_cls, agent_cfg, train_cfg, steps, args.seed,
                         args.seeds, args.algo, seed_index=getattr(args, "seed_index", None))


# --- variants ---------------------------------------------------------------------------------------


def variant_overrides(args) -> dict:
    """Keyword arguments of ``rdrl_jax.variants.make_config`` from the flags and the task's preset."""
    kw = settings(args)
    lr = kw.pop("lr")
    del kw["steps"]
    kw.update(num_critics=args.num_critics, utd=args.utd, horizon=args.horizon, gamma=args.gamma,
              algo=getattr(args, "algo", "sac"), mcq_policy=getattr(args, "mcq_policy", "bc"),
              actor_lr=lr, critic_lr=lr, alpha_lr=lr)
    kw["pretrain_eval_every"] = min(kw["pretrain_eval_every"], kw["pretrain_steps"], kw["prior_steps"])
    return kw


def hparam_points(args) -> list[dict]:
    """The ``--hparams`` grid as a list of points ({name: value}); [{}] without the flag."""
    import itertools

    from rdrl_jax.variants import ALGOS

    traced = ALGOS.get(getattr(args, "algo", "sac"), ALGOS["sac"])[0].TRACED
    specs = getattr(args, "hparams", None) or []
    axes = {}
    for spec in specs:
        name, sep, values = spec.partition("=")
        if not sep or not values:
            raise CliError(f"--hparams {spec!r}: write NAME=V1,V2,... (e.g. critic_lr=3e-4,1e-3)")
        if name not in traced:
            raise CliError(f"--hparams: {name!r} is not a traced hyperparameter; valid: {', '.join(traced)}")
        if name in axes:
            raise CliError(f"--hparams: {name} given twice")
        try:
            axes[name] = [float(v) for v in values.split(",")]
        except ValueError:
            raise CliError(f"--hparams {spec!r}: values must be numbers") from None
        if len(set(axes[name])) != len(axes[name]):
            raise CliError(f"--hparams {spec!r}: repeated value")
    return [dict(zip(axes, combo)) for combo in itertools.product(*axes.values())] or [{}]


def entry_configs(names: list, args, points: list | None = None) -> tuple[list, list]:
    """(entries, configs): the job's (variant, hyperparameter point) pairs and their configs, not harmonised.

    ``points``: one hyperparameter point per name (paired); default: every name x the ``--hparams`` grid.
    """
    from rdrl_jax import variants

    if points is None:
        entries = [(n, p) for n in names for p in hparam_points(args)]
    else:
        entries = list(zip(names, points, strict=True))
    return entries, [variants.with_hparams(variant_config(n, args), **p) for n, p in entries]


def expanded_configs(names: list, args, points: list | None = None) -> tuple[list, list, list]:
    """(names, point labels, configs) of the job's entries (``entry_configs``), harmonised to share one program."""
    from rdrl_jax import jobs, variants

    entries, configs = entry_configs(names, args, points)
    return [n for n, _ in entries], [jobs.point_label(p) for _, p in entries], variants.harmonise(configs)


def variant_config(name: str, args):
    from rdrl_jax import variants

    try:
        return variants.make_config(name, **variant_overrides(args))
    except (ValueError, TypeError) as e:
        raise CliError(f"variant {name!r}: {str(e).splitlines()[0]}") from None


def load_demos(args, env, gamma: float, episode_length: int, needed: bool, max_transitions: int | None = None):
    """The demonstrations as a ``variants.DemoSets`` (one filtered, capped dataset per use) plus what the file
    holds, checked against the env; (None, None) without ``--demos``.

    Each use reads the reference's dataset by default (``variants.demo_sets``); ``--demo-filter`` overrides the
    filter of every use. ``max_transitions``: the cap (default: the 10,000-transition offline buffer).
    """
    import os

    from rdrl_jax import data, strategies, variants

    if args.demos is None:
        if needed:
            raise CliError("this variant learns from demonstrations: pass --demos FILE.h5 (rdrl demos writes one)")
        return None, None
    cap = strategies.OFFLINE_CAPACITY if max_transitions is None else max_transitions
    try:
        data.parse_filter(args.demo_filter)  # a bad filter is named before the file is read
        traj = data.read_h5(args.demos, obs_size=env.observation_size, action_size=env.action_size)
        sets = variants.demo_sets(traj, gamma=gamma, episode_length=episode_length, filter=args.demo_filter,
                                  max_transitions=cap)
    except (data.DatasetError, ValueError) as e:
        raise CliError(f"--demos: {str(e).splitlines()[0]}") from None
    info = {"path": os.path.abspath(args.demos), "file_episodes": traj.num_episodes,
            "file_transitions": traj.num_transitions, "filter_override": args.demo_filter,
            "max_transitions": cap, "selection": "the file's newest episodes after the filter (rdrl_jax.data."
                                                 "newest_episodes)"}
    return sets, info


def variants_job(args, out: pathlib.Path, names: list, env=None, demos=None, cache=None, points=None):
    """``rdrl_jax.jobs.variants_job`` from the flags: variants (x hyperparameter points) sharing one program.

    ``points``: one point per name (what ``rdrl sweep`` passes for its groups); default: each name x the
    ``--hparams`` grid. ``env`` / ``demos`` / ``cache``: shared by the jobs of a sweep.
    """
    from rdrl_jax import jobs
    from rdrl_jax.variant_names import SAC

    entry_names, labels, configs = expanded_configs(names, args, points)
    try:
        jobs.check_one_program(names, configs)
    except ValueError as e:
        raise CliError(str(e)) from None
    env = env or make_env(args.task, args.robot)
    c0 = configs[0]
    if demos is None:
        demos = load_demos(args, env, c0.agent.gamma, c0.train.episode_length, needed=any(n != SAC for n in names),
                           max_transitions=c0.offline_capacity)
    return jobs.variants_job(out, args.task, args.robot, env, entry_names, labels, configs, demos,
                             settings(args)["steps"], args.seed, args.seeds, cache, progress=pretrain_progress(),
                             store=pretrain_store(args), seed_index=getattr(args, "seed_index", None))


def pretrain_store(args):
    """The ``--pretrain-store`` directory as a store that reports its hits and misses on stdout, or None."""
    if not getattr(args, "pretrain_store", None):
        return None
    from rdrl_jax.pretrain_store import PretrainStore

    return PretrainStore(args.pretrain_store, log=lambda msg: print(msg, flush=True))


def pretrain_progress():
    """A ``variants.prepare`` progress callback printing one line per pretraining evaluation, with elapsed time."""
    import time

    t0 = time.time()

    def show(method: str, step: int, steps: int, returns) -> None:
        print(f"pretraining {method}: {step:,} of {steps:,} gradient steps, eval return {float(returns.mean()):.2f} "
              f"(mean of {len(returns)} seeds), {time.time() - t0:.0f} s", flush=True)

    return show


def run(args) -> int:
    check_args(args)
    out = pathlib.Path(args.out)
    if args.variant is None:
        if getattr(args, "hparams", None):
            raise CliError("--hparams needs --variant (e.g. --variant none-none-none-none for plain SAC)")
        job = algo_job(args, out)
    else:
        job = variants_job(args, out, [args.variant])
    execute(job, args)
    return 0
