"""Networks of the paper's reference agents, as flax.linen modules.

Every hidden layer is Linear -> LayerNorm -> Mish (the paper's appendix: 256x3 with LayerNorm and Mish; the
tanh-Gaussian actor follows the reference code instead: two such layers, a plain Linear, then its heads);
LayerNorm and the activation run as one op with a recomputing backward pass (``rdrl_jax.layers``).
Kernels use a truncated normal with std 0.02 and zero bias, which keeps the initial Q values and
action means close to zero; outputs are a plain Linear layer.

A critic ensemble is N independent MLPs whose parameters are stacked on a leading axis and applied with
one ``nn.vmap``: N critics cost one batched matmul per layer instead of N small ones.

``Body`` names the hidden layers' make-up (activation, LayerNorm, compute dtype). The default is the paper's;
the others exist to measure what each piece costs (``benchmarks/update_throughput.py --bodies``) and for
mixed precision: with ``dtype="bfloat16"`` the hidden layers compute in bfloat16 (parameters, LayerNorm
statistics and the output layer stay float32, so Q values and log-densities keep float32 resolution). With
``kernel="pallas"`` each MLP runs as one fused Pallas kernel forward and backward (``rdrl_jax.kernels``), with
the same parameters; a vmapped stack of them (the critic ensemble, seeds) is one launch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from rdrl_jax import defaults, layers
from rdrl_jax.kernels import fused_mlp

LOG_STD_MIN = -5.0
LOG_STD_MAX = -5.0 + 3.5 * 2.0  # = 2.0: the reference squashes log_std into [-5, 2]

kernel_init = nn.initializers.truncated_normal(stddev=0.02)

ACTIVATIONS = {"mish": layers.mish, "relu": jax.nn.relu, "silu": jax.nn.silu}
COMPUTE_DTYPES = ("float32", "bfloat16")
# "xla": flax modules, XLA fuses them (the reference); "pallas": rdrl_jax.kernels.fused_mlp, the whole hidden stack
# and head of an MLP as one Pallas kernel forward and one backward (Linear -> LayerNorm -> Mish in float32 only).
KERNELS = ("xla", "pallas")


class Body(NamedTuple):
    """What a hidden layer is: Linear -> [LayerNorm] -> activation, computed in ``dtype``."""

    activation: str = "mish"
    layer_norm: bool = True
    dtype: str = "float32"
    # LayerNorm + activation as rdrl_jax.layers' recomputing op. Off: on an H100 (TF32, 32 seeds) it made the SAC
    # update 27 % slower (1,789 vs 2,462 seed-updates/s, benchmarks/NOTES.md), though XLA:CPU counts fewer bytes.
    fused: bool = False
    kernel: str = "xla"

    def check(self) -> Body:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {self.activation!r}; valid: {', '.join(ACTIVATIONS)}")
        if self.dtype not in COMPUTE_DTYPES:
            raise ValueError(f"unknown compute dtype {self.dtype!r}; valid: {', '.join(COMPUTE_DTYPES)}")
        if self.kernel not in KERNELS:
            raise ValueError(f"unknown MLP kernel {self.kernel!r}; valid: {', '.join(KERNELS)}")
        if self.kernel == "pallas" and (self.activation, self.layer_norm, self.dtype, self.fused) != Body()[:4]:
            raise ValueError(
                f"the pallas MLP kernel implements Linear -> LayerNorm -> Mish in float32 only; got {self}"
            )
        return self


def body_of(config) -> Body:
    """The ``Body`` an agent config asks for (configs without the fields get the paper's)."""
    default = Body()
    return Body(
        getattr(config, "activation", default.activation),
        getattr(config, "layer_norm", default.layer_norm),
        getattr(config, "compute_dtype", default.dtype),
        getattr(config, "fused_layer_norm", default.fused),
        getattr(config, "mlp_kernel", default.kernel),
    ).check()


class MLP(nn.Module):
    """Hidden layers Linear -> LayerNorm -> Mish (or as ``body`` says), then a plain float32 Linear output."""

    hidden: Sequence[int]
    out: int
    out_kernel_init: Callable = kernel_init
    body: Body = Body()

    @nn.compact
    def __call__(self, x):
        if self.body.kernel == "pallas" and self.hidden and not self.is_initializing():
            # init runs the flax layers below, so both kernels share parameter names, shapes and initial values
            p, n = self.variables["params"], len(self.hidden)
            hidden = [
                (
                    p[f"Dense_{i}"]["kernel"],
                    p[f"Dense_{i}"]["bias"],
                    p[f"LayerNorm_{i}"]["scale"],
                    p[f"LayerNorm_{i}"]["bias"],
                )
                for i in range(n)
            ]
            return fused_mlp(x.astype(jnp.float32), hidden, (p[f"Dense_{n}"]["kernel"], p[f"Dense_{n}"]["bias"]))
        dtype = jnp.dtype(self.body.dtype)
        act = ACTIVATIONS[self.body.activation]
        for i, width in enumerate(self.hidden):
            x = nn.Dense(width, kernel_init=kernel_init, bias_init=nn.initializers.zeros, dtype=dtype)(x)
            # LayerNorm and activation as one recomputing op (rdrl_jax.layers: less memory traffic); the
            # name keeps the parameter tree of flax's nn.LayerNorm, so older checkpoints restore.
            if not self.body.layer_norm:
                x = act(x)
            elif self.body.fused:
                x = layers.LayerNormAct(act, name=f"LayerNorm_{i}")(x)
            else:
                x = (jax.nn.mish if self.body.activation == "mish" else act)(nn.LayerNorm(dtype=dtype)(x))
        # The output layer is tiny; float32 there keeps Q targets and log-densities at full resolution.
        return nn.Dense(self.out, kernel_init=self.out_kernel_init, bias_init=nn.initializers.zeros, dtype=jnp.float32)(
            x.astype(jnp.float32)
        )


class Critic(nn.Module):
    """Q(s, a) -> scalar; one member of the ensemble."""

    hidden: Sequence[int]
    body: Body = Body()

    @nn.compact
    def __call__(self, obs, action):
        return MLP(self.hidden, 1, body=self.body)(jnp.concatenate([obs, action], axis=-1))[..., 0]


class CriticEnsemble(nn.Module):
    """N critics with parameters stacked on axis 0; returns Q of shape [N, *batch]."""

    hidden: Sequence[int]
    num_critics: int = defaults.NUM_CRITICS
    body: Body = Body()

    @nn.compact
    def __call__(self, obs, action):
        ensemble = nn.vmap(
            Critic,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.num_critics,
        )
        return ensemble(self.hidden, self.body)(obs, action)


class ActorFields(nn.Module):
    """The fields both actors take: action size, hidden widths, a zero-initialised output (residual RL: a zero
    correction at the start) and the hidden-layer body."""

    action_size: int
    hidden: Sequence[int]
    zero_init_output: bool = False
    body: Body = Body()


class TanhGaussianActor(ActorFields):
    """Outputs (mean, log_std) of a Gaussian that is squashed by tanh and scaled to the action box.

    The shape of the reference's ``GaussianActor`` (``agents/actors/gaussian_actor.py``): a backbone
    ``mlp(in, [w] * (L - 1), w)``, i.e. L - 1 hidden layers Linear -> LayerNorm -> Mish and then a plain
    Linear(w, w) (no norm, no activation), and two Linear heads on it, ``mean`` and ``log_std``. With the
    paper's hidden = (256, 256, 256) that is 2 x (Linear-LN-Mish), Linear(256, 256), heads: the same matmuls
    as three normed layers plus one 2A-wide output, but one LayerNorm + Mish fewer and a linear last layer.

    log_std = -5 + 3.5 (tanh(x) + 1), i.e. a smooth map of the raw head output into [-5, 2].
    ``zero_init_output`` zeroes the mean head only, as residual RL needs (a zero correction at start); the
    log-std head keeps its usual initialisation, as in the reference (``SACBaseResidualRLAgent`` zeroes only
    ``fc_mean``).
    """

    @nn.compact
    def __call__(self, obs):
        hidden = tuple(self.hidden)
        if not hidden:
            raise ValueError("TanhGaussianActor needs at least one hidden width (its backbone's output width)")
        # The backbone's last layer is MLP's plain float32 output layer: the reference's un-normed Linear(w, w).
        x = MLP(hidden[:-1], hidden[-1], body=self.body)(obs)
        mean_init = nn.initializers.zeros if self.zero_init_output else kernel_init
        mean = nn.Dense(self.action_size, kernel_init=mean_init, bias_init=nn.initializers.zeros, name="mean")(x)
        raw_log_std = nn.Dense(
            self.action_size, kernel_init=kernel_init, bias_init=nn.initializers.zeros, name="log_std"
        )(x)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw_log_std) + 1.0)
        return mean, log_std


