"""The Teacher-Student loop of the paper, and its baselines, as one entry point.

One epoch (DESIGN §3 / the paper's Section 3):

1. the Teacher collects a batch in its own environment;
2. its dynamics model is fitted on that batch;
3. each transition gets the shaped reward
   ``r_e + eta_T * (-log P_T(s'|s,a)) - eta_S * KL(P_T(.|s,a) || P_S(.|s,a))``
   (:func:`surprise_lib.learning.surprise.shaped_reward`);
4. one TRPO step on that reward (the intrinsic part enters the advantages only);
5. the Student clones the Teacher's demonstrations (the batch's states and actions);
6. the Student collects a batch in *its* environment;
7. the Student's dynamics model is fitted on it;
8. ``eta_T`` and ``eta_S`` are rescaled by each side's mean extrinsic reward.

``method="surprise"`` is the same loop with ``eta0_student = 0`` (Achiam and
Sastry's surprise maximisation, with a Student cloning that Teacher);
``"trpo"`` and ``"ppo"`` train the Teacher alone on the extrinsic reward.

Every run trains on the one engine (:mod:`surprise_lib.engine.loop`): a run
alone is a batch of one. To look inside a run between epochs, advance a
``BatchLoop([cfg], ballast=False)`` yourself (chapters 5 to 7 do).

    >>> from surprise_lib.engine.teaching import TeachingConfig, run
    >>> history = run(TeachingConfig(experiment="mountaincar-power", method="ours", seed=0))
"""

from __future__ import annotations

import pandas as pd

from surprise_lib.engine.config import METHODS, PAPER_SETTINGS, PaperSettings, TeachingConfig
from surprise_lib.engine.loop import COLUMNS, BatchLoop, run_batch

__all__ = [
    "COLUMNS",
    "METHODS",
    "PAPER_SETTINGS",
    "BatchLoop",
    "PaperSettings",
    "TeachingConfig",
    "run",
    "run_batch",
]


def run(
    cfg: TeachingConfig, progress: bool = True, torch_threads: int = 1, ballast: bool = True
) -> pd.DataFrame:
    """Train for ``cfg.epochs`` epochs; one row of the returned table per epoch.

    This is :func:`run_batch` with one member, ``run_batch([cfg])[0]``: the one
    engine trains every run. With ``ballast`` (the default) the history is the
    one a results folder records for ``cfg``, bit for bit; ``ballast=False``
    is quicker and agrees within float rounding (see
    :class:`~surprise_lib.engine.loop.BatchLoop`).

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
