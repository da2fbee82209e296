"""The settings every online actor-critic agent shares (SAC and TD3, and the hybrids and offline agents built on
them): network shape and body, ensemble, targets, step sizes, batch. Static: they fix shapes or the program, so
they are hashable Python values; the per-lane traced copies of the scalar ones live in the agent state
(``hparams``)."""

from __future__ import annotations

import dataclasses
from typing import Sequence


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    hidden: Sequence[int] = (256, 256, 256)
    num_critics: int = 2
    gamma: float = 0.8
    tau: float = 0.01
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    target_subset: int | None = None  # min over a random k-subset of target critics
    batch_size: int = 1024
    horizon: int = 3  # h of the h-step slice targets
    # Hidden layers (networks.Body): the paper's Mish + LayerNorm in float32 unless asked otherwise.
    activation: str = "mish"
    layer_norm: bool = True
    compute_dtype: str = "float32"  # "bfloat16": mixed precision, parameters and outputs stay float32
    fused_layer_norm: bool = False  # rdrl_jax.layers' recomputing LayerNorm + activation; slower on an H100
    mlp_kernel: str = "xla"  # "pallas": each MLP as fused Pallas kernels (rdrl_jax.kernels.fused_mlp)