class DeterministicActor(ActorFields):
    """a = tanh(MLP(s)) scaled to the action box (TD3 and the deterministic BC prior)."""

    @nn.compact
    def __call__(self, obs):
        init = nn.initializers.zeros if self.zero_init_output else kernel_init
        return jnp.tanh(MLP(self.hidden, self.action_size, out_kernel_init=init, body=self.body)(obs))


# ---------------------------------------------------------------------------------------------
# Distribution helpers: pure functions over (mean, log_std); the action box is [low, high].


def scale_to_box(squashed: chex.Array, low: chex.Array, high: chex.Array) -> chex.Array:
    """Maps tanh outputs in [-1, 1] affinely onto [low, high]."""
    return low + 0.5 * (squashed + 1.0) * (high - low)


def box_to_unit(action: chex.Array, low: chex.Array, high: chex.Array) -> chex.Array:
    """Inverse of ``scale_to_box``: actions in [low, high] back to [-1, 1]."""
    return 2.0 * (action - low) / (high - low) - 1.0


def sample_tanh_gaussian(mean, log_std, key, low, high):
    """Reparameterised sample and its log-density under the squashed, scaled Gaussian.

    log pi(a|s) = log N(u; mean, std) - sum log(1 - tanh(u)^2) - sum log((high - low) / 2),
    the change of variables of a = scale(tanh(u)) (SAC, Haarnoja et al. 2018, appendix C).
    """
    chex.assert_equal_shape([mean, log_std])
    std = jnp.exp(log_std)
    u = mean + std * jax.random.normal(key, mean.shape, mean.dtype)
    gauss = -0.5 * (((u - mean) / std) ** 2 + 2.0 * log_std + jnp.log(2.0 * jnp.pi))
    # log(1 - tanh(u)^2) written stably as 2 (log 2 - u - softplus(-2u)).
    log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
    log_scale = jnp.log(0.5 * (high - low))
    log_prob = jnp.sum(gauss - log_det - log_scale, axis=-1)
    return scale_to_box(jnp.tanh(u), low, high), log_prob


def deterministic_tanh_gaussian(mean, low, high):
    """The evaluation action: the squashed mean."""
    return scale_to_box(jnp.tanh(mean), low, high)
