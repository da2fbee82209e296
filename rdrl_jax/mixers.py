"""Strategy C: action mixers as optax-style transformations of policy functions.

A policy is ``policy(params, obs, key) -> action`` (docs/architecture.md). A mixer factory (``identity``, ``ibrl``,
``cheq``, ``residual``) takes the RL policy, a frozen control prior and, where needed, the critic, and
returns a :class:`Mixer`: a small NamedTuple of pure functions, like ``optax.GradientTransformation``::

    mixer.init(batch_shape) -> state                      # per-env mixer state (CHEQ's lambda; () otherwise)
    mixer.act(params, obs, key, state) -> (MixOut, state)  # what the env executes and what the buffer stores
    mixer.evaluate(params, obs, key, state) -> action       # the evaluation policy

``params`` is a :class:`MixParams` (actor, critic, prior, learning). Everything works on one observation;
the trainer vmaps over envs (and seeds). ``params.learning`` says whether the RL policy proposes. The
trainer keeps it true from step 0 by default (``TrainConfig.warmup="policy"``, the reference code's
``finetune_offline_policy=True``: IBRL picks by Q, CHEQ updates lambda and a zero residual executes the
prior from the first step). With ``warmup="uniform"`` it is false before learning starts: the RL proposal
is then uniform in the action box and the mixer still mixes (CHEQ's ``warmup_trajectory_action`` in the
reference; the paper text's uniform warm-up for the others).

Action transforms (:mod:`rdrl_jax.action_transforms`: ``gaussian_noise``, ``clip``, ``shift``, ``chain``)
compose with mixers in two documented orders:

* **before mixing**, ``transform_policy(policy, t)``: the RL proposal is transformed, then mixed. IBRL then
  compares the noisy proposal with the prior (as the reference TD3-IBRL does: its exploration noise is
  inside ``super().sample_action``).
* **after mixing**, ``transform_output(mixer, t)``: the executed action is transformed (and the stored one
  too when the mixer stores what it executes; CHEQ stores a_rl, which is left alone).

The laws (tests/test_mixers.py): the identity transform in either position and the identity mixer change
nothing; a zero residual executes the prior; a translation commutes with the residual mixer (before = after);
clipping after mixing keeps every mixer in the box; everything runs under jit and vmap.

Loss-side pieces the agents use are here too: :func:`ibrl_bootstrap` (max of the two actions' values at s'),
:func:`cheq_lambda` / :func:`cheq_uncertainty` / :func:`cheq_critic_mask` / :func:`cheq_target_subset`, and
:func:`residual_compose` / :func:`residual_input`.

Sources: IBRL, Hu et al. 2023 (arXiv 2311.02198) Alg. 1; CHEQ, Dodeja et al. 2024 (arXiv 2406.19768)
Sec. 4 and eq. 6 (the lambda schedule); Residual RL, Johannink et al. 2019 / Silver et al. 2018
(arXiv 1812.06298); constants from the Rainbow-DemoRL reference code (``agents/ibrl.py``, ``agents/cheq.py``,
``agents/residual_rl.py``, ``utils/common.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp

from rdrl_jax.losses.common import ensemble_min
from rdrl_jax.networks import box_to_unit, scale_to_box

Policy = Callable[[Any, chex.Array, chex.PRNGKey], chex.Array]
PriorFn = Callable[[Any, chex.Array], chex.Array]  # frozen deterministic prior: prior(params, obs) -> a_il
QFn = Callable[[Any, chex.Array, chex.Array], chex.Array]  # q(critic_params, obs, action) -> [N]

# The reference code's constants (utils/common.py).
IBRL_SUBSET = 2  # Q(s, a) of an action is the min over a random pair of critics (random_sample_two_qf)
CHEQ_U_LOW, CHEQ_U_HIGH = 0.15, 0.275
CHEQ_LAM_LOW, CHEQ_LAM_HIGH = 0.2, 1.0
CHEQ_LAM_START = 0.5
CHEQ_LAM_OFFLINE = 0.0  # lam_buffer: the lambda appended to offline observations
CHEQ_MASK_P = 0.8  # bernoulli_masking
RESRL_BURN_IN = 20_000  # env steps with actor and alpha frozen


class MixParams(NamedTuple):
    """What a mixed policy reads: the RL actor's, the critics' and the prior's parameters.

    ``learning`` (a bool, traced or not): whether the RL policy proposes; False (the uniform warm-up) draws the
    proposal uniformly in the box and leaves CHEQ's lambda unchanged.
    """

    actor: Any
    critic: Any = None
    prior: Any = None
    learning: Any = True


class MixOut(NamedTuple):
    executed: chex.Array  # the action the env runs
    stored: chex.Array  # the action the replay buffer stores (CHEQ: a_rl; the others: ``executed``)
    obs: chex.Array  # the observation the buffer stores (CHEQ: [s, lambda]; the others: s)


class Mixer(NamedTuple):
    init: Callable  # (batch_shape=()) -> state
    act: Callable  # (MixParams, obs, key, state) -> (MixOut, state)
    evaluate: Callable  # (MixParams, obs, key, state) -> action
    stores_executed: bool = True


# --- action transforms ------------------------------------------------------------------------


# --- shared pieces ----------------------------------------------------------------------------


def _proposal(policy: Policy, params: MixParams, obs, key, low, high):
    """a_rl = policy(actor, obs, key) once learning started, else uniform in [low, high] (warm-up)."""
    # The policy gets ``key`` itself (so a mixer that only proposes is exactly the policy); the warm-up draw
    # uses a folded key.
    a = policy(params.actor, obs, key)
    rand = jax.random.uniform(jax.random.fold_in(key, 1), a.shape, a.dtype, minval=low, maxval=high)
    return jnp.where(params.learning, a, rand)


def _stateless_init(batch_shape=()):
    del batch_shape
    return ()


def identity(policy: Policy, eval_policy: Policy | None = None, low=-1.0, high=1.0) -> Mixer:
    """No mixing: executes and stores the RL policy's action (uniform while ``params.learning`` is false)."""
    eval_policy = eval_policy or policy

    def act(params, obs, key, state):
        a = _proposal(policy, params, obs, key, low, high)
        return MixOut(a, a, obs), state

    def evaluate(params, obs, key, state):
        return eval_policy(params.actor, obs, key)

    return Mixer(_stateless_init, act, evaluate)


