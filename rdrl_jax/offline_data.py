"""Offline data for strategy A and the mixers: the demos ring, rollouts of the pretrained policy, seed stacking,
and a deterministic BC prior (``rdrl_jax.hybrid.sac`` re-exports them).

* ``demo_buffer``: the dataset's episodes in an offline ring of ``offline_capacity`` = 10,000 transitions (the
  reference's ``offline_buffer_size``); the newest episodes stay when it overflows;
* ``collect_rollouts``: the ``rollout`` source, ``rollout_steps`` = 50,000 env steps of the pretrained stochastic
  policy collected before training, not counted as online steps (reference ``OnlineTrainer.__init__`` and
  ``rollout_and_fill_traj_buffer(fill_offline_buffer=True)``);
* ``stack_seeds``: one pytree broadcast over the seed axis;
* ``train_bc_prior``: a deterministic BC actor fitted by MSE (the reference's ``BCDeterministicAgent``); the
  variants take their prior from ``rdrl_jax.pretrain``'s ``bc`` method instead;
* ``DemoSets`` / ``demo_sets`` / ``dataset_for``: one filtered, capped dataset per use of the demos (the online
  ring and each pretraining method; docs/reference-differences.md, item 2).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from rdrl_jax import data, defaults, replay
from rdrl_jax.loop import SeedState, Trainer

OFFLINE_CAPACITY = defaults.OFFLINE_CAPACITY  # reference offline_buffer_size
ROLLOUT_STEPS = defaults.ROLLOUT_STEPS  # reference offline_rollout_steps


# --- offline data: demos and rollouts --------------------------------------------------------------


def demo_buffer(dataset: replay.EpisodeBuffer, capacity: int = OFFLINE_CAPACITY) -> replay.EpisodeBuffer:
    """The dataset's episodes in an offline ring of ``capacity`` transitions (the last ones win if it overflows).

    Host-side (not jitted): it reads ``count``. The dataset's episode length must match the ring's rows.
    """
    t = dataset.episode_length
    rows = int(dataset.count)
    buf = replay.init_buffer(capacity, t, dataset.obs.shape[-1], dataset.action.shape[-1])
    keep = min(rows, buf.rows)
    if keep == 0:
        raise ValueError("the offline dataset is empty")
    # Rows in insertion order (oldest first) so that a ring overflow keeps the newest episodes.
    order = (np.arange(rows) + (int(dataset.insert) if rows == dataset.rows else 0)) % dataset.rows
    idx = jnp.asarray(order[-keep:])
    return buf.replace(
        obs=buf.obs.at[:keep].set(dataset.obs[idx]),
        action=buf.action.at[:keep].set(dataset.action[idx]),
        reward=buf.reward.at[:keep].set(dataset.reward[idx]),
        mc_return=buf.mc_return.at[:keep].set(dataset.mc_return[idx]),
        length=buf.length.at[:keep].set(dataset.length[idx]),
        insert=jnp.asarray(keep % buf.rows, jnp.int32),
        count=jnp.asarray(keep, jnp.int32),
    )


def stack_seeds(tree, num_seeds: int):
    """The same pytree for every seed: a leading axis of ``num_seeds``."""
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (num_seeds,) + jnp.shape(x)), tree)


def collect_rollouts(
    trainer: Trainer, seed: SeedState, num_steps: int = ROLLOUT_STEPS, capacity: int = OFFLINE_CAPACITY
) -> SeedState:
    """The ``rollout`` source: ``num_steps`` env steps (all envs together) of the current stochastic policy.

    Runs the trainer's own acting (``Trainer.act``, learning on: the pretrained policy, mixed if the variant
    mixes) from the seed's fresh envs into a new ring of ``capacity`` transitions, which becomes
    ``seed.offline``. Only whole episodes are kept. The envs, staging, online buffer and clock are left as
    they were: these steps are not online steps. Pure; vmap it over seeds.
    """
    cfg = trainer.config
    n = num_steps // cfg.num_envs
    tmp = seed.replace(
        buffer=replay.init_buffer(capacity, cfg.episode_length, trainer.obs_size, trainer.env.action_size)
    )
    always_learning = jnp.asarray(cfg.learning_starts, jnp.int32)

    def step(s, k):
        return trainer.collect_step(s, k % cfg.episode_length, always_learning), None

    tmp, _ = jax.lax.scan(step, tmp, jnp.arange(n))
    return seed.replace(offline=tmp.buffer, key=tmp.key)


# --- a deterministic BC prior (the reference's BC_DET control prior) ------------------------------------


def train_bc_prior(
    agent, key, offline: replay.EpisodeBuffer, steps: int, batch_size: int = 256, lr: float = defaults.LR
):
    """Parameters of ``agent.prior_net`` (a hybrid agent's) fitted by MSE to the offline (s, a) pairs (reference
    ``BCDeterministicAgent``).

    L = mean ||scale(tanh(f(s))) - a||^2 over 1-step slices; ``steps`` Adam steps as one ``lax.scan``. Pure.
    """
    k_init, k_run = jax.random.split(key)
    params = agent.prior_net.init(k_init, jnp.zeros((1, agent.obs_size)))
    tx = optax.adam(lr)

    def loss(p, batch):
        obs = batch.obs[:, 0]
        return jnp.mean((agent.prior_action(p, obs) - batch.action[:, 0]) ** 2)

    def body(carry, k):
        p, opt = carry
        g = jax.grad(loss)(p, replay.sample_slices(offline, k, batch_size, 1))
        updates, opt = tx.update(g, opt, p)
        return (optax.apply_updates(p, updates), opt), None

    (params, _), _ = jax.lax.scan(body, (params, tx.init(params)), jax.random.split(k_run, steps))
    return params


# --- demonstration datasets, one per use (moved from rdrl_jax.variants) -----------------------------


@dataclasses.dataclass(frozen=True)
class DemoSets:
    """The demonstration datasets of one run, one per use (docs/reference-differences.md, item 2): the reference
    pretrains each method on its own file and reads at most ``offline_buffer_size`` = 10,000 transitions of it.

    Uses: ``"online"`` (the ``demos`` source's offline ring) and the ``rdrl_jax.pretrain`` methods (``"bc"`` is
    the deterministic BC prior of the mixers, ``"bc_gauss"`` the ``bc`` pretraining token). ``buffers`` holds
    one EpisodeBuffer per distinct filter, so uses with the same filter share it.
    """

    buffers: dict  # filter name -> EpisodeBuffer
    filters: dict  # use -> filter name
    info: dict  # filter name -> what ``data.select_dataset`` used (filter, episodes, transitions, ...)

    def buffer(self, use: str) -> replay.EpisodeBuffer:
        return self.buffers[self.filters[use]]

    def used(self, uses) -> dict:
        """{use: the filter, episodes and transitions it reads} for ``uses`` (what run.json records)."""
        return {u: self.info[self.filters[u]] for u in uses}


DEMO_USES = ("online",) + tuple(data.METHOD_FILTERS)


def demo_sets(
    traj: data.Trajectories,
    *,
    gamma: float,
    episode_length: int | None = None,
    filter: str | None = None,
    online_filter: str | None = None,
    max_transitions: int | None = OFFLINE_CAPACITY,
) -> DemoSets:
    """Every use's dataset from one file's episodes (host-side).

    By default each pretraining method reads ``data.METHOD_FILTERS[method]`` (the reference's top 15 % for the
    BC prior, top 10 % for Gaussian BC, everything for CQL / Cal-QL / MCQ) and the online ring reads
    ``online_filter`` (default: everything); an explicit ``filter`` overrides them all. A motion-planned file
    (``data.return_measures_quality`` is False) gives every use all its episodes. Each is capped at
    ``max_transitions`` by ``data.newest_episodes`` (the file's last episodes).
    """
    by_return = data.return_measures_quality(traj)  # False for motion-planned files: then every use reads all
    filters = {
        u: filter or ((online_filter or "all") if u == "online" or not by_return else data.METHOD_FILTERS[u])
        for u in DEMO_USES
    }
    buffers, info = {}, {}
    for f in dict.fromkeys(filters.values()):
        used, info[f] = data.select_dataset(traj, f, max_transitions)
        if used.num_episodes == 0:
            raise ValueError(f"filter {f} keeps no episode of the {traj.num_episodes} in the dataset")
        buffers[f] = data.to_buffer(used, gamma, episode_length)
    return DemoSets(buffers, filters, info)


def dataset_for(dataset, use: str):
    """The buffer of ``use``: a DemoSets picks per use; a plain EpisodeBuffer serves every use (library callers)."""
    return dataset.buffer(use) if isinstance(dataset, DemoSets) else dataset
