"""Jobs: everything one restartable run needs, built from configs (no flags, no files).

A :class:`Job` is one program: a trainer over ``lanes`` = seeds x stacked entries (a variant, or a variant at
one traced-hyperparameter point), its seed keys, the fingerprint a resume is checked against, and how to start
(``make_initial``: pretraining, rollouts) or resume (``abstract``: the initial state's shapes, without computing
it). A job is built from a run's config (``rdrl_jax.config.RunConfig``: what ``rdrl train``, ``rdrl sweep``,
``rdrl expert`` and a study arm resolve their inputs into) by :func:`algo_job` or :func:`variants_job`;
``experiments.execute`` runs it and writes its files.

Stacked entries share the seeds (entry i's lane s has the key of seed s), so comparisons between variants are
paired. ``seed_index`` runs one seed of ``seeds`` alone, with the key it has in the whole run: a study arm
too long for one stretch of device time is run seed by seed (``experiments.seed_parts``).
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from rdrl_jax import offline_data, replay, variants
from rdrl_jax.config import RunConfig
from rdrl_jax.driver import abstract_seeds, schedule, schedule_of
from rdrl_jax.loop import Curves, TrainConfig, Trainer, action_bounds


@dataclasses.dataclass
class Job:
    """One program to run: a trainer over ``lanes`` = seeds x stacked variants, plus how to start or resume it.

    ``make_initial`` is the expensive part (pretraining, rollouts) and only runs for a fresh start;
    ``abstract`` gives the shapes of the initial state for a resume without computing it.
    """

    out: pathlib.Path
    task: str
    robot: str
    variants: list  # the stacked variants' names (lane i belongs to variants[i // seeds])
    seeds: int
    seed: int
    steps: int
    trainer: Any
    seed_keys: Any  # [lanes]
    fingerprint: dict
    config: dict  # for summary.json
    make_initial: Callable[[], Any] = lambda: None
    abstract: Callable[[], Any] | None = None
    after: Callable[[Any, dict], None] | None = None  # extra outputs from the final state (the expert's buffer)
    hparams: list | None = None  # per entry of ``variants``: its traced-hyperparameter point as "k=v,..." or ""
    seed_index: int | None = None  # a job of one seed of ``seed_keys``' seeds: its number (tables and labels)

    @property
    def lanes(self) -> int:
        return len(self.variants) * self.seeds

    @property
    def points(self) -> list:
        return self.hparams or [""] * len(self.variants)

    @property
    def entries(self) -> list:
        """One label per stacked entry: the variant name, with its hyperparameter point in brackets if any."""
        return [entry_label(v, h) for v, h in zip(self.variants, self.points)]

    @property
    def seed_offset(self) -> int:
        """The first lane's seed number: 0, or the seed of a one-seed job."""
        return self.seed_index or 0

    @property
    def labels(self) -> list:
        seeds = range(self.seed_offset, self.seed_offset + self.seeds)
        if len(self.variants) == 1:
            return [f"seed_{s}" for s in seeds]
        return [f"{e}/seed_{s}" for e in self.entries for s in seeds]


def entry_label(name: str, point: str) -> str:
    """A stacked entry's name in tables and fingerprints: the variant, with its hyperparameter point if any."""
    return f"{name}[{point}]" if point else name


def point_label(point: dict) -> str:
    """A traced-hyperparameter point as "k=v,...": ``{"critic_lr": 1e-3}`` -> "critic_lr=0.001"."""
    return ",".join(f"{k}={v:g}" for k, v in point.items())


def seed_keys(seed: int, seeds: int, repeat: int = 1, index: int | None = None):
    """[repeat x seeds] keys: every stacked variant gets the same seeds (paired comparisons). ``index``: only
    seed ``index`` of the ``seeds`` (its key as in the whole run), [repeat x 1]."""
    keys = jax.random.split(jax.random.key(seed), seeds)
    if index is not None:
        if not 0 <= index < seeds:
            raise ValueError(f"seed index {index} is not one of the {seeds} seeds (0 .. {seeds - 1})")
        keys = keys[index : index + 1]
    return jnp.concatenate([keys] * repeat) if repeat > 1 else keys


