"""Which runs may train as one batch, the history each produces, and what each owns.

Runs that differ only in :data:`MAY_DIFFER` build the same networks, the same
environments and the same schedule, so
:class:`surprise_lib.engine.loop.BatchLoop` can stack them; anything else (an
epoch count, a network width, a task, TRPO beside PPO) cannot share a batch.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces

from surprise_lib.core import seeding
from surprise_lib.core.settings import flatten
from surprise_lib.engine.config import TeachingConfig
from surprise_lib.engine.rollout import make_vec_env
from surprise_lib.engine.sampler import StackedSampler
from surprise_lib.learning.dynamics import GaussianDynamics
from surprise_lib.learning.policies import ValueFunction, make_policy

#: The columns of a run's history, in order
#: (documented in :func:`surprise_lib.engine.teaching.run`).
COLUMNS = [
    "epoch", "teacher_env_steps", "student_env_steps", "wall_time_s",
    "teacher_return", "student_return", "teacher_success_rate", "student_success_rate",
    "teacher_episodes", "student_episodes", "teacher_surprise", "student_surprise",
    "eta_teacher", "eta_student", "intrinsic_reward", "teacher_mean_abs_action",
    "bc_loss", "policy_kl", "trpo_backtracks", "trpo_accepted", "value_loss",
]  # fmt: skip

#: The settings in which the members of one batch may differ.
MAY_DIFFER = ("seed", "eta0_teacher", "eta0_student", "method")


def check_batchable(configs: list[TeachingConfig]) -> None:
    """Raise ``ValueError`` unless ``configs`` can train as one batch: at least
    one, no two alike, and differing only in :data:`MAY_DIFFER` (``method``
    only between ours and surprise)."""
    if not isinstance(configs, (list, tuple)) or not configs:
        raise ValueError(f"run_batch needs a non-empty list of TeachingConfigs, got {configs!r}")
    for cfg in configs:
        if not isinstance(cfg, TeachingConfig):
            raise TypeError(f"every member must be a TeachingConfig, got {type(cfg).__name__}")
    flat = [flatten(cfg.to_dict()) for cfg in configs]
    for name in flat[0]:
        values = [f[name] for f in flat]
        if name not in MAY_DIFFER and any(v != values[0] for v in values):
            raise ValueError(
                f"members of a batch must share {name!r}, got {sorted(set(map(repr, values)))}"
            )
    methods = {cfg.method for cfg in configs}
    if len(methods) > 1 and not methods <= {"ours", "surprise"}:
        raise ValueError(
            f"members of a batch may mix methods only between 'ours' and 'surprise', "
            f"got {sorted(methods)}"
        )
    seen: dict[str, int] = {}
    for i, cfg in enumerate(configs):
        key = cfg.to_json()
        if key in seen:
            raise ValueError(f"members {seen[key]} and {i} of the batch are identical: {key}")
        seen[key] = i


def check_same_spaces(cfg: TeachingConfig, teacher_envs, student_envs) -> None:
    """Raise ``ValueError`` unless the Teacher's and the Student's environments
    have the same observation and action spaces."""
    pairs = (
        (teacher_envs.single_observation_space, student_envs.single_observation_space),
        (teacher_envs.single_action_space, student_envs.single_action_space),
    )
    if any(t != s for t, s in pairs):
        raise ValueError(
            f"Teacher and Student spaces differ in {cfg.experiment!r}: "
            f"{pairs[0][0]}/{pairs[1][0]} vs {pairs[0][1]}/{pairs[1][1]}"
        )


def dynamics_model(cfg: TeachingConfig, envs, stream) -> GaussianDynamics:
    """A run's dynamics model for ``envs``' spaces, seeded from ``stream``."""
    act_space = envs.single_action_space
    discrete = isinstance(act_space, spaces.Discrete)
    return GaussianDynamics(
        envs.single_observation_space.shape[0],
        int(act_space.n) if discrete else act_space.shape[0],
        discrete_actions=discrete,
        settings=cfg.dynamics,
        seed=seeding.int_seed(stream),
    )


class Member:
    """What one member owns and does not share: its seeds, generators, and
    single-run modules (built as a run alone builds them, then stacked; they
    receive the member's final weights through :meth:`BatchLoop.member_policies`)."""

    def __init__(self, cfg: TeachingConfig, obs_space, act_space, envs) -> None:
        self.cfg = cfg
        streams = self.streams = seeding.streams(cfg.seed)
        self.kl_generator = seeding.torch_generator(streams["kl_samples"])
        with seeding.torch_seeded(streams["teacher_init"]):
            self.teacher = make_policy(obs_space, act_space, cfg.teacher.policy_hidden)
            self.value_fn = ValueFunction(obs_space.shape[0], cfg.teacher.value.hidden_sizes)
        self.learner_generator = seeding.torch_generator(streams["learner_batches"])
        self.student = self.clone_generator = None
        self.teacher_model = self.student_model = None
        if cfg.has_student:
            self.teacher_model = dynamics_model(cfg, envs, streams["teacher_model"])
            self.student_model = dynamics_model(cfg, envs, streams["student_model"])
            with seeding.torch_seeded(streams["student_init"]):
                self.student = make_policy(obs_space, act_space, cfg.student.policy_hidden)
            self.clone_generator = seeding.torch_generator(streams["clone_batches"])

    def seeds(self, agent: str) -> tuple[Any, int]:
        """The action stream and reset seed of ``agent``'s sampler ("teacher" or "student")."""
        return self.streams[f"{agent}_actions"], seeding.int_seed(self.streams[f"{agent}_resets"])


def sampler(configs: list[TeachingConfig], members: list[Member], agent: str) -> StackedSampler:
    """``agent``'s sampler for the real members (the first ``len(configs)``):
    the ballast steps no environment of its own (see :class:`BatchLoop`)."""
    cfg = configs[0]
    seeds = [m.seeds(agent) for m in members[: len(configs)]]
    kwargs = cfg.teacher_env_kwargs if agent == "teacher" else cfg.student_env_kwargs
    return StackedSampler(
        cfg.env_id, cfg.num_envs, kwargs, [a for a, _ in seeds], [r for _, r in seeds]
    )


def generator_states(member: Member) -> dict[str, torch.Tensor]:
    names = ("kl_generator", "learner_generator", "clone_generator")
    return {n: getattr(member, n).get_state() for n in names if getattr(member, n) is not None}


def stack_members(configs: list[TeachingConfig], ballast: bool = True) -> list[Member]:
    """Every member of a batch built as its run alone builds it, plus (with
    ``ballast``) the ballast: a twin of the first, trained last and never
    reported (see :mod:`surprise_lib.learning.stacked` on why a batch carries one)."""
    probe = make_vec_env(configs[0].env_id, 1, **configs[0].teacher_env_kwargs)
    obs_space, act_space = probe.single_observation_space, probe.single_action_space
    try:
        extra = [configs[0]] if ballast else []
        return [Member(c, obs_space, act_space, probe) for c in [*configs, *extra]]
    finally:
        probe.close()
