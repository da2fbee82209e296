"""The settings every online actor-critic agent shares (SAC and TD3, and the hybrids and offline agents built on
them): network shape and body, ensemble, targets, step sizes, batch. Static: they fix shapes or the program, so
they are hashable Python values; the per-lane traced copies of the scalar ones live in the agent state
(``hparams``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from rdrl_jax import defaults


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    hidden: Sequence[int] = defaults.HIDDEN
    num_critics: int = defaults.NUM_CRITICS
    gamma: float = defaults.GAMMA
    tau: float = 0.01
    actor_lr: float = defaults.LR
    critic_lr: float = defaults.LR
    target_subset: int | None = None  # min over a random k-subset of target critics
    batch_size: int = defaults.BATCH_SIZE
    horizon: int = defaults.HORIZON  # h of the h-step slice targets
    # Hidden layers (networks.Body): the paper's Mish + LayerNorm in float32 unless asked otherwise.
    activation: str = "mish"
    layer_norm: bool = True
    compute_dtype: str = defaults.COMPUTE_DTYPE  # "bfloat16": mixed precision, parameters and outputs stay float32
    fused_layer_norm: bool = False  # rdrl_jax.layers' recomputing LayerNorm + activation; slower on an H100
    mlp_kernel: str = defaults.MLP_KERNEL  # "pallas": each MLP as fused Pallas kernels (rdrl_jax.kernels.fused_mlp)
