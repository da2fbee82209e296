"""The online loop as pure functions: collect, update, evaluate; vmapped over seeds, jitted once.

The programs are built here (``make_programs``); the one driver that runs them, evaluates and checkpoints is
``rdrl_jax.driver`` (``driver.run``, and ``driver.train`` for an in-process run without checkpoints).

Shape of one training iteration (the paper's reference schedule):
  E parallel envs take ``steps_per_iteration / E`` steps (64 transitions in all), then the agent takes
  ``int(64 * UTD)`` gradient steps as one ``lax.scan``. Learning starts after ``learning_starts``
  transitions. Before that the agent acts with its own policy (``warmup="policy"``, the default: the
  reference's ``finetune_offline_policy=True`` makes ``trainer/online_trainer.py`` call the agent's
  ``sample_action`` from the first step, so a pretrained or mixed policy keeps its head start); the paper's
  text and the older behaviour, uniform actions in the action box, is ``warmup="uniform"``.

Why a shared ``Clock``: every seed runs the same schedule in lockstep (same E, same episode length),
so the env-step counter and the step inside the episode are the same for all seeds. Keeping them
out of the vmapped state means ``lax.cond`` on them stays a real branch (no wasted reset or update
work), and episode boundaries are known without per-seed bookkeeping.

A seed whose losses or parameters become non-finite is marked ``diverged``: its agent state stops
changing (the update is discarded) and the other seeds go on.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from rdrl_jax import defaults, replay

WARMUPS = ("policy", "uniform")


def policy_acts(warmup: str, learning):
    """Whether the agent's policy (not a uniform draw) proposes the actions of a collection step.

    ``"policy"``: always, from step 0 (reference ``OnlineTrainer.rollout_and_fill_traj_buffer`` with
    ``finetune_offline_policy=True``); ``"uniform"``: only once learning started (``learning``, a bool that
    may be traced). ``warmup`` is static, so the policy case compiles to a constant.
    """
    if warmup == "policy":
        return jnp.asarray(True)
    if warmup == "uniform":
        return jnp.asarray(learning)
    raise ValueError(f"unknown warmup {warmup!r}; valid: {', '.join(WARMUPS)}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    num_envs: int = defaults.NUM_ENVS
    steps_per_iteration: int = defaults.STEPS_PER_ITERATION  # transitions collected between update bursts
    utd: float = defaults.UTD  # gradient steps per collected transition
    learning_starts: int = defaults.LEARNING_STARTS
    eval_every: int = defaults.EVAL_EVERY
    eval_envs: int = defaults.EVAL_ENVS
    eval_steps: int = defaults.EVAL_STEPS
    episode_length: int = defaults.EPISODE_LENGTH
    buffer_capacity: int = defaults.BUFFER_CAPACITY  # transitions
    warmup: str = defaults.WARMUP  # who acts before learning_starts: "policy" (reference code) | "uniform" (paper)

    def __post_init__(self):
        if self.warmup not in WARMUPS:
            raise ValueError(f"unknown warmup {self.warmup!r}; valid: {', '.join(WARMUPS)}")
        if self.steps_per_iteration % self.num_envs:
            raise ValueError(
                f"steps_per_iteration ({self.steps_per_iteration}) must be a multiple of num_envs ({self.num_envs})"
            )

    @property
    def steps_per_env(self) -> int:
        return self.steps_per_iteration // self.num_envs

    @property
    def updates_per_iteration(self) -> int:
        return int(self.steps_per_iteration * self.utd)

    @property
    def iterations_per_eval(self) -> int:
        return max(1, round(self.eval_every / self.steps_per_iteration))


@struct.dataclass
class Clock:
    """Counters shared by all seeds (not vmapped)."""

    env_step: jax.Array  # transitions collected so far, per seed
    episode_t: jax.Array  # step index inside the current episodes


@struct.dataclass
class SeedState:
    """Everything one seed needs to continue; a checkpoint is this pytree (stacked over seeds) + Clock."""

    agent: Any
    env_state: Any  # brax State batched over E envs
    staging: replay.Staging
    buffer: replay.EpisodeBuffer
    offline: Any  # an EpisodeBuffer of offline data, or None
    key: jax.Array
    diverged: jax.Array
    extras: Any = None  # per-seed state of Trainer subclasses (CHEQ's lambda per env); None for plain SAC/TD3


def action_bounds(env):
    """The env's action box; ManiSkill's normalised [-1, 1] when the env does not say otherwise."""
    low = getattr(env, "action_low", None)
    high = getattr(env, "action_high", None)
    if low is None or high is None:
        return -jnp.ones(env.action_size), jnp.ones(env.action_size)
    return jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)


# LLVM's optimisation level for CPU programs that run once (state initialisation): at 0 a SAC agent's init compiles
# in 1.6 s instead of 11.6 s on one core (its threefry and initialiser code is long and runs for microseconds).
RUN_ONCE_CPU_OPTIONS = {"xla_backend_optimization_level": 0}


def compiler_options(env, *, run_once: bool = False) -> dict | None:
    """XLA options for programs that step ``env``: the env's ``xla_cpu_options`` on the CPU backend, else None.

    MJX envs turn XLA:CPU's fusion pass off (``envs.tasks.base.CubeTaskEnv.xla_cpu_options`` says why);
    toy envs and every GPU program compile with XLA's defaults. ``run_once``: a program called once per run
    (initialisation) also compiles with :data:`RUN_ONCE_CPU_OPTIONS` on the CPU, trading run time it does not
    have for compile time.
    """
    if jax.default_backend() != "cpu":
        return None
    opts = dict(getattr(env, "xla_cpu_options", None) or {})
    if run_once:
        opts.update(RUN_ONCE_CPU_OPTIONS)
    return opts or None


def all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.array(True)


@dataclasses.dataclass(frozen=True)
class Trainer:
    """Pure per-seed functions for one (env, agent, config); subclasses override the hooks.

    Hooks: ``select_action`` (what the env executes and what the buffer stores: mixers change it),
    ``sample_batch`` (online only, or mixed with offline data: prefill changes it).
    """

    env: Any
    agent: Any
    config: TrainConfig

    # --- initial state -----------------------------------------------------------------
    def init_seed(self, key, offline=None) -> SeedState:
        k_agent, k_env, k_run = jax.random.split(key, 3)
        cfg = self.config
        env_state = jax.vmap(self.env.reset)(jax.random.split(k_env, cfg.num_envs))
        staging = replay.init_staging(cfg.num_envs, cfg.episode_length, self.obs_size, self.env.action_size)
        buffer = replay.init_buffer(cfg.buffer_capacity, cfg.episode_length, self.obs_size, self.env.action_size)
        # (Staging row 0 needs no initial write: ``stage_step`` writes obs[:, t] at every step, t = 0 included.)
        return SeedState(
            agent=self.agent.init(k_agent),
            env_state=env_state,
            staging=staging,
            buffer=buffer,
            offline=offline,
            key=k_run,
            diverged=jnp.zeros((), bool),
            extras=self.init_extras(env_state),
        )

    @property
    def obs_size(self) -> int:
        """Size of the observations the buffers store: the env's, unless a subclass augments them (CHEQ)."""
        return self.env.observation_size

    def init_extras(self, env_state):
        """Initial ``SeedState.extras`` (subclass state such as CHEQ's lambda); None by default."""
        del env_state
        return None

    def init_clock(self) -> Clock:
        return Clock(env_step=jnp.zeros((), jnp.int32), episode_t=jnp.zeros((), jnp.int32))

    # --- hooks ----------------------------------------------------------------------------
    def select_action(self, seed: SeedState, obs, key, learning):
        """Returns (executed action, stored action), each [E, A].

        ``learning`` here means "the policy proposes" (:func:`policy_acts`); False gives uniform actions.
        """
        low, high = action_bounds(self.env)
        k_rand, k_pol = jax.random.split(key)
        random_action = jax.random.uniform(k_rand, obs.shape[:1] + low.shape, minval=low, maxval=high)
        keys = jax.random.split(k_pol, obs.shape[0])
        policy_action = jax.vmap(self.agent.explore_policy, (None, 0, 0))(seed.agent.actor_params, obs, keys)
        action = jnp.where(learning, policy_action, random_action)
        return action, action

    def act(self, seed: SeedState, obs, key, learning):
        """One collection step's decision: (executed [E, A], stored action [E, A], stored obs [E, obs_size], seed).

        The default executes and stores ``select_action``'s pair and stores the env observation as it is;
        stateful mixers (CHEQ) override this to update ``seed.extras`` and store an augmented observation.
        """
        executed, stored = self.select_action(seed, obs, key, learning)
        return executed, stored, obs, seed

    def end_episode_hook(self, seed: SeedState, final_obs, learning):
        """At the time limit, before the commit: (final observation to store [E, obs_size], seed)."""
        del learning
        return final_obs, seed

    def sample_batch(self, seed: SeedState, key):
        c = self.agent.config
        return replay.sample_slices(seed.buffer, key, c.batch_size, c.horizon)

    # --- collection -----------------------------------------------------------------------
    def collect_step(self, seed: SeedState, t, env_step):
        """One vector step of the E envs; at the time limit, commit the episodes and reset."""
        cfg = self.config
        key, k_act, k_reset = jax.random.split(seed.key, 3)
        obs = seed.env_state.obs
        learning = env_step >= cfg.learning_starts
        # Acting follows the warm-up rule; end-of-episode bookkeeping (CHEQ's lambda reset) follows learning.
        action, stored, stored_obs, seed = self.act(seed, obs, k_act, policy_acts(cfg.warmup, learning))
        env_state = jax.vmap(self.env.step)(seed.env_state, action)
        staging = replay.stage_step(seed.staging, t, stored_obs, stored, env_state.reward)
        seed = seed.replace(key=key, env_state=env_state, staging=staging)

        def end_episode(s: SeedState):
            final_obs, s = self.end_episode_hook(s, s.env_state.obs, learning)
            buffer = replay.commit(s.buffer, s.staging, final_obs, self.agent.config.gamma)
            fresh = jax.vmap(self.env.reset)(jax.random.split(k_reset, cfg.num_envs))
            return s.replace(buffer=buffer, env_state=fresh)

        return jax.lax.cond(t + 1 == cfg.episode_length, end_episode, lambda s: s, seed)

    # --- one iteration ------------------------------------------------------------------
    def iteration(self, seed: SeedState, clock: Clock):
        """Collect ``steps_per_iteration`` transitions, then the burst of updates (once learning started)."""
        cfg = self.config
        seed = self.collect(seed, clock)
        env_step = clock.env_step + cfg.steps_per_iteration
        return jax.lax.cond(env_step >= cfg.learning_starts, self.learn, self.skip_learning, seed)

    def collect(self, seed: SeedState, clock: Clock) -> SeedState:
        """The collection half of an iteration: ``steps_per_env`` vector steps of the E envs."""
        cfg = self.config

        def step(s, k):
            t = (clock.episode_t + k) % cfg.episode_length
            return self.collect_step(s, t, clock.env_step + k * cfg.num_envs), None

        return jax.lax.scan(step, seed, jnp.arange(cfg.steps_per_env))[0]

    def learn(self, seed: SeedState):
        key, k_upd = jax.random.split(seed.key)
        sample = lambda k: self.sample_batch(seed, k)  # noqa: E731
        new_agent, metrics = self.agent.update_many(seed.agent, sample, k_upd, self.config.updates_per_iteration)
        ok = all_finite(metrics) & all_finite(new_agent) & ~seed.diverged
        agent = jax.tree.map(lambda n, o: jnp.where(ok, n, o), new_agent, seed.agent)
        metrics = jax.tree.map(lambda m: jnp.where(ok, m, jnp.nan), metrics)
        return seed.replace(agent=agent, key=key, diverged=seed.diverged | ~ok), metrics

    def skip_learning(self, seed: SeedState):
        metric_shapes = jax.eval_shape(self.learn, seed)[1]
        return seed, jax.tree.map(lambda m: jnp.full(m.shape, jnp.nan, m.dtype), metric_shapes)

    def advance(self, clock: Clock) -> Clock:
        cfg = self.config
        return Clock(
            env_step=clock.env_step + cfg.steps_per_iteration,
            episode_t=(clock.episode_t + cfg.steps_per_env) % cfg.episode_length,
        )

    # --- evaluation -----------------------------------------------------------------------
    def evaluate(self, seed: SeedState, key):
        """Deterministic policy on ``eval_envs`` fresh envs for ``eval_steps`` steps (no resets).

        Returns (success rate at the final step, mean undiscounted return, rate of envs that succeeded at some
        step). The reference logs both success rates (``success_at_end`` and ``success_once``); the first is
        the one the paper's curves and AUC use, the second is recorded beside it.
        """
        cfg = self.config
        k_reset, k_steps = jax.random.split(key)
        state = jax.vmap(self.env.reset)(jax.random.split(k_reset, cfg.eval_envs))

        def step(carry, k):
            st, once = carry
            keys = jax.random.split(k, cfg.eval_envs)
            a = jax.vmap(self.eval_action, (None, 0, 0))(seed, st.obs, keys)
            st = jax.vmap(self.env.step)(st, a)
            return (st, once | (st.info["success"] > 0)), st.reward

        once = jnp.zeros((cfg.eval_envs,), bool)
        (state, once), rewards = jax.lax.scan(step, (state, once), jax.random.split(k_steps, cfg.eval_steps))
        return state.info["success"].mean(), rewards.sum(axis=0).mean(), once.mean()

    def eval_action(self, seed: SeedState, obs, key):
        return self.agent.eval_policy(seed.agent.actor_params, obs, key)


