"""The paper's grid: a variant name -> one config object -> a trainer, its initial seeds, and a run.

``<source>-<usage>-<pretrain>-<mixer>`` is parsed by ``rdrl_jax.variant_names`` (the grammar and the 119
valid names); this module maps a parsed :class:`Variant` onto settings (the paper's appendix and the reference
code, ``utils/common.py``):

* base: SAC, h = 3, gamma = 0.8, 2 critics, UTD 1, batch 1024 slices;
* usage ``prefill``: + 1024 offline slices per batch, 5 critics, UTD 5; ``auxbc``: the aux-BC actor term;
* source ``demos``: the dataset in a 10,000-transition offline ring; ``rollout``: 50,000 env steps of the
  pretrained stochastic policy before training (not online steps) into that ring;
* pretrain ``bc`` (Gaussian BC, tanh-mean MSE: the reference's ``BC_GAUSS``; actor only), ``cql-h``,
  ``cql-rho``, ``calql``, ``mcq`` (actor + critics) via ``rdrl_jax.pretrain``, 50,000 gradient steps, each
  on its own dataset (:class:`DemoSets`: top 15 % of the episodes by return for the BC prior, top 10 % for
  Gaussian BC, all for CQL / Cal-QL / MCQ, at most 10,000 transitions, the file's newest) and with the
  online critic count (:func:`pretrain_critics`: 5 for prefill);
  residual RL loads the critics only (the reference's ``ResidualRLMixin.load_pretrained`` skips the policy);
  ``mcq`` pairs the MCQ critics with the Gaussian BC policy (``mcq_policy="bc"``, the default: the reference takes
  the policy and the value from two checkpoints, ``--pretrained-offline-policy-type`` / ``-value-type``, and MCQ
  is only a value type there, as the paper's text pairs it with BC); ``mcq_policy="mcq"`` loads MCQ's own
  Q-maximising actor (the earlier behaviour);
* algorithm (``algo``): ``"sac"`` (:class:`HybridSAC`, the paper's grid) or ``"td3"`` (:class:`HybridTD3`, the
  reference's ``IBRL_TD3`` / ``CHEQ_TD3`` / ``RESRL_TD3`` and TD3 with prefill / aux-BC): its ``bc`` token loads the
  deterministic BC actor (``BC_DET``), and the CQL / Cal-QL / MCQ tokens load their critics only (their actors are
  tanh-Gaussian, which a deterministic actor cannot take: the reference's ``safe_load`` finds no matching layer
  either); ``mcq`` with ``mcq_policy="bc"`` loads ``BC_DET`` as the TD3 policy;
* mixer ``ibrl`` / ``cheq`` / ``resrl`` with a frozen deterministic BC prior (``BC_DET``) trained on the
  dataset; resrl freezes actor and alpha for its first 20,000 env steps.

Programs are shared where shapes match: :func:`program_key` is equal for variants that differ only in the
pretraining method, in demos-vs-rollout, or in traced hyperparameters (``HybridSAC.TRACED``: gamma, tau,
the learning rates, aux-BC's alpha and weight, which live in each lane's state), so their initial states can
be stacked along the seed axis and run as one vmapped program. :func:`harmonise` also lets prefill variants
with and without aux-BC share a program (aux-BC weight 1 and 0); :func:`stack_groups` does the grouping.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from rdrl_jax import defaults, mixers, offline_data, replay
from rdrl_jax.agents import sac as sac_agent
from rdrl_jax.driver import train
from rdrl_jax.hybrid.sac import HybridSAC, HybridSACConfig, HybridTrainer, burn_in_updates
from rdrl_jax.hybrid.td3 import HybridTD3, HybridTD3Config
from rdrl_jax.loop import TrainConfig, action_bounds, compiler_options
from rdrl_jax.mixers import RESRL_BURN_IN
from rdrl_jax.offline_data import DEMO_USES, DemoSets, dataset_for, demo_sets  # noqa: F401 (the variants' API)
from rdrl_jax.variant_names import SAC, Variant, all_variants, parse

# Variant pretrain token -> rdrl_jax.pretrain method, and whether the critics are loaded too.
PRETRAIN_METHODS = {
    "bc": ("bc_gauss", False),
    "cql-h": ("cql_h", True),
    "cql-rho": ("cql_rho", True),
    "calql": ("calql", True),
    "mcq": ("mcq", True),
}
PRIOR_METHOD = "bc"  # the deterministic BC control prior of every mixer
MCQ_POLICIES = ("bc", "mcq")  # the policy an mcq variant starts from: Gaussian BC (reference, paper) | MCQ's own
# The online algorithms a variant runs on: (agent class, its config class).
ALGOS = {"sac": (HybridSAC, HybridSACConfig), "td3": (HybridTD3, HybridTD3Config)}
# Each algorithm's BC pretraining method (the ``bc`` token, and the policy of ``mcq`` with mcq_policy="bc").
BC_METHOD = {"sac": "bc_gauss", "td3": "bc"}
# Pretraining methods whose actors an algorithm's actor can take (tanh-Gaussian for SAC, deterministic for TD3).
ACTOR_METHODS = {"sac": ("bc_gauss", "cql_h", "cql_rho", "calql", "mcq"), "td3": ("bc",)}


def list_variants() -> list[str]:
    """The paper's 119 variant names, SAC first."""
    return [v.name for v in all_variants()]