def seed_part(fp: dict, seeds: int, seed_index: int | None) -> tuple[dict, int]:
    """(fingerprint, seeds in the program) of a job that runs ``seed_index`` alone (or all ``seeds`` for None);
    the fingerprint of a whole run is unchanged, so its checkpoints still resume."""
    if seed_index is None:
        return fp, seeds
    return {**fp, "seed_index": seed_index}, 1


def scheduled_steps(trainer: Trainer, steps: int) -> int:
    """The env steps a run of ``steps`` really takes: whole evaluation intervals (``driver.schedule``)."""
    return schedule(trainer, steps)[2]


def scheduled_steps_of(train_cfg: TrainConfig, steps: int) -> int:
    """``scheduled_steps`` from a TrainConfig alone (whole evaluation intervals), without building a trainer."""
    return schedule_of(train_cfg, steps)[2]


def lanes_of(curves: Curves, i: int, seeds: int) -> Curves:
    """Entry ``i``'s lanes (its ``seeds`` seeds) of a stacked run's curves."""
    sl = slice(i * seeds, (i + 1) * seeds)
    once = None if curves.success_once is None else curves.success_once[sl]
    return Curves(curves.env_step, curves.success[sl], curves.ret[sl], curves.diverged[sl], once)


def algo_job(config: RunConfig, env, out: pathlib.Path) -> Job:
    """The plain online agent ``config.algo`` ("sac" | "td3") without the variant grid."""
    agent_cls, agent_cfg = config.agent_config()
    train_cfg = config.train_config()
    low, high = action_bounds(env)
    agent = agent_cls.build(agent_cfg, env.observation_size, env.action_size, low, high)
    trainer = Trainer(env, agent, train_cfg)
    algo, seed, seeds = config.algo, config.seed, config.seeds
    variant = "none-none-none-none" if algo == "sac" else f"{algo}-baseline"
    keys = seed_keys(seed, seeds, index=config.seed_index)
    summary = {"algo": algo, "agent": dataclasses.asdict(agent_cfg), "train": dataclasses.asdict(train_cfg)}
    fp = {
        "kind": "algo",
        "variants": [variant],
        "task": config.task,
        "robot": config.robot,
        "seeds": seeds,
        "seed": seed,
        "steps": scheduled_steps(trainer, config.steps),
        "warmup": train_cfg.warmup,
        "config": repr((agent_cfg, train_cfg)),
    }
    fp, n = seed_part(fp, seeds, config.seed_index)
    return Job(
        out,
        config.task,
        config.robot,
        [variant],
        n,
        seed,
        config.steps,
        trainer,
        keys,
        fp,
        summary,
        abstract=lambda: abstract_seeds(trainer, keys),
        seed_index=config.seed_index,
    )


def demos_used(sets, info, configs) -> dict | None:
    """What run.json records about the demos: the file, and per use of these configs its filter, episodes and
    transitions (``online`` = the demos ring; pretraining methods by ``rdrl_jax.pretrain`` name; ``bc`` = the
    mixers' BC prior)."""
    if sets is None:
        return None
    uses = list(dict.fromkeys(u for c in configs for u in variants.demo_uses(c)))
    return {
        **info,
        "uses": {u: {k: v[k] for k in ("filter", "episodes", "transitions")} for u, v in sets.used(uses).items()},
    }


def offline_abstract(config, trainer, env, dataset, n: int):
    """The shapes of a variant's offline ring (stacked over ``n`` seeds), as ``variants.prepare`` builds it."""
    source = config.variant.source
    if source == "demos":
        return jax.eval_shape(
            lambda: offline_data.stack_seeds(
                offline_data.demo_buffer(variants.dataset_for(dataset, "online"), config.offline_capacity), n
            )
        )
    if source == "rollout":
        return jax.eval_shape(
            lambda: offline_data.stack_seeds(
                replay.init_buffer(
                    config.offline_capacity, config.train.episode_length, trainer.obs_size, env.action_size
                ),
                n,
            )
        )
    return None


