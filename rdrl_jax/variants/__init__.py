"""The paper's grid of variants, by idea:

* ``rdrl_jax.variants.names``: the grammar ``<source>-<usage>-<pretrain>-<mixer>`` and its 119 valid names (no
  JAX needed: the report reads it);
* ``rdrl_jax.variants.config``: a parsed name -> one :class:`VariantConfig` (the paper's settings and the
  prefill rule), its traced hyperparameters, which variants share a program, and what each pretrains and reads;
* ``rdrl_jax.variants.build``: the trainer, the initial seed states (pretrainings, offline ring, BC prior) and an
  in-process run.

``from rdrl_jax import variants`` gives all of it as one API (``variants.make_config``, ``variants.prepare``, ...).
"""

from rdrl_jax.driver import train
from rdrl_jax.offline_data import DEMO_USES, DemoSets, dataset_for, demo_sets
from rdrl_jax.variants.build import build, concat_seeds, prepare, run
from rdrl_jax.variants.config import (
    ACTOR_METHODS,
    ALGOS,
    BC_METHOD,
    CRITIC_METHODS,
    MCQ_POLICIES,
    PRETRAIN_METHODS,
    PRIOR_METHOD,
    VariantConfig,
    agent_class,
    demo_uses,
    harmonise,
    list_variants,
    make_config,
    pretrain_critics,
    pretrain_plan,
    program_key,
    stack_groups,
    traced_hparams,
    with_hparams,
)
from rdrl_jax.variants.names import SAC, Variant, all_variants, is_valid, parse

__all__ = [
    "ACTOR_METHODS",
    "ALGOS",
    "BC_METHOD",
    "CRITIC_METHODS",
    "DEMO_USES",
    "MCQ_POLICIES",
    "PRETRAIN_METHODS",
    "PRIOR_METHOD",
    "SAC",
    "DemoSets",
    "Variant",
    "VariantConfig",
    "agent_class",
    "all_variants",
    "build",
    "concat_seeds",
    "dataset_for",
    "demo_sets",
    "demo_uses",
    "harmonise",
    "is_valid",
    "list_variants",
    "make_config",
    "parse",
    "prepare",
    "pretrain_critics",
    "pretrain_plan",
    "program_key",
    "run",
    "stack_groups",
    "traced_hparams",
    "train",
    "with_hparams",
]