@dataclasses.dataclass(frozen=True)
class VariantConfig:
    """Everything that defines one variant's run, besides the env, the dataset and the seeds."""

    variant: Variant
    agent: HybridSACConfig
    train: TrainConfig
    offline_batch: int = defaults.PREFILL_BATCH
    offline_capacity: int = defaults.OFFLINE_CAPACITY
    rollout_steps: int = defaults.ROLLOUT_STEPS
    pretrain_steps: int = defaults.PRETRAIN_STEPS
    prior_steps: int = defaults.PRETRAIN_STEPS
    pretrain_batch: int | None = None  # offline batch size of pretraining (default: the agent's batch_size)
    pretrain_eval_every: int = defaults.PRETRAIN_EVAL_EVERY
    mcq_policy: str = defaults.MCQ_POLICY  # MCQ_POLICIES: what an mcq variant's actor starts from (not in the program)

    @property
    def name(self) -> str:
        return self.variant.name

    @property
    def algo(self) -> str:
        """``"sac"`` or ``"td3"``, from the agent config's type."""
        return "td3" if isinstance(self.agent, HybridTD3Config) else "sac"

    @property
    def prefill(self) -> bool:
        return self.variant.prefill


_TRAIN_FIELDS = frozenset(f.name for f in dataclasses.fields(TrainConfig))
_VARIANT_FIELDS = frozenset(f.name for f in dataclasses.fields(VariantConfig)) - {"variant", "agent", "train"}