# --- IBRL -------------------------------------------------------------------------------------


def ibrl(
    policy: Policy, eval_policy: Policy, prior: PriorFn, q: QFn, low=-1.0, high=1.0, subset: int = IBRL_SUBSET
) -> Mixer:
    """Imitation Bootstrapped RL (Hu et al. 2023, Alg. 1): act with the higher-valued of a_il and a_rl.

    a = a_il if Q_sub1(s, a_il) > Q_sub2(s, a_rl) else a_rl, where Q_sub is the min over a random ``subset``
    of the online critics, drawn separately for each action (reference ``Q(..., random_sample_two_qf=True)``
    called once per action). Ties go to a_rl (the reference's strict ``>``). Evaluation uses the RL policy
    alone (reference ``get_eval_action`` is not overridden). The stored action is the executed one.
    """

    def act(params, obs, key, state):
        k_pol, k_il, k_rl = jax.random.split(key, 3)
        a_rl = _proposal(policy, params, obs, k_pol, low, high)
        a_il = prior(params.prior, obs)
        q_il = ensemble_min(q(params.critic, obs, a_il), k_il, subset)
        q_rl = ensemble_min(q(params.critic, obs, a_rl), k_rl, subset)
        a = jnp.where(q_il > q_rl, a_il, a_rl)
        return MixOut(a, a, obs), state

    def evaluate(params, obs, key, state):
        return eval_policy(params.actor, obs, key)

    return Mixer(_stateless_init, act, evaluate)


