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

The flags are read once (:func:`run_config`) into the run's config, ``rdrl_jax.config.RunConfig`` (what is
computed; its defaults and the task presets are ``rdrl_jax.defaults``'), and ``execute.RunOptions`` (how it is
run); the job is built from the config alone (``rdrl_jax.jobs``).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from experiments.errors import CliError
from experiments.execute import RunOptions, add_run_args, execute
from rdrl_jax import defaults
from rdrl_jax.config import RunConfig
from rdrl_jax.defaults import preset_help


def add_config_args(p, *, variant=True) -> None:
    """The flags of a run's config (``rdrl_jax.config.RunConfig``); every default named is ``rdrl_jax.defaults``'."""
    p.add_argument(
        "--task", default=RunConfig.task, help="PickCube | PushCube | StackCube | PointReach (default %(default)s)"
    )
    p.add_argument(
        "--robot", default=RunConfig.robot, help="panda | xarm6, ignored by PointReach (default %(default)s)"
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=RunConfig.seeds,
        help="number of seeds, vmapped in one program (default %(default)s)",
    )
    p.add_argument("--seed", type=int, default=RunConfig.seed, help="base PRNG seed (default %(default)s)")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"online env steps per seed, rounded up to whole evaluation intervals ({preset_help('steps')})",
    )
    p.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help=f"training envs per seed, stepped in parallel; must divide the {defaults.STEPS_PER_ITERATION} "
        f"transitions collected between update bursts (default {defaults.NUM_ENVS})",
    )
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=None,
        help=f"hidden layer widths of actor and critics ({preset_help('hidden')})",
    )
    p.add_argument(
        "--compute-dtype",
        choices=["float32", "bfloat16"],
        default=None,
        help="hidden layers' compute dtype for the online learner (bfloat16: mixed precision; "
        "parameters, LayerNorm statistics and outputs stay float32; default "
        f"{defaults.COMPUTE_DTYPE})",
    )
    p.add_argument(
        "--mlp-kernel",
        choices=["xla", "pallas"],
        default=None,
        help="how actor and critic MLPs run: xla (flax layers) or pallas (fused Pallas kernels, float32 "
        f"Mish + LayerNorm bodies only; interpret mode without a GPU; default {defaults.MLP_KERNEL})",
    )
    p.add_argument(
        "--batch-size", type=int, default=None, help=f"replay slices per gradient step ({preset_help('batch_size')})"
    )
    p.add_argument(
        "--learning-starts",
        type=int,
        default=None,
        help=f"env steps collected before the first update ({preset_help('learning_starts')})",
    )
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help=f"env steps between evaluations, rounded to whole {defaults.STEPS_PER_ITERATION}-step "
        f"iterations ({preset_help('eval_every')})",
    )
    p.add_argument(
        "--buffer-capacity",
        type=int,
        default=None,
        help=f"replay capacity in transitions ({preset_help('buffer_capacity')})",
    )
    p.add_argument(
        "--eval-envs", type=int, default=None, help=f"evaluation envs per seed (default {defaults.EVAL_ENVS})"
    )
    p.add_argument(
        "--eval-steps", type=int, default=None, help=f"steps of an evaluation rollout (default {defaults.EVAL_STEPS})"
    )
    if variant:
        p.add_argument(
            "--variant",
            default=None,
            help="a variant name <source>-<usage>-<pretrain>-<mixer> (rdrl variants lists them); default: plain --algo",
        )
        p.add_argument(
            "--demos",
            default=None,
            help="ManiSkill .h5 demonstrations, needed by every variant but SAC (default: none)",
        )
        p.add_argument(
            "--demo-filter",
            default=None,
            help="one filter by return for every use of the demos: all | topX, e.g. top15 (default: "
            "per use, as the reference: top15 for the BC prior, top10 for Gaussian BC, all for "
            "CQL / Cal-QL / MCQ and the demos ring; each capped at the file's newest "
            f"{defaults.OFFLINE_CAPACITY:,} transitions)",
        )
        p.add_argument(
            "--pretrain-store",
            default=None,
            metavar="DIR",
            help="reuse pretrainings stored in DIR by earlier runs and store the new ones there (same "
            "method, data, seeds, env, code and device -> the same bits; rdrl_jax.pretrain_store); "
            "default: pretrain in this run only",
        )
        p.add_argument(
            "--pretrain-steps",
            type=int,
            default=None,
            help=f"offline pretraining gradient steps ({preset_help('pretrain_steps')})",
        )
        p.add_argument(
            "--prior-steps",
            type=int,
            default=None,
            help=f"BC prior gradient steps of the mixers ({preset_help('pretrain_steps')})",
        )
        p.add_argument(
            "--hparams",
            nargs="+",
            default=None,
            metavar="NAME=V1,V2",
            help="a grid of traced hyperparameters run as extra lanes of the same program, e.g. "
            "critic_lr=3e-4,1e-3 gamma=0.8,0.9 (the product: 4 points x seeds lanes per variant); "
            "names: gamma tau actor_lr critic_lr alpha_lr bc_alpha bc_weight (td3: no alpha_lr) "
            "(default: none, the variant's own values)",
        )
        p.add_argument(
            "--mcq-policy",
            choices=["bc", "mcq"],
            default=None,
            help="the policy an mcq variant starts from: the BC policy (Gaussian BC for sac, BC_DET for "
            f"td3), as the reference code and the paper (default {defaults.MCQ_POLICY}), or MCQ's own "
            "Q-maximising actor",
        )
    p.add_argument(
        "--algo",
        default=None,
        help="sac | td3: the online agent, alone or under --variant's strategies (TD3 versions of IBRL, "
        f"CHEQ, residual RL, prefill, aux-BC) (default {defaults.ALGO})",
    )
    p.add_argument(
        "--warmup",
        choices=["policy", "uniform"],
        default=None,
        help="who acts before --learning-starts: the variant's own (pretrained, mixed or fresh) policy "
        f"from step 0, as the reference code (default {defaults.WARMUP}), or uniform actions, as the "
        "paper's text",
    )
    p.add_argument(
        "--utd",
        type=float,
        default=None,
        help=f"gradient steps per env step (default {defaults.UTD:g}; prefill {defaults.PREFILL_UTD:g})",
    )
    p.add_argument(
        "--num-critics",
        type=int,
        default=None,
        help=f"critic ensemble (default {defaults.NUM_CRITICS}; prefill {defaults.PREFILL_CRITICS})",
    )
    p.add_argument(
        "--horizon", type=int, default=None, help=f"h of the h-step slice targets (default {defaults.HORIZON})"
    )
    p.add_argument("--gamma", type=float, default=None, help=f"discount factor (default {defaults.GAMMA}, the paper's)")
    p.add_argument(
        "--lr", type=float, default=None, help=f"learning rate of actor, critics and temperature ({preset_help('lr')})"
    )