def make_config(
    name: str | Variant,
    *,
    algo: str = defaults.ALGO,
    num_critics: int | None = None,
    utd: float | None = None,
    resrl_burn_in: int = RESRL_BURN_IN,
    **fields,
) -> VariantConfig:
    """The config of one variant; ``fields`` scale it, by name: ``TrainConfig``'s (``learning_starts``, ...),
    ``VariantConfig``'s (``pretrain_steps``, ``mcq_policy``, ...) or the agent config's (``hidden``, ``gamma``,
    ``bc_lambda``, the learning rates, ...). Whatever is left out is the paper's (``rdrl_jax.defaults``).

    ``num_critics`` / ``utd``: the prefill rule unless given (``defaults.num_critics``, ``defaults.utd``);
    ``offline_batch`` defaults to the agent's ``batch_size`` (1024 + 1024 for prefill). An invalid name raises
    ``ValueError`` with the nearest valid names. ``algo`` picks the online agent (``ALGOS``: SAC or TD3; TD3 has no
    temperature, so an ``alpha_lr`` is dropped for it); ``mcq_policy`` what an ``mcq`` variant's policy starts from.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(ALGOS)}")
    mcq_policy = fields.get("mcq_policy", defaults.MCQ_POLICY)
    if mcq_policy not in MCQ_POLICIES:
        raise ValueError(f"unknown mcq_policy {mcq_policy!r}; valid: {', '.join(MCQ_POLICIES)}")
    v = name if isinstance(name, Variant) else parse(name)
    if isinstance(name, Variant) and not v.valid:
        parse(v.name)  # raises with the reason
    train_cfg = TrainConfig(utd=defaults.utd(v.prefill, utd), **{k: x for k, x in fields.items() if k in _TRAIN_FIELDS})
    own = {k: x for k, x in fields.items() if k in _VARIANT_FIELDS}
    agent_fields = {k: x for k, x in fields.items() if k not in _TRAIN_FIELDS and k not in _VARIANT_FIELDS}
    burn_in = 0
    if mixers.learning(v.mixer).residual:  # residual RL's critic burn-in (reference resrl_critic_burn_in_steps)
        burn_in = burn_in_updates(
            resrl_burn_in, train_cfg.learning_starts, train_cfg.steps_per_iteration, train_cfg.updates_per_iteration
        )
    agent_cls, config_cls = ALGOS[algo]
    if algo == "td3":
        agent_fields.pop("alpha_lr", None)
    if "hidden" in agent_fields:
        agent_fields["hidden"] = tuple(agent_fields["hidden"])
    agent = config_cls(
        num_critics=defaults.num_critics(v.prefill, num_critics),
        mixer=v.mixer,
        auxbc=v.auxbc,
        actor_burn_in_updates=burn_in,
        **agent_fields,
    )
    own["offline_batch"] = own.get("offline_batch") or agent.batch_size
    return VariantConfig(v, agent, train_cfg, **own)


def agent_class(config: VariantConfig):
    """The agent class of ``config`` (``HybridSAC`` or ``HybridTD3``)."""
    return ALGOS[config.algo][0]


def build(config: VariantConfig, env) -> HybridTrainer:
    """The trainer (and through it the agent) of ``config`` on ``env``."""
    low, high = action_bounds(env)
    agent = agent_class(config).build(config.agent, env.observation_size, env.action_size, low, high)
    return HybridTrainer(env, agent, config.train, prefill=config.prefill, offline_batch=config.offline_batch)


_AGENT_DEFAULTS = {algo: {f.name: f.default for f in dataclasses.fields(cfg)} for algo, (_, cfg) in ALGOS.items()}


def traced_hparams(config: VariantConfig) -> dict:
    """The values of the traced hyperparameters of ``config`` (what its lanes carry in ``state.hparams``)."""
    return {k: float(getattr(config.agent, k)) for k in agent_class(config).TRACED}


def with_hparams(config: VariantConfig, **values) -> VariantConfig:
    """``config`` with some traced hyperparameters changed (its agent's ``TRACED``); other names raise."""
    traced = agent_class(config).TRACED
    unknown = sorted(set(values) - set(traced))
    if unknown:
        raise ValueError(f"not a traced hyperparameter: {', '.join(unknown)}; valid: {', '.join(traced)}")
    return dataclasses.replace(config, agent=dataclasses.replace(config.agent, **values))


def program_key(config: VariantConfig) -> tuple:
    """Equal for variants whose online programs are identical: only pretraining, demos-vs-rollout or traced
    hyperparameters differ (those are reset to their defaults here: the program reads them from the state)."""
    defaults = _AGENT_DEFAULTS[config.algo]
    agent = dataclasses.replace(config.agent, **{k: defaults[k] for k in agent_class(config).TRACED})
    return (
        agent,
        config.train,
        config.prefill,
        config.offline_batch,
        config.offline_capacity,
        config.variant.source != "none",
    )


def harmonise(configs: list[VariantConfig]) -> list[VariantConfig]:
    """The configs, where prefill variants without aux-BC become aux-BC with ``bc_weight = 0`` if the list also
    holds an aux-BC variant of their program otherwise, so that both run as one program.

    Weight 0 gives SAC's actor loss exactly (``HybridSAC.actor_objective``); the price is the unused BC forward
    pass in those lanes. Without a partner the config is left as it is.
    """

    def key_with_auxbc(c):
        return program_key(dataclasses.replace(c, agent=dataclasses.replace(c.agent, auxbc=True)))

    with_bc = {key_with_auxbc(c) for c in configs if c.agent.auxbc}
    out = []
    for c in configs:
        if c.prefill and not c.agent.auxbc and key_with_auxbc(c) in with_bc:
            c = dataclasses.replace(c, agent=dataclasses.replace(c.agent, auxbc=True, bc_weight=0.0))
        out.append(c)
    return out


def stack_groups(configs: list[VariantConfig]) -> list[list[int]]:
    """Indices of ``configs`` grouped by shared program (after :func:`harmonise`), in first-seen order."""
    groups: dict = {}
    for i, c in enumerate(harmonise(configs)):
        groups.setdefault(program_key(c), []).append(i)
    return list(groups.values())


# --- initial state ------------------------------------------------------------------------------------

_JIT_CACHE: dict = {}


def _cached(key, make):
    if key not in _JIT_CACHE:
        _JIT_CACHE[key] = make()
    return _JIT_CACHE[key]


# Pretraining methods whose critics the online agent loads (the others train an actor only).
CRITIC_METHODS = tuple(m for m, loads in PRETRAIN_METHODS.values() if loads)


def pretrain_critics(method: str, config: VariantConfig) -> int | None:
    """The critic count ``method`` pretrains with for ``config``: the online ensemble's (a 5-critic prefill
    variant pretrains 5 critics, as the reference, which loads a pretrained critic only into an ensemble of the
    same size and keeps separate 5-critic checkpoints, ``defaults.py``'s ``..._save5``); None for BC methods,
    whose critics are never trained or loaded (the offline default then stands)."""
    return config.agent.num_critics if method in CRITIC_METHODS else None


def pretrain_plan(config: VariantConfig) -> tuple[str | None, str | None]:
    """(method whose critics ``config`` loads, method whose actor it loads); None where nothing is loaded.

    SAC: ``bc`` -> (None, bc_gauss); cql-h / cql-rho / calql -> that method for both; ``mcq`` -> (mcq, bc_gauss)
    with ``mcq_policy="bc"`` (the default, see the module docstring) or (mcq, mcq). TD3: its actor takes the
    deterministic BC actor only (``ACTOR_METHODS``), so ``bc`` -> (None, bc), ``mcq`` -> (mcq, bc) by default,
    the others load critics only. Residual RL never loads an actor (its actor is the residual).
    """
    v = config.variant
    if v.pretrain == "none":
        return None, None
    method, loads_critics = PRETRAIN_METHODS[v.pretrain]
    if method == "bc_gauss":
        method = BC_METHOD[config.algo]
    critic = method if loads_critics else None
    actor = BC_METHOD[config.algo] if method == "mcq" and config.mcq_policy == "bc" else method
    if mixers.learning(v.mixer).residual or actor not in ACTOR_METHODS[config.algo]:
        actor = None
    return critic, actor


def demo_uses(config: VariantConfig) -> list[str]:
    """The datasets ``config`` reads: the online ring (``demos`` source), its pretraining methods, the BC prior."""
    v = config.variant
    uses = ["online"] if v.source == "demos" else []
    uses += [m for m in pretrain_plan(config) if m is not None]
    if mixers.learning(v.mixer).mixes:
        uses.append(PRIOR_METHOD)
    return list(dict.fromkeys(uses))  # TD3's bc token and its prior read the same BC_DET dataset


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
