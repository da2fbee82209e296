"""A run's config: one typed, frozen object for everything that decides what a training run computes.

``rdrl train`` / ``sweep`` / ``expert`` parse their flags into a :class:`RunConfig` once
(``experiments.train.run_config``); a study builds one per arm directly (``experiments.arm_run.arm_config``).
Everything downstream reads it: the job builder (``rdrl_jax.jobs``), the planner's cost model
(``experiments.costs``) and the ledger's records (``experiments.study.file_arm``). How a run is *executed*
(its directory, resume, checkpoints, logging) is not part of it: ``experiments.execute.RunOptions``.

A field left as None takes its default when the config is made: the task's preset (``defaults.preset``) for the
values that scale with the task, else ``rdrl_jax.defaults``. ``num_critics`` and ``utd`` stay None unless given:
each variant applies the prefill rule (``defaults.num_critics``, ``defaults.utd``). ``dataclasses.replace``
keeps resolved values, so a config for another task is made anew, not replaced.
"""

from __future__ import annotations

import dataclasses
import itertools

from rdrl_jax import defaults


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One run: a task, its entries (variants x traced-hyperparameter points, or the plain ``algo``), its seeds
    and every setting of the agent, the loop and the pretraining."""

    task: str = "PointReach"
    robot: str = "panda"
    variants: tuple = ()  # variant names stacked in one program; empty: the plain online agent ``algo``
    algo: str | None = None
    seeds: int = 4
    seed: int = 0
    seed_index: int | None = None  # run only this one of the ``seeds`` seeds, with the key it has in the whole run
    steps: int | None = None  # online env steps per seed (rounded up to whole evaluation intervals)
    # the agent
    hidden: tuple | None = None
    batch_size: int | None = None
    lr: float | None = None  # actor, critics and temperature
    gamma: float | None = None
    horizon: int | None = None
    num_critics: int | None = None  # None: the prefill rule
    utd: float | None = None  # None: the prefill rule
    compute_dtype: str | None = None
    mlp_kernel: str | None = None
    # the loop
    num_envs: int | None = None
    learning_starts: int | None = None
    eval_every: int | None = None
    eval_envs: int | None = None
    eval_steps: int | None = None
    buffer_capacity: int | None = None
    warmup: str | None = None
    # the demonstrations and the pretraining
    demos: str | None = None  # a ManiSkill .h5 file
    demo_filter: str | None = None  # one filter for every use (default: each use's own, ``variants.demo_sets``)
    pretrain_steps: int | None = None
    prior_steps: int | None = None  # the mixers' BC prior
    mcq_policy: str | None = None
    hparams: tuple = ()  # the traced-hyperparameter grid: ((name, (value, ...)), ...); every point is an entry

    def __post_init__(self):
        pr = defaults.preset(self.task)
        fill = {
            "algo": self.algo or defaults.ALGO,
            "steps": self.steps or pr.steps,
            "hidden": tuple(self.hidden) if self.hidden else pr.hidden,
            "batch_size": self.batch_size or pr.batch_size,
            "lr": self.lr or pr.lr,
            "gamma": defaults.GAMMA if self.gamma is None else self.gamma,
            "horizon": defaults.HORIZON if self.horizon is None else self.horizon,
            "compute_dtype": self.compute_dtype or defaults.COMPUTE_DTYPE,
            "mlp_kernel": self.mlp_kernel or defaults.MLP_KERNEL,
            "num_envs": defaults.NUM_ENVS if self.num_envs is None else self.num_envs,
            "learning_starts": pr.learning_starts if self.learning_starts is None else self.learning_starts,
            "eval_every": self.eval_every or pr.eval_every,
            "eval_envs": self.eval_envs or defaults.EVAL_ENVS,
            "eval_steps": self.eval_steps or defaults.EVAL_STEPS,
            "buffer_capacity": self.buffer_capacity or pr.buffer_capacity,
            "warmup": self.warmup or defaults.WARMUP,
            "pretrain_steps": self.pretrain_steps or pr.pretrain_steps,
            "prior_steps": self.prior_steps or pr.pretrain_steps,
            "mcq_policy": self.mcq_policy or defaults.MCQ_POLICY,
            "num_critics": self.num_critics or None,
            "utd": self.utd or None,
            "variants": tuple(self.variants),
            "hparams": tuple((k, tuple(v)) for k, v in self.hparams),
        }
        for name, value in fill.items():
            object.__setattr__(self, name, value)

    # --- what the config implies ----------------------------------------------------------------------

    @property
    def pretrain_eval_every(self) -> int:
        """Offline gradient steps between pretraining evaluations: the preset's, at most one per pretraining."""
        return min(defaults.preset(self.task).pretrain_eval_every, self.pretrain_steps, self.prior_steps)

    @property
    def needs_demos(self) -> bool:
        """Every variant but plain SAC reads the demonstrations (prefill, aux-BC, pretraining, the BC prior)."""
        from rdrl_jax.variants.names import SAC

        return any(v != SAC for v in self.variants)

    def points(self) -> list[dict]:
        """The traced-hyperparameter grid as points ({name: value}); [{}] without one."""
        names = [k for k, _ in self.hparams]
        return [dict(zip(names, combo)) for combo in itertools.product(*(v for _, v in self.hparams))] or [{}]

    def entries(self) -> list[tuple[str, dict]]:
        """The run's (variant, hyperparameter point) entries: every variant x every point."""
        return [(n, p) for n in self.variants for p in self.points()]

    # --- the library's configs ----------------------------------------------------------------------

    def variant_config(self, name: str, point: dict | None = None):
        """``variants.VariantConfig`` of one variant under this run's settings, at a hyperparameter point."""
        from rdrl_jax import variants

        lr = self.lr
        config = variants.make_config(
            name,
            algo=self.algo,
            num_critics=self.num_critics,
            utd=self.utd,
            mcq_policy=self.mcq_policy,
            hidden=self.hidden,
            batch_size=self.batch_size,
            gamma=self.gamma,
            horizon=self.horizon,
            actor_lr=lr,
            critic_lr=lr,
            alpha_lr=lr,
            compute_dtype=self.compute_dtype,
            mlp_kernel=self.mlp_kernel,
            **self._loop(),
            pretrain_steps=self.pretrain_steps,
            prior_steps=self.prior_steps,
            pretrain_eval_every=self.pretrain_eval_every,
        )
        return variants.with_hparams(config, **point) if point else config

    def train_config(self):
        """``loop.TrainConfig`` of the plain agent (``variants`` empty; a variant's is in its VariantConfig)."""
        from rdrl_jax.loop import TrainConfig

        return TrainConfig(utd=defaults.utd(False, self.utd), **self._loop())

    def agent_config(self):
        """(agent class, its config) of the plain agent ``algo`` (``rdrl_jax.agents.ALGORITHMS``)."""
        from rdrl_jax.agents import ALGORITHMS

        if self.algo not in ALGORITHMS:
            raise ValueError(f"unknown algorithm {self.algo!r}; valid: {', '.join(ALGORITHMS)}")
        agent_cls, config_cls = ALGORITHMS[self.algo]
        lr = {"actor_lr": self.lr, "critic_lr": self.lr, **({"alpha_lr": self.lr} if self.algo == "sac" else {})}
        return agent_cls, config_cls(
            hidden=self.hidden,
            num_critics=defaults.num_critics(False, self.num_critics),
            gamma=self.gamma,
            batch_size=self.batch_size,
            horizon=self.horizon,
            compute_dtype=self.compute_dtype,
            mlp_kernel=self.mlp_kernel,
            **lr,
        )

    def _loop(self) -> dict:
        return {
            "num_envs": self.num_envs,
            "warmup": self.warmup,
            "learning_starts": self.learning_starts,
            "eval_every": self.eval_every,
            "buffer_capacity": self.buffer_capacity,
            "eval_envs": self.eval_envs,
            "eval_steps": self.eval_steps,
        }

    def as_dict(self) -> dict:
        """Every field, resolved, as plain JSON values (what a ledger record keeps)."""
        d = dataclasses.asdict(self)
        d["variants"], d["hidden"] = list(self.variants), list(self.hidden)
        d["hparams"] = {k: list(v) for k, v in self.hparams}
        return d
