"""Offline pretraining (strategy B) vmapped over seeds, and loading its result into online agents.

Public API (used by ``rdrl_jax.variants`` and ``experiments/pretrain.py``):

- ``pretrain(method, env, dataset, seed_keys, steps) -> PretrainResult``: trains one offline agent per seed on
  the same ``EpisodeBuffer`` (``data.load_dataset``), all seeds in one jitted, ``vmap``-ped program; gradient
  steps run as ``lax.scan`` chunks of ``eval_every`` steps (compiled once), and after each chunk (and before
  the first) the deterministic policy is evaluated on ``eval_envs`` envs for ``eval_steps`` steps.
  ``result.selected`` is the state with the best evaluation return of each seed for bc, bc_gauss, cql_h,
  cql_rho and calql, and the final state for mcq (the reference code's ``best_model`` / ``final_ckpt``).
- ``finetune_state(online_agent, online, pretrained) -> agent states``: online SAC/TD3 states (or keys to make
  them) whose actor, critics and target critics come from the pretrained ones (``checkpoint.transplant`` rules:
  different ensemble sizes and extra inputs load partially), with fresh optimiser states, step 0 and the
  online agent's initial temperature (alpha restarts at ``init_alpha`` = 1). Finetuning then uses the online
  agent's own (non-conservative) objective.
- ``save_pretrained(out_dir, result, meta)`` / ``load_pretrained(out_dir)``: the orbax checkpoints written by
  ``rdrl pretrain`` (``selected/`` and ``final/``, stacked over seeds, plus ``meta.json``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rdrl_jax import checkpoint, defaults, replay
from rdrl_jax.agents.offline import METHODS, OfflineConfig, make_offline_agent
from rdrl_jax.loop import action_bounds, all_finite, compiler_options

SELECT_FINAL = ("mcq",)  # methods whose final state is used; the others use the best evaluation
EVAL_EVERY = defaults.PRETRAIN_EVAL_EVERY


@struct.dataclass
class PretrainResult:
    """Stacked over S seeds; K evaluations at ``eval_step``."""

    final: Any  # agent states [S]
    selected: Any  # best-by-evaluation-return states (final for mcq) [S]
    eval_step: jax.Array  # [K] gradient steps at each evaluation
    eval_return: jax.Array  # [S, K] mean undiscounted return of the deterministic policy
    eval_success: jax.Array  # [S, K] success rate at the final step of the evaluation rollouts
    selected_step: jax.Array  # [S] gradient step of the selected state
    selected_return: jax.Array  # [S] its evaluation return
    diverged: jax.Array  # [S] a non-finite update was discarded and the seed frozen
    method: str = struct.field(pytree_node=False, default="")


def evaluate_policy(
    agent, env, actor_params, key, *, eval_envs: int = defaults.EVAL_ENVS, eval_steps: int = defaults.EVAL_STEPS
):
    """Deterministic policy on ``eval_envs`` fresh envs for ``eval_steps`` steps (no resets), one seed.

    Returns (success rate at the final step, mean undiscounted return); the same protocol as ``Trainer.evaluate``.
    """
    k_reset, k_steps = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, eval_envs))

    def step(st, k):
        a = jax.vmap(agent.eval_policy, (None, 0, 0))(actor_params, st.obs, jax.random.split(k, eval_envs))
        st = jax.vmap(env.step)(st, a)
        return st, st.reward

    state, rewards = jax.lax.scan(step, state, jax.random.split(k_steps, eval_steps))
    return state.info["success"].mean(), rewards.sum(axis=0).mean()


def _seed_keys(seed_keys):
    keys = jnp.asarray(seed_keys)
    if not jnp.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.wrap_key_data(keys)
    return keys


def _schedule(method, env, seed_keys, steps, config, eval_every, overrides):
    """(agent, steps, chunk, chunks, keys, init keys, run keys) of a pretraining: what ``pretrain`` runs and
    ``result_template`` mirrors."""
    if method not in METHODS:
        raise ValueError(f"unknown offline method {method!r}; valid: {', '.join(METHODS)}")
    low, high = action_bounds(env)
    agent = make_offline_agent(method, env.observation_size, env.action_size, low, high, config, **overrides)
    steps = agent.config.steps if steps is None else int(steps)
    chunk = max(1, min(int(eval_every), steps))
    n_chunks = max(1, math.ceil(steps / chunk))
    keys = _seed_keys(seed_keys)
    init_keys, run_keys = jnp.split(jax.vmap(lambda k: jax.random.split(k, 2))(keys), 2, axis=1)
    return agent, steps, chunk, n_chunks, keys, init_keys[:, 0], run_keys[:, 0]


def result_template(
    method: str,
    env,
    seed_keys,
    steps: int | None = None,
    *,
    config: OfflineConfig | None = None,
    eval_every: int = EVAL_EVERY,
    **config_overrides,
) -> PretrainResult:
    """A PretrainResult of the structure, shapes and dtypes ``pretrain`` returns for the same arguments, holding
    the initial states (a restore target for a saved result: ``rdrl_jax.pretrain_store``). Trains nothing."""
    agent, _, _, n_chunks, keys, init_keys, _ = _schedule(
        method, env, seed_keys, steps, config, eval_every, config_overrides
    )
    state = jax.jit(jax.vmap(agent.init), compiler_options=compiler_options(env, run_once=True))(init_keys)
    n, k = keys.shape[0], n_chunks + 1
    zeros = jnp.zeros((n, k), jnp.float32)
    return PretrainResult(
        final=state,
        selected=state,
        eval_step=jnp.zeros(k, jnp.int32),
        eval_return=zeros,
        eval_success=zeros,
        selected_step=jnp.zeros(n, jnp.int32),
        selected_return=jnp.zeros(n, jnp.float32),
        diverged=jnp.zeros(n, bool),
        method=method,
    )


def pretrain(
    method: str,
    env,
    dataset: replay.EpisodeBuffer,
    seed_keys,
    steps: int | None = None,
    *,
    config: OfflineConfig | None = None,
    eval_every: int = EVAL_EVERY,
    eval_envs: int = defaults.EVAL_ENVS,
    eval_steps: int = defaults.EVAL_STEPS,
    progress: Callable | None = None,
    **config_overrides,
) -> PretrainResult:
    """Trains ``method`` on ``dataset`` for every seed in ``seed_keys`` ([S] keys).

    Args:
      method: one of ``agents.offline.METHODS``.
      env: a brax-style env for evaluation (``observation_size``, ``action_size``, ``reset``, ``step``).
      dataset: an unbatched EpisodeBuffer shared by all seeds (obs/action sizes must be the env's).
      steps: gradient steps (default ``config.steps`` = 50,000), rounded up to whole evaluation chunks.
      config / config_overrides: the offline config (``offline_config(method, **overrides)`` by default).
      progress: optional callable(step, steps, returns [S]) after each evaluation.
    """
    if dataset.obs.shape[-1] != env.observation_size or dataset.action.shape[-1] != env.action_size:
        raise ValueError(
            f"dataset obs/action sizes ({dataset.obs.shape[-1]}, {dataset.action.shape[-1]}) are not "
            f"the env's ({env.observation_size}, {env.action_size})"
        )
    agent, steps, chunk, n_chunks, keys, init_keys, run_keys = _schedule(
        method, env, seed_keys, steps, config, eval_every, config_overrides
    )
    c = agent.config
    eval_key = jax.vmap(lambda k: jax.random.fold_in(k, 7))(run_keys)  # one fixed eval set per seed

    def run_chunk(state, key, diverged, data):
        sample = lambda k: replay.sample_slices(data, k, c.batch_size, c.horizon)  # noqa: E731
        new, metrics = agent.update_many(state, sample, key, chunk)
        ok = all_finite(metrics) & all_finite(new) & ~diverged
        state = jax.tree.map(lambda n, o: jnp.where(ok, n, o), new, state)
        return state, diverged | ~ok, metrics

    def run_eval(state, key):
        return evaluate_policy(agent, env, state.actor_params, key, eval_envs=eval_envs, eval_steps=eval_steps)

    def keep_best(best, state, best_ret, ret):
        better = ret > best_ret
        return jax.tree.map(lambda b, s: jnp.where(better, s, b), best, state)

    init = jax.jit(jax.vmap(agent.init), compiler_options=compiler_options(env, run_once=True))
    chunk_fn = jax.jit(jax.vmap(run_chunk, in_axes=(0, 0, 0, None)))
    eval_fn = jax.jit(jax.vmap(run_eval), compiler_options=compiler_options(env))  # steps the env; the updates don't
    select_fn = jax.jit(jax.vmap(keep_best))

    state = init(init_keys)
    diverged = jnp.zeros(keys.shape[:1], bool)
    succ, ret = eval_fn(state, eval_key)
    best, best_ret, best_step = state, ret, jnp.zeros(keys.shape[:1], jnp.int32)
    ev_steps, ev_ret, ev_succ = [0], [ret], [succ]
    if progress is not None:
        progress(0, chunk * n_chunks, np.asarray(ret))
    for i in range(n_chunks):
        chunk_keys = jax.vmap(lambda k: jax.random.fold_in(k, i))(run_keys)
        state, diverged, _ = chunk_fn(state, chunk_keys, diverged, dataset)
        succ, ret = eval_fn(state, eval_key)
        step = (i + 1) * chunk
        best = select_fn(best, state, best_ret, ret)
        best_step = jnp.where(ret > best_ret, step, best_step)
        best_ret = jnp.maximum(best_ret, ret)
        ev_steps.append(step)
        ev_ret.append(ret)
        ev_succ.append(succ)
        if progress is not None:
            progress(step, chunk * n_chunks, np.asarray(ret))
    if method in SELECT_FINAL:
        selected, sel_step, sel_ret = state, jnp.full_like(best_step, ev_steps[-1]), ev_ret[-1]
    else:
        selected, sel_step, sel_ret = best, best_step, best_ret
    return PretrainResult(
        final=state,
        selected=selected,
        eval_step=jnp.asarray(ev_steps),
        eval_return=jnp.stack(ev_ret, 1),
        eval_success=jnp.stack(ev_succ, 1),
        selected_step=sel_step,
        selected_return=sel_ret,
        diverged=diverged,
        method=method,
    )


# --- pretrained -> online ----------------------------------------------------------------------------


def _field(tree, name):
    if isinstance(tree, dict):
        return tree.get(name)
    return getattr(tree, name, None)


def _first_kernel(params):
    """The first-layer kernel of an actor or critic parameter tree (``.../MLP_0/Dense_0/kernel``)."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = [checkpoint._key_name(k) for k in path]
        if names[-2:] == ["Dense_0", "kernel"]:
            return leaf
    raise ValueError("no Dense_0/kernel in the parameters")


def missing_leaves(fresh, loaded) -> list[str]:
    """Leaf paths of ``fresh`` (e.g. ``params/mean/kernel``) that ``loaded`` does not have.

    ``checkpoint.transplant`` keeps such leaves fresh, which is right for an extra head but silently wrong for
    a different architecture (a deterministic BC actor, ``MLP -> A``, has no ``mean`` / ``log_std`` heads
    for the tanh-Gaussian actor's backbone + heads), so :func:`finetune_state` refuses actors with any.
    """
    return [
        "/".join(checkpoint._key_name(k) for k in path)
        for path, _ in jax.tree_util.tree_flatten_with_path(fresh)[0]
        if checkpoint._lookup(loaded, path) is None
    ]


def finetune_state(online_agent, online, pretrained, *, load_actor: bool = True, load_critics: bool = True):
    """Online agent states [S] that start from ``pretrained`` networks.

    Args:
      online_agent: the online SAC or TD3 agent (may have more critics or extra inputs than the pretrained one).
      online: its stacked states [S], or [S] PRNG keys to initialise them with ``online_agent.init``.
      pretrained: a ``PretrainResult`` (its ``selected`` states are used), stacked agent states, or the dict
        ``load_pretrained`` returns; stacked over S seeds, or unstacked (one set of weights for every seed).
      load_actor / load_critics: which networks to load (e.g. BC checkpoints have untrained critics).
    Returns:
      stacked online states: actor (and TD3's target actor) and critics + target critics from the checkpoint,
      fresh optimiser states, steps 0, the fresh temperature (log alpha of ``init_alpha``).
    """
    if isinstance(pretrained, PretrainResult):
        pretrained = pretrained.selected
    if isinstance(pretrained, dict) and "selected" in pretrained:
        pretrained = pretrained["selected"]
    if not isinstance(online, (dict,)) and not hasattr(online, "actor_params"):
        opts = compiler_options(None, run_once=True)
        online = jax.jit(jax.vmap(online_agent.init), compiler_options=opts)(_seed_keys(online))
    n_seeds = jax.tree.leaves(online)[0].shape[0]
    p_actor, p_critic = _field(pretrained, "actor_params"), _field(pretrained, "critic_params")
    p_target = _field(pretrained, "target_critic_params")
    if load_actor and p_actor is None:
        raise ValueError("the pretrained state has no actor_params")
    if load_actor:
        missing = missing_leaves(online.actor_params, p_actor)
        if missing:
            raise ValueError(
                f"the pretrained actor is not this agent's actor architecture (no {missing[0]}; "
                f"{len(missing)} leaves missing): SAC loads tanh-Gaussian actors (bc_gauss, cql_h, "
                "cql_rho, calql, mcq), TD3 deterministic ones (bc)"
            )
    if load_critics and (p_critic is None or p_target is None):
        raise ValueError("the pretrained state has no critic_params / target_critic_params")
    fresh_actor_kernel = _first_kernel(online.actor_params)  # [S, in, out]
    stacked = _first_kernel(p_actor if load_actor else p_critic).ndim == (
        fresh_actor_kernel.ndim if load_actor else _first_kernel(online.critic_params).ndim
    )
    if not stacked:
        pretrained = jax.tree.map(
            lambda x: jnp.broadcast_to(jnp.asarray(x), (n_seeds,) + np.shape(x)),
            {"actor_params": p_actor, "critic_params": p_critic, "target_critic_params": p_target},
        )
        p_actor, p_critic, p_target = (
            pretrained["actor_params"],
            pretrained["critic_params"],
            pretrained["target_critic_params"],
        )
    insert_at = None
    if load_critics:
        insert_at = _first_kernel(p_critic).shape[-2] - online_agent.action_size  # old state inputs

    def one(state, actor, critic, target):
        repl = {}
        if load_actor:
            a = checkpoint.transplant(state.actor_params, actor)
            repl.update(actor_params=a, actor_opt=online_agent.actor_tx.init(a))
            if hasattr(state, "target_actor_params"):
                repl["target_actor_params"] = a
        if load_critics:
            q = checkpoint.transplant(state.critic_params, critic, ensemble=True, insert_inputs_at=insert_at)
            qt = checkpoint.transplant(state.target_critic_params, target, ensemble=True, insert_inputs_at=insert_at)
            repl.update(critic_params=q, target_critic_params=qt, critic_opt=online_agent.critic_tx.init(q))
        if hasattr(state, "log_alpha"):  # alpha restarts at init_alpha (1.0), with a fresh optimiser
            log_alpha = jnp.full_like(state.log_alpha, jnp.log(online_agent.config.init_alpha))
            repl.update(log_alpha=log_alpha, alpha_opt=online_agent.alpha_tx.init(log_alpha))
        return state.replace(**repl, steps=jnp.zeros_like(state.steps))

    return jax.jit(jax.vmap(one))(online, p_actor, p_critic, p_target)


# --- files -------------------------------------------------------------------------------------------


def save_pretrained(out_dir, result: PretrainResult, meta: dict | None = None) -> None:
    """Writes ``selected/`` and ``final/`` (orbax, stacked over seeds) and ``meta.json`` into ``out_dir``."""
    os.makedirs(out_dir, exist_ok=True)
    checkpoint.save_tree(os.path.join(out_dir, "selected"), result.selected)
    checkpoint.save_tree(os.path.join(out_dir, "final"), result.final)
    info = {
        "method": result.method,
        "selection": "final" if result.method in SELECT_FINAL else "best_eval_return",
        "eval_step": np.asarray(result.eval_step).tolist(),
        "eval_return": np.asarray(result.eval_return).tolist(),
        "eval_success": np.asarray(result.eval_success).tolist(),
        "selected_step": np.asarray(result.selected_step).tolist(),
        "selected_return": np.asarray(result.selected_return).tolist(),
        "diverged": np.asarray(result.diverged).tolist(),
        **(meta or {}),
    }
    tmp = os.path.join(out_dir, "meta.json.tmp")
    with open(tmp, "w") as f:
        json.dump(info, f, indent=2, default=str)
    os.replace(tmp, os.path.join(out_dir, "meta.json"))


def load_pretrained(out_dir, which: str = "selected", target=None):
    """(params tree, meta) from ``save_pretrained``; without ``target`` the tree is nested dicts."""
    with open(os.path.join(out_dir, "meta.json")) as f:
        meta = json.load(f)
    return checkpoint.restore_tree(os.path.join(out_dir, which), target), meta


def config_dict(config) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()}


__all__ = [
    "PretrainResult",
    "pretrain",
    "evaluate_policy",
    "finetune_state",
    "save_pretrained",
    "load_pretrained",
    "SELECT_FINAL",
    "EVAL_EVERY",
]