def config_dict(c) -> dict:
    """A variant config as summary.json records it: the dataclass fields plus the variant's name."""
    d = dataclasses.asdict(c)
    d["variant"] = c.name
    return d


def check_one_program(names: list, configs: list) -> None:
    """Raises ValueError unless the configs share one program (``variants.program_key``) and can be stacked."""
    if len({variants.program_key(c) for c in configs}) != 1:
        raise ValueError(f"variants {list(dict.fromkeys(names))} do not share one program and cannot be stacked")


def entry_configs(config: RunConfig, entries: list | None = None) -> tuple[list, list, list]:
    """(names, point labels, configs) of the entries (default ``config.entries()``: every variant x every point),
    harmonised to share one program (``variants.harmonise``); ValueError naming the first entry without one."""
    entries = config.entries() if entries is None else entries
    configs = []
    for n, p in entries:
        try:
            configs.append(config.variant_config(n, p))
        except (ValueError, TypeError) as e:  # an invalid name or setting, in one line
            raise ValueError(f"variant {n!r}: {str(e).splitlines()[0]}") from None
    return [n for n, _ in entries], [point_label(p) for _, p in entries], variants.harmonise(configs)


def variants_job(
    config: RunConfig,
    env,
    out: pathlib.Path,
    demos,
    entries: list | None = None,
    cache: dict | None = None,
    progress=None,
    store=None,
) -> Job:
    """The variant entries of ``config`` (harmonised, one program: ``variants.harmonise``) stacked on the seed axis.

    ``entries``: (variant, hyperparameter point) pairs (default: every variant x every point, ``config.entries``);
    ``demos``: (``variants.DemoSets`` or None, what the file holds); ``cache``: pretraining results shared by the
    jobs of a sweep; ``progress``: ``variants.prepare``'s pretraining callback; ``store``: its pretraining store
    (or None). Raises ValueError if the entries do not share one program.
    """
    names, points, configs = entry_configs(config, entries)
    check_one_program(names, configs)
    seed, seeds, seed_index = config.seed, config.seeds, config.seed_index
    c0 = configs[0]
    if c0.algo != "sac":  # tables and reports keep TD3 rows apart from the SAC grid's: "td3:<variant>"
        names = [f"{c0.algo}:{n}" for n in names]
    dataset, demo_info = demos
    trainer = variants.build(c0, env)
    keys = seed_keys(seed, seeds, index=seed_index)
    all_keys = seed_keys(seed, seeds, len(configs), index=seed_index)
    cache = {} if cache is None else cache

    def make_initial():
        states = [
            variants.prepare(c, env, keys, dataset, trainer=trainer, cache=cache, progress=progress, store=store)[1]
            for c in configs
        ]
        return states[0] if len(states) == 1 else variants.concat_seeds(states)

    def abstract():
        one = [abstract_seeds(trainer, keys, offline_abstract(c, trainer, env, dataset, len(keys))) for c in configs]
        return one[0] if len(one) == 1 else jax.eval_shape(variants.concat_seeds, one)

    demo_fp = demos_used(dataset, demo_info, configs)
    labels = [entry_label(n, h) for n, h in zip(names, points)]
    fp = {
        "kind": "variants",
        "variants": labels,
        "task": config.task,
        "robot": config.robot,
        "seeds": seeds,
        "seed": seed,
        "steps": scheduled_steps(trainer, config.steps),
        "warmup": c0.train.warmup,
        "config": repr(list(configs)),
        "demos": demo_fp,
    }
    summary = {"variants": {e: config_dict(c) for e, c in zip(labels, configs)}, "demos": demo_fp}
    fp, n = seed_part(fp, seeds, seed_index)
    return Job(
        out,
        config.task,
        config.robot,
        names,
        n,
        seed,
        config.steps,
        trainer,
        all_keys,
        fp,
        summary,
        make_initial=make_initial,
        abstract=abstract,
        hparams=points,
        seed_index=seed_index,
    )