def ibrl_bootstrap(q_next_il: chex.Array, q_next_rl: chex.Array, key, subset: int = IBRL_SUBSET) -> chex.Array:
    """IBRL's target value at s': max(min_sub1 Qbar(s', a_il'), min_sub2 Qbar(s', a_rl')).

    Args:
      q_next_il, q_next_rl: [N, B] target-critic values of the prior's and the RL policy's next actions.
    Returns [B]. The SAC variant subtracts alpha log pi(a_rl'|s') from this whichever action wins
    (reference ``SACBaseIBRLAgent.estimate_nstep_return``), which the caller does.
    """
    chex.assert_equal_shape([q_next_il, q_next_rl])
    k_il, k_rl = jax.random.split(key)
    return jnp.maximum(ensemble_min(q_next_il, k_il, subset), ensemble_min(q_next_rl, k_rl, subset))


# --- CHEQ -------------------------------------------------------------------------------------


def cheq_lambda(u, u_low=CHEQ_U_LOW, u_high=CHEQ_U_HIGH, lam_low=CHEQ_LAM_LOW, lam_high=CHEQ_LAM_HIGH):
    """CHEQ's mixing weight from the critic uncertainty u (Dodeja et al. 2024, eq. 6; reference ``get_lam``).

    lambda = lam_high if u <= u_low; lam_low if u >= u_high; linear in between:
    lam_low + (u - u_high) / (u_low - u_high) * (lam_high - lam_low). Confident critics -> trust the RL action.
    """
    frac = jnp.clip((u - u_high) / (u_low - u_high), 0.0, 1.0)
    return lam_low + frac * (lam_high - lam_low)


def cheq_uncertainty(q_values: chex.Array) -> chex.Array:
    """u = population standard deviation over *all* critics of Q_j(s, lambda, a_rl) (reference ``compute_u``,
    ``torch.std(..., unbiased=False)``). q_values: [N, ...] -> [...]."""
    return jnp.std(q_values, axis=0)


def augment(obs: chex.Array, lam) -> chex.Array:
    """[s, lambda]: CHEQ appends its lambda to the state seen by the actor and the critics."""
    lam = jnp.broadcast_to(jnp.asarray(lam, obs.dtype), obs.shape[:-1] + (1,))
    return jnp.concatenate([obs, lam], axis=-1)


def cheq(
    policy: Policy,
    eval_policy: Policy,
    prior: PriorFn,
    q: QFn,
    low=-1.0,
    high=1.0,
    u_low=CHEQ_U_LOW,
    u_high=CHEQ_U_HIGH,
    lam_low=CHEQ_LAM_LOW,
    lam_high=CHEQ_LAM_HIGH,
    lam_start=CHEQ_LAM_START,
) -> Mixer:
    """Contextualized Hybrid Ensemble Q-learning (Dodeja et al. 2024).

    The state is lambda (one per env, starting at ``lam_start``). At each step, with the lambda of the
    previous step: a_rl = pi([s, lambda]), executed a = lambda a_rl + (1 - lambda) a_il(s); the buffer stores
    ([s, lambda], a_rl). The next lambda is ``cheq_lambda(u)`` with u the population std over all critics of
    Q([s, lambda], a_rl). While ``params.learning`` is false (uniform warm-up) a_rl is uniform and lambda is
    left unchanged (reference ``warmup_trajectory_action``). ``policy``/``eval_policy``/``q`` take augmented
    observations; ``prior`` takes the plain state. Evaluation: the pure RL action at [s, lambda] with the
    lambda passed as state (the trainer passes the mean training lambda, as the reference's
    ``get_eval_action`` does).
    """

    def init(batch_shape=()):
        return jnp.full(batch_shape, lam_start, jnp.float32)

    def act(params, obs, key, lam):
        obs_aug = augment(obs, lam)
        a_rl = _proposal(policy, params, obs_aug, key, low, high)
        a_il = prior(params.prior, obs)
        executed = lam * a_rl + (1.0 - lam) * a_il
        u = cheq_uncertainty(q(params.critic, obs_aug, a_rl))
        new_lam = jnp.where(params.learning, cheq_lambda(u, u_low, u_high, lam_low, lam_high), lam)
        return MixOut(executed, a_rl, obs_aug), new_lam.astype(jnp.float32)

    def evaluate(params, obs, key, lam):
        return eval_policy(params.actor, augment(obs, lam), key)

    return Mixer(init, act, evaluate, stores_executed=False)


