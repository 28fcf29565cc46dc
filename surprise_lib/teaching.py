"""The Teacher-Student loop of the paper, and its baselines, as one entry point.

One epoch (DESIGN §3 / the paper's Section 3):

1. the Teacher collects a batch in its own environment;
2. its dynamics model is fitted on that batch;
3. each transition gets the shaped reward
   ``r_e + eta_T * (-log P_T(s'|s,a)) - eta_S * KL(P_T(.|s,a) || P_S(.|s,a))``
   (:func:`surprise_lib.surprise.shaped_reward`);
4. one TRPO step on that reward (the intrinsic part enters the advantages only);
5. the Student clones the Teacher's demonstrations (the batch's states and actions);
6. the Student collects a batch in *its* environment;
7. the Student's dynamics model is fitted on it;
8. ``eta_T`` and ``eta_S`` are rescaled by each side's mean extrinsic reward.

``method="surprise"`` is the same loop with ``eta0_student = 0`` (Achiam and
Sastry's surprise maximisation, with a Student cloning that Teacher);
``"trpo"`` and ``"ppo"`` train the Teacher alone on the extrinsic reward.

    >>> from surprise_lib.teaching import TeachingConfig, run
    >>> history = run(TeachingConfig(experiment="mountaincar-power", method="ours", seed=0))
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pandas as pd
import torch

from surprise_lib import seeding
from surprise_lib.agent import PolicyLearner
from surprise_lib.batch_members import dynamics_model
from surprise_lib.batching import COLUMNS, run_batch
from surprise_lib.bc import behaviour_clone
from surprise_lib.config import METHODS, PAPER_SETTINGS, PaperSettings, TeachingConfig
from surprise_lib.policies import make_policy
from surprise_lib.rollout import Batch, Sampler, make_vec_env
from surprise_lib.surprise import shaped_reward, surprise_weight

__all__ = [
    "COLUMNS",
    "METHODS",
    "PAPER_SETTINGS",
    "PaperSettings",
    "TeachingConfig",
    "TeachingLoop",
    "run",
    "run_batch",
]


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else float("nan")


def _fit_inputs(batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return batch.flat("obs"), batch.flat("env_act"), batch.flat("next_obs")


class TeachingLoop:
    """The state of one run, advanced one epoch at a time by :meth:`epoch`.

    :func:`run` is a loop over this; chapters use it directly to look at the
    agents between epochs, and the runner saves and restores it
    (:meth:`state_dict`). Attributes: ``teacher`` (a
    :class:`~surprise_lib.agent.PolicyLearner`), ``student`` (the Student's
    policy, or None), ``teacher_model`` and ``student_model`` (the dynamics
    models, or None), ``last_batch`` and ``last_student_batch`` (the latest
    :class:`~surprise_lib.rollout.Batch` of each), ``rows`` (the history so far).

    Set torch's thread count yourself when using the class directly
    (:func:`run` takes it as an argument).
    """

    def __init__(self, cfg: TeachingConfig) -> None:
        if not isinstance(cfg, TeachingConfig):
            raise TypeError(f"cfg must be a TeachingConfig, got {type(cfg).__name__}")
        self.cfg = cfg
        self._start = time.perf_counter()
        streams = seeding.streams(cfg.seed)
        # Only the Monte-Carlo Student surprise draws from torch's global generator.
        torch.manual_seed(seeding.int_seed(streams["kl_samples"]))
        self.steps_per_env = cfg.batch_size // cfg.num_envs
        teacher_envs = make_vec_env(cfg.env_id, cfg.num_envs, **cfg.teacher_env_kwargs)
        obs_space = teacher_envs.single_observation_space
        act_space = teacher_envs.single_action_space
        self.teacher_sampler = Sampler(
            teacher_envs,
            streams["teacher_actions"],
            seeding.int_seed(streams["teacher_resets"]),
        )
        with seeding.torch_seeded(streams["teacher_init"]):
            self.teacher = PolicyLearner(
                obs_space,
                act_space,
                cfg.teacher,
                algorithm="ppo" if cfg.method == "ppo" else "trpo",
                generator=seeding.torch_generator(streams["learner_batches"]),
            )
        self.teacher_model = self.student_model = self.student = None
        self.student_sampler = self.bc_optimizer = self.clone_generator = None
        self.last_batch = self.last_student_batch = None
        if cfg.has_student:
            student_envs = make_vec_env(cfg.env_id, cfg.num_envs, **cfg.student_env_kwargs)
            _check_same_spaces(cfg, teacher_envs, student_envs)
            self.teacher_model = dynamics_model(cfg, teacher_envs, streams["teacher_model"])
            self.student_model = dynamics_model(cfg, student_envs, streams["student_model"])
            self.student_sampler = Sampler(
                student_envs,
                streams["student_actions"],
                seeding.int_seed(streams["student_resets"]),
            )
            with seeding.torch_seeded(streams["student_init"]):
                self.student = make_policy(obs_space, act_space, cfg.student.policy_hidden)
            self.bc_optimizer = torch.optim.Adam(
                self.student.parameters(), lr=cfg.student.lr, fused=True
            )
            self.clone_generator = seeding.torch_generator(streams["clone_batches"])
        self.eta_student = cfg.eta0_student
        self.student_fitted = False
        self.rows: list[dict[str, float]] = []

    def epoch(self) -> dict[str, float]:
        """Run one epoch of the algorithm; returns (and records) its row."""
        batch = self.teacher_sampler.collect(self.teacher.policy, self.steps_per_env)
        self.last_batch = batch
        row: dict[str, float] = {
            "epoch": len(self.rows),
            "teacher_env_steps": self.teacher_sampler.total_steps,
            "teacher_return": _mean(batch.episode_returns),
            "teacher_success_rate": _mean([float(s) for s in batch.episode_success]),
            "teacher_episodes": len(batch.episode_returns),
        }
        if batch.env_act.is_floating_point():
            row["teacher_mean_abs_action"] = batch.env_act.abs().mean().item()
        rewards = self._shaped_reward(batch, row) if self.cfg.has_student else None
        stats = self.teacher.update(batch, rewards)
        row["policy_kl"] = stats.get("policy_kl", float("nan"))
        row["trpo_backtracks"] = stats.get("backtracks", float("nan"))
        row["trpo_accepted"] = stats.get("accepted", float("nan"))
        row["value_loss"] = stats["value_loss"]
        if self.cfg.has_student:
            self._teach_student(batch, row)
        row["wall_time_s"] = time.perf_counter() - self._start
        self.rows.append(row)
        return row

    def _shaped_reward(self, batch: Batch, row: dict[str, float]) -> torch.Tensor:
        """Fit the Teacher's model on ``batch``; the (T, N) shaped reward."""
        cfg = self.cfg
        obs, act, next_obs = _fit_inputs(batch)
        self.teacher_model.fit(obs, act, next_obs)
        eta_teacher = surprise_weight(cfg.eta0_teacher, batch.reward, absolute=cfg.eta_uses_abs)
        # Before the Student's model has seen any data its KL is noise: leave it out.
        fitted = self.student_fitted
        shaped = shaped_reward(
            self.teacher_model,
            self.student_model if fitted else None,
            obs,
            act,
            next_obs,
            batch.reward.reshape(-1),
            eta_teacher=eta_teacher,
            eta_student=self.eta_student if fitted else 0.0,
            n_samples=cfg.kl_samples,
        )
        surprise_s = shaped.student_surprise
        row.update(
            teacher_surprise=shaped.teacher_surprise.mean().item(),
            student_surprise=surprise_s.mean().item() if surprise_s is not None else float("nan"),
            eta_teacher=eta_teacher,
            eta_student=self.eta_student,
            intrinsic_reward=shaped.intrinsic.mean().item(),
        )
        return shaped.reward.reshape(batch.reward.shape)

    def _teach_student(self, batch: Batch, row: dict[str, float]) -> None:
        """Behaviour cloning on ``batch``, then the Student's own batch and model fit."""
        cfg = self.cfg
        losses = behaviour_clone(
            self.student,
            self.bc_optimizer,
            batch.flat("obs"),
            batch.flat("act"),
            cfg.student,
            self.clone_generator,
        )
        student_batch = self.student_sampler.collect(self.student, self.steps_per_env)
        self.last_student_batch = student_batch
        self.student_model.fit(*_fit_inputs(student_batch))
        self.student_fitted = True
        self.eta_student = surprise_weight(
            cfg.eta0_student, student_batch.reward, absolute=cfg.eta_uses_abs
        )
        row.update(
            bc_loss=losses[-1],
            student_return=_mean(student_batch.episode_returns),
            student_success_rate=_mean([float(s) for s in student_batch.episode_success]),
            student_episodes=len(student_batch.episode_returns),
            student_env_steps=self.student_sampler.total_steps,
        )

    @property
    def epochs_done(self) -> int:
        return len(self.rows)

    def history(self) -> pd.DataFrame:
        """The rows so far as a table with the columns of :func:`run`."""
        return pd.DataFrame(self.rows).reindex(columns=COLUMNS)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        """Everything that the next epoch reads, as tensors, numbers and
        containers (``torch.load(..., weights_only=True)`` reads it back)."""
        state: dict[str, Any] = {
            "teacher": self.teacher.state_dict(),
            "teacher_sampler": self.teacher_sampler.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "eta_student": self.eta_student,
            "student_fitted": self.student_fitted,
            "rows": [dict(r) for r in self.rows],
        }
        if self.cfg.has_student:
            state.update(
                teacher_model=self.teacher_model.state_dict(),
                student_model=self.student_model.state_dict(),
                student=self.student.state_dict(),
                bc_optimizer=self.bc_optimizer.state_dict(),
                clone_generator=self.clone_generator.get_state(),
                student_sampler=self.student_sampler.state_dict(),
            )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state_dict`'s output (same configuration)."""
        self.teacher.load_state_dict(state["teacher"])
        self.teacher_sampler.load_state_dict(state["teacher_sampler"])
        torch.set_rng_state(state["torch_rng"])
        self.eta_student = float(state["eta_student"])
        self.student_fitted = bool(state["student_fitted"])
        self.rows = [dict(r) for r in state["rows"]]
        if self.cfg.has_student:
            self.teacher_model.load_state_dict(state["teacher_model"])
            self.student_model.load_state_dict(state["student_model"])
            self.student.load_state_dict(state["student"])
            self.bc_optimizer.load_state_dict(state["bc_optimizer"])
            self.clone_generator.set_state(state["clone_generator"])
            self.student_sampler.load_state_dict(state["student_sampler"])
        elapsed = self.rows[-1]["wall_time_s"] if self.rows else 0.0
        self._start = time.perf_counter() - elapsed


def _check_same_spaces(cfg: TeachingConfig, teacher_envs, student_envs) -> None:
    pairs = (
        (teacher_envs.single_observation_space, student_envs.single_observation_space),
        (teacher_envs.single_action_space, student_envs.single_action_space),
    )
    if any(t != s for t, s in pairs):
        raise ValueError(
            f"Teacher and Student spaces differ in {cfg.experiment!r}: "
            f"{pairs[0][0]}/{pairs[1][0]} vs {pairs[0][1]}/{pairs[1][1]}"
        )


def run(
    cfg: TeachingConfig, progress: bool = True, torch_threads: int = 1, ballast: bool = True
) -> pd.DataFrame:
    """Train for ``cfg.epochs`` epochs; one row of the returned table per epoch.

    This is :func:`run_batch` with one member, ``run_batch([cfg])[0]``: the one
    engine trains every run. With ``ballast`` (the default) the history is the
    one a results folder records for ``cfg``, bit for bit; ``ballast=False``
    is quicker and agrees within float rounding (see
    :class:`~surprise_lib.batching.BatchLoop`).

    Columns (:data:`COLUMNS`): ``epoch``; ``teacher_env_steps`` and
    ``student_env_steps`` (cumulative); ``wall_time_s`` (cumulative);
    ``teacher_return`` and ``student_return`` (mean undiscounted extrinsic
    return of the episodes each ended that epoch, each in its own
    environment); ``teacher_success_rate`` and ``student_success_rate``
    (share of those episodes that earned any reward); ``teacher_episodes``,
    ``student_episodes``; ``teacher_surprise`` (mean -log P_T over the
    Teacher's batch); ``student_surprise`` (mean KL from the Teacher's model
    to the Student's over the Teacher's batch); ``eta_teacher``,
    ``eta_student``; ``intrinsic_reward`` (its batch mean);
    ``teacher_mean_abs_action`` (mean |action| the Teacher applied:
    MountainCar's force; continuous actions only); ``bc_loss``;
    ``policy_kl``, ``trpo_backtracks``, ``trpo_accepted`` (of the TRPO step);
    ``value_loss``. Columns that a method does not have are NaN.

    ``progress`` shows a tqdm bar (notebook or terminal, detected);
    ``torch_threads`` is torch's intra-op thread count during the run (1 is
    fastest for these small networks).
    """
    if not isinstance(cfg, TeachingConfig):
        raise TypeError(f"cfg must be a TeachingConfig, got {type(cfg).__name__}")
    return run_batch([cfg], progress=progress, torch_threads=torch_threads, ballast=ballast)[0]