def add_train_args(p, *, variant=True) -> None:
    """A run's config flags and the flags of how it is executed (``execute.add_run_args``)."""
    add_config_args(p, variant=variant)
    add_run_args(p)


def build_parser(sub=None) -> argparse.ArgumentParser:
    desc = "One variant (or --algo sac|td3) on one task; seeds vmapped and sharded over all devices; restartable."
    p = sub.add_parser("train", help=desc, description=desc) if sub else argparse.ArgumentParser("rdrl train")
    add_train_args(p)
    p.add_argument(
        "--seed-index",
        type=int,
        default=None,
        metavar="K",
        help="run only seed K of the --seeds seeds, with the key it has in the whole run (a long study "
        "arm runs seed by seed: rdrl arm); default: all of them",
    )
    p.add_argument(
        "--from-checkpoint",
        default=None,
        metavar="DIR",
        help="continue the run from an export of its checkpoint (rdrl checkpoint export), e.g. one "
        "brought from another machine: written into --out, then resumed; refused when it is "
        "another run's (default: none)",
    )
    p.set_defaults(func=run)
    return p


# --- flags -> the run's config, once ------------------------------------------------------------------

CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(RunConfig))


def run_config(args, **fields) -> RunConfig:
    """The run's config from parsed flags (a flag left out: the config's default); ``fields`` override them
    (``rdrl sweep``: each setting's task, robot and demos)."""
    given = {k: getattr(args, k) for k in CONFIG_FIELDS if getattr(args, k, None) is not None}
    variant = getattr(args, "variant", None)
    given["variants"] = (variant,) if variant else tuple(dict.fromkeys(getattr(args, "variants", None) or ()))
    given["hparams"] = hparam_axes(getattr(args, "hparams", None), fields.get("algo", given.get("algo")))
    return RunConfig(**{**given, **fields})