def cheq_critic_mask(key, num_critics: int, p: float = CHEQ_MASK_P) -> chex.Array:
    """One Bernoulli(p) weight per critic per update (reference ``update_critic``'s ``mask``): [N] float."""
    return jax.random.bernoulli(key, p, (num_critics,)).astype(jnp.float32)


def cheq_target_subset(key, num_critics: int) -> chex.Array:
    """k uniform in {2, ..., N} (reference ``random_close_qf``: ``random.randint(2, len(qfs))``); traced int."""
    return jax.random.randint(key, (), 2, max(num_critics, 2) + 1)


# --- residual RL ------------------------------------------------------------------------------


def residual_input(obs: chex.Array, a_il: chex.Array, low, high) -> chex.Array:
    """[s, a_il_raw]: the residual actor sees the state and the prior's action in [-1, 1] units."""
    return jnp.concatenate([obs, box_to_unit(a_il, low, high)], axis=-1)


def residual_compose(a_il: chex.Array, residual_raw: chex.Array, low, high) -> chex.Array:
    """a = scale(a_il_raw + r): the residual is added in [-1, 1] units, then scaled to the box.

    As the reference (``ResidualRLMixin.sample_action``) there is no clipping here: the sum may leave the
    box (the env clips); compose ``clip`` after mixing to bound it.
    """
    return scale_to_box(box_to_unit(a_il, low, high) + residual_raw, low, high)


def residual(policy: Policy, eval_policy: Policy, prior: PriorFn, low=-1.0, high=1.0) -> Mixer:
    """Residual RL (Johannink et al. 2019; Silver et al. 2018): a = a_il + r, r = pi([s, a_il]).

    ``policy`` returns the residual in [-1, 1] units (its actor is built with the unit box); its mean head is
    zero-initialised by the agent (the log-std head is not, as in the reference), so a fresh residual policy
    executes the prior plus exploration noise. While ``params.learning`` is false (uniform warm-up) r is
    uniform in [-1, 1]. The critic and the buffer see the mixed action.
    """

    def act(params, obs, key, state):
        a_il = prior(params.prior, obs)
        r = _proposal(policy, params, residual_input(obs, a_il, low, high), key, -1.0, 1.0)
        a = residual_compose(a_il, r, low, high)
        return MixOut(a, a, obs), state

    def evaluate(params, obs, key, state):
        a_il = prior(params.prior, obs)
        return residual_compose(a_il, eval_policy(params.actor, residual_input(obs, a_il, low, high), key), low, high)

    return Mixer(_stateless_init, act, evaluate)


# --- the learning side of each mixer ---------------------------------------------------------------------
#
# What the hybrid agents (hybrid.sac.HybridSAC, hybrid.td3.HybridTD3) and hybrid.sac.HybridTrainer ask of a mixer,
# as one optax-style bundle per mixer, so that a new mixer is one factory above plus one entry in LEARNING below.
# ``config`` is the agent's config (it carries the mixer constants: ibrl_subset, cheq_*, target_subset, ...).


class Policies(NamedTuple):
    """An agent's policies, ``policy(params, obs, key) -> action``: in the action box, and (for a residual actor)
    in the residual's [-1, 1] units."""

    explore: Policy
    evaluate: Policy
    unit_explore: Policy | None = None
    unit_evaluate: Policy | None = None


