"""The paper's grid: a variant name -> one config object -> a trainer, its initial seeds, and a run.

``<source>-<usage>-<pretrain>-<mixer>`` is parsed by ``rdrl_jax.variants.names`` (the grammar and the 119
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

from rdrl_jax import defaults, mixers
from rdrl_jax.hybrid.sac import HybridSAC, HybridSACConfig, burn_in_updates
from rdrl_jax.hybrid.td3 import HybridTD3, HybridTD3Config
from rdrl_jax.loop import TrainConfig
from rdrl_jax.mixers import RESRL_BURN_IN
from rdrl_jax.variants.names import Variant, all_variants, parse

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
