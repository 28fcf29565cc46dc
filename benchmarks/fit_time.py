"""Time one `GaussianDynamics.fit` call at the paper's settings, on one CPU thread.

The training loop calls `fit` once per epoch with that epoch's batch (1000
transitions for classic control, 5000 for HalfCheetah) and then evaluates both
surprises on every transition of the batch. This script measures, for the
three model sizes the paper needs:

- one `fit` call early in training (the second call: replay holding two batches) and
  late in training (replay full, 100,000 transitions, so the standardisation
  statistics run over all of it);
- both surprises (Teacher NLL and exact Student KL) on one batch;

and prints the median of several repetitions with the late/early ratio.

Run:  python benchmarks/fit_time.py [--repeats 20]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from surprise_lib.learning import surprise
from surprise_lib.learning.dynamics import GaussianDynamics

# name, obs_dim, act_dim, discrete, hidden width, transitions per epoch
SIZES = [
    ("MountainCar    (obs 2, act 1)", 2, 1, False, 64, 1000),
    ("CartPole       (obs 5, 2 discrete)", 5, 2, True, 64, 1000),
    ("HalfCheetah    (obs 17, act 6)", 17, 6, False, 256, 5000),
]


def batch(n, obs_dim, act_dim, discrete, generator):
    obs = torch.randn(n, obs_dim, generator=generator)
    if discrete:
        act = torch.randint(0, act_dim, (n,), generator=generator)
        shift = act[:, None].float()
    else:
        act = torch.rand(n, act_dim, generator=generator) * 2 - 1
        shift = act.sum(-1, keepdim=True)
    next_obs = obs + 0.1 * shift + 0.01 * torch.randn(n, obs_dim, generator=generator)
    return obs, act, next_obs


def median_ms(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def measure(obs_dim, act_dim, discrete, width, n, repeats, generator):
    """Median milliseconds of an early fit, a late fit and the two surprises."""
    data = batch(n, obs_dim, act_dim, discrete, generator)

    def fresh_model():
        return GaussianDynamics(obs_dim, act_dim, (width,) * 3, discrete_actions=discrete, seed=0)

    # Early: each timed call is the second fit of a fresh model.
    early_models = [fresh_model() for _ in range(repeats)]
    for m in early_models:
        m.fit(*data)
    it = iter(early_models)
    early = median_ms(lambda: next(it).fit(*data), repeats)

    # Late: the replay is full.
    model = fresh_model()
    while model.replay_size < model.replay_capacity:
        model.fit(*data, n_steps=0)
    model.fit(*data)
    late = median_ms(lambda: model.fit(*data), repeats)

    student = fresh_model()
    student.fit(*data)
    obs, act, next_obs = data

    def both():
        surprise.teacher_surprise(model, obs, act, next_obs)
        surprise.student_surprise(model, student, obs, act)

    return early, late, median_ms(both, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20, help="timed calls per measurement")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)

    print(f"torch {torch.__version__}, 1 thread; paper settings: lr 1e-4, 10 Adam steps of")
    print("batch 256 per fit, replay of 100,000 transitions\n")
    header = (
        f"{'model':36s} {'fit, early':>11s} {'fit, full':>11s} {'ratio':>6s} {'surprises':>10s}"
    )
    print(header)
    print("-" * len(header))
    for name, obs_dim, act_dim, discrete, width, n in SIZES:
        early, late, evaluate = measure(obs_dim, act_dim, discrete, width, n, args.repeats, g)
        print(f"{name:36s} {early:8.1f} ms {late:8.1f} ms {late / early:6.2f} {evaluate:7.1f} ms")
    print("\n'early': second fit of a new model; 'full': 100,000 transitions; 'surprises':")
    print("Teacher NLL and exact Student KL on one batch.")


if __name__ == "__main__":
    main()
