"""Every default of a run, in one place: the paper's constants, the prefill rule and the task presets.

The configs (``agents.config.ActorCriticConfig``, ``loop.TrainConfig``, ``agents.offline.OfflineConfig``,
``variants.VariantConfig``), the run config the CLI parses (``rdrl_jax.config.RunConfig``) and the CLI's help
texts all read their defaults from here; nothing else restates them. The numbers are the paper's appendix and the
reference code's ``utils/common.py`` unless a comment says otherwise.

The prefill rule: a variant whose usage is ``prefill`` (RLPD's symmetric sampling, an offline batch beside every
online one) runs 5 critics at 5 gradient steps per env step; every other variant and the plain agents run 2
critics at 1 (:func:`num_critics`, :func:`utd`; a value given explicitly wins).

The task presets: the cube tasks run at the paper's scale (:data:`CUBE`); the CPU toy task PointReach at a small
one (:data:`POINTREACH`) so that a newcomer's first run finishes in minutes (:func:`preset`).
"""

from __future__ import annotations

import dataclasses

# --- the agent -------------------------------------------------------------------------------------
ALGO = "sac"  # the online agent: "sac" (the paper's grid) | "td3"
HIDDEN = (256, 256, 256)  # hidden widths of actor and critics (Mish + LayerNorm bodies)
BATCH_SIZE = 1024  # replay slices per gradient step
GAMMA = 0.8
HORIZON = 3  # h of the h-step slice targets
LR = 3e-4  # actor, critics and temperature
NUM_CRITICS = 2
UTD = 1.0  # gradient steps per collected transition
COMPUTE_DTYPE = "float32"  # the hidden layers' ("bfloat16": mixed precision)
MLP_KERNEL = "xla"  # "pallas": each MLP as fused Pallas kernels

# --- the prefill rule --------------------------------------------------------------------------------
PREFILL_CRITICS = 5
PREFILL_UTD = 5.0
PREFILL_BATCH = 1024  # offline slices per batch (the variants use their batch_size: 1024 + 1024)


def num_critics(prefill: bool, given: int | None = None) -> int:
    """The critic ensemble: ``given`` if set, else 5 with prefill and 2 otherwise."""
    return given or (PREFILL_CRITICS if prefill else NUM_CRITICS)


def utd(prefill: bool, given: float | None = None) -> float:
    """Gradient steps per env step: ``given`` if set, else 5 with prefill and 1 otherwise."""
    return given or (PREFILL_UTD if prefill else UTD)


# --- the online loop ---------------------------------------------------------------------------------
NUM_ENVS = 16  # training envs per seed
STEPS_PER_ITERATION = 64  # transitions collected between update bursts (all envs together)
STEPS = 1_000_000  # online env steps per seed
LEARNING_STARTS = 5_000  # env steps collected before the first update
EVAL_EVERY = 5_000  # env steps between evaluations
EVAL_ENVS = 12
EVAL_STEPS = 100  # steps of an evaluation rollout
EPISODE_LENGTH = 50
BUFFER_CAPACITY = 500_000  # the reference's online_buffer_size
WARMUP = "policy"  # who acts before learning starts: the variant's own policy (reference code) | "uniform"

# --- offline data and pretraining --------------------------------------------------------------------
OFFLINE_CAPACITY = 10_000  # the reference's offline_buffer_size: the demos ring and each use's dataset cap
ROLLOUT_STEPS = 50_000  # the reference's offline_rollout_steps (the ``rollout`` source)
PRETRAIN_STEPS = 50_000  # offline gradient steps (the reference's offline_learning_grad_steps), BC prior too
PRETRAIN_EVAL_EVERY = 5_000  # offline gradient steps between pretraining evaluations
MCQ_POLICY = "bc"  # what an mcq variant's policy starts from: Gaussian BC (the reference, the paper) | "mcq"


# --- the task presets ----------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Preset:
    """The values that scale with the task: a flag left out takes its task's."""

    hidden: tuple
    batch_size: int
    learning_starts: int
    eval_every: int
    steps: int
    buffer_capacity: int
    lr: float
    pretrain_steps: int  # offline pretraining and the mixers' BC prior
    pretrain_eval_every: int


CUBE = Preset(
    hidden=HIDDEN,
    batch_size=BATCH_SIZE,
    learning_starts=LEARNING_STARTS,
    eval_every=EVAL_EVERY,
    steps=STEPS,
    buffer_capacity=BUFFER_CAPACITY,
    lr=LR,
    pretrain_steps=PRETRAIN_STEPS,
    pretrain_eval_every=PRETRAIN_EVAL_EVERY,
)
# lr 1e-3 (not the paper's 3e-4) so that the toy task visibly learns within the CPU main job. Batch 64 and 9,920
# steps (5 evaluation intervals of 1,984) reach the same final success as batch 128 and 12,000 steps (13,888
# scheduled): 1.00 on all 4 seeds of the quick start, with about a third of the compute.
POINTREACH = Preset(
    hidden=(64, 64),
    batch_size=64,
    learning_starts=1_000,
    eval_every=2_000,
    steps=9_920,
    buffer_capacity=100_000,
    lr=1e-3,
    pretrain_steps=2_000,
    pretrain_eval_every=1_000,
)
PRESETS = {"PointReach": POINTREACH}  # every other task: CUBE


def preset(task: str) -> Preset:
    """The task's preset: PointReach's small one, the paper's for the cube tasks."""
    return PRESETS.get(task, CUBE)


def preset_help(field: str) -> str:
    """A help text's default for a value of the task presets: "default X on PointReach, Y on the cube tasks"."""

    def fmt(v):
        if isinstance(v, tuple):
            return " ".join(map(str, v))
        return f"{v:,}" if isinstance(v, int) else f"{v:g}"

    return f"default {fmt(getattr(POINTREACH, field))} on PointReach, {fmt(getattr(CUBE, field))} on the cube tasks"
