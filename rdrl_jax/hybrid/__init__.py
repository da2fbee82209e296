"""The hybrid agents: SAC or TD3 with strategies A (prefill, aux-BC, the offline data source) and C (the action
mixers), the agents every variant name runs.

* ``rdrl_jax.hybrid.sac``: :class:`HybridSAC` and :class:`HybridTrainer`, the trainer that runs either agent
  (mixed acting, the mixer's per-env state, the prefill and aux-BC batches).
* ``rdrl_jax.hybrid.td3``: :class:`HybridTD3`, the TD3 versions of the same strategies (``--algo td3``).
* ``rdrl_jax.hybrid.parts``: what both agents share (the strategy options, the frozen prior, the mixers' hooks).
"""

from rdrl_jax.hybrid.sac import HybridSAC, HybridSACConfig, HybridTrainer
from rdrl_jax.hybrid.td3 import HybridTD3, HybridTD3Config

__all__ = ["HybridSAC", "HybridSACConfig", "HybridTD3", "HybridTD3Config", "HybridTrainer"]