class Learning(NamedTuple):
    """The learner's side of one mixer.

    * ``mixes``: False for ``none`` (the trainer acts with the plain policy and there is no prior);
    * ``obs_extra``: entries appended to the state the actor and the critics see (CHEQ's lambda: 1);
    * ``residual``: the actor outputs a correction in [-1, 1] units from [s, a_il] and starts at zero;
    * ``make(policies, prior, q, low, high, config) -> Mixer``: the acting rule;
    * ``bootstrap(q_next, q_il_next, keys, config) -> (v [B], critic mask [N] or None)``: the value of s_h the
      critic targets bootstrap from, given the target critics' values of the RL action q_next [N, B], a thunk
      ``q_il_next()`` for those of the prior's action, and keys (subset, mask, subset size);
    * ``init_extras(config, num_envs)``: the per-env state the trainer keeps in ``SeedState.extras`` (or None);
    * ``end_episode(final_obs, extras, learning, config) -> (final_obs to store, extras)``: at the time limit;
    * ``offline_obs(slices, config) -> slices``: offline slices as the critics read them;
    * ``eval_state(extras)``: the mixer state evaluation runs with.
    """

    mixes: bool
    obs_extra: int
    residual: bool
    make: Callable
    bootstrap: Callable
    init_extras: Callable = lambda config, num_envs: None  # noqa: E731
    end_episode: Callable = lambda final_obs, extras, learning, config: (final_obs, extras)  # noqa: E731
    offline_obs: Callable = lambda slices, config: slices  # noqa: E731
    eval_state: Callable = lambda extras: ()  # noqa: E731


def _min_bootstrap(q_next, q_il_next, keys, config):
    """min_j Qbar_j(s', a') over all target critics or the config's random ``target_subset``."""
    del q_il_next
    return ensemble_min(q_next, keys[0], config.target_subset), None


def _ibrl_bootstrap(q_next, q_il_next, keys, config):
    return ibrl_bootstrap(q_il_next(), q_next, keys[0], config.ibrl_subset), None


def _cheq_bootstrap(q_next, q_il_next, keys, config):
    del q_il_next
    k_sub, k_mask, k_k = keys
    v = ensemble_min(q_next, k_sub, cheq_target_subset(k_k, config.num_critics))
    return v, cheq_critic_mask(k_mask, config.num_critics, config.cheq_mask_p)


def _cheq_end_episode(final_obs, lam, learning, config):
    """s_T is stored with the lambda of the last step; once learning has started lambda restarts at lam_low for
    the new episodes (reference ``lambda_reset``)."""
    final = augment(final_obs, lam[:, None])
    return final, jnp.where(learning, jnp.full_like(lam, config.cheq_lam_low), lam)


LEARNING = {
    "none": Learning(
        False, 0, False, lambda p, prior, q, low, high, c: identity(p.explore, p.evaluate, low, high), _min_bootstrap
    ),
    "ibrl": Learning(
        True,
        0,
        False,
        lambda p, prior, q, low, high, c: ibrl(p.explore, p.evaluate, prior, q, low, high, subset=c.ibrl_subset),
        _ibrl_bootstrap,
    ),
    "cheq": Learning(
        True,
        1,
        False,
        lambda p, prior, q, low, high, c: cheq(
            p.explore,
            p.evaluate,
            prior,
            q,
            low,
            high,
            c.cheq_u_low,
            c.cheq_u_high,
            c.cheq_lam_low,
            c.cheq_lam_high,
            c.cheq_lam_start,
        ),
        _cheq_bootstrap,
        init_extras=lambda c, n: jnp.full((n,), c.cheq_lam_start, jnp.float32),
        end_episode=_cheq_end_episode,
        offline_obs=lambda s, c: s._replace(obs=augment(s.obs, c.cheq_lam_offline)),  # lam_buffer
        eval_state=jnp.mean,
    ),  # the mean training lambda (reference ``get_eval_action``)
    "resrl": Learning(
        True,
        0,
        True,
        lambda p, prior, q, low, high, c: residual(p.unit_explore, p.unit_evaluate, prior, low, high),
        _min_bootstrap,
    ),
}


def learning(name: str) -> Learning:
    """The learning side of mixer ``name``; an unknown name raises ``ValueError`` naming the valid ones."""
    if name not in LEARNING:
        raise ValueError(f"unknown mixer {name!r}; valid: {', '.join(LEARNING)}")
    return LEARNING[name]


MIXERS = tuple(LEARNING)  # ("none", "ibrl", "cheq", "resrl")
