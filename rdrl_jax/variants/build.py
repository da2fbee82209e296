"""A variant's trainer, its initial seed states and an in-process run: the agent built on an env, the
pretrainings its config plans (``config.pretrain_plan``) run once per (method, data, critics, steps, seeds) and
cached, the offline ring filled from the demos or from rollouts, the BC prior of the mixers."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from rdrl_jax import mixers, offline_data, replay
from rdrl_jax.agents import sac as sac_agent
from rdrl_jax.driver import train
from rdrl_jax.hybrid.sac import HybridTrainer
from rdrl_jax.loop import action_bounds, compiler_options
from rdrl_jax.offline_data import DemoSets, dataset_for
from rdrl_jax.variants.config import (
    PRIOR_METHOD,
    VariantConfig,
    agent_class,
    make_config,
    pretrain_critics,
    pretrain_plan,
    program_key,
    traced_hparams,
)
from rdrl_jax.variants.names import SAC


def build(config: VariantConfig, env) -> HybridTrainer:
    """The trainer (and through it the agent) of ``config`` on ``env``."""
    low, high = action_bounds(env)
    agent = agent_class(config).build(config.agent, env.observation_size, env.action_size, low, high)
    return HybridTrainer(env, agent, config.train, prefill=config.prefill, offline_batch=config.offline_batch)


_JIT_CACHE: dict = {}


def _cached(key, make):
    if key not in _JIT_CACHE:
        _JIT_CACHE[key] = make()
    return _JIT_CACHE[key]


def _pretrained(cache, method, env, dataset, seed_keys, steps, config: VariantConfig, progress=None, store=None):
    """``rdrl_jax.pretrain.pretrain`` once per (method, data, critics, steps, seeds) and cache (a dict shared by
    the caller); ``progress(method, step, steps, returns [S])`` after each of its evaluations; ``store``: a
    ``pretrain_store.PretrainStore`` consulted (and filled) before computing."""
    from rdrl_jax import pretrain as pt

    critics = pretrain_critics(method, config)
    tag = dataset.filters[method] if isinstance(dataset, DemoSets) else "given"
    key = (method, tag, critics, steps, int(jnp.shape(seed_keys)[0]), config.agent.hidden, config.pretrain_batch)
    if cache is not None and key in cache:
        return cache[key]
    kwargs = {
        "hidden": tuple(config.agent.hidden),
        "batch_size": config.pretrain_batch or config.agent.batch_size,
        "eval_every": config.pretrain_eval_every,
        "eval_envs": config.train.eval_envs,
        "eval_steps": config.train.eval_steps,
        **({} if critics is None else {"num_critics": critics}),
    }
    buffer = dataset_for(dataset, method)

    def compute():
        return pt.pretrain(
            method,
            env,
            buffer,
            seed_keys,
            steps,
            **kwargs,
            progress=None if progress is None else (lambda *a: progress(method, *a)),
        )

    if store is None:
        result = compute()
    else:
        from rdrl_jax import pretrain_store

        fp = pretrain_store.fingerprint(method, env, buffer, seed_keys, steps, kwargs)
        shape = {k: v for k, v in kwargs.items() if k not in ("eval_envs", "eval_steps")}
        result = store.get_or_run(fp, compute, lambda: pt.result_template(method, env, seed_keys, steps, **shape))
    if cache is not None:
        cache[key] = result
    return result


def prepare(
    config: VariantConfig,
    env,
    seed_keys,
    dataset: replay.EpisodeBuffer | DemoSets | None = None,
    *,
    trainer: HybridTrainer | None = None,
    cache: dict | None = None,
    progress=None,
    store=None,
):
    """Initial seed states [S] of a variant: pretrained networks, the BC prior, the offline buffer, rollouts.

    Args:
      dataset: the demonstrations, needed by every variant but SAC: a :class:`DemoSets` (each use reads its own
        filtered, capped dataset: what ``rdrl train`` passes) or one unbatched EpisodeBuffer of the env's episode
        length for every use (the prior and pretraining learn from it; ``demos`` puts it in the offline ring).
      cache: optional dict shared across calls: pretraining results are reused by variants with the same
        method, steps and number of seeds (same ``seed_keys`` -> same pretrained networks).
      progress: optional callable(method, step, steps, returns [S]) after each pretraining evaluation (the
        pretraining of one variant takes minutes on a GPU and an hour on a CPU).
      store: optional ``pretrain_store.PretrainStore``: pretrainings found there are loaded, the others stored.
    Returns:
      (trainer, SeedState stacked over seeds) ready for ``train(trainer, seed_keys, steps, initial=...)``.
    """
    from rdrl_jax import pretrain as pt

    v = config.variant
    trainer = trainer or build(config, env)
    agent = trainer.agent
    n = int(jnp.shape(seed_keys)[0])
    if v.name != SAC and dataset is None:
        raise ValueError(f"variant {v.name} needs a demonstration dataset")
    offline = None
    if v.source == "demos":
        ring = offline_data.demo_buffer(dataset_for(dataset, "online"), config.offline_capacity)
        offline = offline_data.stack_seeds(ring, n)
    elif v.source == "rollout":
        empty = replay.init_buffer(
            config.offline_capacity, config.train.episode_length, trainer.obs_size, env.action_size
        )
        offline = offline_data.stack_seeds(empty, n)
    opts = compiler_options(env)
    init_opts = compiler_options(env, run_once=True)
    init = _cached(
        ("init", program_key(config)), lambda: jax.jit(jax.vmap(trainer.init_seed), compiler_options=init_opts)
    )
    seeds = init(seed_keys, offline)

    critic_method, actor_method = pretrain_plan(config)
    for method in dict.fromkeys(m for m in (critic_method, actor_method) if m is not None):
        result = _pretrained(cache, method, env, dataset, seed_keys, config.pretrain_steps, config, progress, store)
        agents = pt.finetune_state(
            agent, seeds.agent, result, load_actor=method == actor_method, load_critics=method == critic_method
        )
        seeds = seeds.replace(agent=agents)
    if mixers.learning(v.mixer).mixes:
        prior = _pretrained(cache, PRIOR_METHOD, env, dataset, seed_keys, config.prior_steps, config, progress, store)
        seeds = seeds.replace(agent=seeds.agent.replace(prior_params=prior.selected.actor_params))
    if v.source == "rollout":
        collect = _cached(
            ("rollout", program_key(config), config.rollout_steps),
            lambda: jax.jit(
                jax.vmap(
                    lambda s: offline_data.collect_rollouts(trainer, s, config.rollout_steps, config.offline_capacity)
                ),
                compiler_options=opts,
            ),
        )
        seeds = collect(seeds)
    # This config's traced hyperparameters (the trainer may have been built from another config of the group).
    seeds = seeds.replace(agent=sac_agent.with_hparams(seeds.agent, **traced_hparams(config)))
    return trainer, seeds


def run(name: str, env, seed_keys, total_steps: int, dataset=None, *, cache=None, progress=None, **overrides):
    """Builds, prepares and trains one variant: returns (final seeds, clock, Curves)."""
    config = make_config(name, **overrides)
    trainer, seeds = prepare(config, env, seed_keys, dataset, cache=cache)
    return train(trainer, seed_keys, total_steps, progress=progress, initial=seeds)


def concat_seeds(states: list) -> Any:
    """Stacks several variants' initial states (same program) along the seed axis, for one shared run."""
    return jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *states)