def given_flags(argv: list[str]) -> tuple[dict, dict]:
    """(config fields, run options) that ``argv`` (``rdrl train`` flags, e.g. a study's ``train_args``) sets,
    nothing else: a flag it leaves out is absent, not defaulted."""
    parser = build_parser()
    parsed = vars(parser.parse_args(argv))
    flags = {a.split("=", 1)[0] for a in argv if a.startswith("--")}
    given = {a.dest: parsed[a.dest] for a in parser._actions if flags & set(a.option_strings)}
    options = {f.name for f in dataclasses.fields(RunOptions)}
    if "hparams" in given:
        given["hparams"] = hparam_axes(given["hparams"], given.get("algo"))
    return {k: v for k, v in given.items() if k not in options}, {k: v for k, v in given.items() if k in options}


def check_args(args) -> None:
    """Bad values of the flags, named by their flags, before anything is built."""
    for name in (
        "seeds",
        "steps",
        "num_envs",
        "batch_size",
        "eval_every",
        "eval_envs",
        "eval_steps",
        "buffer_capacity",
        "num_critics",
        "pretrain_steps",
        "prior_steps",
    ):
        v = getattr(args, name, None)
        if v is not None and v < 1:
            raise CliError(f"--{name.replace('_', '-')} must be a positive integer, got {v}")
    if args.hidden is not None and any(h < 1 for h in args.hidden):
        raise CliError(f"--hidden widths must be positive, got {args.hidden}")
    index = getattr(args, "seed_index", None)
    if index is not None and not 0 <= index < args.seeds:
        raise CliError(f"--seed-index {index} is not one of the {args.seeds} seeds (0 .. {args.seeds - 1})")
    if args.checkpoint_every < 0:
        raise CliError(f"--checkpoint-every must be >= 0, got {args.checkpoint_every}")
    if getattr(args, "wandb", False):
        import importlib.util

        if importlib.util.find_spec("wandb") is None:
            raise CliError("--wandb: wandb is not installed (pip install wandb), or leave --wandb off")


def hparam_axes(specs: list | None, algo: str | None = None) -> tuple:
    """The ``--hparams`` grid (``NAME=V1,V2`` each) as ``RunConfig.hparams``: ((name, (values...)), ...)."""
    from rdrl_jax.variants import ALGOS

    traced = ALGOS.get(algo or defaults.ALGO, ALGOS[defaults.ALGO])[0].TRACED
    axes = {}
    for spec in specs or []:
        name, sep, values = spec.partition("=")
        if not sep or not values:
            raise CliError(f"--hparams {spec!r}: write NAME=V1,V2,... (e.g. critic_lr=3e-4,1e-3)")
        if name not in traced:
            raise CliError(f"--hparams: {name!r} is not a traced hyperparameter; valid: {', '.join(traced)}")
        if name in axes:
            raise CliError(f"--hparams: {name} given twice")
        try:
            axes[name] = tuple(float(v) for v in values.split(","))
        except ValueError:
            raise CliError(f"--hparams {spec!r}: values must be numbers") from None
        if len(set(axes[name])) != len(axes[name]):
            raise CliError(f"--hparams {spec!r}: repeated value")
    return tuple(axes.items())


def hparam_points(args) -> list[dict]:
    """The ``--hparams`` grid as a list of points ({name: value}); [{}] without the flag."""
    return RunConfig(hparams=hparam_axes(getattr(args, "hparams", None), getattr(args, "algo", None))).points()


# --- the config -> a job ---------------------------------------------------------------------------------


def make_env(task, robot):
    import envs

    try:
        return envs.make(task, robot)
    except ValueError as e:
        raise CliError(str(e)) from None


def algo_job(config: RunConfig, out: pathlib.Path):
    """The ``--algo`` job (no ``--variant``): ``rdrl_jax.jobs.algo_job``."""
    from rdrl_jax import jobs

    env = make_env(config.task, config.robot)
    try:
        return jobs.algo_job(config, env, out)
    except ValueError as e:
        raise CliError(str(e)) from None


