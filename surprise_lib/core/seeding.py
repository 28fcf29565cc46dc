"""Every random stream of a run, derived from one seed.

A run's integer ``seed`` becomes a :class:`numpy.random.SeedSequence`, which
is spawned into one independent child per stream below, always in this
order (so adding a stream at the end leaves the others unchanged):

=====================  =====================================================
stream                 draws
=====================  =====================================================
``teacher_actions``    the Teacher's actions while it collects a batch
``teacher_resets``     the start states of the Teacher's environment copies
``student_actions``    the Student's actions while it collects a batch
``student_resets``     the start states of the Student's environment copies
``teacher_init``       the initial weights of the Teacher's policy and value net
``student_init``       the initial weights of the Student's policy
``teacher_model``      the Teacher's dynamics model: weights and minibatches
``student_model``      the Student's dynamics model: weights and minibatches
``learner_batches``    the minibatch order of the value fit and of PPO
``clone_batches``      the minibatch order of behaviour cloning
``kl_samples``         the Monte-Carlo Student surprise (when it is sampled)
=====================  =====================================================

Streams never share a generator, so changing one part of the algorithm (say,
the number of behaviour-cloning minibatches) leaves every other stream's
draws as they were.

Two older conventions derive integer seeds by counting up from a seed, and
stay as they are because every committed run depends on them; they are named
here so that no module counts on its own: :func:`copy_seeds` (environment
copies and replayed episodes, gymnasium's ``reset(seed=s + i)``) and
:func:`companion_seed` (a dynamics model's minibatch draws, one past the seed
of its weights).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch

from surprise_lib.core import checks

STREAMS = (
    "teacher_actions",
    "teacher_resets",
    "student_actions",
    "student_resets",
    "teacher_init",
    "student_init",
    "teacher_model",
    "student_model",
    "learner_batches",
    "clone_batches",
    "kl_samples",
)


def streams(seed: int) -> dict[str, np.random.SeedSequence]:
    """One independent :class:`~numpy.random.SeedSequence` per name in :data:`STREAMS`."""
    seed = checks.integer("seed", seed, minimum=0)
    return dict(zip(STREAMS, np.random.SeedSequence(seed).spawn(len(STREAMS)), strict=True))


def int_seed(sequence: np.random.SeedSequence) -> int:
    """A 63-bit integer seed drawn from ``sequence`` (for APIs that want an int)."""
    return int(sequence.generate_state(1, np.uint64)[0] >> np.uint64(1))


def copy_seeds(seed: int, n: int) -> list[int]:
    """The reset seeds of ``n`` environment copies or episodes: ``seed, seed + 1, ...``."""
    return [seed + i for i in range(n)]


def companion_seed(seed: int) -> int:
    """The seed of a second generator that belongs with one seeded by ``seed``."""
    return seed + 1


def torch_generator(sequence: np.random.SeedSequence) -> torch.Generator:
    return torch.Generator().manual_seed(int_seed(sequence))


@contextmanager
def torch_seeded(sequence: np.random.SeedSequence) -> Iterator[None]:
    """Inside the block torch's global generator is seeded from ``sequence``
    (network initialisation draws from it); outside it is left as it was."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int_seed(sequence))
        yield