# --- programs over many seeds -----------------------------------------------------------------


def make_programs(trainer: Trainer, *, top_level: bool = True):
    """Jitted, seed-vmapped programs: ``init(keys)``, ``chunk(seeds, clock, n)``, ``evaluate(seeds, keys)``.

    ``chunk`` runs n iterations as one ``lax.scan`` over ``vmap(iteration)``; n is static, so a run with a
    fixed evaluation interval compiles it once. ``top_level=False`` leaves out :func:`compiler_options`, for
    callers that wrap these programs in their own ``jax.jit`` (JAX accepts compiler options only there).
    """
    vm_iteration = jax.vmap(trainer.iteration, in_axes=(0, None))

    def chunk(seeds, clock, n: int):
        def body(carry, _):
            s, c = carry
            s, metrics = vm_iteration(s, c)
            return (s, trainer.advance(c)), metrics

        (seeds, clock), metrics = jax.lax.scan(body, (seeds, clock), None, length=n)
        return seeds, clock, jax.tree.map(lambda m: m[-1], metrics)

    opts = compiler_options(trainer.env) if top_level else None
    init_opts = compiler_options(trainer.env, run_once=True) if top_level else None
    init = jax.jit(jax.vmap(trainer.init_seed), compiler_options=init_opts)
    return (
        init,
        jax.jit(chunk, static_argnums=2, compiler_options=opts),
        jax.jit(jax.vmap(trainer.evaluate), compiler_options=opts),
    )


@struct.dataclass
class Curves:
    env_step: jax.Array  # [K]
    success: jax.Array  # [S, K] success at the end of the evaluation rollout (the paper's metric, AUC's)
    ret: jax.Array  # [S, K]
    diverged: jax.Array  # [S]
    success_once: jax.Array | None = None  # [S, K] success at any step of the rollout (reference success_once)


EVAL_KEY_SALT = 1_000_003  # evaluation i uses fold_in(seed key, EVAL_KEY_SALT + i)


def eval_keys(seeds: SeedState, index):
    """Evaluation keys derived from each seed's run key without consuming it (``index`` may be traced)."""
    return jax.vmap(lambda k: jax.random.fold_in(k, EVAL_KEY_SALT + index))(seeds.key)