def entry_configs(config: RunConfig, entries: list | None = None) -> list:
    """The configs of the entries (``rdrl_jax.jobs.entry_configs``); CliError naming the first bad one."""
    from rdrl_jax import jobs

    try:
        return jobs.entry_configs(config, entries)[2]
    except ValueError as e:
        raise CliError(str(e)) from None


def load_demos(config: RunConfig, env, gamma: float, episode_length: int, max_transitions: int | None = None):
    """The demonstrations of ``config`` as a ``variants.DemoSets`` (one filtered, capped dataset per use) plus what
    the file holds, checked against the env; (None, None) without any.

    Each use reads the reference's dataset by default (``variants.demo_sets``); ``--demo-filter`` overrides the
    filter of every use. ``max_transitions``: the cap (default: the 10,000-transition offline buffer).
    """
    import os

    from rdrl_jax import data, variants

    if config.demos is None:
        if config.needs_demos:
            raise CliError("this variant learns from demonstrations: pass --demos FILE.h5 (rdrl demos writes one)")
        return None, None
    cap = defaults.OFFLINE_CAPACITY if max_transitions is None else max_transitions
    try:
        data.parse_filter(config.demo_filter)  # a bad filter is named before the file is read
        traj = data.read_h5(config.demos, obs_size=env.observation_size, action_size=env.action_size)
        sets = variants.demo_sets(
            traj, gamma=gamma, episode_length=episode_length, filter=config.demo_filter, max_transitions=cap
        )
    except (data.DatasetError, ValueError) as e:
        raise CliError(f"--demos: {str(e).splitlines()[0]}") from None
    info = {
        "path": os.path.abspath(config.demos),
        "file_episodes": traj.num_episodes,
        "file_transitions": traj.num_transitions,
        "filter_override": config.demo_filter,
        "max_transitions": cap,
        "selection": "the file's newest episodes after the filter (rdrl_jax.data.newest_episodes)",
    }
    return sets, info


def variants_job(
    config: RunConfig, options: RunOptions, out: pathlib.Path, env=None, demos=None, cache=None, entries=None
):
    """``rdrl_jax.jobs.variants_job`` of the config's variants (x hyperparameter points), sharing one program.

    ``entries``: (variant, point) pairs (what ``rdrl sweep`` passes for its groups); default: every variant x the
    ``--hparams`` grid. ``env`` / ``demos`` / ``cache``: shared by the jobs of a sweep.
    """
    from rdrl_jax import jobs

    c0 = entry_configs(config, entries)[0]  # bad names and settings are named before anything is built
    env = env or make_env(config.task, config.robot)
    if demos is None:
        demos = load_demos(config, env, c0.agent.gamma, c0.train.episode_length, max_transitions=c0.offline_capacity)
    try:
        return jobs.variants_job(
            config, env, out, demos, entries, cache, progress=pretrain_progress(), store=pretrain_store(options)
        )
    except ValueError as e:
        raise CliError(str(e)) from None


def pretrain_store(options: RunOptions):
    """The ``--pretrain-store`` directory as a store that reports its hits and misses on stdout, or None."""
    if not options.pretrain_store:
        return None
    from rdrl_jax.pretrain_store import PretrainStore

    return PretrainStore(options.pretrain_store, log=lambda msg: print(msg, flush=True))


def pretrain_progress():
    """A ``variants.prepare`` progress callback printing one line per pretraining evaluation, with elapsed time."""
    import time

    t0 = time.time()

    def show(method: str, step: int, steps: int, returns) -> None:
        print(
            f"pretraining {method}: {step:,} of {steps:,} gradient steps, eval return {float(returns.mean()):.2f} "
            f"(mean of {len(returns)} seeds), {time.time() - t0:.0f} s",
            flush=True,
        )

    return show


def train(config: RunConfig, options: RunOptions) -> int:
    """Builds the config's job and executes it (what ``rdrl train`` and a study arm run)."""
    out = pathlib.Path(options.out)
    if not config.variants:
        if config.hparams:
            raise CliError("--hparams needs --variant (e.g. --variant none-none-none-none for plain SAC)")
        job = algo_job(config, out)
    else:
        job = variants_job(config, options, out)
    execute(job, options)
    return 0


def run(args) -> int:
    check_args(args)
    return train(run_config(args), RunOptions.from_args(args))
