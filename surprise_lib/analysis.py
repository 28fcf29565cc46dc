"""Reading the runs: per-seed statistics, success rates, comparisons, replays.

The paper's claims are judged on one number per seed, the mean of a column
over the last epochs of a run (:func:`per_seed`); two arms are compared by
Welch's t-test and a bootstrap 95 % interval of the difference of their means
(:func:`compare`); a share of successful seeds gets a Wilson 95 % interval
(:func:`success_rate`). :func:`replay` runs a saved Teacher-policy snapshot
again, for pictures of what the Teacher demonstrated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["Comparison", "compare", "per_seed", "replay", "success_rate", "wilson_interval"]

KEYS = ["experiment", "method", "variant", "seed"]


def per_seed(table: pd.DataFrame, column: str, last: int = 20) -> pd.Series:
    """Mean of ``column`` over each run's last ``last`` epochs, indexed by
    experiment, method, variant and seed (epochs with NaN are skipped)."""
    if column not in table:
        raise ValueError(f"no column {column!r}; the table has {', '.join(table.columns)}")
    final = table.groupby(KEYS)["epoch"].transform("max")
    tail = table[table.epoch > final - last]
    return tail.groupby(KEYS)[column].mean()


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a proportion (95 % by default)."""
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def success_rate(values: pd.Series, threshold: float = 0.0) -> dict[str, float]:
    """Share of seeds whose value exceeds ``threshold`` (e.g. a mean return over
    the last 20 epochs above 0: the goal was earned), with its Wilson interval."""
    values = values.dropna()
    k, n = int((values > threshold).sum()), len(values)
    low, high = wilson_interval(k, n)
    return {"successes": k, "seeds": n, "rate": k / n if n else float("nan"),
            "low": low, "high": high}  # fmt: skip


@dataclass(frozen=True)
class Comparison:
    """Arm a against arm b on one statistic per seed."""

    mean_a: float
    std_a: float
    n_a: int
    mean_b: float
    std_b: float
    n_b: int
    difference: float
    low: float
    high: float
    p_value: float

    def verdict(self, expect_positive: bool, alpha: float = 0.05) -> str:
        """ "reproduced" when the difference has the expected sign and is
        significant, "contradicted" when significant the other way, else
        "inconclusive"."""
        if not self.p_value < alpha:
            return "inconclusive"
        return "reproduced" if (self.difference > 0) == expect_positive else "contradicted"


def compare(a: pd.Series, b: pd.Series, *, resamples: int = 10_000, seed: int = 0) -> Comparison:
    """Welch's t-test of mean(a) = mean(b) and a percentile-bootstrap 95 %
    interval of mean(a) - mean(b), each arm resampled on its own."""
    from scipy import stats

    x, y = np.asarray(a.dropna(), float), np.asarray(b.dropna(), float)
    if len(x) < 2 or len(y) < 2:
        raise ValueError(f"each arm needs at least 2 seeds, got {len(x)} and {len(y)}")
    rng = np.random.default_rng(seed)
    boot = rng.choice(x, (resamples, len(x))).mean(1) - rng.choice(y, (resamples, len(y))).mean(1)
    if x.std() == 0 and y.std() == 0:
        p = 1.0 if x.mean() == y.mean() else 0.0  # no spread: the test is undefined
    else:
        with warnings.catch_warnings():
            # One arm without spread (every seed at the goal) is a legitimate
            # Welch test; scipy warns that such data are "nearly identical".
            warnings.filterwarnings("ignore", "Precision loss", RuntimeWarning)
            p = float(stats.ttest_ind(x, y, equal_var=False).pvalue)
    return Comparison(
        float(x.mean()), float(x.std(ddof=1)), len(x),
        float(y.mean()), float(y.std(ddof=1)), len(y),
        float(x.mean() - y.mean()), float(np.quantile(boot, 0.025)),
        float(np.quantile(boot, 0.975)), p,
    )  # fmt: skip


def replay(
    run_dir: str | Path,
    epoch: int,
    *,
    episodes: int = 1,
    student: bool = False,
    seed: int = 0,
) -> list[pd.DataFrame]:
    """Run the Teacher-policy snapshot of ``epoch`` saved in ``run_dir`` for
    ``episodes`` episodes in the Teacher's environment (or the Student's),
    sampling its actions; one table per episode with the observation
    columns ``obs0, obs1, ...``, ``action`` (what the environment applied;
    the first component for multi-dimensional actions) and ``reward``."""
    import gymnasium as gym
    import torch

    from surprise_lib import results
    from surprise_lib.policies import make_policy
    from surprise_lib.rollout import action_sampler, env_action

    run_dir = Path(run_dir)
    config = results.read_config(run_dir)
    path = run_dir / "policies" / f"teacher_epoch{epoch}.pt"
    if not path.exists():
        saved = sorted(p.name for p in (run_dir / "policies").glob("*.pt"))
        raise ValueError(f"{path} does not exist; saved snapshots: {saved or 'none'}")
    kwargs = config.student_env_kwargs if student else config.teacher_env_kwargs
    env = gym.make(config.env_id, **kwargs)
    policy = make_policy(env.observation_space, env.action_space, config.teacher.policy_hidden)
    policy.load_state_dict(torch.load(path, weights_only=True))
    draw = action_sampler(policy, np.random.default_rng(seed))
    out = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        rows, done = [], False
        while not done:
            act = env_action(draw(obs[None].astype(np.float32))[0], env.action_space)
            next_obs, reward, terminated, truncated, _ = env.step(act)
            rows.append([*obs, float(np.ravel(act)[0]), reward])
            obs, done = next_obs, terminated or truncated
        names = [f"obs{i}" for i in range(len(obs))]
        out.append(pd.DataFrame(rows, columns=[*names, "action", "reward"]))
    env.close()
    return out
